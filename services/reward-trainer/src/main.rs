//! `dropj-reward`: the reward trainer's command line. `train` does one training run from a
//! label file (the interim JSON-lines format of `labels_file.rs`) and writes a checkpoint with
//! the held-out figures; bad labels are refused one line each, counted, and never trained on.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand, ValueEnum};
use dropj_reward_trainer::checkpoint::{self, InputFile, Manifest, RewardModel};
use dropj_reward_trainer::labels_file::{read_pref, read_sparse};
use dropj_reward_trainer::{
    CR_INPUT, PrefEnsemble, PrefTrainConfig, PrefTrainState, SparseClassifier, SparseTrainConfig,
};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

const NAME: &str = "dropj-reward";

#[derive(Parser, Debug)]
#[command(name = NAME, about = "Train the reward models of DROP/DROPe/DROPJ and DROS/ReQueST")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Kind {
    /// The preference ensemble (labels: pairs of segments with μ).
    Preference,
    /// The sparse-label classifier (labels: rows with −1, 0 or +10).
    Sparse,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// One training run from a label file; writes a checkpoint directory.
    Train {
        /// JSON lines of labels (see the crate README).
        #[arg(long)]
        labels: PathBuf,
        /// Checkpoint directory to write.
        #[arg(long)]
        out: PathBuf,
        /// Which model.
        #[arg(long, value_enum, default_value = "preference")]
        model: Kind,
        /// Values per input row (547 Car Racing, 2115 Obstacle Car Racing).
        #[arg(long, default_value_t = CR_INPUT)]
        input: usize,
        /// Steps per segment (preference labels).
        #[arg(long, default_value_t = 20)]
        segment: usize,
        /// Epochs (default: the paper's, 60 preference / 200 sparse).
        #[arg(long)]
        epochs: Option<usize>,
        /// Share of the preference labels held out for the accuracy figures (the paper holds
        /// none out; 0 trains on all).
        #[arg(long, default_value_t = 0.2)]
        heldout: f64,
        /// Share of the sparse labels trained on (0.8 DROS, 0.99 ReQueST).
        #[arg(long, default_value_t = 0.8)]
        train_fraction: f64,
        /// Seed of initialisation, split and shuffles.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Continue the preference run checkpointed in --out (same labels and configuration;
        /// --epochs may be raised).
        #[arg(long)]
        resume: bool,
    },
}

impl Cli {
    fn problems(&self) -> Vec<String> {
        let Cmd::Train {
            labels,
            input,
            segment,
            heldout,
            ..
        } = &self.cmd;
        let mut p = Vec::new();
        if !labels.is_file() {
            p.push(format!("--labels {}: no such file", labels.display()));
        }
        if *input == 0 || *segment == 0 {
            p.push("--input and --segment must be positive".into());
        }
        if !(0.0..1.0).contains(heldout) {
            p.push(format!("--heldout {heldout} is not in [0, 1)"));
        }
        p
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let Cmd::Train {
        labels,
        out,
        model,
        input,
        segment,
        epochs,
        heldout,
        train_fraction,
        seed,
        resume,
    } = cli.cmd;
    let labels_file = InputFile {
        role: "labels".into(),
        path: labels.display().to_string(),
        sha256: checkpoint::file_hash(&labels)?,
    };
    let t0 = std::time::Instant::now();
    let (trained, mut manifest) = match model {
        Kind::Preference => {
            let read = read_pref(&labels, input, segment)?;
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
            let held = all.subset(&idx[..n_held]);
            let train = all.subset(&idx[n_held..]);
            let cfg = PrefTrainConfig {
                epochs: epochs.unwrap_or(60),
                seed,
                ..PrefTrainConfig::default()
            };
            let (mut ens, mut state) = if resume {
                resume_pref(&out, input, &cfg, &labels_file)?
            } else {
                let ens = PrefEnsemble::new(input, seed);
                let state = PrefTrainState::new(&ens);
                (ens, state)
            };
            let base = |model: &RewardModel| -> anyhow::Result<Manifest> {
                let mut m = Manifest::new(model, train.len(), serde_json::to_value(&cfg)?);
                m.metrics
                    .insert("labels_refused".into(), read.refused.len() as f64);
                m.metrics.insert("heldout_pairs".into(), held.len() as f64);
                m.inputs.push(labels_file.clone());
                Ok(m)
            };
            // A checkpoint after every epoch, with the optimiser state, so a killed run
            // continues with --resume.
            let mut failed: Option<anyhow::Error> = None;
            ens.train_from(&train, &cfg, &mut state, |model, st| {
                if failed.is_some() {
                    return;
                }
                if let Some(l) = st.epoch_loss.last() {
                    tracing::info!("epoch {}/{}: loss {l:.4}", st.epochs_done, cfg.epochs);
                }
                let model = RewardModel::Preference(model.clone());
                let saved = base(&model).and_then(|mut m| {
                    save_with_progress(&out, &model, &mut m, st)?;
                    Ok(())
                });
                failed = saved.err();
            })?;
            if let Some(e) = failed {
                return Err(e);
            }
            let model = RewardModel::Preference(ens.clone());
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
            save_with_progress(&out, &model, &mut m, &state)?;
            (model, m)
        }
        Kind::Sparse => {
            if resume {
                bail!(
                    "--resume continues preference runs only (the sparse model trains in one go)"
                );
            }
            let read = read_sparse(&labels, input)?;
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
            let mut c = SparseClassifier::new(input, seed);
            let report = c.train(&all, &cfg)?;
            let model = RewardModel::Sparse(c);
            let mut m = Manifest::new(&model, report.split.0, serde_json::to_value(&cfg)?);
            m.metrics
                .insert("labels_refused".into(), read.refused.len() as f64);
            m.metrics
                .insert("best_epoch".into(), report.best_epoch as f64);
            if let Some(&(_, loss, acc)) = report
                .validation
                .iter()
                .find(|(e, _, _)| *e == report.best_epoch)
            {
                tracing::info!(
                    "validation at epoch {}: loss {loss:.4}, accuracy {acc:.3}",
                    report.best_epoch
                );
                m.metrics.insert("heldout_loss".into(), loss);
                m.metrics.insert("heldout_accuracy".into(), acc);
            }
            (model, m)
        }
    };
    manifest
        .metrics
        .insert("train_secs".into(), t0.elapsed().as_secs_f64());
    if manifest.inputs.is_empty() {
        manifest.inputs.push(labels_file);
    }
    let hash = checkpoint::save(&out, &trained, &manifest)
        .with_context(|| format!("saving the checkpoint to {}", out.display()))?;
    println!("{}: {hash}", out.display());
    Ok(())
}

/// Saves `model` with the optimiser state of `st` (Adam file first, named by its hash; then
/// weights and manifest; then the Adam files no manifest names any more).
fn save_with_progress(
    out: &std::path::Path,
    model: &RewardModel,
    m: &mut Manifest,
    st: &PrefTrainState,
) -> anyhow::Result<()> {
    let progress = checkpoint::save_adam(
        out,
        &st.adam,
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
    if m.inputs.first().map(|f| f.sha256.as_str()) != Some(labels.sha256.as_str()) {
        bail!(
            "--resume: {} was trained on another label file",
            out.display()
        );
    }
    let mut theirs = m.train.clone();
    let mut ours = serde_json::to_value(cfg)?;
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
    let Some(p) = m.progress else {
        bail!("--resume: {} holds no training progress", out.display());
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

fn main() -> std::process::ExitCode {
    let (args, check) = dropj_app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_app::check_report(NAME, &cli.problems());
    }
    dropj_app::main_sync(NAME, || run(cli))
}
