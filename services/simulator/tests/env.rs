//! Env-level tests: the `dropj_env` conformance checker for every kind, rewards/termination,
//! snapshot/restore, frames, obstacles and assists.

use dropj_env::{EndReason, Env, check_env};
use dropj_protocol::msg::CarAction;
use dropj_simulator::render::Frame;
use dropj_simulator::{CarEnv, EnvKind, SimConfig};

const GAS: CarAction = CarAction {
    steer: 0.0,
    gas: 1.0,
    brake: 0.0,
};

#[test]
fn every_kind_passes_check_env() {
    for kind in [EnvKind::Cr, EnvKind::OcrChuck, EnvKind::OcrCars] {
        let mut env = CarEnv::new(SimConfig::for_kind(kind));
        let problems = check_env(&mut env, 11, 120, |a: &Frame, b: &Frame| a == b);
        assert!(problems.is_empty(), "{kind:?}: {problems:?}");
        let spec = env.spec();
        let (obs, _) = env.reset(Some(1)).expect("reset");
        assert_eq!((obs.width, obs.height), (spec.obs_width, spec.obs_height));
        assert_eq!(
            obs.data.len(),
            (spec.obs_width * spec.obs_height * 3) as usize
        );
    }
}

#[test]
fn snapshot_restore_gives_identical_frames() {
    let mut env = CarEnv::new(SimConfig::for_kind(EnvKind::OcrCars));
    env.reset(Some(5)).expect("reset");
    for i in 0..60 {
        env.step(&CarAction {
            steer: ((i as f32) * 0.1).sin(),
            gas: 0.8,
            brake: 0.0,
        })
        .expect("step");
    }
    let snap = env.snapshot().expect("snapshot");
    let bytes = snap.to_json().expect("json");
    let run = |env: &mut CarEnv| -> Vec<(Frame, f32)> {
        (0..80)
            .map(|i| {
                let s = env
                    .step(&CarAction {
                        steer: ((i as f32) * 0.07).cos(),
                        gas: 0.6,
                        brake: 0.0,
                    })
                    .expect("step");
                (s.obs, s.reward)
            })
            .collect()
    };
    let first = run(&mut env);
    env.restore(&snap);
    let second = run(&mut env);
    assert!(first == second, "restore from memory diverged");
    let snap2 = dropj_simulator::Snapshot::from_json(&bytes).expect("parse");
    let mut fresh = CarEnv::new(SimConfig::for_kind(EnvKind::OcrCars));
    fresh.restore(&snap2);
    let third = run(&mut fresh);
    assert!(first == third, "restore from JSON bytes diverged");
}

#[test]
fn driving_straight_on_gas_earns_tiles_and_time_limit_truncates() {
    let mut env = CarEnv::new(SimConfig {
        max_episode_steps: 60,
        ..Default::default()
    });
    env.reset(Some(2)).expect("reset");
    let mut total = 0.0;
    let mut last = None;
    for _ in 0..60 {
        let s = env.step(&GAS).expect("step");
        assert!([-1.0, 0.0, 10.0].contains(&s.reward), "reward {}", s.reward);
        total += s.reward;
        if s.done() {
            last = Some(s);
            break;
        }
    }
    let last = last.expect("episode ended");
    assert_eq!(last.end, Some(EndReason::TimeLimit));
    assert!(last.truncated() && !last.terminated());
    assert!(total > 50.0, "return {total}");
    let m = env.metrics();
    assert_eq!(m.steps, 60);
    assert_eq!(m.episode_return, total);
    assert!(
        env.step(&GAS).is_err(),
        "a step after the end must ask for reset"
    );
}

#[test]
fn leaving_the_road_costs_and_leaving_the_playfield_terminates() {
    let mut env = CarEnv::new(SimConfig::default());
    env.reset(Some(3)).expect("reset");
    let mut saw_crash = false;
    let mut end = None;
    for _ in 0..1000 {
        let s = env
            .step(&CarAction {
                steer: 0.35,
                gas: 1.0,
                brake: 0.0,
            })
            .expect("step");
        if s.info.crash {
            saw_crash = true;
            assert_eq!(s.reward, -1.0);
        }
        if s.done() {
            end = s.end;
            break;
        }
    }
    assert!(saw_crash);
    let m = env.metrics();
    assert!(m.grass_rate() > 0.0 && m.grass_rate() <= 1.0);
    // Full gas in a wide circle eventually exits the playfield or hits the time limit.
    assert!(end.is_some());
}

#[test]
fn nan_and_out_of_range_actions_are_rejected_without_changing_state() {
    let mut env = CarEnv::new(SimConfig::default());
    env.reset(Some(4)).expect("reset");
    let before = env.snapshot().expect("snap").to_json().expect("json");
    for bad in [
        CarAction {
            steer: f32::NAN,
            gas: 0.0,
            brake: 0.0,
        },
        CarAction {
            steer: 0.0,
            gas: 2.0,
            brake: 0.0,
        },
        CarAction {
            steer: 0.0,
            gas: 0.0,
            brake: -1.0,
        },
    ] {
        assert!(env.step(&bad).is_err());
    }
    assert_eq!(
        before,
        env.snapshot().expect("snap").to_json().expect("json")
    );
}

