//! The whole world model (VAE + MDN-RNN) and its in-process API: encode frames, decode
//! latents, and batched dream steps on an explicit [`WorldModelState`] `{ z, c, h }`.
//!
//! This is the API dream play, query making and MPC call at control rate (no bus). Training
//! lives in `train.rs`, checkpoints in `checkpoint.rs`, the dream env in `dream.rs`.

use burn::prelude::*;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::config::ArchConfig;
use crate::mdn::{LstmState, MdnRnn, mixture_mean, sample_mixture};
use crate::vae::Vae;

/// Errors of the in-process API.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The architecture config is inconsistent.
    #[error("invalid architecture: {0}")]
    Arch(String),
    /// An input had the wrong length.
    #[error("bad input: {0}")]
    Shape(String),
    /// Reading a tensor back to the host failed.
    #[error("tensor read failed: {0}")]
    Read(String),
}

/// The world model: both parts in one module (one safetensors file, keys `vae.*`, `mdn.*`).
#[derive(Module, Debug)]
pub struct WorldModel {
    /// The VAE.
    pub vae: Vae,
    /// The MDN-RNN.
    pub mdn: MdnRnn,
}

/// One dream state `s = [z | c | h]` (the reference's 544-d state for CR), on the host.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldModelState {
    /// Latent z_t (d values).
    pub z: Vec<f32>,
    /// LSTM cell state c_t (m values).
    pub c: Vec<f32>,
    /// LSTM hidden state h_t (m values).
    pub h: Vec<f32>,
}

impl WorldModelState {
    /// `[z | c | h]` concatenated, the reward model's state input.
    pub fn to_vec(&self) -> Vec<f32> {
        let mut v = Vec::with_capacity(self.z.len() + self.c.len() + self.h.len());
        v.extend_from_slice(&self.z);
        v.extend_from_slice(&self.c);
        v.extend_from_slice(&self.h);
        v
    }
}

/// How the next latent is produced by a dream step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum StepMode {
    /// Deterministic sharpened mixture mean at this τ (planning, ReQueST: 0.1).
    Mean(f32),
    /// Sampled at this τ (dream play: 1.0).
    Sample(f32),
}

/// A 2-d tensor's values on the host, row-major.
pub fn read_vec(t: Tensor<2>) -> Result<Vec<f32>, ModelError> {
    t.try_into_vec_as::<f32>()
        .map_err(|e| ModelError::Read(format!("{e:?}")))
}

/// A tensor's values on the host, row-major.
pub fn read_vec_n<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, ModelError> {
    t.try_into_vec_as::<f32>()
        .map_err(|e| ModelError::Read(format!("{e:?}")))
}

/// Batched dream state as tensors: z [B, d], c and h [B, m].
#[derive(Clone, Debug)]
pub struct DreamBatch {
    /// Latents.
    pub z: Tensor<2>,
    /// LSTM state.
    pub lstm: LstmState,
}

impl WorldModel {
    /// A freshly initialised model.
    pub fn new(arch: &ArchConfig, device: &Device) -> Result<WorldModel, ModelError> {
        arch.validate().map_err(ModelError::Arch)?;
        Ok(WorldModel {
            vae: Vae::new(&arch.vae, device).map_err(ModelError::Arch)?,
            mdn: MdnRnn::new(&arch.mdn, device),
        })
    }

    /// Latent dimension d.
    pub fn z_dim(&self) -> usize {
        self.mdn.z_dim
    }

    /// LSTM units m.
    pub fn hidden(&self) -> usize {
        self.mdn.hidden
    }

    /// Encodes frames (NCHW in [0, 1]) to the posterior means μ, `[N, d]` row-major.
    pub fn encode_mu(&self, frames: Tensor<4>) -> Result<Vec<f32>, ModelError> {
        read_vec(self.vae.encode(frames).0)
    }

    /// Decodes latents `[N, d]` to frames, NCHW in (0, 1).
    pub fn decode(&self, z: Tensor<2>) -> Tensor<4> {
        self.vae.decode(z)
    }

