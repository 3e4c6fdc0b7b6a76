//! `dropj-eval` (`dropj eval`) end to end on loopback: it starts its own lockstep simulator, drives the
//! seeded tracks with each method, records every run to MCAP, writes the comparison table, the
//! CSVs and the box plots, and prints where they are. Bad input is refused with one clear line:
//! arguments (`--check-args`), a reward model of another input size, a reward model trained on
//! another world model, a simulator that does not answer. The models are tiny and untrained
//! (fast on 2 cores); what is checked is the plumbing and the refusals, not the driving.

use dropj_dataset::BagReader;
use dropj_tests::fixtures::{reward, world_model};
use std::path::Path;
use std::process::{Command, Output};

fn eval(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dropj-eval"))
        .args(args)
        .output()
        .expect("run dropj-eval")
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn eval_drives_every_method_records_them_and_writes_the_table() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (wm, rw, out) = (
        tmp.path().join("wm"),
        tmp.path().join("rw"),
        tmp.path().join("eval"),
    );
    let (input, hash) = world_model(&wm);
    reward(&rw, input, &hash);
    let o = eval(&[
        "--name",
        "dropj",
        "--wm",
        wm.to_str().expect("utf8"),
        "--reward",
        rw.to_str().expect("utf8"),
        "--method",
        "mpc,pixel-rule",
        "--seeds",
        "3..4",
        "--max-steps",
        "30",
        "--out",
        out.to_str().expect("utf8"),
    ]);
    let (stdout, stderr) = text(&o);
    println!("{stdout}\n{stderr}");
    assert!(o.status.success(), "eval failed: {stderr}");
    for m in ["dropj", "pixel-rule", "constant", "random", "driver"] {
        assert!(
            stdout.contains(&format!("{m:>8} track   3")),
            "{m} on track 3: {stdout}"
        );
    }
    let last = stdout.lines().last().expect("output");
    assert!(
        last.starts_with("table: ") && last.contains("table.md"),
        "{last}"
    );
    assert!(
        last.contains("box-"),
        "the last line names the plots: {last}"
    );
    let table = std::fs::read_to_string(out.join("table.md")).expect("table.md");
    for m in ["dropj", "pixel-rule", "constant", "random", "driver"] {
        assert!(table.contains(m), "{m} missing from the table:\n{table}");
    }
    assert!(
        !table.contains("| mpc |"),
        "the learned row is named by --name:\n{table}"
    );
    let csv = std::fs::read_to_string(out.join("episodes.csv")).expect("episodes.csv");
    assert_eq!(csv.lines().count(), 1 + 5 * 2, "{csv}");
    // The learned rows say which reward checkpoint made them; the baselines' say nothing.
    let reward_hash = dropj_model_reward::checkpoint::read_manifest(&rw)
        .expect("reward manifest")
        .content_hash;
    assert!(csv.starts_with("method,seed,model,"), "{csv}");
    assert!(
        csv.lines()
            .filter(|l| l.starts_with("dropj,"))
            .all(|l| l.contains(&reward_hash)),
        "{csv}"
    );
    let pngs = std::fs::read_dir(&out)
        .expect("out")
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().ends_with(".png"))
        .count();
    assert!(pngs >= 6, "{pngs} box plots");
    // Every run is recorded: 2 episodes x 30 steps of mpc, the driver's full episodes.
    let bag = BagReader::open(&out.join("recordings/dropj.mcap")).expect("dropj recording");
    assert_eq!(bag.count("/dropj/eval/simulator/dropj/action"), 60);
    assert_eq!(bag.count("/dropj/eval/simulator/dropj/episode"), 4);
    let bag = BagReader::open(&out.join("recordings/pixel-rule.mcap")).expect("pixel-rule run");
    assert_eq!(bag.count("/dropj/eval/simulator/pixel-rule/action"), 60);
    assert!(out.join("recordings/driver-s3-n2.mcap").is_file());
}

#[test]
fn misfit_models_are_refused_with_one_clear_line() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (wm, rw) = (tmp.path().join("wm"), tmp.path().join("rw"));
    let (input, hash) = world_model(&wm);
    let run = |rw: &Path| {
        eval(&[
            "--wm",
            wm.to_str().expect("utf8"),
            "--reward",
            rw.to_str().expect("utf8"),
            "--seeds",
            "0",
            "--out",
            tmp.path().join("out").to_str().expect("utf8"),
        ])
    };
    reward(&rw, input + 5, &hash);
    let o = run(&rw);
    let (_, stderr) = text(&o);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("values per row"), "input size: {stderr}");
    let other = tmp.path().join("rw2");
    reward(&other, input, "feedbeef");
    let o = run(&other);
    let (_, stderr) = text(&o);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("feedbeef") && stderr.contains(&hash),
        "hash: {stderr}"
    );
    assert!(
        !tmp.path().join("out/recordings/mpc.mcap").exists(),
        "refused before any run"
    );
}

