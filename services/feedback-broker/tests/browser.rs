//! The labelling page in headless Chromium, answering each of the five protocols with key
//! presses only, and the stored μ checked against the paper's table (§5.4) cell by cell:
//! DROP ←/→, DROPe ←/↓/→, DROPJ y/n for each side then ←/↓/→ when both are safe, DROPJ with
//! several justifications 1-4 then ←/↓/→ (chuckc and chuckccar weights of the code), sparse
//! g/r/t; s skips (no label), space repeats (counted). The events' kinds are checked too.
//!
//! Needs `/usr/bin/chromium` and `/usr/bin/chromedriver` (Debian `chromium`,
//! `chromium-driver`; `DROPJ_CHROMIUM` / `DROPJ_CHROMEDRIVER` override the paths); when either
//! is missing the test fails under `CI=true` and skips with the reason otherwise.

mod common;

use std::time::{Duration, Instant};

use anyhow::{bail, ensure};
use common::*;
use dropj_feedback_broker::protocol::{JustMode, Protocol};
use fantoccini::Client;
use fantoccini::actions::{InputSource, KeyAction, KeyActions};
use fantoccini::key::Key;
use serde_json::Value;

const DEADLINE: Duration = Duration::from_secs(20);

async fn page(c: &Client) -> anyhow::Result<Value> {
    Ok(c.execute(
        "return {q: document.body.dataset.query || '', ready: document.body.dataset.ready || '', \
         stage: document.body.dataset.stage || '', done: document.body.dataset.done || '', \
         error: document.getElementById('error').textContent};",
        Vec::new(),
    )
    .await?)
}

async fn wait(c: &Client, what: &str, ok: impl Fn(&Value) -> bool) -> anyhow::Result<Value> {
    let t0 = Instant::now();
    loop {
        let p = page(c).await?;
        if ok(&p) {
            return Ok(p);
        }
        if t0.elapsed() > DEADLINE {
            bail!("{what}: not after {DEADLINE:?}; page {p}");
        }
        tokio::time::sleep(Duration::from_millis(30)).await;
    }
}

async fn press(c: &Client, k: char) -> anyhow::Result<()> {
    c.perform_actions(
        KeyActions::new("keyboard".into())
            .then(KeyAction::Down { value: k })
            .then(KeyAction::Up { value: k }),
    )
    .await?;
    Ok(())
}

