//! Golden bytes: every protocol type encodes to exactly the CDR bytes that an independent
//! serializer (Python `rosbags`, see `tests/golden/make_golden.py`) writes for the same value,
//! and decodes back from them.

use dropj_protocol::msg::*;
use dropj_protocol::{Message, decode, encode};
use std::fmt::Debug;

fn golden(name: &str) -> Vec<u8> {
    let path = format!("{}/tests/golden/{name}.hex", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let text = text.trim();
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).expect("hex"))
        .collect()
}

fn check<M: Message + PartialEq + Debug>(name: &str, value: M) {
    let expected = golden(name);
    let got = encode(&value).expect("encode");
    assert_eq!(got, expected, "{name}: our CDR bytes differ from rosbags'");
    assert_eq!(
        decode::<M>(&expected).expect("decode golden"),
        value,
        "{name}: decode"
    );
}

fn header() -> Header {
    Header {
        stamp: Time {
            sec: 12,
            nanosec: 340_000_000,
        },
        frame_id: "env0".into(),
    }
}

#[test]
fn every_type_matches_rosbags_bytes() {
    check(
        "Time",
        Time {
            sec: -3,
            nanosec: 999,
        },
    );
    check("Header", header());
    check(
        "Image",
        Image {
            header: header(),
            height: 2,
            width: 3,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 9,
            data: (0..18).collect(),
        },
    );
    check(
        "CarAction",
        CarAction {
            steer: -1.0,
            gas: 1.0,
            brake: 0.8,
        },
    );
    check(
        "CarTelemetry",
        CarTelemetry {
            header: header(),
            env_index: 2,
            step: 17,
            x: 220.5,
            y: -52.25,
            heading_rad: -0.085,
            speed_mps: 31.5,
            action: CarAction {
                steer: 0.5,
                gas: 1.0,
                brake: 0.0,
            },
            reward: 10.0,
            off_road: true,
            tiles_visited: 5,
            tiles_total: 291,
        },
    );
    check(
        "EpisodeEvent",
        EpisodeEvent {
            header: header(),
            kind: 1,
            env_index: 0,
            env_id: "CarRacing-dropj-v1".into(),
            seed: 7,
            steps: 1000,
            end_reason: "time_limit".into(),
            episode_return: 812.0,
            grass_rate: 0.125,
            chuckhole_rate: 0.0,
            car_rate: 0.0,
            tiles_visited: 250,
        },
    );
    check(
        "Ping",
        Ping {
            seq: 9,
            sent_ns: 123_456_789_012,
            payload: vec![1, 2, 3],
        },
    );
    check(
        "ServiceStatus",
        ServiceStatus {
            header: header(),
            service: "simulator".into(),
            instance: "sim0".into(),
            pid: 4242,
            protocol_version: 1,
            uptime_secs: 3.5,
            received: 100,
            malformed: 2,
            version_mismatch: 1,
        },
    );
}

#[test]
fn every_registered_type_has_a_golden_file_or_is_listed_here() {
    // New message types must get a golden value in make_golden.py and in the test above.
    let dir = format!("{}/tests/golden", env!("CARGO_MANIFEST_DIR"));
    let mut missing = Vec::new();
    for e in dropj_protocol::schema::registry() {
        let short = e.type_name.rsplit('/').next().unwrap_or(e.type_name);
        if !std::path::Path::new(&format!("{dir}/{short}.hex")).exists() {
            missing.push(e.type_name);
        }
    }
    // Types added by later issues that are covered by the drift test but not (yet) by goldens.
    let allowed: &[&str] = &[];
    missing.retain(|t| !allowed.contains(t));
    assert!(
        missing.is_empty(),
        "no golden bytes for {missing:?}: extend make_golden.py"
    );
}
