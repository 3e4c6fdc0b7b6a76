//! The preference ensemble exactly as the paper's code builds and trains it (adapted there from
//! BPref/PEBBLE): 3 members, each `Linear(D,256) → LeakyReLU(0.01) → 2 × [Linear(256,256) →
//! LeakyReLU] → Linear(256,1) → tanh`, so each step's reward r̂ lies in (−1, 1); a segment's
//! return is R = Σ over its k steps; the loss of a pair is `BCEWithLogits(R₁ − R₂, μ)` averaged
//! over the minibatch and summed over members; Adam (PyTorch's defaults, lr 3e-4) over all
//! members' parameters, batch 128, each member with its own permutation of the labels every
//! epoch and one optimiser step per minibatch. Inference is the mean of the members' tanh
//! outputs.

use dropj_kernels::adam::Adam;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::mlp::{Hidden, Members, MlpSpec, Output};
use crate::{PrefLabels, RewardError, bce_with_logits, check_rows, sigmoid};

/// Ensemble size.
pub const MEMBERS: usize = 3;
/// Hidden width.
pub const WIDTH: usize = 256;
/// Segment length of the paper's queries.
pub const SEGMENT: usize = 20;
/// The DROPe rule: a prediction counts as "equal" when |p₀ − p₁| ≤ this.
pub const EQUAL_MARGIN: f64 = 0.3;

/// Training hyper-parameters (the defaults are the paper's Car Racing run).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PrefTrainConfig {
    /// Epochs (60 for Car Racing, 40 for Obstacle Car Racing).
    pub epochs: usize,
    /// Pairs per minibatch.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f32,
    /// Seed of the per-member permutations.
    pub seed: u64,
    /// Train on standardised rows ([`Standardizer`], beyond the paper); the trainer folds the
    /// transform into the saved weights. Absent from a manifest when off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub standardize: bool,
    /// Ensemble size (the paper: [`MEMBERS`]; another size is beyond the paper). Absent from a
    /// manifest when it is the paper's.
    #[serde(default = "paper_members", skip_serializing_if = "is_paper_members")]
    pub members: usize,
}

fn paper_members() -> usize {
    MEMBERS
}

fn is_paper_members(m: &usize) -> bool {
    *m == MEMBERS
}

impl Default for PrefTrainConfig {
    fn default() -> Self {
        PrefTrainConfig {
            epochs: 60,
            batch: 128,
            lr: 3e-4,
            seed: 0,
            standardize: false,
            members: MEMBERS,
        }
    }
}

/// Held-out accuracy as the paper computes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PrefAccuracy {
    /// Pairs evaluated.
    pub pairs: usize,
    /// DROP: over the pairs with μ ≠ 0.5, the share where argmax(R₁, R₂) is the side μ
    /// prefers (NaN when there is none).
    pub argmax: f64,
    /// DROPe: over all pairs, the share whose predicted class (first, second, or "equal" when
    /// |p₀ − p₁| ≤ 0.3, p₀ = σ(R₁ − R₂)) is the label's (μ > 0.5, μ < 0.5, μ = 0.5).
    pub with_equal: f64,
}

/// What one training run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PrefTrainReport {
    /// Optimiser steps taken.
    pub steps: usize,
    /// Mean training loss (summed over members) of each epoch.
    pub epoch_loss: Vec<f64>,
}

/// Where a training run stands: the optimiser state and the epochs done, what a checkpoint
/// keeps so that `--resume` continues the run.
#[derive(Debug, Clone, PartialEq)]
pub struct PrefTrainState {
    /// Adam's moments and step count over all members' parameters.
    pub adam: Adam,
    /// Epochs finished.
    pub epochs_done: usize,
    /// Optimiser steps taken.
    pub steps: usize,
    /// Mean training loss of each finished epoch.
    pub epoch_loss: Vec<f64>,
}

impl PrefTrainState {
    /// The state before the first epoch for `model`.
    pub fn new(model: &PrefEnsemble) -> PrefTrainState {
        PrefTrainState {
            adam: pytorch_adam(model.params().len()),
            epochs_done: 0,
            steps: 0,
            epoch_loss: Vec::new(),
        }
    }
}

