//! `dropj-reward`: the reward trainer's command line. `train` does one training run from a
//! label file (the interim JSON-lines format of `labels_file.rs`) and writes a checkpoint with
//! the held-out figures and training-curve PNGs; bad labels are refused one line each, counted,
//! and never trained on. `serve` is the online trainer on the bus (`serve.rs`): every label of
//! the feedback broker, a new checkpoint every N new labels, announced as
//! `reward-model-version`.

use std::path::PathBuf;
use std::time::Duration;

mod serve;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand, ValueEnum};
use dropj_bus::BusArgs;
use dropj_reward_trainer::checkpoint::{self, InputFile, Manifest, ModelKind, RewardModel};
use dropj_reward_trainer::curves::{Curves, write_curves};
use dropj_reward_trainer::labels_file::{read_pref, read_sparse};
use dropj_reward_trainer::online::{OnlineConfig, Thresholds};
use dropj_reward_trainer::sparse::SparseBest;
use dropj_reward_trainer::{
    CR_INPUT, PrefEnsemble, PrefTrainConfig, PrefTrainState, SparseClassifier, SparseTrainConfig,
    SparseTrainState, Standardizer,
};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

const NAME: &str = "dropj-reward";

#[derive(Parser, Debug)]
#[command(
    name = NAME,
    version,
    about = "Train the reward models of DROP/DROPe/DROPJ and DROS/ReQueST",
    long_about = "Train the reward models of DROP/DROPe/DROPJ (the preference ensemble) and \
                  DROS/ReQueST (the sparse-label classifier): `train` does one run from a label \
                  file, `serve` trains online from the feedback broker's labels on the bus. \
                  Every run writes a checkpoint directory (reward-model.safetensors + \
                  reward-model.json with its content hash, loss.png, heldout-accuracy.png)."
)]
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
    /// Does r̂ go down on grass? r̂ along a real recorded episode in the states the MPC
    /// controller sees there (μ of each frame, (c, h) advanced with the recorded actions and
    /// reset every 50 steps), compared on the simulator's off-road steps and road steps (the
    /// flags only measure; the model never sees them): prints the means, their difference and
    /// a one-sided Mann–Whitney U p-value, and writes sheet.png, steps.csv and summary.json.
    Sheet(SheetArgs),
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
        /// Preference ensembles: train on rows standardised by their mean and standard
        /// deviation over the training labels (beyond the paper, whose rows are raw: c reaches
        /// |9| while z stays near 1); the transform is folded into the first layer, so the
        /// checkpoint takes raw rows like any other. A value that never varies over the
        /// training rows (the brake, when D's player never brakes) is ignored: the model could
        /// not learn from it, and would score its other values by its random initialisation.
        #[arg(long)]
        standardize: bool,
        /// Preference ensembles: the number of members, 1 to 64 (beyond the paper, which trains
        /// 3). Training and MPC scoring time grow in proportion. Measured on one demo's labels,
        /// 9 members did not remove the MPC's spread over seeds (the crate README).
        #[arg(long, default_value_t = dropj_reward_trainer::pref::MEMBERS, value_parser = parse_members)]
        members: usize,
        /// Continue the run checkpointed in --out (same labels and configuration; --epochs may
        /// be raised). Preference runs checkpoint every epoch, sparse runs at every validation
        /// (every 5 epochs).
        #[arg(long)]
        resume: bool,
        /// The world-model checkpoint whose dream states the labels' rows hold: its content
        /// hash goes into the manifest, so MPC refuses this reward model with another world
        /// model.
        #[arg(long)]
        wm: Option<PathBuf>,
    },
    /// Train online from the feedback broker's labels on the bus: read every committed label
    /// at start (the broker's labels-all queryable), subscribe to new ones, retrain every
    /// --retrain-every new labels into a new checkpoint <out>/v<NNNN> and publish its
    /// reward-model-version. Labels of another world model, another width or the other kind
    /// are refused (logged, counted). With --tau-mean/--tau-std, a preference label the
    /// current model disputes (the paper's answer-error rule) is held back and its query sent
    /// to the broker on `recheck`, once; the re-answer is taken as verified.
    Serve(ServeCli),
}

