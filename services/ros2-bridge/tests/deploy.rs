//! End-to-end deployment through the bridge, with the shipped robot mapping
//! (`deploy/ros2-robot.toml`): a Cyclone DDS "robot" (`tests/ros2_camera_robot.py`) replays the
//! simulator's frames from a recording (made here by `dropj-simulator collect`) as its camera,
//! in `bgr8`; the bridge makes them the model's input on `simulator/robot0/obs`; an MPC
//! controller (`dropj-mpc run --sim-instance robot0`, the constant policy, which needs no
//! model) answers each one; the robot receives the actions through the bridge as
//! `dropj_msgs/CarAction` and `geometry_msgs/Twist` at ≥ 45 Hz over 10 s (after a second of start-up), and when its camera
//! stops the controller's watchdog brakes within a second. Runs in a loopback-only network
//! namespace (see `netns`).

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

    let bus = format!("tcp/127.0.0.1:{}", free_port());
    let mpc = Command::new(dropj_tests::bin("dropj-mpc"))
        .args(["run", "--method", "constant", "--sim-instance", "robot0"])
        .args([
            "--group",
            "deploytest",
            "--instance",
            "mpc",
            "--listen",
            &bus,
        ])
        .args(["--connect", &format!("tcp/127.0.0.1:{}", free_port())])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start the MPC controller");
    let _mpc = Kill(mpc);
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
    assert!(
        stdout.contains("\"last_action\": [0.0, 0.2, 0.0]"),
        "{stdout}"
    );
    assert!(
        !log.contains("dropped:"),
        "the bridge dropped frames or commands"
    );
}
