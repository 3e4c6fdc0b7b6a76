//! `dropj-reward train`: one training run from a label file (the JSON-lines format of
//! `dropj_model_reward::labels_file`) into a checkpoint with the held-out figures and the
//! training curves; bad labels are refused one line each, counted, and never trained on. A
//! killed run continues with `--resume`.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::ValueEnum;
use dropj_model_reward::checkpoint::{self, InputFile, Manifest, RewardModel};
use dropj_model_reward::labels_file::{read_pref, read_sparse};
use dropj_model_reward::sparse::SparseBest;
use dropj_model_reward::{
    CR_INPUT, PrefEnsemble, PrefTrainConfig, PrefTrainState, SparseClassifier, SparseTrainConfig,
    SparseTrainState, Standardizer,
};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::curves::{Curves, write_curves};

/// Which model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Kind {
    /// The preference ensemble (labels: pairs of segments with μ).
    Preference,
    /// The sparse-label classifier (labels: rows with −1, 0 or +10).
    Sparse,
}

/// One training run from a label file; writes a checkpoint directory.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// JSON lines of labels (see the crate README).
    #[arg(long)]
    pub labels: PathBuf,
    /// Checkpoint directory to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Which model.
    #[arg(long, value_enum, default_value = "preference")]
    pub model: Kind,
    /// Values per input row (547 Car Racing, 2115 Obstacle Car Racing).
    #[arg(long, default_value_t = CR_INPUT)]
    pub input: usize,
    /// Steps per segment (preference labels).
    #[arg(long, default_value_t = 20)]
    pub segment: usize,
    /// Epochs (default: the paper's, 60 preference / 200 sparse).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Share of the preference labels held out for the accuracy figures (the paper holds
    /// none out; 0 trains on all).
    #[arg(long, default_value_t = 0.2)]
    pub heldout: f64,
    /// Share of the sparse labels trained on (0.8 DROS, 0.99 ReQueST).
    #[arg(long, default_value_t = 0.8)]
    pub train_fraction: f64,
    /// Seed of initialisation, split and shuffles.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Preference ensembles: train on rows standardised by their mean and standard
    /// deviation over the training labels (beyond the paper, whose rows are raw: c reaches
    /// |9| while z stays near 1); the transform is folded into the first layer, so the
    /// checkpoint takes raw rows like any other. A value that never varies over the
    /// training rows (the brake, when D's player never brakes) is ignored: the model could
    /// not learn from it, and would score its other values by its random initialisation.
    #[arg(long)]
    pub standardize: bool,
    /// Preference ensembles: the number of members, 1 to 64 (beyond the paper, which trains
    /// 3). Training and MPC scoring time grow in proportion. Measured on one demo's labels,
    /// 9 members did not remove the MPC's spread over seeds (docs/notebook/reward-trainer.md).
    #[arg(long, default_value_t = dropj_model_reward::pref::MEMBERS, value_parser = parse_members)]
    pub members: usize,
    /// Continue the run checkpointed in --out (same labels and configuration; --epochs may
    /// be raised). Preference runs checkpoint every epoch, sparse runs at every validation
    /// (every 5 epochs).
    #[arg(long)]
    pub resume: bool,
    /// The world-model checkpoint whose dream states the labels' rows hold: its content
    /// hash goes into the manifest, so MPC refuses this reward model with another world
    /// model.
    #[arg(long)]
    pub wm: Option<PathBuf>,
}

impl TrainArgs {
    /// What `--check-args` reports without reading the labels.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        if !self.labels.is_file() {
            p.push(format!("--labels {}: no such file", self.labels.display()));
        }
        if self.input == 0 || self.segment == 0 {
            p.push("--input and --segment must be positive".into());
        }
        if !(0.0..1.0).contains(&self.heldout) {
            p.push(format!("--heldout {} is not in [0, 1)", self.heldout));
        }
        p
    }
}

/// The labels file and, with `--wm`, the world model, as the manifest records them.
fn inputs(a: &TrainArgs) -> anyhow::Result<(InputFile, Option<InputFile>)> {
    let labels_file = InputFile {
        role: "labels".into(),
        path: a.labels.display().to_string(),
        sha256: checkpoint::file_hash(&a.labels)?,
    };
    let wm_file = match &a.wm {
        Some(dir) => Some(InputFile {
            role: "world-model".into(),
            path: dir.display().to_string(),
            sha256: dropj_model_wm::checkpoint::read_manifest(dir)
                .with_context(|| format!("--wm {}", dir.display()))?
                .content_hash,
        }),
        None => None,
    };
    Ok((labels_file, wm_file))
}

