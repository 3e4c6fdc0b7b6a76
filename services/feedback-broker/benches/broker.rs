//! The broker's bench: answers per second through HTTP + the SQLite commit (one labeller,
//! sequential, keep-alive; the answer is acknowledged after `synchronous=FULL` commit), the
//! time to first frame of a query pair (GET next → both clips' raw frames received; the clips
//! are decoded by the embedded world model, prefetched when the query is handed out), p50 /
//! p99, and as the reference SQLite's own insert rate on the same file system with the same
//! settings (WAL, `synchronous=FULL`, one transaction per row, after a first large transaction
//! as the broker's query set). A tiny D of 4 episodes of
//! 1000 steps and an untrained world model (`BROKER_BENCH_ARCH`: quick (default) or cr) in a
//! temp dir. Run: `cargo bench -p dropj-feedback-broker --bench broker`.

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::{Duration, Instant};

use dropj_feedback_broker::protocol::{JustMode, Protocol};
use dropj_feedback_broker::queries::Sizes;
use dropj_model_wm::ArchConfig;
use serde_json::{Value, json};

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let i = ((v.len() as f64 - 1.0) * p).round() as usize;
    v[i.min(v.len() - 1)]
}

fn sqlite_reference(dir: &std::path::Path, name: &str, n: usize) -> f64 {
    let c = rusqlite::Connection::open(dir.join(name)).expect("open");
    c.query_row("PRAGMA journal_mode=WAL", [], |r| r.get::<_, String>(0))
        .expect("wal");
    c.execute_batch(
        "PRAGMA synchronous=FULL; CREATE TABLE t (id INTEGER PRIMARY KEY, q TEXT, l TEXT, \
         answer TEXT, events TEXT, mu REAL, segments TEXT, UNIQUE(q, l));",
    )
    .expect("schema");
    // Like the broker's store, which wrote its query set in one transaction first: the WAL
    // file has grown, and later commits overwrite it in place.
    c.execute_batch(
        "BEGIN; CREATE TABLE pad (x TEXT); \
         WITH RECURSIVE n(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM n WHERE i < 600) \
         INSERT INTO pad SELECT printf('%0400d', i) FROM n; COMMIT;",
    )
    .expect("pad");
    let t0 = Instant::now();
    for i in 0..n {
        c.execute(
            "INSERT INTO t (q, l, answer, events, mu, segments) VALUES (?1, 'a', \
             '{\"preference\":\"left\"}', '[{\"what\":\"preference\",\"ms\":1}]', 1.0, \
             '[{\"file\":\"dream-00000.mcap\",\"episode\":0,\"start\":5,\"len\":20}]')",
            [format!("q{i:06}")],
        )
        .expect("insert");
    }
    n as f64 / t0.elapsed().as_secs_f64()
}

fn main() {
    let arch_name = std::env::var("BROKER_BENCH_ARCH").unwrap_or_else(|_| "quick".into());
    let arch = ArchConfig::preset(&arch_name).unwrap_or_else(ArchConfig::quick);
    let tmp = common::tmp("bench");
    let ckpt = tmp.path().join("wm");
    let hash = common::checkpoint_of(&ckpt, arch.clone());
    let dream = tmp.path().join("d");
    common::write_d_steps(&dream, 4, 1000, &arch, &hash);
    let f = common::Fixture { ckpt, dream, hash };
    // The reference before and after the broker's runs (the machine is shared: the two bound
    // the noise).
    let sql_before = sqlite_reference(tmp.path(), "ref-before.sqlite", 500);
    let n = 600;
    let sizes = Sizes {
        pairs: n,
        k: 20,
        episode_steps: 1000,
        ..Sizes::default()
    };
    let r = common::start_sized(
        &f,
        &tmp.path().join("store.sqlite"),
        Protocol::Drope,
        JustMode::Chuckc,
        &["first", "answers"],
        sizes,
    );
    let agent = ureq::AgentBuilder::new()
        .timeout(Duration::from_secs(30))
        .build();
    let url = r.url.clone();
    let next = |l: &str| -> Value {
        agent
            .get(&format!("{url}/api/labellers/{l}/next"))
            .call()
            .expect("next")
            .into_json()
            .expect("query")
    };

    // Time to first frame: next → both clips' frames, one query after the other (each answer
    // committed before the next query, as a person does).
    let mut ttff = Vec::new();
    let frames_n = 100;
    for _ in 0..frames_n {
        let t0 = Instant::now();
        let q = next("first");
        for c in q["clips"].as_array().expect("clips") {
            let r = agent
                .get(&format!("{url}{}", c["frames_url"].as_str().unwrap_or("")))
                .call()
                .expect("frames");
            let mut v = Vec::new();
            std::io::Read::read_to_end(&mut r.into_reader(), &mut v).expect("bytes");
            assert!(!v.is_empty());
        }
        ttff.push(t0.elapsed().as_secs_f64() * 1e3);
        agent
            .post(&format!("{url}/api/answers"))
            .send_json(
                json!({"labeller": "first", "query": q["id"], "protocol": "drope",
                              "answer": {"preference": "left"}}),
            )
            .expect("answer");
    }

    // Answers per second: the answer POST alone (queries fetched before), and next + answer.
    let ids: Vec<String> = r.broker.queries.iter().map(|q| q.id.clone()).collect();
    let t0 = Instant::now();
    for id in &ids[..300] {
        let rep = agent
            .post(&format!("{url}/api/answers"))
            .send_json(
                json!({"labeller": "answers", "query": id, "protocol": "drope",
                              "answer": {"preference": "equal"},
                              "events": [{"what": "preference", "ms": 1200}], "total_ms": 1500}),
            )
            .expect("answer");
        assert_eq!(rep.status(), 200);
    }
    let post_rate = 300.0 / t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let cycles = 200;
    for _ in 0..cycles {
        let q = next("answers");
        agent
            .post(&format!("{url}/api/answers"))
            .send_json(
                json!({"labeller": "answers", "query": q["id"], "protocol": "drope",
                              "answer": {"preference": "right"}}),
            )
            .expect("answer");
    }
    let cycle_rate = cycles as f64 / t0.elapsed().as_secs_f64();
    let sql_after = sqlite_reference(tmp.path(), "ref-after.sqlite", 500);

    println!(
        "feedback broker bench (world model {arch_name}, k = 20, {frames_n} pairs; tmp on {})",
        tmp.path().display()
    );
    println!("| measure | value |");
    println!("|---|---|");
    println!("| answers/s, POST + commit (300) | {post_rate:.0} |");
    println!("| answers/s, GET next + POST + commit ({cycles}) | {cycle_rate:.0} |");
    println!(
        "| reference: SQLite inserts/s, WAL + synchronous=FULL (500, before / after) | {sql_before:.0} / {sql_after:.0} |"
    );
    println!(
        "| time to first frame of a pair, p50 / p99 ms | {:.1} / {:.1} |",
        pct(&mut ttff, 0.5),
        pct(&mut ttff, 0.99)
    );
}
