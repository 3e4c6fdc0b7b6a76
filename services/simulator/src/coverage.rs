//! Coverage figures of recordings: what the world model can learn from them. For a set of
//! episodes: the share of off-road steps, histograms of steer, gas and brake, runs of hard
//! steering (|steer| ≥ 0.9, one sign) by length, the share of braking steps, and how often each
//! of the MPC's 15 candidate patterns appears — the 6 constant sequences and the 9 two-stage
//! sequences of the planner, over its horizon of 15 steps, where a step matches an action when
//! every component is within a tolerance (0.2 by default) of it. The planner can only rank
//! candidates whose effect the data showed, so a pattern that never appears is a blind spot.

use crate::config::EnvKind;
use dropj_dataset::Dataset;
use dropj_protocol::msg::CarAction;
use serde::Serialize;
use std::fmt;
use std::path::PathBuf;

/// The MPC's stage actions A0…A8 for an env: steer 1.0, gas 0.1 / 0.2, and the brake
/// magnitude of the env (0.2 for Car Racing, 0.1 with chuckholes, 0.05 with cars).
pub fn stage_actions(kind: EnvKind) -> [[f32; 3]; 9] {
    let b = match kind {
        EnvKind::Cr => 0.2,
        EnvKind::OcrChuck => 0.1,
        EnvKind::OcrCars => 0.05,
    };
    [
        [0.0, 0.1, 0.0],
        [0.0, 0.2, 0.0],
        [-1.0, 0.1, 0.0],
        [1.0, 0.1, 0.0],
        [1.0, 0.2, 0.0],
        [-1.0, 0.2, 0.0],
        [-1.0, 0.1, b],
        [1.0, 0.1, b],
        [0.0, 0.1, b],
    ]
}

/// The 6 constant candidates, as indices into [`stage_actions`], in the planner's order:
/// [0,0.2,0], [−1,0.1,0], [1,0.1,0], [0,0.1,0], [−1,0.2,0], [1,0.2,0].
pub const CONSTANT_CANDIDATES: [usize; 6] = [1, 2, 3, 0, 5, 4];

/// Names of the stage actions.
pub const STAGE_NAMES: [&str; 9] = [
    "straight gas 0.1",
    "straight gas 0.2",
    "left gas 0.1",
    "right gas 0.1",
    "right gas 0.2",
    "left gas 0.2",
    "left gas 0.1 brake",
    "right gas 0.1 brake",
    "straight gas 0.1 brake",
];

/// A histogram over a closed interval with equal bins (the top edge falls in the last bin).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Histogram {
    /// Lower edge.
    pub lo: f32,
    /// Upper edge.
    pub hi: f32,
    /// Counts per bin.
    pub counts: Vec<u64>,
}

impl Histogram {
    fn new(lo: f32, hi: f32, bins: usize) -> Self {
        Histogram {
            lo,
            hi,
            counts: vec![0; bins],
        }
    }

    fn add(&mut self, v: f32) {
        let n = self.counts.len();
        let x = ((v - self.lo) / (self.hi - self.lo) * n as f32).floor();
        let k = if x.is_finite() {
            (x.max(0.0) as usize).min(n - 1)
        } else {
            0
        };
        self.counts[k] += 1;
    }

    /// Bin edges of bin `k`.
    pub fn edges(&self, k: usize) -> (f32, f32) {
        let w = (self.hi - self.lo) / self.counts.len() as f32;
        (self.lo + w * k as f32, self.lo + w * (k + 1) as f32)
    }
}

/// Runs of hard steering of one length bucket.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunBucket {
    /// Shortest run of the bucket, steps.
    pub min_len: u32,
    /// Longest run of the bucket, steps (`u32::MAX`: open).
    pub max_len: u32,
    /// Runs in the bucket.
    pub runs: u64,
    /// Steps in those runs.
    pub steps: u64,
}

/// How often one candidate pattern appears.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PatternCount {
    /// `const <stage name>` or `two-stage <stage name> → any`.
    pub name: String,
    /// Windows of `window` steps that match (overlapping windows all count).
    pub windows: u64,
    /// Matching windows with at least one off-road step (the pattern's effect on the grass, or
    /// its way there, is in the data).
    pub windows_off_road: u64,
    /// Episodes with at least one matching window.
    pub episodes: u64,
}

