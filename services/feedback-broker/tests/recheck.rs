//! Re-checks over the bus (`dropj-feedback serve` as a process, this test's own session as the
//! group's endpoint and as a reward trainer `rt0`): a `LabelRecheck` for a committed label puts
//! its query at the front of the labeller's queue (served through the HTTP API with
//! `recheck_of`), once; the re-answer is published on `labels` as a new label of the same query
//! that names the label it supersedes; malformed samples and requests naming an unknown label
//! are counted in `/api/status` and dropped while the broker keeps serving; the trainer file
//! written by `export --trainer` keeps the newest answer only.

mod common;

use std::process::Command;
use std::time::{Duration, Instant};

use common::*;
use dropj_bus::{Bus, BusArgs};
use dropj_protocol::msg::{FeedbackLabel, Header, LabelRecheck};
use dropj_protocol::topics::reward;
use serde_json::{Value, json};

fn serve(f: &Fixture, store: &std::path::Path, endpoint: &str) -> (dropj_tests::Kill, String) {
    spawn_serve(
        f,
        store,
        &["--protocol", "drope", "--labeller", "ann", "--port", "0"]
            .into_iter()
            .chain(["--pairs", "8", "--k", "5", "--episode-steps", "60"])
            .chain([
                "--group",
                "rctest",
                "--instance",
                "fb0",
                "--connect",
                endpoint,
            ])
            .collect::<Vec<_>>(),
    )
}

async fn blocking<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    tokio::task::spawn_blocking(f).await.expect("blocking")
}

async fn next(url: &str) -> (u16, Value) {
    let url = format!("{url}/api/labellers/ann/next");
    blocking(move || get_json(&url)).await
}

async fn answer(url: &str, query: &Value, a: Value) -> u16 {
    let url = format!("{url}/api/answers");
    let body = json!({"labeller": "ann", "query": query, "protocol": "drope", "answer": a});
    blocking(move || post(&url, &body).0).await
}

async fn status(url: &str) -> Value {
    let url = format!("{url}/api/status");
    blocking(move || get_json(&url).1).await
}

async fn label(sub: &dropj_bus::Subscriber<FeedbackLabel>) -> FeedbackLabel {
    tokio::time::timeout(Duration::from_secs(10), sub.recv())
        .await
        .expect("a label within 10 s")
        .expect("subscription open")
        .msg
}

