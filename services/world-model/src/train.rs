//! Training: the VAE first, then the MDN-RNN on the VAE's latents, with Adam, the paper's
//! "dynamic" schedule (learning rate ÷10 after `patience` validations without improvement,
//! down to a floor, then early stopping, keeping the best weights), value clipping 1.0 of the
//! MDN-RNN gradients, indicatif progress bars, a checkpoint after every validation (so
//! `--resume` continues), validation curves and sheets written next to the checkpoint.
//!
//! [`train`] reads top to bottom: start (or resume) a run, the VAE stage, the latents, the
//! MDN-RNN stage, the final checkpoint and pictures. Both stages are one loop,
//! [`Run::stage`]; what differs between them (batches, validation, names) is a [`Stage`],
//! and who computes the gradients is an [`engine::StageEngine`] (burn's autodiff or the CPU
//! kernels).
//!
//! MDN-RNN batches are windows of `mdn_seq_len` transitions cut at random from training
//! episodes (the original used whole 999-step episodes); latents are either re-sampled from
//! (μ, log σ²) for every batch as the original did or taken as μ (`TrainConfig::mdn_latents`);
//! short windows are padded and masked.
//! Evaluation figures are in `eval.rs`, pictures in `sheets.rs`.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use burn::prelude::*;
use indicatif::{ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::LatentEpisode;
use crate::data::{
    EpisodeData, EpisodeSource, FramePool, HeldOut, PreparedEpisode, TrainData, prepare,
    split_episodes,
};
use crate::engine::{self, Engine, EngineError, MdnHostBatch, Network, VaeBatch};
use crate::eval::latent_error;
use dropj_model_wm::checkpoint::{self, Manifest, StageStop, TrainProgress};
use dropj_model_wm::config::{ArchConfig, MdnLatents, TrainConfig};
use dropj_model_wm::frames::frames_to_tensor;
use dropj_model_wm::mdn::MdnRnn;
use dropj_model_wm::model::{ModelError, WorldModel};
use dropj_model_wm::vae::Vae;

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
    /// The engine failed: the CPU kernels refused a shape or a state file, or burn's optimiser
    /// state could not be saved or loaded.
    #[error(transparent)]
    Engine(#[from] EngineError),
}

impl From<crate::data::DataError> for TrainError {
    fn from(e: crate::data::DataError) -> Self {
        match e {
            crate::data::DataError::Episode(why) => TrainError::Data(why),
            crate::data::DataError::Model(m) => TrainError::Model(m),
        }
    }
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

impl TrainOutcome {
    /// What the command prints after training into `out`: the checkpoint, the steps, where
    /// each stage stopped and the held-out metrics.
    pub fn summary(&self, out: &std::path::Path) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let m = &self.manifest;
        let _ = writeln!(
            s,
            "checkpoint: {} (sha256 {})",
            out.display(),
            m.content_hash
        );
        let _ = writeln!(
            s,
            "trained {} VAE steps and {} MDN-RNN steps in {:.1}s (this run; {:.1}s in all)",
            m.progress.vae_steps, m.progress.mdn_steps, self.secs, m.progress.train_secs
        );
        for (name, stop) in [
            ("VAE", m.progress.vae_stop),
            ("MDN-RNN", m.progress.mdn_stop),
        ] {
            if let Some(stop) = stop {
                let _ = writeln!(s, "  {name} stopped at {}", stop.describe());
            }
        }
        for (k, v) in &m.metrics {
            let _ = writeln!(s, "  {k}: {v:.6}");
        }
        let _ = writeln!(s, "curves and sheets written next to the checkpoint");
        s
    }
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

/// Trains (or resumes training of) a world model on `episodes`, read one episode at a time and
/// held within `TrainConfig::frame_pool_mib` (see `data::TrainData`).
pub fn train(
    episodes: &dyn EpisodeSource,
    opts: &TrainOptions,
    device: &Device,
) -> Result<TrainOutcome, TrainError> {
    let start = Instant::now();
    let cfg = &opts.train;
    let size = opts.arch.vae.input_size_px;
    let mut data = TrainData::open(
        episodes,
        size,
        cfg.val_fraction,
        cfg.seed,
        cfg.frame_pool_mib.saturating_mul(1 << 20),
        cfg.vae_val_frames,
    )?;
    let mut run = Run::start(opts, device, start)?;

    run.stage(&mut VaeStage::new(
        &mut data.train,
        &data.val,
        cfg,
        size,
        device,
    )?)?;

    let inference = run.model.valid();
    let train_lat = data.train.encode(&inference, device)?;
    let val_lat = data.val.encode(&inference, device)?;
    run.stage(&mut MdnStage::new(&train_lat, &val_lat, cfg, device))?;

    let manifest = run.save()?;
    crate::sheets::write_curves(&opts.out_dir, &run.progress).map_err(TrainError::Pictures)?;
    let valid = run.model.valid();
    crate::sheets::write_sheets(&opts.out_dir, &valid, &data.val, &val_lat, size, device)
        .map_err(TrainError::Pictures)?;
    Ok(TrainOutcome {
        manifest,
        secs: start.elapsed().as_secs_f64(),
    })
}

/// One training run: the model, its progress and metrics, and what every stage shares.
struct Run<'a> {
    opts: &'a TrainOptions,
    /// The autodiff device burn trains on (`device` validates).
    ad: Device,
    rng: ChaCha8Rng,
    model: WorldModel,
    progress: TrainProgress,
    metrics: BTreeMap<String, f64>,
    /// Continuing a checkpoint: optimiser state is only taken from the checkpoint a run
    /// resumes (never from stray files of an earlier run in the same directory).
    resumed: bool,
    start: Instant,
    /// Training seconds of the runs this one resumes.
    prior_secs: f64,
}

impl<'a> Run<'a> {
    /// A fresh model, or the checkpoint in `out_dir` when resuming.
    fn start(
        opts: &'a TrainOptions,
        device: &Device,
        start: Instant,
    ) -> Result<Run<'a>, TrainError> {
        let cfg = &opts.train;
        let ad = device.clone().autodiff();
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        device.seed(cfg.seed);
        ad.seed(cfg.seed);
        let resumed = opts.resume && opts.out_dir.join(checkpoint::MANIFEST_FILE).exists();
        let (model, progress, metrics) = if resumed {
            let (m, man) = checkpoint::load(&opts.out_dir, Some(&opts.arch), &ad)?;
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
            (WorldModel::new(&opts.arch, &ad)?, p, Default::default())
        };
        tracing::info!(
            "gradients: {}",
            if opts.engine == Engine::Burn {
                "burn autodiff"
            } else {
                "dropj-kernels (CPU)"
            }
        );
        Ok(Run {
            opts,
            ad,
            rng,
            model,
            prior_secs: progress.train_secs,
            progress,
            metrics,
            resumed,
            start,
        })
    }

    /// Writes the checkpoint (with the training time so far) and returns its manifest.
    fn save(&mut self) -> Result<Manifest, TrainError> {
        self.progress.train_secs = self.prior_secs + self.start.elapsed().as_secs_f64();
        let mut manifest = Manifest {
            metrics: self.metrics.clone(),
            progress: self.progress.clone(),
            ..Manifest::new(self.opts.arch.clone(), self.opts.train.clone())
        };
        manifest.content_hash = checkpoint::save(&self.opts.out_dir, &self.model, &manifest)?;
        Ok(manifest)
    }

    /// Trains `stage`'s network until its step or time budget or the schedule stops it,
    /// validating and saving every `eval_every` steps, then keeps the best weights, validates
    /// once more and marks the stage done. A stage already done is skipped.
    fn stage<S: Stage>(&mut self, stage: &mut S) -> Result<(), TrainError> {
        let opts = self.opts;
        let cfg = &opts.train;
        let budget = S::PART.budget(cfg);
        let (steps, lr, best_so_far) = {
            let p = S::PART.progress(&mut self.progress);
            if *p.done {
                return Ok(());
            }
            let best = p.curve.iter().map(|c| c.1).min_by(f64::total_cmp);
            (*p.steps, *p.lr, best)
        };
        let started = Instant::now();
        let mut plateau = Plateau {
            best: best_so_far.unwrap_or(f64::INFINITY),
            bad: 0,
            patience: cfg.patience,
            lr,
            lr_min: budget.lr_min,
        };
        let mut best = S::net(&mut self.model).clone();
        let resume_steps = self.resumed.then_some(steps);
        let net = S::net(&mut self.model);
        let mut engine = engine::start(
            opts.engine,
            &*net,
            cfg,
            &opts.out_dir,
            resume_steps,
            &self.ad,
        )?;
        let (bar_name, name) = S::PART.names();
        let pb = bar(opts.progress, budget.max_steps as u64, bar_name);
        pb.set_position(steps as u64);
        stage.begin(&mut self.rng)?;
        let (mut window_t, mut window_items) = (Instant::now(), 0usize);
        let mut steps = steps;
        let why = loop {
            if steps >= budget.max_steps {
                break StageStop::Steps;
            }
            if started.elapsed().as_secs_f64() > budget.max_secs {
                break StageStop::Time;
            }
            let l = engine.step(stage.batch(&mut self.rng)?, plateau.lr)?;
            steps += 1;
            *S::PART.progress(&mut self.progress).steps = steps;
            window_items += stage.items_per_step();
            pb.inc(1);
            if steps % 10 == 0 {
                let rate = window_items as f64 / window_t.elapsed().as_secs_f64().max(1e-9);
                pb.set_message(S::bar_message(l, plateau.lr, rate));
                (window_t, window_items) = (Instant::now(), 0);
            }
            if steps % budget.eval_every != 0 {
                continue;
            }
            engine.store(S::net(&mut self.model))?;
            let v = stage.validate(&self.model.valid())?;
            let (improved, stop) = plateau.observe(v.value);
            if improved {
                best = S::net(&mut self.model).clone();
            }
            let p = S::PART.progress(&mut self.progress);
            p.curve.push((steps, v.value));
            *p.lr = plateau.lr;
            let line = S::describe(steps, &v, plateau.best, plateau.lr);
            pb.suspend(|| tracing::info!("{line}"));
            self.metrics.insert(S::PART.metric().into(), plateau.best);
            self.save()?;
            engine.save_state(&opts.out_dir)?;
            if stop {
                pb.suspend(|| {
                    tracing::info!("{name}: plateau at the lowest learning rate, early stop")
                });
                break StageStop::Plateau;
            }
        };
        pb.finish_and_clear();
        if why == StageStop::Time {
            tracing::warn!(
                "{name}: its time budget ({:.0} s) ran out at step {steps} of {}: this machine \
                 was slower or busier than the budget expects, so the model is weaker than one \
                 trained to its step budget (train again with a larger {} in --train-config, or a \
                 larger --minutes)",
                budget.max_secs,
                budget.max_steps,
                S::PART.secs_key()
            );
        }
        engine.store(S::net(&mut self.model))?;
        if plateau.best.is_finite() {
            *S::net(&mut self.model) = best;
        }
        let v = stage.validate(&self.model.valid())?;
        let p = S::PART.progress(&mut self.progress);
        if p.curve.last().map(|c| c.0) != Some(steps) {
            p.curve.push((steps, v.value));
        }
        *p.done = true;
        *p.stop = Some(why);
        S::record(&mut self.metrics, &v);
        self.save()?;
        engine.save_state(&opts.out_dir)?;
        Ok(())
    }
}

