//! `cargo bench -p dropj-simulator --bench env_steps`: environment steps per second with
//! observation frames on one thread (CR 84×84, OCR 128×128), physics-only steps, reset time,
//! and the ratio against gymnasium CarRacing-v3 (`state_pixels`). Prints a markdown table.
//!
//! The gymnasium figure: `DROPJ_GYM_STEPS_PER_SEC` if set (measure it with
//! `python3 services/simulator/benches/gym_steps.py`), else the issue's ≈150 steps/s.
//! `DROPJ_BENCH_STEPS` sets the steps per row (default 20 000), `DROPJ_BENCH_ONLY` one row by name.

use dropj_env::Env;
use dropj_protocol::msg::CarAction;
use dropj_simulator::{CarEnv, EnvKind, SimConfig};
use std::time::Instant;

fn action(i: usize) -> CarAction {
    CarAction {
        steer: ((i as f32) * 0.05).sin() * 0.6,
        gas: if i % 9 < 6 { 0.8 } else { 0.0 },
        brake: if i % 50 == 0 { 0.8 } else { 0.0 },
    }
}

/// Steps per second over `n` steps (resetting at episode ends, reset time excluded).
fn steps_per_sec(cfg: SimConfig, n: usize) -> f64 {
    let mut env = CarEnv::new(cfg);
    let mut seed = 0;
    env.reset(Some(seed)).expect("reset");
    let mut busy = 0.0;
    let mut i = 0;
    while i < n {
        let t = Instant::now();
        let mut done = false;
        while i < n && !done {
            done = env.step(&action(i)).expect("step").done();
            i += 1;
        }
        busy += t.elapsed().as_secs_f64();
        if done {
            seed += 1;
            env.reset(Some(seed)).expect("reset");
        }
    }
    n as f64 / busy
}

fn reset_ms(cfg: SimConfig, n: u64) -> f64 {
    let mut env = CarEnv::new(cfg);
    let t = Instant::now();
    for seed in 0..n {
        env.reset(Some(seed)).expect("reset");
    }
    t.elapsed().as_secs_f64() * 1000.0 / n as f64
}

fn main() {
    let gym: f64 = std::env::var("DROPJ_GYM_STEPS_PER_SEC")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(150.0);
    let gym_src = if std::env::var("DROPJ_GYM_STEPS_PER_SEC").is_ok() {
        "measured here (gym_steps.py)"
    } else {
        "issue's figure"
    };
    let n = std::env::var("DROPJ_BENCH_STEPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20_000usize);
    println!(
        "| env | frames | steps/s (1 thread) | × gymnasium ({gym:.0} steps/s, {gym_src}) | reset (ms) |"
    );
    println!("|---|---|---:|---:|---:|");
    if std::env::var("DROPJ_BENCH_LANCZOS").is_ok() {
        let mut env = CarEnv::new(SimConfig::for_kind(EnvKind::Cr));
        env.reset(Some(0)).expect("reset");
        for i in 0..100 {
            env.step(&action(i)).expect("step");
        }
        let raw = env.raw_frame().clone();
        let l = dropj_simulator::render::LanczosH::new(96, 84);
        let mut out = vec![0u8; 84 * 84 * 3];
        for (name, fast) in [("exact", false), ("fast", true)] {
            let t = Instant::now();
            for _ in 0..10000 {
                if fast {
                    l.apply_fast(std::hint::black_box(&raw.data), 84, &mut out);
                } else {
                    l.apply(std::hint::black_box(&raw.data), 84, &mut out);
                }
            }
            println!(
                "lanczos {name}: {:.2} us",
                t.elapsed().as_secs_f64() * 100.0
            );
        }
    }
    // `DROPJ_BENCH_ONLY=CR` (a row name prefix) measures only the matching rows (for profiling).
    let only = std::env::var("DROPJ_BENCH_ONLY").unwrap_or_default();
    for (name, kind, render) in [
        ("CR", EnvKind::Cr, true),
        ("OCR chuckholes", EnvKind::OcrChuck, true),
        ("OCR chuckholes + cars", EnvKind::OcrCars, true),
        ("CR physics only", EnvKind::Cr, false),
    ] {
        if !only.is_empty() && name != only {
            continue;
        }
        let cfg = SimConfig {
            render_obs: render,
            ..SimConfig::for_kind(kind)
        };
        let sps = steps_per_sec(cfg.clone(), n);
        let reset = reset_ms(cfg, 50);
        let frames = if render {
            format!("{0}×{0}", kind.obs_size())
        } else {
            "none".to_string()
        };
        println!(
            "| {name} | {frames} | {sps:.0} | {:.0}× | {reset:.2} |",
            sps / gym
        );
    }
}
