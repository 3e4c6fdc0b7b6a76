//! The paper's candidate action sequences (the reference's `mpc.py`, §7 of the technical
//! reference): S = 15 sequences of H raw actions `[steer, gas, brake]`, regenerated at every
//! replan from a seeded ChaCha stream.
//!
//! Six are constant (each action held for all H steps): `[0, a, 0]`, `[−s, a/2, 0]`,
//! `[s, a/2, 0]`, `[0, a/2, 0]`, `[−s, a, 0]`, `[s, a, 0]` with steer magnitude s = 1 and gas
//! magnitude a = 0.2 (so 0.1 is a/2). Nine are two-stage, one per stage-1 action
//! A0 … A8 = `[0, a/2, 0]`, `[0, a, 0]`, `[−s, a/2, 0]`, `[s, a/2, 0]`, `[s, a, 0]`,
//! `[−s, a, 0]`, `[−s, a/2, b]`, `[s, a/2, b]`, `[0, a/2, b]`: stage 1 holds its action for
//! L ~ U{1, …, H−1} steps, then a stage-2 action drawn from A0 … A8 with probabilities
//! [`STAGE2_PROBS`] fills the rest. The brake magnitude b is 0.2 for Car Racing, 0.1 for the
//! chuckhole env and 0.05 for chuckholes with cars. Candidate 0 is `[0, 0.2, 0]` held, the one
//! ties go to. Per two-stage candidate the stream gives L first, then the stage-2 index.

use std::str::FromStr;

use dropj_protocol::msg::CarAction;
use rand::distr::Distribution;
use rand::distr::weighted::WeightedIndex;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Candidates per replan (S).
pub const CANDIDATES: usize = 15;
/// Constant candidates (the first six).
pub const CONSTANT: usize = 6;
/// Planning horizon of the preference models (DROP, DROPe, DROPJ).
pub const H_PREFERENCE: usize = 15;
/// Planning horizon of the sparse models (DROS, ReQueST evaluation).
pub const H_SPARSE: usize = 25;
/// Replan every R env steps and execute the first R actions.
pub const REPLAN_EVERY: usize = 4;
/// (c, h) are reset to zero when the env step is a multiple of this.
pub const RESET_EVERY: usize = 50;
/// Probabilities of the stage-2 action A0 … A8.
pub const STAGE2_PROBS: [f64; 9] = [0.13, 0.32, 0.30, 0.20, 0.01, 0.01, 0.01, 0.01, 0.01];

/// Which env the magnitudes are for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EnvKind {
    /// Car Racing.
    Cr,
    /// Obstacle Car Racing, chuckholes only.
    Chuckc,
    /// Obstacle Car Racing, chuckholes and cars.
    Chuckccar,
}

impl FromStr for EnvKind {
    type Err = String;
    fn from_str(s: &str) -> Result<EnvKind, String> {
        match s {
            "cr" => Ok(EnvKind::Cr),
            "chuckc" => Ok(EnvKind::Chuckc),
            "chuckccar" => Ok(EnvKind::Chuckccar),
            other => Err(format!(
                "unknown env {other:?}: expected cr, chuckc or chuckccar"
            )),
        }
    }
}

/// Action magnitudes of the candidate set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Magnitudes {
    /// Steering magnitude (1.0).
    pub steer: f32,
    /// Gas magnitude `acc_mag` (0.2; half of it is the 0.1 of the list).
    pub acc: f32,
    /// Brake magnitude `brake_mag`.
    pub brake: f32,
}

impl Magnitudes {
    /// The reference's magnitudes for `kind`.
    pub fn for_env(kind: EnvKind) -> Magnitudes {
        let brake = match kind {
            EnvKind::Cr => 0.2,
            EnvKind::Chuckc => 0.1,
            EnvKind::Chuckccar => 0.05,
        };
        Magnitudes {
            steer: 1.0,
            acc: 0.2,
            brake,
        }
    }

    /// The six constant actions, in the reference's order.
    pub fn constants(&self) -> [CarAction; CONSTANT] {
        let (s, a) = (self.steer, self.acc);
        [
            act(0.0, a, 0.0),
            act(-s, a / 2.0, 0.0),
            act(s, a / 2.0, 0.0),
            act(0.0, a / 2.0, 0.0),
            act(-s, a, 0.0),
            act(s, a, 0.0),
        ]
    }