/// A stage's step and time budget and its learning-rate floor.
struct Budget {
    max_steps: usize,
    max_secs: f64,
    eval_every: usize,
    lr_min: f64,
}

/// A stage's own fields of [`TrainProgress`].
struct StageProgress<'p> {
    steps: &'p mut usize,
    done: &'p mut bool,
    stop: &'p mut Option<StageStop>,
    lr: &'p mut f64,
    curve: &'p mut Vec<(usize, f64)>,
}

/// The two stages, and what of the hyper-parameters, the progress and the logs is theirs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Part {
    Vae,
    Mdn,
}

impl Part {
    /// Its name on the progress bar and in the logs.
    fn names(self) -> (&'static str, &'static str) {
        match self {
            Part::Vae => ("VAE", "VAE"),
            Part::Mdn => ("MDN", "MDN-RNN"),
        }
    }

    /// The `TrainConfig` key of its time budget.
    fn secs_key(self) -> &'static str {
        match self {
            Part::Vae => "vae_max_secs",
            Part::Mdn => "mdn_max_secs",
        }
    }

    /// The metric that holds its best (during) and final (after) validation figure.
    fn metric(self) -> &'static str {
        match self {
            Part::Vae => "vae_val_mse",
            Part::Mdn => "mdn_val_latent_mse",
        }
    }

    fn budget(self, c: &TrainConfig) -> Budget {
        let (max_steps, max_secs, eval_every, lr_min) = match self {
            Part::Vae => (
                c.vae_max_steps,
                c.vae_max_secs,
                c.vae_eval_every,
                c.vae_lr_min,
            ),
            Part::Mdn => (
                c.mdn_max_steps,
                c.mdn_max_secs,
                c.mdn_eval_every,
                c.mdn_lr_min,
            ),
        };
        Budget {
            max_steps,
            max_secs,
            eval_every,
            lr_min,
        }
    }

    fn progress(self, p: &mut TrainProgress) -> StageProgress<'_> {
        let (steps, done, stop, lr, curve) = match self {
            Part::Vae => (
                &mut p.vae_steps,
                &mut p.vae_done,
                &mut p.vae_stop,
                &mut p.vae_lr,
                &mut p.vae_val_curve,
            ),
            Part::Mdn => (
                &mut p.mdn_steps,
                &mut p.mdn_done,
                &mut p.mdn_stop,
                &mut p.mdn_lr,
                &mut p.mdn_val_curve,
            ),
        };
        StageProgress {
            steps,
            done,
            stop,
            lr,
            curve,
        }
    }
}

