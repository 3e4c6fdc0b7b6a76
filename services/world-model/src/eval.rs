//! Held-out evaluation: the MDN-RNN's next-latent error against the copy-last-latent baseline,
//! 15-step open-loop decoded frames against holding the first frame, and whether long
//! closed-loop dreams stay where the VAE puts real frames ([`long_dream`]: a model can score
//! well on 15 steps and still drift off the manifold after 70, as a residual head does).
//!
//! Both run the LSTM as deployment does (§3.3 of the reference): teacher-forced on the real
//! μ and the executed actions, with (c, h) reset to zero every 50 steps, predicting with the
//! deterministic τ = 0.1 mixture mean. Printing is the binary's job; training calls these too.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use dropj_model_wm::dream::matched_steps;
use dropj_model_wm::frames::frames_to_tensor;
use dropj_model_wm::mdn::{LstmState, mixture_mean};
use dropj_model_wm::model::{ModelError, WorldModel, read_vec, read_vec_n};

use crate::data::{LatentEpisode, PreparedEpisode, encode_episodes};

/// Planning temperature of the deterministic mixture mean.
pub const PLAN_TEMPERATURE: f32 = 0.1;

/// Next-latent errors (mean squared error per latent dimension).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatentError {
    /// Error of the MDN-RNN's τ = 0.1 prediction of μ_{t+1}.
    pub model_mse: f64,
    /// Error of predicting μ_{t+1} = μ_t.
    pub copy_last_mse: f64,
    /// Variance of the targets μ_{t+1} per latent dimension (the error of predicting their
    /// mean), for scale.
    #[serde(default)]
    pub target_var: f64,
    /// Transitions scored.
    pub transitions: usize,
}

impl LatentError {
    /// How much lower the model's error is than the baseline's, in percent.
    pub fn improvement_pct(&self) -> f64 {
        100.0 * (1.0 - self.model_mse / self.copy_last_mse.max(1e-12))
    }
}

/// Teacher-forced next-latent error over all transitions of `eps`, state reset every `reset`
/// steps. Episodes are processed as one batch of `reset`-step chunks.
pub fn latent_error(
    model: &WorldModel,
    eps: &[LatentEpisode],
    reset: usize,
    device: &Device,
) -> Result<LatentError, ModelError> {
    let d = model.z_dim();
    // chunks (episode, start, length)
    let mut chunks = Vec::new();
    for (i, e) in eps.iter().enumerate() {
        let n = e.actions.len();
        let mut s = 0;
        while s < n {
            chunks.push((i, s, reset.min(n - s)));
            s += reset;
        }
    }
    let (mut sm, mut sc, mut count) = (0f64, 0f64, 0usize);
    let (mut s1, mut s2) = (vec![0f64; d], vec![0f64; d]);
    for group in chunks.chunks(256) {
        let b = group.len();
        let mut z = vec![0f32; b * reset * d];
        let mut a = vec![0f32; b * reset * 3];
        for (r, &(i, s, l)) in group.iter().enumerate() {
            let e = &eps[i];
            for t in 0..l {
                let base = (r * reset + t) * d;
                z[base..base + d].copy_from_slice(&e.mu[(s + t) * d..(s + t + 1) * d]);
                a[(r * reset + t) * 3..(r * reset + t) * 3 + 3].copy_from_slice(&e.actions[s + t]);
            }
        }
        let zt = Tensor::from_data(TensorData::new(z, [b, reset, d]), device);
        let at = Tensor::from_data(TensorData::new(a, [b, reset, 3]), device);
        let (p, _) = model
            .mdn
            .forward_seq(zt, at, LstmState::zeros(b, model.hidden(), device));
        let pred = read_vec_n(mixture_mean::<4, 3>(&p, PLAN_TEMPERATURE))?;
        for (r, &(i, s, l)) in group.iter().enumerate() {
            let e = &eps[i];
            for t in 0..l {
                for j in 0..d {
                    let target = e.mu[(s + t + 1) * d + j] as f64;
                    let prev = e.mu[(s + t) * d + j] as f64;
                    let y = pred[(r * reset + t) * d + j] as f64;
                    sm += (y - target).powi(2);
                    sc += (prev - target).powi(2);
                    s1[j] += target;
                    s2[j] += target * target;
                }
                count += 1;
            }
        }
    }
    let n = (count * d).max(1) as f64;
    let c = count.max(1) as f64;
    let var = s1
        .iter()
        .zip(&s2)
        .map(|(a, b)| b / c - (a / c).powi(2))
        .sum::<f64>()
        / d.max(1) as f64;
    Ok(LatentError {
        model_mse: sm / n,
        copy_last_mse: sc / n,
        target_var: var,
        transitions: count,
    })
}