/// The ensemble: one flat parameter vector per member, in PyTorch's layout.
#[derive(Debug, Clone, PartialEq)]
pub struct PrefEnsemble {
    net: Members,
}

/// Input standardisation, beyond the paper (the reference's list of improvements: "normalise
/// inputs (c can reach |9|)"): each value of a row is shifted by its mean and divided by its
/// standard deviation over the training rows (at least [`Standardizer::MIN_STD`], so a value
/// that barely varies in the labels is not blown up where it varies more). The ensemble trains
/// on standardised rows; [`PrefEnsemble::folded`] then moves the transform into the first
/// layer's weights and biases, so the saved model takes raw rows like any other and every
/// consumer (MPC, the sheet, serve) is unchanged.
///
/// A value that never varies over the training rows (the brake of a D whose player never
/// brakes) is *ignored*: its standard deviation is infinite, so it standardises to 0 whatever it
/// is and its folded weights are 0. Its standardised value is 0 on every training row, so its
/// first-layer weights get no gradient and keep their random initialisation; kept, they would
/// score a value the labels never showed (the planner's braking candidates) by that draw of the
/// seed alone. Ignored, the model gives the training rows the same rewards and scores such a
/// value as the labels' one.
#[derive(Debug, Clone, PartialEq)]
pub struct Standardizer {
    /// Per value of a row.
    pub mean: Vec<f32>,
    /// Per value of a row, ≥ `MIN_STD`; infinite for a value the rows never vary (ignored).
    pub std: Vec<f32>,
}

impl Standardizer {
    /// The smallest standard deviation divided by.
    pub const MIN_STD: f32 = 0.05;

    /// Mean and standard deviation of every value over both sides' rows of `labels` (f64 sums);
    /// a value equal on every row gets an infinite one (ignored).
    pub fn of(labels: &PrefLabels) -> Standardizer {
        let d = labels.dim();
        let mut sum = vec![0f64; d];
        let mut sq = vec![0f64; d];
        let mut lo = vec![f32::INFINITY; d];
        let mut hi = vec![f32::NEG_INFINITY; d];
        let mut n = 0usize;
        for side in labels.rows() {
            for r in side.chunks_exact(d.max(1)) {
                for (i, &x) in r.iter().enumerate() {
                    sum[i] += f64::from(x);
                    sq[i] += f64::from(x) * f64::from(x);
                    lo[i] = lo[i].min(x);
                    hi[i] = hi[i].max(x);
                }
                n += 1;
            }
        }
        let n = n.max(1) as f64;
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        let std = sq
            .iter()
            .zip(&mean)
            .zip(lo.iter().zip(&hi))
            .map(|((q, m), (l, h))| {
                if l == h {
                    f32::INFINITY
                } else {
                    ((q / n - m * m).max(0.0).sqrt() as f32).max(Self::MIN_STD)
                }
            })
            .collect();
        Standardizer {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std,
        }
    }

    /// The values that are ignored (equal on every training row), by index in a row.
    pub fn ignored(&self) -> Vec<usize> {
        (0..self.std.len())
            .filter(|&i| self.std[i].is_infinite())
            .collect()
    }

    /// Standardises every row of `labels` in place.
    pub fn apply(&self, labels: &mut PrefLabels) {
        labels.map_rows(|r| {
            for ((x, m), s) in r.iter_mut().zip(&self.mean).zip(&self.std) {
                *x = (*x - m) / s;
            }
        });
    }
}

/// The member network for `input`-wide rows.
pub fn member_spec(input: usize) -> MlpSpec {
    MlpSpec {
        widths: vec![input, WIDTH, WIDTH, WIDTH, 1],
        hidden: Hidden::LeakyRelu(0.01),
        output: Output::Tanh,
    }
}

impl PrefEnsemble {
    /// A freshly initialised ensemble (PyTorch's `nn.Linear` initialisation, seeded).
    pub fn new(input: usize, seed: u64) -> PrefEnsemble {
        PrefEnsemble::with_members(input, MEMBERS, seed)
    }

    /// A freshly initialised ensemble of `members` members (beyond the paper's 3; 0 is taken
    /// as 1), seeded; the first 3 are those of [`PrefEnsemble::new`] with the same seed.
    pub fn with_members(input: usize, members: usize, seed: u64) -> PrefEnsemble {
        PrefEnsemble {
            net: Members::new(member_spec(input), members.max(1), seed),
        }
    }

