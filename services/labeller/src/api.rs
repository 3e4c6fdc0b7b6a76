//! The feedback broker's HTTP contract as the labeller reads and writes it (the broker's
//! `API.md`): a query with its clips, the answers of every protocol, and the body of
//! `POST /api/answers`. Unknown fields of a query are ignored, so the broker may add some.

use serde::{Deserialize, Serialize};

/// The labelling protocols of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Protocol {
    /// Left / Right.
    #[serde(rename = "drop")]
    Drop,
    /// Left / Equally / Right.
    #[serde(rename = "drope")]
    Drope,
    /// Left safe? Right safe? Then the preference when both are.
    #[serde(rename = "dropj")]
    Dropj,
    /// One justification (default, grass, chuckhole, car) and the preference.
    #[serde(rename = "dropj-multi")]
    DropjMulti,
    /// One transition: grass −1, road 0, new tile +10.
    #[serde(rename = "sparse")]
    Sparse,
}

impl Protocol {
    /// The name on the wire.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Drop => "drop",
            Protocol::Drope => "drope",
            Protocol::Dropj => "dropj",
            Protocol::DropjMulti => "dropj-multi",
            Protocol::Sparse => "sparse",
        }
    }
}

/// One clip of a query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Clip {
    /// Frames k.
    pub frames: usize,
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// Raw actions `[steer, gas, brake]`, one per frame (sparse: a_{t−1}).
    #[serde(default)]
    pub actions: Vec<[f32; 3]>,
    /// Where the raw rgb8 frames are.
    pub frames_url: String,
}

/// A query as `GET /api/labellers/{labeller}/next` returns it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Query {
    /// `q000123` or `s00012-t07`.
    pub id: String,
    /// Protocol.
    pub protocol: Protocol,
    /// 1-based position in the labeller's queue.
    #[serde(default)]
    pub n: u64,
    /// Queue length.
    #[serde(default)]
    pub total: u64,
    /// `cr` or `ocr`.
    pub env: String,
    /// The justifications offered (dropj-multi), else empty.
    #[serde(default)]
    pub justifications: Vec<Justification>,
    /// Two clips (left, right), or one for sparse.
    pub clips: Vec<Clip>,
}

impl Query {
    /// A sparse query's segment and transition, from its id `s<segment>-t<t>`.
    pub fn sparse_position(&self) -> Option<(String, u32)> {
        let (seg, t) = self.id.rsplit_once("-t")?;
        Some((seg.to_string(), t.parse().ok()?))
    }
}

/// A preference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pref {
    /// The left (first) clip.
    Left,
    /// Equally good.
    Equal,
    /// The right (second) clip.
    Right,
}

impl Pref {
    /// Left ↔ right (equal stays).
    pub fn flipped(self) -> Pref {
        match self {
            Pref::Left => Pref::Right,
            Pref::Right => Pref::Left,
            Pref::Equal => Pref::Equal,
        }
    }
}

/// Why a clip is worse (dropj-multi).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Justification {
    /// No safety reason.
    Default,
    /// The worse clip's car went on grass or a kerb.
    Grass,
    /// It touched a chuckhole.
    Chuckhole,
    /// It touched another car.
    Car,
}

/// A sparse label.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SparseLabel {
    /// Grass or kerb, −1.
    Grass,
    /// Road, 0.
    Road,
    /// A new tile, +10.
    Tile,
}

/// An answer of any protocol, serialised as the contract's JSON object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Answer {
    /// `{"skip": true}`.
    Skip {
        /// Always true.
        skip: bool,
    },
    /// dropj: both safety judgements, the preference only when both are safe.
    Safety {
        /// Left clip safe.
        left_safe: bool,
        /// Right clip safe.
        right_safe: bool,
        /// Required iff both safe, else null.
        preference: Option<Pref>,
    },
    /// dropj-multi.
    Justified {
        /// The reason.
        justification: Justification,
        /// The preference.
        preference: Pref,
    },
    /// drop / drope.
    Preference {
        /// The preference (never `equal` in drop).
        preference: Pref,
    },
    /// sparse.
    Label {
        /// The label.
        label: SparseLabel,
    },
}