/// Open-loop frame errors (mean squared error per pixel value in [0, 1]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OpenLoopError {
    /// Error of the decoded dream frames against the real frames.
    pub dream_mse: f64,
    /// Error of holding the first real frame.
    pub hold_first_mse: f64,
    /// Rollouts scored.
    pub rollouts: usize,
    /// Steps per rollout.
    pub horizon: usize,
    /// How far the dream gets: the real step (after the rollout's start) whose latent lies
    /// nearest the last dream step's, median over rollouts ([`matched_steps`]; `horizon` when
    /// the dream keeps pace with the real future, less when it lags).
    #[serde(default)]
    pub matched_last_step: f64,
}

/// The median of `v` (0 when empty).
fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Where open-loop rollouts start: after `warmup` teacher-forced steps from every LSTM reset
/// (steps 50k + warmup), while `horizon` more frames exist; at most `max` in total.
pub fn rollout_starts(
    eps: &[LatentEpisode],
    warmup: usize,
    horizon: usize,
    max: usize,
) -> Vec<(usize, usize)> {
    let mut v = Vec::new();
    for (i, e) in eps.iter().enumerate() {
        let mut s = warmup;
        while s + horizon < e.len() {
            v.push((i, s));
            s += 50;
        }
    }
    if v.len() > max {
        let stride = v.len().div_ceil(max);
        v = v.into_iter().step_by(stride).collect();
    }
    v
}

/// Decoded dream frames, rgb8, indexed `[rollout][step]`.
pub type DreamFrames = Vec<Vec<Vec<u8>>>;

/// Open-loop dream rollouts: returns predicted frames per rollout and step as rgb8, plus the
/// error figures. `starts` come from [`rollout_starts`].
pub fn open_loop(
    model: &WorldModel,
    eps: &[PreparedEpisode],
    lat: &[LatentEpisode],
    starts: &[(usize, usize)],
    warmup: usize,
    horizon: usize,
    device: &Device,
) -> Result<(OpenLoopError, DreamFrames), ModelError> {
    let d = model.z_dim();
    let size = model.vae.size_px;
    let b = starts.len();
    if b == 0 {
        return Ok((
            OpenLoopError {
                dream_mse: 0.0,
                hold_first_mse: 0.0,
                rollouts: 0,
                horizon,
                matched_last_step: 0.0,
            },
            Vec::new(),
        ));
    }
    // warm-up: teacher-forced from s − warmup (a reset point) to s
    let mut state = LstmState::zeros(b, model.hidden(), device);
    if warmup > 0 {
        let mut z = vec![0f32; b * warmup * d];
        let mut a = vec![0f32; b * warmup * 3];
        for (r, &(i, s)) in starts.iter().enumerate() {
            for t in 0..warmup {
                let k = s - warmup + t;
                z[(r * warmup + t) * d..(r * warmup + t + 1) * d]
                    .copy_from_slice(&lat[i].mu[k * d..(k + 1) * d]);
                a[(r * warmup + t) * 3..(r * warmup + t) * 3 + 3]
                    .copy_from_slice(&lat[i].actions[k]);
            }
        }
        let (_, st) = model.mdn.forward_seq(
            Tensor::from_data(TensorData::new(z, [b, warmup, d]), device),
            Tensor::from_data(TensorData::new(a, [b, warmup, 3]), device),
            state,
        );
        state = st;
    }
    let mut z0 = Vec::with_capacity(b * d);
    for &(i, s) in starts {
        z0.extend_from_slice(&lat[i].mu[s * d..(s + 1) * d]);
    }
    let mut z = Tensor::<2>::from_data(TensorData::new(z0, [b, d]), device);
    let mut latents = Vec::with_capacity(horizon);
    for j in 0..horizon {
        let a: Vec<f32> = starts
            .iter()
            .flat_map(|&(i, s)| lat[i].actions[s + j])
            .collect();
        let at = Tensor::from_data(TensorData::new(a, [b, 3]), device);
        let (p, st) = model.mdn.step(z, at, state);
        state = st;
        z = mixture_mean::<3, 2>(&p, PLAN_TEMPERATURE);
        latents.push(z.clone());
    }
    // decode [horizon · b] latents in one go
    let all: Tensor<2> = Tensor::cat(latents, 0);
    let host = read_vec(all.clone())?;
    let frames = dropj_model_wm::frames::tensor_to_frames(model.decode(all))?;
    // How far each dream got: its last step against the real latents up to 2·horizon ahead.
    let last: Vec<f64> = starts
        .iter()
        .enumerate()
        .map(|(r, &(i, s))| {
            let j = horizon.saturating_sub(1);
            let z = &host[(j * b + r) * d..(j * b + r + 1) * d];
            let end = (s + 2 * horizon + 1).min(lat[i].len());
            let real = &lat[i].mu[s * d..end * d];
            matched_steps(z, real, d).first().copied().unwrap_or(0) as f64
        })
        .collect();
    let (mut sd, mut sh) = (0f64, 0f64);
    let mut per_rollout: Vec<Vec<Vec<u8>>> = vec![Vec::with_capacity(horizon); b];
    for j in 0..horizon {
        for (r, &(i, s)) in starts.iter().enumerate() {
            let pred = &frames[j * b + r];
            let real = &eps[i].frames[s + j + 1];
            let first = &eps[i].frames[s];
            for ((&p, &q), &f) in pred.iter().zip(real).zip(first) {
                let (p, q, f) = (p as f64 / 255.0, q as f64 / 255.0, f as f64 / 255.0);
                sd += (p - q).powi(2);
                sh += (f - q).powi(2);
            }
            per_rollout[r].push(pred.clone());
        }
    }
    let n = (b * horizon * size * size * 3) as f64;
    Ok((
        OpenLoopError {
            dream_mse: sd / n,
            hold_first_mse: sh / n,
            rollouts: b,
            horizon,
            matched_last_step: if horizon == 0 { 0.0 } else { median(last) },
        },
        per_rollout,
    ))
}

