//! The bus-free logic of `dropj-reward serve`: the label intake (every [`FeedbackLabel`] from
//! the feedback broker is checked, refused with one line and counted, de-duplicated by label id,
//! and the latest answer of each query kept), the paper's answer-error rule applied to each new
//! preference label by the model trained before it arrived (a disputed label is held back and
//! its query sent back to the broker once as a [`LabelRecheck`]; the re-answer is taken as
//! verified), the retraining trigger (every N new labels), one retraining run on a snapshot of
//! the labels ([`retrain`], from scratch or warm-started), and the [`RewardModelVersion`] that
//! announces each new checkpoint. `src/serve.rs` of the binary wires this to the bus.
//!
//! Held-out labels are chosen by a hash of the query id, so a label stays on the same side of
//! the split from one retraining to the next and the held-out figures of successive versions
//! are comparable.

use std::collections::{BTreeMap, HashSet};
use std::path::Path;

use dropj_protocol::msg::{
    FeedbackLabel, Header, LabelKind, LabelRecheck, RewardModelVersion, Time,
};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::curves::{Curves, write_curves};
use dropj_model_reward::checkpoint::{InputFile, Manifest, ModelKind, RewardModel};
use dropj_model_reward::pref::AnswerCheck;
use dropj_model_reward::{
    PrefEnsemble, PrefLabels, PrefTrainConfig, PrefTrainState, RewardError, SparseClassifier,
    SparseLabels, SparseTrainConfig,
};

/// The answer-error rule's thresholds (the paper found 0.01–0.1 useful).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Thresholds {
    /// τ_mean: the largest accepted |μ − μ̂_mean|.
    pub tau_mean: f64,
    /// τ_std: the largest accepted μ̂_std.
    pub tau_std: f64,
}

/// How the online trainer takes labels and retrains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OnlineConfig {
    /// Which model is trained; labels of the other kind are refused.
    pub model: ModelKind,
    /// Values per input row (547 Car Racing, 2115 Obstacle Car Racing).
    pub dim: usize,
    /// Rows per preference segment (20 in the paper).
    pub k: usize,
    /// The world model the rows must come from; `None` adopts the first label's.
    pub wm_hash: Option<String>,
    /// Retrain after this many new labels (≥ 1).
    pub retrain_every: usize,
    /// Start each retraining from the current weights (a fresh optimiser) instead of a fresh
    /// initialisation.
    pub warm: bool,
    /// Share of the preference queries held out for the accuracy figures.
    pub heldout: f64,
    /// Seed of initialisation and shuffles.
    pub seed: u64,
    /// The preference training run.
    pub pref: PrefTrainConfig,
    /// The sparse training run.
    pub sparse: SparseTrainConfig,
    /// The answer-error rule, or `None` to accept every answer.
    pub recheck: Option<Thresholds>,
}

/// Why a label was refused; each prints as one line.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// Rows of another world model's states.
    WorldModel {
        /// The label.
        label_id: u64,
        /// Its world model.
        got: String,
        /// Ours.
        expected: String,
    },
    /// Rows of another width.
    Width {
        /// The label.
        label_id: u64,
        /// Its width.
        got: usize,
        /// Ours.
        expected: usize,
    },
    /// A label of the other model's kind (or an unknown kind).
    Kind {
        /// The label.
        label_id: u64,
        /// Its kind value.
        kind: u8,
    },
    /// Values that do not fit (μ outside [0, 1] or NaN, wrong row count, non-finite rows, a
    /// class reward that is none of −1, 0, +10).
    Bad {
        /// The label.
        label_id: u64,
        /// The query it answers.
        query_id: String,
        /// What is wrong.
        why: RewardError,
    },
}

