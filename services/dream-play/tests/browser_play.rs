//! Dream play in headless Chromium: starts `dropj-dream-play play` on a free loopback port with
//! the tiny test world model, opens the page through the `fantoccini` WebDriver client, holds
//! ArrowUp and then ArrowUp + ArrowLeft, and checks that the page shows changing frames, that
//! the status the page received says the keys arrived, that a second socket's garbage, unknown
//! keys and a flood are counted and ignored while the dream goes on, and that the step count
//! matches rate × time within 5 %. The session is then stopped with SIGINT and D is read back:
//! the recorded actions are exactly the keys' (gas 1 while Up was held, steer −1 while Left
//! was), on the key map's values.
//!
//! Needs `/usr/bin/chromium` and `/usr/bin/chromedriver` (Debian `chromium`,
//! `chromium-driver`; `DROPJ_CHROMIUM` / `DROPJ_CHROMEDRIVER` override the paths); when either
//! is missing the test fails under `CI=true` and skips with the reason otherwise.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, ensure};
use dropj_dataset::Dataset;
use dropj_tests::Kill;
use fantoccini::Client;
use fantoccini::actions::{InputSource, KeyAction, KeyActions};
use fantoccini::key::Key;
use serde_json::{Value, json};

const DEADLINE: Duration = Duration::from_secs(20);
const POLL: Duration = Duration::from_millis(50);
const RATE: f64 = 33.0;