/// How long closed-loop dreams stay near the real latents.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LongDream {
    /// Dreams run (one per held-out episode long enough).
    pub dreams: usize,
    /// Steps per dream.
    pub horizon: usize,
    /// Median first step at which ‖z‖ exceeds twice the largest ‖μ‖ of the real frames
    /// (`horizon` when it never does).
    pub median_drift_step: usize,
    /// Share of all dream steps beyond that bound.
    pub drifted_share: f64,
    /// Largest ‖μ‖ of the real frames (the bound is twice this).
    pub real_max_norm: f64,
}

/// Closed-loop dreams: from step `start` of every episode with `horizon` more actions, (c, h)
/// teacher-forced from zero through the `start` real steps before it, then `horizon` steps fed
/// back on the model's own τ = 0.1 mixture mean with the recorded actions. Scores how many
/// steps pass before ‖z‖ leaves twice the largest real ‖μ‖ (no frame of the VAE lies there).
pub fn long_dream(
    model: &WorldModel,
    lat: &[LatentEpisode],
    start: usize,
    horizon: usize,
    device: &Device,
) -> Result<LongDream, ModelError> {
    let d = model.z_dim();
    let norm = |v: &[f32]| v.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
    let real_max_norm = lat
        .iter()
        .flat_map(|e| e.mu.chunks_exact(d.max(1)).map(norm))
        .fold(0f64, f64::max);
    let eps: Vec<&LatentEpisode> = lat
        .iter()
        .filter(|e| e.actions.len() >= start + horizon && start > 0)
        .collect();
    let b = eps.len();
    if b == 0 {
        return Ok(LongDream {
            dreams: 0,
            horizon,
            median_drift_step: horizon,
            drifted_share: 0.0,
            real_max_norm,
        });
    }
    let mut z = Vec::with_capacity(b * start * d);
    let mut a: Vec<f32> = Vec::with_capacity(b * start * 3);
    for e in &eps {
        z.extend_from_slice(&e.mu[..start * d]);
        a.extend(e.actions[..start].iter().flatten());
    }
    let (_, mut state) = model.mdn.forward_seq(
        Tensor::from_data(TensorData::new(z, [b, start, d]), device),
        Tensor::from_data(TensorData::new(a, [b, start, 3]), device),
        LstmState::zeros(b, model.hidden(), device),
    );
    let z0: Vec<f32> = eps
        .iter()
        .flat_map(|e| e.mu[start * d..(start + 1) * d].iter().copied())
        .collect();
    let mut zt = Tensor::<2>::from_data(TensorData::new(z0, [b, d]), device);
    let mut first = vec![horizon; b];
    let mut drifted = 0usize;
    for j in 0..horizon {
        let at: Vec<f32> = eps.iter().flat_map(|e| e.actions[start + j]).collect();
        let (p, st) = model.mdn.step(
            zt,
            Tensor::from_data(TensorData::new(at, [b, 3]), device),
            state,
        );
        state = st;
        zt = mixture_mean::<3, 2>(&p, PLAN_TEMPERATURE);
        let host = read_vec(zt.clone())?;
        for (r, row) in host.chunks_exact(d.max(1)).enumerate() {
            if norm(row) > 2.0 * real_max_norm {
                drifted += 1;
                first[r] = first[r].min(j);
            }
        }
    }
    first.sort_unstable();
    Ok(LongDream {
        dreams: b,
        horizon,
        median_drift_step: first[b / 2],
        drifted_share: drifted as f64 / (b * horizon) as f64,
        real_max_norm,
    })
}