    /// Batch from host states.
    pub fn batch_from_states(
        &self,
        states: &[WorldModelState],
        device: &Device,
    ) -> Result<DreamBatch, ModelError> {
        let (d, m) = (self.z_dim(), self.hidden());
        let b = states.len();
        let mut z = Vec::with_capacity(b * d);
        let mut c = Vec::with_capacity(b * m);
        let mut h = Vec::with_capacity(b * m);
        for s in states {
            if s.z.len() != d || s.c.len() != m || s.h.len() != m {
                return Err(ModelError::Shape(format!(
                    "state has z {}, c {}, h {}; model needs z {d}, c {m}, h {m}",
                    s.z.len(),
                    s.c.len(),
                    s.h.len()
                )));
            }
            z.extend_from_slice(&s.z);
            c.extend_from_slice(&s.c);
            h.extend_from_slice(&s.h);
        }
        Ok(DreamBatch {
            z: Tensor::from_data(TensorData::new(z, [b, d]), device),
            lstm: LstmState {
                c: Tensor::from_data(TensorData::new(c, [b, m]), device),
                h: Tensor::from_data(TensorData::new(h, [b, m]), device),
            },
        })
    }

    /// Host states from a batch.
    pub fn states_from_batch(&self, batch: DreamBatch) -> Result<Vec<WorldModelState>, ModelError> {
        let (d, m) = (self.z_dim(), self.hidden());
        let z = read_vec(batch.z)?;
        let c = read_vec(batch.lstm.c)?;
        let h = read_vec(batch.lstm.h)?;
        let b = z.len() / d.max(1);
        Ok((0..b)
            .map(|i| WorldModelState {
                z: z[i * d..(i + 1) * d].to_vec(),
                c: c[i * m..(i + 1) * m].to_vec(),
                h: h[i * m..(i + 1) * m].to_vec(),
            })
            .collect())
    }

    /// The initial dream state of a frame: z = μ(frame), (c, h) = 0.
    pub fn initial_state(&self, mu: Vec<f32>) -> WorldModelState {
        let m = self.hidden();
        WorldModelState {
            z: mu,
            c: vec![0.0; m],
            h: vec![0.0; m],
        }
    }

    /// A dream step on tensors with the deterministic mixture mean at τ: differentiable in
    /// `actions` (the ReQueST optimiser's path) and batched.
    pub fn step_mean(&self, batch: DreamBatch, actions: Tensor<2>, temperature: f32) -> DreamBatch {
        let (p, lstm) = self.mdn.step(batch.z, actions, batch.lstm);
        DreamBatch {
            z: mixture_mean::<3, 2>(&p, temperature),
            lstm,
        }
    }

    /// A dream step, batched: `(h', c') = LSTM([z, a], (h, c))`, then the next z by `mode`.
    pub fn step(
        &self,
        batch: DreamBatch,
        actions: Tensor<2>,
        mode: StepMode,
        rng: &mut impl Rng,
    ) -> Result<DreamBatch, ModelError> {
        match mode {
            StepMode::Mean(t) => Ok(self.step_mean(batch, actions, t)),
            StepMode::Sample(t) => {
                let device = batch.z.device();
                let (p, lstm) = self.mdn.step(batch.z, actions, batch.lstm);
                let [b, d, k] = p.mean.dims();
                let lm = read_vec_n(p.logmix)?;
                let mu = read_vec_n(p.mean)?;
                let ls = read_vec_n(p.logstd)?;
                let z = sample_mixture(&lm, &mu, &ls, k, t, rng);
                Ok(DreamBatch {
                    z: Tensor::from_data(TensorData::new(z, [b, d]), &device),
                    lstm,
                })
            }
        }
    }

    /// Open-loop rollout of `actions` ([T][B] host actions) from `start` with the mixture mean
    /// at τ: returns the T next latents per step, each `[B, d]` row-major (MPC / eval path).
    pub fn rollout_mean(
        &self,
        start: DreamBatch,
        actions: &[Vec<[f32; 3]>],
        temperature: f32,
    ) -> Result<Vec<Vec<f32>>, ModelError> {
        let device = start.z.device();
        let mut batch = start;
        let mut out = Vec::with_capacity(actions.len());
        for a in actions {
            let flat: Vec<f32> = a.iter().flatten().copied().collect();
            let at = Tensor::from_data(TensorData::new(flat, [a.len(), 3]), &device);
            batch = self.step_mean(batch, at, temperature);
            out.push(read_vec(batch.z.clone())?);
        }
        Ok(out)
    }
}
