//! `dropj up` end to end: a two-process group on loopback comes alive, exchanges typed messages in
//! both directions, survives a SIGKILL of one process (restarted by the launcher), and shuts
//! down on SIGTERM with no process left behind; a process that exits during start-up is reported
//! at once with its exit status and stderr; `dropj validate` reports every problem, including
//! those each service finds in its own arguments.

use dropj_bus::observer::Observer;
use dropj_protocol::msg::ServiceStatus;
use dropj_tests::{bin, free_port};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

async fn statuses(session: &Observer, group: &str) -> Vec<ServiceStatus> {
    session
        .status_of_all(Some(group), Duration::from_millis(500))
        .await
        .unwrap_or_default()
}

async fn wait_for<F: Fn(&[ServiceStatus]) -> bool>(
    session: &Observer,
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
    let dir = tempfile::tempdir().expect("tmp dir");
    let group_file = dir.path().join("pair.toml");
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

    let session = Observer::connect(std::slice::from_ref(&endpoint))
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
    let alive = session
        .alive(Some("pair"), Duration::from_millis(500))
        .await
        .expect("alive");
    assert!(alive.is_empty(), "still alive: {alive:?}");
    let _ = session.close().await;
}

#[test]
fn validate_reports_problems_with_lines_and_a_taken_port_is_one_clear_line() {
    let dir = tempfile::tempdir().expect("dir");
    let bad = dir.path().join("bad.toml");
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
    let taken = dir.path().join("taken.toml");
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
}

#[test]
fn a_process_that_keeps_crashing_is_given_up_loudly() {
    let dir = tempfile::tempdir().expect("dir");
    let file = dir.path().join("crash.toml");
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
}

#[test]
fn a_process_that_exits_during_start_up_is_reported_at_once_with_its_stderr() {
    let dir = tempfile::tempdir().expect("dir");
    let file = dir.path().join("early.toml");
    // A process that passes the argument check and then fails at once (as a world model whose
    // checkpoint does not load): the group would wait 30 s for its liveliness if the launcher
    // did not watch the exit.
    std::fs::write(
        &file,
        format!(
            "[group]\nname = \"early\"\nendpoint = \"tcp/127.0.0.1:{}\"\nready_timeout_secs = 30\n[[process]]\ninstance = \"wm0\"\nservice = \"ping\"\nbinary = \"/bin/sh\"\nargs = [\"-c\", \"echo 'loading the checkpoint: runs/x: no such file' >&2; exit 3\"]\n",
            free_port()
        ),
    )
    .expect("write");
    let t0 = Instant::now();
    let out = Command::new(bin("dropj"))
        .arg("up")
        .arg(&file)
        .output()
        .expect("run up");
    let took = t0.elapsed();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        took < Duration::from_secs(15),
        "took {took:?}: the launcher waited for the ready timeout\n{err}"
    );
    assert!(
        err.contains(
            "ERROR `wm0` exited during start-up, before it showed liveliness (exit code 3)"
        ),
        "{err}"
    );
    let report = err
        .split("the last lines of its stderr:")
        .nth(1)
        .unwrap_or_else(|| panic!("no stderr tail in the report:\n{err}"));
    assert!(
        report.contains("| loading the checkpoint: runs/x: no such file"),
        "{err}"
    );
    assert!(!err.contains("showed no liveliness"), "{err}");
    assert!(!err.contains('\x1b'), "colour codes in a pipe: {err}");
}

#[test]
fn validate_collects_every_problem_including_each_services_own() {
    let dir = tempfile::tempdir().expect("dir");
    let file = dir.path().join("bad.toml");
    let ping = bin("dropj-ping");
    let recorder = bin("dropj-recorder");
    std::fs::write(
        &file,
        format!(
            r#"[group]
name = "v"
endpoint = "tcp/127.0.0.1:99999"

[[process]]
instance = "pong"
service = "ping"
binary = "{ping}"
args = ["serve", "--no-such-flag"]

[[process]]
instance = "probe"
service = "ping"
binary = "{ping}"
args = ["--listen", "tcp/127.0.0.1:99999", "probe"]

[[process]]
instance = "rec"
service = "recorder"
binary = "{recorder}"
args = ["record", "--group-file", "/no/such/group.toml"]
"#,
            ping = ping.display(),
            recorder = recorder.display()
        ),
    )
    .expect("write");
    let out = Command::new(bin("dropj"))
        .arg("validate")
        .arg(&file)
        .output()
        .expect("run validate");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    for want in [
        "endpoint `tcp/127.0.0.1:99999`: the port `99999` must be a number in 1..=65535",
        "line 9: `pong`: error: unexpected argument '--no-such-flag' found",
        "line 15: `probe`: dropj-ping: --listen `tcp/127.0.0.1:99999`: the port must be a number in 0..=65535",
        // The bad group endpoint reaches every process as its DROPJ_CONNECT.
        "line 21: `rec`: dropj-recorder: --connect `tcp/127.0.0.1:99999`: the port must be a number in 1..=65535",
        "line 21: `rec`: dropj-recorder: --group-file /no/such/group.toml: no such file",
    ] {
        assert!(err.contains(want), "`{want}` missing in:\n{err}");
    }
}
