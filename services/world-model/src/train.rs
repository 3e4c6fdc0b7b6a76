//! Training: the VAE first, then the MDN-RNN on the VAE's latents, with Adam, the paper's
//! "dynamic" schedule (learning rate ÷10 after `patience` validations without improvement,
//! down to a floor, then early stopping, keeping the best weights), value clipping 1.0 of the
//! MDN-RNN gradients, indicatif progress bars, a checkpoint after every validation (so
//! `--resume` continues), validation curves and sheets written next to the checkpoint.
//!
//! MDN-RNN batches are windows of `mdn_seq_len` transitions cut at random from training
//! episodes (the original used whole 999-step episodes); latents are either re-sampled from
//! (μ, log σ²) for every batch as the original did or taken as μ (`TrainConfig::mdn_latents`);
//! short windows are padded and masked.
//! Evaluation figures are in `eval.rs`, pictures in `sheets.rs`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use indicatif::{ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::{self, Manifest, TrainProgress};
use crate::config::{ArchConfig, MdnLatents, TrainConfig};
use crate::data::{
    EpisodeData, EpisodeSource, PreparedEpisode, TrainData, frames_to_tensor, prepare,
    split_episodes,
};
use crate::eval::{LatentEpisode, latent_error};
use crate::fast::{Engine, FastError, MdnEngine, VaeEngine};
use crate::mdn::{LstmState, mdn_loss};
use crate::model::{ModelError, WorldModel};

/// Training errors.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Bad input data.
    #[error("data: {0}")]
    Data(String),
    /// Checkpoint problem (including an architecture mismatch on resume).
    #[error(transparent)]
    Checkpoint(#[from] checkpoint::CheckpointError),
    /// Model problem.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Writing plots or sheets failed.
    #[error("writing pictures: {0}")]
    Pictures(String),
    /// The CPU kernels refused a shape or a state file.
    #[error("kernels: {0}")]
    Fast(#[from] FastError),
    /// Optimiser state could not be saved or loaded.
    #[error("optimiser state {path}: {why}")]
    Optim {
        /// The file.
        path: PathBuf,
        /// The cause.
        why: String,
    },
}

/// What to train and where.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Architecture.
    pub arch: ArchConfig,
    /// Hyper-parameters.
    pub train: TrainConfig,
    /// Checkpoint directory.
    pub out_dir: PathBuf,
    /// Continue from the checkpoint in `out_dir` (refused if its architecture differs).
    pub resume: bool,
    /// Show progress bars.
    pub progress: bool,
    /// Who computes the gradients: `Kernels` (CPU) or `Burn` (the device's autodiff); `Auto`
    /// is taken as `Kernels`.
    pub engine: Engine,
}

/// The result of a training run.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// The manifest written last.
    pub manifest: Manifest,
    /// Wall-clock seconds of this run (excluding an earlier run that was resumed).
    pub secs: f64,
}

/// Data split into episodes for training and validation, preprocessed to the model's size.
pub struct SplitData {
    /// Training episodes.
    pub train: Vec<PreparedEpisode>,
    /// Held-out episodes.
    pub val: Vec<PreparedEpisode>,
}

/// Preprocesses and splits episodes by episode.
pub fn split_data(
    episodes: &[EpisodeData],
    size: usize,
    val_fraction: f64,
    seed: u64,
) -> Result<SplitData, TrainError> {
    if episodes.len() < 2 {
        return Err(TrainError::Data(format!(
            "need at least 2 episodes (one held out), got {}",
            episodes.len()
        )));
    }
    let prepared: Vec<PreparedEpisode> = episodes
        .iter()
        .map(|e| prepare(e, size))
        .collect::<Result<_, _>>()
        .map_err(TrainError::Data)?;
    let (tr, va) = split_episodes(prepared.len(), val_fraction, seed);
    Ok(SplitData {
        train: tr.iter().map(|&i| prepared[i].clone()).collect(),
        val: va.iter().map(|&i| prepared[i].clone()).collect(),
    })
}

fn bar(show: bool, len: u64, what: &str) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(len);
    let style =
        ProgressStyle::with_template("{prefix:>5} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar());
    pb.set_style(style);
    pb.set_prefix(what.to_string());
    pb
}

