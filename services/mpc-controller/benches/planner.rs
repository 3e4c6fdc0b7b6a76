//! `cargo bench -p dropj-mpc-controller --bench planner`: one MPC replan (S = 15, H = 15, the
//! preference ensemble of 3 on `[z | c | h | a]` = 547 values, the paper's `cr` world model)
//! and the deployment compute per env step (encode the frame, advance (c, h), replan every 4
//! steps; the median of blocks of 100 steps, as the PyTorch side's figure is made of medians,
//! with the mean of all steps beside it), beside the original's PyTorch planner in the same
//! run: one candidate at a time with batch 1 as `mpc.py` does it, and batched. The PyTorch side is the repository's
//! `scripts/reference/torch_mpc.py`, run with `.venv-torch/bin/python` (`make bench-deps`, or
//! `DROPJ_TORCH_PYTHON`); when it cannot run, its columns say "not measured" and the reason
//! follows the table. Weights are freshly initialised (timings do not depend on their values).
//! A second table sets the multiply-adds of one env step (counted from the networks' shapes and
//! the replan's own row counts) against this host's matrix-product peak, measured in the same
//! run: the most env steps/s these cores could give.
//! Knobs: `MPC_BENCH_REPS` (default 200), `MPC_BENCH_THREADS` (both sides; default all cores),
//! `MPC_BENCH_SKIP_TORCH=1`, `MPC_BENCH_ONLY=rollout|encode|replan` (time that part alone, for
//! profiling).

use std::time::Instant;

use burn::prelude::*;
use dropj_env::keyboard::scale_action;
use dropj_model_reward::PrefEnsemble;
use dropj_model_reward::checkpoint::{InputFile, Manifest, RewardModel};
use dropj_model_wm::config::ArchConfig;
use dropj_model_wm::frames::frames_to_tensor;
use dropj_model_wm::hostnet::HostWorldModel;
use dropj_model_wm::{WorldModel, WorldModelState};
use dropj_mpc_controller::MpcError;
use dropj_mpc_controller::candidates::{CandidateSampler, EnvKind, H_PREFERENCE};
use dropj_mpc_controller::controller::{Controller, ControllerConfig};
use dropj_mpc_controller::planner::{Planner, PlannerConfig, RewardScorer, Scorer};
use dropj_protocol::msg::CarAction;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median wall time in ms of `reps` calls after `warmup`.
fn time_ms(reps: usize, warmup: usize, f: impl FnMut()) -> f64 {
    median(samples_ms(reps, warmup, f))
}

/// CPU time of the calling thread in ns (`/proc/thread-self/schedstat`, first field).
fn thread_cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

/// Mean CPU time in ms of `reps` calls on this thread (after one warm-up call).
fn cpu_ms_per_call(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let c0 = thread_cpu_ns();
    for _ in 0..reps {
        f();
    }
    (thread_cpu_ns() - c0) as f64 / 1e6 / reps as f64
}

fn samples_ms(reps: usize, warmup: usize, mut f: impl FnMut()) -> Vec<f64> {
    for _ in 0..warmup {
        f();
    }
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect()
}

/// Scores nothing: isolates the rollout.
struct Zero;
impl Scorer for Zero {
    fn rewards(&self, _: &[f32], _: usize, a: &[CarAction]) -> Result<Vec<f32>, MpcError> {
        Ok(vec![0.0; a.len()])
    }
    fn name(&self) -> &str {
        "zero"
    }
}

