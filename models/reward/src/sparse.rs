//! The sparse-label classifier of DROS and ReQueST exactly as the paper's code builds it:
//! 4 members, each `5 × [Linear → ReLU]` of width 256 then `Linear(256, 3)` over the classes
//! {−1, 0, +10}; trained jointly with cross-entropy on the **ensemble-averaged logits** (the
//! original's choice, which keeps the members alike); Adam lr 1e-3, batch 32, 200 epochs, a
//! validation pass every 5 epochs and the best-validation weights kept. Unlike the original,
//! which saved the best weights to a file but kept the last ones in memory, [`SparseClassifier::train`]
//! leaves the best ones in the model it trained.
//!
//! Inference: the class reward of argmax(mean logits); the differentiable soft reward
//! Σ_c softmax_m(c)·r_c averaged over members; the disagreement, the mean over members of
//! KL(p_m ‖ p̄).

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::labels::CLASS_REWARDS;
use crate::mlp::{Hidden, Members, MlpSpec, Output};
use crate::pref::pytorch_adam;
use crate::{RewardError, SparseLabels, check_rows};

/// Ensemble size.
pub const MEMBERS: usize = 4;
/// Hidden width.
pub const WIDTH: usize = 256;
/// Hidden layers.
pub const HIDDEN_LAYERS: usize = 5;
/// Classes.
pub const CLASSES: usize = 3;

/// Training hyper-parameters (defaults: the paper's DROS run).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SparseTrainConfig {
    /// Epochs.
    pub epochs: usize,
    /// Rows per minibatch.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f32,
    /// Share of the labels trained on; the rest validate (0.8 DROS, 0.99 ReQueST).
    pub train_fraction: f64,
    /// Validate every this many epochs.
    pub validate_every: usize,
    /// Seed of the split and the shuffles.
    pub seed: u64,
}

impl Default for SparseTrainConfig {
    fn default() -> Self {
        SparseTrainConfig {
            epochs: 200,
            batch: 32,
            lr: 1e-3,
            train_fraction: 0.8,
            validate_every: 5,
            seed: 0,
        }
    }
}

/// What one training run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SparseTrainReport {
    /// Optimiser steps taken.
    pub steps: usize,
    /// (epoch, validation loss, validation accuracy) of each validation pass.
    pub validation: Vec<(usize, f64, f64)>,
    /// The epoch whose weights were kept.
    pub best_epoch: usize,
    /// Rows trained on and validated on.
    pub split: (usize, usize),
    /// Mean training loss of each epoch.
    pub epoch_loss: Vec<f64>,
}

/// The classifier ensemble.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseClassifier {
    net: Members,
}

/// The member network for `input`-wide rows.
pub fn member_spec(input: usize) -> MlpSpec {
    let mut widths = vec![input];
    widths.extend([WIDTH; HIDDEN_LAYERS]);
    widths.push(CLASSES);
    MlpSpec {
        widths,
        hidden: Hidden::Relu,
        output: Output::Linear,
    }
}

fn log_softmax(l: &[f32]) -> [f64; CLASSES] {
    let max = l
        .iter()
        .fold(f64::NEG_INFINITY, |a, &b| a.max(f64::from(b)));
    let lse = max
        + l.iter()
            .map(|&v| (f64::from(v) - max).exp())
            .sum::<f64>()
            .ln();
    let mut out = [0f64; CLASSES];
    for (o, &v) in out.iter_mut().zip(l) {
        *o = f64::from(v) - lse;
    }
    out
}

impl SparseClassifier {
    /// A freshly initialised classifier (PyTorch's `nn.Linear` initialisation, seeded).
    pub fn new(input: usize, seed: u64) -> SparseClassifier {
        SparseClassifier {
            net: Members::new(member_spec(input), MEMBERS, seed),
        }
    }

    /// From stored parameters (member after member).
    pub fn from_params(
        input: usize,
        members: usize,
        params: Vec<f32>,
    ) -> Result<SparseClassifier, RewardError> {
        Ok(SparseClassifier {
            net: Members::from_params(member_spec(input), members, params)?,
        })
    }

    /// The member network.
    pub fn spec(&self) -> &MlpSpec {
        &self.net.spec
    }

    /// Row width.
    pub fn input(&self) -> usize {
        self.net.spec.input()
    }

    /// Number of members.
    pub fn members(&self) -> usize {
        self.net.members
    }

    /// All parameters, member after member.
    pub fn params(&self) -> &[f32] {
        &self.net.params
    }

    fn member(&self, m: usize) -> &[f32] {
        let n = self.net.spec.param_count();
        &self.net.params[m * n..(m + 1) * n]
    }