/// One validation: the figure the schedule watches (lower is better), and the copy-last
/// baseline of the same data where the stage has one.
struct Validation {
    value: f64,
    copy_last: Option<f64>,
}

/// What differs between the VAE stage and the MDN-RNN stage ([`Run::stage`] is the rest).
trait Stage {
    /// The network it trains.
    type Net: Network;
    /// Which stage it is.
    const PART: Part;
    /// Its network in the model.
    fn net(model: &mut WorldModel) -> &mut Self::Net;
    /// Gets the batches ready; called once, when the stage runs.
    fn begin(&mut self, rng: &mut ChaCha8Rng) -> Result<(), TrainError>;
    /// The next training batch.
    fn batch(
        &mut self,
        rng: &mut ChaCha8Rng,
    ) -> Result<<Self::Net as Network>::Batch<'_>, TrainError>;
    /// Items a step trains on, for the rate on the bar.
    fn items_per_step(&self) -> usize;
    /// The bar's message: loss, learning rate, items per second.
    fn bar_message(loss: f32, lr: f64, rate: f64) -> String;
    /// Validates `model` (without autodiff).
    fn validate(&self, model: &WorldModel) -> Result<Validation, TrainError>;
    /// The log line of a validation at `steps`.
    fn describe(steps: usize, v: &Validation, best: f64, lr: f64) -> String;
    /// Records the final validation in the metrics.
    fn record(metrics: &mut BTreeMap<String, f64>, v: &Validation) {
        metrics.insert(Self::PART.metric().into(), v.value);
    }
}