/// One training run: the model trained (checkpointed as it goes, for `--resume`), then its
/// final checkpoint with the run's inputs and time; prints the checkpoint and its hash.
pub fn train(a: &TrainArgs) -> anyhow::Result<()> {
    let (labels_file, wm_file) = inputs(a)?;
    let t0 = std::time::Instant::now();
    let (trained, mut manifest) = match a.model {
        Kind::Preference => train_preference(a, &labels_file)?,
        Kind::Sparse => train_sparse(a, &labels_file)?,
    };
    manifest
        .metrics
        .insert("train_secs".into(), t0.elapsed().as_secs_f64());
    if manifest.inputs.is_empty() {
        manifest.inputs.push(labels_file);
    }
    if let Some(w) = wm_file {
        manifest.inputs.retain(|i| i.role != "world-model");
        manifest.inputs.push(w);
    }
    let hash = checkpoint::save(&a.out, &trained, &manifest)
        .with_context(|| format!("saving the checkpoint to {}", a.out.display()))?;
    println!("{}: {hash}", a.out.display());
    Ok(())
}

/// The preference ensemble on the pairs of the labels file, a checkpoint after every epoch.
fn train_preference(
    a: &TrainArgs,
    labels_file: &InputFile,
) -> anyhow::Result<(RewardModel, Manifest)> {
    let (input, segment, seed, heldout) = (a.input, a.segment, a.seed, a.heldout);
    let (epochs, standardize, members, resume) = (a.epochs, a.standardize, a.members, a.resume);
    let (labels, out) = (&a.labels, &a.out);
    let read = read_pref(labels, input, segment)?;
    report_refused(&read.refused);
    let all = read.labels;
    if all.is_empty() {
        bail!(
            "{}: no usable label (refused {})",
            labels.display(),
            read.refused.len()
        );
    }
    let mut idx: Vec<usize> = (0..all.len()).collect();
    idx.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let n_held = (all.len() as f64 * heldout).round() as usize;
    let n_held = n_held.min(all.len() - 1);
    let mut held = all.subset(&idx[..n_held]);
    let mut train = all.subset(&idx[n_held..]);
    drop(all);
    let cfg = PrefTrainConfig {
        epochs: epochs.unwrap_or(60),
        seed,
        standardize,
        members,
        ..PrefTrainConfig::default()
    };
    // The ensemble trains in standardised coordinates; what is saved is folded back
    // into raw ones (`saved`), and the standardised weights ride in the progress file
    // for --resume.
    let st = standardize.then(|| Standardizer::of(&train));
    let ignored = st.as_ref().map(Standardizer::ignored).unwrap_or_default();
    if let Some(st) = &st {
        st.apply(&mut train);
        st.apply(&mut held);
    }
    if !ignored.is_empty() {
        tracing::info!(
            "{} input value(s) never vary over the training rows and are ignored \
             (row indices {ignored:?}; of [z | c | h | a], the last 3 are the action)",
            ignored.len()
        );
    }
    let saved = |model: &PrefEnsemble| -> anyhow::Result<PrefEnsemble> {
        Ok(match &st {
            Some(st) => model.folded(st)?,
            None => model.clone(),
        })
    };
    let (mut ens, mut state) = if resume {
        resume_pref(out, input, &cfg, labels_file)?
    } else {
        let ens = PrefEnsemble::with_members(input, members, seed);
        let state = PrefTrainState::new(&ens);
        (ens, state)
    };
    let base = |model: &RewardModel| -> anyhow::Result<Manifest> {
        let mut m = Manifest::new(model, train.len(), serde_json::to_value(&cfg)?);
        m.metrics
            .insert("labels_refused".into(), read.refused.len() as f64);
        m.metrics.insert("heldout_pairs".into(), held.len() as f64);
        if standardize {
            m.metrics
                .insert("inputs_ignored".into(), ignored.len() as f64);
        }
        m.inputs.push(labels_file.clone());
        Ok(m)
    };
    // A checkpoint after every epoch, with the optimiser state, so a killed run
    // continues with --resume.
    let mut failed: Option<anyhow::Error> = None;
    let mut curves = pref_curves(out, &state);
    ens.train_from(&train, &cfg, &mut state, |model, st| {
        if failed.is_some() {
            return;
        }
        if let Some(&l) = st.epoch_loss.last() {
            tracing::info!("epoch {}/{}: loss {l:.4}", st.epochs_done, cfg.epochs);
            curves.loss.push((st.epochs_done, l));
        }
        if !held.is_empty()
            && let Ok(a) = model.accuracy(&held)
        {
            curves.heldout_accuracy.push((st.epochs_done, a.argmax));
            curves
                .heldout_equal_accuracy
                .push((st.epochs_done, a.with_equal));
        }
        let result = saved(model).and_then(|folded| {
            let folded = RewardModel::Preference(folded);
            let mut m = base(&folded)?;
            save_with_progress(out, &folded, &mut m, st, cfg.standardize.then_some(model))?;
            write_curves(out, &curves)?;
            Ok(())
        });
        failed = result.err();
    })?;
    if let Some(e) = failed {
        return Err(e);
    }
    let model = RewardModel::Preference(saved(&ens)?);
    let mut m = base(&model)?;
    if let Some(last) = state.epoch_loss.last() {
        m.metrics.insert("train_loss_last_epoch".into(), *last);
    }
    if !held.is_empty() {
        let acc = ens.accuracy(&held)?;
        tracing::info!(
            "held-out ({} pairs): argmax accuracy {:.3}, with-equal accuracy {:.3}",
            held.len(),
            acc.argmax,
            acc.with_equal
        );
        if acc.argmax.is_finite() {
            m.metrics
                .insert("heldout_argmax_accuracy".into(), acc.argmax);
        }
        m.metrics
            .insert("heldout_equal_accuracy".into(), acc.with_equal);
    }
    save_with_progress(out, &model, &mut m, &state, cfg.standardize.then_some(&ens))?;
    write_curves(out, &curves)?;
    Ok((model, m))
}