    /// The nine stage actions A0 … A8, in the reference's order.
    pub fn stages(&self) -> [CarAction; 9] {
        let (s, a, b) = (self.steer, self.acc, self.brake);
        [
            act(0.0, a / 2.0, 0.0),
            act(0.0, a, 0.0),
            act(-s, a / 2.0, 0.0),
            act(s, a / 2.0, 0.0),
            act(s, a, 0.0),
            act(-s, a, 0.0),
            act(-s, a / 2.0, b),
            act(s, a / 2.0, b),
            act(0.0, a / 2.0, b),
        ]
    }
}

fn act(steer: f32, gas: f32, brake: f32) -> CarAction {
    CarAction { steer, gas, brake }
}

/// One replan's candidates: `seqs[i][t]` is candidate i's raw action at step t.
#[derive(Debug, Clone, PartialEq)]
pub struct CandidateSet {
    /// H.
    pub horizon: usize,
    /// `[S][H]` raw actions.
    pub seqs: Vec<Vec<CarAction>>,
}

impl CandidateSet {
    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.seqs.len()
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.seqs.is_empty()
    }
}

/// Draws a fresh [`CandidateSet`] per call from its seeded stream.
#[derive(Debug, Clone)]
pub struct CandidateSampler {
    mags: Magnitudes,
    horizon: usize,
    rng: ChaCha8Rng,
    stage2: WeightedIndex<f64>,
}

impl CandidateSampler {
    /// A sampler for `kind` at horizon `horizon` (≥ 2, so that U{1, …, H−1} is not empty).
    pub fn new(kind: EnvKind, horizon: usize, seed: u64) -> Result<CandidateSampler, String> {
        CandidateSampler::with_magnitudes(Magnitudes::for_env(kind), horizon, seed)
    }

    /// A sampler with explicit magnitudes.
    pub fn with_magnitudes(
        mags: Magnitudes,
        horizon: usize,
        seed: u64,
    ) -> Result<CandidateSampler, String> {
        if horizon < 2 {
            return Err(format!(
                "horizon {horizon}: the two-stage candidates need H ≥ 2"
            ));
        }
        let stage2 = WeightedIndex::new(STAGE2_PROBS).map_err(|e| e.to_string())?;
        Ok(CandidateSampler {
            mags,
            horizon,
            rng: ChaCha8Rng::seed_from_u64(seed),
            stage2,
        })
    }

    /// H.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// The magnitudes.
    pub fn magnitudes(&self) -> Magnitudes {
        self.mags
    }

    /// The next candidate set: the six constants, then the nine two-stage sequences.
    pub fn sample(&mut self) -> CandidateSet {
        let h = self.horizon;
        let stages = self.mags.stages();
        let mut seqs: Vec<Vec<CarAction>> =
            self.mags.constants().iter().map(|a| vec![*a; h]).collect();
        for first in &stages {
            let l = self.rng.random_range(1..h);
            let second = &stages[self.stage2.sample(&mut self.rng)];
            let mut seq = vec![*first; l];
            seq.resize(h, *second);
            seqs.push(seq);
        }
        CandidateSet { horizon: h, seqs }
    }

    /// Restarts the stream from `seed` (an episode's [`episode_stream_seed`]).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }
}