/// The VAE on shuffled training frames, validated by reconstruction MSE.
struct VaeStage<'d, 's> {
    pool: &'d mut FramePool<'s>,
    val: &'d HeldOut<'s>,
    batch: usize,
    size: usize,
    val_frames: usize,
    device: &'d Device,
}

impl<'d, 's> VaeStage<'d, 's> {
    fn new(
        pool: &'d mut FramePool<'s>,
        val: &'d HeldOut<'s>,
        cfg: &TrainConfig,
        size: usize,
        device: &'d Device,
    ) -> Result<VaeStage<'d, 's>, TrainError> {
        let frames = pool.total_frames();
        if frames < cfg.vae_batch {
            return Err(TrainError::Data(format!(
                "{frames} training frames, fewer than one batch of {}",
                cfg.vae_batch
            )));
        }
        Ok(VaeStage {
            pool,
            val,
            batch: cfg.vae_batch,
            size,
            val_frames: cfg.vae_val_frames,
            device,
        })
    }
}

impl Stage for VaeStage<'_, '_> {
    type Net = Vae;
    const PART: Part = Part::Vae;

    fn begin(&mut self, rng: &mut ChaCha8Rng) -> Result<(), TrainError> {
        Ok(self.pool.begin(rng)?)
    }

    fn batch(&mut self, rng: &mut ChaCha8Rng) -> Result<VaeBatch<'_>, TrainError> {
        Ok(self.pool.batch(self.batch, rng)?)
    }

    fn items_per_step(&self) -> usize {
        self.batch
    }

    fn bar_message(loss: f32, lr: f64, rate: f64) -> String {
        format!("loss {loss:.1} lr {lr:.0e} {rate:.0} img/s")
    }

    fn validate(&self, model: &WorldModel) -> Result<Validation, TrainError> {
        let value = vae_val_mse(
            model,
            std::slice::from_ref(self.val.mse_frames()),
            self.size,
            self.val_frames,
            self.device,
        )?;
        Ok(Validation {
            value,
            copy_last: None,
        })
    }

    fn describe(steps: usize, v: &Validation, best: f64, lr: f64) -> String {
        format!(
            "VAE step {steps}: validation MSE {:.5} (best {best:.5}), lr {lr:.0e}",
            v.value
        )
    }

    fn net(model: &mut WorldModel) -> &mut Vae {
        &mut model.vae
    }
}