#[derive(clap::Args, Debug)]
struct ServeCli {
    #[command(flatten)]
    bus: BusArgs,
    /// Directory of the versions (v0001, v0002, …; a restarted trainer continues the numbering).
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
    /// Content hash of the world model the labels' rows must come from (default: the first
    /// label's).
    #[arg(long)]
    wm_hash: Option<String>,
    /// Instance name of the feedback broker in the group.
    #[arg(long, default_value = "feedback-broker")]
    broker: String,
    /// Retrain after this many new labels.
    #[arg(long, default_value_t = 50)]
    retrain_every: usize,
    /// Start each retraining from the current weights (a fresh optimiser) instead of a fresh
    /// seeded initialisation (the default: each version is a function of its labels alone).
    #[arg(long)]
    warm: bool,
    /// Epochs per retraining (default: the paper's, 60 preference / 200 sparse).
    #[arg(long)]
    epochs: Option<usize>,
    /// Share of the preference queries held out for the accuracy figures (by a hash of the
    /// query id: the same queries in every version).
    #[arg(long, default_value_t = 0.2)]
    heldout: f64,
    /// Share of the sparse labels trained on (0.8 DROS, 0.99 ReQueST).
    #[arg(long, default_value_t = 0.8)]
    train_fraction: f64,
    /// Seed of initialisation and shuffles.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The answer-error rule's τ_mean (with --tau-std; the paper: 0.01–0.1).
    #[arg(long, requires = "tau_std")]
    tau_mean: Option<f64>,
    /// The answer-error rule's τ_std (with --tau-mean).
    #[arg(long, requires = "tau_mean")]
    tau_std: Option<f64>,
    /// Seconds to wait for one reply of the broker's labels-all queryable.
    #[arg(long, default_value_t = 10.0)]
    query_timeout: f64,
}

impl ServeCli {
    fn problems(&self) -> Vec<String> {
        let mut p = self.bus.problems();
        if self.input == 0 || self.segment == 0 {
            p.push("--input and --segment must be positive".into());
        }
        if self.retrain_every == 0 {
            p.push("--retrain-every must be at least 1".into());
        }
        if self.epochs == Some(0) {
            p.push("--epochs must be at least 1".into());
        }
        if !(0.0..1.0).contains(&self.heldout) {
            p.push(format!("--heldout {} is not in [0, 1)", self.heldout));
        }
        if !(self.train_fraction > 0.0 && self.train_fraction <= 1.0) {
            p.push(format!(
                "--train-fraction {} is not in (0, 1]",
                self.train_fraction
            ));
        }
        for (flag, v) in [("--tau-mean", self.tau_mean), ("--tau-std", self.tau_std)] {
            if let Some(v) = v
                && !(v.is_finite() && v >= 0.0)
            {
                p.push(format!("{flag} {v} must be a number ≥ 0"));
            }
        }
        if self.tau_mean.is_some() && matches!(self.model, Kind::Sparse) {
            p.push("--tau-mean/--tau-std apply to preference labels only".into());
        }
        if !(self.query_timeout.is_finite() && self.query_timeout > 0.0) {
            p.push(format!(
                "--query-timeout {} must be positive",
                self.query_timeout
            ));
        }
        if let Err(e) = dropj_protocol::keys::check_name("--broker", &self.broker) {
            p.push(e.to_string());
        }
        if self.out.is_file() {
            p.push(format!(
                "--out {}: is a file, not a directory",
                self.out.display()
            ));
        }
        p
    }

