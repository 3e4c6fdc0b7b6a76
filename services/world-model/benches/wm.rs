//! `cargo bench -p dropj-world-model --bench wm`: VAE and MDN-RNN training steps (forward,
//! backward and the Adam update) on both training engines, `dropj-kernels` (the CPU default)
//! and burn's flex CPU backend, and one 15×15 batched dream rollout on burn, side by side with
//! PyTorch for the same architectures and thread count, printed as a markdown table with
//! ratios. The PyTorch reference is the repository's `scripts/reference/torch_world_model.py`,
//! run in the same bench run with `.venv-torch/bin/python` (`make bench-deps` installs it; or
//! `DROPJ_TORCH_PYTHON`). When it cannot run, its column says "not measured" and the table is
//! followed by the reason; no stored figure stands in for it. Knobs: `WM_BENCH_REPS` (default
//! 10), `WM_BENCH_SKIP_TORCH=1`, `WM_BENCH_THREADS=n` (both sides; default: all cores),
//! `WM_BENCH_ONLY=text` (time only the rows whose name contains `text`, e.g. `quick`; for
//! profiling).

use std::time::Instant;

use burn::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::Distribution;
use dropj_kernels::adam::Adam;
use dropj_kernels::mdn::{MdnBatch, MdnNet};
use dropj_kernels::vae::{VaeNet, VaeScratch};
use dropj_model_wm::config::ArchConfig;
use dropj_model_wm::mdn::{LstmState, mdn_loss};
use dropj_model_wm::mirror::{mdn_spec, read_params, vae_spec};
use dropj_model_wm::model::WorldModel;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time_ms(reps: usize, warmup: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..warmup {
        f();
    }
    median(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    )
}

fn vae_step_ms(arch: &ArchConfig, reps: usize) -> f64 {
    let ad = Device::flex().autodiff();
    let mut m = WorldModel::new(arch, &ad).expect("model");
    let mut opt = AdamConfig::new().init();
    let s = arch.vae.input_size_px;
    let x = Tensor::<4>::random([32, 3, s, s], Distribution::Default, &ad);
    time_ms(reps, 2, || {
        let out = m.vae.forward(x.clone());
        let loss = m.vae.loss(&out, x.clone()).total;
        let g = GradientsParams::from_grads(loss.backward(), &m.vae);
        m.vae = opt.step(1e-4, m.vae.clone(), g);
        let _ = m.vae.fc_mu.weight.val().into_data(); // sync
    })
}

fn mdn_step_ms(arch: &ArchConfig, reps: usize) -> f64 {
    let ad = Device::flex().autodiff();
    let mut m = WorldModel::new(arch, &ad).expect("model");
    let mut opt = AdamConfig::new()
        .with_grad_clipping(Some(GradientClippingConfig::Value(1.0)))
        .init();
    let d = arch.mdn.z_dim;
    let z = Tensor::<3>::random([32, 32, d], Distribution::Normal(0.0, 1.0), &ad);
    let a = Tensor::<3>::random([32, 32, 3], Distribution::Default, &ad);
    let y = Tensor::<3>::random([32, 32, d], Distribution::Normal(0.0, 1.0), &ad);
    let mask = Tensor::<2>::ones([32, 32], &ad);
    time_ms(reps, 2, || {
        let (p, _) = m.mdn.forward_seq(
            z.clone(),
            a.clone(),
            LstmState::zeros(32, arch.mdn.hidden, &ad),
        );
        let loss = mdn_loss(&p, y.clone(), mask.clone());
        let g = GradientsParams::from_grads(loss.backward(), &m.mdn);
        m.mdn = opt.step(1e-3, m.mdn.clone(), g);
        let _ = m.mdn.head.weight.val().into_data();
    })
}

fn host(t: Tensor<3>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().expect("host copy")
}