/// The sparse-label classifier on the rows of the labels file, a checkpoint at every
/// validation.
fn train_sparse(a: &TrainArgs, labels_file: &InputFile) -> anyhow::Result<(RewardModel, Manifest)> {
    let (input, seed, train_fraction) = (a.input, a.seed, a.train_fraction);
    let (epochs, standardize, members, resume) = (a.epochs, a.standardize, a.members, a.resume);
    let (labels, out) = (&a.labels, &a.out);
    if standardize {
        bail!("--standardize applies to preference ensembles, not the sparse classifier");
    }
    if members != dropj_model_reward::pref::MEMBERS {
        bail!("--members applies to preference ensembles, not the sparse classifier");
    }
    let read = read_sparse(labels, input)?;
    report_refused(&read.refused);
    let all = read.labels;
    if all.is_empty() {
        bail!(
            "{}: no usable label (refused {})",
            labels.display(),
            read.refused.len()
        );
    }
    let cfg = SparseTrainConfig {
        epochs: epochs.unwrap_or(200),
        train_fraction,
        seed,
        ..SparseTrainConfig::default()
    };
    let (mut c, mut state) = if resume {
        resume_sparse(out, input, &cfg, labels_file)?
    } else {
        let c = SparseClassifier::new(input, seed);
        let state = SparseTrainState::new(&c);
        (c, state)
    };
    let base = |model: &RewardModel, st: &SparseTrainState| -> anyhow::Result<Manifest> {
        let mut m = Manifest::new(model, st.split.0, serde_json::to_value(&cfg)?);
        m.metrics
            .insert("labels_refused".into(), read.refused.len() as f64);
        if let Some(b) = &st.best {
            m.metrics.insert("best_epoch".into(), b.epoch as f64);
            if let Some(&(_, loss, acc)) = st.validation.iter().find(|(e, _, _)| *e == b.epoch) {
                m.metrics.insert("heldout_loss".into(), loss);
                m.metrics.insert("heldout_accuracy".into(), acc);
            }
        }
        m.inputs.push(labels_file.clone());
        Ok(m)
    };
    // A checkpoint at every validation (the best weights so far, with the current
    // ones and Adam's state beside them), so a killed run continues with --resume.
    let mut failed: Option<anyhow::Error> = None;
    c.train_from(&all, &cfg, &mut state, |model, st| {
        if failed.is_some() || st.epochs_done % cfg.validate_every != 0 {
            return;
        }
        if let Some(&(e, loss, acc)) = st.validation.last() {
            tracing::info!(
                "epoch {e}/{}: validation loss {loss:.4}, accuracy {acc:.3}",
                cfg.epochs
            );
        }
        failed = save_sparse(out, model, st, &base).err();
    })?;
    if let Some(e) = failed {
        return Err(e);
    }
    let m = save_sparse(out, &c, &state, &base)?;
    let report = c.finish(&cfg, &state);
    if let Some(&(_, loss, acc)) = report
        .validation
        .iter()
        .find(|(e, _, _)| *e == report.best_epoch)
    {
        tracing::info!(
            "validation at epoch {}: loss {loss:.4}, accuracy {acc:.3}",
            report.best_epoch
        );
    }
    let mut m = m;
    m.metrics
        .insert("best_epoch".into(), report.best_epoch as f64);
    Ok((RewardModel::Sparse(c), m))
}

