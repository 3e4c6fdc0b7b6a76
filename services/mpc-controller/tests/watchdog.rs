//! Real-time deployment on loopback with real processes: `dropj-simulator serve --realtime` and
//! `dropj-mpc run --method constant` in one group, this test listening on the group endpoint
//! and watching the `action` key. When the simulator is killed with SIGKILL the controller's
//! watchdog must publish the safe action (no gas, brake) within two control periods of the
//! last observation and keep publishing it (never hold a stale action); when a new simulator
//! comes up the controller resumes without a restart of its own. And the MPC itself (tiny,
//! untrained models) deploys in real time and publishes its dream as decoded frames.

use dropj_bus::{Bus, BusArgs};
use dropj_protocol::msg::{CarAction, Image};
use dropj_tests::{Kill, free_port};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const PERIOD: Duration = Duration::from_millis(20);

/// A bus that listens on the group endpoint (as the launcher does); the others connect to it.
async fn probe(group: &str, endpoint: &str) -> Bus {
    let args = BusArgs {
        group: group.into(),
        instance: Some("probe".into()),
        connect: vec![],
        listen: vec![endpoint.to_string()],
        zenoh_config: None,
    };
    Bus::open("probe", &args).await.expect("bus")
}

fn simulator(group: &str, endpoint: &str) -> Kill {
    Kill(
        Command::new(dropj_tests::bin("dropj-simulator"))
            .args(["serve", "--realtime", "--env", "cr", "--group", group])
            .args(["--instance", "sim0", "--connect", endpoint])
            .args(["--listen", "tcp/127.0.0.1:0"])
            .stdout(Stdio::null())
            .spawn()
            .expect("start the simulator"),
    )
}

fn is_safe(a: &CarAction) -> bool {
    a.gas == 0.0 && a.brake > 0.0
}

type Log = Arc<Mutex<Vec<(Instant, CarAction)>>>;

