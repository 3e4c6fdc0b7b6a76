//! Key → frame latency through the dream-play page, measured by the page itself in headless
//! Chromium: `dropj-dream-play play` runs at `--rate 50` (the issue's sustained rate), the bench
//! presses and releases arrow keys through WebDriver (`fantoccini`) for ~20 s, and the page
//! records, for each key press, the time from its `keydown` to the first drawn frame of a step
//! taken after it, i.e. the first frame the key's action can have changed
//! (`window.dream.latencies`, `performance.now()` in the page). Also the step rate the session
//! sustained meanwhile (steps in the status the page received over wall time).
//!
//! Needs a trained checkpoint and real recordings for the start states: `runs/demo/wm` and
//! `runs/demo/data/cr` (what `make demo` writes), or `DROPJ_BENCH_WM` / `DROPJ_BENCH_REC`; and
//! Debian's chromium + chromedriver (`scripts/test-deps.sh`). Without them it prints "not
//! measured" with the reason.
//! `cargo bench -p dropj-dream-play --bench page`

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use dropj_tests::Kill;
use fantoccini::Client;
use fantoccini::actions::{InputSource, KeyAction, KeyActions};
use fantoccini::key::Key;
use serde_json::Value;

const RATE: f64 = 50.0;
const PRESSES: usize = 200;

fn pct(v: &[f64], p: usize) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[(v.len() * p / 100).min(v.len() - 1)]
}

async fn key(client: &Client, k: Key, down: bool) -> anyhow::Result<()> {
    let value = char::from(k);
    let action = if down {
        KeyAction::Down { value }
    } else {
        KeyAction::Up { value }
    };
    client
        .perform_actions(KeyActions::new("keyboard".into()).then(action))
        .await?;
    Ok(())
}

async fn status(client: &Client) -> anyhow::Result<Value> {
    Ok(client
        .execute("return window.dream.status;", Vec::new())
        .await?)
}

async fn measure(client: &Client, url: &str) -> anyhow::Result<(Vec<f64>, f64, f64)> {
    client.goto(url).await?;
    let t0 = Instant::now();
    loop {
        let s = status(client).await?;
        if s["step"].as_u64() > Some(5) {
            break;
        }
        anyhow::ensure!(
            t0.elapsed() < Duration::from_secs(30),
            "no frame after 30 s"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let s0 = status(client).await?["step"].as_f64().unwrap_or(0.0);
    let start = Instant::now();
    for i in 0..PRESSES {
        let k = [Key::Left, Key::Right, Key::Up, Key::Down][i % 4];
        key(client, k, true).await?;
        tokio::time::sleep(Duration::from_millis(60)).await;
        key(client, k, false).await?;
        tokio::time::sleep(Duration::from_millis(40)).await;
    }
    let s1 = status(client).await?["step"].as_f64().unwrap_or(0.0);
    let wall = start.elapsed().as_secs_f64();
    let lat: Vec<f64> = serde_json::from_value(
        client
            .execute("return window.dream.latencies;", Vec::new())
            .await?,
    )?;
    anyhow::ensure!(!lat.is_empty(), "the page recorded no latency");
    Ok((lat, (s1 - s0) / wall, wall))
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let wm = std::env::var_os("DROPJ_BENCH_WM")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("runs/demo/wm"));
    let rec = std::env::var_os("DROPJ_BENCH_REC")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("runs/demo/data/cr"));
    println!(
        "Dream play in the browser: key → first frame stepped with it (ms, the page's clock), --rate {RATE}"
    );
    println!();
    if !wm.join("world-model.json").exists() || !rec.exists() {
        println!(
            "not measured: needs a checkpoint ({}) and recordings ({}); `make demo` writes both",
            wm.display(),
            rec.display()
        );
        return;
    }
    let Some(browser) = dropj_tests::browser::headless_chromium("dream page bench").await else {
        println!("not measured: headless chromium + chromedriver missing (scripts/test-deps.sh)");
        return;
    };
    let out = tempfile::tempdir().expect("temp dir");
    let mut play = Kill(
        Command::new(env!("CARGO_BIN_EXE_dropj-dream-play"))
            .args(["play", "--checkpoint"])
            .arg(&wm)
            .arg("--recordings")
            .arg(&rec)
            .arg("--out")
            .arg(out.path())
            .args([
                "--port",
                "0",
                "--rate",
                "50",
                "--episodes",
                "1",
                "--steps",
                "5000",
            ])
            .args(["--labeller", "bench"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start dropj-dream-play play"),
    );
    let Some(stdout) = play.0.stdout.take() else {
        println!("not measured: no stdout from dropj-dream-play");
        return;
    };
    // Kept open to the end: a closed pipe would end the session's later prints.
    let mut lines = BufReader::new(stdout).lines();
    let url = lines.by_ref().map_while(Result::ok).find_map(|l| {
        l.split_whitespace()
            .find(|w| w.starts_with("http://"))
            .map(str::to_string)
    });
    let Some(url) = url else {
        println!("not measured: dropj-dream-play printed no address");
        return;
    };
    let client = browser.client.clone();
    let result = measure(&client, &url).await;
    let _ = client.close().await;
    drop(lines);
    match result {
        Ok((lat, rate, wall)) => {
            println!("| what | n | p50 ms | p99 ms | max ms | goal |");
            println!("|---|---|---|---|---|---|");
            println!(
                "| key → first frame stepped with it, quick model in a {wall:.0}-s session | {} | {:.1} | {:.1} | {:.1} | p99 < 20 |",
                lat.len(),
                pct(&lat, 50),
                pct(&lat, 99),
                pct(&lat, 100)
            );
            println!();
            println!(
                "steps/s sustained while keys were pressed: {rate:.1} (set {RATE}; goal 50 on 2 cores)"
            );
            println!(
                "(the frame period at {RATE} steps/s is {:.0} ms: a key that changes the action is stepped at once, or half a period before the next tick at the earliest, so it waits at most half a period; the in-process step + decode is the `dream` bench, PyTorch's dream step the world-model bench's `dream_step_repo` row)",
                1e3 / RATE
            );
        }
        Err(e) => println!("not measured: {e:#}"),
    }
}