impl Refusal {
    /// The counter this refusal is counted under.
    pub fn reason(&self) -> &'static str {
        match self {
            Refusal::WorldModel { .. } => "world_model",
            Refusal::Width { .. } => "width",
            Refusal::Kind { .. } => "kind",
            Refusal::Bad { .. } => "bad_values",
        }
    }
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refusal::WorldModel {
                label_id,
                got,
                expected,
            } => write!(
                f,
                "label {label_id}: states of world model {got}, but this trainer trains on \
                 world model {expected}"
            ),
            Refusal::Width {
                label_id,
                got,
                expected,
            } => write!(
                f,
                "label {label_id}: rows of {got} values, but this trainer's model takes {expected}"
            ),
            Refusal::Kind { label_id, kind } => write!(
                f,
                "label {label_id}: kind {kind} is not the kind of label this trainer's model learns from"
            ),
            Refusal::Bad {
                label_id,
                query_id,
                why,
            } => write!(f, "label {label_id} (query {query_id}): {why}"),
        }
    }
}

/// What happened to an offered label.
#[derive(Debug, Clone, PartialEq)]
pub enum Intake {
    /// A new query's label, taken.
    New,
    /// A newer answer to a query already held; it replaces the older one.
    Replaced {
        /// The label id it replaced.
        previous: u64,
    },
    /// This label id was seen before (the start-up replay and the subscription overlap).
    Duplicate,
    /// An older answer to a query that already holds a newer one; ignored.
    Stale,
    /// The current model disputes the answer: held back, the query goes back to the broker.
    Disputed(AnswerCheck),
    /// Refused and counted.
    Refused(Refusal),
}

/// One accepted label as the pool keeps it.
#[derive(Debug, Clone, PartialEq)]
struct Stored {
    label_id: u64,
    /// μ (preference) or the class reward (sparse).
    value: f32,
    rows_a: Vec<f32>,
    rows_b: Vec<f32>,
    heldout: bool,
}

/// The labels the online trainer holds, and its counters.
#[derive(Debug, Clone)]
pub struct LabelPool {
    cfg: OnlineConfig,
    wm_hash: Option<String>,
    accepted: BTreeMap<String, Stored>,
    /// Queries whose answer is disputed, awaiting their re-answer.
    disputed: BTreeMap<String, u64>,
    /// Queries already sent back once (their next answer is taken as verified).
    rechecked: HashSet<String>,
    seen: HashSet<u64>,
    refused: BTreeMap<&'static str, u64>,
    new_since_snapshot: usize,
    last_label_id: u64,
}

/// A copy of the labels for one retraining, taken when it starts.
#[derive(Debug, Clone, PartialEq)]
pub enum TrainingSet {
    /// Preference pairs: trained on, held out.
    Pref {
        /// Trained on.
        train: PrefLabels,
        /// Held out for the accuracy figures.
        held: PrefLabels,
    },
    /// Sparse labels (the classifier splits off its own validation share).
    Sparse(SparseLabels),
}

/// A [`TrainingSet`] with what the checkpoint manifest says about it.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// The labels.
    pub set: TrainingSet,
    /// Labels in the snapshot (trained on and held out).
    pub labels: usize,
    /// The largest label id in it.
    pub last_label_id: u64,
    /// SHA-256 over the label ids and values in label-id order (the "label file" of this run).
    pub digest: String,
    /// The world model of its rows.
    pub wm_hash: String,
    /// Labels refused so far.
    pub refused: u64,
}

