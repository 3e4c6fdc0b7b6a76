//! Keyboard play in headless Chromium: starts `dropj-simulator play` on a free loopback port and
//! chromedriver, opens the page through the `fantoccini` WebDriver client, waits for the live
//! view to show frames, holds ArrowUp in the page until the play server's `/status` shows the
//! key reached the env (gas 1.00) and the car drove (speed > 5 units/s) while the view kept
//! changing, releases it and waits for gas 0.00. Every wait polls its observable fact against a
//! deadline; nothing sleeps in place of "it happened". The browser session is closed on every
//! outcome and both processes are ended by drop guards.
//!
//! Needs `/usr/bin/chromium` and `/usr/bin/chromedriver` (Debian packages `chromium`,
//! `chromium-driver`; `DROPJ_CHROMIUM` / `DROPJ_CHROMEDRIVER` override the paths). When either
//! is missing the test fails under `CI=true` and skips with the reason otherwise. It does not
//! test the page's looks.

use anyhow::{Context, bail, ensure};
use dropj_tests::Kill;
use fantoccini::Client;
use fantoccini::actions::{InputSource, KeyAction, KeyActions};
use fantoccini::key::Key;
use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// How long any one awaited fact may take.
const DEADLINE: Duration = Duration::from_secs(20);
/// Between two looks at a fact that has not happened yet.
const POLL: Duration = Duration::from_millis(100);

/// Draws the live `<img>` onto a canvas and returns [width, hash of its pixels].
const FRAME_HASH_JS: &str = "const v=document.getElementById('v');\
 if(!v.complete||!v.naturalWidth) return [0,0];\
 const c=document.createElement('canvas'); c.width=v.naturalWidth; c.height=v.naturalHeight;\
 const g=c.getContext('2d'); g.drawImage(v,0,0);\
 const d=g.getImageData(0,0,c.width,c.height).data; let h=0;\
 for(let i=0;i<d.length;i+=5){h=(Math.imul(h,31)+d[i])|0;} return [c.width,h];";