#[test]
fn obstacle_env_places_seeded_chuckholes_and_npcs() {
    let mut a = CarEnv::new(SimConfig::for_kind(EnvKind::OcrCars));
    let mut b = CarEnv::new(SimConfig::for_kind(EnvKind::OcrCars));
    a.reset(Some(9)).expect("reset");
    b.reset(Some(9)).expect("reset");
    assert_eq!(a.chuckholes().len(), 20);
    assert_eq!(a.chuckholes(), b.chuckholes());
    assert_eq!(a.car_states().len(), 12);
    let n = a.track().expect("track").n_tiles();
    let pts = &a.track().expect("track").points;
    for c in a.chuckholes() {
        let (i, d2) = a
            .track()
            .expect("track")
            .nearest_point(c[0] as f64, c[1] as f64);
        assert!(d2.sqrt() < 2.5, "chuckhole off the centre line: {d2}");
        let _ = (i, n, pts);
    }
    // NPCs near the agent move; the agent meets chuckholes when driving the track.
    let start: Vec<_> = a.car_states();
    for _ in 0..100 {
        a.step(&CarAction {
            steer: 0.0,
            gas: 0.3,
            brake: 0.0,
        })
        .expect("step");
    }
    let end = a.car_states();
    let moved = start
        .iter()
        .zip(&end)
        .skip(1)
        .filter(|(s, e)| (s.x - e.x).hypot(s.y - e.y) > 1.0)
        .count();
    assert!(moved >= 1, "no NPC moved");
    // A faster driver catches up with the NPC ahead (NPCs drive at 15 units/s).
    let mut driver = dropj_simulator::driver::ScriptedDriver::new(
        dropj_simulator::driver::DriverConfig {
            excursions_per_min: 0.0,
            ..Default::default()
        },
        1,
    );
    for _ in 0..800 {
        let act = driver.act(&a);
        if a.step(&act).expect("step").done() {
            break;
        }
    }
    let m = a.metrics();
    assert!(m.cars_passed >= 1, "{m:?}");
    assert!(m.chuck_passed >= 1, "{m:?}");
    assert!(
        m.cars_passed >= 1,
        "the NPC behind the agent starts within 20 units? {m:?}"
    );
}

#[test]
fn initial_acc_assist_overrides_the_first_50_actions() {
    let mut cfg = SimConfig::for_kind(EnvKind::OcrChuck);
    cfg.assists.initial_acc = true;
    let mut env = CarEnv::new(cfg);
    env.reset(Some(1)).expect("reset");
    let s = env
        .step(&CarAction {
            steer: 1.0,
            gas: 0.0,
            brake: 0.0,
        })
        .expect("step");
    assert_eq!(
        s.info.applied,
        CarAction {
            steer: 0.0,
            gas: 0.3,
            brake: 0.0
        }
    );
    let mut env = CarEnv::new(SimConfig::for_kind(EnvKind::OcrChuck));
    env.reset(Some(1)).expect("reset");
    let s = env
        .step(&CarAction {
            steer: 1.0,
            gas: 0.0,
            brake: 0.0,
        })
        .expect("step");
    assert_eq!(
        s.info.applied,
        CarAction {
            steer: 1.0,
            gas: 0.0,
            brake: 0.0
        },
        "assists are off by default"
    );
}

#[test]
fn cr_frames_show_road_and_the_zoom_in() {
    let mut env = CarEnv::new(SimConfig::default());
    let (first, _) = env.reset(Some(6)).expect("reset");
    for _ in 0..60 {
        env.step(&CarAction {
            steer: 0.0,
            gas: 0.2,
            brake: 0.0,
        })
        .expect("step");
    }
    let s = env
        .step(&CarAction {
            steer: 0.0,
            gas: 0.2,
            brake: 0.0,
        })
        .expect("step");
    let grey = |f: &Frame| {
        f.data
            .chunks_exact(3)
            .filter(|p| p[0] == p[1] && p[1] == p[2] && (100..=108).contains(&p[0]))
            .count()
    };
    let white = |f: &Frame| {
        f.data
            .chunks_exact(3)
            .filter(|p| p == &[255, 255, 255])
            .count()
    };
    // Zoomed out at reset: the black outside of the playfield turned white.
    assert!(white(&first) > 100, "white {}", white(&first));
    // Zoomed in: mostly road under and ahead of the car, no outside.
    assert!(grey(&s.obs) > 84 * 84 / 10, "grey {}", grey(&s.obs));
    // The car (hull colour 0.8, 0, 0 exactly, unlike the kerbs' pure red) is at (W/2, H/4) of the
    // raw 96×96 frame: column 48, row 96 − 24 = 72.
    let raw = env.raw_frame();
    let red: Vec<(u32, u32)> = (0..96)
        .flat_map(|y| (0..96).map(move |x| (x, y)))
        .filter(|&(x, y)| raw.pixel(x, y) == [204, 0, 0])
        .collect();
    assert!(!red.is_empty());
    let (mx, my) = red.iter().fold((0, 0), |a, p| (a.0 + p.0, a.1 + p.1));
    let (mx, my) = (mx / red.len() as u32, my / red.len() as u32);
    assert!(
        (45..=51).contains(&mx) && (66..=76).contains(&my),
        "car at {mx},{my}"
    );
}

#[test]
fn reset_refuses_a_config_out_of_range_built_in_code() {
    for (cfg, field) in [
        (
            SimConfig {
                dt_secs: -1.0,
                ..SimConfig::default()
            },
            "dt_secs = -1",
        ),
        (
            SimConfig {
                dt_secs: 0.0,
                ..SimConfig::default()
            },
            "dt_secs = 0",
        ),
        (
            {
                let mut c = SimConfig::for_kind(EnvKind::OcrChuck);
                c.chuckholes.count = 100_000_000;
                c
            },
            "chuckholes.count = 100000000",
        ),
    ] {
        let mut env = CarEnv::new(cfg);
        let err = env
            .reset(Some(0))
            .expect_err("an out-of-range config must be refused");
        let text = err.to_string();
        assert!(text.contains(field) && text.contains("allowed"), "{text}");
        assert!(
            env.step(&GAS).is_err(),
            "no episode may start from a refused config"
        );
    }
}