/// Plateau schedule: ÷10 after `patience` validations without a 0.1 % improvement; stops
/// when a plateau happens at the floor.
#[derive(Debug, Clone)]
struct Plateau {
    best: f64,
    bad: usize,
    patience: usize,
    lr: f64,
    lr_min: f64,
}

impl Plateau {
    /// Returns (improved, stop).
    fn observe(&mut self, value: f64) -> (bool, bool) {
        if value < self.best * 0.999 {
            self.best = value;
            self.bad = 0;
            return (true, false);
        }
        self.bad += 1;
        if self.bad >= self.patience {
            self.bad = 0;
            if self.lr <= self.lr_min * 1.0001 {
                return (false, true);
            }
            self.lr = (self.lr / 10.0).max(self.lr_min);
        }
        (false, false)
    }
}

/// Mean squared error per pixel of μ-reconstructions of up to `max_frames` validation frames.
pub fn vae_val_mse(
    model: &WorldModel,
    val: &[PreparedEpisode],
    size: usize,
    max_frames: usize,
    device: &Device,
) -> Result<f64, TrainError> {
    let all: Vec<&[u8]> = val
        .iter()
        .flat_map(|e| e.frames.iter().map(|f| f.as_slice()))
        .collect();
    if all.is_empty() {
        return Err(TrainError::Data("no validation frames".into()));
    }
    let stride = (all.len() / max_frames.max(1)).max(1);
    let picked: Vec<&[u8]> = all
        .iter()
        .step_by(stride)
        .take(max_frames)
        .copied()
        .collect();
    let mut sum = 0.0;
    let mut n = 0usize;
    for chunk in picked.chunks(64) {
        let x = frames_to_tensor(chunk, size, device);
        let (mu, _) = model.vae.encode(x.clone());
        let r = model.vae.decode(mu);
        let e: f32 = (r - x).square().sum().into_scalar();
        sum += e as f64;
        n += chunk.len() * 3 * size * size;
    }
    Ok(sum / n as f64)
}

fn save_optim(optim: &ModuleOptimizer, path: &Path) -> Result<(), TrainError> {
    optim.save(path).map_err(|e| TrainError::Optim {
        path: path.to_path_buf(),
        why: format!("{e:?}"),
    })
}

fn load_optim(optim: ModuleOptimizer, path: &Path) -> Result<ModuleOptimizer, TrainError> {
    if !path.exists() {
        return Ok(optim);
    }
    optim.load(path).map_err(|e| TrainError::Optim {
        path: path.to_path_buf(),
        why: format!("{e:?}"),
    })
}

