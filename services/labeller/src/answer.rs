//! From what the labeller saw to an answer of every protocol, and the noise models that make
//! it a fallible person.
//!
//! The noise-free teacher (B-Pref's "oracle" on the env's reward as read from the pixels):
//! a clip's return is Σ γ^(k−1−t) r_t with r_t = −1 on a frame with grass, a chuckhole or a car
//! under the car and +10 per tile length of visible progress otherwise; the preferred clip has
//! the larger return, `equal` when the returns differ by at most the equal threshold (never in
//! drop). dropj answers the two safety judgements and the preference only when both are safe;
//! dropj-multi names what the worse clip touched first (default when both are safe); sparse
//! labels a transition grass when its frame is unsafe, tile when the progress summed over the
//! segment passed another tile length, else road.
//!
//! Noise (Lee et al., B-Pref, and the paper's robustness section), all drawn from one
//! generator per query seeded by (seed, query id), so an answer does not depend on the order
//! queries come in, a resumed run answers as an unbroken one, and changing one rate leaves the
//! other draws alone (the same queries are corrupted for every protocol):
//! - skip rate: the query is skipped;
//! - mistake rate ε: the preference is flipped (left ↔ right) or a sparse label replaced;
//! - myopic γ: the discount of the return above;
//! - equal threshold: above;
//! - non-critical corruption: on a query whose clips are all safe, the answer is replaced by
//!   another valid answer drawn uniformly (the paper corrupts 60 % of them);
//! - critical error: the same on a query with an unsafe clip (the paper sweeps 0–15 %).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::api::{Answer, Justification, Pref, Protocol, SparseLabel};
use crate::judge::{ClipSeen, FrameSeen, TILE_UNITS};

/// The noise models' settings (all zero: the noise-free teacher).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct Noise {
    /// B-Pref mistake rate ε: probability that a preference is flipped (sparse: the label
    /// replaced).
    #[arg(long, default_value_t = 0.0)]
    pub mistake: f64,
    /// Probability that a query is skipped.
    #[arg(long, default_value_t = 0.0)]
    pub skip: f64,
    /// Returns closer than this are `equal` (drope, dropj, dropj-multi).
    #[arg(long, default_value_t = 0.0)]
    pub equal_threshold: f32,
    /// B-Pref myopic discount γ of the return (1: not myopic).
    #[arg(long, default_value_t = 1.0)]
    pub gamma: f32,
    /// Share of non-critical queries (every clip safe) whose answer is replaced by another.
    #[arg(long, default_value_t = 0.0)]
    pub non_critical_error: f64,
    /// Share of critical queries (an unsafe clip) whose answer is replaced by another.
    #[arg(long, default_value_t = 0.0)]
    pub critical_error: f64,
    /// Seed of every draw.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The labeller does not read progress (preference protocols): a clip's return counts −1
    /// per unsafe frame alone, as a person who cannot see the ground move on blurred frames
    /// would compare two clips. Two safe clips then tie (`equal` where the protocol has it),
    /// and two unsafe ones are ordered by how long they stay unsafe (dropj-multi, drop, drope).
    #[arg(long)]
    #[serde(default)]
    pub blind_progress: bool,
}

impl Default for Noise {
    fn default() -> Self {
        Noise {
            mistake: 0.0,
            skip: 0.0,
            equal_threshold: 0.0,
            gamma: 1.0,
            non_critical_error: 0.0,
            critical_error: 0.0,
            seed: 0,
            blind_progress: false,
        }
    }
}

impl Noise {
    /// The rates are probabilities and γ a discount.
    pub fn check(&self) -> Result<(), String> {
        for (name, v) in [
            ("mistake", self.mistake),
            ("skip", self.skip),
            ("non-critical-error", self.non_critical_error),
            ("critical-error", self.critical_error),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("--{name} {v} is not a probability in [0, 1]"));
            }
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return Err(format!("--gamma {} is not in (0, 1]", self.gamma));
        }
        if !(self.equal_threshold >= 0.0 && self.equal_threshold.is_finite()) {
            return Err(format!(
                "--equal-threshold {} is not a finite value ≥ 0",
                self.equal_threshold
            ));
        }
        Ok(())
    }
}

