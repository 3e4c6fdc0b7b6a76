//! Dream play's in-process cost per step, harness-free: one τ = 1 sampled dream step and one
//! decode of the new latent, batch 1 (a person's browser session) and batch 4 (the synthetic
//! player), for the quick and the paper's Car Racing (`cr`) architectures. Weights are fresh
//! (the time does not depend on their values). Prints one markdown table, then the PyTorch
//! reference of the original's dream step in the same run (`scripts/reference/torch_dream_step.py`:
//! `next_obs(sample=True, T=1)` + `decode_latent`, CR, batch 1, as many threads) beside the `cr`
//! batch-1 row, or "not measured" with the reason:
//! `cargo bench -p dropj-dream-play --bench dream` (or `--profile dev` for the workspace's
//! optimised dev build).

use std::time::Instant;

use dropj_dream_play::model::DreamModel;
use dropj_model_wm::checkpoint::Manifest;
use dropj_model_wm::config::{ArchConfig, TrainConfig};
use dropj_model_wm::{StepMode, WorldModel};
use dropj_protocol::msg::CarAction;
use rand::SeedableRng;

fn median_ms(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn p99_ms(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[(v.len() * 99 / 100).min(v.len() - 1)]
}

fn main() {
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2);
    let mut cr1 = None;
    println!(
        "| arch | batch | step p50 ms | decode p50 ms | step+decode p50 ms | p99 ms | steps/s (one thread of calls) |"
    );
    println!("|---|---|---|---|---|---|---|");
    for name in ["quick", "cr"] {
        let Some(arch) = ArchConfig::preset(name) else {
            continue;
        };
        let device = dropj_model_wm::device(false);
        let Ok(wm) = WorldModel::new(&arch, &device) else {
            continue;
        };
        let model = DreamModel::from_parts(
            wm,
            Manifest::new(arch.clone(), TrainConfig::default()),
            device,
        );
        for batch in [1usize, 4] {
            let mut states = vec![model.initial_state(vec![0.1; model.z_dim()]); batch];
            let actions = vec![
                CarAction {
                    steer: -1.0,
                    gas: 1.0,
                    brake: 0.0
                };
                batch
            ];
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
            let (mut step, mut dec, mut both) = (Vec::new(), Vec::new(), Vec::new());
            for i in 0..230 {
                let t0 = Instant::now();
                let next = model
                    .step(&states, &actions, StepMode::Sample(1.0), &mut rng)
                    .expect("step");
                let t1 = Instant::now();
                let frames = model.decode(&next).expect("decode");
                let t2 = Instant::now();
                assert_eq!(frames.len(), batch);
                states = next;
                if i >= 30 {
                    step.push((t1 - t0).as_secs_f64() * 1e3);
                    dec.push((t2 - t1).as_secs_f64() * 1e3);
                    both.push((t2 - t0).as_secs_f64() * 1e3);
                }
            }
            let p50 = median_ms(both.clone());
            if name == "cr" && batch == 1 {
                cr1 = Some(p50);
            }
            println!(
                "| {name} | {batch} | {:.2} | {:.2} | {p50:.2} | {:.2} | {:.0} |",
                median_ms(step),
                median_ms(dec),
                p99_ms(both),
                batch as f64 * 1e3 / p50
            );
        }
    }
    println!();
    match dropj_tests::torch::run_reference(
        "torch_dream_step.py",
        &["--threads", &threads.to_string()],
    ) {
        Ok(v) => match (v["median_ms"].as_f64(), cr1) {
            (Some(t), Some(ours)) => {
                println!(
                    "| PyTorch {} (the original's next_obs sample + decode_latent) | cr | 1 | step+decode p50 {t:.2} ms | {threads} threads |",
                    v["torch"].as_str().unwrap_or("?")
                );
                println!(
                    "cr, batch 1, step + decode: dropj {ours:.2} ms vs PyTorch {t:.2} ms = {:.1}× faster",
                    t / ours
                );
            }
            _ => println!("PyTorch reference: not measured (no median in its output or no cr row)"),
        },
        Err(why) => println!("PyTorch reference: not measured ({why})"),
    }
}