/// Saves `model` with the optimiser state of `st` (Adam file first, named by its hash; then
/// weights and manifest; then the Adam files no manifest names any more).
fn save_with_progress(
    out: &std::path::Path,
    model: &RewardModel,
    m: &mut Manifest,
    st: &PrefTrainState,
    standardized: Option<&PrefEnsemble>,
) -> anyhow::Result<()> {
    // A standardised run's own weights (the checkpoint holds them folded into raw rows' terms).
    let extra: Vec<(&str, &[f32])> = standardized
        .map(|e| vec![(STANDARDIZED, e.params())])
        .unwrap_or_default();
    let progress = checkpoint::save_adam_with(
        out,
        &st.adam,
        &extra,
        st.epochs_done,
        st.steps,
        st.epoch_loss.clone(),
    )
    .with_context(|| format!("saving the optimiser state to {}", out.display()))?;
    m.progress = Some(progress.clone());
    checkpoint::save(out, model, m)
        .with_context(|| format!("saving the checkpoint to {}", out.display()))?;
    checkpoint::remove_stale_adam(out, &progress);
    Ok(())
}

/// Name of the standardised weights in a standardised run's progress file.
const STANDARDIZED: &str = "standardized";

/// The model and training state of the run in `out`, refused when it is another run.
fn resume_pref(
    out: &std::path::Path,
    input: usize,
    cfg: &PrefTrainConfig,
    labels: &InputFile,
) -> anyhow::Result<(PrefEnsemble, PrefTrainState)> {
    let (model, m) = checkpoint::load(out, Some(input))
        .with_context(|| format!("--resume: cannot load {}", out.display()))?;
    let RewardModel::Preference(ens) = model else {
        bail!(
            "--resume: {} holds a sparse model, not a preference ensemble",
            out.display()
        );
    };
    check_same_run(out, &m, serde_json::to_value(cfg)?, labels)?;
    let Some(p) = m.progress else {
        bail!("--resume: {} holds no training progress", out.display());
    };
    let ens = if cfg.standardize {
        let own = checkpoint::load_progress_tensor(out, &p, STANDARDIZED, ens.params().len())?;
        PrefEnsemble::from_params(ens.input(), ens.members(), own)?
    } else {
        ens
    };
    let adam = checkpoint::load_adam(out, &p, ens.params().len())?;
    tracing::info!("resuming {} after epoch {}", out.display(), p.epochs_done);
    Ok((
        ens,
        PrefTrainState {
            adam,
            epochs_done: p.epochs_done,
            steps: p.steps,
            epoch_loss: p.epoch_loss,
        },
    ))
}

/// The curves of the epochs a resumed run already did (their losses; held-out figures of
/// those epochs are read back from the curves file when it is there).
fn pref_curves(out: &std::path::Path, st: &PrefTrainState) -> Curves {
    let mut c: Curves = std::fs::read_to_string(out.join(crate::curves::CURVES_JSON))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    let done = st.epochs_done;
    c.loss = st
        .epoch_loss
        .iter()
        .enumerate()
        .map(|(i, &l)| (i + 1, l))
        .collect();
    c.heldout_accuracy.retain(|&(e, _)| e <= done);
    c.heldout_equal_accuracy.retain(|&(e, _)| e <= done);
    c
}