/// The same step on `dropj-kernels`: loss + gradient + Adam, batch 32, from burn's initial weights.
fn vae_kernels_ms(arch: &ArchConfig, reps: usize) -> f64 {
    let dev = Device::flex();
    let m = WorldModel::new(arch, &dev).expect("model");
    let net = VaeNet::new(vae_spec(&m.vae).expect("spec")).expect("net");
    let mut params = read_params(&m.vae, net.slots()).expect("params");
    let mut grad = vec![0f32; params.len()];
    let mut adam = Adam::new(params.len(), None);
    let mut scratch = VaeScratch::default();
    let s = arch.vae.input_size_px;
    let x = Tensor::<4>::random([32, 3, s, s], Distribution::Default, &dev)
        .try_into_vec_as::<f32>()
        .expect("x");
    let eps = host(Tensor::<3>::random(
        [1, 32, arch.vae.z_dim],
        Distribution::Normal(0.0, 1.0),
        &dev,
    ));
    time_ms(reps, 2, || {
        net.loss_and_grad(&params, &x, &eps, &mut grad, &mut scratch)
            .expect("fits");
        adam.step(&mut params, &grad, 1e-4);
    })
}

/// The same step on `dropj-kernels`, value clipping 1.0 as the burn row.
fn mdn_kernels_ms(arch: &ArchConfig, reps: usize) -> f64 {
    let dev = Device::flex();
    let m = WorldModel::new(arch, &dev).expect("model");
    let net = MdnNet::new(mdn_spec(&m.mdn).expect("spec")).expect("net");
    let mut params = read_params(&m.mdn, net.slots()).expect("params");
    let mut grad = vec![0f32; params.len()];
    let mut adam = Adam::new(params.len(), Some(1.0));
    let d = arch.mdn.z_dim;
    let z = host(Tensor::<3>::random(
        [32, 32, d],
        Distribution::Normal(0.0, 1.0),
        &dev,
    ));
    let a = host(Tensor::<3>::random(
        [32, 32, 3],
        Distribution::Default,
        &dev,
    ));
    let y = host(Tensor::<3>::random(
        [32, 32, d],
        Distribution::Normal(0.0, 1.0),
        &dev,
    ));
    let mask = vec![1f32; 32 * 32];
    let batch = MdnBatch {
        b: 32,
        t: 32,
        z: &z,
        a: &a,
        target: &y,
        mask: &mask,
    };
    time_ms(reps, 2, || {
        net.loss_and_grad(&params, &batch, &mut grad).expect("fits");
        adam.step(&mut params, &grad, 1e-3);
    })
}

fn rollout_ms(arch: &ArchConfig, reps: usize) -> f64 {
    let dev = Device::flex();
    let m = WorldModel::new(arch, &dev).expect("model");
    let states = vec![m.initial_state(vec![0.1; arch.mdn.z_dim]); 15];
    let actions: Vec<Vec<[f32; 3]>> = (0..15)
        .map(|t| {
            (0..15)
                .map(|s| {
                    [
                        ((s as f32) / 7.0 - 1.0),
                        0.2,
                        if t > 10 { 0.2 } else { 0.0 },
                    ]
                })
                .collect()
        })
        .collect();
    time_ms(reps, 3, || {
        let b = m.batch_from_states(&states, &dev).expect("batch");
        let z = m.rollout_mean(b, &actions, 0.1).expect("rollout");
        assert_eq!(z.len(), 15);
    })
}

/// Runs the PyTorch reference script; the figures as its JSON, or why they were not measured.
fn torch_figures(threads: usize) -> Result<serde_json::Value, String> {
    if std::env::var("WM_BENCH_SKIP_TORCH").is_ok() {
        return Err("WM_BENCH_SKIP_TORCH is set".into());
    }
    dropj_tests::torch::run_reference(
        "torch_world_model.py",
        &[
            "--threads",
            &threads.to_string(),
            "--skip-long",
            "--skip-anomaly",
            "--reps",
            "10",
            "--max-wait",
            "120",
        ],
    )
}