fn recheck_of(l: &FeedbackLabel) -> LabelRecheck {
    LabelRecheck {
        header: Header::default(),
        label_id: l.label_id,
        query_id: l.query_id.clone(),
        labeller: l.labeller.clone(),
        mu: l.mu,
        mu_hat_mean: 0.05,
        mu_hat_std: 0.02,
        tau_mean: 0.5,
        tau_std: 0.3,
        reward_hash: "test".into(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recheck_asks_the_query_again_once_and_bad_ones_are_counted() {
    let tmp = tmp("recheck");
    let f = fixture(tmp.path(), 2);
    let store = tmp.path().join("store.sqlite");
    let port = dropj_tests::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut args = BusArgs::loopback("rctest", "rt0", &endpoint);
    args.connect.clear();
    args.listen = vec![endpoint.clone()];
    let bus = Bus::open("reward-trainer", &args)
        .await
        .expect("open the test's session");
    let sub = bus
        .subscribe::<FeedbackLabel>("dropj/rctest/feedback-broker/fb0/labels")
        .await
        .expect("subscribe");
    let rechecks = bus.publisher(reward::RECHECK).await.expect("publisher");
    assert_eq!(rechecks.key(), "dropj/rctest/reward-trainer/rt0/recheck");

    let (child, url) = serve(&f, &store, &endpoint);
    let t0 = Instant::now();
    loop {
        let live = dropj_bus::alive(bus.session(), Some("rctest"), Duration::from_millis(500))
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

    // Two labels committed and published.
    let (_, q1) = next(&url).await;
    assert_eq!(
        answer(&url, &q1["id"], json!({"preference": "left"})).await,
        200
    );
    let (_, q2) = next(&url).await;
    assert_eq!(
        answer(&url, &q2["id"], json!({"preference": "equal"})).await,
        200
    );
    let first = label(&sub).await;
    let second = label(&sub).await;
    assert_eq!((first.label_id, second.label_id), (1, 2));
    assert_eq!(first.query_id, q1["id"].as_str().unwrap_or(""));
    assert_eq!(first.header.frame_id, "", "a first answer names no label");
    let (_, q3) = next(&url).await;
    assert_eq!(q3["n"], 3);
    assert_eq!(q3["recheck_of"], Value::Null);

    // The reward trainer doubts label 1: the query comes back before the queue's next one.
    // (Sent again until it is seen: the broker's subscription may still be on its way, and a
    // repeated request changes nothing.)
    let t0 = Instant::now();
    let again = loop {
        rechecks.put(&recheck_of(&first)).await.expect("put");
        tokio::time::sleep(Duration::from_millis(300)).await;
        let (c, q) = next(&url).await;
        assert_eq!(c, 200, "{q}");
        if q["recheck_of"] == 1 {
            break q;
        }
        assert_eq!(q["id"], q3["id"], "the queue is unchanged until then");
        assert!(
            t0.elapsed() < Duration::from_secs(15),
            "the re-check never arrived"
        );
    };
    assert_eq!(again["id"], q1["id"]);
    assert_eq!(again["n"], 1);
    assert_eq!(again["clips"].as_array().map(Vec::len), Some(2));

    // A duplicate, a sample that is not a LabelRecheck, one naming an unknown label, one naming
    // a label of another query: counted, dropped, and the broker keeps serving.
    rechecks.put(&recheck_of(&first)).await.expect("put");
    bus.session()
        .put("dropj/rctest/reward-trainer/rt0/recheck", vec![1u8, 2, 3])
        .await
        .expect("raw put");
    let mut unknown = recheck_of(&first);
    unknown.label_id = 999;
    rechecks.put(&unknown).await.expect("put");
    let mut other = recheck_of(&first);
    other.query_id = second.query_id.clone();
    rechecks.put(&other).await.expect("put");
    let t0 = Instant::now();
    let st = loop {
        let st = status(&url).await;
        let e = &st["errors"];
        if e["recheck_malformed"] == 1 && e["recheck_unknown_label"] == 2 {
            break st;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "not counted: {st}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    assert!(
        st["errors"]["recheck_duplicate"].as_u64().unwrap_or(0) >= 1,
        "{st}"
    );
    assert_eq!(
        st["rechecks"],
        json!({"received": 1, "pending": 1, "answered": 0})
    );
    assert_eq!(st["labellers"]["ann"]["rechecks_pending"], 1);
    let (_, still) = next(&url).await;
    assert_eq!(still["recheck_of"], 1, "one re-check, still first: {still}");

    // The re-answer: stored as a new label that names label 1, published like any label.
    assert_eq!(
        answer(&url, &q1["id"], json!({"preference": "right"})).await,
        200
    );
    let re = label(&sub).await;
    assert_eq!(re.label_id, 3);
    assert_eq!(re.query_id, first.query_id);
    assert_eq!(re.mu, 0.0);
    assert_eq!(re.header.frame_id, "recheck_of=1");
    assert_eq!(re.rows_a, first.rows_a, "the same query's rows");
    // Once: the queue goes on with the third query, a further answer to q1 is refused, and the
    // re-answer itself is not asked again.
    let (_, q) = next(&url).await;
    assert_eq!(
        (q["id"].clone(), q["recheck_of"].clone()),
        (q3["id"].clone(), Value::Null)
    );
    assert_eq!(
        answer(&url, &q1["id"], json!({"preference": "left"})).await,
        409
    );
    rechecks.put(&recheck_of(&re)).await.expect("put");
    rechecks.put(&recheck_of(&first)).await.expect("put");
    let t0 = Instant::now();
    loop {
        let st = status(&url).await;
        if st["errors"]["recheck_again"] == 1 {
            assert_eq!(
                st["rechecks"],
                json!({"received": 1, "pending": 0, "answered": 1})
            );
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "not counted: {st}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    assert_eq!(next(&url).await.1["id"], q3["id"]);
    let nothing = tokio::time::timeout(Duration::from_millis(500), sub.recv()).await;
    assert!(nothing.is_err(), "no other label was published");

    // The trainer file keeps the newest answer per query: label 1 is left out.
    drop(child);
    let labels = tmp.path().join("labels.jsonl");
    let out = Command::new(env!("CARGO_BIN_EXE_dropj-feedback"))
        .arg("export")
        .arg("--store")
        .arg(&store)
        .arg("--trainer")
        .arg(&labels)
        .arg("--dream")
        .arg(&f.dream)
        .output()
        .expect("export");
    assert!(out.status.success(), "{out:?}");
    let text = std::fs::read_to_string(&labels).expect("labels");
    let mus: Vec<f64> = text
        .lines()
        .map(|l| {
            serde_json::from_str::<Value>(l).expect("json")["mu"]
                .as_f64()
                .unwrap_or(-1.0)
        })
        .collect();
    assert_eq!(mus, vec![0.5, 0.0], "label 2, then the re-answer 3");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("1 superseded"), "{stdout}");
}
