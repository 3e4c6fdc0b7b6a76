//! World-model service ⇄ clients: encode frames, decode latents, dream sessions (reset and
//! step), and the model-version announcement. Frames travel as rgb8 HWC bytes back to back
//! (not `sensor_msgs/Image[]`) so a batch is one buffer; latents and LSTM states as row-major
//! `float32[]`. Sizes are checked by the service, never trusted.

use super::sim::CarAction;
use super::std_msgs::Header;
use serde::{Deserialize, Serialize};

/// `dropj_msgs/msg/WmEncode`: frames → latents.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WmEncode {
    /// Number of frames.
    pub count: u32,
    /// Frame side in pixels (must be the model's input size).
    pub size_px: u32,
    /// `count` rgb8 HWC frames of `size_px² · 3` bytes, back to back.
    #[serde(with = "serde_bytes")]
    pub rgb: Vec<u8>,
}

crate::impl_message!(
    WmEncode,
    "dropj_msgs/msg/WmEncode",
    include_str!("../../ros/dropj_msgs/msg/WmEncode.msg")
);

/// `dropj_msgs/msg/WmEncodeReply`: posterior means and log-variances.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WmEncodeReply {
    /// SHA-256 of the weights that answered.
    pub model_hash: String,
    /// Number of latents.
    pub count: u32,
    /// Latent dimension d.
    pub z_dim: u32,
    /// Posterior means, `count · z_dim`, row-major.
    pub mu: Vec<f32>,
    /// Posterior log-variances, `count · z_dim`, row-major.
    pub log_var: Vec<f32>,
}

crate::impl_message!(
    WmEncodeReply,
    "dropj_msgs/msg/WmEncodeReply",
    include_str!("../../ros/dropj_msgs/msg/WmEncodeReply.msg")
);

/// `dropj_msgs/msg/WmDecode`: latents → frames.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WmDecode {
    /// Number of latents.
    pub count: u32,
    /// `count · z_dim` values, row-major.
    pub z: Vec<f32>,
}

crate::impl_message!(
    WmDecode,
    "dropj_msgs/msg/WmDecode",
    include_str!("../../ros/dropj_msgs/msg/WmDecode.msg")
);

/// `dropj_msgs/msg/WmDecodeReply`: decoded frames.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WmDecodeReply {
    /// SHA-256 of the weights that answered.
    pub model_hash: String,
    /// Number of frames.
    pub count: u32,
    /// Frame side in pixels.
    pub size_px: u32,
    /// `count` rgb8 HWC frames of `size_px² · 3` bytes, back to back.
    #[serde(with = "serde_bytes")]
    pub rgb: Vec<u8>,
}

crate::impl_message!(
    WmDecodeReply,
    "dropj_msgs/msg/WmDecodeReply",
    include_str!("../../ros/dropj_msgs/msg/WmDecodeReply.msg")
);

/// `dropj_msgs/msg/WmDreamReset`: start or restart a dream session.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WmDreamReset {
    /// Session id chosen by the caller (1..64 characters); an existing id is replaced.
    pub session: String,
    /// Side in pixels of `frame`.
    pub size_px: u32,
    /// Seed frame, rgb8 HWC (empty: use `z`).
    #[serde(with = "serde_bytes")]
    pub frame: Vec<u8>,
    /// Seed latent, `z_dim` values (used when `frame` is empty).
    pub z: Vec<f32>,
    /// 0 = sharpened mixture mean, 1 = sampled.
    pub mode: u8,
    /// Mixture temperature τ, > 0.
    pub temperature: f32,
    /// Seed of the session's sampler.
    pub seed: u64,
}

impl WmDreamReset {
    /// [`WmDreamReset::mode`]: the deterministic sharpened mixture mean (planning).
    pub const MODE_MEAN: u8 = 0;
    /// [`WmDreamReset::mode`]: sampled next latents (dream play).
    pub const MODE_SAMPLE: u8 = 1;
}

crate::impl_message!(
    WmDreamReset,
    "dropj_msgs/msg/WmDreamReset",
    include_str!("../../ros/dropj_msgs/msg/WmDreamReset.msg")
);

/// `dropj_msgs/msg/WmDreamStep`: one action for one dream session.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WmDreamStep {
    /// Session id (from a [`WmDreamReset`]).
    pub session: String,
    /// The action.
    pub action: CarAction,
}

crate::impl_message!(
    WmDreamStep,
    "dropj_msgs/msg/WmDreamStep",
    include_str!("../../ros/dropj_msgs/msg/WmDreamStep.msg"),
    deps = [CarAction]
);

/// `dropj_msgs/msg/WmDreamState`: a dream state `[z | c | h]` and its decoded frame.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WmDreamState {
    /// SHA-256 of the weights that answered.
    pub model_hash: String,
    /// Session id.
    pub session: String,
    /// Steps since the session's reset (0 on reset).
    pub step: u32,
    /// Latent z, `z_dim` values.
    pub z: Vec<f32>,
    /// LSTM cell state c, `hidden` values.
    pub c: Vec<f32>,
    /// LSTM hidden state h, `hidden` values.
    pub h: Vec<f32>,
    /// Side in pixels of `frame`.
    pub size_px: u32,
    /// Decoded frame of `z`, rgb8 HWC.
    #[serde(with = "serde_bytes")]
    pub frame: Vec<u8>,
}

crate::impl_message!(
    WmDreamState,
    "dropj_msgs/msg/WmDreamState",
    include_str!("../../ros/dropj_msgs/msg/WmDreamState.msg")
);

/// `dropj_msgs/msg/WmModelVersion`: which weights a world-model service serves.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WmModelVersion {
    /// Publish time.
    pub header: Header,
    /// SHA-256 of `world-model.safetensors`.
    pub content_hash: String,
    /// Checkpoint directory as given to the service.
    pub checkpoint: String,
    /// Architecture preset name.
    pub preset: String,
    /// The manifest's architecture, as JSON.
    pub arch_json: String,
    /// The manifest's training configuration, as JSON.
    pub train_json: String,
    /// The manifest's metrics, as JSON.
    pub metrics_json: String,
    /// Requests answered since start.
    pub answered: u64,
    /// Requests refused since start.
    pub refused: u64,
}

crate::impl_message!(
    WmModelVersion,
    "dropj_msgs/msg/WmModelVersion",
    include_str!("../../ros/dropj_msgs/msg/WmModelVersion.msg"),
    deps = [Header]
);