    fn config(&self) -> OnlineConfig {
        let kind = match self.model {
            Kind::Preference => ModelKind::Preference,
            Kind::Sparse => ModelKind::Sparse,
        };
        OnlineConfig {
            model: kind,
            dim: self.input,
            k: self.segment,
            wm_hash: self.wm_hash.clone(),
            retrain_every: self.retrain_every,
            warm: self.warm,
            heldout: self.heldout,
            seed: self.seed,
            pref: PrefTrainConfig {
                epochs: self.epochs.unwrap_or(60),
                seed: self.seed,
                ..PrefTrainConfig::default()
            },
            sparse: SparseTrainConfig {
                epochs: self.epochs.unwrap_or(200),
                train_fraction: self.train_fraction,
                seed: self.seed,
                ..SparseTrainConfig::default()
            },
            recheck: match (self.tau_mean, self.tau_std) {
                (Some(tau_mean), Some(tau_std)) => Some(Thresholds { tau_mean, tau_std }),
                _ => None,
            },
        }
    }
}

/// `dropj-reward sheet`.
#[derive(clap::Args, Debug)]
struct SheetArgs {
    /// The world-model checkpoint the reward model was trained with.
    #[arg(long)]
    wm: PathBuf,
    /// The reward-model checkpoint directory.
    #[arg(long)]
    reward: PathBuf,
    /// Real recordings (MCAP files or directories; held out from the world model's training
    /// for a fair reading).
    #[arg(long, required = true, num_args = 1..)]
    recordings: Vec<PathBuf>,
    /// Which episode of the recordings (in the dataset's order), or `all`.
    #[arg(long, default_value = "0")]
    episode: String,
    /// Output folder (one subfolder per episode with `all`).
    #[arg(long)]
    out: PathBuf,
}

impl SheetArgs {
    fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        if !self.wm.join("world-model.json").is_file() {
            p.push(format!(
                "--wm {}: not a world-model checkpoint",
                self.wm.display()
            ));
        }
        if !self.reward.is_dir() {
            p.push(format!(
                "--reward {}: no such folder",
                self.reward.display()
            ));
        }
        for r in &self.recordings {
            if !r.exists() {
                p.push(format!(
                    "--recordings {}: no such file or folder",
                    r.display()
                ));
            }
        }
        if self.episode != "all" && self.episode.parse::<usize>().is_err() {
            p.push(format!("--episode {}: a number or `all`", self.episode));
        }
        p
    }
}

fn sheet(a: SheetArgs) -> anyhow::Result<()> {
    use dropj_reward_trainer::sheet;
    let device = dropj_world_model::device(false);
    let (wm, wm_manifest) = dropj_world_model::checkpoint::load(&a.wm, None, &device)?;
    let (reward, manifest) = checkpoint::load(&a.reward, None)?;
    let trained_on = manifest.world_model_hash();
    if let Some(h) = &trained_on
        && *h != wm_manifest.content_hash
    {
        bail!(
            "the reward model was trained on world model {h}, --wm {} is {}",
            a.wm.display(),
            wm_manifest.content_hash
        );
    }
    let ds = dropj_dataset::Dataset::open(&a.recordings)?;
    let eps = ds.episodes();
    if eps.is_empty() {
        bail!(
            "no episode in the recordings ({} skipped)",
            ds.skipped().len()
        );
    }
    let which: Vec<usize> = if a.episode == "all" {
        (0..eps.len()).collect()
    } else {
        let n: usize = a.episode.parse()?;
        if n >= eps.len() {
            bail!("--episode {n}: the recordings hold {} episodes", eps.len());
        }
        vec![n]
    };
    let size = wm_manifest.arch.vae.input_size_px;
    let mut all = Vec::new();
    println!(
        "| episode | seed | steps | grass steps | mean r̂ road | mean r̂ grass | difference | p (grass lower) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for &n in &which {
        let ep = ds.load(&eps[n])?;
        let readings = sheet::readings(&wm, size, &device, &reward, &ep)?;
        let summary = sheet::summarize(&readings);
        let dir = if which.len() > 1 {
            a.out.join(format!("episode-{n:03}"))
        } else {
            a.out.clone()
        };
        let png = sheet::write_sheet(&dir, &ep, &readings, &summary)?;
        println!(
            "| {n} | {} | {} | {} | {:.4} | {:.4} | {:.4} | {} |",
            ep.seed,
            summary.steps,
            summary.grass_steps,
            summary.road_mean,
            summary.grass_mean,
            summary.difference,
            summary
                .p_grass_lower
                .map_or("-".into(), |p| format!("{p:.3e}"))
        );
        tracing::info!("sheet: {}", png.display());
        all.extend(readings);
    }
    if which.len() > 1 {
        let s = sheet::summarize(&all);
        println!(
            "| all | | {} | {} | {:.4} | {:.4} | {:.4} | {} |",
            s.steps,
            s.grass_steps,
            s.road_mean,
            s.grass_mean,
            s.difference,
            s.p_grass_lower.map_or("-".into(), |p| format!("{p:.3e}"))
        );
        std::fs::create_dir_all(&a.out)?;
        std::fs::write(
            a.out.join("summary.json"),
            serde_json::to_string_pretty(&s)?,
        )?;
    }
    println!("sheets and steps.csv in {}", a.out.display());
    Ok(())
}

