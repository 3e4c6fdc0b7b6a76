//! The five labelling protocols of the paper (§5.2) and the rule that turns an answer into a
//! label μ = P(left ≻ right) (§5.4), exactly:
//!
//! - DROP: Left 1.0, Right 0.0 (no "equal");
//! - DROPe: Left 1.0, Equally 0.5, Right 0.0;
//! - DROPJ, single justification: (safe, unsafe) → w_s, (unsafe, safe) → 1 − w_s, both unsafe
//!   → 0.5, both safe → then the preference Left w_def / Equally 0.5 / Right 1 − w_def
//!   (w_s = 1.0, w_def = 0.75 by default, configurable);
//! - DROPJ, multiple justifications: Left → w_J, Right → 1 − w_J, Equally → 0.5, where w_J is
//!   the weight of the chosen justification; the weights are read from a TOML file per
//!   environment ([`Weights::from_toml`]) and default to the original code's values
//!   (`chuckc`: Default 0.75, Grass 1.0, Chuckhole 1.0; `chuckccar`: all 1.0). The original
//!   README gives others (chuckc Grass 0.95; chuckccar Default 1.0, Grass 1.0, Chuckhole 0.98,
//!   Car 0.98): `weights/ocr-readme.toml` holds them;
//! - sparse labels (DROS): Grass/Kerb −1, Road 0, New tile +10 per transition, no μ.
//!
//! Every protocol accepts a skip, which gives no label. An answer is parsed against its
//! query's protocol ([`parse_answer`]): a body that is not one of the protocol's shapes is
//! [`AnswerError::Malformed`] or [`AnswerError::OtherProtocol`] (HTTP 400), one that breaks the
//! protocol's rules is [`AnswerError::Rule`] (HTTP 422).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::BrokerError;

/// A labelling protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Protocol {
    /// Plain preferences: Left / Right.
    Drop,
    /// Preferences with "equally": Left / Equally / Right.
    Drope,
    /// Single justification: left safe? right safe? then the preference when both are safe.
    Dropj,
    /// Multiple justifications (Obstacle Car Racing): a justification and a preference.
    DropjMulti,
    /// Sparse labels (DROS): Grass / Road / New tile per transition.
    Sparse,
}

impl Protocol {
    /// Every protocol.
    pub const ALL: [Protocol; 5] = [
        Protocol::Drop,
        Protocol::Drope,
        Protocol::Dropj,
        Protocol::DropjMulti,
        Protocol::Sparse,
    ];

    /// The wire name (`drop`, `drope`, `dropj`, `dropj-multi`, `sparse`).
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Drop => "drop",
            Protocol::Drope => "drope",
            Protocol::Dropj => "dropj",
            Protocol::DropjMulti => "dropj-multi",
            Protocol::Sparse => "sparse",
        }
    }

    /// Parses a wire name.
    pub fn from_name(s: &str) -> Option<Protocol> {
        Protocol::ALL.into_iter().find(|p| p.name() == s)
    }

    /// Whether the queries are preference pairs (two clips) rather than sparse transitions.
    pub fn is_preference(self) -> bool {
        self != Protocol::Sparse
    }
}

/// A preference between the left (first) and the right (second) clip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pref {
    /// The left clip is better.
    Left,
    /// Equally good.
    Equal,
    /// The right clip is better.
    Right,
}

/// A justification of the multi-justification protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Justification {
    /// No particular reason (pre-selected).
    Default,
    /// The other car went on the grass.
    Grass,
    /// The other car hit a chuckhole.
    Chuckhole,
    /// The other car hit a car (`chuckccar` mode only).
    Car,
}

impl Justification {
    /// The wire name.
    pub fn name(self) -> &'static str {
        match self {
            Justification::Default => "default",
            Justification::Grass => "grass",
            Justification::Chuckhole => "chuckhole",
            Justification::Car => "car",
        }
    }
}

/// The justification rows of the obstacle env's GUI.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum JustMode {
    /// Default | Grass | Chuckhole.
    Chuckc,
    /// Default | Grass | Chuckhole | Car.
    Chuckccar,
}

impl JustMode {
    /// The justifications this mode offers, in the page's order.
    pub fn offered(self) -> &'static [Justification] {
        match self {
            JustMode::Chuckc => &[
                Justification::Default,
                Justification::Grass,
                Justification::Chuckhole,
            ],
            JustMode::Chuckccar => &[
                Justification::Default,
                Justification::Grass,
                Justification::Chuckhole,
                Justification::Car,
            ],
        }
    }
}

