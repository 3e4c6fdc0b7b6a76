//! Keyboard play in headless Chromium: starts `dropj-simulator play` on a free loopback port and
//! chromedriver, opens the page over the W3C WebDriver protocol (plain HTTP + JSON from std, no
//! client library), checks that the live view shows changing frames, holds ArrowUp through the
//! page for two seconds and checks on the play server's `/status` that the car gained speed and
//! the keys reached the env, then ends the browser session and both processes (drop guards,
//! also when an assertion fails).
//!
//! Needs `/usr/bin/chromium` and `/usr/bin/chromedriver` (Debian packages `chromium`,
//! `chromium-driver`; `DROPJ_CHROMIUM` / `DROPJ_CHROMEDRIVER` override the paths). When either
//! is missing the test prints why and returns. It does not test the page's looks.

use dropj_tests::{Kill, free_port};
use serde_json::{Value, json};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Deletes the WebDriver session (closes Chromium) when dropped.
struct Session {
    driver: String,
    id: String,
}
impl Drop for Session {
    fn drop(&mut self) {
        let _ = http(
            &self.driver,
            "DELETE",
            &format!("/session/{}", self.id),
            None,
        );
    }
}

/// One HTTP/1.1 request with `Connection: close`; returns (status code, body).
fn http(
    addr: &str,
    method: &str,
    path: &str,
    body: Option<&Value>,
) -> std::io::Result<(u16, Vec<u8>)> {
    let mut s = TcpStream::connect(addr)?;
    s.set_read_timeout(Some(Duration::from_secs(30)))?;
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json; charset=utf-8\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes())?;
    // chromedriver keeps the connection open: read the header, then Content-Length bytes
    // (or chunks, or to the end when neither is given).
    let mut r = BufReader::new(s);
    let mut head = String::new();
    loop {
        let mut l = String::new();
        if r.read_line(&mut l)? == 0 || l == "\r\n" {
            break;
        }
        head.push_str(&l);
    }
    let code = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let lower = head.to_ascii_lowercase();
    let length = lower
        .lines()
        .find_map(|l| l.strip_prefix("content-length:"))
        .and_then(|v| v.trim().parse::<usize>().ok());
    let mut payload = Vec::new();
    if let Some(n) = length {
        payload.resize(n, 0);
        r.read_exact(&mut payload)?;
    } else if lower.contains("transfer-encoding: chunked") {
        loop {
            let mut l = String::new();
            r.read_line(&mut l)?;
            let n = usize::from_str_radix(l.trim(), 16).unwrap_or(0);
            if n == 0 {
                break;
            }
            let mut chunk = vec![0u8; n + 2];
            r.read_exact(&mut chunk)?;
            payload.extend_from_slice(&chunk[..n]);
        }
    } else {
        r.read_to_end(&mut payload)?;
    }
    Ok((code, payload))
}

/// A WebDriver command; returns the `value` of the reply.
fn wd(driver: &str, method: &str, path: &str, body: Option<Value>) -> Value {
    let (code, bytes) = http(driver, method, path, body.as_ref()).expect("webdriver request");
    let v: Value = serde_json::from_slice(&bytes).expect("webdriver json");
    assert_eq!(code, 200, "{method} {path}: {v}");
    v["value"].clone()
}

/// Draws the live `<img>` onto a canvas and returns (width, hash of its pixels).
const FRAME_HASH_JS: &str = "const v=document.getElementById('v');\
 if(!v.complete||!v.naturalWidth) return [0,0];\
 const c=document.createElement('canvas'); c.width=v.naturalWidth; c.height=v.naturalHeight;\
 const g=c.getContext('2d'); g.drawImage(v,0,0);\
 const d=g.getImageData(0,0,c.width,c.height).data; let h=0;\
 for(let i=0;i<d.length;i+=5){h=(Math.imul(h,31)+d[i])|0;} return [c.width,h];";

fn frame_hash(driver: &str, sid: &str) -> (i64, i64) {
    let v = wd(
        driver,
        "POST",
        &format!("/session/{sid}/execute/sync"),
        Some(json!({"script": FRAME_HASH_JS, "args": []})),
    );
    (v[0].as_i64().unwrap_or(0), v[1].as_i64().unwrap_or(0))
}

