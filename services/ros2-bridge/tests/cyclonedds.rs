//! The bridge's done-when test, against an independent DDS implementation: Eclipse Cyclone DDS
//! (the Python `cyclonedds` package) plays the "ROS 2 robot" (`tests/ros2_robot.py`). In a
//! network namespace that has only `lo` (the test re-runs itself under `unshare -rn`, so DDS
//! never touches a real interface), a real-time simulator and the bridge run on a loopback bus;
//! the robot receives the simulator's frames as `sensor_msgs/Image` and telemetry through the
//! bridge, sends bad input (a NaN command, a body that does not deserialize, a publisher of
//! another type), then writes full-gas `CarAction`s, and the simulated car's speed rises. The
//! bridge must log and count the bad input and keep running.
//!
//! Without `cyclonedds` or user/network namespaces it fails under `CI=true` and skips with the
//! reason otherwise.

mod netns;

use dropj_tests::{Kill, free_port};
use std::process::{Command, Stdio};
use std::time::Duration;

const TEST: &str = "a_cyclonedds_robot_sees_the_simulator_and_drives_it";

#[test]
fn a_cyclonedds_robot_sees_the_simulator_and_drives_it() {
    if netns::in_loopback_namespace(TEST, &["cyclonedds.domain"]) {
        inside_the_namespace();
    }
}

fn inside_the_namespace() {
    let dir = tempfile::tempdir().expect("tempdir");
    let domain = 17;
    let mapping = dir.path().join("bridge.toml");
    std::fs::write(
        &mapping,
        format!(
            r#"[ros2]
domain_id = {domain}
node_name = "bridge_test"
namespace = "/dropj"
interfaces = ["127.0.0.1"]

[[out]]
key = "simulator/sim0/obs"
topic = "sim0/image"
type = "sensor_msgs/msg/Image"

[[out]]
key = "simulator/sim0/telemetry"
topic = "sim0/telemetry"
type = "dropj_msgs/msg/CarTelemetry"

[[in]]
topic = "sim0/action"
type = "dropj_msgs/msg/CarAction"
key = "simulator/sim0/action"
"#
        ),
    )
    .expect("write mapping");

    let bus = format!("tcp/127.0.0.1:{}", free_port());
    let sim = Command::new(dropj_tests::bin("dropj-simulator"))
        .args(["serve", "--env", "cr", "--realtime", "--group", "rostest"])
        .args(["--instance", "sim0", "--listen", &bus])
        .args(["--connect", &format!("tcp/127.0.0.1:{}", free_port())])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start the simulator");
    let _sim = Kill(sim);
    let bridge_log = dir.path().join("bridge.log");
    let bridge = Command::new(env!("CARGO_BIN_EXE_dropj-ros2-bridge"))
        .args(["serve", "--group", "rostest", "--instance", "bridge"])
        .args(["--connect", &bus, "--report-secs", "0", "--mapping"])
        .arg(&mapping)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&bridge_log).expect("log file"))
        .spawn()
        .expect("start the bridge");
    let mut bridge = Kill(bridge);
    std::thread::sleep(Duration::from_millis(500));

    let script = format!("{}/tests/ros2_robot.py", env!("CARGO_MANIFEST_DIR"));
    let out = Command::new("python3")
        .arg(&script)
        .args([
            "--domain",
            &domain.to_string(),
            "--image",
            "/dropj/sim0/image",
        ])
        .args([
            "--telemetry",
            "/dropj/sim0/telemetry",
            "--action",
            "/dropj/sim0/action",
        ])
        .args(["--frames", "20", "--timeout", "40", "--bad"])
        .output()
        .expect("run the cyclonedds robot");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let running = bridge.0.try_wait().expect("bridge status").is_none();
    // SIGTERM: the bridge prints its final counters.
    let _ = Command::new("kill").arg(bridge.0.id().to_string()).status();
    let _ = bridge.0.wait();
    let log = std::fs::read_to_string(&bridge_log).unwrap_or_default();
    println!("robot: {stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    println!("bridge log:\n{log}");

    assert!(running, "the bridge must keep running through bad input");
    assert!(
        out.status.success(),
        "the robot did not see or move the car"
    );
    assert!(stdout.contains("\"sizes\": [\"84x84\"]"), "{stdout}");
    assert!(stdout.contains("\"encodings\": [\"rgb8\"]"), "{stdout}");
    assert!(stdout.contains("\"speed_rose\": true"), "{stdout}");
    assert!(
        log.contains("non-finite"),
        "the NaN command was not reported"
    );
    assert!(
        log.contains("not a valid dropj_msgs/msg/CarAction")
            || log.contains("announces type std_msgs::msg::dds_::String_"),
        "neither the short body nor the wrong-typed publisher was reported"
    );
    assert!(
        log.contains("announces type std_msgs::msg::dds_::String_"),
        "the wrong-typed publisher was not reported"
    );
    assert!(log.contains("final counters"), "no final counters");
}