    /// Each member's logits, `[members][B·3]`.
    pub fn member_logits(&self, rows: &[f32]) -> Result<Vec<Vec<f32>>, RewardError> {
        let n = check_rows("rows", rows, self.input())?;
        Ok(self.member_logits_unchecked(rows, n))
    }

    fn member_logits_unchecked(&self, rows: &[f32], n: usize) -> Vec<Vec<f32>> {
        (0..self.net.members)
            .into_par_iter()
            .map(|m| self.net.spec.forward(self.member(m), rows, n, false).0)
            .collect()
    }

    /// The ensemble-mean logits, `[B·3]`.
    pub fn logits(&self, rows: &[f32]) -> Result<Vec<f32>, RewardError> {
        let per = self.member_logits(rows)?;
        Ok(mean(&per))
    }

    /// The reward of each row's argmax class (−1, 0 or +10).
    pub fn class_reward(&self, rows: &[f32]) -> Result<Vec<f32>, RewardError> {
        Ok(self
            .logits(rows)?
            .chunks_exact(CLASSES)
            .map(|l| CLASS_REWARDS[argmax(l)])
            .collect())
    }

    /// The differentiable reward: Σ_c softmax_m(c)·r_c, averaged over members.
    pub fn soft_reward(&self, rows: &[f32]) -> Result<Vec<f32>, RewardError> {
        let per = self.member_logits(rows)?;
        let n = per[0].len() / CLASSES;
        let mut out = vec![0f32; n];
        for l in &per {
            for (o, row) in out.iter_mut().zip(l.chunks_exact(CLASSES)) {
                let lp = log_softmax(row);
                let r: f64 = lp
                    .iter()
                    .zip(CLASS_REWARDS)
                    .map(|(lp, r)| lp.exp() * f64::from(r))
                    .sum();
                *o += (r / self.net.members as f64) as f32;
            }
        }
        Ok(out)
    }

    /// The soft reward of each row and its gradient with respect to the row (`[B, D]`), for
    /// ReQueST's trajectory optimisation: ∂soft/∂logit_{m,c} = p_{m,c}·(r_c − soft_m) / M.
    pub fn soft_reward_with_input_grad(
        &self,
        rows: &[f32],
    ) -> Result<(Vec<f32>, Vec<f32>), RewardError> {
        let n = check_rows("rows", rows, self.input())?;
        let m_count = self.net.members as f64;
        let parts: Vec<(Vec<f64>, Vec<f32>)> = (0..self.net.members)
            .into_par_iter()
            .map(|m| {
                let p = self.member(m);
                let (out, tape) = self.net.spec.forward(p, rows, n, true);
                let mut soft = Vec::with_capacity(n);
                let mut d = vec![0f32; out.len()];
                for (row, drow) in out.chunks_exact(CLASSES).zip(d.chunks_exact_mut(CLASSES)) {
                    let probs = log_softmax(row).map(f64::exp);
                    let s: f64 = probs
                        .iter()
                        .zip(CLASS_REWARDS)
                        .map(|(p, r)| p * f64::from(r))
                        .sum();
                    for c in 0..CLASSES {
                        drow[c] = (probs[c] * (f64::from(CLASS_REWARDS[c]) - s) / m_count) as f32;
                    }
                    soft.push(s / m_count);
                }
                let mut scratch = vec![0f32; p.len()];
                let dx = self
                    .net
                    .spec
                    .backward(p, rows, &tape, &out, &d, &mut scratch, true)
                    .unwrap_or_default();
                (soft, dx)
            })
            .collect();
        let mut soft = vec![0f32; n];
        let mut grad = vec![0f32; rows.len()];
        for (s, dx) in &parts {
            for (o, v) in soft.iter_mut().zip(s) {
                *o += *v as f32;
            }
            for (g, v) in grad.iter_mut().zip(dx) {
                *g += v;
            }
        }
        Ok((soft, grad))
    }

    /// The disagreement of each row: mean over members of KL(p_m ‖ p̄), p̄ the mean softmax.
    pub fn disagreement(&self, rows: &[f32]) -> Result<Vec<f32>, RewardError> {
        let per = self.member_logits(rows)?;
        let n = per[0].len() / CLASSES;
        let probs: Vec<Vec<[f64; CLASSES]>> = per
            .iter()
            .map(|l| {
                l.chunks_exact(CLASSES)
                    .map(|row| log_softmax(row).map(f64::exp))
                    .collect()
            })
            .collect();
        Ok((0..n)
            .map(|i| {
                let mut bar = [0f64; CLASSES];
                for p in &probs {
                    for c in 0..CLASSES {
                        bar[c] += p[i][c] / self.net.members as f64;
                    }
                }
                let kl: f64 = probs
                    .iter()
                    .map(|p| {
                        (0..CLASSES)
                            .filter(|&c| p[i][c] > 0.0)
                            .map(|c| p[i][c] * (p[i][c] / bar[c]).ln())
                            .sum::<f64>()
                    })
                    .sum();
                (kl / self.net.members as f64) as f32
            })
            .collect())
    }

