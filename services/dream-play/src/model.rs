//! The world model embedded in-process (the architecture's rule: dream play does not go
//! through the bus for its steps): a checkpoint loaded with `dropj-world-model`, batched dream
//! steps with τ sampling, decoding latents to rgb8 frames, and encoding real frames to μ.
//!
//! Beyond the paper, a dream step can be *grounded* ([`Grounding`]): the stepped z is replaced
//! by the VAE's μ of its own decoded frame, z ← μ(decode(z)), so the next input is what the VAE
//! sees in the frame shown. By default ([`Grounding::Auto`]) this happens for checkpoints with a
//! residual MDN head (the `quick` preset's, means z_t + Δ): fed its own samples, that head
//! integrates its errors with nothing pulling z back, and the dreams leave the VAE's manifold
//! (on the driver-mix model |z| grows to ~770, the decoder paints pure green and white, median
//! onset 69 steps at τ = 1). The reference's head (means predicted directly) stays on the
//! manifold by itself and is stepped as the reference does. `examples/dream_onset.rs` measures it.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use dropj_model_wm::checkpoint::{self, Manifest};
use dropj_model_wm::frames::{frames_to_tensor, tensor_to_frames};
use dropj_model_wm::{StepMode, WorldModel, WorldModelState};
use dropj_protocol::msg::CarAction;
use rand::Rng;

use crate::PlayError;

/// How a dream step keeps the latent where the VAE decodes it (not in the paper).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Grounding {
    /// Reencode for a residual MDN head, off for the reference's head.
    #[default]
    Auto,
    /// z ← μ(decode(z)) after every step: the dream stays on the VAE's manifold.
    Reencode,
    /// The reference's dream step: z is fed back as sampled.
    Off,
}

/// A loaded checkpoint and its device.
pub struct DreamModel {
    model: WorldModel,
    device: Device,
    manifest: Manifest,
    dir: PathBuf,
    grounding: Grounding,
}

impl DreamModel {
    /// Loads the checkpoint directory `dir` on the CPU (checked: format, hash, finite weights).
    pub fn load(dir: &Path) -> Result<DreamModel, PlayError> {
        let device = dropj_model_wm::device(false);
        let (model, manifest) =
            checkpoint::load(dir, None, &device).map_err(|e| PlayError::Checkpoint {
                path: dir.to_path_buf(),
                why: e.to_string(),
            })?;
        Ok(DreamModel {
            model,
            device,
            manifest,
            dir: dir.to_path_buf(),
            grounding: Grounding::default(),
        })
    }

    /// Wraps a model already in memory (tests, benches).
    pub fn from_parts(model: WorldModel, manifest: Manifest, device: Device) -> DreamModel {
        DreamModel {
            model,
            device,
            manifest,
            dir: PathBuf::new(),
            grounding: Grounding::default(),
        }
    }

    /// Sets how dream steps are grounded ([`Grounding::Auto`] unless set).
    pub fn set_grounding(&mut self, grounding: Grounding) {
        self.grounding = grounding;
    }

    /// How dream steps are grounded.
    pub fn grounding(&self) -> Grounding {
        self.grounding
    }

    /// Whether dream steps are grounded (z ← μ(decode(z))) for this checkpoint.
    pub fn grounds(&self) -> bool {
        match self.grounding {
            Grounding::Auto => self.model.mdn.residual,
            Grounding::Reencode => true,
            Grounding::Off => false,
        }
    }

    /// The checkpoint's manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// SHA-256 of the weights: the model version other processes compare.
    pub fn hash(&self) -> &str {
        &self.manifest.content_hash
    }

    /// The checkpoint directory as given.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Frame side in pixels (the VAE's input and output).
    pub fn size_px(&self) -> usize {
        self.model.vae.size_px
    }

    /// Latent dimension d.
    pub fn z_dim(&self) -> usize {
        self.model.z_dim()
    }

    /// The state of a frame's μ with (c, h) = 0.
    pub fn initial_state(&self, mu: Vec<f32>) -> WorldModelState {
        self.model.initial_state(mu)
    }

    /// μ of rgb8 frames at the model's size, one `Vec` per frame.
    pub fn encode(&self, frames: &[&[u8]]) -> Result<Vec<Vec<f32>>, PlayError> {
        if frames.is_empty() {
            return Ok(Vec::new());
        }
        let size = self.size_px();
        if let Some(f) = frames.iter().find(|f| f.len() != size * size * 3) {
            return Err(PlayError::Frame(format!(
                "frame of {} bytes, the model needs {size}×{size} rgb8 ({} bytes)",
                f.len(),
                size * size * 3
            )));
        }
        let t = frames_to_tensor(frames, size, &self.device);
        let mu = self.model.encode_mu(t).map_err(model_err)?;
        let d = self.z_dim();
        Ok(mu.chunks(d).map(<[f32]>::to_vec).collect())
    }

    /// One dream step for every state of `states` with its action (batched): the LSTM advances
    /// on `[z, a]`, the next z is produced by `mode` (`Sample(τ)` for dream play) and then
    /// grounded as [`DreamModel::grounding`] says.
    pub fn step(
        &self,
        states: &[WorldModelState],
        actions: &[CarAction],
        mode: StepMode,
        rng: &mut impl Rng,
    ) -> Result<Vec<WorldModelState>, PlayError> {
        if states.len() != actions.len() {
            return Err(PlayError::Frame(format!(
                "{} states but {} actions",
                states.len(),
                actions.len()
            )));
        }
        if states.is_empty() {
            return Ok(Vec::new());
        }
        let batch = self
            .model
            .batch_from_states(states, &self.device)
            .map_err(model_err)?;
        let flat: Vec<f32> = actions
            .iter()
            .flat_map(|a| [a.steer, a.gas, a.brake])
            .collect();
        let a = Tensor::from_data(TensorData::new(flat, [actions.len(), 3]), &self.device);
        let mut next = self.model.step(batch, a, mode, rng).map_err(model_err)?;
        if self.grounds() {
            let mu = self
                .model
                .encode_mu(self.model.decode(next.z.clone()))
                .map_err(model_err)?;
            let d = self.z_dim();
            next.z = Tensor::from_data(TensorData::new(mu, [states.len(), d]), &self.device);
        }
        self.model.states_from_batch(next).map_err(model_err)
    }

    /// Decodes the z of each state to an rgb8 frame of `size_px()²` (batched).
    pub fn decode(&self, states: &[WorldModelState]) -> Result<Vec<Vec<u8>>, PlayError> {
        if states.is_empty() {
            return Ok(Vec::new());
        }
        let d = self.z_dim();
        let flat: Vec<f32> = states.iter().flat_map(|s| s.z.iter().copied()).collect();
        if flat.len() != d * states.len() {
            return Err(PlayError::Frame(format!("a state's z is not {d} values")));
        }
        let z = Tensor::from_data(TensorData::new(flat, [states.len(), d]), &self.device);
        tensor_to_frames(self.model.decode(z)).map_err(model_err)
    }
}

fn model_err(e: dropj_model_wm::model::ModelError) -> PlayError {
    PlayError::Model(e.to_string())
}
