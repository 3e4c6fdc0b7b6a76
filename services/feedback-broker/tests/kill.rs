//! `dropj-feedback serve` killed with SIGKILL in the middle of a fast labelling run (a client
//! answering over HTTP as fast as the broker acknowledges): after the restart every
//! acknowledged answer is in the store exactly once with its μ, and the labeller resumes at
//! the next query; SIGTERM then ends it with status 0. Then `export` and `status` read the
//! store, and `--check-args` reports bad arguments without starting anything.

mod common;

use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::*;
use dropj_feedback_broker::store::Store;
use serde_json::{Value, json};

fn serve(f: &Fixture, store: &Path) -> (dropj_tests::Kill, String) {
    spawn_serve(
        f,
        store,
        &[
            "--protocol",
            "drope",
            "--labeller",
            "synth",
            "--port",
            "0",
            "--no-bus",
            "--pairs",
            "400",
            "--k",
            "5",
            "--episode-steps",
            "60",
        ],
    )
}

/// Answers as fast as acknowledged until `stop` or an error (the kill); returns the
/// acknowledged (query, μ).
fn label(url: String, stop: Arc<AtomicBool>, acked: Arc<Mutex<Vec<(String, f64)>>>) {
    let agent = ureq::AgentBuilder::new()
        .timeout(Duration::from_secs(5))
        .build();
    let prefs = ["left", "equal", "right"];
    let mut i = 0usize;
    while !stop.load(Ordering::Relaxed) {
        let Ok(r) = agent.get(&format!("{url}/api/labellers/synth/next")).call() else {
            return;
        };
        if r.status() == 204 {
            return;
        }
        let Ok(q) = r.into_json::<Value>() else {
            return;
        };
        let p = prefs[i % 3];
        i += 1;
        let body = json!({"labeller": "synth", "query": q["id"], "protocol": "drope",
                          "answer": {"preference": p}, "events": [{"what": "preference", "ms": 1}],
                          "total_ms": 1});
        match agent.post(&format!("{url}/api/answers")).send_json(body) {
            Ok(r) if r.status() == 200 => {
                let Ok(v) = r.into_json::<Value>() else {
                    return;
                };
                let mu = v["mu"].as_f64().unwrap_or(-1.0);
                let id = q["id"].as_str().unwrap_or("").to_string();
                acked
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .push((id, mu));
            }
            _ => return,
        }
    }
}

#[test]
fn a_killed_broker_keeps_every_acknowledged_answer_and_resumes() {
    let tmp = tmp("kill");
    let f = fixture(tmp.path(), 3);
    let store = tmp.path().join("store.sqlite");
    let (mut child, url) = serve(&f, &store);
    let stop = Arc::new(AtomicBool::new(false));
    let acked = Arc::new(Mutex::new(Vec::new()));
    let t = {
        let (u, s, a) = (url.clone(), stop.clone(), acked.clone());
        std::thread::spawn(move || label(u, s, a))
    };
    let t0 = Instant::now();
    while acked.lock().map(|a| a.len()).unwrap_or(0) < 60 {
        assert!(t0.elapsed() < Duration::from_secs(60), "labelling too slow");
        std::thread::sleep(Duration::from_millis(5));
    }
    // SIGKILL while the labeller is mid-flight.
    child.0.kill().expect("SIGKILL");
    let _ = child.0.wait();
    stop.store(true, Ordering::Relaxed);
    t.join().expect("labeller thread");
    let acked = acked.lock().map(|a| a.clone()).unwrap_or_default();
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "{} answers acknowledged before the kill ({secs:.1} s)",
        acked.len()
    );

    let (child2, url2) = serve(&f, &store);
    let s = Store::open(&store).expect("store opens after the kill");
    let stored = s.answers().expect("answers");
    let mut ids: Vec<&str> = stored.iter().map(|a| a.a.query.as_str()).collect();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), stored.len(), "no answer twice");
    for (q, mu) in &acked {
        let a = stored
            .iter()
            .find(|a| &a.a.query == q)
            .unwrap_or_else(|| panic!("acknowledged answer to {q} lost"));
        assert_eq!(a.a.mu, Some(*mu), "{q}");
    }
    // At most the one answer in flight at the kill was stored without its acknowledgement.
    assert!(
        stored.len() <= acked.len() + 1,
        "{} stored, {} acked",
        stored.len(),
        acked.len()
    );
    let (c, q) = get_json(&format!("{url2}/api/labellers/synth/next"));
    assert_eq!(c, 200);
    assert_eq!(
        q["n"].as_u64(),
        Some(stored.len() as u64 + 1),
        "resumes at the next query"
    );
    // SIGTERM ends the broker cleanly.
    let mut child2 = child2;
    let st = Command::new("kill")
        .args(["-TERM", &child2.0.id().to_string()])
        .status()
        .expect("kill -TERM");
    assert!(st.success());
    let t0 = Instant::now();
    let code = loop {
        if let Some(s) = child2.0.try_wait().expect("wait") {
            break s;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "no exit on SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(code.success(), "exit on SIGTERM: {code:?}");

    // export and status read the store.
    let csv = tmp.path().join("a.csv");
    let labels = tmp.path().join("labels.jsonl");
    let out = Command::new(env!("CARGO_BIN_EXE_dropj-feedback"))
        .arg("export")
        .arg("--store")
        .arg(&store)
        .arg("--csv")
        .arg(&csv)
        .arg("--trainer")
        .arg(&labels)
        .arg("--dream")
        .arg(&f.dream)
        .output()
        .expect("export runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(&csv).expect("csv").lines().count(),
        stored.len() + 1
    );
    assert_eq!(
        std::fs::read_to_string(&labels)
            .expect("labels")
            .lines()
            .count(),
        stored.len()
    );
    let out = Command::new(env!("CARGO_BIN_EXE_dropj-feedback"))
        .arg("status")
        .arg("--store")
        .arg(&store)
        .output()
        .expect("status runs");
    let st: Value = serde_json::from_slice(&out.stdout).expect("status JSON");
    assert_eq!(
        st["labellers"]["synth"]["answered"].as_u64(),
        Some(stored.len() as u64)
    );

    // --check-args: every problem, nothing started.
    let out = Command::new(env!("CARGO_BIN_EXE_dropj-feedback"))
        .args([
            "--check-args",
            "serve",
            "--dream",
            "/nonexistent/d",
            "--checkpoint",
        ])
        .arg(tmp.path())
        .args(["--store", "/nonexistent/dir/s.sqlite", "--protocol", "drop"])
        .args(["--labeller", " ", "--no-bus"])
        .output()
        .expect("check-args runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    for want in ["--dream", "--checkpoint", "--labeller", "--store"] {
        assert!(err.contains(want), "{want} not reported: {err}");
    }
    let out = Command::new(env!("CARGO_BIN_EXE_dropj-feedback"))
        .args(["--check-args", "serve", "--dream"])
        .arg(&f.dream)
        .arg("--checkpoint")
        .arg(&f.ckpt)
        .arg("--store")
        .arg(&store)
        .args(["--protocol", "drop", "--labeller", "a", "--no-bus"])
        .output()
        .expect("check-args runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