/// The sparse run's checkpoint: the best weights so far (the current ones before the first
/// validation) in the weights file, the current ones and Adam's state in the progress file,
/// the curves beside them. Returns the manifest written.
fn save_sparse(
    out: &std::path::Path,
    model: &SparseClassifier,
    st: &SparseTrainState,
    base: &dyn Fn(&RewardModel, &SparseTrainState) -> anyhow::Result<Manifest>,
) -> anyhow::Result<Manifest> {
    let best = match &st.best {
        Some(b) => SparseClassifier::from_params(model.input(), model.members(), b.params.clone())?,
        None => model.clone(),
    };
    let kept = RewardModel::Sparse(best);
    let mut m = base(&kept, st)?;
    let mut progress = checkpoint::save_adam_with(
        out,
        &st.adam,
        &[("current", model.params())],
        st.epochs_done,
        st.steps,
        st.epoch_loss.clone(),
    )
    .with_context(|| format!("saving the optimiser state to {}", out.display()))?;
    progress.validation = st.validation.clone();
    progress.best = st.best.as_ref().map(|b| (b.epoch, b.loss));
    m.progress = Some(progress.clone());
    checkpoint::save(out, &kept, &m)
        .with_context(|| format!("saving the checkpoint to {}", out.display()))?;
    checkpoint::remove_stale_adam(out, &progress);
    let curves = Curves {
        loss: st
            .epoch_loss
            .iter()
            .enumerate()
            .map(|(i, &l)| (i + 1, l))
            .collect(),
        heldout_accuracy: st.validation.iter().map(|&(e, _, a)| (e, a)).collect(),
        heldout_equal_accuracy: Vec::new(),
    };
    write_curves(out, &curves)?;
    Ok(m)
}

/// `--members`: 1 to 64.
fn parse_members(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n @ 1..=64) => Ok(n),
        _ => Err(format!("`{s}`: an ensemble of 1 to 64 members")),
    }
}

/// Refuses to resume `out` when it was trained on another label file or configuration.
fn check_same_run(
    out: &std::path::Path,
    m: &Manifest,
    cfg: serde_json::Value,
    labels: &InputFile,
) -> anyhow::Result<()> {
    if m.inputs.first().map(|f| f.sha256.as_str()) != Some(labels.sha256.as_str()) {
        bail!(
            "--resume: {} was trained on another label file",
            out.display()
        );
    }
    let mut theirs = m.train.clone();
    let mut ours = cfg;
    for v in [&mut theirs, &mut ours] {
        if let Some(o) = v.as_object_mut() {
            o.remove("epochs");
        }
    }
    if theirs != ours {
        bail!(
            "--resume: {} was trained with another configuration ({theirs} vs {ours})",
            out.display()
        );
    }
    Ok(())
}

/// The sparse model and training state of the run in `out`, refused when it is another run.
fn resume_sparse(
    out: &std::path::Path,
    input: usize,
    cfg: &SparseTrainConfig,
    labels: &InputFile,
) -> anyhow::Result<(SparseClassifier, SparseTrainState)> {
    let (model, m) = checkpoint::load(out, Some(input))
        .with_context(|| format!("--resume: cannot load {}", out.display()))?;
    let RewardModel::Sparse(kept) = model else {
        bail!(
            "--resume: {} holds a preference ensemble, not a sparse classifier",
            out.display()
        );
    };
    check_same_run(out, &m, serde_json::to_value(cfg)?, labels)?;
    let Some(p) = m.progress else {
        bail!("--resume: {} holds no training progress", out.display());
    };
    let n = kept.params().len();
    let adam = checkpoint::load_adam(out, &p, n)?;
    let current = checkpoint::load_progress_tensor(out, &p, "current", n)?;
    let c = SparseClassifier::from_params(input, kept.members(), current)?;
    let best = p.best.map(|(epoch, loss)| SparseBest {
        epoch,
        loss,
        params: kept.params().to_vec(),
    });
    tracing::info!("resuming {} after epoch {}", out.display(), p.epochs_done);
    Ok((
        c,
        SparseTrainState {
            adam,
            epochs_done: p.epochs_done,
            steps: p.steps,
            epoch_loss: p.epoch_loss,
            validation: p.validation,
            best,
            split: (0, 0),
        },
    ))
}

fn report_refused(refused: &[String]) {
    const SHOWN: usize = 20;
    for line in refused.iter().take(SHOWN) {
        tracing::warn!("refused {line}");
    }
    if refused.len() > SHOWN {
        tracing::warn!("… and {} more refused labels", refused.len() - SHOWN);
    }
    if !refused.is_empty() {
        tracing::warn!("{} labels refused, none of them trained on", refused.len());
    }
}