/// The held-out figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Next-latent error vs copy-last.
    pub latent: LatentError,
    /// 15-step open-loop frame error vs hold-first.
    pub open_loop: OpenLoopError,
    /// Closed-loop dreams from step 50 to the episode's end (at most 900 steps).
    #[serde(default)]
    pub long_dream: Option<LongDream>,
    /// VAE μ-reconstruction MSE per pixel value.
    pub vae_recon_mse: f64,
}

impl EvalReport {
    /// The report as the command prints it, one figure per line, for `episodes` held-out
    /// episodes.
    pub fn summary(&self, episodes: usize) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(s, "held-out episodes: {}", episodes);
        let _ = writeln!(
            s,
            "next-latent MSE: MDN-RNN {:.5} vs copy-last {:.5} ({:.1} % lower; target ≥ 30 %) over {} transitions",
            self.latent.model_mse,
            self.latent.copy_last_mse,
            self.latent.improvement_pct(),
            self.latent.transitions
        );
        let _ = writeln!(
            s,
            "{}-step open-loop frame MSE: dream {:.5} vs hold-first-frame {:.5} ({}) over {} rollouts",
            self.open_loop.horizon,
            self.open_loop.dream_mse,
            self.open_loop.hold_first_mse,
            if self.open_loop.dream_mse < self.open_loop.hold_first_mse {
                "dream closer"
            } else {
                "dream NOT closer"
            },
            self.open_loop.rollouts
        );
        let _ = writeln!(
            s,
            "  how far the {}-step dreams get: their last latent is nearest the real one {:.1} steps ahead (median; {} keeps pace with the real future)",
            self.open_loop.horizon, self.open_loop.matched_last_step, self.open_loop.horizon
        );
        let _ = writeln!(
            s,
            "  (latent variance per dimension {:.5}: copy-last error is {:.2} % of it)",
            self.latent.target_var,
            100.0 * self.latent.copy_last_mse / self.latent.target_var.max(1e-12)
        );
        if let Some(l) = &self.long_dream {
            let _ = writeln!(
                s,
                "{}-step closed-loop dreams (tau 0.1 mean, from step 50): |z| beyond twice the real frames' {:.2} from step {} (median of {}), {:.1} % of steps{}",
                l.horizon,
                l.real_max_norm,
                l.median_drift_step,
                l.dreams,
                100.0 * l.drifted_share,
                if l.drifted_share > 0.0 {
                    " (the dreams leave the VAE's manifold)"
                } else {
                    ""
                }
            );
        }
        let _ = writeln!(s, "VAE reconstruction MSE: {:.5}", self.vae_recon_mse);
        s
    }
}

