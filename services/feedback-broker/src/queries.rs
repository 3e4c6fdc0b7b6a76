//! Queries from dataset D (§5.1 of the reference).
//!
//! - Preference pairs: `n` pairs of segments of k = 20 steps; each side draws its episode
//!   independently and with replacement (both sides may come from the same episode) and its
//!   start uniformly in {0, …, L − k − 1} (L = 1000: U{0..979}); seeded (ChaCha8). A row of a
//!   segment is the state s_t and the action a_t taken in it.
//! - Sparse labels (DROS): `segments` segments of 50 states with a uniform episode and a start in
//!   {0, …, L − 50 − 1} (U{0..949}); each segment gives one query per transition t = 1 … 49 (the
//!   frame of s_t, the action a_{t−1}).
//!
//! Episodes of another length than `episode_steps` (1000 in the paper, configurable) are not
//! drawn from and are reported. The choice of pairs is pluggable ([`SelectionRule`]):
//! [`Uniform`] is the paper's; [`Disagreement`] draws `oversample`× as many uniform candidates
//! and keeps the ones a scorer (for instance the reward ensemble's disagreement, once a reward
//! model version is published) ranks highest.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::BrokerError;
use crate::protocol::Protocol;

/// A run of consecutive steps of one episode of D.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Segment {
    /// The D file (name within the D directory, e.g. `dream-00003.mcap`).
    pub file: String,
    /// The episode number of that file.
    pub episode: u64,
    /// First step.
    pub start: usize,
    /// Steps (states) in the segment.
    pub len: usize,
}

/// One query: the segments it shows and, for a sparse query, the transition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuerySpec {
    /// `q<6 digits>` for preferences, `s<5 digits>-t<2 digits>` for sparse transitions.
    pub id: String,
    /// The protocol the query is asked in.
    pub protocol: Protocol,
    /// Two segments (left, right) for a preference; one 50-state segment for sparse.
    pub segments: Vec<Segment>,
    /// Sparse: the transition t (1 … len − 1) of the segment; the frame shown is s_t.
    pub t: Option<usize>,
    /// The raw actions shown with each clip (a_t per frame of a preference clip; a_{t−1} for
    /// a sparse one), read from D when the query set is made, so a query can be shown even
    /// when its D file has gone.
    #[serde(default)]
    pub actions: Vec<Vec<[f32; 3]>>,
}

/// An episode of D that queries may be drawn from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpisodeInfo {
    /// File name within the D directory.
    pub file: String,
    /// Its episode number.
    pub episode: u64,
    /// Steps L (actions; the episode holds L + 1 states).
    pub steps: usize,
}

/// Sizes of the query set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sizes {
    /// Preference pairs (the study: 600; the code passes 400).
    pub pairs: usize,
    /// Segment length k of a preference clip.
    pub k: usize,
    /// Sparse segments (DROS: 90).
    pub sparse_segments: usize,
    /// States per sparse segment (50: 49 labelled transitions).
    pub sparse_len: usize,
    /// The episode length L drawn from; others are not used.
    pub episode_steps: usize,
}

impl Default for Sizes {
    fn default() -> Self {
        Sizes {
            pairs: 600,
            k: 20,
            sparse_segments: 90,
            sparse_len: 50,
            episode_steps: 1000,
        }
    }
}

/// How candidate pairs become the queries asked.
pub trait SelectionRule {
    /// The rule's name (stored with the query set).
    fn name(&self) -> String;
    /// How many uniform candidates to draw per query asked.
    fn oversample(&self) -> usize {
        1
    }
    /// Picks `n` of `candidates` (drawn uniformly, `oversample() · n` of them), in the order
    /// they are asked.
    fn choose(&self, candidates: Vec<[Segment; 2]>, n: usize) -> Vec<[Segment; 2]>;
}

/// The paper's rule: the uniform draws as they come.
#[derive(Debug, Clone, Copy, Default)]
pub struct Uniform;

impl SelectionRule for Uniform {
    fn name(&self) -> String {
        "uniform".into()
    }
    fn choose(&self, mut candidates: Vec<[Segment; 2]>, n: usize) -> Vec<[Segment; 2]> {
        candidates.truncate(n);
        candidates
    }
}

/// Beyond the paper: rank `oversample · n` uniform candidates by a score (the reward ensemble's
/// disagreement on the pair, higher first; ties keep the draw order) and keep the top `n`.
pub struct Disagreement<F: Fn(&[Segment; 2]) -> f64> {
    /// Candidates drawn per query asked (≥ 1).
    pub oversample: usize,
    /// The score of a pair.
    pub score: F,
}

