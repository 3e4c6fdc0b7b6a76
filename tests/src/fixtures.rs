//! Tiny, untrained checkpoints on disk for the tests of the controller and the evaluation (the
//! quick VAE with an LSTM of 16 units; a one-member preference ensemble of the right or a wrong
//! width), fast to build on 2 cores.

use burn::prelude::*;
use dropj_model_reward::PrefEnsemble;
use dropj_model_reward::checkpoint::{self as rck, InputFile, RewardModel};
use dropj_model_wm::checkpoint::{self as wck, Manifest};
use dropj_model_wm::config::{ArchConfig, TrainConfig};
use dropj_model_wm::model::WorldModel;
use std::path::Path;

/// A tiny world model (the quick VAE, an LSTM of 16) and its content hash.
pub fn world_model(dir: &Path) -> (usize, String) {
    let device = Device::flex();
    device.seed(3);
    let mut arch = ArchConfig::quick();
    arch.mdn.hidden = 16;
    let model = WorldModel::new(&arch, &device).expect("model");
    let hash = wck::save(dir, &model, &Manifest::new(arch, TrainConfig::default())).expect("save");
    (model.z_dim() + 2 * model.hidden() + 3, hash)
}

/// A one-member preference ensemble of `input` values per row, recorded against `wm_hash`.
pub fn reward(dir: &Path, input: usize, wm_hash: &str) {
    let model = RewardModel::Preference(PrefEnsemble::new(input, 1));
    let mut m = rck::Manifest::new(&model, 0, serde_json::json!({}));
    m.inputs.push(InputFile {
        role: "world-model".into(),
        path: "wm".into(),
        sha256: wm_hash.into(),
    });
    rck::save(dir, &model, &m).expect("save reward");
}