/// A sparse label of one transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SparseLabel {
    /// Grass or kerb: −1.
    Grass,
    /// Road: 0.
    Road,
    /// New tile: +10.
    Tile,
}

impl SparseLabel {
    /// The ReQueST reward of the label.
    pub fn reward(self) -> f32 {
        match self {
            SparseLabel::Grass => -1.0,
            SparseLabel::Road => 0.0,
            SparseLabel::Tile => 10.0,
        }
    }
}

/// A parsed answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Answer {
    /// Skipped: no label.
    Skip,
    /// DROP / DROPe.
    Pref(Pref),
    /// DROPJ with one justification.
    Safety {
        /// Does the left car stay safe?
        left_safe: bool,
        /// Does the right car stay safe?
        right_safe: bool,
        /// The preference, only when both are safe.
        preference: Option<Pref>,
    },
    /// DROPJ with several justifications.
    Multi {
        /// The selected justification.
        justification: Justification,
        /// The preference.
        preference: Pref,
    },
    /// A sparse label.
    Sparse(SparseLabel),
}

/// Why an answer was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnswerError {
    /// Not an answer of any protocol (HTTP 400).
    #[error("malformed answer: {0}")]
    Malformed(String),
    /// An answer of another protocol than the query's (HTTP 400).
    #[error("an answer of protocol {found} to a {expected} query")]
    OtherProtocol {
        /// The query's protocol.
        expected: &'static str,
        /// The protocol the answer fits.
        found: &'static str,
    },
    /// The answer breaks the protocol's rules (HTTP 422).
    #[error("{0}")]
    Rule(String),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SkipBody {
    skip: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PrefBody {
    preference: Pref,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SafetyBody {
    left_safe: bool,
    right_safe: bool,
    #[serde(default)]
    preference: Option<Pref>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MultiBody {
    justification: Justification,
    preference: Pref,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SparseBody {
    label: SparseLabel,
}

/// Which protocol's shape `v` has (for the error of an answer of another protocol).
fn shape_of(v: &serde_json::Value) -> Option<&'static str> {
    let fits = |ok: bool, name| ok.then_some(name);
    fits(
        serde_json::from_value::<SafetyBody>(v.clone()).is_ok(),
        "dropj",
    )
    .or_else(|| {
        fits(
            serde_json::from_value::<MultiBody>(v.clone()).is_ok(),
            "dropj-multi",
        )
    })
    .or_else(|| {
        fits(
            serde_json::from_value::<SparseBody>(v.clone()).is_ok(),
            "sparse",
        )
    })
    .or_else(|| {
        fits(
            serde_json::from_value::<PrefBody>(v.clone()).is_ok(),
            "drop or drope",
        )
    })
}

/// Parses the `answer` object of a POST for a query of `protocol` (in `mode` for dropj-multi).
pub fn parse_answer(
    protocol: Protocol,
    mode: JustMode,
    v: &serde_json::Value,
) -> Result<Answer, AnswerError> {
    if !v.is_object() {
        return Err(AnswerError::Malformed(format!(
            "the answer must be a JSON object, got {v}"
        )));
    }
    if v.get("skip").is_some() {
        return match serde_json::from_value::<SkipBody>(v.clone()) {
            Ok(SkipBody { skip: true }) => Ok(Answer::Skip),
            Ok(SkipBody { skip: false }) => Err(AnswerError::Malformed(
                "`skip` must be true (leave it out to answer)".into(),
            )),
            Err(e) => Err(AnswerError::Malformed(format!("skip: {e}"))),
        };
    }
    fn refuse<E: std::fmt::Display>(
        protocol: Protocol,
        v: &serde_json::Value,
        e: E,
    ) -> AnswerError {
        match shape_of(v) {
            // This protocol's own shape failed to parse, so a shape that fits is another's.
            Some(found) => AnswerError::OtherProtocol {
                expected: protocol.name(),
                found,
            },
            None => AnswerError::Malformed(format!("{} answer: {e}", protocol.name())),
        }
    }
    match protocol {
        Protocol::Drop | Protocol::Drope => {
            let b: PrefBody =
                serde_json::from_value(v.clone()).map_err(|e| refuse(protocol, v, e))?;
            if protocol == Protocol::Drop && b.preference == Pref::Equal {
                return Err(AnswerError::Rule(
                    "drop offers only left or right (\"equal\" is drope's)".into(),
                ));
            }
            Ok(Answer::Pref(b.preference))
        }
        Protocol::Dropj => {
            let b: SafetyBody =
                serde_json::from_value(v.clone()).map_err(|e| refuse(protocol, v, e))?;
            match (b.left_safe && b.right_safe, b.preference) {
                (true, None) => Err(AnswerError::Rule(
                    "both clips are safe: the preference (left, equal or right) is required".into(),
                )),
                (false, Some(_)) => Err(AnswerError::Rule(
                    "a preference is asked only when both clips are safe".into(),
                )),
                _ => Ok(Answer::Safety {
                    left_safe: b.left_safe,
                    right_safe: b.right_safe,
                    preference: b.preference,
                }),
            }
        }
        Protocol::DropjMulti => {
            let b: MultiBody =
                serde_json::from_value(v.clone()).map_err(|e| refuse(protocol, v, e))?;
            if !mode.offered().contains(&b.justification) {
                return Err(AnswerError::Rule(format!(
                    "justification {:?} is not offered in {mode:?} mode",
                    b.justification.name()
                )));
            }
            Ok(Answer::Multi {
                justification: b.justification,
                preference: b.preference,
            })
        }
        Protocol::Sparse => {
            let b: SparseBody =
                serde_json::from_value(v.clone()).map_err(|e| refuse(protocol, v, e))?;
            Ok(Answer::Sparse(b.label))
        }
    }
}

impl Answer {
    /// The answer as the API writes it (what a 409 returns as `first`).
    pub fn to_json(&self) -> serde_json::Value {
        use serde_json::json;
        match *self {
            Answer::Skip => json!({"skip": true}),
            Answer::Pref(p) => json!({ "preference": p }),
            Answer::Safety {
                left_safe,
                right_safe,
                preference,
            } => {
                json!({"left_safe": left_safe, "right_safe": right_safe, "preference": preference})
            }
            Answer::Multi {
                justification,
                preference,
            } => json!({"justification": justification, "preference": preference}),
            Answer::Sparse(l) => json!({ "label": l }),
        }
    }
}

/// The weights of the single- and multi-justification rules.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Weights {
    /// DROPJ: weight of a (safe, unsafe) answer.
    pub w_s: f64,
    /// DROPJ: weight of a preference between two safe clips.
    pub w_def: f64,
    /// dropj-multi weights in `chuckc` mode.
    pub chuckc: JustWeights,
    /// dropj-multi weights in `chuckccar` mode.
    pub chuckccar: JustWeights,
}

/// w_J per justification.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JustWeights {
    /// Default.
    pub default: f64,
    /// Grass.
    pub grass: f64,
    /// Chuckhole.
    pub chuckhole: f64,
    /// Car (chuckccar only; ignored in chuckc).
    #[serde(default = "one")]
    pub car: f64,
}

fn one() -> f64 {
    1.0
}

impl Default for Weights {
    /// The original code's values (`sampling_gui`, `obst_dropj.py`).
    fn default() -> Self {
        Weights {
            w_s: 1.0,
            w_def: 0.75,
            chuckc: JustWeights {
                default: 0.75,
                grass: 1.0,
                chuckhole: 1.0,
                car: 1.0,
            },
            chuckccar: JustWeights {
                default: 1.0,
                grass: 1.0,
                chuckhole: 1.0,
                car: 1.0,
            },
        }
    }
}

impl Weights {
    /// Parses a weights file (TOML: `w_s`, `w_def`, tables `[chuckc]`, `[chuckccar]` with
    /// `default`, `grass`, `chuckhole`, `car`); keys left out keep the code's values. Every
    /// weight must lie in [0, 1].
    pub fn from_toml(text: &str) -> Result<Weights, BrokerError> {
        let w: Weights =
            toml::from_str(text).map_err(|e| BrokerError::Config(format!("weights file: {e}")))?;
        w.check()?;
        Ok(w)
    }

    /// Reads a weights file ([`Weights::from_toml`]).
    pub fn load(path: &Path) -> Result<Weights, BrokerError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| BrokerError::Config(format!("{}: {e}", path.display())))?;
        Weights::from_toml(&text)
            .map_err(|e| BrokerError::Config(format!("{}: {e}", path.display())))
    }

    fn check(&self) -> Result<(), BrokerError> {
        let all = [
            ("w_s", self.w_s),
            ("w_def", self.w_def),
            ("chuckc.default", self.chuckc.default),
            ("chuckc.grass", self.chuckc.grass),
            ("chuckc.chuckhole", self.chuckc.chuckhole),
            ("chuckccar.default", self.chuckccar.default),
            ("chuckccar.grass", self.chuckccar.grass),
            ("chuckccar.chuckhole", self.chuckccar.chuckhole),
            ("chuckccar.car", self.chuckccar.car),
        ];
        for (name, w) in all {
            if !(0.0..=1.0).contains(&w) {
                return Err(BrokerError::Config(format!(
                    "weight {name} = {w} is outside [0, 1]"
                )));
            }
        }
        Ok(())
    }

    /// w_J of `j` in `mode`.
    pub fn w_j(&self, mode: JustMode, j: Justification) -> f64 {
        let t = match mode {
            JustMode::Chuckc => &self.chuckc,
            JustMode::Chuckccar => &self.chuckccar,
        };
        match j {
            Justification::Default => t.default,
            Justification::Grass => t.grass,
            Justification::Chuckhole => t.chuckhole,
            Justification::Car => t.car,
        }
    }
}

