//! Headless Chromium for the page tests, started one way for every page (the simulator's
//! keyboard play, dream play, the coming feedback pages): Debian's chromium driven by its
//! chromedriver through `fantoccini`, on loopback, with a fresh profile and Chromium's network
//! features off (this machine's network is closed). A missing browser skips the test on a
//! laptop and fails it under `CI=true` ([`crate::skip_unless_ci`]).

use crate::{Kill, free_port, skip_unless_ci};
use fantoccini::{Client, ClientBuilder};
use hyper_util::client::legacy::connect::HttpConnector;
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// How long chromedriver may take to listen.
const DRIVER_DEADLINE: Duration = Duration::from_secs(20);

/// A WebDriver session in headless Chromium; the driver and the profile go when it drops.
pub struct Browser {
    /// The session.
    pub client: Client,
    _driver: Kill,
    _profile: tempfile::TempDir,
}

/// `var`'s path, or `default`, when it exists; otherwise the skip (or, under CI, the failure).
fn tool(test: &str, var: &str, default: &str) -> Option<String> {
    let path = std::env::var(var).unwrap_or_else(|_| default.into());
    if std::path::Path::new(&path).exists() {
        return Some(path);
    }
    skip_unless_ci(
        test,
        &format!("{path} (or set {var})"),
        "apt-get install -y chromium chromium-driver",
    );
    None
}

/// Starts chromedriver and a headless Chromium session, or `None` (after saying why) when
/// they are not installed and `CI` is not `true`. Paths: `DROPJ_CHROMIUM`
/// (`/usr/bin/chromium`), `DROPJ_CHROMEDRIVER` (`/usr/bin/chromedriver`).
pub async fn headless_chromium(test: &str) -> Option<Browser> {
    let chromium = tool(test, "DROPJ_CHROMIUM", "/usr/bin/chromium")?;
    let chromedriver = tool(test, "DROPJ_CHROMEDRIVER", "/usr/bin/chromedriver")?;
    let port = free_port();
    let driver = Kill(
        Command::new(&chromedriver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start chromedriver"),
    );
    let t0 = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t0.elapsed() < DRIVER_DEADLINE,
            "chromedriver did not listen in {DRIVER_DEADLINE:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let profile = tempfile::tempdir().expect("a fresh Chromium profile folder");
    let caps = serde_json::json!({
        "browserName": "chrome",
        "goog:chromeOptions": {
            "binary": chromium,
            "args": ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                     "--no-first-run", "--disable-background-networking",
                     "--disable-component-update", "--disable-sync",
                     "--disable-dev-shm-usage", "--window-size=800,700",
                     format!("--user-data-dir={}", profile.path().display())]
        }
    });
    let serde_json::Value::Object(caps) = caps else {
        unreachable!("a JSON object literal")
    };
    let client = ClientBuilder::new(HttpConnector::new())
        .capabilities(caps)
        .connect(&format!("http://127.0.0.1:{port}"))
        .await
        .expect("a WebDriver session in headless Chromium");
    Some(Browser {
        client,
        _driver: driver,
        _profile: profile,
    })
}
