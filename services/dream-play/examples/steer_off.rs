//! Does the dream leave the road when it is steered off? From real on-road states (steps 100,
//! 200, … of recorded episodes, the state built as dream play builds its start states), the
//! world model dreams each of the MPC's 6 constant candidates for 25 steps with the planner's
//! deterministic τ = 0.1 mixture mean, and the decoded frames are read as the synthetic player
//! reads them (green under the car). Prints, per candidate, the share of dreams with the car on
//! the grass after 5, 15 and 25 steps. A model that learned what hard steering does shows high
//! shares for the hard-left/right candidates and low ones for straight ahead. Then the other
//! way: from off-road states that the recording leaves for the road within 30 steps, the
//! recorded actions are dreamt and the share of dreams back on the road is printed.
//!
//! `cargo run -p dropj-dream-play --example steer_off -- CHECKPOINT RECORDINGS [EPISODES]`

use anyhow::Context;
use dropj_dataset::Dataset;
use dropj_dream_play::model::DreamModel;
use dropj_dream_play::start::states_of_episode;
use dropj_dream_play::vision;
use dropj_model_wm::model::StepMode;
use dropj_protocol::msg::CarAction;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (ckpt, rec) = match (args.first(), args.get(1)) {
        (Some(c), Some(r)) => (PathBuf::from(c), PathBuf::from(r)),
        _ => anyhow::bail!("usage: steer_off CHECKPOINT RECORDINGS [EPISODES]"),
    };
    let n_eps: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(10);
    let model = DreamModel::load(&ckpt).context("loading the checkpoint")?;
    let ds = Dataset::open(&[rec]).context("opening the recordings")?;
    let size = model.size_px();
    let mut starts = Vec::new();
    for r in ds.episodes().iter().rev().take(n_eps) {
        let ep = ds.load(r)?;
        // On-road states only (the recorded flag after the step that led there).
        let ks: Vec<usize> = (100..ep.frames.len())
            .step_by(100)
            .filter(|&k| !ep.off_road[k - 1])
            .collect();
        starts.extend(states_of_episode(
            &model,
            &ep.frames,
            ep.width,
            ep.height,
            &ep.actions,
            &ks,
        )?);
    }
    let candidates: [(&str, [f32; 3]); 6] = [
        ("straight gas 0.2", [0.0, 0.2, 0.0]),
        ("left gas 0.1", [-1.0, 0.1, 0.0]),
        ("right gas 0.1", [1.0, 0.1, 0.0]),
        ("straight gas 0.1", [0.0, 0.1, 0.0]),
        ("left gas 0.2", [-1.0, 0.2, 0.0]),
        ("right gas 0.2", [1.0, 0.2, 0.0]),
    ];
    let start_frames = model.decode(&starts)?;
    let unsafe0 = start_frames
        .iter()
        .filter(|f| vision::look(f, size).is_unsafe())
        .count();
    println!(
        "{} on-road start states from {n_eps} episodes ({unsafe0} of them look unsafe decoded)",
        starts.len()
    );
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for (name, a) in candidates {
        let act = CarAction {
            steer: a[0],
            gas: a[1],
            brake: a[2],
        };
        let mut states = starts.clone();
        let mut shares = Vec::new();
        for t in 1..=25 {
            states = model.step(
                &states,
                &vec![act; states.len()],
                StepMode::Mean(0.1),
                &mut rng,
            )?;
            if [5, 15, 25].contains(&t) {
                let frames = model.decode(&states)?;
                let u = frames
                    .iter()
                    .filter(|f| vision::look(f, size).is_unsafe())
                    .count();
                shares.push(100.0 * u as f64 / states.len().max(1) as f64);
            }
        }
        println!(
            "  {name:<18} on grass after 5 / 15 / 25 steps: {:5.1} % {:5.1} % {:5.1} %",
            shares[0], shares[1], shares[2]
        );
    }
    recoveries(&model, &ds, n_eps)?;
    Ok(())
}

/// From off-road states whose recording is back on the road 30 steps later, the recorded
/// actions are dreamt open loop (τ = 0.1 mean): does the dream bring the car back too?
fn recoveries(model: &DreamModel, ds: &Dataset, n_eps: usize) -> anyhow::Result<()> {
    const AHEAD: usize = 30;
    let size = model.size_px();
    let (mut n, mut back, mut off_at_start) = (0usize, 0usize, 0usize);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for r in ds.episodes().iter().rev().take(n_eps) {
        let ep = ds.load(r)?;
        let mut ks = Vec::new();
        let mut k = 60;
        while k + AHEAD < ep.frames.len() {
            if ep.off_road[k - 1] && !ep.off_road[k + AHEAD - 1] {
                ks.push(k);
                k += AHEAD;
            } else {
                k += 1;
            }
        }
        if ks.is_empty() {
            continue;
        }
        let mut states =
            states_of_episode(model, &ep.frames, ep.width, ep.height, &ep.actions, &ks)?;
        off_at_start += model
            .decode(&states)?
            .iter()
            .filter(|f| vision::look(f, size).is_unsafe())
            .count();
        for t in 0..AHEAD {
            let acts: Vec<CarAction> = ks.iter().map(|&k| ep.actions[k + t]).collect();
            states = model.step(&states, &acts, StepMode::Mean(0.1), &mut rng)?;
        }
        n += ks.len();
        back += model
            .decode(&states)?
            .iter()
            .filter(|f| !vision::look(f, size).is_unsafe())
            .count();
    }
    println!(
        "recoveries: {n} off-road states whose recording is back on the road {AHEAD} steps later \
         ({off_at_start} look unsafe decoded); the dream of the recorded actions is back on the \
         road in {back} ({:.1} %)",
        100.0 * back as f64 / n.max(1) as f64
    );
    Ok(())
}