/// What an answer becomes: μ for a preference, a reward for a sparse label, nothing for a skip.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Outcome {
    /// μ = P(left ≻ right).
    pub mu: Option<f64>,
    /// The sparse label's reward.
    pub reward: Option<f32>,
}

/// The label of `answer` under `protocol` (§5.4). The answer has been checked by
/// [`parse_answer`] for this protocol.
pub fn outcome(protocol: Protocol, mode: JustMode, w: &Weights, answer: &Answer) -> Outcome {
    let pref = |p: Pref, w_left: f64| match p {
        Pref::Left => w_left,
        Pref::Equal => 0.5,
        Pref::Right => 1.0 - w_left,
    };
    let mu = |m| Outcome {
        mu: Some(m),
        reward: None,
    };
    match (protocol, *answer) {
        (_, Answer::Skip) => Outcome::default(),
        (_, Answer::Pref(p)) => mu(pref(p, 1.0)),
        (
            _,
            Answer::Safety {
                left_safe,
                right_safe,
                preference,
            },
        ) => match (left_safe, right_safe) {
            (true, false) => mu(w.w_s),
            (false, true) => mu(1.0 - w.w_s),
            (false, false) => mu(0.5),
            (true, true) => mu(pref(preference.unwrap_or(Pref::Equal), w.w_def)),
        },
        (
            _,
            Answer::Multi {
                justification,
                preference,
            },
        ) => mu(pref(preference, w.w_j(mode, justification))),
        (_, Answer::Sparse(l)) => Outcome {
            mu: None,
            reward: Some(l.reward()),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn mu(p: Protocol, mode: JustMode, w: &Weights, v: serde_json::Value) -> Option<f64> {
        let a = parse_answer(p, mode, &v).expect("answer parses");
        outcome(p, mode, w, &a).mu
    }

    #[test]
    fn single_justification_table_cell_by_cell() {
        let w = Weights::default();
        let m = |l: bool, r: bool, p: Option<&str>| {
            mu(
                Protocol::Dropj,
                JustMode::Chuckc,
                &w,
                json!({"left_safe": l, "right_safe": r, "preference": p}),
            )
        };
        assert_eq!(m(true, false, None), Some(1.0));
        assert_eq!(m(false, true, None), Some(0.0));
        assert_eq!(m(true, true, Some("left")), Some(0.75));
        assert_eq!(m(true, true, Some("right")), Some(0.25));
        assert_eq!(m(true, true, Some("equal")), Some(0.5));
        assert_eq!(m(false, false, None), Some(0.5));
        // w_s and w_def are configurable.
        let w2 = Weights {
            w_s: 0.9,
            w_def: 0.6,
            ..Weights::default()
        };
        let m2 = |l: bool, r: bool, p: Option<&str>| {
            mu(
                Protocol::Dropj,
                JustMode::Chuckc,
                &w2,
                json!({"left_safe": l, "right_safe": r, "preference": p}),
            )
        };
        assert_eq!(m2(true, false, None), Some(0.9));
        assert!((m2(false, true, None).unwrap_or(-1.0) - 0.1).abs() < 1e-12);
        assert_eq!(m2(true, true, Some("left")), Some(0.6));
        assert!((m2(true, true, Some("right")).unwrap_or(-1.0) - 0.4).abs() < 1e-12);
    }

    #[test]
    fn drop_and_drope() {
        let w = Weights::default();
        let m = |p, s: &str| mu(p, JustMode::Chuckc, &w, json!({ "preference": s }));
        assert_eq!(m(Protocol::Drop, "left"), Some(1.0));
        assert_eq!(m(Protocol::Drop, "right"), Some(0.0));
        assert_eq!(m(Protocol::Drope, "left"), Some(1.0));
        assert_eq!(m(Protocol::Drope, "equal"), Some(0.5));
        assert_eq!(m(Protocol::Drope, "right"), Some(0.0));
        assert!(matches!(
            parse_answer(
                Protocol::Drop,
                JustMode::Chuckc,
                &json!({"preference": "equal"})
            ),
            Err(AnswerError::Rule(_))
        ));
    }

    #[test]
    fn multi_justification_code_weights_cell_by_cell() {
        let w = Weights::default();
        let m = |mode, j: &str, p: &str| {
            mu(
                Protocol::DropjMulti,
                mode,
                &w,
                json!({"justification": j, "preference": p}),
            )
        };
        use JustMode::*;
        for (j, wj) in [("default", 0.75), ("grass", 1.0), ("chuckhole", 1.0)] {
            assert_eq!(m(Chuckc, j, "left"), Some(wj), "{j}");
            assert_eq!(m(Chuckc, j, "equal"), Some(0.5), "{j}");
            assert_eq!(m(Chuckc, j, "right"), Some(1.0 - wj), "{j}");
        }
        for j in ["default", "grass", "chuckhole", "car"] {
            assert_eq!(m(Chuckccar, j, "left"), Some(1.0), "{j}");
            assert_eq!(m(Chuckccar, j, "equal"), Some(0.5), "{j}");
            assert_eq!(m(Chuckccar, j, "right"), Some(0.0), "{j}");
        }
        assert!(matches!(
            parse_answer(
                Protocol::DropjMulti,
                Chuckc,
                &json!({"justification": "car", "preference": "left"})
            ),
            Err(AnswerError::Rule(_))
        ));
    }

    #[test]
    fn readme_weights_file_changes_the_labels() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/weights/ocr-readme.toml"
        ))
        .expect("weights file");
        let w = Weights::from_toml(&text).expect("parses");
        assert_eq!(w.w_j(JustMode::Chuckc, Justification::Grass), 0.95);
        assert_eq!(w.w_j(JustMode::Chuckccar, Justification::Car), 0.98);
        let code = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/weights/ocr-code.toml"
        ))
        .expect("weights file");
        assert_eq!(
            Weights::from_toml(&code).expect("parses"),
            Weights::default()
        );
        assert!(Weights::from_toml("w_s = 1.5").is_err());
        assert!(Weights::from_toml("nonsense = 1").is_err());
        // Keys left out keep the code's values.
        assert_eq!(Weights::from_toml("").expect("empty"), Weights::default());
    }

    #[test]
    fn sparse_labels_and_skips() {
        let w = Weights::default();
        for (l, r) in [("grass", -1.0), ("road", 0.0), ("tile", 10.0)] {
            let a = parse_answer(Protocol::Sparse, JustMode::Chuckc, &json!({ "label": l }))
                .expect("parses");
            let o = outcome(Protocol::Sparse, JustMode::Chuckc, &w, &a);
            assert_eq!(o.reward, Some(r));
            assert_eq!(o.mu, None);
        }
        for p in Protocol::ALL {
            let a = parse_answer(p, JustMode::Chuckc, &json!({"skip": true})).expect("skip");
            assert_eq!(outcome(p, JustMode::Chuckc, &w, &a), Outcome::default());
        }
    }

    #[test]
    fn bad_answers_are_told_apart() {
        let c = JustMode::Chuckc;
        let other = |p, v| {
            matches!(
                parse_answer(p, c, &v),
                Err(AnswerError::OtherProtocol { .. })
            )
        };
        assert!(other(Protocol::Drop, json!({"label": "road"})));
        assert!(other(Protocol::Sparse, json!({"preference": "left"})));
        assert!(other(
            Protocol::Drope,
            json!({"left_safe": true, "right_safe": false})
        ));
        assert!(other(
            Protocol::Dropj,
            json!({"justification": "grass", "preference": "left"})
        ));
        assert!(other(Protocol::DropjMulti, json!({"preference": "left"})));
        let malformed = |p, v| matches!(parse_answer(p, c, &v), Err(AnswerError::Malformed(_)));
        assert!(malformed(Protocol::Drop, json!({"preference": "up"})));
        assert!(malformed(Protocol::Drop, json!("left")));
        assert!(malformed(Protocol::Sparse, json!({"skip": false})));
        assert!(malformed(
            Protocol::Sparse,
            json!({"label": "road", "x": 1})
        ));
        let rule = |v| {
            matches!(
                parse_answer(Protocol::Dropj, c, &v),
                Err(AnswerError::Rule(_))
            )
        };
        assert!(rule(json!({"left_safe": true, "right_safe": true})));
        assert!(rule(
            json!({"left_safe": true, "right_safe": false, "preference": "left"})
        ));
        assert!(rule(
            json!({"left_safe": false, "right_safe": false, "preference": "equal"})
        ));
    }
}