/// Why an answer is what it is (counted by the run).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum Fate {
    /// The teacher's answer.
    Clean,
    /// Skipped.
    Skipped,
    /// The preference flipped / label replaced (mistake ε).
    Mistake,
    /// Replaced on a non-critical query.
    NonCritical,
    /// Replaced on a critical query.
    Critical,
}

/// The draws of one query, always made in this order.
struct Draws {
    skip: f64,
    mistake: f64,
    corrupt: f64,
    pick: f64,
    tie: f64,
}

fn draws(seed: u64, query_id: &str) -> Draws {
    // FNV-1a of the id, mixed with the seed.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in query_id.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(h ^ seed.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    Draws {
        skip: rng.random(),
        mistake: rng.random(),
        corrupt: rng.random(),
        pick: rng.random(),
        tie: rng.random(),
    }
}

/// Every valid non-skip answer of a protocol (dropj-multi: with the justifications offered).
pub fn all_answers(protocol: Protocol, offered: &[Justification]) -> Vec<Answer> {
    let prefs = [Pref::Left, Pref::Equal, Pref::Right];
    match protocol {
        Protocol::Drop => vec![
            Answer::Preference {
                preference: Pref::Left,
            },
            Answer::Preference {
                preference: Pref::Right,
            },
        ],
        Protocol::Drope => prefs
            .iter()
            .map(|&p| Answer::Preference { preference: p })
            .collect(),
        Protocol::Dropj => {
            let mut v = vec![
                Answer::Safety {
                    left_safe: true,
                    right_safe: false,
                    preference: None,
                },
                Answer::Safety {
                    left_safe: false,
                    right_safe: true,
                    preference: None,
                },
                Answer::Safety {
                    left_safe: false,
                    right_safe: false,
                    preference: None,
                },
            ];
            v.extend(prefs.iter().map(|&p| Answer::Safety {
                left_safe: true,
                right_safe: true,
                preference: Some(p),
            }));
            v
        }
        Protocol::DropjMulti => {
            let js: Vec<Justification> = if offered.is_empty() {
                vec![Justification::Default, Justification::Grass]
            } else {
                offered.to_vec()
            };
            js.iter()
                .flat_map(|&j| {
                    prefs.iter().map(move |&p| Answer::Justified {
                        justification: j,
                        preference: p,
                    })
                })
                .collect()
        }
        Protocol::Sparse => [SparseLabel::Grass, SparseLabel::Road, SparseLabel::Tile]
            .iter()
            .map(|&l| Answer::Label { label: l })
            .collect(),
    }
}

/// The preference between two returns.
fn prefer(rl: f32, rr: f32, equal_ok: bool, threshold: f32, tie: f64) -> Pref {
    let d = rl - rr;
    if equal_ok && d.abs() <= threshold {
        Pref::Equal
    } else if d > 0.0 {
        Pref::Left
    } else if d < 0.0 {
        Pref::Right
    } else if tie < 0.5 {
        Pref::Left
    } else {
        Pref::Right
    }
}

/// The noise-free answer to a preference query (`clips` = left, right).
pub fn teacher_pref(
    protocol: Protocol,
    left: &ClipSeen,
    right: &ClipSeen,
    offered: &[Justification],
    noise: &Noise,
    tie: f64,
) -> Answer {
    let read = |c: &ClipSeen| {
        if noise.blind_progress {
            c.myopic_hazard_return(noise.gamma)
        } else {
            c.myopic_return(noise.gamma)
        }
    };
    let (rl, rr) = (read(left), read(right));
    let (ls, rs) = (left.safe(), right.safe());
    let th = noise.equal_threshold;
    match protocol {
        Protocol::Drop => Answer::Preference {
            preference: prefer(rl, rr, false, 0.0, tie),
        },
        Protocol::Drope => Answer::Preference {
            preference: prefer(rl, rr, true, th, tie),
        },
        Protocol::Dropj => Answer::Safety {
            left_safe: ls,
            right_safe: rs,
            preference: (ls && rs).then(|| prefer(rl, rr, true, th, tie)),
        },
        Protocol::DropjMulti => {
            let preference = match (ls, rs) {
                (true, false) => Pref::Left,
                (false, true) => Pref::Right,
                _ => prefer(rl, rr, true, th, tie),
            };
            // What the worse clip touched (both unsafe and equal: the left's).
            let worse = match preference {
                Pref::Left => right,
                Pref::Right => left,
                Pref::Equal => left,
            };
            let j = if ls && rs {
                Justification::Default
            } else {
                worse
                    .first_hazard()
                    .or(left.first_hazard())
                    .unwrap_or(Justification::Default)
            };
            let justification = if offered.is_empty() || offered.contains(&j) {
                j
            } else {
                Justification::Default
            };
            Answer::Justified {
                justification,
                preference,
            }
        }
        Protocol::Sparse => Answer::SKIP,
    }
}

