//! Why do long dreams fall apart? Two measurements on a checkpoint and real recordings.
//!
//! 1. **Teacher forcing by LSTM age.** Along whole real episodes the LSTM is fed the real μ and
//!    actions from (c, h) = 0 without a reset, and the next-latent error (τ = 0.1 mixture mean
//!    vs the real μ_{t+1}) is printed by the state's age (steps since (c, h) = 0), with the mean
//!    |c|. If the error grows past the training window length, the state drifts beyond what the
//!    MDN-RNN was trained on (hypothesis a), independently of the dreamed z.
//! 2. **Broken-frame onset in dreams.** From the dream-play start state (step 50 of a real
//!    episode), the synthetic player drives `EPISODES` dreams of 1000 steps under several
//!    stepping variants; a frame is *broken* when more than 10 % of its pixels are unnatural
//!    (white, all channels ≥ 240, or pure bright green, g ≥ 240 with r, b ≤ 150, colours that
//!    the VAE's reconstructions of real frames hardly show). Printed per variant: median onset
//!    step (first broken frame; 1000 when none), share of broken frames, share from step 200
//!    on, and the player's unsafe share. Variants: plain τ-sampling (the reference), τ = 0.1
//!    sampling, the deterministic τ = 0.1 mean, (c, h) zeroed every 50 steps (the MPC's reset),
//!    (c, h) re-grounded every P steps by replaying the last W dreamed (z, a) from zero, and
//!    z clipped to the per-dimension range of the real μ or to ±3, and dream play's grounding
//!    z ← μ(decode(z)) ([`Grounding::Reencode`], the default for residual heads); all others
//!    run with it off.
//!
//! `cargo build -p dropj-dream-play --examples && target/debug/examples/dream_onset
//!  CHECKPOINT RECORDINGS [EPISODES] [TAU] [VARIANT-SUBSTRING]` (`SKIP_TF=1` skips part 1)

use std::path::PathBuf;

use anyhow::Context;
use dropj_dataset::Dataset;
use dropj_dream_play::model::{DreamModel, Grounding};
use dropj_dream_play::start::{EnvKind, start_states};
use dropj_dream_play::synth::{SynthConfig, SynthPlayer};
use dropj_dream_play::vision;
use dropj_model_wm::WorldModelState;
use dropj_model_wm::frames::preprocess_frame;
use dropj_model_wm::model::StepMode;
use dropj_protocol::msg::CarAction;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const STEPS: usize = 1000;

/// Share of unnatural pixels (white or pure bright green) in an rgb8 frame.
fn unnatural(frame: &[u8]) -> f64 {
    let n = frame.len() / 3;
    let bad = frame
        .chunks_exact(3)
        .filter(|p| {
            let (r, g, b) = (p[0], p[1], p[2]);
            (r >= 240 && g >= 240 && b >= 240) || (g >= 240 && r <= 150 && b <= 150)
        })
        .count();
    bad as f64 / n.max(1) as f64
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    v[v.len() / 2]
}

#[derive(Clone, Copy)]
enum Variant {
    Plain(StepMode),
    ResetZero(usize),
    Reground { period: usize, window: usize },
    Clip,
    ClipBox(f32),
    Reencode,
}

