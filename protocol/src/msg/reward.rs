//! Reward trainer → MPC and feedback broker: which reward model is current, and re-check
//! requests for answers the ensemble disputes (the paper's answer-error rule).

use super::std_msgs::Header;
use serde::{Deserialize, Serialize};

/// `dropj_msgs/msg/RewardModelVersion`: the reward model a trainer trained last.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RewardModelVersion {
    /// Publish time.
    pub header: Header,
    /// SHA-256 of `reward-model.safetensors`.
    pub content_hash: String,
    /// Checkpoint directory as the trainer wrote it.
    pub checkpoint: String,
    /// `pref` (the preference ensemble) or `sparse` (the sparse-label classifier).
    pub kind: String,
    /// SHA-256 content hash of the world model whose states the model reads.
    pub wm_hash: String,
    /// Width of one input row.
    pub dim: u32,
    /// Labels trained on.
    pub label_count: u64,
    /// The last `label_id` among them.
    pub last_label_id: u64,
    /// Labels refused since the trainer started.
    pub labels_refused: u64,
    /// Held-out DROP argmax accuracy (sparse: validation accuracy); −1 when not measured.
    pub heldout_argmax_accuracy: f32,
    /// Held-out DROPe with-equal accuracy; −1 when not measured.
    pub heldout_equal_accuracy: f32,
    /// The manifest's metrics, as JSON.
    pub metrics_json: String,
    /// The manifest's training configuration, as JSON.
    pub train_json: String,
}

impl RewardModelVersion {
    /// [`RewardModelVersion::kind`] of the preference ensemble.
    pub const KIND_PREF: &'static str = "pref";
    /// [`RewardModelVersion::kind`] of the sparse-label classifier.
    pub const KIND_SPARSE: &'static str = "sparse";
    /// A held-out figure that was not measured.
    pub const NOT_MEASURED: f32 = -1.0;
}

crate::impl_message!(
    RewardModelVersion,
    "dropj_msgs/msg/RewardModelVersion",
    include_str!("../../ros/dropj_msgs/msg/RewardModelVersion.msg"),
    deps = [Header]
);

/// `dropj_msgs/msg/LabelRecheck`: please have this query answered again.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LabelRecheck {
    /// Publish time.
    pub header: Header,
    /// The label judged.
    pub label_id: u64,
    /// The query it answered.
    pub query_id: String,
    /// Who answered.
    pub labeller: String,
    /// The answer's μ.
    pub mu: f32,
    /// Mean over members of μ̂_m = σ(R_a − R_b).
    pub mu_hat_mean: f32,
    /// Population standard deviation of μ̂_m over members.
    pub mu_hat_std: f32,
    /// τ_mean applied.
    pub tau_mean: f32,
    /// τ_std applied.
    pub tau_std: f32,
    /// Content hash of the reward model that judged.
    pub reward_hash: String,
}

crate::impl_message!(
    LabelRecheck,
    "dropj_msgs/msg/LabelRecheck",
    include_str!("../../ros/dropj_msgs/msg/LabelRecheck.msg"),
    deps = [Header]
);