    /// Mean cross-entropy of the ensemble-averaged logits and the accuracy of their argmax.
    pub fn loss(&self, labels: &SparseLabels) -> Result<(f64, f64), RewardError> {
        self.check_labels(labels)?;
        let per = self.member_logits_unchecked(labels.rows(), labels.len());
        let l = mean(&per);
        let (mut loss, mut ok) = (0.0, 0usize);
        for (row, &y) in l.chunks_exact(CLASSES).zip(labels.classes()) {
            loss -= log_softmax(row)[y];
            ok += usize::from(argmax(row) == y);
        }
        let n = labels.len() as f64;
        Ok((loss / n, ok as f64 / n))
    }

    /// Loss and gradient of the rows `idx` (one minibatch).
    pub fn loss_and_grad(&self, labels: &SparseLabels, idx: &[usize]) -> (f64, Vec<f32>) {
        let sub = labels.subset(idx);
        let n = sub.len();
        let fw: Vec<(Vec<f32>, crate::mlp::Tape)> = (0..self.net.members)
            .into_par_iter()
            .map(|m| self.net.spec.forward(self.member(m), sub.rows(), n, true))
            .collect();
        let outs: Vec<Vec<f32>> = fw.iter().map(|(o, _)| o.clone()).collect();
        let l = mean(&outs);
        let mut loss = 0.0;
        let mut d = vec![0f32; l.len()];
        let scale = 1.0 / (n as f64 * self.net.members as f64);
        for ((row, &y), drow) in l
            .chunks_exact(CLASSES)
            .zip(sub.classes())
            .zip(d.chunks_exact_mut(CLASSES))
        {
            let lp = log_softmax(row);
            loss -= lp[y];
            for c in 0..CLASSES {
                let t = if c == y { 1.0 } else { 0.0 };
                drow[c] = ((lp[c].exp() - t) * scale) as f32;
            }
        }
        let count = self.net.spec.param_count();
        let grads: Vec<Vec<f32>> = fw
            .par_iter()
            .enumerate()
            .map(|(m, (out, tape))| {
                let mut g = vec![0f32; count];
                self.net
                    .spec
                    .backward(self.member(m), sub.rows(), tape, out, &d, &mut g, false);
                g
            })
            .collect();
        (loss / n as f64, grads.concat())
    }

    fn check_labels(&self, labels: &SparseLabels) -> Result<(), RewardError> {
        if labels.is_empty() {
            return Err(RewardError::Empty);
        }
        if labels.dim() != self.input() {
            return Err(RewardError::RowSize {
                what: "label set".into(),
                expected: self.input(),
                got: labels.dim(),
            });
        }
        Ok(())
    }

    /// Trains as the paper does (see the module docs); keeps the weights of the best
    /// validation loss (the last ones when nothing is held out).
    pub fn train(
        &mut self,
        labels: &SparseLabels,
        cfg: &SparseTrainConfig,
    ) -> Result<SparseTrainReport, RewardError> {
        let mut state = SparseTrainState::new(self);
        self.train_from(labels, cfg, &mut state, |_, _| {})?;
        Ok(self.finish(cfg, &state))
    }

