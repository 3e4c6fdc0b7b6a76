//! Shared by the bridge's DDS tests: run a test body inside a network namespace that has only
//! `lo` (with multicast on it and a multicast route, so DDS discovery works), so DDS never
//! touches a real interface. The test re-runs its own executable under `unshare -rn` with an
//! environment flag; the body runs only in there. Missing tools skip (fail under `CI=true`).

use dropj_tests::skip_unless_ci;
use std::process::{Command, Stdio};

const INNER: &str = "DROPJ_ROS2_TEST_IN_NETNS";

/// Whether `python3` can import `module`.
pub fn python_has(module: &str) -> bool {
    Command::new("python3")
        .args(["-c", &format!("import {module}")])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// True inside the namespace (run the body). Outside it checks the tools, runs this test again
/// in a fresh namespace, asserts that run passed and returns false.
pub fn in_loopback_namespace(test: &str, python_modules: &[&str]) -> bool {
    if std::env::var(INNER).as_deref() == Ok("1") {
        let links = Command::new("ip")
            .args(["-o", "link", "show"])
            .output()
            .expect("ip link");
        // (/sys/class/net would still show the host's devices; `ip` asks this namespace.)
        let nets: Vec<String> = String::from_utf8_lossy(&links.stdout)
            .lines()
            .filter_map(|l| l.split(':').nth(1))
            .map(|n| n.trim().to_string())
            .collect();
        assert_eq!(nets, vec!["lo".to_string()], "only loopback may exist here");
        return true;
    }
    for m in python_modules {
        if !python_has(m) {
            skip_unless_ci(
                test,
                &format!("python3 with the {m} module"),
                "python3 -m pip install -r scripts/requirements-test.txt",
            );
            return false;
        }
    }
    let ok = Command::new("unshare")
        .args(["-rn", "ip", "link", "set", "lo", "up"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        skip_unless_ci(
            test,
            "user and network namespaces (`unshare -rn`, `ip`)",
            "util-linux and iproute2, with unprivileged user namespaces enabled",
        );
        return false;
    }
    let exe = std::env::current_exe().expect("test executable");
    let status = Command::new("unshare")
        .args([
            "-rn",
            "sh",
            "-c",
            "ip link set lo up && ip link set lo multicast on && \
             ip route add 224.0.0.0/4 dev lo && exec \"$0\" \"$@\"",
        ])
        .arg(exe)
        .args([test, "--exact", "--nocapture", "--test-threads", "1"])
        .env(INNER, "1")
        .status()
        .expect("run the test in a network namespace");
    assert!(
        status.success(),
        "{test}: the run inside the namespace failed"
    );
    false
}
