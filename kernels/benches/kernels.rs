//! `cargo bench -p dropj-kernels --bench kernels`: the kernels on their own, printed as a
//! markdown table — the paper's CR VAE loss + gradient (batch 32, 84×84), the MDN-RNN loss +
//! gradient at the world model's sizes (B = 32, T = 32, d = 32, K = 5; LSTM 256 and 128) on
//! the whole rayon pool and on one thread, and an Adam step over the CR VAE's 3.34 M
//! parameters. Each row is the median (and the fastest) of timed calls after warm-ups, on
//! random weights and data. `KERNELS_BENCH_REPS` sets the timed calls (default 15);
//! `KERNELS_BENCH_PACKED_ONLY=1` times the packed inference products alone.
//! The side-by-side comparison with burn and PyTorch is the world model's bench (`wm`).
//! A second table times the inference products of the MPC (the CR world model's rollout
//! step, a reward member's layers, the encoder's last convolutions) on `gemm` and on weights
//! packed once (`packed`), in the same run, one thread each.

use std::time::Instant;

use dropj_kernels::KernelError;
use dropj_kernels::adam::Adam;
use dropj_kernels::linalg::{Op, matmul};
use dropj_kernels::mdn::{MdnBatch, MdnNet, MdnSpec};
use dropj_kernels::packed::{Packed, matmul_packed};
use dropj_kernels::vae::{ConvLayer, VaeNet, VaeScratch, VaeSpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Deterministic values in [-scale, scale].
fn rand_vec(n: usize, scale: f32, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(-scale..scale)).collect()
}

/// (median, min) milliseconds of `reps` calls of `f` after `warm` untimed ones.
fn time_ms(
    warm: usize,
    reps: usize,
    mut f: impl FnMut() -> Result<(), KernelError>,
) -> Result<(f64, f64), KernelError> {
    for _ in 0..warm {
        f()?;
    }
    let mut ms = Vec::with_capacity(reps);
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        f()?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    Ok((ms[ms.len() / 2], ms[0]))
}

/// The paper's CR VAE (84×84, 24-48-96-192-384, d = 32).
fn cr_spec() -> VaeSpec {
    let layers = |l: [(usize, usize, usize); 5]| {
        l.map(|(out_channels, kernel, stride)| ConvLayer {
            out_channels,
            kernel,
            stride,
            padding: 0,
        })
        .to_vec()
    };
    VaeSpec {
        input_size_px: 84,
        z_dim: 32,
        encoder: layers([(24, 4, 2), (48, 4, 2), (96, 4, 2), (192, 4, 1), (384, 4, 1)]),
        decoder_input_chw: [384, 2, 2],
        decoder: layers([(192, 4, 1), (96, 4, 1), (48, 5, 2), (24, 5, 2), (3, 4, 2)]),
        kl_floor_nats: 16.0,
        pixel_weight: Vec::new(),
        detail: None,
    }
}

fn cr_vae(reps: usize) -> Result<(f64, f64), KernelError> {
    let net = VaeNet::new(cr_spec())?;
    let n = 32;
    let params = rand_vec(net.param_count(), 0.02, 1);
    let x: Vec<f32> = rand_vec(n * 3 * 84 * 84, 0.5, 2)
        .iter()
        .map(|v| v + 0.5)
        .collect();
    let eps = rand_vec(n * 32, 1.0, 3);
    let mut g = vec![0f32; net.param_count()];
    let mut s = VaeScratch::default();
    time_ms(2, reps, || {
        net.loss_and_grad(&params, &x, &eps, &mut g, &mut s)
            .map(|_| ())
    })
}

fn mdn(hidden: usize, threads: usize, reps: usize) -> Result<(f64, f64), KernelError> {
    let spec = MdnSpec {
        z_dim: 32,
        action_dim: 3,
        hidden,
        mixtures: 5,
        residual: true,
    };
    let (b, t) = (32, 32);
    let net = MdnNet::new(spec)?;
    let params = rand_vec(net.param_count(), 0.05, 1);
    let z = rand_vec(b * t * 32, 1.0, 2);
    let a = rand_vec(b * t * 3, 1.0, 3);
    let target = rand_vec(b * t * 32, 1.0, 4);
    let mask: Vec<f32> = rand_vec(b * t, 1.0, 5)
        .into_iter()
        .map(|v| if v < -0.4 { 0.0 } else { 1.0 })
        .collect();
    let batch = MdnBatch {
        b,
        t,
        z: &z,
        a: &a,
        target: &target,
        mask: &mask,
    };
    let mut grad = vec![0f32; net.param_count()];
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| KernelError::Shape(format!("thread pool: {e}")))?;
    pool.install(|| {
        time_ms(3, reps, || {
            let l = net.loss_and_grad(&params, &batch, &mut grad)?;
            if l.is_finite() {
                Ok(())
            } else {
                Err(KernelError::Shape(format!("non-finite loss {l}")))
            }
        })
    })
}

fn adam(reps: usize) -> Result<(f64, f64), KernelError> {
    let n = 3_340_000;
    let mut a = Adam::new(n, None);
    let mut p = vec![0.1f32; n];
    let g = vec![0.01f32; n];
    time_ms(2, reps, || {
        a.step(&mut p, &g, 1e-3);
        Ok(())
    })
}