/// Runs the whole evaluation on held-out episodes, with open-loop rollouts of `horizon` steps
/// that start `warmup` teacher-forced steps after an LSTM reset (the CLI's defaults: 15, 10).
pub fn evaluate(
    model: &WorldModel,
    eps: &[PreparedEpisode],
    size: usize,
    device: &Device,
    horizon: usize,
    warmup: usize,
) -> Result<EvalReport, ModelError> {
    let lat = encode_episodes(model, eps, size, device)?;
    let latent = latent_error(model, &lat, 50, device)?;
    let starts = rollout_starts(&lat, warmup, horizon, 64);
    let (open_loop, _) = open_loop(model, eps, &lat, &starts, warmup, horizon, device)?;
    let longest = lat.iter().map(|e| e.actions.len()).max().unwrap_or(0);
    let long = long_dream(model, &lat, 50, longest.saturating_sub(50).min(900), device)?;
    let mut se = 0f64;
    let mut n = 0usize;
    for e in eps {
        for chunk in e.frames.iter().step_by(5).collect::<Vec<_>>().chunks(64) {
            let refs: Vec<&[u8]> = chunk.iter().map(|f| f.as_slice()).collect();
            let x = frames_to_tensor(&refs, size, device);
            let (mu, _) = model.vae.encode(x.clone());
            let r = model.vae.decode(mu);
            se += f64::from((r - x).square().sum().into_scalar::<f32>());
            n += refs.len() * 3 * size * size;
        }
    }
    Ok(EvalReport {
        latent,
        open_loop,
        long_dream: (long.dreams > 0 && long.horizon > 0).then_some(long),
        vae_recon_mse: se / n.max(1) as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Param;
    use dropj_model_wm::config::ArchConfig;

    /// A model whose head outputs its bias alone: every mean is 0.15 (plus z_t when residual).
    fn constant_head(residual: bool, device: &Device) -> WorldModel {
        let mut arch = ArchConfig::quick();
        arch.mdn.hidden = 8;
        arch.mdn.residual = residual;
        let mut m = WorldModel::new(&arch, device).expect("model");
        let out = arch.mdn.z_dim * 3 * arch.mdn.mixtures;
        m.mdn.head.weight = Param::from_tensor(Tensor::zeros([8, out], device));
        m.mdn.head.bias = Some(Param::from_tensor(Tensor::full([out], 0.15, device)));
        m
    }

    #[test]
    fn matched_steps_tell_a_dream_that_keeps_pace_from_one_that_lags() {
        // Real latents move 0.1 a step along both dimensions.
        let real: Vec<f32> = (0..31)
            .flat_map(|k| [0.1 * k as f32, -0.1 * k as f32])
            .collect();
        let pace: Vec<f32> = (1..=15)
            .flat_map(|j| [0.1 * j as f32, -0.1 * j as f32])
            .collect();
        let want: Vec<usize> = (1..=15).collect();
        assert_eq!(matched_steps(&pace, &real, 2), want);
        // A dream at 40 % of the real speed, a little off the path.
        let lag: Vec<f32> = (1..=15)
            .flat_map(|j| [0.04 * j as f32 + 0.01, -0.04 * j as f32])
            .collect();
        let got = matched_steps(&lag, &real, 2);
        assert_eq!(got[14], 6, "{got:?}");
        assert!(got.iter().zip(&want).all(|(g, w)| g <= w), "{got:?}");
        assert!(matched_steps(&lag, &real, 0).is_empty());
    }

    #[test]
    fn open_loop_reports_how_far_the_dream_got() {
        let device = Device::flex();
        let d = 32;
        // μ_k = 0.01·k per dimension: the non-residual constant head's 0.15 is μ_15.
        let lat = LatentEpisode {
            z_dim: d,
            mu: (0..80).flat_map(|k| vec![0.01 * k as f32; d]).collect(),
            log_var: vec![0.0; 80 * d],
            actions: vec![[0.0, 1.0, 0.0]; 79],
        };
        let size = ArchConfig::quick().vae.input_size_px;
        let ep = PreparedEpisode {
            name: "ramp".into(),
            frames: vec![vec![0u8; size * size * 3]; 80],
            actions: lat.actions.clone(),
        };
        let m = constant_head(false, &device);
        // Start at step 10: the dream's every step is μ_15, five steps after the start.
        let (r, _) = open_loop(&m, &[ep], &[lat], &[(0, 10)], 0, 15, &device).expect("dream");
        assert_eq!(r.matched_last_step, 5.0, "{r:?}");
    }

    #[test]
    fn long_dream_flags_a_head_that_integrates_and_passes_one_that_does_not() {
        let device = Device::flex();
        let d = 32;
        let ep = LatentEpisode {
            z_dim: d,
            mu: vec![0.5; 301 * d],
            log_var: vec![0.0; 301 * d],
            actions: vec![[0.0, 1.0, 0.0]; 300],
        };
        let eps = [ep];
        let drifting =
            long_dream(&constant_head(true, &device), &eps, 50, 200, &device).expect("long dream");
        // After step j, z = 0.5 + 0.15·(j + 1) per dimension: beyond 2·‖μ‖ = 2·0.5·√32 (1.0
        // per dimension) from j = 3 (1.1; 0.95 before).
        assert_eq!(drifting.dreams, 1);
        assert_eq!(drifting.median_drift_step, 3, "{drifting:?}");
        assert!(drifting.drifted_share > 0.95, "{drifting:?}");
        let steady =
            long_dream(&constant_head(false, &device), &eps, 50, 200, &device).expect("long dream");
        assert_eq!(steady.median_drift_step, 200, "{steady:?}");
        assert_eq!(steady.drifted_share, 0.0);
    }
}