impl LabelPool {
    /// An empty pool; refuses a configuration that cannot train.
    pub fn new(cfg: OnlineConfig) -> Result<LabelPool, RewardError> {
        if cfg.dim == 0 || cfg.k == 0 || cfg.retrain_every == 0 {
            return Err(RewardError::Config(format!(
                "dim {}, k {} and retrain_every {} must be positive",
                cfg.dim, cfg.k, cfg.retrain_every
            )));
        }
        if !(0.0..1.0).contains(&cfg.heldout) {
            return Err(RewardError::Config(format!(
                "heldout {} is not in [0, 1)",
                cfg.heldout
            )));
        }
        Ok(LabelPool {
            wm_hash: cfg.wm_hash.clone(),
            cfg,
            accepted: BTreeMap::new(),
            disputed: BTreeMap::new(),
            rechecked: HashSet::new(),
            seen: HashSet::new(),
            refused: BTreeMap::new(),
            new_since_snapshot: 0,
            last_label_id: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &OnlineConfig {
        &self.cfg
    }

    /// The world model the pool takes rows of (`None` until the first label when not given).
    pub fn wm_hash(&self) -> Option<&str> {
        self.wm_hash.as_deref()
    }

    /// Accepted labels (one per query).
    pub fn len(&self) -> usize {
        self.accepted.len()
    }

    /// True when no label is held.
    pub fn is_empty(&self) -> bool {
        self.accepted.is_empty()
    }

    /// Refusals per reason.
    pub fn refused(&self) -> &BTreeMap<&'static str, u64> {
        &self.refused
    }

    /// All refusals.
    pub fn refused_total(&self) -> u64 {
        self.refused.values().sum()
    }

    /// Queries held back awaiting a re-answer.
    pub fn disputed(&self) -> usize {
        self.disputed.len()
    }

    /// Labels taken since the last snapshot.
    pub fn pending(&self) -> usize {
        self.new_since_snapshot
    }

    /// True when enough new labels arrived for a retraining.
    pub fn due(&self) -> bool {
        !self.accepted.is_empty() && self.new_since_snapshot >= self.cfg.retrain_every
    }

    /// Offers one label. `judge` is the model trained before it arrived: with the answer-error
    /// rule on, a preference label it disputes is held back (see [`Intake::Disputed`]).
    pub fn offer(&mut self, label: &FeedbackLabel, judge: Option<&PrefEnsemble>) -> Intake {
        if !self.seen.insert(label.label_id) {
            return Intake::Duplicate;
        }
        let stored = match self.check(label) {
            Ok(s) => s,
            Err(r) => {
                *self.refused.entry(r.reason()).or_insert(0) += 1;
                return Intake::Refused(r);
            }
        };
        if self.wm_hash.is_none() {
            self.wm_hash = Some(label.wm_hash.clone());
        }
        let previous = self.accepted.get(&label.query_id).map(|s| s.label_id);
        if previous.is_some_and(|p| p > label.label_id)
            || self
                .disputed
                .get(&label.query_id)
                .is_some_and(|&d| d > label.label_id)
        {
            return Intake::Stale;
        }
        let verified = self.disputed.remove(&label.query_id).is_some()
            || self.rechecked.contains(&label.query_id);
        if let (Some(th), Some(model), false, ModelKind::Preference) =
            (self.cfg.recheck, judge, verified, self.cfg.model)
        {
            let mut one = PrefLabels::new(self.cfg.dim, self.cfg.k);
            let checked = one
                .push(&stored.rows_a, &stored.rows_b, stored.value)
                .and_then(|()| model.check_answers(&one, th.tau_mean, th.tau_std));
            if let Ok(v) = checked
                && let Some(&c) = v.first()
                && !c.accept
            {
                self.disputed.insert(label.query_id.clone(), label.label_id);
                self.rechecked.insert(label.query_id.clone());
                return Intake::Disputed(c);
            }
        }
        self.last_label_id = self.last_label_id.max(label.label_id);
        self.accepted.insert(label.query_id.clone(), stored);
        self.new_since_snapshot += 1;
        match previous {
            Some(previous) => Intake::Replaced { previous },
            None => Intake::New,
        }
    }

    fn check(&self, l: &FeedbackLabel) -> Result<Stored, Refusal> {
        let want = match self.cfg.model {
            ModelKind::Preference => LabelKind::Pref,
            ModelKind::Sparse => LabelKind::Sparse,
        };
        if l.label_kind() != Some(want) {
            return Err(Refusal::Kind {
                label_id: l.label_id,
                kind: l.kind,
            });
        }
        if l.dim as usize != self.cfg.dim {
            return Err(Refusal::Width {
                label_id: l.label_id,
                got: l.dim as usize,
                expected: self.cfg.dim,
            });
        }
        if let Some(expected) = &self.wm_hash
            && *expected != l.wm_hash
        {
            return Err(Refusal::WorldModel {
                label_id: l.label_id,
                got: l.wm_hash.clone(),
                expected: expected.clone(),
            });
        }
        let bad = |why| Refusal::Bad {
            label_id: l.label_id,
            query_id: l.query_id.clone(),
            why,
        };
        let value = match want {
            LabelKind::Pref => {
                let mut one = PrefLabels::new(self.cfg.dim, self.cfg.k);
                one.push(&l.rows_a, &l.rows_b, l.mu).map_err(bad)?;
                l.mu
            }
            LabelKind::Sparse => {
                let mut one = SparseLabels::new(self.cfg.dim);
                one.push(&l.rows_a, l.reward).map_err(bad)?;
                l.reward
            }
        };
        Ok(Stored {
            label_id: l.label_id,
            value,
            rows_a: l.rows_a.clone(),
            rows_b: l.rows_b.clone(),
            heldout: want == LabelKind::Pref && held_out(&l.query_id, self.cfg.heldout),
        })
    }

    /// A copy of the accepted labels for a retraining (in label-id order); restarts the count
    /// of new labels. `None` when the pool is empty.
    pub fn snapshot(&mut self) -> Option<Snapshot> {
        if self.accepted.is_empty() {
            return None;
        }
        let mut all: Vec<&Stored> = self.accepted.values().collect();
        all.sort_by_key(|s| s.label_id);
        let mut h = Sha256::new();
        for s in &all {
            h.update(s.label_id.to_le_bytes());
            h.update(s.value.to_le_bytes());
            for v in s.rows_a.iter().chain(&s.rows_b) {
                h.update(v.to_le_bytes());
            }
        }
        let digest: String = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
        let set = match self.cfg.model {
            ModelKind::Preference => {
                let mut train = PrefLabels::new(self.cfg.dim, self.cfg.k);
                let mut held = PrefLabels::new(self.cfg.dim, self.cfg.k);
                let any_train = all.iter().any(|s| !s.heldout);
                for s in &all {
                    let to = if s.heldout && any_train {
                        &mut held
                    } else {
                        &mut train
                    };
                    // Checked on intake; a failure here would be a bug, so it is skipped loudly.
                    if let Err(e) = to.push(&s.rows_a, &s.rows_b, s.value) {
                        tracing::error!("label {}: {e}", s.label_id);
                    }
                }
                TrainingSet::Pref { train, held }
            }
            ModelKind::Sparse => {
                let mut set = SparseLabels::new(self.cfg.dim);
                for s in &all {
                    if let Err(e) = set.push(&s.rows_a, s.value) {
                        tracing::error!("label {}: {e}", s.label_id);
                    }
                }
                TrainingSet::Sparse(set)
            }
        };
        self.new_since_snapshot = 0;
        Some(Snapshot {
            set,
            labels: all.len(),
            last_label_id: self.last_label_id,
            digest,
            wm_hash: self.wm_hash.clone().unwrap_or_default(),
            refused: self.refused_total(),
        })
    }
}

/// True when the query `query_id` is held out at share `fraction` (by the first 8 bytes of
/// its SHA-256, so the split is the same in every retraining and every process).
pub fn held_out(query_id: &str, fraction: f64) -> bool {
    let d = Sha256::digest(query_id.as_bytes());
    let mut b = [0u8; 8];
    b.copy_from_slice(&d[..8]);
    (u64::from_le_bytes(b) as f64 / 2f64.powi(64)) < fraction
}

/// The outcome of one retraining: the model, its manifest (without the content hash, which
/// saving fills in) and the curves for the PNGs.
#[derive(Debug, Clone)]
pub struct Retrained {
    /// The new model.
    pub model: RewardModel,
    /// Its manifest.
    pub manifest: Manifest,
    /// Loss and held-out accuracy per epoch.
    pub curves: Curves,
}

/// One retraining on `snap`: from scratch (seeded) or, with `cfg.warm` and a `previous` model
/// of the same kind and width, from its weights with a fresh optimiser.
pub fn retrain(
    snap: &Snapshot,
    cfg: &OnlineConfig,
    previous: Option<&RewardModel>,
) -> Result<Retrained, RewardError> {
    let t0 = std::time::Instant::now();
    let mut curves = Curves::default();
    let (model, trained_on, mut metrics) = match &snap.set {
        TrainingSet::Pref { train, held } => {
            let mut ens = match previous {
                Some(RewardModel::Preference(p)) if cfg.warm && p.input() == cfg.dim => p.clone(),
                _ => PrefEnsemble::new(cfg.dim, cfg.seed),
            };
            let mut state = PrefTrainState::new(&ens);
            ens.train_from(train, &cfg.pref, &mut state, |m, st| {
                let epoch = st.epochs_done;
                if let Some(&l) = st.epoch_loss.last() {
                    curves.loss.push((epoch, l));
                }
                if !held.is_empty()
                    && let Ok(a) = m.accuracy(held)
                {
                    curves.heldout_accuracy.push((epoch, a.argmax));
                    curves.heldout_equal_accuracy.push((epoch, a.with_equal));
                }
            })?;
            let mut metrics = BTreeMap::new();
            metrics.insert("heldout_pairs".to_string(), held.len() as f64);
            if let Some(&l) = state.epoch_loss.last() {
                metrics.insert("train_loss_last_epoch".to_string(), l);
            }
            if !held.is_empty() {
                let a = ens.accuracy(held)?;
                if a.argmax.is_finite() {
                    metrics.insert("heldout_argmax_accuracy".to_string(), a.argmax);
                }
                metrics.insert("heldout_equal_accuracy".to_string(), a.with_equal);
            }
            (RewardModel::Preference(ens), train.len(), metrics)
        }
        TrainingSet::Sparse(set) => {
            let mut c = match previous {
                Some(RewardModel::Sparse(p)) if cfg.warm && p.input() == cfg.dim => p.clone(),
                _ => SparseClassifier::new(cfg.dim, cfg.seed),
            };
            let report = c.train(set, &cfg.sparse)?;
            curves.loss = report
                .epoch_loss
                .iter()
                .enumerate()
                .map(|(i, &l)| (i + 1, l))
                .collect();
            curves.heldout_accuracy = report.validation.iter().map(|&(e, _, a)| (e, a)).collect();
            let mut metrics = BTreeMap::new();
            metrics.insert("best_epoch".to_string(), report.best_epoch as f64);
            if let Some(&(_, loss, acc)) = report
                .validation
                .iter()
                .find(|(e, _, _)| *e == report.best_epoch)
            {
                metrics.insert("heldout_loss".to_string(), loss);
                metrics.insert("heldout_accuracy".to_string(), acc);
            }
            (RewardModel::Sparse(c), report.split.0, metrics)
        }
    };
    metrics.insert("labels_refused".to_string(), snap.refused as f64);
    metrics.insert("last_label_id".to_string(), snap.last_label_id as f64);
    metrics.insert("labels_in_snapshot".to_string(), snap.labels as f64);
    metrics.insert("train_secs".to_string(), t0.elapsed().as_secs_f64());
    let train = serde_json::json!({
        "pref": cfg.pref,
        "sparse": cfg.sparse,
        "warm": cfg.warm,
        "heldout": cfg.heldout,
        "seed": cfg.seed,
        "retrain_every": cfg.retrain_every,
        "k": cfg.k,
    });
    let mut manifest = Manifest::new(&model, trained_on, train);
    manifest.metrics = metrics;
    manifest.inputs.push(InputFile {
        role: "labels".into(),
        path: format!(
            "bus: {} labels up to label id {}",
            snap.labels, snap.last_label_id
        ),
        sha256: snap.digest.clone(),
    });
    manifest.inputs.push(InputFile {
        role: "world-model".into(),
        path: "the world model of the labels' rows".into(),
        sha256: snap.wm_hash.clone(),
    });
    Ok(Retrained {
        model,
        manifest,
        curves,
    })
}

/// A retrained model that could not be saved.
#[derive(Debug, thiserror::Error)]
pub enum SaveError {
    /// The checkpoint.
    #[error(transparent)]
    Checkpoint(#[from] dropj_model_reward::checkpoint::CheckpointError),
    /// The curve pictures.
    #[error(transparent)]
    Curves(#[from] crate::curves::CurveError),
}

/// Saves a retrained model as checkpoint `dir` with its curve PNGs; returns the content hash.
pub fn save_retrained(dir: &Path, r: &Retrained) -> Result<String, SaveError> {
    let hash = dropj_model_reward::checkpoint::save(dir, &r.model, &r.manifest)?;
    write_curves(dir, &r.curves)?;
    Ok(hash)
}

/// The checkpoint directory of version `n` under `out` (`v0001`, `v0002`, …).
pub fn version_dir(out: &Path, n: u32) -> std::path::PathBuf {
    out.join(format!("v{n:04}"))
}

/// The first version number with no checkpoint under `out` (a restarted trainer continues the
/// numbering rather than overwrite a version others may have loaded).
pub fn next_version(out: &Path) -> u32 {
    let Ok(entries) = std::fs::read_dir(out) else {
        return 1;
    };
    entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            name.strip_prefix('v')?.parse::<u32>().ok()
        })
        .max()
        .map_or(1, |n| n + 1)
}

/// The announcement of a saved checkpoint.
pub fn version_message(
    manifest: &Manifest,
    hash: &str,
    checkpoint: &str,
    wm_hash: &str,
    labels_refused: u64,
) -> RewardModelVersion {
    let m = &manifest.metrics;
    let figure = |k: &str| {
        m.get(k)
            .map_or(RewardModelVersion::NOT_MEASURED, |&v| v as f32)
    };
    let (kind, argmax, equal) = match manifest.kind {
        ModelKind::Preference => (
            RewardModelVersion::KIND_PREF,
            figure("heldout_argmax_accuracy"),
            figure("heldout_equal_accuracy"),
        ),
        ModelKind::Sparse => (
            RewardModelVersion::KIND_SPARSE,
            figure("heldout_accuracy"),
            RewardModelVersion::NOT_MEASURED,
        ),
    };
    RewardModelVersion {
        header: Header {
            stamp: Time::now(),
            frame_id: String::new(),
        },
        content_hash: hash.to_string(),
        checkpoint: checkpoint.to_string(),
        kind: kind.to_string(),
        wm_hash: wm_hash.to_string(),
        dim: manifest.input as u32,
        label_count: manifest.label_count as u64,
        last_label_id: m.get("last_label_id").map_or(0, |&v| v as u64),
        labels_refused,
        heldout_argmax_accuracy: argmax,
        heldout_equal_accuracy: equal,
        metrics_json: serde_json::to_string(m).unwrap_or_default(),
        train_json: manifest.train.to_string(),
    }
}

/// The re-check request for a disputed label.
pub fn recheck_message(
    label: &FeedbackLabel,
    check: &AnswerCheck,
    th: &Thresholds,
    reward_hash: &str,
) -> LabelRecheck {
    LabelRecheck {
        header: Header {
            stamp: Time::now(),
            frame_id: String::new(),
        },
        label_id: label.label_id,
        query_id: label.query_id.clone(),
        labeller: label.labeller.clone(),
        mu: label.mu,
        mu_hat_mean: check.mu_hat_mean as f32,
        mu_hat_std: check.mu_hat_std as f32,
        tau_mean: th.tau_mean as f32,
        tau_std: th.tau_std as f32,
        reward_hash: reward_hash.to_string(),
    }
}
