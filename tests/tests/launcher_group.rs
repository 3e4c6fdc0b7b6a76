//! `dropj up` end to end: a two-process group on loopback comes alive, exchanges typed messages in
//! both directions, survives a SIGKILL of one process (restarted by the launcher), and shuts
//! down on SIGTERM with no process left behind.

use dropj_bus::config::peer_config;
use dropj_protocol::msg::ServiceStatus;
use dropj_tests::{bin, free_port};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

async fn statuses(session: &zenoh::Session, group: &str) -> Vec<ServiceStatus> {
    dropj_bus::status_of_all(session, Some(group), Duration::from_millis(500))
        .await
        .unwrap_or_default()
}

async fn wait_for<F: Fn(&[ServiceStatus]) -> bool>(
    session: &zenoh::Session,
    group: &str,
    what: &str,
    timeout: Duration,
    ok: F,
) -> Vec<ServiceStatus> {
    let deadline = Instant::now() + timeout;
    loop {
        let st = statuses(session, group).await;
        if ok(&st) {
            return st;
        }
        assert!(
            Instant::now() < deadline,
            "timed out waiting for {what}; last status: {st:#?}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Ends `dropj up` (and so its group) even when an assertion fails: SIGTERM, then SIGKILL.
struct UpGuard(std::process::Child);

impl Drop for UpGuard {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_some() {
            return;
        }
        let _ = kill(Pid::from_raw(self.0.id() as i32), Signal::SIGTERM);
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if self.0.try_wait().ok().flatten().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn pid_alive(pid: u32) -> bool {
    kill(Pid::from_raw(pid as i32), None).is_ok()
        && !std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .map(|s| {
                s.rsplit(')')
                    .next()
                    .is_some_and(|r| r.trim_start().starts_with('Z'))
            })
            .unwrap_or(false)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn group_comes_up_talks_restarts_and_stops_cleanly() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let dir = std::env::temp_dir().join(format!("dropj-launcher-test-{port}"));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let group_file = dir.join("pair.toml");
    std::fs::write(
        &group_file,
        format!(
            r#"
[group]
name = "pair"
endpoint = "{endpoint}"
stop_timeout_secs = 3
max_restarts = 3

[[process]]
instance = "pong"
service = "ping"
binary = "{ping}"
args = ["serve"]
inputs = {{ ping = "probe/ping" }}

[[process]]
instance = "probe"
service = "ping"
binary = "{ping}"
args = ["probe", "--rate-hz", "50"]
depends_on = ["pong"]
inputs = {{ pong = "pong/pong" }}
"#,
            ping = bin("dropj-ping").display()
        ),
    )
    .expect("write group file");

    let mut up = UpGuard(
        Command::new(bin("dropj"))
            .arg("up")
            .arg(&group_file)
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start dropj up"),
    );

    let session = zenoh::open(
        peer_config(&["tcp/127.0.0.1:0".into()], std::slice::from_ref(&endpoint)).expect("cfg"),
    )
    .await
    .expect("open test session");

    // Both alive, and messages flow both ways: the responder receives pings, the prober pongs.
    let st = wait_for(
        &session,
        "pair",
        "both processes exchanging messages",
        Duration::from_secs(60),
        |st| st.len() == 2 && st.iter().all(|s| s.received > 5),
    )
    .await;
    let pong_pid = st.iter().find(|s| s.instance == "pong").expect("pong").pid;
    let probe_pid = st
        .iter()
        .find(|s| s.instance == "probe")
        .expect("probe")
        .pid;
    assert!(st.iter().all(|s| s.malformed == 0), "{st:#?}");

    // SIGKILL the responder; the launcher restarts it and traffic resumes.
    kill(Pid::from_raw(pong_pid as i32), Signal::SIGKILL).expect("kill pong");
    let st = wait_for(
        &session,
        "pair",
        "pong restarted and answering again",
        Duration::from_secs(60),
        |st| {
            st.iter()
                .any(|s| s.instance == "pong" && s.pid != pong_pid && s.received > 5)
        },
    )
    .await;
    let new_pong_pid = st.iter().find(|s| s.instance == "pong").expect("pong").pid;
    assert!(!pid_alive(pong_pid), "killed pong still exists");

    // Graceful shutdown: SIGTERM to the launcher stops everything.
    kill(Pid::from_raw(up.0.id() as i32), Signal::SIGTERM).expect("sigterm dropj up");
    let deadline = Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(s) = up.0.try_wait().expect("wait") {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "dropj up did not exit after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "dropj up exited with {status}");
    for pid in [new_pong_pid, probe_pid] {
        assert!(!pid_alive(pid), "process {pid} left behind");
    }
    let alive = dropj_bus::alive(&session, Some("pair"), Duration::from_millis(500))
        .await
        .expect("alive");
    assert!(alive.is_empty(), "still alive: {alive:?}");
    let _ = session.close().await;
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn validate_reports_problems_with_lines_and_a_taken_port_is_one_clear_line() {
    let dir = std::env::temp_dir().join(format!("dropj-validate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        "[group]\nname = \"x\"\n[[process]]\ninstance = \"a\"\nservice = \"nope\"\n",
    )
    .expect("write");
    let out = Command::new(bin("dropj"))
        .arg("validate")
        .arg(&bad)
        .output()
        .expect("run validate");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("bad.toml:line 5: unknown service `nope`"),
        "{err}"
    );

    // An occupied group endpoint.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let port = listener.local_addr().expect("addr").port();
    let taken = dir.join("taken.toml");
    std::fs::write(
        &taken,
        format!(
            "[group]\nname = \"x\"\nendpoint = \"tcp/127.0.0.1:{port}\"\n[[process]]\ninstance = \"a\"\nservice = \"ping\"\nbinary = \"{}\"\nargs = [\"serve\"]\n",
            bin("dropj-ping").display()
        ),
    )
    .expect("write");
    let out = Command::new(bin("dropj"))
        .arg("up")
        .arg(&taken)
        .output()
        .expect("run up");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!(
            "group endpoint tcp/127.0.0.1:{port} is not available"
        )),
        "{err}"
    );
    assert_eq!(
        err.trim().lines().count(),
        1,
        "expected one line, got: {err}"
    );
    drop(listener);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_process_that_keeps_crashing_is_given_up_loudly() {
    let dir = std::env::temp_dir().join(format!("dropj-giveup-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let file = dir.join("crash.toml");
    std::fs::write(
        &file,
        format!(
            "[group]\nname = \"crash\"\nendpoint = \"tcp/127.0.0.1:{}\"\nmax_restarts = 2\n[[process]]\ninstance = \"bad\"\nservice = \"ping\"\nbinary = \"/bin/false\"\non_bus = false\n",
            free_port()
        ),
    )
    .expect("write");
    let out = Command::new(bin("dropj"))
        .arg("up")
        .arg(&file)
        .output()
        .expect("run up");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("restart 1/2") && err.contains("restart 2/2"),
        "{err}"
    );
    assert!(
        err.contains("ERROR `bad` crashed 3 times in a row (exit code 1); giving up"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