/// The same replan on burn's flex backend through the world model's batched API (the path a
/// caller without the host kernels takes), scored by the same ensemble.
fn burn_replan(
    wm: &WorldModel,
    state: &WorldModelState,
    seqs: &[Vec<CarAction>],
    reward: &PrefEnsemble,
) -> usize {
    let dev = Device::flex();
    let s_n = seqs.len();
    let mut batch = wm
        .batch_from_states(&vec![state.clone(); s_n], &dev)
        .expect("batch");
    let mut rows: Vec<Vec<f32>> = vec![Vec::new(); s_n];
    let mut states = vec![state.clone(); s_n];
    for t in 0..H_PREFERENCE {
        for (i, s) in states.iter().enumerate() {
            let a = scale_action(&seqs[i][t]);
            rows[i].extend(s.to_vec());
            rows[i].extend([a.steer, a.gas, a.brake]);
        }
        if t + 1 == H_PREFERENCE {
            break;
        }
        let flat: Vec<f32> = seqs
            .iter()
            .flat_map(|q| [q[t].steer, q[t].gas, q[t].brake])
            .collect();
        let at = Tensor::from_data(TensorData::new(flat, [s_n, 3]), &dev);
        batch = wm.step_mean(batch, at, 0.1);
        states = wm.states_from_batch(batch.clone()).expect("states");
    }
    let r = reward.reward(&rows.concat()).expect("reward");
    let scores: Vec<f32> = r
        .chunks_exact(H_PREFERENCE)
        .map(|c| c.iter().sum())
        .collect();
    (0..s_n).fold(0, |b, i| if scores[i] > scores[b] { i } else { b })
}

fn torch_figures(threads: usize) -> Result<serde_json::Value, String> {
    if std::env::var("MPC_BENCH_SKIP_TORCH").is_ok() {
        return Err("MPC_BENCH_SKIP_TORCH is set".into());
    }
    dropj_tests::torch::run_reference("torch_mpc.py", &["--threads", &threads.to_string()])
}

fn fmt_ms(v: Option<f64>) -> String {
    v.map_or_else(|| "not measured".into(), |x| format!("{x:.2} ms"))
}

fn ratio(theirs: Option<f64>, ours: f64) -> String {
    theirs.map_or_else(|| "—".into(), |t| format!("{:.1}×", t / ours))
}