fn name(v: Variant) -> String {
    match v {
        Variant::Plain(StepMode::Sample(t)) => format!("sample tau {t}"),
        Variant::Plain(StepMode::Mean(t)) => format!("mean tau {t}"),
        Variant::ResetZero(p) => format!("(c,h)=0 every {p}"),
        Variant::Reground { period, window } => format!("re-ground every {period} over {window}"),
        Variant::Clip => "z clipped to real range".into(),
        Variant::ClipBox(b) => format!("z clipped to +-{b}"),
        Variant::Reencode => "grounded: z <- mu(decode(z))".into(),
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (ckpt, rec) = match (args.first(), args.get(1)) {
        (Some(c), Some(r)) => (PathBuf::from(c), PathBuf::from(r)),
        _ => anyhow::bail!("usage: dream_onset CHECKPOINT RECORDINGS [EPISODES] [TAU]"),
    };
    let n_eps: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(10);
    let tau: f32 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(1.0);
    let mut model = DreamModel::load(&ckpt).context("loading the checkpoint")?;
    model.set_grounding(Grounding::Off);
    let ds = Dataset::open(std::slice::from_ref(&rec)).context("opening the recordings")?;
    let size = model.size_px();

    // Real μ of a few whole episodes.
    let mut real: Vec<(Vec<Vec<f32>>, Vec<CarAction>)> = Vec::new();
    let mut recon_unnatural = Vec::new();
    for r in ds.episodes().iter().take(4) {
        let ep = ds.load(r)?;
        let prep: Vec<Vec<u8>> = ep
            .frames
            .iter()
            .map(|f| preprocess_frame(f, ep.width as usize, ep.height as usize, size))
            .collect::<Result<_, _>>()?;
        let mut mu = Vec::new();
        for ch in prep.chunks(100) {
            let refs: Vec<&[u8]> = ch.iter().map(Vec::as_slice).collect();
            mu.extend(model.encode(&refs)?);
        }
        let states: Vec<WorldModelState> = mu
            .iter()
            .step_by(25)
            .map(|m| model.initial_state(m.clone()))
            .collect();
        for f in model.decode(&states)? {
            recon_unnatural.push(unnatural(&f));
        }
        real.push((mu, ep.actions.clone()));
    }
    let broken_real = recon_unnatural.iter().filter(|&&u| u > 0.1).count();
    println!(
        "VAE reconstructions of {} real frames: mean unnatural share {:.4}, {} broken",
        recon_unnatural.len(),
        recon_unnatural.iter().sum::<f64>() / recon_unnatural.len().max(1) as f64,
        broken_real
    );
    let d = model.z_dim();
    let (mut lo, mut hi) = (vec![f32::INFINITY; d], vec![f32::NEG_INFINITY; d]);
    for (mu, _) in &real {
        for m in mu {
            for j in 0..d {
                lo[j] = lo[j].min(m[j]);
                hi[j] = hi[j].max(m[j]);
            }
        }
    }

    println!(
        "real mu range per dim: min {:.2}, max {:.2}, widest {:.2}",
        lo.iter().copied().fold(f32::INFINITY, f32::min),
        hi.iter().copied().fold(f32::NEG_INFINITY, f32::max),
        lo.iter().zip(&hi).map(|(a, b)| b - a).fold(0.0, f32::max)
    );
    if std::env::var_os("SKIP_TF").is_none() {
        teacher_forcing(&model, &real)?;
    }

    let starts = start_states(&model, std::slice::from_ref(&rec), EnvKind::Cr, 0)?;
    let variants = [
        Variant::Plain(StepMode::Sample(tau)),
        Variant::Plain(StepMode::Sample(0.1)),
        Variant::Plain(StepMode::Mean(0.1)),
        Variant::ResetZero(50),
        Variant::Reground {
            period: 16,
            window: 16,
        },
        Variant::Reground {
            period: 25,
            window: 25,
        },
        Variant::Clip,
        Variant::ClipBox(3.0),
        Variant::Reencode,
    ];
    let only = args.get(4).cloned().unwrap_or_default();
    println!(
        "\n{n_eps} dreams x {STEPS} steps, synthetic player (unsafe target 0.2), from {}",
        starts[0].source
    );
    println!(
        "{:<32} {:>12} {:>9} {:>12} {:>9} {:>8}",
        "variant", "median onset", "broken", "broken >=200", "unsafe", "|z| end"
    );
    for v in variants.into_iter().filter(|v| name(*v).contains(&only)) {
        model.set_grounding(match v {
            Variant::Reencode => Grounding::Reencode,
            _ => Grounding::Off,
        });
        dreams(&model, &starts[0].state, v, n_eps, &lo, &hi)?;
    }
    Ok(())
}

fn teacher_forcing(
    model: &DreamModel,
    real: &[(Vec<Vec<f32>>, Vec<CarAction>)],
) -> anyhow::Result<()> {
    let bins = [0usize, 16, 32, 64, 128, 256, 512, 1000];
    println!("\nteacher forcing along {} real episodes", real.len());
    println!(
        "{:<12} {:>14} {:>14} {:>14} {:>10}",
        "LSTM age", "MSE no reset", "MSE reset 50", "MSE reset 32", "mean |c|"
    );
    let mut rows = vec![[0f64; 5]; bins.len() - 1];
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for (col, reset) in [(0usize, usize::MAX), (1, 50), (2, 32)] {
        let mut states: Vec<WorldModelState> = real
            .iter()
            .map(|(mu, _)| model.initial_state(mu[0].clone()))
            .collect();
        let n = real.iter().map(|(_, a)| a.len()).min().unwrap_or(0);
        for t in 0..n {
            if t > 0 && t % reset == 0 {
                for s in &mut states {
                    s.c.iter_mut().for_each(|v| *v = 0.0);
                    s.h.iter_mut().for_each(|v| *v = 0.0);
                }
            }
            let acts: Vec<CarAction> = real.iter().map(|(_, a)| a[t]).collect();
            let next = model.step(&states, &acts, StepMode::Mean(0.1), &mut rng)?;
            let bin = bins.windows(2).position(|w| t >= w[0] && t < w[1]);
            for (i, (s, (mu, _))) in next.into_iter().zip(real).enumerate() {
                let err: f64 =
                    s.z.iter()
                        .zip(&mu[t + 1])
                        .map(|(a, b)| f64::from(a - b).powi(2))
                        .sum::<f64>()
                        / s.z.len() as f64;
                if let Some(b) = bin {
                    rows[b][col] += err;
                    if col == 0 {
                        rows[b][3] +=
                            s.c.iter().map(|v| f64::from(v.abs())).sum::<f64>() / s.c.len() as f64;
                        rows[b][4] += 1.0;
                    }
                }
                states[i] = WorldModelState {
                    z: mu[t + 1].clone(),
                    c: s.c,
                    h: s.h,
                };
            }
        }
    }
    for (b, r) in rows.iter().enumerate() {
        let k = r[4].max(1.0);
        println!(
            "{:<12} {:>14.5} {:>14.5} {:>14.5} {:>10.3}",
            format!("{}..{}", bins[b], bins[b + 1]),
            r[0] / k,
            r[1] / k,
            r[2] / k,
            r[3] / k
        );
    }
    Ok(())
}

fn dreams(
    model: &DreamModel,
    start: &WorldModelState,
    v: Variant,
    n: usize,
    lo: &[f32],
    hi: &[f32],
) -> anyhow::Result<()> {
    let size = model.size_px();
    let cfg = SynthConfig::default();
    let mut players: Vec<SynthPlayer> = (0..n as u64).map(|e| SynthPlayer::new(&cfg, e)).collect();
    let mut states = vec![start.clone(); n];
    let mut frames = model.decode(&states)?;
    let mut hist: Vec<Vec<(Vec<f32>, CarAction)>> = vec![Vec::new(); n];
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut onset = vec![STEPS as f64; n];
    let (mut broken, mut broken_late, mut unsafe_) = (0usize, 0usize, 0usize);
    for t in 0..STEPS {
        let acts: Vec<CarAction> = players
            .iter_mut()
            .zip(&frames)
            .map(|(p, f)| p.act(f, size))
            .collect();
        match v {
            Variant::ResetZero(p) if t > 0 && t % p == 0 => {
                for s in &mut states {
                    s.c.iter_mut().for_each(|x| *x = 0.0);
                    s.h.iter_mut().for_each(|x| *x = 0.0);
                }
            }
            Variant::Reground { period, window } if t >= window && t % period == 0 => {
                let mut st: Vec<WorldModelState> = hist
                    .iter()
                    .map(|h| model.initial_state(h[h.len() - window].0.clone()))
                    .collect();
                for j in 0..window {
                    let a: Vec<CarAction> =
                        hist.iter().map(|h| h[h.len() - window + j].1).collect();
                    let nx = model.step(&st, &a, StepMode::Mean(0.1), &mut rng)?;
                    st = nx
                        .into_iter()
                        .zip(&hist)
                        .map(|(s, h)| WorldModelState {
                            z: h.get(h.len() - window + j + 1)
                                .map_or_else(|| s.z.clone(), |x| x.0.clone()),
                            c: s.c,
                            h: s.h,
                        })
                        .collect();
                }
                for (s, g) in states.iter_mut().zip(st) {
                    s.c = g.c;
                    s.h = g.h;
                }
            }
            _ => {}
        }
        for (h, (s, a)) in hist.iter_mut().zip(states.iter().zip(&acts)) {
            h.push((s.z.clone(), *a));
        }
        let mode = match v {
            Variant::Plain(m) => m,
            _ => StepMode::Sample(1.0),
        };
        let mut next = model.step(&states, &acts, mode, &mut rng)?;
        match v {
            Variant::Clip => {
                for s in &mut next {
                    for (j, z) in s.z.iter_mut().enumerate() {
                        *z = z.clamp(lo[j], hi[j]);
                    }
                }
            }
            Variant::ClipBox(b) => {
                for s in &mut next {
                    s.z.iter_mut().for_each(|z| *z = z.clamp(-b, b));
                }
            }
            _ => {}
        }
        frames = model.decode(&next)?;
        for (i, f) in frames.iter().enumerate() {
            let b = unnatural(f) > 0.1;
            let u = vision::look(f, size).is_unsafe();
            players[i].observe(u);
            if b {
                broken += 1;
                if t >= 200 {
                    broken_late += 1;
                }
                if onset[i] as usize == STEPS {
                    onset[i] = t as f64;
                }
            }
            if u {
                unsafe_ += 1;
            }
        }
        states = next;
    }
    let znorm = states
        .iter()
        .map(|s| s.z.iter().map(|x| f64::from(x * x)).sum::<f64>().sqrt())
        .sum::<f64>()
        / n as f64;
    let tot = (n * STEPS) as f64;
    println!(
        "{:<32} {:>12.0} {:>8.1}% {:>11.1}% {:>8.1}% {:>8.2}",
        name(v),
        median(&mut onset),
        100.0 * broken as f64 / tot,
        100.0 * broken_late as f64 / (n * (STEPS - 200)) as f64,
        100.0 * unsafe_ as f64 / tot,
        znorm
    );
    Ok(())
}