#[test]
fn check_args_names_every_problem_without_running() {
    let o = eval(&[
        "--check-args",
        "--method",
        "mpc,bogus",
        "--seeds",
        "9..1",
        "--env",
        "moon",
    ]);
    let (_, stderr) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    for needle in ["bogus", "seeds", "--env moon"] {
        assert!(stderr.contains(needle), "{needle}: {stderr}");
    }
    let o = eval(&["--check-args", "--method", "mpc"]);
    assert!(text(&o).1.contains("needs --wm and --reward"));
    let o = eval(&["--check-args", "--method", "pixel-rule"]);
    assert!(text(&o).1.contains("pixel-rule method needs --wm"));
    for baseline in ["constant", "random", "driver", "oracle"] {
        let o = eval(&["--check-args", "--method", "constant", "--name", baseline]);
        assert!(text(&o).1.contains("baseline's name"), "{}", text(&o).1);
    }
    let o = eval(&["--check-args", "--method", "constant", "--name", "my model"]);
    assert!(text(&o).1.contains("--name"), "{}", text(&o).1);
    let o = eval(&["--check-args", "--method", "constant", "--seeds", "0..4"]);
    assert!(o.status.success(), "{}", text(&o).1);
}

#[test]
fn a_simulator_that_does_not_answer_is_a_clear_error() {
    let tmp = tempfile::tempdir().expect("tmp");
    let port = dropj_tests::free_port();
    let o = eval(&[
        "--method",
        "constant",
        "--seeds",
        "0",
        "--connect",
        &format!("tcp/127.0.0.1:{port}"),
        "--timeout-secs",
        "1",
        "--out",
        tmp.path().to_str().expect("utf8"),
    ]);
    let (_, stderr) = text(&o);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("did not answer"), "{stderr}");
}

#[test]
fn eval_drives_a_running_simulator_with_connect() {
    let tmp = tempfile::tempdir().expect("tmp");
    let endpoint = format!("tcp/127.0.0.1:{}", dropj_tests::free_port());
    let nowhere = format!("tcp/127.0.0.1:{}", dropj_tests::free_port());
    let _sim = dropj_tests::Kill(
        Command::new(dropj_tests::bin("dropj-simulator"))
            .args(["serve", "--env", "cr", "--envs", "2", "--group", "lab"])
            .args([
                "--instance",
                "simx",
                "--listen",
                &endpoint,
                "--connect",
                &nowhere,
            ])
            .stdout(std::process::Stdio::null())
            .spawn()
            .expect("simulator"),
    );
    let out = tmp.path().join("eval");
    let o = eval(&[
        "--method",
        "constant",
        "--seeds",
        "5",
        "--max-steps",
        "20",
        "--connect",
        &endpoint,
        "--group",
        "lab",
        "--sim-instance",
        "simx",
        "--out",
        out.to_str().expect("utf8"),
    ]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    assert!(stdout.contains("constant track   5"), "{stdout}");
    let csv = std::fs::read_to_string(out.join("episodes.csv")).expect("csv");
    assert_eq!(
        csv.lines().count(),
        1 + 3,
        "constant, random, driver: {csv}"
    );
}

/// True while `pid` is a live (not zombie) process.
fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            !s.rsplit(')')
                .next()
                .is_some_and(|r| r.trim_start().starts_with('Z'))
        })
        .unwrap_or(false)
}

#[test]
fn a_terminated_eval_ends_the_simulator_it_started() {
    use std::io::BufRead;
    let tmp = tempfile::tempdir().expect("tmp");
    let mut child = dropj_tests::Kill(
        Command::new(env!("CARGO_BIN_EXE_dropj-eval"))
            .args(["--method", "random", "--seeds", "0..50", "--out"])
            .arg(tmp.path())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("eval"),
    );
    let stderr = child.0.stderr.take().expect("stderr");
    // Keep reading stderr to the end (a closed pipe would make the eval's last words fail).
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        let mut all = String::new();
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if let Some(pid) = line
                .split("pid=")
                .nth(1)
                .and_then(|r| r.split_whitespace().next())
                .and_then(|p| p.parse::<u32>().ok())
            {
                let _ = tx.send(pid);
            }
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    let sim_pid = rx.recv_timeout(std::time::Duration::from_secs(30)).ok();
    let sim_pid = sim_pid.expect("the eval names the simulator it started");
    assert!(alive(sim_pid));
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let ok = Command::new("kill")
        .args(["-TERM", &child.0.id().to_string()])
        .status()
        .expect("kill");
    assert!(ok.success());
    let status = child.0.wait().expect("wait");
    let err = reader.join().expect("stderr");
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(err.contains("terminated"), "{err}");
    let t0 = std::time::Instant::now();
    while alive(sim_pid) && t0.elapsed() < std::time::Duration::from_secs(5) {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    assert!(!alive(sim_pid), "the simulator {sim_pid} outlived the eval");
}