/// Trains (or resumes training of) a world model on `episodes`, read one episode at a time and
/// held within `TrainConfig::frame_pool_mib` (see `data::TrainData`).
pub fn train(
    episodes: &dyn EpisodeSource,
    opts: &TrainOptions,
    device: &Device,
) -> Result<TrainOutcome, TrainError> {
    let start = Instant::now();
    let cfg = &opts.train;
    let arch = &opts.arch;
    let size = arch.vae.input_size_px;
    let ad = device.clone().autodiff();
    let mut data = TrainData::open(
        episodes,
        size,
        cfg.val_fraction,
        cfg.seed,
        cfg.frame_pool_mib.saturating_mul(1 << 20),
        cfg.vae_val_frames,
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    device.seed(cfg.seed);
    ad.seed(cfg.seed);

    // Optimiser state is only taken from a checkpoint this run resumes (never from stray files
    // of an earlier run in the same directory).
    let resumed = opts.resume && opts.out_dir.join(checkpoint::MANIFEST_FILE).exists();
    let (mut model, mut progress, mut metrics) = if resumed {
        let (m, man) = checkpoint::load(&opts.out_dir, Some(arch), &ad)?;
        tracing::info!(
            vae_steps = man.progress.vae_steps,
            mdn_steps = man.progress.mdn_steps,
            "resuming from {}",
            opts.out_dir.display()
        );
        (m, man.progress, man.metrics)
    } else {
        let p = TrainProgress {
            vae_lr: cfg.vae_lr,
            mdn_lr: cfg.mdn_lr,
            ..TrainProgress::default()
        };
        (WorldModel::new(arch, &ad)?, p, Default::default())
    };
    let vae_optim_path = opts.out_dir.join(checkpoint::VAE_OPTIM_FILE);
    let mdn_optim_path = opts.out_dir.join(checkpoint::MDN_OPTIM_FILE);
    let mut vae_optim = AdamConfig::new().init();
    let mut mdn_optim = AdamConfig::new()
        .with_grad_clipping(Some(GradientClippingConfig::Value(cfg.mdn_clip_value)))
        .init();
    let kernels = opts.engine != Engine::Burn;
    if resumed && !kernels {
        vae_optim = load_optim(vae_optim, &vae_optim_path)?;
        mdn_optim = load_optim(mdn_optim, &mdn_optim_path)?;
    }
    let vae_adam_path = opts.out_dir.join(checkpoint::VAE_ADAM_FILE);
    let mdn_adam_path = opts.out_dir.join(checkpoint::MDN_ADAM_FILE);
    tracing::info!(
        "gradients: {}",
        if kernels {
            "dropj-kernels (CPU)"
        } else {
            "burn autodiff"
        }
    );
    let prior_secs = progress.train_secs;
    let manifest_of =
        |progress: &TrainProgress, metrics: &std::collections::BTreeMap<String, f64>| Manifest {
            metrics: metrics.clone(),
            progress: progress.clone(),
            ..Manifest::new(arch.clone(), cfg.clone())
        };

    // ---------------------------------------------------------------- VAE
    let train_frames = data.train.total_frames();
    if train_frames < cfg.vae_batch {
        return Err(TrainError::Data(format!(
            "{} training frames, fewer than one batch of {}",
            train_frames, cfg.vae_batch
        )));
    }
    if !progress.vae_done {
        let stage_start = Instant::now();
        let mut plateau = Plateau {
            best: f64::INFINITY,
            bad: 0,
            patience: cfg.patience,
            lr: progress.vae_lr,
            lr_min: cfg.vae_lr_min,
        };
        if let Some(&(_, v)) = progress
            .vae_val_curve
            .iter()
            .min_by(|a, b| a.1.total_cmp(&b.1))
        {
            plateau.best = v;
        }
        let mut best = model.vae.clone();
        let mut fast = if kernels {
            let mut e = VaeEngine::new(&arch.vae, &model.vae, cfg.seed)?;
            if resumed && progress.vae_steps > 0 {
                e.load_state(&vae_adam_path, progress.vae_steps)?;
            }
            Some(e)
        } else {
            None
        };
        let save_state = |fast: &Option<VaeEngine>, optim: &ModuleOptimizer| match fast {
            Some(e) => e.save_state(&vae_adam_path).map_err(TrainError::from),
            None => save_optim(optim, &vae_optim_path),
        };
        let pb = bar(opts.progress, cfg.vae_max_steps as u64, "VAE");
        pb.set_position(progress.vae_steps as u64);
        data.train.begin(&mut rng)?;
        let mut window_t = Instant::now();
        let mut window_imgs = 0usize;
        loop {
            if progress.vae_steps >= cfg.vae_max_steps
                || stage_start.elapsed().as_secs_f64() > cfg.vae_max_secs
            {
                break;
            }
            let batch = data.train.batch(cfg.vae_batch, &mut rng)?;
            let l: f32 = match fast.as_mut() {
                Some(e) => e.step(&batch, plateau.lr)?.total,
                None => {
                    let x = frames_to_tensor(&batch, size, &ad);
                    let out = model.vae.forward(x.clone());
                    let loss = model.vae.loss(&out, x);
                    let total = loss.total.clone();
                    let grads = GradientsParams::from_grads(total.backward(), &model.vae);
                    model.vae = vae_optim.step(plateau.lr, model.vae, grads);
                    loss.total.into_scalar()
                }
            };
            progress.vae_steps += 1;
            window_imgs += cfg.vae_batch;
            pb.inc(1);
            if progress.vae_steps % 10 == 0 {
                let rate = window_imgs as f64 / window_t.elapsed().as_secs_f64().max(1e-9);
                pb.set_message(format!("loss {l:.1} lr {:.0e} {rate:.0} img/s", plateau.lr));
                window_t = Instant::now();
                window_imgs = 0;
            }
            if progress.vae_steps % cfg.vae_eval_every == 0 {
                if let Some(e) = &fast {
                    e.store(&mut model.vae)?;
                }
                let mse = vae_val_mse(
                    &model.valid(),
                    std::slice::from_ref(data.val.mse_frames()),
                    size,
                    cfg.vae_val_frames,
                    device,
                )?;
                progress.vae_val_curve.push((progress.vae_steps, mse));
                let (improved, stop) = plateau.observe(mse);
                if improved {
                    best = model.vae.clone();
                }
                progress.vae_lr = plateau.lr;
                pb.suspend(|| {
                    tracing::info!(
                        "{}",
                        format!(
                            "VAE step {}: validation MSE {mse:.5} (best {:.5}), lr {:.0e}",
                            progress.vae_steps, plateau.best, plateau.lr
                        )
                    )
                });
                progress.train_secs = prior_secs + start.elapsed().as_secs_f64();
                metrics.insert("vae_val_mse".into(), plateau.best);
                checkpoint::save(&opts.out_dir, &model, &manifest_of(&progress, &metrics))?;
                save_state(&fast, &vae_optim)?;
                if stop {
                    pb.suspend(|| {
                        tracing::info!("VAE: plateau at the lowest learning rate, early stop")
                    });
                    break;
                }
            }
        }
        pb.finish_and_clear();
        if let Some(e) = &fast {
            e.store(&mut model.vae)?;
        }
        if plateau.best.is_finite() {
            model.vae = best;
        }
        let mse = vae_val_mse(
            &model.valid(),
            std::slice::from_ref(data.val.mse_frames()),
            size,
            cfg.vae_val_frames,
            device,
        )?;
        if progress.vae_val_curve.last().map(|p| p.0) != Some(progress.vae_steps) {
            progress.vae_val_curve.push((progress.vae_steps, mse));
        }
        metrics.insert("vae_val_mse".into(), mse);
        progress.vae_done = true;
        progress.train_secs = prior_secs + start.elapsed().as_secs_f64();
        checkpoint::save(&opts.out_dir, &model, &manifest_of(&progress, &metrics))?;
        save_state(&fast, &vae_optim)?;
    }

    // ---------------------------------------------------------------- MDN-RNN
    let inference = model.valid();
    let train_lat = data.train.encode(&inference, device)?;
    let val_lat = data.val.encode(&inference, device)?;
    if !progress.mdn_done {
        let stage_start = Instant::now();
        let mut plateau = Plateau {
            best: f64::INFINITY,
            bad: 0,
            patience: cfg.patience,
            lr: progress.mdn_lr,
            lr_min: cfg.mdn_lr_min,
        };
        if let Some(&(_, v)) = progress
            .mdn_val_curve
            .iter()
            .min_by(|a, b| a.1.total_cmp(&b.1))
        {
            plateau.best = v;
        }
        let mut best = model.mdn.clone();
        let mut fast = if kernels {
            let mut e = MdnEngine::new(&arch.mdn, &model.mdn, cfg.mdn_clip_value)?;
            if resumed && progress.mdn_steps > 0 {
                e.load_state(&mdn_adam_path, progress.mdn_steps)?;
            }
            Some(e)
        } else {
            None
        };
        let save_state = |fast: &Option<MdnEngine>, optim: &ModuleOptimizer| match fast {
            Some(e) => e.save_state(&mdn_adam_path).map_err(TrainError::from),
            None => save_optim(optim, &mdn_optim_path),
        };
        let pb = bar(opts.progress, cfg.mdn_max_steps as u64, "MDN");
        pb.set_position(progress.mdn_steps as u64);
        let usable: Vec<usize> = (0..train_lat.len())
            .filter(|&i| !train_lat[i].actions.is_empty())
            .collect();
        if usable.is_empty() {
            return Err(TrainError::Data(
                "no training episode has a transition".into(),
            ));
        }
        let mut window_t = Instant::now();
        let mut window_seqs = 0usize;
        loop {
            if progress.mdn_steps >= cfg.mdn_max_steps
                || stage_start.elapsed().as_secs_f64() > cfg.mdn_max_secs
            {
                break;
            }
            let hb = mdn_batch(
                &train_lat,
                &usable,
                MdnBatchShape {
                    batch: cfg.mdn_batch,
                    len: cfg.mdn_seq_len,
                    latents: cfg.mdn_latents,
                },
                &mut rng,
            );
            let b = cfg.mdn_batch;
            let l: f32 = match fast.as_mut() {
                Some(e) => e.step(&hb.view(), plateau.lr)?,
                None => {
                    let (z, a, y, mask) = hb.tensors(&ad);
                    let (p, _) =
                        model
                            .mdn
                            .forward_seq(z, a, LstmState::zeros(b, arch.mdn.hidden, &ad));
                    let loss = mdn_loss(&p, y, mask);
                    let grads = GradientsParams::from_grads(loss.backward(), &model.mdn);
                    model.mdn = mdn_optim.step(plateau.lr, model.mdn, grads);
                    loss.into_scalar()
                }
            };
            progress.mdn_steps += 1;
            window_seqs += b;
            pb.inc(1);
            if progress.mdn_steps % 10 == 0 {
                let rate = window_seqs as f64 * cfg.mdn_seq_len as f64
                    / window_t.elapsed().as_secs_f64().max(1e-9);
                pb.set_message(format!(
                    "nll {l:.3} lr {:.0e} {rate:.0} steps/s",
                    plateau.lr
                ));
                window_t = Instant::now();
                window_seqs = 0;
            }
            if progress.mdn_steps % cfg.mdn_eval_every == 0 {
                if let Some(e) = &fast {
                    e.store(&mut model.mdn)?;
                }
                let err = latent_error(&model.valid(), &val_lat, 50, device)?;
                progress
                    .mdn_val_curve
                    .push((progress.mdn_steps, err.model_mse));
                let (improved, stop) = plateau.observe(err.model_mse);
                if improved {
                    best = model.mdn.clone();
                }
                progress.mdn_lr = plateau.lr;
                pb.suspend(|| {
                    tracing::info!(
                        "{}",
                        format!(
                            "MDN step {}: next-latent MSE {:.5} (copy-last {:.5}), lr {:.0e}",
                            progress.mdn_steps, err.model_mse, err.copy_last_mse, plateau.lr
                        )
                    )
                });
                progress.train_secs = prior_secs + start.elapsed().as_secs_f64();
                metrics.insert("mdn_val_latent_mse".into(), plateau.best);
                checkpoint::save(&opts.out_dir, &model, &manifest_of(&progress, &metrics))?;
                save_state(&fast, &mdn_optim)?;
                if stop {
                    pb.suspend(|| {
                        tracing::info!("MDN-RNN: plateau at the lowest learning rate, early stop")
                    });
                    break;
                }
            }
        }
        pb.finish_and_clear();
        if let Some(e) = &fast {
            e.store(&mut model.mdn)?;
            save_state(&fast, &mdn_optim)?;
        } else {
            save_optim(&mdn_optim, &mdn_optim_path)?;
        }
        if plateau.best.is_finite() {
            model.mdn = best;
        }
        progress.mdn_done = true;
    }
    let valid = model.valid();
    let err = latent_error(&valid, &val_lat, 50, device)?;
    if progress.mdn_val_curve.last().map(|p| p.0) != Some(progress.mdn_steps) {
        progress
            .mdn_val_curve
            .push((progress.mdn_steps, err.model_mse));
    }
    metrics.insert("mdn_val_latent_mse".into(), err.model_mse);
    metrics.insert("copy_last_latent_mse".into(), err.copy_last_mse);
    progress.train_secs = prior_secs + start.elapsed().as_secs_f64();
    let manifest = manifest_of(&progress, &metrics);
    let hash = checkpoint::save(&opts.out_dir, &model, &manifest)?;
    let mut manifest = manifest;
    manifest.content_hash = hash;

    crate::sheets::write_curves(&opts.out_dir, &progress).map_err(TrainError::Pictures)?;
    crate::sheets::write_sheets(&opts.out_dir, &valid, &data.val, &val_lat, size, device)
        .map_err(TrainError::Pictures)?;
    Ok(TrainOutcome {
        manifest,
        secs: start.elapsed().as_secs_f64(),
    })
}

/// Size and kind of an MDN-RNN batch.
#[derive(Debug, Clone, Copy)]
struct MdnBatchShape {
    batch: usize,
    len: usize,
    latents: MdnLatents,
}

/// One MDN-RNN batch on the host, row-major: inputs z [B, L, d], actions [B, L, 3], targets
/// z_{t+1} [B, L, d], mask [B, L].
struct HostMdnBatch {
    b: usize,
    len: usize,
    d: usize,
    zin: Vec<f32>,
    act: Vec<f32>,
    zt: Vec<f32>,
    mask: Vec<f32>,
}

impl HostMdnBatch {
    fn view(&self) -> dropj_kernels::mdn::MdnBatch<'_> {
        dropj_kernels::mdn::MdnBatch {
            b: self.b,
            t: self.len,
            z: &self.zin,
            a: &self.act,
            target: &self.zt,
            mask: &self.mask,
        }
    }

    fn tensors(self, device: &Device) -> (Tensor<3>, Tensor<3>, Tensor<3>, Tensor<2>) {
        let (b, len, d) = (self.b, self.len, self.d);
        (
            Tensor::from_data(TensorData::new(self.zin, [b, len, d]), device),
            Tensor::from_data(TensorData::new(self.act, [b, len, 3]), device),
            Tensor::from_data(TensorData::new(self.zt, [b, len, d]), device),
            Tensor::from_data(TensorData::new(self.mask, [b, len]), device),
        )
    }
}

