//! Cross-process tests of dropj live in `tests/*.rs` of this crate: they start the real binaries
//! (built into the same target directory) on loopback with explicit endpoints, never rely on
//! multicast, and end every process they start. This library only holds their shared helpers.

pub mod browser;
pub mod fixtures;
pub mod torch;

use std::path::PathBuf;

/// Path of a workspace binary built next to the test executable (`target/<profile>/<name>`).
/// Panics with a hint when it is missing: run `cargo build --workspace --bins` first (the
/// Makefile's `test` target does).
pub fn bin(name: &str) -> PathBuf {
    let mut dir = std::env::current_exe().expect("current exe");
    dir.pop();
    if dir.ends_with("deps") {
        dir.pop();
    }
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} not built: run `cargo build --workspace --bins` (make test does)",
        path.display()
    );
    path
}

/// Kills and reaps a child process when dropped, so a test ends what it started also when an
/// assertion fails.
pub struct Kill(pub std::process::Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Stops a supervisor (`dropj up`) when dropped: SIGTERM, so it stops its group's processes
/// in order, then SIGKILL if it has not exited within 15 s. A bare [`Kill`] would leave the
/// group's processes running without a parent.
pub struct Stop(pub std::process::Child);

impl Drop for Stop {
    fn drop(&mut self) {
        use nix::sys::signal::{Signal, kill};
        use nix::unistd::Pid;
        if let Ok(pid) = i32::try_from(self.0.id()) {
            let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
        }
        let t0 = std::time::Instant::now();
        while t0.elapsed() < std::time::Duration::from_secs(15) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A free loopback TCP port (bound and released; good enough for tests that run their own groups).
pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    l.local_addr().expect("addr").port()
}

/// Root of the workspace.
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("root")
        .to_path_buf()
}

/// For a test whose external tool (a browser, a Python package) is missing: on a laptop it
/// prints why and returns, so the caller can skip; under `CI=true` it fails the test, so a green
/// CI always means the test ran. `install` says how to get the tool.
pub fn skip_unless_ci(test: &str, missing: &str, install: &str) {
    let message = format!("{test}: {missing} is missing (install: {install})");
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!("{message}; under CI=true this test must run");
    }
    eprintln!("SKIPPED {message}");
}