/// The MDN-RNN on random windows of the training latents, validated by next-latent MSE
/// against copying the last latent.
struct MdnStage<'d> {
    train: &'d [LatentEpisode],
    val: &'d [LatentEpisode],
    usable: Vec<usize>,
    shape: MdnBatchShape,
    device: &'d Device,
}

impl<'d> MdnStage<'d> {
    fn new(
        train: &'d [LatentEpisode],
        val: &'d [LatentEpisode],
        cfg: &TrainConfig,
        device: &'d Device,
    ) -> MdnStage<'d> {
        MdnStage {
            train,
            val,
            device,
            usable: Vec::new(),
            shape: MdnBatchShape {
                batch: cfg.mdn_batch,
                len: cfg.mdn_seq_len,
                latents: cfg.mdn_latents,
            },
        }
    }
}

impl Stage for MdnStage<'_> {
    type Net = MdnRnn;
    const PART: Part = Part::Mdn;

    fn begin(&mut self, _rng: &mut ChaCha8Rng) -> Result<(), TrainError> {
        self.usable = (0..self.train.len())
            .filter(|&i| !self.train[i].actions.is_empty())
            .collect();
        if self.usable.is_empty() {
            return Err(TrainError::Data(
                "no training episode has a transition".into(),
            ));
        }
        Ok(())
    }

    fn batch(&mut self, rng: &mut ChaCha8Rng) -> Result<MdnHostBatch, TrainError> {
        Ok(mdn_batch(self.train, &self.usable, self.shape, rng))
    }

    fn items_per_step(&self) -> usize {
        self.shape.batch * self.shape.len
    }

    fn bar_message(loss: f32, lr: f64, rate: f64) -> String {
        format!("nll {loss:.3} lr {lr:.0e} {rate:.0} steps/s")
    }

    fn validate(&self, model: &WorldModel) -> Result<Validation, TrainError> {
        let err = latent_error(model, self.val, 50, self.device)?;
        Ok(Validation {
            value: err.model_mse,
            copy_last: Some(err.copy_last_mse),
        })
    }

    fn describe(steps: usize, v: &Validation, _best: f64, lr: f64) -> String {
        format!(
            "MDN step {steps}: next-latent MSE {:.5} (copy-last {:.5}), lr {lr:.0e}",
            v.value,
            v.copy_last.unwrap_or(f64::NAN)
        )
    }

    fn record(metrics: &mut BTreeMap<String, f64>, v: &Validation) {
        metrics.insert(Self::PART.metric().into(), v.value);
        if let Some(c) = v.copy_last {
            metrics.insert("copy_last_latent_mse".into(), c);
        }
    }

    fn net(model: &mut WorldModel) -> &mut MdnRnn {
        &mut model.mdn
    }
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

/// Size and kind of an MDN-RNN batch.
#[derive(Debug, Clone, Copy)]
struct MdnBatchShape {
    batch: usize,
    len: usize,
    latents: MdnLatents,
}

/// One MDN-RNN batch: random windows of `len` transitions; inputs are sampled from the
/// posterior or taken as its means, per `latents`.
fn mdn_batch(
    eps: &[LatentEpisode],
    usable: &[usize],
    shape: MdnBatchShape,
    rng: &mut ChaCha8Rng,
) -> MdnHostBatch {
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
                        mu[j] + sd * dropj_model_wm::mdn::standard_normal(rng)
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
    MdnHostBatch {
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