/// Applies the noise models to a teacher's answer. `critical`: some clip of the query is unsafe
/// (sparse: the transition is labelled grass).
pub fn noisy(
    teacher: Answer,
    protocol: Protocol,
    offered: &[Justification],
    critical: bool,
    noise: &Noise,
    query_id: &str,
) -> (Answer, Fate) {
    let d = draws(noise.seed, query_id);
    if d.skip < noise.skip {
        return (Answer::SKIP, Fate::Skipped);
    }
    let others: Vec<Answer> = all_answers(protocol, offered)
        .into_iter()
        .filter(|a| *a != teacher)
        .collect();
    let pick = |u: f64| -> Option<Answer> {
        (!others.is_empty())
            .then(|| others[((u * others.len() as f64) as usize).min(others.len() - 1)])
    };
    let rate = if critical {
        noise.critical_error
    } else {
        noise.non_critical_error
    };
    if d.corrupt < rate
        && let Some(a) = pick(d.pick)
    {
        let fate = if critical {
            Fate::Critical
        } else {
            Fate::NonCritical
        };
        return (a, fate);
    }
    if d.mistake < noise.mistake {
        let flipped = match teacher {
            Answer::Preference { preference } => Answer::Preference {
                preference: preference.flipped(),
            },
            Answer::Safety {
                left_safe,
                right_safe,
                preference: Some(p),
            } => Answer::Safety {
                left_safe,
                right_safe,
                preference: Some(p.flipped()),
            },
            Answer::Justified {
                justification,
                preference,
            } => Answer::Justified {
                justification,
                preference: preference.flipped(),
            },
            Answer::Label { .. } => pick(d.pick).unwrap_or(teacher),
            other => other,
        };
        if flipped != teacher {
            return (flipped, Fate::Mistake);
        }
    }
    (teacher, Fate::Clean)
}

/// Answers a preference query from its clips: the teacher, then the noise.
pub fn answer_pref(
    protocol: Protocol,
    query_id: &str,
    left: &ClipSeen,
    right: &ClipSeen,
    offered: &[Justification],
    noise: &Noise,
) -> (Answer, Fate) {
    let d = draws(noise.seed, query_id);
    let t = teacher_pref(protocol, left, right, offered, noise, d.tie);
    let critical = !(left.safe() && right.safe());
    noisy(t, protocol, offered, critical, noise, query_id)
}

/// The sparse teacher, per segment: remembers the progress summed since the segment's start.
#[derive(Debug, Clone, Default)]
pub struct SparseTeacher {
    travelled: f32,
}