fn main() {
    let reps: usize = std::env::var("WM_BENCH_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    let threads = std::env::var("WM_BENCH_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(2)
        });
    // Both engines run on the global rayon pool; PyTorch gets the same thread count.
    if let Err(e) = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
    {
        eprintln!("rayon pool already set up: {e}");
    }
    let cr = ArchConfig::cr();
    let v64 = ArchConfig::vae64();
    let quick = ArchConfig::quick();
    eprintln!("timing burn flex ({threads} threads, {reps} reps)…");
    let only = std::env::var("WM_BENCH_ONLY").unwrap_or_default();
    type Engine<'a> = Option<Box<dyn Fn() -> f64 + 'a>>;
    type Timed<'a> = (
        &'static str,
        &'static str,
        Box<dyn Fn() -> f64 + 'a>,
        Engine<'a>,
    );
    let all: Vec<Timed> = vec![
        (
            "VAE 84×84 CR (24-48-96-192-384) train step, batch 32",
            "vae84_train_b32",
            Box::new(|| vae_step_ms(&cr, reps)),
            Some(Box::new(|| vae_kernels_ms(&cr, reps))),
        ),
        (
            "VAE 64×64 (32-64-128-256) train step, batch 32",
            "vae64_train_b32",
            Box::new(|| vae_step_ms(&v64, reps)),
            Some(Box::new(|| vae_kernels_ms(&v64, reps))),
        ),
        (
            "VAE 84×84 quick (8-16-32-64-128) train step, batch 32",
            "",
            Box::new(|| vae_step_ms(&quick, reps)),
            Some(Box::new(|| vae_kernels_ms(&quick, reps))),
        ),
        (
            "MDN-RNN CR (LSTM 256, 5 mix) train step, 32 × 32 steps",
            "mdn_train_b32_T32_fused",
            Box::new(|| mdn_step_ms(&cr, reps)),
            Some(Box::new(|| mdn_kernels_ms(&cr, reps))),
        ),
        (
            "MDN-RNN quick (LSTM 128) train step, 32 × 32 steps",
            "",
            Box::new(|| mdn_step_ms(&quick, reps)),
            Some(Box::new(|| mdn_kernels_ms(&quick, reps))),
        ),
        (
            "dream rollout, 15 sequences × 15 steps batched, τ = 0.1 mean (CR)",
            "mpc_replan_batched",
            Box::new(|| rollout_ms(&cr, reps)),
            None,
        ),
    ];
    // PyTorch runs before and after the Rust rows and its figure is the mean of the two runs,
    // so a slow drift in machine load (this is a shared VM) hits both sides alike; the engines
    // alternate row by row for the same reason.
    eprintln!("timing PyTorch (first of two runs)…");
    let torch_before = torch_figures(threads);
    let rows: Vec<(&str, &str, f64, Option<f64>)> = all
        .into_iter()
        .filter(|(name, _, _, _)| name.contains(only.as_str()))
        .map(|(name, key, f, k)| {
            let kernels = k.map(|k| k());
            (name, key, f(), kernels)
        })
        .collect();
    let torch = torch_before.map(|a| {
        eprintln!("timing PyTorch (second of two runs)…");
        let after = torch_figures(threads)
            .map_err(|why| eprintln!("PyTorch second run: {why}; the first run stands alone"))
            .ok();
        (a, after)
    });
    let source = match &torch {
        Ok(_) => "PyTorch, this run (mean of runs before and after)",
        Err(_) => "PyTorch",
    };
    println!(
        "| figure | dropj-kernels ms | burn flex ms | {source} ms | kernels / PyTorch | burn / PyTorch |"
    );
    println!("|---|---|---|---|---|---|");
    for (name, key, ms, kernels) in rows {
        let k = kernels.map_or("—".to_string(), |k| format!("{k:.1}"));
        let (a, b) = match &torch {
            Err(_) if !key.is_empty() => {
                println!("| {name} | {k} | {ms:.1} | not measured | — | — |");
                continue;
            }
            Ok(t) if !key.is_empty() => t,
            _ => {
                println!("| {name} | {k} | {ms:.1} | — | — | — |");
                continue;
            }
        };
        let first = a["results"][key]["median_ms"].as_f64();
        let second = b
            .as_ref()
            .and_then(|b| b["results"][key]["median_ms"].as_f64());
        let t = match (first, second) {
            (Some(x), Some(y)) => {
                eprintln!("PyTorch {key}: {x:.1} ms before, {y:.1} ms after");
                Some((x + y) / 2.0)
            }
            (x, y) => x.or(y),
        };
        let Some(t) = t else {
            println!(
                "| {name} | {k} | {ms:.1} | not measured (no `{key}` in its output) | — | — |"
            );
            continue;
        };
        let note = if key == "mpc_replan_batched" {
            " (PyTorch figure includes reward scoring)"
        } else {
            ""
        };
        let kr = kernels.map_or("—".to_string(), |k| format!("**{:.2}**", k / t));
        println!(
            "| {name}{note} | {k} | {ms:.1} | {t:.1} | {kr} | {:.2} |",
            ms / t
        );
    }
    if let Err(why) = &torch {
        println!();
        println!("PyTorch not measured: {why}.");
    }
}