fn main() -> Result<(), KernelError> {
    let reps: usize = std::env::var("KERNELS_BENCH_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(15);
    let threads = rayon::current_num_threads();
    eprintln!("timing dropj-kernels ({threads} threads, {reps} reps)…");
    println!("dropj-kernels, {threads} threads, median (min) of {reps} calls:");
    println!();
    println!("| figure | threads | median ms | min ms |");
    println!("|---|---|---|---|");
    let row = |name: &str, threads: usize, (med, min): (f64, f64)| {
        println!("| {name} | {threads} | {med:.2} | {min:.2} |");
    };
    if std::env::var_os("KERNELS_BENCH_PACKED_ONLY").is_some() {
        packed_table(reps.max(15) * 20);
        return Ok(());
    }
    row(
        "CR VAE loss+grad, batch 32 (84×84, 3.34 M params)",
        threads,
        cr_vae(reps)?,
    );
    for hidden in [256, 128] {
        let name = format!("MDN-RNN loss+grad, B 32 × T 32, d 32, K 5, m {hidden}");
        row(&name, threads, mdn(hidden, threads, reps)?);
        if threads > 1 {
            row(&name, 1, mdn(hidden, 1, reps)?);
        }
    }
    row("Adam step, 3.34 M params", threads, adam(reps)?);
    packed_table(reps.max(15) * 20);
    Ok(())
}

/// Microseconds (medians of `reps` after 5 warm-ups) of `f` and `g`, timed alternately (each
/// rep times one call of each), so that both see the same moments of a noisy host.
fn median_us_pair(reps: usize, mut f: impl FnMut(), mut g: impl FnMut()) -> (f64, f64) {
    for _ in 0..5 {
        f();
        g();
    }
    let time = |h: &mut dyn FnMut()| {
        let t = Instant::now();
        h();
        t.elapsed().as_secs_f64() * 1e6
    };
    let (mut a, mut b): (Vec<f64>, Vec<f64>) =
        (0..reps).map(|_| (time(&mut f), time(&mut g))).unzip();
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    (med(&mut a), med(&mut b))
}

/// The MPC's inference products on `gemm` (both operands packed on every call) and on
/// weights packed once, side by side on this thread.
fn packed_table(reps: usize) {
    println!();
    println!(
        "Inference products, one thread, `gemm` against weights packed once (median of {reps}):"
    );
    println!();
    println!(
        "| product (rows × k × n) | gemm µs (faster orientation) | packed µs | gemm / packed | packed GFLOP/s |"
    );
    println!("|---|---|---|---|---|");
    // (name, rows m, inner k, outputs n, weight stored [n, k] (used transposed) or [k, n])
    let shapes = [
        (
            "LSTM gates of the step on the real μ, CR (1 row)",
            1,
            32 + 3 + 256,
            1024,
            false,
        ),
        (
            "LSTM gates of a rollout step, CR (3 rows)",
            3,
            32 + 3 + 256,
            1024,
            false,
        ),
        (
            "LSTM gates of a rollout step, CR (6 rows)",
            6,
            32 + 3 + 256,
            1024,
            false,
        ),
        (
            "mixture head's logits and means, CR (6 rows)",
            6,
            256,
            320,
            false,
        ),
        ("reward member, first layer (86 rows)", 86, 547, 256, true),
        ("reward member, hidden layer (86 rows)", 86, 256, 256, true),
        ("CR encoder layer 4 (25 positions)", 25, 96 * 16, 192, true),
        ("CR encoder layer 5 (4 positions)", 4, 192 * 16, 384, true),
    ];
    for (i, (name, m, k, n, nk)) in shapes.into_iter().enumerate() {
        let x = rand_vec(m * k, 1.0, 40 + i as u64);
        let w = rand_vec(k * n, 0.1, 50 + i as u64);
        let mut c = vec![0f32; m * n];
        let op = if nk { Op::T } else { Op::N };
        let p = if nk {
            Packed::from_nk(&w, n, k)
        } else {
            Packed::from_kn(&w, k, n)
        };
        let mut c2 = vec![0f32; m * n];
        let (mut g, q) = median_us_pair(
            reps,
            || matmul(m, n, k, &x, Op::N, &w, op, &mut c, true),
            || matmul_packed(m, &x, &p, &mut c2),
        );
        if nk {
            // The other orientation, Cᵀ = W · Xᵀ (how an im2col convolution runs it); the
            // faster of the two is gemm's figure.
            let mut ct = vec![0f32; n * m];
            let mut c3 = vec![0f32; m * n];
            let (g2, _) = median_us_pair(
                reps,
                || matmul(n, m, k, &w, Op::N, &x, Op::T, &mut ct, true),
                || matmul_packed(m, &x, &p, &mut c3),
            );
            g = g.min(g2);
        }
        let gflops = 2.0 * (m * n * k) as f64 / q / 1e3;
        println!(
            "| {name}: {m} × {k} × {n} | {g:.1} | {q:.1} | {:.2}× | {gflops:.1} |",
            g / q
        );
    }
}
