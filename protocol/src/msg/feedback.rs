//! Feedback broker → reward trainer: committed labels. A label carries the model input rows of
//! both segments (states `[z | c | h]` with the action), so the trainer needs no access to the
//! dream dataset D; the segment references into D are kept for provenance and re-checks.

use super::std_msgs::Header;
use serde::{Deserialize, Serialize};

/// `dropj_msgs/msg/LabelSegment`: where a labelled segment lies in D.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LabelSegment {
    /// D file name (e.g. `dream-0007.mcap`), as the broker read it.
    pub file: String,
    /// Episode index within that file.
    pub episode: u32,
    /// First step of the segment within the episode.
    pub start: u32,
    /// Number of steps (k for a preference side, 1 for a sparse transition).
    pub length: u32,
}

crate::impl_message!(
    LabelSegment,
    "dropj_msgs/msg/LabelSegment",
    include_str!("../../ros/dropj_msgs/msg/LabelSegment.msg")
);

/// The kinds of [`FeedbackLabel`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum LabelKind {
    /// A preference between two segments: `mu` = P(a ≻ b), `rows_a`/`rows_b` of k rows each.
    Pref = 0,
    /// A sparse class label of one transition: `reward` ∈ {−1, 0, 10}, `rows_a` one row.
    Sparse = 1,
}

/// `dropj_msgs/msg/FeedbackLabel`: one committed label, published by the feedback broker on
/// `labels` (must not lose) and replayed in full by its `labels-all` queryable.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FeedbackLabel {
    /// Commit time.
    pub header: Header,
    /// The store's id of this label: unique, increasing in commit order.
    pub label_id: u64,
    /// The query it answers (a re-answered query gets a new `label_id`; the latest stands).
    pub query_id: String,
    /// Labelling protocol: `drop`, `drope`, `dropj`, `dropj-multi` or `sparse`.
    pub protocol: String,
    /// Who answered.
    pub labeller: String,
    /// P(side a ≻ side b) in [0, 1], never NaN (preference labels; 0 for sparse).
    pub mu: f32,
    /// [`FeedbackLabel::KIND_PREF`] or [`FeedbackLabel::KIND_SPARSE`] (see [`LabelKind`]).
    pub kind: u8,
    /// Side a (the left clip; the transition for sparse).
    pub segment_a: LabelSegment,
    /// Side b (empty for sparse).
    pub segment_b: LabelSegment,
    /// SHA-256 content hash of the world model whose states the rows hold.
    pub wm_hash: String,
    /// Rows per side: k (20 in the paper) for preferences, 1 for sparse.
    pub k: u32,
    /// Width of one row: z + c + h + 3 (547 for Car Racing, 2115 for Obstacle Car Racing).
    pub dim: u32,
    /// Preference: k rows `[z | c | h | a_scaled]`, row-major (`k · dim` values). Sparse: the
    /// one row `[z | c | h | a_raw]` of (s_{t−1}, a_{t−1}).
    pub rows_a: Vec<f32>,
    /// Preference: side b's k rows, as `rows_a`. Sparse: empty.
    pub rows_b: Vec<f32>,
    /// Sparse class reward: −1 (grass/kerb), 0 (road) or 10 (new tile); 0 for preferences.
    pub reward: f32,
}

impl FeedbackLabel {
    /// [`FeedbackLabel::kind`] of a preference label.
    pub const KIND_PREF: u8 = LabelKind::Pref as u8;
    /// [`FeedbackLabel::kind`] of a sparse label.
    pub const KIND_SPARSE: u8 = LabelKind::Sparse as u8;

    /// The kind, or `None` for an unknown value.
    pub fn label_kind(&self) -> Option<LabelKind> {
        match self.kind {
            0 => Some(LabelKind::Pref),
            1 => Some(LabelKind::Sparse),
            _ => None,
        }
    }
}

crate::impl_message!(
    FeedbackLabel,
    "dropj_msgs/msg/FeedbackLabel",
    include_str!("../../ros/dropj_msgs/msg/FeedbackLabel.msg"),
    deps = [Header, LabelSegment]
);

/// `dropj_msgs/msg/LabelsRequest`: a page of committed labels from the broker's `labels-all`
/// queryable. A trainer reads the whole set by asking again from each reply's
/// [`LabelBatch::last_label_id`] until [`LabelBatch::more`] is false.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LabelsRequest {
    /// Only labels with `label_id > after_label_id` (0: from the first).
    pub after_label_id: u64,
    /// At most this many labels in the reply (the broker may send fewer; 0: its default).
    pub max_labels: u32,
}

crate::impl_message!(
    LabelsRequest,
    "dropj_msgs/msg/LabelsRequest",
    include_str!("../../ros/dropj_msgs/msg/LabelsRequest.msg")
);

/// `dropj_msgs/msg/LabelBatch`: the reply to a [`LabelsRequest`], labels in `label_id` order.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LabelBatch {
    /// Reply time.
    pub header: Header,
    /// The page of labels.
    pub labels: Vec<FeedbackLabel>,
    /// `label_id` of the last label of the page (the request's `after_label_id` when empty).
    pub last_label_id: u64,
    /// True when committed labels after `last_label_id` remain.
    pub more: bool,
    /// Committed labels in the store at the time of the reply.
    pub total: u64,
}

crate::impl_message!(
    LabelBatch,
    "dropj_msgs/msg/LabelBatch",
    include_str!("../../ros/dropj_msgs/msg/LabelBatch.msg"),
    deps = [Header, FeedbackLabel]
);
