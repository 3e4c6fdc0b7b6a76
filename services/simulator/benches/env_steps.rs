//! `cargo bench -p dropj-simulator --bench env_steps`: environment steps per second with
//! observation frames on one thread (CR 84×84, OCR 128×128), physics-only steps, reset time,
//! and the ratio against gymnasium CarRacing-v3 (`state_pixels`). Prints a markdown table.
//!
//! The gymnasium figure is measured in the same run by the repository's reference script,
//! `python3 scripts/reference/gym_car_racing.py` (same action pattern; `make bench-deps` installs
//! gymnasium). When it cannot run (no python3, no gymnasium, an error) the ratio column says
//! "not measured" and the bench prints why: a ratio is only ever against a figure of this run.
//! `DROPJ_BENCH_STEPS` sets the steps per row (default 20 000), `DROPJ_BENCH_ONLY` one row by
//! name, `DROPJ_GYM_STEPS` the reference's steps (default 600, ≈ 5 s).

use dropj_env::Env;
use dropj_protocol::msg::CarAction;
use dropj_simulator::{CarEnv, EnvKind, SimConfig};
use std::time::Instant;

fn action(i: usize) -> CarAction {
    CarAction {
        steer: ((i as f32) * 0.05).sin() * 0.6,
        gas: if i % 9 < 6 { 0.8 } else { 0.0 },
        brake: if i.is_multiple_of(50) { 0.8 } else { 0.0 },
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

/// The reference script, from this crate's folder.
const GYM_SCRIPT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../scripts/reference/gym_car_racing.py"
);

/// Runs the gymnasium reference; its steps per second, or why there is none.
fn gymnasium_steps_per_sec() -> Result<(f64, String), String> {
    let steps = std::env::var("DROPJ_GYM_STEPS").unwrap_or_else(|_| "600".into());
    let out = std::process::Command::new("python3")
        .arg(GYM_SCRIPT)
        .arg(&steps)
        .output()
        .map_err(|e| format!("cannot run python3: {e}"))?;
    let stdout = String::from_utf8_lossy(&out.stdout).trim().to_string();
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let last = stderr.lines().rev().find(|l| !l.trim().is_empty());
        let hint = if stderr.contains("ModuleNotFoundError") {
            " (make bench-deps installs gymnasium, box2d and pygame)"
        } else {
            ""
        };
        return Err(format!(
            "scripts/reference/gym_car_racing.py failed ({}): {}{hint}",
            out.status,
            last.unwrap_or("no stderr")
        ));
    }
    // `gymnasium 1.x CarRacing-v3 state_pixels: 131.2 steps/s, reset 17.5 ms`
    let words: Vec<&str> = stdout.split_whitespace().collect();
    words
        .windows(2)
        .find(|w| w[1].starts_with("steps/s"))
        .and_then(|w| w[0].parse::<f64>().ok())
        .filter(|v| v.is_finite() && *v > 0.0)
        .map(|v| (v, stdout.clone()))
        .ok_or_else(|| format!("no steps/s figure in the reference's output: {stdout:?}"))
}

fn main() {
    let gym = gymnasium_steps_per_sec();
    match &gym {
        Ok((_, line)) => println!("gymnasium reference, measured now: {line}\n"),
        Err(why) => println!("gymnasium reference: not measured: {why}\n"),
    }
    let gym = gym.ok().map(|(v, _)| v);
    let n = std::env::var("DROPJ_BENCH_STEPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20_000usize);
    match gym {
        Some(g) => println!(
            "| env | frames | steps/s (1 thread) | × gymnasium ({g:.0} steps/s, this run) | reset (ms) |"
        ),
        None => println!("| env | frames | steps/s (1 thread) | × gymnasium | reset (ms) |"),
    }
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
        let ratio = gym.map_or_else(
            || "not measured".to_string(),
            |g| format!("{:.0}×", sps / g),
        );
        println!("| {name} | {frames} | {sps:.0} | {ratio} | {reset:.2} |");
    }
}