/// Waits until `pred` holds for an action that arrived after `since`; its arrival time.
async fn wait_for(
    log: &Log,
    since: Instant,
    within: Duration,
    pred: impl Fn(&CarAction) -> bool,
) -> Option<Instant> {
    let t0 = Instant::now();
    while t0.elapsed() < within {
        if let Some((t, _)) = log
            .lock()
            .expect("log")
            .iter()
            .find(|(t, a)| *t >= since && pred(a))
        {
            return Some(*t);
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    None
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_watchdog_brakes_when_the_simulator_is_killed_and_the_controller_resumes() {
    let group = "wdtest";
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let bus = probe(group, &endpoint).await;
    let sub = bus
        .subscribe::<CarAction>(&format!("dropj/{group}/simulator/sim0/action"))
        .await
        .expect("subscribe");
    let log: Log = Arc::new(Mutex::new(Vec::new()));
    let l2 = log.clone();
    tokio::spawn(async move {
        while let Some(m) = sub.recv().await {
            l2.lock().expect("log").push((Instant::now(), m.msg));
        }
    });

    let mut sim = simulator(group, &endpoint);
    let mpc = Command::new(env!("CARGO_BIN_EXE_dropj-mpc"))
        .args([
            "run",
            "--method",
            "constant",
            "--group",
            group,
            "--instance",
            "mpc0",
        ])
        .args(["--sim-instance", "sim0", "--connect", &endpoint])
        .args(["--listen", "tcp/127.0.0.1:0", "--duration-secs", "60"])
        .stdout(Stdio::null())
        .spawn()
        .expect("start dropj-mpc");
    let mut mpc = Kill(mpc);

    let start = Instant::now();
    let driving = wait_for(&log, start, Duration::from_secs(20), |a| a.gas == 0.2).await;
    assert!(driving.is_some(), "no controller action within 20 s");
    // Let it drive for a while: every action is the policy's (observations arrive at 50 Hz).
    tokio::time::sleep(Duration::from_millis(500)).await;

    sim.0.kill().expect("SIGKILL the simulator");
    let killed = Instant::now();
    let _ = sim.0.wait();
    let last_driving = log
        .lock()
        .expect("log")
        .iter()
        .rev()
        .find(|(_, a)| a.gas == 0.2)
        .map(|(t, _)| *t)
        .expect("driving actions");
    let braked = wait_for(&log, killed, Duration::from_secs(2), is_safe)
        .await
        .expect("no safe action within 2 s of the kill");
    let after_kill = braked.duration_since(killed);
    let after_last_obs = braked.duration_since(last_driving);
    println!(
        "safe action {:.1} ms after the kill, {:.1} ms after the last acted observation",
        after_kill.as_secs_f64() * 1e3,
        after_last_obs.as_secs_f64() * 1e3
    );
    // Two periods without an observation, checked four times a period, plus loopback slack.
    assert!(
        after_last_obs <= 2 * PERIOD + PERIOD / 4 + Duration::from_millis(40),
        "braked {after_last_obs:?} after the last observation (two periods: {:?})",
        2 * PERIOD
    );
    // It keeps braking, once a period, and never sends a stale driving action.
    tokio::time::sleep(Duration::from_millis(400)).await;
    let (safe, stale) = {
        let l = log.lock().expect("log");
        let after: Vec<&CarAction> = l
            .iter()
            .filter(|(t, _)| *t > braked)
            .map(|(_, a)| a)
            .collect();
        (
            after.iter().filter(|a| is_safe(a)).count(),
            after.iter().filter(|a| !is_safe(a)).count(),
        )
    };
    assert_eq!(stale, 0, "a driving action while the simulator is gone");
    assert!(
        safe >= 10,
        "only {safe} safe actions in 400 ms (one a period expected)"
    );

    // A new simulator: the same controller process drives it.
    let restarted = Instant::now();
    let _sim2 = simulator(group, &endpoint);
    let resumed = wait_for(&log, restarted, Duration::from_secs(20), |a| a.gas == 0.2).await;
    assert!(
        resumed.is_some(),
        "the controller did not resume within 20 s"
    );
    assert!(
        mpc.0.try_wait().expect("status").is_none(),
        "the controller process exited"
    );
    let _ = mpc.0.kill();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mpc_deploys_in_real_time_and_publishes_its_dream() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (wm, rw) = (tmp.path().join("wm"), tmp.path().join("rw"));
    let (input, hash) = dropj_tests::fixtures::world_model(&wm);
    dropj_tests::fixtures::reward(&rw, input, &hash);
    let group = "wdmpc";
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let bus = probe(group, &endpoint).await;
    let actions = bus
        .subscribe::<CarAction>(&format!("dropj/{group}/simulator/sim0/action"))
        .await
        .expect("subscribe actions");
    let dreams = bus
        .subscribe::<Image>(&format!("dropj/{group}/mpc/mpc0/dream"))
        .await
        .expect("subscribe dream");
    let _sim = simulator(group, &endpoint);
    let mpc = Command::new(env!("CARGO_BIN_EXE_dropj-mpc"))
        .args(["run", "--wm", wm.to_str().expect("utf8"), "--reward"])
        .arg(&rw)
        .args([
            "--group",
            group,
            "--instance",
            "mpc0",
            "--sim-instance",
            "sim0",
        ])
        .args(["--connect", &endpoint, "--listen", "tcp/127.0.0.1:0"])
        .args(["--duration-secs", "60", "--dream-hz", "5"])
        .stdout(Stdio::null())
        .spawn()
        .expect("start dropj-mpc");
    let _mpc = Kill(mpc);
    let dream = tokio::time::timeout(Duration::from_secs(30), dreams.recv())
        .await
        .expect("a dream within 30 s")
        .expect("dream");
    // z_0 … z_H of the best candidate, H = 15: sixteen 84×84 frames, top to bottom.
    assert_eq!((dream.msg.width, dream.msg.height), (84, 16 * 84));
    assert_eq!(dream.msg.data.len(), 84 * 16 * 84 * 3);
    let t0 = Instant::now();
    let mut n = 0;
    while t0.elapsed() < Duration::from_secs(2) {
        if let Ok(Some(m)) = tokio::time::timeout(Duration::from_millis(200), actions.recv()).await
        {
            assert!(dropj_env::validate_action(&m.msg).is_ok(), "{:?}", m.msg);
            n += 1;
        }
    }
    // One action per observation at 50 Hz (a few safe ones may be among them on a busy box).
    println!("{n} actions in 2 s");
    assert!(n >= 50, "{n} actions in 2 s");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_past_its_deadline_is_replaced_by_the_safe_action_and_counted() {
    let group = "wdlate";
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let bus = probe(group, &endpoint).await;
    let actions = bus
        .subscribe::<CarAction>(&format!("dropj/{group}/simulator/sim0/action"))
        .await
        .expect("subscribe");
    let _sim = simulator(group, &endpoint);
    // Every plan takes 30 ms, more than the 20 ms period.
    let out = tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_dropj-mpc"))
            .args([
                "run",
                "--method",
                "constant",
                "--group",
                group,
                "--instance",
                "mpc0",
            ])
            .args(["--sim-instance", "sim0", "--connect", &endpoint])
            .args(["--listen", "tcp/127.0.0.1:0", "--duration-secs", "4"])
            .args(["--inject-plan-delay-ms", "30"])
            .output()
            .expect("run dropj-mpc")
    });
    let mut seen = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(3) {
        if let Ok(Some(m)) = tokio::time::timeout(Duration::from_millis(200), actions.recv()).await
        {
            seen.push(m.msg);
        }
    }
    let out = out.await.expect("join");
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!seen.is_empty(), "no action at all");
    assert!(
        seen.iter().all(is_safe),
        "a late plan's action went out: {:?}",
        seen.iter().find(|a| !is_safe(a))
    );
    let late: u64 = stdout
        .split(" past the deadline")
        .next()
        .and_then(|s| s.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .expect("the deadline count in the summary line");
    assert!(late >= 20, "{late} late plans counted in 4 s: {stdout}");
}

#[test]
fn run_check_args_names_every_problem_without_running() {
    let o = Command::new(env!("CARGO_BIN_EXE_dropj-mpc"))
        .args(["--check-args", "run", "--method", "constant", "--rate", "0"])
        .output()
        .expect("run dropj-mpc");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--rate 0"), "{stderr}");
    let o = Command::new(env!("CARGO_BIN_EXE_dropj-mpc"))
        .args(["--check-args", "run", "--method", "oracle"])
        .output()
        .expect("run dropj-mpc");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("--method oracle"), "{stderr}");
}