/// One MDN-RNN batch: random windows of `len` transitions; inputs are sampled from the
/// posterior or taken as its means, per `latents`.
fn mdn_batch(
    eps: &[LatentEpisode],
    usable: &[usize],
    shape: MdnBatchShape,
    rng: &mut ChaCha8Rng,
) -> HostMdnBatch {
    let MdnBatchShape {
        batch: b,
        len,
        latents,
    } = shape;
    let d = eps[usable[0]].z_dim;
    let mut zin = vec![0f32; b * len * d];
    let mut zt = vec![0f32; b * len * d];
    let mut act = vec![0f32; b * len * 3];
    let mut mask = vec![0f32; b * len];
    for row in 0..b {
        let e = &eps[usable[rng.random_range(0..usable.len())]];
        let n = e.actions.len();
        let s = if n > len {
            rng.random_range(0..=n - len)
        } else {
            0
        };
        let take = len.min(n);
        // sample z for frames s ..= s + take
        let sample = |k: usize, rng: &mut ChaCha8Rng| -> Vec<f32> {
            let mu = &e.mu[k * d..(k + 1) * d];
            match latents {
                MdnLatents::Mean => mu.to_vec(),
                MdnLatents::Sampled => (0..d)
                    .map(|j| {
                        let sd = (0.5 * e.log_var[k * d + j]).exp();
                        mu[j] + sd * crate::mdn::standard_normal(rng)
                    })
                    .collect(),
            }
        };
        let mut prev = sample(s, rng);
        for t in 0..take {
            let next = sample(s + t + 1, rng);
            let base = (row * len + t) * d;
            zin[base..base + d].copy_from_slice(&prev);
            zt[base..base + d].copy_from_slice(&next);
            act[(row * len + t) * 3..(row * len + t) * 3 + 3].copy_from_slice(&e.actions[s + t]);
            mask[row * len + t] = 1.0;
            prev = next;
        }
    }
    HostMdnBatch {
        b,
        len,
        d,
        zin,
        act,
        zt,
        mask,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plateau_lowers_the_rate_then_stops() {
        let mut p = Plateau {
            best: f64::INFINITY,
            bad: 0,
            patience: 2,
            lr: 1e-3,
            lr_min: 1e-4,
        };
        assert_eq!(p.observe(1.0), (true, false));
        assert_eq!(p.observe(1.0), (false, false));
        assert_eq!(p.observe(1.0), (false, false));
        assert!((p.lr - 1e-4).abs() < 1e-12);
        assert_eq!(p.observe(0.5), (true, false));
        assert_eq!(p.observe(0.6), (false, false));
        assert_eq!(p.observe(0.6), (false, true));
    }
}
