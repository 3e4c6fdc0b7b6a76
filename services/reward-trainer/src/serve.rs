//! The binary's bus module (`dropj-reward serve`): subscribes to the feedback broker's
//! committed labels (`labels`), then reads every label committed so far through its
//! `labels-all` queryable (page after page; the overlap with the subscription is removed by
//! label id), trains a first model when any label is held, and retrains every N new labels on
//! a blocking thread while labels keep arriving. Each model is a new checkpoint directory
//! `<out>/v<NNNN>` (with its curve PNGs), announced as a `reward-model-version` message
//! (published again every few seconds); a preference label the current model disputes is held
//! back and sent to the broker on `recheck`. All decisions are made by the library's
//! [`dropj_reward_trainer::online`]; this module only moves messages.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use dropj_bus::{Bus, BusArgs};
use dropj_model_reward::checkpoint::{ModelKind, RewardModel};
use dropj_model_reward::{CR_INPUT, PrefTrainConfig, SparseTrainConfig};
use dropj_protocol::keys::ServiceAddr;
use dropj_protocol::msg::{FeedbackLabel, LabelBatch, LabelsRequest, RewardModelVersion};
use dropj_protocol::topics::{feedback, reward};
use dropj_reward_trainer::online::{
    Intake, LabelPool, OnlineConfig, Retrained, Thresholds, next_version, recheck_message, retrain,
    save_retrained, version_dir, version_message,
};
use dropj_reward_trainer::train::Kind;

/// How often the current version is published again.
const REPUBLISH: Duration = Duration::from_secs(5);
/// How long to wait between tries to reach the broker's `labels-all` queryable.
const RETRY: Duration = Duration::from_secs(2);

/// What `serve` needs besides the online configuration.
pub struct ServeArgs {
    /// Bus flags.
    pub bus: BusArgs,
    /// Where the versions go.
    pub out: PathBuf,
    /// Instance name of the feedback broker in the group.
    pub broker: String,
    /// Wait for one `labels-all` reply.
    pub query_timeout: Duration,
}

/// One finished retraining.
struct Done {
    retrained: Retrained,
    hash: String,
    dir: PathBuf,
}

/// Runs the online trainer until Ctrl-C.
pub async fn serve(args: ServeArgs, cfg: OnlineConfig) -> anyhow::Result<()> {
    let mut pool = LabelPool::new(cfg.clone())?;
    let bus = Bus::open("reward-trainer", &args.bus)
        .await
        .context("joining the group")?;
    let broker =
        ServiceAddr::new(&args.bus.group, "feedback-broker", &args.broker).context("--broker")?;
    let labels_key = broker.topic(feedback::LABELS.name);
    let all_key = broker.topic(feedback::LABELS_ALL.name);
    let version_pub = bus.publisher(reward::MODEL_VERSION).await?;
    let recheck_pub = bus.publisher(reward::RECHECK).await?;

    // Subscribe first, then read the whole set: a label committed in between arrives twice
    // and the second copy is dropped by its id.
    let sub = bus.subscribe::<FeedbackLabel>(&labels_key).await?;
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<FeedbackLabel>();
    tokio::spawn(async move {
        while let Some(r) = sub.recv().await {
            if tx.send(r.msg).is_err() {
                break;
            }
        }
    });

    let mut current: Option<(RewardModel, RewardModelVersion)> = None;
    let mut after = 0u64;
    let mut warned = false;
    loop {
        let req = LabelsRequest {
            after_label_id: after,
            max_labels: feedback::LABELS_PAGE_MAX,
        };
        match bus
            .query::<LabelsRequest, LabelBatch>(&all_key, &req, args.query_timeout)
            .await
        {
            Ok(batch) => {
                for l in &batch.labels {
                    take(&mut pool, l, None, &recheck_pub).await;
                }
                after = batch.last_label_id.max(after);
                if !batch.more {
                    tracing::info!(
                        labels = pool.len(),
                        refused = pool.refused_total(),
                        "read every committed label from {all_key}"
                    );
                    break;
                }
            }
            Err(e) => {
                if !warned {
                    tracing::warn!("{all_key}: {e:#}; trying again every {RETRY:?}");
                    warned = true;
                }
                tokio::time::sleep(RETRY).await;
            }
        }
    }

    let mut version = next_version(&args.out);
    let mut training: Option<tokio::task::JoinHandle<anyhow::Result<Done>>> = None;
    let mut tick = tokio::time::interval(REPUBLISH);
    loop {
        if training.is_none() && (pool.due() || (current.is_none() && !pool.is_empty())) {
            training = start(
                &mut pool,
                &cfg,
                &args,
                version,
                current.as_ref().map(|c| &c.0),
            );
            version += 1;
        }
        tokio::select! {
            Some(label) = rx.recv() => {
                let judge = match current.as_ref() {
                    Some((RewardModel::Preference(m), v)) => Some((m, v.content_hash.as_str())),
                    _ => None,
                };
                take(&mut pool, &label, judge, &recheck_pub).await;
            }
            done = async { training.as_mut().expect("guarded by the if").await }, if training.is_some() => {
                training = None;
                match done {
                    Ok(Ok(d)) => {
                        let dir = d.dir.display().to_string();
                        let msg = version_message(
                            &d.retrained.manifest,
                            &d.hash,
                            &dir,
                            pool.wm_hash().unwrap_or_default(),
                            pool.refused_total(),
                        );
                        tracing::info!(
                            checkpoint = %dir,
                            hash = %d.hash,
                            labels = msg.label_count,
                            heldout_argmax = msg.heldout_argmax_accuracy,
                            "new reward model"
                        );
                        version_pub.put(&msg).await?;
                        current = Some((d.retrained.model, msg));
                    }
                    Ok(Err(e)) => tracing::error!("retraining failed: {e:#}"),
                    Err(e) => tracing::error!("retraining thread failed: {e}"),
                }
            }
            _ = tick.tick() => {
                if let Some((_, msg)) = current.as_mut() {
                    msg.labels_refused = pool.refused_total();
                    version_pub.put(msg).await?;
                }
            }
            _ = tokio::signal::ctrl_c() => break,
        }
    }
    bus.close().await?;
    Ok(())
}