/// `name value` pairs of the play server's `/status` line.
fn status(play: &str) -> Vec<(String, String)> {
    let text = status_text(play);
    let words: Vec<&str> = text.split_whitespace().collect();
    words
        .chunks(2)
        .filter(|c| c.len() == 2)
        .map(|c| (c[0].to_string(), c[1].to_string()))
        .collect()
}

/// The play server's `/status` line (it closes right after answering: retried on a reset).
fn status_text(play: &str) -> String {
    let mut last = None;
    for _ in 0..5 {
        match http(play, "GET", "/status", None) {
            Ok((_, body)) => return String::from_utf8_lossy(&body).to_string(),
            Err(e) => last = Some(e),
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("GET /status: {last:?}");
}

fn status_num(play: &str, name: &str) -> f64 {
    status(play)
        .iter()
        .find(|(k, _)| k == name)
        .and_then(|(_, v)| v.parse().ok())
        .unwrap_or(f64::NAN)
}

#[test]
fn arrow_up_in_headless_chromium_drives_the_car() {
    let chromium = std::env::var("DROPJ_CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    let chromedriver =
        std::env::var("DROPJ_CHROMEDRIVER").unwrap_or_else(|_| "/usr/bin/chromedriver".into());
    for p in [&chromium, &chromedriver] {
        if !std::path::Path::new(p).exists() {
            println!("SKIPPED: {p} not found (apt-get install -y chromium chromium-driver)");
            return;
        }
    }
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

    let port = free_port();
    let driver = format!("127.0.0.1:{port}");
    let _chromedriver = Kill(
        Command::new(&chromedriver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start chromedriver"),
    );
    let t0 = Instant::now();
    while http(&driver, "GET", "/status", None).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "chromedriver did not start"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let caps = json!({"capabilities": {"alwaysMatch": {
        "browserName": "chrome",
        "goog:chromeOptions": {
            "binary": chromium,
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu",
                     "--disable-dev-shm-usage", "--disable-breakpad",
                     "--disable-crash-reporter", "--window-size=800,700"]
        }
    }}});
    let v = wd(&driver, "POST", "/session", Some(caps));
    let sid = v["sessionId"].as_str().expect("session id").to_string();
    let session = Session {
        driver: driver.clone(),
        id: sid.clone(),
    };
    wd(
        &driver,
        "POST",
        &format!("/session/{sid}/url"),
        Some(json!({ "url": url })),
    );

    // The live view: a 512-px image that keeps loading.
    let t0 = Instant::now();
    let first = loop {
        let h = frame_hash(&driver, &sid);
        if h.0 > 0 {
            break h;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the page never showed a frame"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    assert_eq!(first.0, 512, "view width");
    let speed0 = status_num(&play, "speed_mps");
    let step0 = status_num(&play, "step");

    // Hold ArrowUp (WebDriver key U+E013) in the page for two seconds.
    let key = |kind: &str| {
        wd(
            &driver,
            "POST",
            &format!("/session/{sid}/actions"),
            Some(json!({"actions": [{"type": "key", "id": "keyboard",
                "actions": [{"type": kind, "value": "\u{E013}"}]}]})),
        )
    };
    key("keyDown");
    let mut hashes = vec![first.1];
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(2) {
        std::thread::sleep(Duration::from_millis(250));
        hashes.push(frame_hash(&driver, &sid).1);
    }
    let speed = status_num(&play, "speed_mps");
    let step = status_num(&play, "step");
    let held_status = status_text(&play);
    key("keyUp");
    let samples = hashes.len();
    hashes.dedup();
    println!(
        "browser play: speed {speed0:.2} -> {speed:.2} units/s, steps {step0} -> {step}, {} distinct frames in {samples} samples; {held_status}",
        hashes.len()
    );
    assert!(step > step0, "the env stopped stepping ({step0} -> {step})");
    assert!(
        hashes.len() >= 4,
        "the live view barely changed: {hashes:?}"
    );
    assert!(
        speed > 5.0 && speed > speed0,
        "ArrowUp did not drive the car: speed {speed0} -> {speed}"
    );
    assert!(
        held_status.contains("gas: 1.0"),
        "the env's action while ArrowUp was held: {held_status}"
    );
    drop(session);
}