/// The seed of one episode's candidate stream: a function of the policy seed and the track's
/// seed alone, so that an episode's plans do not depend on which episodes ran before it in the
/// same run (`--seeds 1` drives track 1 as `--seeds 0..4` does). Track 0 keeps the policy
/// seed itself.
pub fn episode_stream_seed(policy_seed: u64, track_seed: u64) -> u64 {
    policy_seed ^ track_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(a: &CarAction) -> (i32, i32, i32) {
        let r = |x: f32| (x * 1000.0).round() as i32;
        (r(a.steer), r(a.gas), r(a.brake))
    }

    #[test]
    fn fifteen_candidates_six_constant_nine_two_stage_with_the_cr_magnitudes() {
        let mut s = CandidateSampler::new(EnvKind::Cr, H_PREFERENCE, 7).expect("sampler");
        let set = s.sample();
        assert_eq!(set.len(), CANDIDATES);
        assert!(set.seqs.iter().all(|q| q.len() == H_PREFERENCE));
        let want_const = [
            (0, 200, 0),
            (-1000, 100, 0),
            (1000, 100, 0),
            (0, 100, 0),
            (-1000, 200, 0),
            (1000, 200, 0),
        ];
        for (q, w) in set.seqs[..CONSTANT].iter().zip(want_const) {
            assert!(q.iter().all(|a| key(a) == w), "{q:?} is not {w:?} held");
        }
        let want_stage1 = [
            (0, 100, 0),
            (0, 200, 0),
            (-1000, 100, 0),
            (1000, 100, 0),
            (1000, 200, 0),
            (-1000, 200, 0),
            (-1000, 100, 200),
            (1000, 100, 200),
            (0, 100, 200),
        ];
        let stages: Vec<_> = s.magnitudes().stages().iter().map(key).collect();
        for (q, w) in set.seqs[CONSTANT..].iter().zip(want_stage1) {
            assert_eq!(key(&q[0]), w);
            let l = q.iter().take_while(|a| key(a) == w).count();
            assert!(l >= 1);
            // Whatever follows stage 1 is one stage action held to the end.
            let rest: Vec<_> = q[l.min(H_PREFERENCE - 1)..].iter().map(key).collect();
            assert!(rest.windows(2).all(|p| p[0] == p[1]), "{rest:?}");
            assert!(stages.contains(&rest[0]));
        }
    }

    #[test]
    fn brake_magnitudes_per_env() {
        for (kind, b) in [
            (EnvKind::Cr, 0.2),
            (EnvKind::Chuckc, 0.1),
            (EnvKind::Chuckccar, 0.05),
        ] {
            let m = Magnitudes::for_env(kind);
            assert_eq!((m.steer, m.acc, m.brake), (1.0, 0.2, b));
            let st = m.stages();
            assert!(st[6..].iter().all(|a| a.brake == b));
            assert!(st[..6].iter().all(|a| a.brake == 0.0));
        }
        assert_eq!("chuckccar".parse::<EnvKind>(), Ok(EnvKind::Chuckccar));
        assert!("ocr".parse::<EnvKind>().is_err());
    }

    /// Stage-1 lengths are uniform on 1..H−1 and stage-2 actions follow [`STAGE2_PROBS`]:
    /// frequencies over 4000 sets (36 000 draws) within 4.5 binomial standard deviations.
    #[test]
    fn stage_lengths_and_stage2_probabilities_by_frequency() {
        let h = H_SPARSE;
        let mut s = CandidateSampler::new(EnvKind::Cr, h, 11).expect("sampler");
        let stages = s.magnitudes().stages();
        let mut len_count = vec![0usize; h];
        let mut pick_count = [0usize; 9];
        let sets = 4000;
        for _ in 0..sets {
            let set = s.sample();
            for (i, q) in set.seqs[CONSTANT..].iter().enumerate() {
                // The stage-2 action sits at the last step; L is where it starts, unless it
                // equals the stage-1 action (then L is unobservable from the sequence).
                let last = q[h - 1];
                let j = stages
                    .iter()
                    .position(|a| *a == last)
                    .expect("a stage action");
                pick_count[j] += 1;
                if stages[i] != last {
                    let l = q.iter().take_while(|a| **a == stages[i]).count();
                    len_count[l] += 1;
                }
            }
        }
        let n = (sets * 9) as f64;
        for (j, &p) in STAGE2_PROBS.iter().enumerate() {
            let sd = (n * p * (1.0 - p)).sqrt();
            let got = pick_count[j] as f64;
            assert!(
                (got - n * p).abs() <= 4.5 * sd,
                "A{j}: {got} of {n}, expected {}",
                n * p
            );
        }
        assert_eq!(len_count[0], 0, "L ≥ 1");
        let seen: usize = len_count.iter().sum();
        let p = 1.0 / (h - 1) as f64;
        for (l, &c) in len_count.iter().enumerate().skip(1) {
            let sd = (seen as f64 * p * (1.0 - p)).sqrt();
            assert!(
                (c as f64 - seen as f64 * p).abs() <= 4.5 * sd,
                "L = {l}: {c} of {seen}"
            );
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_sets_and_each_replan_a_new_one() {
        let mut a = CandidateSampler::new(EnvKind::Chuckc, H_PREFERENCE, 3).expect("a");
        let mut b = CandidateSampler::new(EnvKind::Chuckc, H_PREFERENCE, 3).expect("b");
        let mut c = CandidateSampler::new(EnvKind::Chuckc, H_PREFERENCE, 4).expect("c");
        let (a1, a2) = (a.sample(), a.sample());
        assert_eq!(a1, b.sample());
        assert_eq!(a2, b.sample());
        assert_ne!(a1, a2, "regenerated at every replan");
        assert_ne!(a1, c.sample(), "another seed, another set");
        assert!(CandidateSampler::new(EnvKind::Cr, 1, 0).is_err());
    }
}
