//! A service survives garbage: 10 000 random byte strings published on a topic it subscribes to
//! are counted as malformed, and it still answers the next valid message.

use dropj_bus::config::peer_config;
use dropj_protocol::Envelope;
use dropj_protocol::msg::{Ping, ServiceStatus};
use dropj_tests::{bin, free_port};
use rand::{Rng, SeedableRng};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Kills the service when the test ends, also when an assertion fails.
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn random_bytes_are_counted_and_dropped_and_service_keeps_serving() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // The test session is the hub that the service connects to.
    let session = zenoh::open(peer_config(std::slice::from_ref(&endpoint), &[]).expect("cfg"))
        .await
        .expect("open");
    let mut child = KillOnDrop(
        Command::new(bin("dropj-ping"))
            .args([
                "--group",
                "fuzz",
                "--instance",
                "pong",
                "--connect",
                &endpoint,
                "serve",
            ])
            .args(["--ping-key", "dropj/fuzz/ping/probe/ping"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start dropj-ping"),
    );

    let deadline = Instant::now() + Duration::from_secs(30);
    while dropj_bus::alive(&session, Some("fuzz"), Duration::from_millis(300))
        .await
        .expect("alive")
        .is_empty()
    {
        assert!(Instant::now() < deadline, "dropj-ping never came alive");
    }
    let pongs = session
        .declare_subscriber("dropj/fuzz/ping/pong/pong")
        .await
        .expect("sub");
    let publisher = session
        .declare_publisher("dropj/fuzz/ping/probe/ping")
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .expect("pub");
    // Wait until the service's subscription has reached us (a valid ping gets answered).
    let valid = |seq| {
        let bytes = dropj_protocol::encode(&Ping {
            seq,
            sent_ns: 1,
            payload: vec![1, 2],
        })
        .expect("encode");
        (bytes, Envelope::new(seq).to_bytes().to_vec())
    };
    loop {
        let (b, a) = valid(0);
        publisher.put(b).attachment(a).await.expect("put");
        if tokio::time::timeout(Duration::from_millis(300), pongs.recv_async())
            .await
            .is_ok()
        {
            break;
        }
        assert!(Instant::now() < deadline, "no pong for a valid ping");
    }

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    const N: u64 = 10_000;
    for i in 0..N {
        let len = rng.random_range(0..64usize);
        let bytes: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        // Half carry a valid envelope (so the payload decoder is exercised), half none or junk.
        let put = publisher.put(bytes);
        if i % 2 == 0 {
            put.attachment(Envelope::new(i).to_bytes().to_vec())
                .await
                .expect("put");
        } else {
            put.await.expect("put");
        }
    }
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        let st: Vec<ServiceStatus> =
            dropj_bus::status_of_all(&session, Some("fuzz"), Duration::from_millis(500))
                .await
                .expect("status");
        if let Some(s) = st.into_iter().next()
            && s.malformed >= N
        {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "the service did not count all {N} garbage messages as malformed"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    // Some random strings could in principle decode as a Ping; with this seed none do.
    assert_eq!(status.malformed, N, "{status:#?}");
    assert!(
        child.0.try_wait().expect("wait").is_none(),
        "dropj-ping died"
    );

    // The next valid message is still served.
    while pongs.try_recv().ok().flatten().is_some() {}
    let (b, a) = valid(99);
    publisher.put(b).attachment(a).await.expect("put");
    let sample = tokio::time::timeout(Duration::from_secs(10), pongs.recv_async())
        .await
        .expect("pong after garbage")
        .expect("sample");
    let pong: Ping = dropj_protocol::decode(&sample.payload().to_bytes()).expect("decode pong");
    assert_eq!(pong.seq, 99);

    drop(child);
    let _ = session.close().await;
}