impl<F: Fn(&[Segment; 2]) -> f64> SelectionRule for Disagreement<F> {
    fn name(&self) -> String {
        format!("disagreement(x{})", self.oversample)
    }
    fn oversample(&self) -> usize {
        self.oversample.max(1)
    }
    fn choose(&self, candidates: Vec<[Segment; 2]>, n: usize) -> Vec<[Segment; 2]> {
        let mut scored: Vec<(f64, usize, [Segment; 2])> = candidates
            .into_iter()
            .enumerate()
            .map(|(i, c)| {
                let s = (self.score)(&c);
                (if s.is_nan() { f64::NEG_INFINITY } else { s }, i, c)
            })
            .collect();
        scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        scored.into_iter().take(n).map(|(_, _, c)| c).collect()
    }
}

/// The episodes of `episodes` that have exactly `sizes.episode_steps` steps, and why others
/// were left out.
pub fn usable(episodes: &[EpisodeInfo], sizes: &Sizes) -> (Vec<EpisodeInfo>, Vec<String>) {
    let mut ok = Vec::new();
    let mut out = Vec::new();
    for e in episodes {
        if e.steps == sizes.episode_steps {
            ok.push(e.clone());
        } else {
            out.push(format!(
                "{}: {} steps, queries are drawn from episodes of {} steps",
                e.file, e.steps, sizes.episode_steps
            ));
        }
    }
    (ok, out)
}

fn check(episodes: &[EpisodeInfo], sizes: &Sizes, len: usize) -> Result<(), BrokerError> {
    if episodes.is_empty() {
        return Err(BrokerError::Config(format!(
            "no episode of D has {} steps (set the episode length to D's)",
            sizes.episode_steps
        )));
    }
    if len == 0 || len >= sizes.episode_steps {
        return Err(BrokerError::Config(format!(
            "a segment of {len} steps does not fit episodes of {} steps",
            sizes.episode_steps
        )));
    }
    Ok(())
}

/// The preference queries of `protocol` from `episodes` (all of `sizes.episode_steps` steps:
/// pass them through [`usable`]).
pub fn preference_queries(
    episodes: &[EpisodeInfo],
    sizes: &Sizes,
    protocol: Protocol,
    rule: &dyn SelectionRule,
    seed: u64,
) -> Result<Vec<QuerySpec>, BrokerError> {
    check(episodes, sizes, sizes.k)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let m = sizes.pairs * rule.oversample();
    let starts = sizes.episode_steps - sizes.k;
    let seg = |rng: &mut ChaCha8Rng| {
        let e = &episodes[rng.random_range(0..episodes.len())];
        Segment {
            file: e.file.clone(),
            episode: e.episode,
            start: rng.random_range(0..starts),
            len: sizes.k,
        }
    };
    // Side 1 for every candidate, then side 2: the two sides are independent draws.
    let left: Vec<Segment> = (0..m).map(|_| seg(&mut rng)).collect();
    let right: Vec<Segment> = (0..m).map(|_| seg(&mut rng)).collect();
    let candidates: Vec<[Segment; 2]> = left.into_iter().zip(right).map(|(a, b)| [a, b]).collect();
    Ok(rule
        .choose(candidates, sizes.pairs)
        .into_iter()
        .enumerate()
        .map(|(i, [a, b])| QuerySpec {
            id: format!("q{i:06}"),
            protocol,
            segments: vec![a, b],
            t: None,
            actions: Vec::new(),
        })
        .collect())
}