impl Cli {
    fn problems(&self) -> Vec<String> {
        let (labels, input, segment, heldout) = match &self.cmd {
            Cmd::Serve(s) => return s.problems(),
            Cmd::Sheet(s) => return s.problems(),
            Cmd::Train {
                labels,
                input,
                segment,
                heldout,
                ..
            } => (labels, input, segment, heldout),
        };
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
    let cmd = match cli.cmd {
        Cmd::Serve(_) => bail!("serve runs on the bus runtime"),
        Cmd::Sheet(a) => return sheet(a),
        train => train,
    };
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
        standardize,
        members,
        resume,
        wm,
    } = cmd
    else {
        bail!("not a training command");
    };
    let labels_file = InputFile {
        role: "labels".into(),
        path: labels.display().to_string(),
        sha256: checkpoint::file_hash(&labels)?,
    };
    let wm_file = match &wm {
        Some(dir) => Some(InputFile {
            role: "world-model".into(),
            path: dir.display().to_string(),
            sha256: dropj_world_model::checkpoint::read_manifest(dir)
                .with_context(|| format!("--wm {}", dir.display()))?
                .content_hash,
        }),
        None => None,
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
                resume_pref(&out, input, &cfg, &labels_file)?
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
            let mut curves = pref_curves(&out, &state);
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
                    save_with_progress(
                        &out,
                        &folded,
                        &mut m,
                        st,
                        cfg.standardize.then_some(model),
                    )?;
                    write_curves(&out, &curves)?;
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
            save_with_progress(
                &out,
                &model,
                &mut m,
                &state,
                cfg.standardize.then_some(&ens),
            )?;
            write_curves(&out, &curves)?;
            (model, m)
        }
        Kind::Sparse => {
            if standardize {
                bail!("--standardize applies to preference ensembles, not the sparse classifier");
            }
            if members != dropj_reward_trainer::pref::MEMBERS {
                bail!("--members applies to preference ensembles, not the sparse classifier");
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
            let (mut c, mut state) = if resume {
                resume_sparse(&out, input, &cfg, &labels_file)?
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
                    if let Some(&(_, loss, acc)) =
                        st.validation.iter().find(|(e, _, _)| *e == b.epoch)
                    {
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
                failed = save_sparse(&out, model, st, &base).err();
            })?;
            if let Some(e) = failed {
                return Err(e);
            }
            let m = save_sparse(&out, &c, &state, &base)?;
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
            (RewardModel::Sparse(c), m)
        }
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
    let mut c: Curves =
        std::fs::read_to_string(out.join(dropj_reward_trainer::curves::CURVES_JSON))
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

fn main() -> std::process::ExitCode {
    let (args, check) = dropj_bus::app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_bus::app::check_report(NAME, &cli.problems());
    }
    match cli.cmd {
        Cmd::Serve(s) => {
            let cfg = s.config();
            let args = serve::ServeArgs {
                bus: s.bus,
                out: s.out,
                broker: s.broker,
                query_timeout: Duration::from_secs_f64(s.query_timeout),
            };
            dropj_bus::app::main_async(NAME, serve::serve(args, cfg))
        }
        train => dropj_app::main_sync(NAME, || run(Cli { cmd: train })),
    }
}