/// `GET /status` of the play server (it answers and closes the connection).
fn status_text(play: &str) -> anyhow::Result<String> {
    // A reset while reading (the server closing its end of a `Connection: close` exchange
    // early) is retried; the status is read again, it is not a failure of the page.
    let mut last = None;
    for _ in 0..3 {
        match status_once(play) {
            Ok(t) => return Ok(t),
            Err(e) => last = Some(e),
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Err(last.unwrap_or_else(|| anyhow::anyhow!("GET /status failed")))
}

fn status_once(play: &str) -> anyhow::Result<String> {
    let mut s = TcpStream::connect(play).with_context(|| format!("connecting to {play}"))?;
    s.set_read_timeout(Some(Duration::from_secs(5)))?;
    write!(
        s,
        "GET /status HTTP/1.1\r\nHost: {play}\r\nConnection: close\r\n\r\n"
    )?;
    let mut reply = String::new();
    s.read_to_string(&mut reply)
        .with_context(|| format!("reading GET /status from {play}"))?;
    let (head, body) = reply
        .split_once("\r\n\r\n")
        .with_context(|| format!("no HTTP header end in {reply:?}"))?;
    ensure!(head.starts_with("HTTP/1.1 200"), "GET /status: {head}");
    Ok(body.to_string())
}

/// One `/status` line as `name value` pairs.
#[derive(Debug)]
struct Status(Vec<(String, String)>);

impl Status {
    fn get(play: &str) -> anyhow::Result<Status> {
        let text = status_text(play)?;
        let words: Vec<&str> = text.split_whitespace().collect();
        Ok(Status(
            words
                .chunks_exact(2)
                .map(|c| (c[0].to_string(), c[1].to_string()))
                .collect(),
        ))
    }
    fn num(&self, name: &str) -> anyhow::Result<f64> {
        let (_, v) = self
            .0
            .iter()
            .find(|(k, _)| k == name)
            .with_context(|| format!("no `{name}` in /status {:?}", self.0))?;
        v.parse()
            .with_context(|| format!("`{name} {v}` in /status is not a number"))
    }
}

/// (width, pixel hash) of the frame the page shows now; width 0 before the first frame.
async fn frame_hash(client: &Client) -> anyhow::Result<(i64, i64)> {
    let v: Value = client.execute(FRAME_HASH_JS, Vec::new()).await?;
    Ok((v[0].as_i64().unwrap_or(0), v[1].as_i64().unwrap_or(0)))
}

/// Presses (`down`) or releases ArrowUp in the page.
async fn arrow_up(client: &Client, down: bool) -> anyhow::Result<()> {
    let value = char::from(Key::Up);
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

/// What the test checks, in the open browser session; an `Err` fails it after the session is
/// closed.
async fn drive(client: &Client, url: &str, play: &str) -> anyhow::Result<()> {
    client.goto(url).await?;

    // The live view: a 512-px image that keeps loading.
    let t0 = Instant::now();
    let first = loop {
        let h = frame_hash(client).await?;
        if h.0 > 0 {
            break h;
        }
        ensure!(
            t0.elapsed() < DEADLINE,
            "the page showed no frame in {DEADLINE:?}"
        );
        tokio::time::sleep(POLL).await;
    };
    ensure!(first.0 == 512, "view width {} (expected 512)", first.0);
    let before = Status::get(play)?;
    let (speed0, step0) = (before.num("speed_mps")?, before.num("step")?);

    // Hold ArrowUp until the env has the gas, the car drives and the view has changed.
    arrow_up(client, true).await?;
    let mut hashes = vec![first.1];
    let t0 = Instant::now();
    let held = loop {
        let h = frame_hash(client).await?.1;
        if hashes.last() != Some(&h) {
            hashes.push(h);
        }
        let s = Status::get(play)?;
        let (gas, speed, step) = (s.num("gas")?, s.num("speed_mps")?, s.num("step")?);
        if gas == 1.0 && speed > 5.0 && speed > speed0 && step > step0 && hashes.len() >= 4 {
            break s;
        }
        if t0.elapsed() > DEADLINE {
            bail!(
                "after {DEADLINE:?} with ArrowUp held: gas {gas}, speed {speed0} -> {speed} \
                 units/s, step {step0} -> {step}, {} distinct frames (want gas 1, speed > 5, \
                 stepping, >= 4 frames)",
                hashes.len()
            );
        }
        tokio::time::sleep(POLL).await;
    };
    let held_after = t0.elapsed();

    // Releasing the key takes the gas off again.
    arrow_up(client, false).await?;
    let t1 = Instant::now();
    loop {
        let gas = Status::get(play)?.num("gas")?;
        if gas == 0.0 {
            break;
        }
        ensure!(
            t1.elapsed() < DEADLINE,
            "gas still {gas} {DEADLINE:?} after ArrowUp was released"
        );
        tokio::time::sleep(POLL).await;
    }
    println!(
        "browser play: speed {speed0:.2} -> {:.2} units/s and {} distinct frames after {held_after:.1?} \
         of ArrowUp; /status then: {:?}",
        held.num("speed_mps")?,
        hashes.len(),
        held.0
    );
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn arrow_up_in_headless_chromium_drives_the_car() {
    let Some(browser) = dropj_tests::browser::headless_chromium("browser_play").await else {
        return;
    };
    // The play server on a free loopback port (it prints the address it bound).
    let mut sim = Kill(
        Command::new(env!("CARGO_BIN_EXE_dropj-simulator"))
            .args([
                "play",
                "--env",
                "cr",
                "--bind",
                "127.0.0.1:0",
                "--seed",
                "3",
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start dropj-simulator play"),
    );
    let mut line = String::new();
    BufReader::new(sim.0.stdout.take().expect("stdout"))
        .read_line(&mut line)
        .expect("read the play address");
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .unwrap_or_else(|| panic!("no address in {line:?}"))
        .to_string();
    let play = url.trim_start_matches("http://").to_string();

    let client = browser.client.clone();
    let outcome = drive(&client, &url, &play).await;
    let closed = client.close().await;
    if let Err(e) = outcome {
        panic!("{e:#}");
    }
    closed.expect("closing the browser session");
}