/// The coverage figures of a set of episodes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CoverageReport {
    /// Episodes read.
    pub episodes: u64,
    /// Steps (actions) read.
    pub steps: u64,
    /// Steps with the off-road flag set after the action.
    pub off_road_steps: u64,
    /// Steps with brake > 0.
    pub brake_steps: u64,
    /// Steps with gas == 0.
    pub gas_off_steps: u64,
    /// Steer over [−1, 1].
    pub steer: Histogram,
    /// Gas over [0, 1].
    pub gas: Histogram,
    /// Brake over [0, 1].
    pub brake: Histogram,
    /// Runs of |steer| ≥ 0.9 with one sign, by length.
    pub hard_steer_runs: Vec<RunBucket>,
    /// Window length of the pattern counts (the planner's horizon).
    pub window: usize,
    /// Per-component tolerance of a matching step.
    pub tolerance: f32,
    /// 15-step windows in the data (the denominator of the pattern shares).
    pub total_windows: u64,
    /// The 15 candidate patterns: 6 constant, then 9 two-stage.
    pub patterns: Vec<PatternCount>,
    /// Episodes that could not be read, with the reason.
    pub skipped: Vec<String>,
}

/// Errors of a coverage run.
#[derive(Debug, thiserror::Error)]
pub enum CoverageError {
    /// The recordings could not be read.
    #[error("reading the recordings")]
    Dataset(#[from] dropj_dataset::DatasetError),
    /// Nothing to report.
    #[error("no usable episode in the recordings ({} skipped{})", skipped.len(),
        skipped.first().map(|s| format!(", the first: {s}")).unwrap_or_default())]
    Empty {
        /// Why each episode found was skipped.
        skipped: Vec<String>,
    },
}

const RUN_BUCKETS: [(u32, u32); 6] = [(1, 4), (5, 9), (10, 14), (15, 24), (25, 49), (50, u32::MAX)];

/// Accumulates the figures episode by episode.
#[derive(Debug, Clone)]
pub struct Coverage {
    report: CoverageReport,
}

impl Coverage {
    /// Empty figures for windows of `window` steps matched within `tolerance`.
    pub fn new(window: usize, tolerance: f32) -> Self {
        let mut patterns = Vec::new();
        for &k in &CONSTANT_CANDIDATES {
            patterns.push(PatternCount {
                name: format!("const {}", STAGE_NAMES[k]),
                windows: 0,
                windows_off_road: 0,
                episodes: 0,
            });
        }
        for name in STAGE_NAMES {
            patterns.push(PatternCount {
                name: format!("two-stage {name} → any"),
                windows: 0,
                windows_off_road: 0,
                episodes: 0,
            });
        }
        Coverage {
            report: CoverageReport {
                episodes: 0,
                steps: 0,
                off_road_steps: 0,
                brake_steps: 0,
                gas_off_steps: 0,
                steer: Histogram::new(-1.0, 1.0, 10),
                gas: Histogram::new(0.0, 1.0, 10),
                brake: Histogram::new(0.0, 1.0, 10),
                hard_steer_runs: RUN_BUCKETS
                    .iter()
                    .map(|&(min_len, max_len)| RunBucket {
                        min_len,
                        max_len,
                        runs: 0,
                        steps: 0,
                    })
                    .collect(),
                window: window.max(2),
                tolerance,
                total_windows: 0,
                patterns,
                skipped: Vec::new(),
            },
        }
    }

    /// Adds one episode of env `kind`: its actions and off-road flags.
    pub fn add_episode(&mut self, kind: EnvKind, actions: &[CarAction], off_road: &[bool]) {
        let r = &mut self.report;
        r.episodes += 1;
        r.steps += actions.len() as u64;
        r.off_road_steps += off_road.iter().filter(|&&o| o).count() as u64;
        for a in actions {
            r.steer.add(a.steer);
            r.gas.add(a.gas);
            r.brake.add(a.brake);
            r.brake_steps += (a.brake > 0.0) as u64;
            r.gas_off_steps += (a.gas == 0.0) as u64;
        }
        // Hard-steer runs of one sign.
        let mut close = |len: u32| {
            if len == 0 {
                return;
            }
            for b in r.hard_steer_runs.iter_mut() {
                if len >= b.min_len && len <= b.max_len {
                    b.runs += 1;
                    b.steps += len as u64;
                }
            }
        };
        let (mut sign, mut len) = (0i8, 0u32);
        for a in actions {
            let s = if a.steer >= 0.9 {
                1
            } else if a.steer <= -0.9 {
                -1
            } else {
                0
            };
            if s != 0 && s == sign {
                len += 1;
            } else {
                close(len);
                (sign, len) = (s, (s != 0) as u32);
            }
        }
        close(len);
        self.add_patterns(kind, actions, off_road);
    }

