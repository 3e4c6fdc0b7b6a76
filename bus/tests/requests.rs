//! A request server refuses what it cannot read with a reply that says why, in the words the
//! server's log uses: which side to upgrade for another protocol version, the missing envelope
//! for a non-dropj requester. Two sessions on loopback, one a raw Zenoh peer.

use dropj_bus::config::peer_config;
use dropj_bus::{Bus, BusArgs};
use dropj_protocol::Envelope;
use dropj_protocol::msg::Ping;
use std::time::Duration;

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    l.local_addr().expect("addr").port()
}

/// The error text of the first reply to a raw query with `attachment`, retried until the
/// queryable is reachable.
async fn refusal(session: &zenoh::Session, key: &str, attachment: Option<Vec<u8>>) -> String {
    let body = dropj_protocol::encode(&Ping {
        seq: 1,
        sent_ns: 0,
        payload: vec![],
    })
    .expect("encode");
    for _ in 0..100 {
        let mut get = session
            .get(key)
            .payload(body.clone())
            .timeout(Duration::from_millis(500));
        if let Some(a) = &attachment {
            get = get.attachment(a.clone());
        }
        let replies = get.await.expect("get");
        if let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Err(e) => {
                    return String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                }
                Ok(_) => panic!("a malformed request was answered as valid"),
            }
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("the queryable never answered");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refused_requests_say_which_side_to_upgrade() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let raw = zenoh::open(peer_config(std::slice::from_ref(&endpoint), &[]).expect("cfg"))
        .await
        .expect("open raw peer");
    let bus = Bus::open("echo", &BusArgs::loopback("req", "echo", &endpoint))
        .await
        .expect("open bus");
    let key = "dropj/req/echo/echo/ping";
    let server = bus.serve::<Ping, Ping>(key).await.expect("serve");
    let serving = tokio::spawn(async move {
        while let Some(incoming) = server.next().await {
            let req = incoming.req.clone();
            let _ = incoming.reply(&req).await;
        }
    });

    let newer = Envelope {
        version: dropj_protocol::PROTOCOL_VERSION + 1,
        seq: 0,
    }
    .to_bytes()
    .to_vec();
    let text = refusal(&raw, key, Some(newer)).await;
    assert!(text.contains(key), "{text}");
    assert!(text.ends_with("upgrade the server"), "{text}");

    let text = refusal(&raw, key, None).await;
    assert!(text.contains("no dropj envelope"), "{text}");
    assert_eq!(bus.stats().version_mismatch(), 1);

    serving.abort();
    bus.close().await.expect("close");
}
