//! `cargo bench -p dropj-reward-trainer --bench reward`: the preference ensemble's training step
//! (128 pairs × 2 segments × 20 steps of 547 values, forward, backward and Adam over the three
//! members) and its inference on 225 rows (MPC's 15 candidates × 15 steps), on this crate's
//! engine (hand-written passes on `gemm`) and on burn's flex CPU backend with autodiff (the same
//! architecture and loss), medians over `RW_BENCH_REPS` (default 10) after 2 warm-up calls,
//! printed as a markdown table (`RW_BENCH_SKIP_BURN=1` leaves burn out, for profiling). The
//! PyTorch column comes from `scripts/reference/torch_reward.py` (the original code's ensemble,
//! same step and inference), run in the same bench run with `.venv-torch/bin/python` (`make
//! bench-deps` installs it; or `DROPJ_TORCH_PYTHON`) and the same thread count; when it cannot
//! run, the column says "not measured" and a line below says why (`RW_BENCH_SKIP_TORCH=1`
//! leaves it out).

use std::time::Instant;

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::activation::{leaky_relu, relu, tanh};
use dropj_model_reward::{CR_INPUT, PrefEnsemble, PrefLabels};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const PAIRS: usize = 128;
const K: usize = 20;
const ROWS_MPC: usize = 225;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time_ms(reps: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..2 {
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

#[derive(Module, Debug)]
struct Member {
    l0: Linear,
    l1: Linear,
    l2: Linear,
    l3: Linear,
}

impl Member {
    fn new(d: usize, device: &Device) -> Member {
        Member {
            l0: LinearConfig::new(d, 256).init(device),
            l1: LinearConfig::new(256, 256).init(device),
            l2: LinearConfig::new(256, 256).init(device),
            l3: LinearConfig::new(256, 1).init(device),
        }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let x = leaky_relu(self.l0.forward(x), 0.01);
        let x = leaky_relu(self.l1.forward(x), 0.01);
        let x = leaky_relu(self.l2.forward(x), 0.01);
        tanh(self.l3.forward(x))
    }
}

#[derive(Module, Debug)]
struct Ensemble {
    members: Vec<Member>,
}

/// Σ over members of the batch mean of BCEWithLogits(R₁ − R₂, μ); `x` is `[pairs·2·k, d]`
/// laid out pair by pair, segment a then b.
fn burn_loss(e: &Ensemble, x: &Tensor<2>, mu: &Tensor<1>, pairs: usize) -> Tensor<1> {
    let mut total: Option<Tensor<1>> = None;
    for m in &e.members {
        let r = m.forward(x.clone()).reshape([pairs, 2, K]).sum_dim(2);
        let r = r.reshape([pairs, 2]);
        let logit = (r.clone().narrow(1, 0, 1) - r.narrow(1, 1, 1)).reshape([pairs]);
        let bce =
            relu(logit.clone()) - logit.clone() * mu.clone() + logit.abs().neg().exp().log1p();
        let l = bce.mean();
        total = Some(match total {
            Some(t) => t + l,
            None => l,
        });
    }
    total.expect("three members")
}

fn main() {
    let reps: usize = std::env::var("RW_BENCH_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    let threads = rayon::current_num_threads();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let d = CR_INPUT;
    let mut labels = PrefLabels::new(d, K);
    for _ in 0..PAIRS {
        let a: Vec<f32> = (0..K * d).map(|_| rng.random_range(-1.0..1.0)).collect();
        let b: Vec<f32> = (0..K * d).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mu = [0.0, 0.25, 0.5, 0.75, 1.0][rng.random_range(0..5)];
        labels.push(&a, &b, mu).expect("label");
    }
    let rows: Vec<f32> = (0..ROWS_MPC * d)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();

    // this crate: one epoch of 128 pairs is one step
    let mut ens = PrefEnsemble::new(d, 1);
    let cfg = dropj_model_reward::PrefTrainConfig {
        epochs: 1,
        ..Default::default()
    };
    let ours_step = time_ms(reps, || {
        ens.train(&labels, &cfg, |_, _| {}).expect("step");
    });
    let ours_infer = time_ms(reps * 5, || {
        std::hint::black_box(ens.reward(&rows).expect("reward"));
    });

    let (burn_step, burn_infer) = if std::env::var("RW_BENCH_SKIP_BURN").is_ok() {
        (f64::NAN, f64::NAN)
    } else {
        burn_figures(reps, d)
    };

    let torch = torch_figures(threads, reps);
    let (torch_step, torch_infer) = match &torch {
        Ok((s, i)) => (format!("{s:.1} ms"), format!("{i:.2} ms")),
        Err(_) => ("not measured".to_string(), "not measured".to_string()),
    };
    let ratio = |torch: Option<f64>, ours: f64| match torch {
        Some(t) => format!("{:.2}×", t / ours),
        None => "–".to_string(),
    };
    let t = torch.as_ref().ok();

    println!("preference ensemble, Car Racing (D = 547), {threads} threads, median of {reps}:\n");
    println!("| what | dropj-reward-trainer (gemm) | burn flex | PyTorch | PyTorch / ours |");
    println!("|---|---|---|---|---|");
    println!(
        "| training step, 128 pairs × 2 × 20 | {ours_step:.1} ms | {} | {torch_step} | {} |",
        shown(burn_step, 1),
        ratio(t.map(|t| t.0), ours_step)
    );
    println!(
        "| inference, 225 rows | {ours_infer:.2} ms | {} | {torch_infer} | {} |",
        shown(burn_infer, 2),
        ratio(t.map(|t| t.1), ours_infer)
    );
    match &torch {
        Ok(_) => println!(
            "\nPyTorch: scripts/reference/torch_reward.py in the same run, {threads} threads \
             (ratio above 1: this crate is faster)."
        ),
        Err(why) => println!("\nPyTorch: not measured: {why}."),
    }
}

/// Runs `scripts/reference/torch_reward.py`: (training step, inference) in ms, or why not.
fn torch_figures(threads: usize, reps: usize) -> Result<(f64, f64), String> {
    if std::env::var("RW_BENCH_SKIP_TORCH").is_ok() {
        return Err("RW_BENCH_SKIP_TORCH is set".into());
    }
    let v = dropj_tests::torch::run_reference(
        "torch_reward.py",
        &[
            "--threads",
            &threads.to_string(),
            "--reps",
            &reps.to_string(),
        ],
    )?;
    if v["measured"] != serde_json::Value::Bool(true) {
        return Err(v["why"]
            .as_str()
            .unwrap_or("the script measured nothing")
            .to_string());
    }
    match (v["train_step_ms"].as_f64(), v["inference_225_ms"].as_f64()) {
        (Some(s), Some(i)) => Ok((s, i)),
        _ => Err("torch_reward.py: figures missing".into()),
    }
}

/// burn (flex, autodiff): (training step, inference) in ms.
fn burn_figures(reps: usize, d: usize) -> (f64, f64) {
    let ad = Device::flex().autodiff();
    let mut e = Ensemble {
        members: (0..3).map(|_| Member::new(d, &ad)).collect(),
    };
    let mut opt = AdamConfig::new().init();
    let x = Tensor::<2>::random([PAIRS * 2 * K, d], Distribution::Default, &ad);
    let mu = Tensor::<1>::random([PAIRS], Distribution::Default, &ad);
    let burn_step = time_ms(reps, || {
        let loss = burn_loss(&e, &x, &mu, PAIRS);
        let g = GradientsParams::from_grads(loss.backward(), &e);
        e = opt.step(3e-4, e.clone(), g);
        let _ = e.members[0].l3.weight.val().into_data(); // sync
    });
    let dev = Device::flex();
    let e_inf = Ensemble {
        members: (0..3).map(|_| Member::new(d, &dev)).collect(),
    };
    let xr = Tensor::<2>::random([ROWS_MPC, d], Distribution::Default, &dev);
    let burn_infer = time_ms(reps * 5, || {
        let mut acc: Option<Tensor<2>> = None;
        for m in &e_inf.members {
            let r = m.forward(xr.clone());
            acc = Some(match acc {
                Some(a) => a + r,
                None => r,
            });
        }
        let _ = (acc.expect("members") / 3.0).into_data();
    });
    (burn_step, burn_infer)
}

/// A timing in ms, or "skipped" when it was not run (NaN).
fn shown(ms: f64, digits: usize) -> String {
    if ms.is_nan() {
        "skipped".into()
    } else {
        format!("{ms:.digits$} ms")
    }
}