    fn add_patterns(&mut self, kind: EnvKind, actions: &[CarAction], off_road: &[bool]) {
        let r = &mut self.report;
        let h = r.window;
        let n = actions.len();
        if n < h {
            return;
        }
        let stages = stage_actions(kind);
        let tol = r.tolerance + 1e-6;
        // fwd[t][k]: consecutive steps from t that match stage action k.
        let mut fwd = vec![[0u32; 9]; n + 1];
        for t in (0..n).rev() {
            let a = actions[t];
            for (k, s) in stages.iter().enumerate() {
                let m = (a.steer - s[0]).abs() <= tol
                    && (a.gas - s[1]).abs() <= tol
                    && (a.brake - s[2]).abs() <= tol;
                fwd[t][k] = if m { fwd[t + 1][k] + 1 } else { 0 };
            }
        }
        let held = |t: usize, k: usize, len: usize| fwd[t][k] as usize >= len;
        // off[t]: off-road steps among the first t (flags missing at the end count as on-road).
        let mut off = vec![0u32; n + 1];
        for t in 0..n {
            off[t + 1] = off[t] + off_road.get(t).copied().unwrap_or(false) as u32;
        }
        let mut hits = [0u64; 15];
        let mut hits_off = [0u64; 15];
        for t in 0..=n - h {
            let grass = off[t + h] > off[t];
            let mut count = |p: usize, found: bool| {
                hits[p] += found as u64;
                hits_off[p] += (found && grass) as u64;
            };
            for (p, &k) in CONSTANT_CANDIDATES.iter().enumerate() {
                count(p, held(t, k, h));
            }
            for i in 0..9 {
                let found = (1..h).any(|l| held(t, i, l) && (0..9).any(|j| held(t + l, j, h - l)));
                count(6 + i, found);
            }
        }
        r.total_windows += (n + 1 - h) as u64;
        for ((p, c), g) in r.patterns.iter_mut().zip(hits).zip(hits_off) {
            p.windows += c;
            p.windows_off_road += g;
            p.episodes += (c > 0) as u64;
        }
    }

    /// Records an episode that could not be read.
    pub fn skip(&mut self, reason: String) {
        self.report.skipped.push(reason);
    }

    /// The figures.
    pub fn finish(self) -> CoverageReport {
        self.report
    }
}

/// The env kind of an env id: a simulator's (`CarRacing-dropj-v1`, ...) or a dream dataset's
/// (`Dream-cr-<hash>`, `Dream-ocr-<hash>`; an OCR dream is counted with the chuckhole env's
/// brake magnitude, since its id does not say which OCR env it dreams).
pub fn kind_of_env_id(env_id: &str) -> Option<EnvKind> {
    if let Some(rest) = env_id.strip_prefix("Dream-") {
        return match rest.split('-').next() {
            Some("cr") => Some(EnvKind::Cr),
            Some("ocr") => Some(EnvKind::OcrChuck),
            _ => None,
        };
    }
    [EnvKind::Cr, EnvKind::OcrChuck, EnvKind::OcrCars]
        .into_iter()
        .find(|k| k.env_id() == env_id)
}

/// The figures of every episode in `paths` (MCAP files or directories of them), read one
/// episode at a time.
pub fn coverage_of(
    paths: &[PathBuf],
    window: usize,
    tolerance: f32,
) -> Result<CoverageReport, CoverageError> {
    let ds = Dataset::open(paths)?;
    let mut cov = Coverage::new(window, tolerance);
    for s in ds.skipped() {
        cov.skip(format!(
            "{} seed {}: {}",
            s.file.display(),
            s.seed,
            s.reason
        ));
    }
    for ep in ds.episodes() {
        let Some(kind) = kind_of_env_id(&ep.env_id) else {
            cov.skip(format!(
                "{} seed {}: unknown env id `{}`",
                ep.file.display(),
                ep.seed,
                ep.env_id
            ));
            continue;
        };
        match ds.load(ep) {
            Ok(e) => cov.add_episode(kind, &e.actions, &e.off_road),
            Err(e) => cov.skip(format!("{} seed {}: {e}", ep.file.display(), ep.seed)),
        }
    }
    let report = cov.finish();
    if report.episodes == 0 {
        return Err(CoverageError::Empty {
            skipped: report.skipped,
        });
    }
    Ok(report)
}