/// Answers one query per key sequence; the last key of each sequence moves to the next query.
async fn answer_all(c: &Client, url: &str, seqs: &[Vec<char>]) -> anyhow::Result<()> {
    c.goto(&format!("{url}/?labeller=ann")).await?;
    for (i, seq) in seqs.iter().enumerate() {
        let p = wait(c, "query ready", |p| p["ready"] == "1").await?;
        let id = p["q"].clone();
        for (j, &k) in seq.iter().enumerate() {
            let before = page(c).await?;
            press(c, k).await?;
            if j + 1 < seq.len() {
                if k == 'y' || k == 'n' {
                    // A safety answer moves to the next question.
                    wait(c, "next question", |p| p["stage"] != before["stage"]).await?;
                } else {
                    // A justification, a repeat or a key the protocol ignores: no new stage.
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
            }
        }
        let last = i + 1 == seqs.len();
        wait(c, "next query", |p| {
            (p["q"] != id && p["ready"] == "1") || p["done"] == "1" || (last && p["q"] != id)
        })
        .await?;
        let p = page(c).await?;
        ensure!(p["error"] == "", "page error after query {i}: {p}");
    }
    Ok(())
}

struct Case {
    protocol: Protocol,
    mode: JustMode,
    seqs: Vec<Vec<char>>,
    /// μ per answered query (None: skipped), and for sparse the reward instead.
    want: Vec<Option<f64>>,
    /// The kinds of the events of the first answer.
    first_events: Vec<&'static str>,
}

fn cases() -> Vec<Case> {
    let (l, d, r) = (
        char::from(Key::Left),
        char::from(Key::Down),
        char::from(Key::Right),
    );
    vec![
        Case {
            protocol: Protocol::Drop,
            mode: JustMode::Chuckc,
            seqs: vec![vec![' ', l], vec![r], vec!['s'], vec![d, r]],
            // ↓ is no answer in DROP: the query stays until → (0.0).
            want: vec![Some(1.0), Some(0.0), None, Some(0.0)],
            first_events: vec!["repeat", "preference"],
        },
        Case {
            protocol: Protocol::Drope,
            mode: JustMode::Chuckc,
            seqs: vec![vec![l], vec![d], vec![r]],
            want: vec![Some(1.0), Some(0.5), Some(0.0)],
            first_events: vec!["preference"],
        },
        Case {
            protocol: Protocol::Dropj,
            mode: JustMode::Chuckc,
            seqs: vec![
                vec!['y', 'n'],
                vec!['n', 'y'],
                vec!['y', 'y', l],
                vec!['y', 'y', r],
                vec!['y', 'y', d],
                vec!['n', 'n'],
                vec!['s'],
            ],
            want: vec![
                Some(1.0),
                Some(0.0),
                Some(0.75),
                Some(0.25),
                Some(0.5),
                Some(0.5),
                None,
            ],
            first_events: vec!["left_safe", "right_safe"],
        },
        Case {
            protocol: Protocol::DropjMulti,
            mode: JustMode::Chuckc,
            seqs: vec![
                vec![l],
                vec![d],
                vec![r],
                vec!['2', l],
                vec!['2', d],
                vec!['2', r],
                vec!['3', l],
                vec!['3', d],
                vec!['3', r],
                // "4" (car) is not offered in chuckc: ignored, Default stays.
                vec!['4', r],
            ],
            want: vec![
                Some(0.75),
                Some(0.5),
                Some(0.25),
                Some(1.0),
                Some(0.5),
                Some(0.0),
                Some(1.0),
                Some(0.5),
                Some(0.0),
                Some(0.25),
            ],
            first_events: vec!["preference"],
        },
        Case {
            protocol: Protocol::DropjMulti,
            mode: JustMode::Chuckccar,
            seqs: vec![
                vec![l],
                vec![r],
                vec!['4', l],
                vec!['4', d],
                vec!['4', r],
                vec!['1', r],
            ],
            want: vec![
                Some(1.0),
                Some(0.0),
                Some(1.0),
                Some(0.5),
                Some(0.0),
                Some(0.0),
            ],
            first_events: vec!["preference"],
        },
        Case {
            protocol: Protocol::Sparse,
            mode: JustMode::Chuckc,
            seqs: vec![vec!['g'], vec!['r'], vec!['t'], vec!['s'], vec![' ', 't']],
            want: vec![Some(-1.0), Some(0.0), Some(10.0), None, Some(10.0)],
            first_events: vec!["label"],
        },
    ]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_protocol_answered_with_keys_gives_the_tables_mu() {
    let Some(browser) = dropj_tests::browser::headless_chromium("feedback browser").await else {
        return;
    };
    let tmp = tmp("browser");
    let f = fixture(tmp.path(), 3);
    let client = browser.client.clone();
    let mut failure = None;
    for (i, case) in cases().into_iter().enumerate() {
        let store = tmp.path().join(format!("store-{i}.sqlite"));
        let sizes = dropj_feedback_broker::queries::Sizes {
            pairs: 12,
            ..sizes()
        };
        let r = start_sized(&f, &store, case.protocol, case.mode, &["ann"], sizes);
        if let Err(e) = answer_all(&client, &r.url, &case.seqs).await {
            failure = Some(format!("{:?} {:?}: {e:#}", case.protocol, case.mode));
            break;
        }
        let answers = r.broker.with_store(|s| s.answers()).expect("answers");
        let got: Vec<Option<f64>> = answers
            .iter()
            .map(|a| {
                if a.a.skipped {
                    None
                } else if case.protocol == Protocol::Sparse {
                    a.a.reward.map(f64::from)
                } else {
                    a.a.mu
                }
            })
            .collect();
        println!("{:?} {:?}: stored {got:?}", case.protocol, case.mode);
        assert_eq!(got, case.want, "{:?} {:?}", case.protocol, case.mode);
        for (a, q) in answers.iter().zip(&r.broker.queries) {
            assert_eq!(a.a.query, q.id, "answered in queue order");
            assert!(a.a.total_ms > 0.0);
        }
        let kinds: Vec<&str> = answers[0]
            .a
            .events
            .iter()
            .map(|e| e.what.as_str())
            .collect();
        assert_eq!(kinds, case.first_events, "{:?}", case.protocol);
        if case.first_events.first() == Some(&"repeat") {
            assert_eq!(answers[0].a.repeats, 1);
        }
    }
    let closed = client.close().await;
    if let Some(f) = failure {
        panic!("{f}");
    }
    closed.expect("closing the browser session");
}