async fn page(client: &Client) -> anyhow::Result<Value> {
    Ok(client
        .execute(
            "return {frames: window.dream.frames, sum: window.dream.sum, status: window.dream.status};",
            Vec::new(),
        )
        .await?)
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

/// Polls the page until `want(status)` holds; returns the page state then.
async fn wait_for(
    client: &Client,
    what: &str,
    want: impl Fn(&Value) -> bool,
    sums: &mut Vec<i64>,
) -> anyhow::Result<Value> {
    let t0 = Instant::now();
    loop {
        let p = page(client).await?;
        if let Some(s) = p["sum"].as_i64()
            && sums.last() != Some(&s)
        {
            sums.push(s);
        }
        if want(&p["status"]) {
            return Ok(p);
        }
        if t0.elapsed() > DEADLINE {
            bail!("{what}: not after {DEADLINE:?}; page state {p}");
        }
        tokio::time::sleep(POLL).await;
    }
}

fn step_of(p: &Value) -> f64 {
    p["status"]["step"].as_f64().unwrap_or(-1.0)
}

async fn drive(client: &Client, url: &str) -> anyhow::Result<()> {
    client.goto(url).await?;
    let mut sums = Vec::new();
    wait_for(
        client,
        "first frame",
        |s| s["step"].as_u64() > Some(0),
        &mut sums,
    )
    .await?;

    key(client, Key::Up, true).await?;
    let p0 = wait_for(client, "gas from ArrowUp", |s| s["gas"] == 1.0, &mut sums).await?;
    let t0 = Instant::now();
    let s0 = step_of(&p0);
    // Hold Up for ~1.5 s, then add Left for ~1.5 s.
    let until = |secs: f64| move |s: &Value| s["step"].as_f64().unwrap_or(0.0) >= s0 + secs * RATE;
    wait_for(client, "1.5 s of ArrowUp", until(1.5), &mut sums).await?;
    key(client, Key::Left, true).await?;
    wait_for(
        client,
        "steer from ArrowLeft",
        |s| s["steer"] == -1.0,
        &mut sums,
    )
    .await?;
    wait_for(client, "1.5 s of ArrowLeft", until(3.0), &mut sums).await?;

    // A second socket: garbage, unknown keys, binary, a flood, then it goes away mid-episode.
    let bad: Value = client
        .execute(
            "const w=new WebSocket('ws://'+location.host+'/ws'); await new Promise(r=>w.onopen=r);\
             w.send('not json'); w.send('{\"t\":\"key\",\"k\":\"KeyQ\",\"d\":1}');\
             w.send(new Uint8Array([1,2,3])); for(let i=0;i<3000;i++) w.send('{\"t\":\"nope\"}');\
             await new Promise(r=>setTimeout(r,300)); w.close(); return 1;",
            Vec::new(),
        )
        .await?;
    ensure!(bad == json!(1), "second socket script: {bad}");
    let p1 = wait_for(
        client,
        "bad input counted",
        |s| s["ignored"].as_u64() >= Some(3003),
        &mut sums,
    )
    .await?;
    let t1 = Instant::now();
    let s1 = step_of(&p1);
    ensure!(
        p1["status"]["paused"] == false,
        "the dream must go on: {p1}"
    );
    key(client, Key::Left, false).await?;
    key(client, Key::Up, false).await?;
    wait_for(
        client,
        "keys released",
        |s| s["gas"] == 0.0 && s["steer"] == 0.0,
        &mut sums,
    )
    .await?;

    let rate = (s1 - s0) / (t1 - t0).as_secs_f64();
    println!(
        "dream browser play: {} steps in {:.2} s = {rate:.1} steps/s (set {RATE}); {} distinct \
         frames shown",
        s1 - s0,
        (t1 - t0).as_secs_f64(),
        sums.len()
    );
    ensure!(
        (rate - RATE).abs() <= 0.05 * RATE,
        "step rate {rate:.1}/s, want {RATE} ± 5 %"
    );
    ensure!(
        sums.len() >= 10,
        "frames barely changed: {} distinct",
        sums.len()
    );
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn arrow_keys_in_headless_chromium_drive_the_dream_and_land_in_d() {
    let Some(browser) = dropj_tests::browser::headless_chromium("dream browser_play").await else {
        return;
    };
    let ckpt = common::checkpoint();
    let tmp = common::tmp("browser");
    let dir = tmp.path();
    let rec = dir.join("real.mcap");
    common::write_recording(&rec, 1, 60, 4);
    let out = dir.join("d");
    let mut play = Kill(
        Command::new(env!("CARGO_BIN_EXE_dropj-dream-play"))
            .args(["play", "--checkpoint"])
            .arg(&ckpt)
            .arg("--recordings")
            .arg(&rec)
            .arg("--out")
            .arg(&out)
            .args([
                "--port",
                "0",
                "--rate",
                "33",
                "--episodes",
                "2",
                "--labeller",
                "test",
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start dropj-dream-play play"),
    );
    let mut lines = BufReader::new(play.0.stdout.take().expect("stdout")).lines();
    let url = loop {
        let line = lines
            .next()
            .expect("dream play printed its address")
            .expect("stdout line");
        if let Some(u) = line.split_whitespace().find(|w| w.starts_with("http://")) {
            break u.to_string();
        }
    };

    let client = browser.client.clone();
    let outcome = drive(&client, &url).await;
    let closed = client.close().await;
    if let Err(e) = outcome {
        panic!("{e:#}");
    }
    closed.expect("closing the browser session");

    // Stop like Ctrl-C: the open episode is written as aborted and the file closed.
    let pid = play.0.id().to_string();
    let st = Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .expect("kill -INT");
    assert!(st.success());
    let t0 = Instant::now();
    while play.0.try_wait().expect("wait").is_none() {
        assert!(t0.elapsed() < DEADLINE, "dream play did not stop on SIGINT");
        tokio::time::sleep(POLL).await;
    }
    let ds = Dataset::open(std::slice::from_ref(&out)).expect("D opens");
    assert_eq!(ds.episodes().len(), 1, "skipped: {:?}", ds.skipped());
    let ep = ds.load(&ds.episodes()[0]).expect("episode loads");
    assert_eq!(ds.episodes()[0].end_reason, "aborted");
    let up = ep
        .actions
        .iter()
        .filter(|a| a.gas == 1.0 && a.steer == 0.0)
        .count();
    let up_left = ep
        .actions
        .iter()
        .filter(|a| a.gas == 1.0 && a.steer == -1.0)
        .count();
    println!(
        "D: {} steps, {up} with Up only, {up_left} with Up + Left",
        ep.actions.len()
    );
    assert!(up as f64 >= 1.4 * RATE, "Up-only steps {up}");
    assert!(up_left as f64 >= 1.4 * RATE, "Up+Left steps {up_left}");
    assert!(
        ep.actions.iter().all(|a| a.brake == 0.0 && a.steer != 1.0),
        "no key gave brake or right steer"
    );
    // Up is pressed before Left and released after it: the recorded sequence says so.
    let first_left = ep
        .actions
        .iter()
        .position(|a| a.steer == -1.0)
        .expect("left");
    let first_up = ep.actions.iter().position(|a| a.gas == 1.0).expect("up");
    assert!(first_up < first_left);
}
