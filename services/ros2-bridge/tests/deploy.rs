//! End-to-end deployment through the bridge, with the shipped robot mapping
//! (`deploy/ros2-robot.toml`): a Cyclone DDS "robot" (`tests/ros2_camera_robot.py`) replays the
//! simulator's frames from a recording (made here by `dropj-simulator collect`) as its camera,
//! in `bgr8`; the bridge makes them the model's input on `simulator/robot0/obs`; an MPC
//! controller (`dropj-mpc run --sim-instance robot0`) plans every answer with the paper's
//! planner through a world model and a reward ensemble (the quick architecture trained here for
//! a few steps on synthetic frames, and a one-epoch reward model on random rows: the planning
//! compute is the real one, the driving is not meant to be good); the robot receives the
//! actions through the bridge as `dropj_msgs/CarAction` and `geometry_msgs/Twist` at ≥ 45 Hz
//! over 10 s (after a second of start-up), and when its camera stops the controller's watchdog
//! brakes within a second. Runs in a loopback-only network namespace (see `netns`).

mod netns;

use dropj_tests::{Kill, free_port};
use std::process::{Command, Stdio};
use std::time::Duration;

const TEST: &str = "a_ros2_robot_is_driven_by_the_mpc_through_the_bridge";

#[test]
fn a_ros2_robot_is_driven_by_the_mpc_through_the_bridge() {
    if netns::in_loopback_namespace(TEST, &["cyclonedds.domain", "mcap"]) {
        inside_the_namespace();
    }
}

fn inside_the_namespace() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rec = dir.path().join("rec");
    let collect = Command::new(dropj_tests::bin("dropj-simulator"))
        .args(["collect", "--episodes", "1", "--out"])
        .arg(&rec)
        .output()
        .expect("collect a recording");
    assert!(
        collect.status.success(),
        "collect: {}",
        String::from_utf8_lossy(&collect.stderr)
    );

    let (wm, reward) = (dir.path().join("wm"), dir.path().join("reward"));
    tiny_models(dir.path(), &wm, &reward);

    let bus = format!("tcp/127.0.0.1:{}", free_port());
    let mpc_out = dir.path().join("mpc.out");
    let mpc = Command::new(dropj_tests::bin("dropj-mpc"))
        .args(["run", "--sim-instance", "robot0", "--wm"])
        .arg(&wm)
        .arg("--reward")
        .arg(&reward)
        // Past the robot's 11 s and its 2 s of watching for the brake; then the controller
        // prints its counters and exits.
        .args(["--duration-secs", "20"])
        .args([
            "--group",
            "deploytest",
            "--instance",
            "mpc",
            "--listen",
            &bus,
        ])
        .args(["--connect", &format!("tcp/127.0.0.1:{}", free_port())])
        .stdout(std::fs::File::create(&mpc_out).expect("mpc output file"))
        .stderr(Stdio::null())
        .spawn()
        .expect("start the MPC controller");
    let mut mpc = Kill(mpc);
    let mapping = format!(
        "{}/../../deploy/ros2-robot.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let bridge_log = dir.path().join("bridge.log");
    let bridge = Command::new(env!("CARGO_BIN_EXE_dropj-ros2-bridge"))
        .args(["serve", "--group", "deploytest", "--instance", "bridge"])
        .args([
            "--connect",
            &bus,
            "--report-secs",
            "0",
            "--mapping",
            &mapping,
        ])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&bridge_log).expect("log file"))
        .spawn()
        .expect("start the bridge");
    let mut bridge = Kill(bridge);
    std::thread::sleep(Duration::from_millis(500));

    let script = format!("{}/tests/ros2_camera_robot.py", env!("CARGO_MANIFEST_DIR"));
    let out = Command::new("python3")
        .arg(&script)
        .arg("--bag")
        .arg(&rec)
        .args(["--secs", "11", "--rate", "50", "--min-hz", "45"])
        .output()
        .expect("run the cyclonedds robot");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let _ = Command::new("kill").arg(bridge.0.id().to_string()).status();
    let _ = bridge.0.wait();
    let log = std::fs::read_to_string(&bridge_log).unwrap_or_default();
    println!("robot: {stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    println!("bridge log:\n{log}");
    assert!(
        out.status.success(),
        "the robot was not driven at ≥ 45 Hz or not braked"
    );
    // The controller planned every answer: it acted on the camera's frames, and hardly any
    // answer was the watchdog's safe action for a plan past its deadline.
    let status = mpc.0.wait().expect("wait for the controller");
    let counters = std::fs::read_to_string(&mpc_out).unwrap_or_default();
    println!("controller: {counters}");
    assert!(status.success(), "the controller failed: {counters}");
    let acted = number_before(&counters, " observations;").expect("acted on N observations");
    let late = number_before(&counters, " past the deadline").expect("N past the deadline");
    assert!(
        acted >= 450,
        "the controller acted on {acted} observations in 10 s"
    );
    assert!(
        late * 20 <= acted,
        "{late} of {acted} plans missed their deadline"
    );
    assert!(
        !log.contains("dropped:"),
        "the bridge dropped frames or commands"
    );
}