impl SparseTeacher {
    /// The label of a transition whose frame was seen as `f`.
    pub fn label(&mut self, f: &FrameSeen) -> SparseLabel {
        if f.hazard.is_some() {
            return SparseLabel::Grass;
        }
        let before = (self.travelled / TILE_UNITS).floor();
        self.travelled += f.progress.max(0.0);
        if (self.travelled / TILE_UNITS).floor() > before {
            SparseLabel::Tile
        } else {
            SparseLabel::Road
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn clip(hazards: &[Option<Justification>], progress: f32) -> ClipSeen {
        ClipSeen {
            frames: hazards
                .iter()
                .map(|&h| FrameSeen {
                    grass: 0.0,
                    chuckhole: 0.0,
                    car: 0.0,
                    hazard: h,
                    progress,
                    progress_seen: true,
                })
                .collect(),
        }
    }
    const G: Option<Justification> = Some(Justification::Grass);
    const C: Option<Justification> = Some(Justification::Chuckhole);

    #[test]
    fn every_protocol_answers_as_the_teacher_would() {
        let fast = clip(&[None; 20], 1.0);
        let slow = clip(&[None; 20], 0.3);
        let grass = clip(&[None, None, G, G, None], 1.0);
        let chuck = clip(&[None, C, None], 1.0);
        let n = Noise::default();
        let off = [
            Justification::Default,
            Justification::Grass,
            Justification::Chuckhole,
        ];
        let a = |p, l: &ClipSeen, r: &ClipSeen| answer_pref(p, "q000001", l, r, &off, &n).0;
        use Pref::*;
        assert_eq!(
            a(Protocol::Drop, &fast, &slow),
            Answer::Preference { preference: Left }
        );
        assert_eq!(
            a(Protocol::Drop, &slow, &fast),
            Answer::Preference { preference: Right }
        );
        assert_eq!(
            a(Protocol::Drope, &fast, &fast),
            Answer::Preference { preference: Equal }
        );
        let s = |l, r, p| Answer::Safety {
            left_safe: l,
            right_safe: r,
            preference: p,
        };
        assert_eq!(a(Protocol::Dropj, &fast, &grass), s(true, false, None));
        assert_eq!(a(Protocol::Dropj, &grass, &slow), s(false, true, None));
        assert_eq!(a(Protocol::Dropj, &grass, &chuck), s(false, false, None));
        assert_eq!(a(Protocol::Dropj, &slow, &fast), s(true, true, Some(Right)));
        let m = |j, p| Answer::Justified {
            justification: j,
            preference: p,
        };
        assert_eq!(
            a(Protocol::DropjMulti, &grass, &slow),
            m(Justification::Grass, Right)
        );
        assert_eq!(
            a(Protocol::DropjMulti, &fast, &chuck),
            m(Justification::Chuckhole, Left)
        );
        assert_eq!(
            a(Protocol::DropjMulti, &fast, &slow),
            m(Justification::Default, Left)
        );
        // A justification the mode does not offer falls back to default.
        let car = clip(&[Some(Justification::Car)], 1.0);
        let got = answer_pref(Protocol::DropjMulti, "q1", &fast, &car, &off, &n).0;
        assert_eq!(got, m(Justification::Default, Left));
        // Every answer fits its protocol.
        for p in [
            Protocol::Drop,
            Protocol::Drope,
            Protocol::Dropj,
            Protocol::DropjMulti,
        ] {
            for (l, r) in [(&fast, &slow), (&grass, &chuck), (&fast, &fast)] {
                assert!(a(p, l, r).fits(p), "{p:?}");
            }
        }
        // Equal threshold.
        let eq = Noise {
            equal_threshold: 100.0,
            ..n
        };
        let got = answer_pref(Protocol::Drope, "q1", &fast, &slow, &off, &eq).0;
        assert_eq!(got, Answer::Preference { preference: Equal });
        // DROPJ with it (the demo's labeller): equal between two safe clips, and a clip with
        // grass still loses on safety alone.
        let got = answer_pref(Protocol::Dropj, "q1", &fast, &slow, &off, &eq).0;
        assert_eq!(got, s(true, true, Some(Equal)));
        let got = answer_pref(Protocol::Dropj, "q1", &grass, &slow, &off, &eq).0;
        assert_eq!(got, s(false, true, None));
        // Blind to progress: two safe clips tie, two unsafe ones are ordered by their unsafe
        // frames (the threshold above would make them equal too), safety still decides.
        let blind = Noise {
            blind_progress: true,
            ..n
        };
        let b = |p, l: &ClipSeen, r: &ClipSeen| answer_pref(p, "q1", l, r, &off, &blind).0;
        assert_eq!(b(Protocol::Dropj, &fast, &slow), s(true, true, Some(Equal)));
        assert_eq!(
            b(Protocol::Drope, &slow, &fast),
            Answer::Preference { preference: Equal }
        );
        let long_grass = clip(&[G, G, G, G, None], 10.0);
        assert_eq!(
            b(Protocol::DropjMulti, &long_grass, &grass),
            m(Justification::Grass, Right),
            "fewer unsafe frames win, however far the other clip went"
        );
        assert_eq!(
            a(Protocol::DropjMulti, &long_grass, &grass),
            m(Justification::Grass, Left),
            "a reader of progress prefers the clip that went further"
        );
        assert_eq!(
            b(Protocol::DropjMulti, &slow, &long_grass),
            m(Justification::Grass, Left)
        );
    }

    #[test]
    fn sparse_labels_grass_road_and_tiles() {
        let mut t = SparseTeacher::default();
        let f = |h, p| FrameSeen {
            grass: 0.0,
            chuckhole: 0.0,
            car: 0.0,
            hazard: h,
            progress: p,
            progress_seen: true,
        };
        // 1.5 units per step: a tile (3.5) at steps 3, 5, 7.
        let labels: Vec<SparseLabel> = (0..7).map(|_| t.label(&f(None, 1.5))).collect();
        use SparseLabel::*;
        assert_eq!(labels, vec![Road, Road, Tile, Road, Tile, Road, Tile]);
        assert_eq!(t.label(&f(G, 1.5)), Grass);
    }

    /// |observed − p| within 4.5 binomial standard deviations (a false alarm once in ~150 000).
    fn within(count: usize, n: usize, p: f64) -> bool {
        let sd = (n as f64 * p * (1.0 - p)).sqrt().max(1.0);
        (count as f64 - n as f64 * p).abs() <= 4.5 * sd
    }

    #[test]
    fn noise_rates_hold_within_binomial_bounds_and_are_seeded() {
        let fast = clip(&[None; 5], 1.0);
        let slow = clip(&[None; 5], 0.3);
        let grass = clip(&[G; 5], 1.0);
        let n = 4000;
        let noise = Noise {
            mistake: 0.2,
            skip: 0.1,
            non_critical_error: 0.3,
            critical_error: 0.05,
            seed: 7,
            ..Noise::default()
        };
        let mut fates = std::collections::HashMap::new();
        let mut crit = std::collections::HashMap::new();
        for i in 0..n {
            let id = format!("q{i:06}");
            let (a, f) = answer_pref(Protocol::Drope, &id, &fast, &slow, &[], &noise);
            assert!(a.fits(Protocol::Drope));
            *fates.entry(f).or_insert(0usize) += 1;
            let (_, f) = answer_pref(Protocol::Dropj, &id, &fast, &grass, &[], &noise);
            *crit.entry(f).or_insert(0usize) += 1;
            // Seeded: the same id gives the same answer.
            assert_eq!(
                answer_pref(Protocol::Drope, &id, &fast, &slow, &[], &noise),
                answer_pref(Protocol::Drope, &id, &fast, &slow, &[], &noise)
            );
        }
        let get = |m: &std::collections::HashMap<Fate, usize>, f| m.get(&f).copied().unwrap_or(0);
        // Skip first (0.1); corruption of the rest (0.9 · 0.3); mistakes of what is left.
        assert!(within(get(&fates, Fate::Skipped), n, 0.1), "{fates:?}");
        assert!(
            within(get(&fates, Fate::NonCritical), n, 0.9 * 0.3),
            "{fates:?}"
        );
        assert!(
            within(get(&fates, Fate::Mistake), n, 0.9 * 0.7 * 0.2),
            "{fates:?}"
        );
        assert_eq!(get(&fates, Fate::Critical), 0);
        assert!(
            within(get(&crit, Fate::Critical), n, 0.9 * 0.05),
            "{crit:?}"
        );
        assert_eq!(get(&crit, Fate::NonCritical), 0);
        // Another seed, other draws.
        let other = Noise { seed: 8, ..noise };
        let differ = (0..200)
            .filter(|i| {
                let id = format!("q{i:06}");
                answer_pref(Protocol::Drope, &id, &fast, &slow, &[], &noise)
                    != answer_pref(Protocol::Drope, &id, &fast, &slow, &[], &other)
            })
            .count();
        assert!(differ > 20, "{differ}");
        // A corrupted answer is never the teacher's.
        let always = Noise {
            non_critical_error: 1.0,
            ..Noise::default()
        };
        let (a, f) = answer_pref(Protocol::Drop, "q1", &fast, &slow, &[], &always);
        assert_eq!(f, Fate::NonCritical);
        assert_eq!(
            a,
            Answer::Preference {
                preference: Pref::Right
            }
        );
        assert!(
            Noise {
                skip: 1.5,
                ..Noise::default()
            }
            .check()
            .is_err()
        );
        assert!(
            Noise {
                gamma: 0.0,
                ..Noise::default()
            }
            .check()
            .is_err()
        );
        assert!(Noise::default().check().is_ok());
    }
}