    /// From stored parameters (member after member); refuses a length that is not
    /// `members × param_count`.
    pub fn from_params(
        input: usize,
        members: usize,
        params: Vec<f32>,
    ) -> Result<PrefEnsemble, RewardError> {
        Ok(PrefEnsemble {
            net: Members::from_params(member_spec(input), members, params)?,
        })
    }

    /// This ensemble, trained on rows standardised by `st`, as one that takes raw rows: the
    /// first layer's weight W and bias b become W / s (per input column) and
    /// b − (W / s)·m, in f64. Refuses a standardiser of another width.
    pub fn folded(&self, st: &Standardizer) -> Result<PrefEnsemble, RewardError> {
        let d = self.input();
        if st.mean.len() != d || st.std.len() != d {
            return Err(RewardError::Config(format!(
                "a standardiser of {} values for rows of {d}",
                st.mean.len()
            )));
        }
        let out = self.net.spec.widths[1];
        let per = self.net.params.len() / self.net.members.max(1);
        let mut params = self.net.params.clone();
        for m in 0..self.net.members {
            let p = &mut params[m * per..(m + 1) * per];
            let (w, rest) = p.split_at_mut(out * d);
            let b = &mut rest[..out];
            for (j, row) in w.chunks_exact_mut(d).enumerate() {
                let mut shift = 0f64;
                for ((wi, mi), si) in row.iter_mut().zip(&st.mean).zip(&st.std) {
                    let v = f64::from(*wi) / f64::from(*si);
                    shift += v * f64::from(*mi);
                    *wi = v as f32;
                }
                b[j] = (f64::from(b[j]) - shift) as f32;
            }
        }
        PrefEnsemble::from_params(d, self.net.members, params)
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

    /// Member `m`'s parameters.
    pub fn member(&self, m: usize) -> &[f32] {
        self.net.member(m)
    }

    /// Each member's per-row reward r̂ ∈ (−1, 1) for `rows` (`[B, D]`): `[members][B]`.
    pub fn member_rewards(&self, rows: &[f32]) -> Result<Vec<Vec<f32>>, RewardError> {
        let n = check_rows("rows", rows, self.input())?;
        // Members × row blocks as tasks, so 3 members keep 2 cores equally busy (by members
        // alone one core ran two of them); rows do not interact, so the blocks are exact.
        let d = self.input();
        let blocks = rayon::current_num_threads().clamp(1, n.max(1));
        let per = n.div_ceil(blocks).max(1);
        let tasks: Vec<(usize, usize)> = (0..self.net.members)
            .flat_map(|m| (0..n.div_ceil(per)).map(move |b| (m, b)))
            .collect();
        let outs: Vec<Vec<f32>> = tasks
            .par_iter()
            .map(|&(m, b)| {
                let lo = b * per;
                let hi = (lo + per).min(n);
                let x = &rows[lo * d..hi * d];
                self.net.spec.forward(self.member(m), x, hi - lo, false).0
            })
            .collect();
        let mut per_member = vec![Vec::with_capacity(n); self.net.members];
        for ((m, _), out) in tasks.iter().zip(outs) {
            per_member[*m].extend(out);
        }
        Ok(per_member)
    }

    /// The ensemble's per-row reward: the mean of the members' tanh outputs.
    pub fn reward(&self, rows: &[f32]) -> Result<Vec<f32>, RewardError> {
        let per = self.member_rewards(rows)?;
        Ok(mean_rows(&per))
    }

    /// The ensemble's per-row reward and its gradient with respect to each row (`[B, D]`:
    /// row b holds ∂r̂(x_b)/∂x_b; rows do not interact).
    pub fn reward_with_input_grad(
        &self,
        rows: &[f32],
    ) -> Result<(Vec<f32>, Vec<f32>), RewardError> {
        let n = check_rows("rows", rows, self.input())?;
        let scale = 1.0 / self.net.members as f32;
        let parts: Vec<(Vec<f32>, Vec<f32>)> = (0..self.net.members)
            .into_par_iter()
            .map(|m| {
                let p = self.member(m);
                let (out, tape) = self.net.spec.forward(p, rows, n, true);
                let mut scratch = vec![0f32; p.len()];
                let d_out = vec![scale; n];
                let dx = self
                    .net
                    .spec
                    .backward(p, rows, &tape, &out, &d_out, &mut scratch, true)
                    .unwrap_or_default();
                (out, dx)
            })
            .collect();
        let per: Vec<Vec<f32>> = parts.iter().map(|(o, _)| o.clone()).collect();
        let mut grad = vec![0f32; rows.len()];
        for (_, dx) in &parts {
            for (g, v) in grad.iter_mut().zip(dx) {
                *g += v;
            }
        }
        Ok((mean_rows(&per), grad))
    }

    /// Segment returns of every pair under member `m` (or the ensemble mean for `None`):
    /// `(R₁, R₂)` per pair.
    pub fn returns(&self, labels: &PrefLabels, m: Option<usize>) -> Vec<(f64, f64)> {
        let (rows, n) = pair_rows(labels, &(0..labels.len()).collect::<Vec<_>>());
        let r: Vec<f32> = match m {
            Some(m) => self.net.spec.forward(self.member(m), &rows, n, false).0,
            None => {
                let per: Vec<Vec<f32>> = (0..self.net.members)
                    .into_par_iter()
                    .map(|m| self.net.spec.forward(self.member(m), &rows, n, false).0)
                    .collect();
                mean_rows(&per)
            }
        };
        segment_returns(&r, labels.k())
    }

    /// The training loss on `labels`: per member the mean over pairs of
    /// `BCEWithLogits(R₁ − R₂, μ)`, summed over members.
    pub fn loss(&self, labels: &PrefLabels) -> Result<f64, RewardError> {
        self.check_labels(labels)?;
        let mut total = 0.0;
        for m in 0..self.net.members {
            let ret = self.returns(labels, Some(m));
            total += ret
                .iter()
                .zip(labels.mus())
                .map(|(&(r1, r2), &mu)| bce_with_logits(r1 - r2, f64::from(mu)))
                .sum::<f64>()
                / labels.len() as f64;
        }
        Ok(total)
    }

    /// Loss and gradient (flat, like [`PrefEnsemble::params`]) of one step in which member m
    /// sees the pairs `batches[m]`; the loss is the sum over members of each one's batch mean.
    pub fn loss_and_grad(&self, labels: &PrefLabels, batches: &[Vec<usize>]) -> (f64, Vec<f32>) {
        let count = self.net.spec.param_count();
        let threads = rayon::current_num_threads().max(1);
        // (member, chunk of that member's batch): one task each, so two cores stay busy.
        let mut tasks = Vec::new();
        for (m, idx) in batches.iter().enumerate() {
            let chunk = idx.len().div_ceil(threads).max(1);
            for c in idx.chunks(chunk) {
                tasks.push((m, c.to_vec(), idx.len()));
            }
        }
        let parts: Vec<(usize, f64, Vec<f32>)> = tasks
            .into_par_iter()
            .map(|(m, idx, batch)| {
                let (loss, grad) = self.member_loss_grad(m, labels, &idx, batch);
                (m, loss, grad)
            })
            .collect();
        let mut grad = vec![0f32; self.net.params.len()];
        let mut loss = 0.0;
        for (m, l, g) in parts {
            loss += l;
            for (a, b) in grad[m * count..(m + 1) * count].iter_mut().zip(&g) {
                *a += b;
            }
        }
        (loss, grad)
    }

    /// Member `m`'s loss and parameter gradient over the pairs `idx`, part of a minibatch of
    /// `batch` pairs (the mean divides by `batch`).
    fn member_loss_grad(
        &self,
        m: usize,
        labels: &PrefLabels,
        idx: &[usize],
        batch: usize,
    ) -> (f64, Vec<f32>) {
        let k = labels.k();
        let p = self.member(m);
        let (rows, n) = pair_rows(labels, idx);
        let (out, tape) = self.net.spec.forward(p, &rows, n, true);
        let ret = segment_returns(&out, k);
        let mut d_out = vec![0f32; n];
        let mut loss = 0.0;
        for (j, (&(r1, r2), &i)) in ret.iter().zip(idx).enumerate() {
            let mu = f64::from(labels.mus()[i]);
            let x = r1 - r2;
            loss += bce_with_logits(x, mu);
            let g = ((sigmoid(x) - mu) / batch as f64) as f32;
            d_out[j * 2 * k..j * 2 * k + k].fill(g);
            d_out[j * 2 * k + k..(j + 1) * 2 * k].fill(-g);
        }
        let mut grad = vec![0f32; p.len()];
        self.net
            .spec
            .backward(p, &rows, &tape, &out, &d_out, &mut grad, false);
        (loss / batch as f64, grad)
    }

    fn check_labels(&self, labels: &PrefLabels) -> Result<(), RewardError> {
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

    /// Trains on `labels` as the paper does (see the module docs), calling `on_epoch(epoch,
    /// mean loss)` after each epoch.
    pub fn train(
        &mut self,
        labels: &PrefLabels,
        cfg: &PrefTrainConfig,
        mut on_epoch: impl FnMut(usize, f64),
    ) -> Result<PrefTrainReport, RewardError> {
        let mut state = PrefTrainState::new(self);
        self.train_from(labels, cfg, &mut state, |_, st| {
            if let Some(&l) = st.epoch_loss.last() {
                on_epoch(st.epochs_done - 1, l);
            }
        })?;
        Ok(PrefTrainReport {
            steps: state.steps,
            epoch_loss: state.epoch_loss,
        })
    }

    /// Trains from `state` (fresh from [`PrefTrainState::new`], or restored from a checkpoint)
    /// up to `cfg.epochs`, calling `after_epoch` with the model and the state after each
    /// epoch (where a caller checkpoints). Epoch e's permutations come from stream e of the
    /// seeded generator, so a run resumed after epoch e takes the same steps as one that was
    /// never interrupted.
    pub fn train_from(
        &mut self,
        labels: &PrefLabels,
        cfg: &PrefTrainConfig,
        state: &mut PrefTrainState,
        mut after_epoch: impl FnMut(&PrefEnsemble, &PrefTrainState),
    ) -> Result<(), RewardError> {
        self.check_labels(labels)?;
        if cfg.batch == 0 || cfg.lr.is_nan() || cfg.lr <= 0.0 {
            return Err(RewardError::Config(format!(
                "batch {} and learning rate {} must be positive",
                cfg.batch, cfg.lr
            )));
        }
        if state.adam.m.len() != self.net.params.len() {
            return Err(RewardError::Config(format!(
                "the optimiser state holds {} parameters, the model {}",
                state.adam.m.len(),
                self.net.params.len()
            )));
        }
        let n = labels.len();
        for epoch in state.epochs_done..cfg.epochs {
            let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
            rng.set_stream(epoch as u64);
            let perms: Vec<Vec<usize>> = (0..self.net.members)
                .map(|_| {
                    let mut p: Vec<usize> = (0..n).collect();
                    p.shuffle(&mut rng);
                    p
                })
                .collect();
            let steps = n.div_ceil(cfg.batch);
            let mut sum = 0.0;
            for s in 0..steps {
                let lo = s * cfg.batch;
                let hi = (lo + cfg.batch).min(n);
                let batches: Vec<Vec<usize>> = perms.iter().map(|p| p[lo..hi].to_vec()).collect();
                let (loss, grad) = self.loss_and_grad(labels, &batches);
                state.adam.step(&mut self.net.params, &grad, cfg.lr);
                sum += loss;
                state.steps += 1;
            }
            state.epoch_loss.push(sum / steps as f64);
            state.epochs_done = epoch + 1;
            after_epoch(self, state);
        }
        Ok(())
    }

    /// Held-out accuracy with the ensemble-mean returns.
    pub fn accuracy(&self, labels: &PrefLabels) -> Result<PrefAccuracy, RewardError> {
        self.check_labels(labels)?;
        Ok(accuracy_of(&self.returns(labels, None), labels.mus()))
    }
}

/// The ensemble's view of one answered query, for the paper's answer-error rule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AnswerCheck {
    /// Mean over members of μ̂_m = σ(R₁ − R₂) under member m.
    pub mu_hat_mean: f64,
    /// Standard deviation of μ̂_m over members (population, as NumPy's default).
    pub mu_hat_std: f64,
    /// |μ − μ̂_mean| ≤ τ_mean and μ̂_std ≤ τ_std: the label is taken; otherwise the query goes
    /// back to the broker as a re-check request.
    pub accept: bool,
}

impl PrefEnsemble {
    /// The paper's answer-error detection (its robustness section): accept a label when
    /// |μ − μ̂_mean| ≤ `tau_mean` and μ̂_std ≤ `tau_std` over the members' predicted labels
    /// (the paper found thresholds in 0.01–0.1 useful).
    pub fn check_answers(
        &self,
        labels: &PrefLabels,
        tau_mean: f64,
        tau_std: f64,
    ) -> Result<Vec<AnswerCheck>, RewardError> {
        self.check_labels(labels)?;
        let per: Vec<Vec<f64>> = (0..self.net.members)
            .map(|m| {
                self.returns(labels, Some(m))
                    .iter()
                    .map(|&(r1, r2)| sigmoid(r1 - r2))
                    .collect()
            })
            .collect();
        let m = self.net.members as f64;
        Ok(labels
            .mus()
            .iter()
            .enumerate()
            .map(|(i, &mu)| {
                let mean = per.iter().map(|p| p[i]).sum::<f64>() / m;
                let var = per.iter().map(|p| (p[i] - mean).powi(2)).sum::<f64>() / m;
                let std = var.sqrt();
                AnswerCheck {
                    mu_hat_mean: mean,
                    mu_hat_std: std,
                    accept: (f64::from(mu) - mean).abs() <= tau_mean && std <= tau_std,
                }
            })
            .collect())
    }
}

/// The paper's two accuracies from segment returns and labels.
pub fn accuracy_of(returns: &[(f64, f64)], mus: &[f32]) -> PrefAccuracy {
    let (mut hard, mut hard_ok, mut all_ok) = (0usize, 0usize, 0usize);
    for (&(r1, r2), &mu) in returns.iter().zip(mus) {
        // label class: 0 first, 1 second, 2 equal
        let label = if mu > 0.5 {
            0
        } else if mu < 0.5 {
            1
        } else {
            2
        };
        if label != 2 {
            hard += 1;
            hard_ok += usize::from((r1 > r2) == (label == 0));
        }
        let p0 = sigmoid(r1 - r2);
        let p1 = 1.0 - p0;
        let pred = if (p0 - p1).abs() <= EQUAL_MARGIN {
            2
        } else if p0 > p1 {
            0
        } else {
            1
        };
        all_ok += usize::from(pred == label);
    }
    PrefAccuracy {
        pairs: returns.len(),
        argmax: hard_ok as f64 / hard as f64,
        with_equal: all_ok as f64 / returns.len() as f64,
    }
}

/// Adam as `torch.optim.Adam` defaults it (β 0.9/0.999, ε 1e-8).
pub(crate) fn pytorch_adam(n: usize) -> Adam {
    let mut a = Adam::new(n, None);
    a.eps = 1e-8;
    a
}

/// Rows of the pairs `idx`: pair j's segment a at rows `2jk..2jk+k`, its segment b after.
fn pair_rows(labels: &PrefLabels, idx: &[usize]) -> (Vec<f32>, usize) {
    let seg = labels.k() * labels.dim();
    let mut rows = Vec::with_capacity(idx.len() * 2 * seg);
    for &i in idx {
        let (a, b, _) = labels.pair(i);
        rows.extend_from_slice(a);
        rows.extend_from_slice(b);
    }
    (rows, idx.len() * 2 * labels.k())
}

/// (R₁, R₂) per pair from per-row rewards laid out by [`pair_rows`].
fn segment_returns(r: &[f32], k: usize) -> Vec<(f64, f64)> {
    r.chunks_exact(2 * k)
        .map(|p| {
            let s = |v: &[f32]| v.iter().map(|&x| f64::from(x)).sum::<f64>();
            (s(&p[..k]), s(&p[k..]))
        })
        .collect()
}

fn mean_rows(per: &[Vec<f32>]) -> Vec<f32> {
    let m = per.len() as f32;
    let mut out = vec![0f32; per.first().map_or(0, Vec::len)];
    for r in per {
        for (o, v) in out.iter_mut().zip(r) {
            *o += v / m;
        }
    }
    out
}