fn pct(n: u64, d: u64) -> f64 {
    if d == 0 {
        0.0
    } else {
        100.0 * n as f64 / d as f64
    }
}

impl CoverageReport {
    /// Share of off-road steps, 0..1.
    pub fn off_road_share(&self) -> f64 {
        pct(self.off_road_steps, self.steps) / 100.0
    }

    /// Share of braking steps, 0..1.
    pub fn brake_share(&self) -> f64 {
        pct(self.brake_steps, self.steps) / 100.0
    }

    /// Runs of hard steering of at least `len` steps (whole buckets at or above `len`; `len`
    /// should be a bucket's lower edge: 1, 5, 10, 15, 25 or 50).
    pub fn hard_runs_at_least(&self, len: u32) -> u64 {
        self.hard_steer_runs
            .iter()
            .filter(|b| b.min_len >= len)
            .map(|b| b.runs)
            .sum()
    }
}

impl fmt::Display for CoverageReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "coverage of {} episodes, {} steps",
            self.episodes, self.steps
        )?;
        writeln!(
            f,
            "  off-road steps   {:6.2} %   braking steps {:6.2} %   gas off {:6.2} %",
            pct(self.off_road_steps, self.steps),
            pct(self.brake_steps, self.steps),
            pct(self.gas_off_steps, self.steps)
        )?;
        for (name, h) in [
            ("steer", &self.steer),
            ("gas", &self.gas),
            ("brake", &self.brake),
        ] {
            writeln!(f, "  {name} histogram (% of steps):")?;
            let total: u64 = h.counts.iter().sum();
            for (k, &c) in h.counts.iter().enumerate() {
                let (a, b) = h.edges(k);
                let p = pct(c, total);
                let bar = "#".repeat((p / 2.0).round() as usize);
                writeln!(
                    f,
                    "    [{a:+.1}, {b:+.1}{} {p:6.2} {bar}",
                    if k + 1 == h.counts.len() { "]" } else { ")" }
                )?;
            }
        }
        writeln!(f, "  runs of |steer| >= 0.9 (one sign), by length:")?;
        for b in &self.hard_steer_runs {
            let range = if b.max_len == u32::MAX {
                format!("{}+", b.min_len)
            } else {
                format!("{}-{}", b.min_len, b.max_len)
            };
            writeln!(
                f,
                "    {range:>6} steps: {:6} runs, {:6.2} % of steps",
                b.runs,
                pct(b.steps, self.steps)
            )?;
        }
        writeln!(
            f,
            "  MPC candidate patterns ({}-step windows, every component within ±{}; {} windows):",
            self.window, self.tolerance, self.total_windows
        )?;
        for p in &self.patterns {
            writeln!(
                f,
                "    {:<40} {:8} windows {:7.3} %  {:7} touching grass  in {:4} episodes",
                p.name,
                p.windows,
                pct(p.windows, self.total_windows),
                p.windows_off_road,
                p.episodes
            )?;
        }
        let missing: Vec<&str> = self
            .patterns
            .iter()
            .filter(|p| p.windows == 0)
            .map(|p| p.name.as_str())
            .collect();
        if !missing.is_empty() {
            writeln!(f, "  never seen (blind spots): {}", missing.join(", "))?;
        }
        if !self.skipped.is_empty() {
            writeln!(f, "  skipped {} episodes:", self.skipped.len())?;
            for s in &self.skipped {
                writeln!(f, "    {s}")?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn a(steer: f32, gas: f32, brake: f32) -> CarAction {
        CarAction { steer, gas, brake }
    }

    #[test]
    fn constant_and_two_stage_windows_are_counted() {
        // 20 steps of hard left with gas 0.1, then 10 steps straight with gas 1.
        let mut acts = vec![a(-1.0, 0.1, 0.0); 20];
        acts.extend(vec![a(0.0, 1.0, 0.0); 10]);
        let off = vec![false; acts.len()];
        let mut c = Coverage::new(15, 0.2);
        c.add_episode(EnvKind::Cr, &acts, &off);
        let r = c.finish();
        assert_eq!(r.total_windows, 16);
        let by = |name: &str| {
            r.patterns
                .iter()
                .find(|p| p.name == name)
                .map(|p| p.windows)
                .expect("pattern")
        };
        // Windows starting at 0..=5 lie inside the 20 left steps.
        assert_eq!(by("const left gas 0.1"), 6);
        // Gas 0.1 is within 0.2 of 0.2: the same windows.
        assert_eq!(by("const left gas 0.2"), 6);
        assert_eq!(by("const straight gas 0.2"), 0);
        assert_eq!(by("const right gas 0.1"), 0);
        // Two-stage left → any: the suffix must match a stage action; gas 1 matches none, so
        // only the windows that lie in the left steps (a left prefix + a left suffix) count.
        assert_eq!(by("two-stage left gas 0.1 → any"), 6);
        // The brake of A6 is 0.2: a left step without brake is within 0.2 of it.
        assert_eq!(by("two-stage left gas 0.1 brake → any"), 6);
        assert_eq!(r.hard_runs_at_least(15), 1);
        assert_eq!(r.hard_runs_at_least(25), 0);
    }

    #[test]
    fn a_switch_inside_the_window_is_a_two_stage_pattern() {
        // 8 steps right gas 0.1, then 12 steps straight gas 0.1: no 15-step constant window
        // except the straight suffix is only 12 long.
        let mut acts = vec![a(1.0, 0.1, 0.0); 8];
        acts.extend(vec![a(0.0, 0.1, 0.0); 12]);
        let off: Vec<bool> = (0..acts.len()).map(|k| k < 5).collect();
        let mut c = Coverage::new(15, 0.2);
        c.add_episode(EnvKind::Cr, &acts, &off);
        let r = c.finish();
        assert_eq!(r.off_road_steps, 5);
        assert!(r.patterns[..6].iter().all(|p| p.windows == 0), "{r}");
        let right = &r.patterns[6 + 3];
        assert_eq!(right.name, "two-stage right gas 0.1 → any");
        // Windows starting at 0..=5 (the straight tail must be ≥ 15 - prefix).
        assert_eq!(right.windows, 6);
        // Off-road steps 0..5: the windows starting at 0..=4 touch them.
        assert_eq!(right.windows_off_road, 5);
        let straight = &r.patterns[6];
        assert_eq!(
            straight.windows, 0,
            "a straight prefix then more straight needs 15"
        );
        assert_eq!(r.hard_steer_runs[1].runs, 1, "one run of 5-9 steps");
        assert!(r.to_string().contains("never seen"));
    }

    #[test]
    fn env_ids_of_the_simulator_and_of_dreams_are_known() {
        assert_eq!(kind_of_env_id("CarRacing-dropj-v1"), Some(EnvKind::Cr));
        assert_eq!(
            kind_of_env_id("ObstCarRacing-cars-dropj-v1"),
            Some(EnvKind::OcrCars)
        );
        assert_eq!(kind_of_env_id("Dream-cr-89591dd9c16a"), Some(EnvKind::Cr));
        assert_eq!(
            kind_of_env_id("Dream-ocr-89591dd9c16a"),
            Some(EnvKind::OcrChuck)
        );
        assert_eq!(kind_of_env_id("Dream-xx-1"), None);
        assert_eq!(kind_of_env_id("CarRacing-v0"), None);
    }

    #[test]
    fn an_empty_set_says_why() {
        let dir = tempfile::tempdir().expect("temp dir");
        let e = coverage_of(&[dir.path().to_path_buf()], 15, 0.2).expect_err("empty");
        assert!(e.to_string().contains("no usable episode"), "{e}");
    }

    #[test]
    fn histograms_put_the_edges_in_the_end_bins() {
        let acts = vec![a(-1.0, 0.0, 1.0), a(1.0, 1.0, 0.0), a(0.05, 0.55, 0.0)];
        let mut c = Coverage::new(15, 0.2);
        c.add_episode(EnvKind::Cr, &acts, &[false; 3]);
        let r = c.finish();
        assert_eq!(r.steer.counts[0], 1);
        assert_eq!(r.steer.counts[9], 1);
        assert_eq!(r.steer.counts[5], 1);
        assert_eq!(r.gas.counts[5], 1);
        assert_eq!(r.brake.counts[9], 1);
        assert_eq!(r.brake_steps, 1);
        assert_eq!(r.gas_off_steps, 1);
        assert_eq!(r.total_windows, 0);
    }
}
