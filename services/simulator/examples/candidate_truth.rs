//! The true effect of the MPC's 6 constant candidates from recorded states: each recorded
//! episode is replayed in the simulator (same seed, same actions: the env is deterministic),
//! and from its on-road states at steps 100, 200, … a snapshot is rolled forward with each
//! candidate held for 25 steps. Prints, per candidate, the share of rollouts with the car off
//! the road (no wheel on a tile; and at most two wheels on one) after 5, 15 and 25 steps — the figure a world model's dreams
//! of the same candidates should come close to.
//!
//! `cargo run -p dropj-simulator --example candidate_truth -- RECORDINGS [EPISODES]`

use anyhow::Context;
use dropj_dataset::Dataset;
use dropj_env::Env;
use dropj_protocol::msg::CarAction;
use dropj_simulator::coverage::kind_of_env_id;
use dropj_simulator::{CarEnv, SimConfig};
use std::path::PathBuf;

const MARKS: [u32; 3] = [5, 15, 25];

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let rec = PathBuf::from(
        args.first()
            .context("usage: candidate_truth RECORDINGS [EPISODES]")?,
    );
    let n_eps: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(10);
    let ds = Dataset::open(&[rec]).context("opening the recordings")?;
    let candidates: [(&str, [f32; 3]); 6] = [
        ("straight gas 0.2", [0.0, 0.2, 0.0]),
        ("left gas 0.1", [-1.0, 0.1, 0.0]),
        ("right gas 0.1", [1.0, 0.1, 0.0]),
        ("straight gas 0.1", [0.0, 0.1, 0.0]),
        ("left gas 0.2", [-1.0, 0.2, 0.0]),
        ("right gas 0.2", [1.0, 0.2, 0.0]),
    ];
    let mut off = vec![[0u32; 3]; candidates.len()];
    let mut half = vec![[0u32; 3]; candidates.len()];
    let mut starts = 0u32;
    let mut mismatched = 0u32;
    for r in ds.episodes().iter().rev().take(n_eps) {
        let kind = kind_of_env_id(&r.env_id).context("unknown env id")?;
        let ep = ds.load(r)?;
        let mut env = CarEnv::new(SimConfig {
            render_obs: false,
            ..SimConfig::for_kind(kind)
        });
        env.reset(Some(r.seed))?;
        for (k, a) in ep.actions.iter().enumerate() {
            let step = k + 1;
            let s = env.step(a)?;
            mismatched += (s.info.off_road != ep.off_road[k]) as u32;
            if s.done() {
                break;
            }
            if step % 100 != 0 || ep.off_road[k] {
                continue;
            }
            let snap = env.snapshot().context("snapshot")?;
            starts += 1;
            for (c, (_, act)) in candidates.iter().enumerate() {
                let act = CarAction {
                    steer: act[0],
                    gas: act[1],
                    brake: act[2],
                };
                for t in 1..=25u32 {
                    let done = env.step(&act)?.done();
                    for (i, &m) in MARKS.iter().enumerate() {
                        // Out of the playfield counts as off the road for every later mark.
                        if (done && m >= t) || (m == t && env.wheels_on_road() == 0) {
                            off[c][i] += 1;
                        }
                        if (done && m >= t) || (m == t && env.wheels_on_road() <= 2) {
                            half[c][i] += 1;
                        }
                    }
                    if done {
                        break;
                    }
                }
                env.restore(&snap);
            }
        }
    }
    println!(
        "{starts} on-road start states from {n_eps} episodes (simulator rollouts; replay \
         differs from the recording in {mismatched} off-road flags)"
    );
    println!("  (all four wheels off a tile; in brackets: at most two wheels on one)");
    for (((name, _), o), h) in candidates.iter().zip(off).zip(half) {
        let p = |n: u32| 100.0 * n as f64 / starts.max(1) as f64;
        println!(
            "  {name:<18} off the road after 5 / 15 / 25 steps: {:5.1} % ({:5.1}) {:5.1} % \
             ({:5.1}) {:5.1} % ({:5.1})",
            p(o[0]),
            p(h[0]),
            p(o[1]),
            p(h[1]),
            p(o[2]),
            p(h[2])
        );
    }
    Ok(())
}