/// The sparse queries: one per transition t = 1 … len − 1 of each segment, segment after
/// segment.
pub fn sparse_queries(
    episodes: &[EpisodeInfo],
    sizes: &Sizes,
    seed: u64,
) -> Result<Vec<QuerySpec>, BrokerError> {
    check(episodes, sizes, sizes.sparse_len)?;
    if sizes.sparse_len < 2 {
        return Err(BrokerError::Config(
            "a sparse segment needs at least 2 states".into(),
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let starts = sizes.episode_steps - sizes.sparse_len;
    let mut out = Vec::new();
    for s in 0..sizes.sparse_segments {
        let e = &episodes[rng.random_range(0..episodes.len())];
        let segment = Segment {
            file: e.file.clone(),
            episode: e.episode,
            start: rng.random_range(0..starts),
            len: sizes.sparse_len,
        };
        for t in 1..sizes.sparse_len {
            out.push(QuerySpec {
                id: format!("s{s:05}-t{t:02}"),
                protocol: Protocol::Sparse,
                segments: vec![segment.clone()],
                t: Some(t),
                actions: Vec::new(),
            });
        }
    }
    Ok(out)
}

/// The query set of `protocol`.
pub fn make_queries(
    episodes: &[EpisodeInfo],
    sizes: &Sizes,
    protocol: Protocol,
    rule: &dyn SelectionRule,
    seed: u64,
) -> Result<Vec<QuerySpec>, BrokerError> {
    if protocol == Protocol::Sparse {
        sparse_queries(episodes, sizes, seed)
    } else {
        preference_queries(episodes, sizes, protocol, rule, seed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eps(n: usize, steps: usize) -> Vec<EpisodeInfo> {
        (0..n)
            .map(|i| EpisodeInfo {
                file: format!("dream-{i:05}.mcap"),
                episode: i as u64,
                steps,
            })
            .collect()
    }

    #[test]
    fn preference_pairs_follow_the_paper() {
        let sizes = Sizes::default();
        let e = eps(10, 1000);
        let q = preference_queries(&e, &sizes, Protocol::Dropj, &Uniform, 0).expect("queries");
        assert_eq!(q.len(), 600);
        assert_eq!(q[0].id, "q000000");
        assert_eq!(q[599].id, "q000599");
        let mut same_episode = 0;
        let (mut min, mut max) = (usize::MAX, 0);
        for x in &q {
            assert_eq!(x.segments.len(), 2);
            for s in &x.segments {
                assert_eq!(s.len, 20);
                assert!(s.start <= 979, "{s:?}");
                min = min.min(s.start);
                max = max.max(s.start);
            }
            same_episode += usize::from(x.segments[0].episode == x.segments[1].episode);
        }
        // U{0..979}: both ends are reached in 1200 draws (nearly surely) and never passed.
        assert!(min < 10 && max > 969, "{min} {max}");
        // Independent sides: about 1 in 10 pairs share an episode.
        assert!((20..=110).contains(&same_episode), "{same_episode}");
        // Seeded: the same seed gives the same set, another seed another.
        assert_eq!(
            q,
            preference_queries(&e, &sizes, Protocol::Dropj, &Uniform, 0).expect("again")
        );
        assert_ne!(
            q,
            preference_queries(&e, &sizes, Protocol::Dropj, &Uniform, 1).expect("seed 1")
        );
    }

    #[test]
    fn sparse_segments_give_49_transitions_each() {
        let sizes = Sizes::default();
        let q = sparse_queries(&eps(10, 1000), &sizes, 3).expect("queries");
        assert_eq!(q.len(), 90 * 49);
        assert_eq!(q[0].id, "s00000-t01");
        assert_eq!(q[48].id, "s00000-t49");
        assert_eq!(q[49].id, "s00001-t01");
        for x in &q {
            assert_eq!(x.segments.len(), 1);
            assert_eq!(x.segments[0].len, 50);
            assert!(x.segments[0].start <= 949);
            assert!((1..=49).contains(&x.t.unwrap_or(0)));
        }
    }

    #[test]
    fn episodes_of_another_length_are_left_out() {
        let mut e = eps(3, 1000);
        e.push(EpisodeInfo {
            file: "dream-00003.mcap".into(),
            episode: 3,
            steps: 400,
        });
        let (ok, out) = usable(&e, &Sizes::default());
        assert_eq!(ok.len(), 3);
        assert_eq!(out.len(), 1);
        assert!(out[0].contains("400 steps"));
        assert!(preference_queries(&[], &Sizes::default(), Protocol::Drop, &Uniform, 0).is_err());
        let small = Sizes {
            k: 1000,
            ..Sizes::default()
        };
        assert!(preference_queries(&ok, &small, Protocol::Drop, &Uniform, 0).is_err());
    }

    #[test]
    fn disagreement_keeps_the_highest_ranked_candidates() {
        let sizes = Sizes {
            pairs: 50,
            ..Sizes::default()
        };
        let e = eps(4, 1000);
        // Stand-in for the ensemble's disagreement: pairs far apart in time score high.
        let rule = Disagreement {
            oversample: 4,
            score: |p: &[Segment; 2]| (p[0].start as f64 - p[1].start as f64).abs(),
        };
        let q = preference_queries(&e, &sizes, Protocol::Drope, &rule, 5).expect("queries");
        let u = preference_queries(&e, &sizes, Protocol::Drope, &Uniform, 5).expect("queries");
        assert_eq!(q.len(), 50);
        let gap = |q: &[QuerySpec]| {
            q.iter()
                .map(|x| (x.segments[0].start as f64 - x.segments[1].start as f64).abs())
                .sum::<f64>()
                / q.len() as f64
        };
        // The top quarter of 200 candidates by |Δstart| has a mean gap far above uniform's
        // (about 327 for uniform draws).
        assert!(gap(&q) > 1.6 * gap(&u), "{} vs {}", gap(&q), gap(&u));
        let scores: Vec<f64> = q
            .iter()
            .map(|x| (x.segments[0].start as f64 - x.segments[1].start as f64).abs())
            .collect();
        assert!(scores.windows(2).all(|w| w[0] >= w[1]), "ranked order");
        assert_eq!(rule.name(), "disagreement(x4)");
    }
}
