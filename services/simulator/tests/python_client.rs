//! Runs `examples/lockstep_client.py` (eclipse-zenoh) against a `dropj-simulator serve` process
//! on loopback, the pair the README documents (`serve --listen` where the client connects). When
//! python3 or its `zenoh` module is missing it fails under `CI=true` and skips with the reason
//! otherwise.

use dropj_tests::{Kill, free_port, skip_unless_ci};
use std::process::{Command, Stdio};

#[test]
fn python_drives_the_lockstep_simulator() {
    let ok = Command::new("python3")
        .args(["-c", "import zenoh"])
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !ok {
        skip_unless_ci(
            "python_client",
            "python3 with the eclipse-zenoh module",
            "python3 -m pip install -r scripts/requirements-test.txt",
        );
        return;
    }
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let sim = Command::new(env!("CARGO_BIN_EXE_dropj-simulator"))
        .args([
            "serve",
            "--env",
            "cr",
            "--envs",
            "2",
            "--group",
            "pytest",
            "--instance",
            "sim0",
        ])
        .args([
            "--listen",
            &endpoint,
            "--connect",
            &format!("tcp/127.0.0.1:{}", free_port()),
        ])
        .stdout(Stdio::null())
        .spawn()
        .expect("start simulator");
    let _guard = Kill(sim);
    let script = format!(
        "{}/../../examples/lockstep_client.py",
        env!("CARGO_MANIFEST_DIR")
    );
    let out = Command::new("python3")
        .arg(&script)
        .args([
            "--connect",
            &endpoint,
            "--group",
            "pytest",
            "--instance",
            "sim0",
        ])
        .args([
            "--envs",
            "2",
            "--episodes",
            "1",
            "--max-steps",
            "60",
            "--timeout",
            "20",
        ])
        .output()
        .expect("run python");
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "python client failed");
    assert!(stdout.contains("env 1 episode 0"), "{stdout}");
    assert!(stdout.contains("\"rejected_nan\": true"), "{stdout}");
}

/// The value after `flag` on `line`.
fn arg<'a>(line: &'a str, flag: &str) -> Option<&'a str> {
    let mut words = line.split_whitespace();
    words.find(|w| *w == flag)?;
    words.next()
}

/// The README's lockstep `serve` line and its Python client line meet: the client connects where
/// the server listens, in the same group and instance (before, the server listened on a random
/// port and the client timed out on 7447, where only a launcher listens).
#[test]
fn the_readme_pair_meets_on_one_endpoint() {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md"))
        .expect("README.md");
    let serve = readme
        .lines()
        .find(|l| l.starts_with("dropj-simulator serve") && !l.contains("--realtime"))
        .expect("a lockstep `dropj-simulator serve` line in the README");
    let client = readme
        .lines()
        .find(|l| l.contains("examples/lockstep_client.py --connect"))
        .expect("a `lockstep_client.py --connect` line in the README");
    let listen = arg(serve, "--listen").expect("the serve line gives --listen");
    assert_eq!(arg(client, "--connect"), Some(listen), "{serve}\n{client}");
    for flag in ["--group", "--instance"] {
        assert_eq!(
            arg(client, flag),
            arg(serve, flag),
            "{flag}: {serve}\n{client}"
        );
    }
    let envs: usize = arg(serve, "--envs")
        .map_or(Ok(1), str::parse)
        .expect("--envs");
    let driven: usize = arg(client, "--envs")
        .map_or(Ok(1), str::parse)
        .expect("--envs");
    assert!(driven <= envs, "the client drives {driven} envs of {envs}");
}
