//! The controller in a group run by `dropj up` (the launcher supervises a real-time simulator
//! and `dropj-mpc run`): a SIGKILL of the simulator makes the controller brake within two
//! control periods, the launcher restarts the simulator, and the same controller process drives
//! it again without a restart of its own.

use dropj_bus::observer::Observer;
use dropj_protocol::msg::{CarAction, ServiceStatus};
use dropj_tests::{Stop, bin, free_port};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

async fn status(obs: &Observer, group: &str, instance: &str) -> Option<ServiceStatus> {
    obs.status_of_all(Some(group), Duration::from_millis(500))
        .await
        .unwrap_or_default()
        .into_iter()
        .find(|s| s.instance == instance)
}

type Log = Arc<Mutex<Vec<(Instant, CarAction)>>>;

fn first_after(log: &Log, since: Instant, pred: impl Fn(&CarAction) -> bool) -> Option<Instant> {
    log.lock()
        .expect("log")
        .iter()
        .find(|(t, a)| *t >= since && pred(a))
        .map(|(t, _)| *t)
}

async fn wait_until(within: Duration, mut f: impl FnMut() -> bool) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < within {
        if f() {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    false
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_launcher_restarts_a_killed_simulator_and_the_controller_drives_it_again() {
    let group = "mpcup";
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let dir = tempfile::tempdir().expect("tmp");
    let file = dir.path().join("mpc.toml");
    std::fs::write(
        &file,
        format!(
            r#"
[group]
name = "{group}"
endpoint = "{endpoint}"
stop_timeout_secs = 3
max_restarts = 3

[[process]]
instance = "sim0"
service = "simulator"
binary = "{sim}"
args = ["serve", "--env", "cr", "--realtime"]

[[process]]
instance = "mpc0"
service = "mpc"
binary = "{mpc}"
args = ["run", "--method", "constant", "--sim-instance", "sim0"]
depends_on = ["sim0"]
"#,
            sim = bin("dropj-simulator").display(),
            mpc = env!("CARGO_BIN_EXE_dropj-mpc"),
        ),
    )
    .expect("group file");
    let _up = Stop(
        Command::new(bin("dropj"))
            .arg("up")
            .arg(&file)
            .stdout(Stdio::null())
            .spawn()
            .expect("dropj up"),
    );
    let obs = Observer::connect(std::slice::from_ref(&endpoint))
        .await
        .expect("observer");
    let sub = obs
        .subscribe_raw(&format!("dropj/{group}/simulator/sim0/action"))
        .await
        .expect("subscribe");
    let log: Log = Arc::new(Mutex::new(Vec::new()));
    let l2 = log.clone();
    tokio::spawn(async move {
        while let Some(s) = sub.recv().await {
            if let Ok(a) = dropj_protocol::decode::<CarAction>(&s.payload) {
                l2.lock().expect("log").push((Instant::now(), a));
            }
        }
    });
    let driving = |a: &CarAction| a.gas == 0.2;
    let safe = |a: &CarAction| a.gas == 0.0 && a.brake > 0.0;
    let t0 = Instant::now();
    assert!(
        wait_until(Duration::from_secs(60), || first_after(&log, t0, driving)
            .is_some())
        .await,
        "the controller never drove"
    );
    let (sim, mpc) = (
        status(&obs, group, "sim0").await.expect("sim0 status"),
        status(&obs, group, "mpc0").await.expect("mpc0 status"),
    );
    let killed_at = Instant::now();
    let ok = Command::new("kill")
        .args(["-9", &sim.pid.to_string()])
        .status()
        .expect("kill");
    assert!(ok.success(), "kill -9 {}", sim.pid);
    assert!(
        wait_until(Duration::from_secs(2), || first_after(
            &log, killed_at, safe
        )
        .is_some())
        .await,
        "no safe action within 2 s of the kill"
    );
    let braked = first_after(&log, killed_at, safe).expect("braked");
    println!(
        "safe action {:.1} ms after kill -9",
        braked.duration_since(killed_at).as_secs_f64() * 1e3
    );
    // The last observation came at most one period before the kill; two periods later the
    // watchdog brakes (plus its check interval and loopback slack).
    assert!(braked.duration_since(killed_at) <= Duration::from_millis(100));
    // The launcher restarts the simulator (with back-off); the controller drives it again.
    let after = braked + Duration::from_millis(1);
    assert!(
        wait_until(Duration::from_secs(60), || first_after(
            &log, after, driving
        )
        .is_some())
        .await,
        "the controller did not drive the restarted simulator"
    );
    let sim2 = status(&obs, group, "sim0").await.expect("sim0 again");
    let mpc2 = status(&obs, group, "mpc0").await.expect("mpc0 again");
    assert_ne!(sim2.pid, sim.pid, "the simulator was restarted");
    assert_eq!(mpc2.pid, mpc.pid, "the controller was not");
    let resumed = first_after(&log, after, driving).expect("resumed");
    println!(
        "driving again {:.1} s after the kill",
        resumed.duration_since(killed_at).as_secs_f64()
    );
}