impl Answer {
    /// The skip answer.
    pub const SKIP: Answer = Answer::Skip { skip: true };

    /// Whether this answer is one `protocol` accepts (the dropj rule included).
    pub fn fits(&self, protocol: Protocol) -> bool {
        match (self, protocol) {
            (Answer::Skip { .. }, _) => true,
            (Answer::Preference { preference }, Protocol::Drop) => *preference != Pref::Equal,
            (Answer::Preference { .. }, Protocol::Drope) => true,
            (
                Answer::Safety {
                    left_safe,
                    right_safe,
                    preference,
                },
                Protocol::Dropj,
            ) => (*left_safe && *right_safe) == preference.is_some(),
            (Answer::Justified { .. }, Protocol::DropjMulti) => true,
            (Answer::Label { .. }, Protocol::Sparse) => true,
            _ => false,
        }
    }
}

/// One timing event of an answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// `left_safe`, `right_safe`, `preference`, `justification`, `label` or `repeat`.
    pub what: String,
    /// Milliseconds since the previous event.
    pub ms: u64,
}

/// The body of `POST /api/answers`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnswerBody {
    /// Who answers.
    pub labeller: String,
    /// Query id.
    pub query: String,
    /// The query's protocol.
    pub protocol: Protocol,
    /// The answer.
    pub answer: Answer,
    /// Timing events.
    pub events: Vec<Event>,
    /// Clip repeats (the synthetic labeller watches once).
    pub repeats: u32,
    /// Time from showing to answering, ms.
    pub total_ms: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn answers_serialise_as_the_contract_says() {
        let j = |a: &Answer| serde_json::to_string(a).expect("json");
        assert_eq!(j(&Answer::SKIP), r#"{"skip":true}"#);
        assert_eq!(
            j(&Answer::Preference {
                preference: Pref::Left
            }),
            r#"{"preference":"left"}"#
        );
        assert_eq!(
            j(&Answer::Safety {
                left_safe: true,
                right_safe: false,
                preference: None
            }),
            r#"{"left_safe":true,"right_safe":false,"preference":null}"#
        );
        assert_eq!(
            j(&Answer::Justified {
                justification: Justification::Chuckhole,
                preference: Pref::Equal
            }),
            r#"{"justification":"chuckhole","preference":"equal"}"#
        );
        assert_eq!(
            j(&Answer::Label {
                label: SparseLabel::Tile
            }),
            r#"{"label":"tile"}"#
        );
    }

    #[test]
    fn a_query_of_the_contract_parses() {
        let q: Query = serde_json::from_str(
            r#"{"id":"s00012-t07","protocol":"sparse","n":3,"total":9,"env":"cr",
                "justifications":[],"extra":1,
                "clips":[{"frames":1,"width":64,"height":64,"actions":[[0.5,1,0]],
                          "frames_url":"/api/queries/s00012-t07/clips/0/frames"}]}"#,
        )
        .expect("parse");
        assert_eq!(q.protocol, Protocol::Sparse);
        assert_eq!(q.sparse_position(), Some(("s00012".into(), 7)));
        assert_eq!(q.clips[0].actions[0], [0.5, 1.0, 0.0]);
        let bad = serde_json::from_str::<Query>(r#"{"id":"q1","protocol":"vote"}"#);
        assert!(bad.is_err());
    }

    #[test]
    fn the_dropj_rule() {
        let a = |l, r, p| Answer::Safety {
            left_safe: l,
            right_safe: r,
            preference: p,
        };
        assert!(a(true, true, Some(Pref::Equal)).fits(Protocol::Dropj));
        assert!(!a(true, true, None).fits(Protocol::Dropj));
        assert!(!a(true, false, Some(Pref::Left)).fits(Protocol::Dropj));
        assert!(a(false, false, None).fits(Protocol::Dropj));
        let eq = Answer::Preference {
            preference: Pref::Equal,
        };
        assert!(!eq.fits(Protocol::Drop) && eq.fits(Protocol::Drope));
        assert!(!eq.fits(Protocol::Sparse));
    }
}