/// Offers one label to the pool; logs refusals and sends re-check requests.
async fn take(
    pool: &mut LabelPool,
    label: &FeedbackLabel,
    judge: Option<(&dropj_model_reward::PrefEnsemble, &str)>,
    recheck: &dropj_bus::Publisher<dropj_protocol::msg::LabelRecheck>,
) {
    match pool.offer(label, judge.map(|j| j.0)) {
        Intake::Refused(r) => {
            tracing::warn!(
                reason = r.reason(),
                total = pool.refused_total(),
                "refused {r}"
            );
        }
        Intake::Disputed(c) => {
            let (Some(th), Some((_, hash))) = (pool.config().recheck, judge) else {
                return;
            };
            tracing::info!(
                label = label.label_id,
                query = %label.query_id,
                mu = label.mu,
                mu_hat_mean = c.mu_hat_mean,
                mu_hat_std = c.mu_hat_std,
                "answer disputed: sent back for a re-check"
            );
            if let Err(e) = recheck.put(&recheck_message(label, &c, &th, hash)).await {
                tracing::error!("cannot send the re-check of query {}: {e}", label.query_id);
            }
        }
        Intake::New | Intake::Replaced { .. } | Intake::Duplicate | Intake::Stale => {}
    }
}

/// Starts one retraining on a snapshot of the pool.
fn start(
    pool: &mut LabelPool,
    cfg: &OnlineConfig,
    args: &ServeArgs,
    version: u32,
    previous: Option<&RewardModel>,
) -> Option<tokio::task::JoinHandle<anyhow::Result<Done>>> {
    let snap = pool.snapshot()?;
    let cfg = cfg.clone();
    let previous = previous.cloned();
    let dir = version_dir(&args.out, version);
    tracing::info!(labels = snap.labels, checkpoint = %dir.display(), "retraining");
    Some(tokio::task::spawn_blocking(move || {
        let retrained = retrain(&snap, &cfg, previous.as_ref())?;
        let hash = save_retrained(&dir, &retrained)
            .with_context(|| format!("saving {}", dir.display()))?;
        Ok(Done {
            retrained,
            hash,
            dir,
        })
    }))
}

#[derive(clap::Args, Debug)]
pub struct ServeCli {
    #[command(flatten)]
    pub bus: BusArgs,
    /// Directory of the versions (v0001, v0002, …; a restarted trainer continues the numbering).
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
    /// Content hash of the world model the labels' rows must come from (default: the first
    /// label's).
    #[arg(long)]
    pub wm_hash: Option<String>,
    /// Instance name of the feedback broker in the group.
    #[arg(long, default_value = "feedback-broker")]
    pub broker: String,
    /// Retrain after this many new labels.
    #[arg(long, default_value_t = 50)]
    pub retrain_every: usize,
    /// Start each retraining from the current weights (a fresh optimiser) instead of a fresh
    /// seeded initialisation (the default: each version is a function of its labels alone).
    #[arg(long)]
    pub warm: bool,
    /// Epochs per retraining (default: the paper's, 60 preference / 200 sparse).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Share of the preference queries held out for the accuracy figures (by a hash of the
    /// query id: the same queries in every version).
    #[arg(long, default_value_t = 0.2)]
    pub heldout: f64,
    /// Share of the sparse labels trained on (0.8 DROS, 0.99 ReQueST).
    #[arg(long, default_value_t = 0.8)]
    pub train_fraction: f64,
    /// Seed of initialisation and shuffles.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The answer-error rule's τ_mean (with --tau-std; the paper: 0.01–0.1).
    #[arg(long, requires = "tau_std")]
    pub tau_mean: Option<f64>,
    /// The answer-error rule's τ_std (with --tau-mean).
    #[arg(long, requires = "tau_mean")]
    pub tau_std: Option<f64>,
    /// Seconds to wait for one reply of the broker's labels-all queryable.
    #[arg(long, default_value_t = 10.0)]
    pub query_timeout: f64,
}

impl ServeCli {
    /// What `--check-args` reports.
    pub fn problems(&self) -> Vec<String> {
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

    /// The online trainer's settings these flags ask for.
    pub fn config(&self) -> OnlineConfig {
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
