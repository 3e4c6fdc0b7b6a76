//! `dropj-feedback serve` on the bus (loopback, this test's own session as the group's
//! endpoint): each committed label arrives on `labels` as a `FeedbackLabel` carrying its rows
//! (skips give none), and the `labels-all` queryable replies with every committed label in
//! pages; a restarted broker publishes no label twice (the published cursor is in the store).

mod common;

use std::time::{Duration, Instant};

use common::*;
use dropj_bus::{Bus, BusArgs};
use dropj_protocol::msg::{FeedbackLabel, LabelBatch, LabelsRequest};
use serde_json::json;

fn serve(f: &Fixture, store: &std::path::Path, endpoint: &str) -> (dropj_tests::Kill, String) {
    spawn_serve(
        f,
        store,
        &["--protocol", "drope", "--labeller", "ann", "--port", "0"]
            .into_iter()
            .chain(["--pairs", "8", "--k", "5", "--episode-steps", "60"])
            .chain([
                "--group",
                "fbtest",
                "--instance",
                "fb0",
                "--connect",
                endpoint,
            ])
            .collect::<Vec<_>>(),
    )
}

async fn answer(url: &str, a: serde_json::Value) -> u16 {
    let url = url.to_string();
    tokio::task::spawn_blocking(move || {
        let (_, q) = get_json(&format!("{url}/api/labellers/ann/next"));
        post(
            &format!("{url}/api/answers"),
            &json!({"labeller": "ann", "query": q["id"], "protocol": "drope", "answer": a}),
        )
        .0
    })
    .await
    .expect("blocking")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn committed_labels_are_published_and_served_in_full() {
    let tmp = tmp("bus");
    let f = fixture(tmp.path(), 2);
    let store = tmp.path().join("store.sqlite");
    let port = dropj_tests::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut args = BusArgs::loopback("fbtest", "probe", &endpoint);
    args.connect.clear();
    args.listen = vec![endpoint.clone()];
    let bus = Bus::open("probe", &args)
        .await
        .expect("open the test's session");
    let sub = bus
        .subscribe::<FeedbackLabel>("dropj/fbtest/feedback-broker/fb0/labels")
        .await
        .expect("subscribe");

    let (child, url) = serve(&f, &store, &endpoint);
    // Wait until the broker is present in the group, so its first label reaches us.
    let t0 = Instant::now();
    loop {
        let live = dropj_bus::alive(bus.session(), Some("fbtest"), Duration::from_millis(500))
            .await
            .expect("alive");
        if live.iter().any(|a| a.service == "feedback-broker") {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the broker never joined"
        );
    }
    tokio::time::sleep(Duration::from_millis(500)).await;

    assert_eq!(answer(&url, json!({"preference": "left"})).await, 200);
    assert_eq!(answer(&url, json!({"skip": true})).await, 200);
    assert_eq!(answer(&url, json!({"preference": "equal"})).await, 200);
    let mut got = Vec::new();
    while got.len() < 2 {
        let r = tokio::time::timeout(Duration::from_secs(10), sub.recv())
            .await
            .expect("a label within 10 s")
            .expect("subscription open");
        got.push(r.msg);
    }
    let dim = 32 + 128 + 128 + 3;
    assert_eq!(got[0].label_id, 1);
    assert_eq!(got[1].label_id, 3, "the skip (2) gives no label");
    assert_eq!((got[0].mu, got[1].mu), (1.0, 0.5));
    for l in &got {
        assert_eq!(l.kind, FeedbackLabel::KIND_PREF);
        assert_eq!((l.k, l.dim), (5, dim as u32));
        assert_eq!(l.rows_a.len(), 5 * dim);
        assert_eq!(l.rows_b.len(), 5 * dim);
        assert_eq!(l.wm_hash, f.hash);
        assert_eq!(l.protocol, "drope");
        assert_eq!(l.labeller, "ann");
    }
    // The first row of side a is s_start of its segment: check against D.
    let seg = &got[0].segment_a;
    let e = seg.episode as usize;
    assert_eq!(got[0].rows_a[0], value(e, seg.start as usize, 0));

    // labels-all: every committed label, in pages.
    let key = "dropj/fbtest/feedback-broker/fb0/labels-all";
    let req = LabelsRequest {
        after_label_id: 0,
        max_labels: 1,
    };
    let b: LabelBatch = bus
        .query(key, &req, Duration::from_secs(10))
        .await
        .expect("labels-all");
    assert_eq!(
        (b.labels.len(), b.more, b.total, b.last_label_id),
        (1, true, 2, 1)
    );
    let req = LabelsRequest {
        after_label_id: b.last_label_id,
        max_labels: 0,
    };
    let b: LabelBatch = bus
        .query(key, &req, Duration::from_secs(10))
        .await
        .expect("labels-all");
    assert_eq!(b.labels.len(), 1);
    assert_eq!(b.labels[0], got[1]);
    assert!(!b.more);

    // A restart publishes nothing twice: the next label is the only one that arrives.
    drop(child);
    let (_child, url) = serve(&f, &store, &endpoint);
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert_eq!(answer(&url, json!({"preference": "right"})).await, 200);
    let r = tokio::time::timeout(Duration::from_secs(10), sub.recv())
        .await
        .expect("a label within 10 s")
        .expect("subscription open");
    assert_eq!(r.msg.label_id, 4);
    assert_eq!(r.msg.mu, 0.0);
    let again = tokio::time::timeout(Duration::from_millis(800), sub.recv()).await;
    assert!(
        again.is_err(),
        "no label published twice: {:?}",
        again.ok().flatten().map(|r| r.msg.label_id)
    );
}