    /// Trains from `state` (fresh from [`SparseTrainState::new`], or restored from a
    /// checkpoint) up to `cfg.epochs`, calling `after_epoch` after each epoch with the model
    /// (its current weights) and the state (where a caller checkpoints). The split comes from
    /// stream 0 of the seeded generator and epoch e's shuffle from stream e, so a run resumed
    /// after any epoch takes the same steps as one that was never interrupted. Call
    /// [`SparseClassifier::finish`] afterwards to keep the best weights.
    pub fn train_from(
        &mut self,
        labels: &SparseLabels,
        cfg: &SparseTrainConfig,
        state: &mut SparseTrainState,
        mut after_epoch: impl FnMut(&SparseClassifier, &SparseTrainState),
    ) -> Result<(), RewardError> {
        self.check_labels(labels)?;
        if cfg.batch == 0 || cfg.validate_every == 0 || cfg.lr.is_nan() || cfg.lr <= 0.0 {
            return Err(RewardError::Config(format!(
                "batch {}, validate_every {} and learning rate {} must be positive",
                cfg.batch, cfg.validate_every, cfg.lr
            )));
        }
        if !(cfg.train_fraction > 0.0 && cfg.train_fraction <= 1.0) {
            return Err(RewardError::Config(format!(
                "train_fraction {} is not in (0, 1]",
                cfg.train_fraction
            )));
        }
        if state.adam.m.len() != self.net.params.len() {
            return Err(RewardError::Config(format!(
                "the optimiser state holds {} parameters, the model {}",
                state.adam.m.len(),
                self.net.params.len()
            )));
        }
        let (train, val) = split(labels, cfg);
        state.split = (train.len(), val.len());
        for epoch in state.epochs_done + 1..=cfg.epochs {
            let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
            rng.set_stream(epoch as u64);
            let mut order: Vec<usize> = (0..train.len()).collect();
            order.shuffle(&mut rng);
            let (mut sum, mut batches) = (0.0, 0usize);
            for idx in order.chunks(cfg.batch) {
                let (loss, grad) = self.loss_and_grad(&train, idx);
                state.adam.step(&mut self.net.params, &grad, cfg.lr);
                state.steps += 1;
                sum += loss;
                batches += 1;
            }
            state.epoch_loss.push(sum / batches.max(1) as f64);
            if epoch % cfg.validate_every == 0 && !val.is_empty() {
                let (loss, acc) = self.loss(&val)?;
                state.validation.push((epoch, loss, acc));
                if state.best.as_ref().is_none_or(|b| loss < b.loss) {
                    state.best = Some(SparseBest {
                        epoch,
                        loss,
                        params: self.net.params.clone(),
                    });
                }
            }
            state.epochs_done = epoch;
            after_epoch(self, state);
        }
        Ok(())
    }

    /// Ends a run: keeps the best validation weights of `state` (the current ones when
    /// nothing was validated) and reports.
    pub fn finish(
        &mut self,
        cfg: &SparseTrainConfig,
        state: &SparseTrainState,
    ) -> SparseTrainReport {
        let best_epoch = match &state.best {
            Some(b) => {
                self.net.params.clone_from(&b.params);
                b.epoch
            }
            None => state.epochs_done.min(cfg.epochs),
        };
        SparseTrainReport {
            steps: state.steps,
            validation: state.validation.clone(),
            best_epoch,
            split: state.split,
            epoch_loss: state.epoch_loss.clone(),
        }
    }
}

/// The seeded train/validation split of a run (stream 0 of the seeded generator).
fn split(labels: &SparseLabels, cfg: &SparseTrainConfig) -> (SparseLabels, SparseLabels) {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut all: Vec<usize> = (0..labels.len()).collect();
    all.shuffle(&mut rng);
    let n_train =
        ((labels.len() as f64 * cfg.train_fraction).round() as usize).clamp(1, labels.len());
    (
        labels.subset(&all[..n_train]),
        labels.subset(&all[n_train..]),
    )
}

/// The best validation so far: its epoch, loss and weights.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseBest {
    /// The epoch.
    pub epoch: usize,
    /// Its validation loss.
    pub loss: f64,
    /// The weights after it.
    pub params: Vec<f32>,
}

/// Where a sparse training run stands (what a checkpoint keeps so that `--resume` continues).
#[derive(Debug, Clone, PartialEq)]
pub struct SparseTrainState {
    /// Adam's moments and step count.
    pub adam: dropj_kernels::adam::Adam,
    /// Epochs finished.
    pub epochs_done: usize,
    /// Optimiser steps taken.
    pub steps: usize,
    /// Mean training loss of each finished epoch.
    pub epoch_loss: Vec<f64>,
    /// (epoch, loss, accuracy) of each validation pass.
    pub validation: Vec<(usize, f64, f64)>,
    /// The best validation so far.
    pub best: Option<SparseBest>,
    /// Rows trained on and validated on.
    pub split: (usize, usize),
}

impl SparseTrainState {
    /// The state before the first epoch for `model`.
    pub fn new(model: &SparseClassifier) -> SparseTrainState {
        SparseTrainState {
            adam: pytorch_adam(model.params().len()),
            epochs_done: 0,
            steps: 0,
            epoch_loss: Vec::new(),
            validation: Vec::new(),
            best: None,
            split: (0, 0),
        }
    }
}

fn argmax(l: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in l.iter().enumerate() {
        if v > l[best] {
            best = i;
        }
    }
    best
}

fn mean(per: &[Vec<f32>]) -> Vec<f32> {
    let m = per.len() as f32;
    let mut out = vec![0f32; per.first().map_or(0, Vec::len)];
    for r in per {
        for (o, v) in out.iter_mut().zip(r) {
            *o += v / m;
        }
    }
    out
}