/// The integer right before `marker` in `text` (`acted on 517 observations;` → 517).
fn number_before(text: &str, marker: &str) -> Option<u64> {
    let head = &text[..text.find(marker)?];
    head.rsplit(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

/// A world model of the quick architecture trained for a few steps on synthetic frames, and a
/// one-member reward ensemble trained for one epoch on random rows of its width, recorded
/// against it: what `dropj-mpc run` needs, made in seconds with the project's own commands.
fn tiny_models(dir: &std::path::Path, wm: &std::path::Path, reward: &std::path::Path) {
    let budget = dir.join("tiny.toml");
    std::fs::write(
        &budget,
        "vae_batch = 4\nvae_eval_every = 2\nvae_max_steps = 2\nmdn_batch = 2\n\
         mdn_seq_len = 8\nmdn_eval_every = 2\nmdn_max_steps = 2\nvae_val_frames = 8\n",
    )
    .expect("write the training budget");
    let train = Command::new(dropj_tests::bin("dropj-world-model"))
        .args([
            "train",
            "--synthetic",
            "2",
            "--synthetic-steps",
            "40",
            "--quiet",
        ])
        .arg("--train-config")
        .arg(&budget)
        .arg("--out")
        .arg(wm)
        .output()
        .expect("train a tiny world model");
    assert!(
        train.status.success(),
        "world model: {}",
        String::from_utf8_lossy(&train.stderr)
    );
    let manifest: serde_json::Value = serde_json::from_slice(
        &std::fs::read(wm.join("world-model.json")).expect("world-model.json"),
    )
    .expect("manifest");
    let dim = |k: &str| manifest["arch"]["mdn"][k].as_u64().expect("arch.mdn field") as usize;
    let width = dim("z_dim") + 2 * dim("hidden") + 3;
    // Eight preference labels on random rows, μ alternating: enough for one epoch.
    let mut lines = String::new();
    let mut x = 0.5f32;
    let mut row = || {
        (0..width)
            .map(|_| {
                x = (x * 3.7 * (1.0 - x)).clamp(0.01, 0.99);
                x - 0.5
            })
            .collect::<Vec<f32>>()
    };
    for i in 0..8 {
        let seg = |row: &mut dyn FnMut() -> Vec<f32>| (0..20).map(|_| row()).collect::<Vec<_>>();
        let (a, b) = (seg(&mut row), seg(&mut row));
        let mu = if i % 2 == 0 { 1.0 } else { 0.0 };
        lines.push_str(&serde_json::json!({ "states_a": a, "states_b": b, "mu": mu }).to_string());
        lines.push('\n');
    }
    let labels = dir.join("labels.jsonl");
    std::fs::write(&labels, lines).expect("write labels");
    let train = Command::new(dropj_tests::bin("dropj-reward"))
        .arg("train")
        .arg("--labels")
        .arg(&labels)
        .arg("--out")
        .arg(reward)
        .args([
            "--input",
            &width.to_string(),
            "--epochs",
            "1",
            "--heldout",
            "0",
        ])
        .arg("--wm")
        .arg(wm)
        .output()
        .expect("train a tiny reward model");
    assert!(
        train.status.success(),
        "reward model: {}",
        String::from_utf8_lossy(&train.stderr)
    );
}