fn main() {
    let reps: usize = std::env::var("MPC_BENCH_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    let threads: usize = std::env::var("MPC_BENCH_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .expect("rayon pool");

    let dev = Device::flex();
    dev.seed(0);
    let wm = WorldModel::new(&ArchConfig::cr(), &dev).expect("cr world model");
    let net = HostWorldModel::from_burn(&wm).expect("host model");
    let input = net.state_dim() + 3;
    let pref = PrefEnsemble::new(input, 0);
    let reward = RewardModel::Preference(pref.clone());
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let state = WorldModelState {
        z: (0..net.z_dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
        c: (0..net.hidden())
            .map(|_| rng.random_range(-0.9..0.9))
            .collect(),
        h: (0..net.hidden())
            .map(|_| rng.random_range(-0.9..0.9))
            .collect(),
    };
    let frame: Vec<u8> = (0..84 * 84 * 3).map(|_| rng.random()).collect();

    let mut planner = Planner::new(net.clone(), PlannerConfig::default());
    if let Ok(only) = std::env::var("MPC_BENCH_ONLY") {
        // Profiling: time one part alone, many times.
        let mut sampler = CandidateSampler::new(EnvKind::Cr, H_PREFERENCE, 3).expect("sampler");
        let scorer = RewardScorer::new(reward.clone());
        let mut v = samples_ms(reps, 10, || match only.as_str() {
            "rollout" => {
                planner
                    .plan(&state, &sampler.sample(), &Zero)
                    .expect("plan");
            }
            "encode" => {
                net.encode_mu(&frame).expect("encode");
            }
            _ => {
                planner
                    .plan(&state, &sampler.sample(), &scorer)
                    .expect("plan");
            }
        });
        v.sort_by(f64::total_cmp);
        println!(
            "{only}: median {:.3} ms, p10 {:.3} ms, min {:.3} ms of {reps}",
            v[v.len() / 2],
            v[v.len() / 10],
            v[0]
        );
        return;
    }
    let scorer = RewardScorer::new(reward.clone());
    let mut sampler = CandidateSampler::new(EnvKind::Cr, H_PREFERENCE, 3).expect("sampler");
    let (mut rows, mut stepped) = (Vec::new(), Vec::new());
    let replan = time_ms(reps, 10, || {
        let p = planner
            .plan(&state, &sampler.sample(), &scorer)
            .expect("plan");
        rows.push(p.rows as f64);
        stepped.push(p.stepped as f64);
    });
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (mean_rows, mean_stepped) = (mean(&rows), mean(&stepped));
    let rollout = time_ms(reps, 10, || {
        planner
            .plan(&state, &sampler.sample(), &Zero)
            .expect("plan");
    });
    let burn = time_ms((reps / 10).max(5), 2, || {
        burn_replan(&wm, &state, &sampler.sample().seqs, &pref);
    });
    let encode = time_ms(reps, 10, || {
        net.encode_mu(&frame).expect("encode");
    });
    let encode_burn = time_ms((reps / 4).max(5), 3, || {
        wm.encode_mu(frames_to_tensor(&[&frame], 84, &dev))
            .expect("encode");
    });

    let mut man = Manifest::new(&reward, 0, serde_json::json!({}));
    man.inputs.push(InputFile {
        role: "world-model".into(),
        path: "bench".into(),
        sha256: "bench".into(),
    });
    let cfg = ControllerConfig::default();
    let mut ctl = Controller::new(&wm, "bench", reward.clone(), &man, cfg.clone()).expect("ctl");
    let steps = (reps * 4).max(200);
    // Steps `from .. from + n` of a run that resets its episode every 1000 steps.
    let run_steps = |ctl: &mut Controller, from: usize, n: usize| {
        for i in from..from + n {
            if i % 1000 == 0 {
                ctl.reset();
            }
            ctl.step(&frame).expect("step");
        }
    };
    run_steps(&mut ctl, 0, 20);
    // Timed in blocks of 100 steps (25 replans each), so that its figure is a median like the
    // others': a burst of the host's other load moves a block, not the figure.
    const BLOCK: usize = 100;
    let steps = steps.div_ceil(BLOCK) * BLOCK;
    let t_all = Instant::now();
    let blocks: Vec<f64> = (0..steps / BLOCK)
        .map(|b| {
            let t = Instant::now();
            run_steps(&mut ctl, b * BLOCK, BLOCK);
            t.elapsed().as_secs_f64() * 1e3 / BLOCK as f64
        })
        .collect();
    let mean_step = t_all.elapsed().as_secs_f64() * 1e3 / steps as f64;
    let n_blocks = blocks.len();
    let per_step = median(blocks);

    // CPU time of the same work on a one-thread pool, read from the thread's own scheduler
    // statistics: what a call costs whatever else the shared machine runs.
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("one-thread pool");
    let cpu_replan = one.install(|| {
        cpu_ms_per_call(reps, || {
            planner
                .plan(&state, &sampler.sample(), &scorer)
                .expect("plan");
        })
    });
    let cpu_encode = one.install(|| {
        cpu_ms_per_call(reps, || {
            net.encode_mu(&frame).expect("encode");
        })
    });
    let mut ctl1 = Controller::new(&wm, "bench", reward, &man, cfg).expect("ctl");
    let cpu_step = one.install(|| {
        run_steps(&mut ctl1, 0, 20);
        cpu_ms_per_call(1, || run_steps(&mut ctl1, 0, steps)) / steps as f64
    });

    let torch = torch_figures(threads);
    let tget = |k: &str| -> Option<f64> {
        let v = torch.as_ref().ok()?;
        v["results"][k]["median_ms"]
            .as_f64()
            .or_else(|| v["derived"][k].as_f64())
    };
    let (t_seq, t_bat) = (tget("replan_sequential"), tget("replan_batched"));
    let (t_dseq, t_dbat) = (
        tget("deploy_ms_per_env_step_sequential"),
        tget("deploy_ms_per_env_step_batched"),
    );
    println!(
        "## MPC planner ({threads} threads; {reps} reps, medians; PyTorch {})",
        torch
            .as_ref()
            .ok()
            .and_then(|v| v["torch"].as_str().map(str::to_string))
            .unwrap_or_else(|| "not measured".into())
    );
    println!();
    println!(
        "| measurement | dropj, {threads} threads (wall) | dropj, CPU on 1 thread | PyTorch, one candidate at a time (original) | PyTorch, batched | vs original | vs batched |"
    );
    println!("|---|---|---|---|---|---|---|");
    println!(
        "| one replan, S = 15, H = 15, ensemble of 3 ({mean_rows:.0} distinct rows of 225) | {replan:.2} ms | {cpu_replan:.2} ms | {} | {} | {} | {} |",
        fmt_ms(t_seq),
        fmt_ms(t_bat),
        ratio(t_seq, replan),
        ratio(t_bat, replan)
    );
    println!("| of which the rollout alone | {rollout:.2} ms | | | | | |");
    println!(
        "| one replan on burn flex (the world model's batched API, 225 rows) | {burn:.2} ms | | {} | {} | {} | {} |",
        fmt_ms(t_seq),
        fmt_ms(t_bat),
        ratio(t_seq, burn),
        ratio(t_bat, burn)
    );
    println!(
        "| encode one 84×84 frame (burn flex: {encode_burn:.2} ms) | {encode:.2} ms | {cpu_encode:.2} ms | {} | | {} | |",
        fmt_ms(tget("encode_frame")),
        ratio(tget("encode_frame"), encode)
    );
    println!(
        "| deployment compute per env step (encode + (c, h) + replan / 4), median of {n_blocks} blocks of {BLOCK} steps (mean of all {steps}: {mean_step:.2} ms = {:.0} steps/s) | {per_step:.2} ms = {:.0} steps/s | {cpu_step:.2} ms = {:.0} steps/s | {} | {} | {} | {} |",
        1e3 / mean_step,
        1e3 / per_step,
        1e3 / cpu_step,
        fmt_ms(t_dseq),
        fmt_ms(t_dbat),
        ratio(t_dseq, per_step),
        ratio(t_dbat, per_step)
    );
    if let Err(why) = &torch {
        println!();
        println!("PyTorch not measured: {why}");
    }

    // What the goal asks of this host: the multiply-adds of one env step against the
    // matrix-product peak of its cores, measured in the same run.
    let enc_macs = net.encode_macs() as f64;
    let step_macs = net.step_macs() as f64;
    let reward_row = (pref.spec().macs() * pref.members()) as f64;
    let replan_macs = mean_stepped * step_macs + mean_rows * reward_row;
    let env_macs = enc_macs + step_macs + replan_macs / 4.0;
    let gflops = |macs: f64, ms: f64| 2.0 * macs / ms / 1e6;
    let (peak1, peak_n) = (product_peak(1), product_peak(threads));
    println!();
    println!("## Work per env step against this host's matrix-product peak (same run)");
    println!();
    println!("| figure | value |");
    println!("|---|---|");
    println!(
        "| multiply-adds per env step: encode {:.1} M + (c, h) {:.2} M + replan {:.1} M / 4 ({mean_stepped:.0} rows stepped × {:.2} M, {mean_rows:.0} scored × {:.2} M) | {:.1} M |",
        enc_macs / 1e6,
        step_macs / 1e6,
        replan_macs / 1e6,
        step_macs / 1e6,
        reward_row / 1e6,
        env_macs / 1e6
    );
    println!(
        "| achieved: replan / encode / env step, {threads} threads | {:.1} / {:.1} / {:.1} GFLOP/s |",
        gflops(replan_macs, replan),
        gflops(enc_macs, encode),
        gflops(env_macs, per_step)
    );
    println!(
        "| this host's product peak (gemm, 1024³, one product per thread): 1 thread / {threads} threads | {peak1:.1} / {peak_n:.1} GFLOP/s |"
    );
    println!(
        "| env steps/s if every multiply-add ran at the {threads}-thread peak | {:.0} |",
        peak_n * 1e9 / (2.0 * env_macs)
    );
}

/// GFLOP/s of `threads` threads each running its own 1024³ product at once (median of 7
/// after a warm-up): the ceiling of the kernels on this host's cores.
fn product_peak(threads: usize) -> f64 {
    const N: usize = 1024;
    let barrier = std::sync::Barrier::new(threads);
    let medians: Vec<f64> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let a = vec![0.5f32; N * N];
                    let b = vec![0.25f32; N * N];
                    let mut c = vec![0f32; N * N];
                    let mut go = || {
                        dropj_kernels::linalg::matmul(
                            N,
                            N,
                            N,
                            &a,
                            dropj_kernels::linalg::Op::N,
                            &b,
                            dropj_kernels::linalg::Op::N,
                            &mut c,
                            false,
                        )
                    };
                    barrier.wait();
                    time_ms(7, 1, &mut go)
                })
            })
            .collect();
        hs.into_iter()
            .map(|h| h.join().expect("peak thread"))
            .collect()
    });
    medians
        .iter()
        .map(|ms| 2.0 * (N * N * N) as f64 / ms / 1e6)
        .sum()
}
