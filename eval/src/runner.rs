//! Evaluation bookkeeping, bus-free: the seeds of a run (`0..9` = ten tracks), the methods, one
//! episode of a [`Policy`] against any [`EnvClient`] (the bus's lockstep simulator in the
//! binary, a scripted test double in the unit tests) with the metrics of the reference's §1.3 taken from the simulator's
//! own episode event (return, grass rate, chuckhole rate, car rate, tiles, steps), every step
//! recorded to MCAP (`EpisodeRecorder`, replayable with `dropj bag play`), and the scripted
//! driver's episodes read back from the recording `dropj collect` writes. A method's extra
//! per-episode figures ride along in [`EpisodeResult::extras`] and become table columns.

use dropj_dataset::{BagReader, BagWriter, ReadFilter, WriteOptions};
use dropj_mpc_controller::policy::{Observation, Policy, PolicyError, SAFE_ACTION};
use dropj_protocol::msg::{CarAction, CarTelemetry, EpisodeEvent, EpisodeEventKind, Image};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

pub use crate::error::EvalError;

/// Parses `a..b` (both ends included, as in `--seeds 0..9` for ten tracks), `a..=b`, or a
/// comma-separated list; refuses empty and reversed ranges and duplicates.
pub fn parse_seeds(s: &str) -> Result<Vec<u64>, EvalError> {
    let bad = || EvalError::Seeds(s.to_string());
    let t = s.trim();
    let seeds: Vec<u64> = if let Some((a, b)) = t.split_once("..") {
        let b = b.strip_prefix('=').unwrap_or(b);
        let (a, b): (u64, u64) = (
            a.trim().parse().map_err(|_| bad())?,
            b.trim().parse().map_err(|_| bad())?,
        );
        if b < a || b - a > 100_000 {
            return Err(bad());
        }
        (a..=b).collect()
    } else {
        t.split(',')
            .map(|x| x.trim().parse::<u64>().map_err(|_| bad()))
            .collect::<Result<_, _>>()?
    };
    let mut sorted = seeds.clone();
    sorted.sort_unstable();
    sorted.dedup();
    if seeds.is_empty() || sorted.len() != seeds.len() {
        return Err(bad());
    }
    Ok(seeds)
}

/// The reset observation of an episode.
#[derive(Debug, Clone)]
pub struct ResetOut {
    /// Seed the simulator reset with.
    pub seed: u64,
    /// Env id with its version.
    pub env_id: String,
    /// The observation (rgb8).
    pub obs: Image,
    /// The car after the reset.
    pub telemetry: CarTelemetry,
}

/// The outcome of one step.
#[derive(Debug, Clone)]
pub struct StepOut {
    /// Step reward.
    pub reward: f32,
    /// The episode ended on this step (terminated or truncated).
    pub done: bool,
    /// Off-road (grass, kerb) or out of the playfield.
    pub crash: bool,
    /// The observation after the step.
    pub obs: Image,
    /// The car after the step.
    pub telemetry: CarTelemetry,
    /// The simulator's episode metrics so far (kind END on the last step).
    pub episode: EpisodeEvent,
}

/// A simulator driven step by step (lockstep over the bus in the binary).
pub trait EnvClient {
    /// Starts an episode on track `seed`.
    fn reset(&mut self, seed: u64) -> Result<ResetOut, EvalError>;
    /// Applies one action.
    fn step(&mut self, action: &CarAction) -> Result<StepOut, EvalError>;
}

/// One episode's figures (a row of the CSV).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeResult {
    /// Method name.
    pub method: String,
    /// Track seed.
    pub seed: u64,
    /// Σ step rewards (§1.3 `rew`).
    pub episode_return: f64,
    /// Off-road steps / steps.
    pub grass_rate: f64,
    /// Chuckholes touched / passed (0 when none passed).
    pub chuckhole_rate: f64,
    /// Cars hit / passed (0 when none passed).
    pub car_rate: f64,
    /// Distinct tiles visited.
    pub tiles: u32,
    /// Steps taken.
    pub steps: u32,
    /// Why it ended (`time_limit`, `out_of_playfield`, `lap_complete`).
    pub end_reason: String,
    /// Steps where the policy failed and the safe action was applied instead.
    pub safe_actions: u64,
    /// Wall-clock seconds of the episode.
    pub wall_secs: f64,
    /// Method-specific per-episode figures (extra table columns).
    pub extras: Vec<(String, f64)>,
}

impl EpisodeResult {
    /// The figures from the simulator's END event of an episode.
    pub fn from_end_event(method: &str, e: &EpisodeEvent) -> EpisodeResult {
        EpisodeResult {
            method: method.to_string(),
            seed: e.seed,
            episode_return: f64::from(e.episode_return),
            grass_rate: f64::from(e.grass_rate),
            chuckhole_rate: f64::from(e.chuckhole_rate),
            car_rate: f64::from(e.car_rate),
            tiles: e.tiles_visited,
            steps: e.steps,
            end_reason: e.end_reason.clone(),
            safe_actions: 0,
            wall_secs: 0.0,
            extras: Vec::new(),
        }
    }
}

/// The end reason of an episode the evaluation cut short (`--max-steps`).
pub const CUT: &str = "aborted";

/// The base of an evaluation recording's topics: `/dropj/eval/simulator/<method>`.
pub fn recording_base(method: &str) -> String {
    dropj_protocol::keys::recording_base("eval", "simulator", method)
}

/// Writes one method's episodes to an MCAP file, the simulator's topics (`obs`, `telemetry`,
/// `episode`) and the applied `action`, log time = simulated time, continuing across episodes.
pub struct EpisodeRecorder {
    bag: BagWriter,
    base: String,
    offset_ns: u64,
    last_ns: u64,
}

impl EpisodeRecorder {
    /// A new recording of `method` at `path` with `metadata` (configs, checkpoints, seeds).
    pub fn create(
        path: &Path,
        method: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<EpisodeRecorder, EvalError> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| EvalError::Recording {
                path: dir.to_path_buf(),
                reason: e.to_string(),
            })?;
        }
        let bag = BagWriter::create(
            path,
            WriteOptions {
                metadata,
                ..Default::default()
            },
        )?;
        Ok(EpisodeRecorder {
            bag,
            base: recording_base(method),
            offset_ns: 0,
            last_ns: 0,
        })
    }

    /// The simulator's per-episode stamps restart at every reset in some modes; the recording's
    /// log time only grows.
    fn time(&mut self, stamp_ns: u64) -> u64 {
        let mut t = stamp_ns.saturating_add(self.offset_ns);
        if t < self.last_ns {
            self.offset_ns = self.last_ns.saturating_sub(stamp_ns) + 20_000_000;
            t = stamp_ns + self.offset_ns;
        }
        self.last_ns = t;
        t
    }

    fn reset(&mut self, r: &ResetOut) -> Result<(), EvalError> {
        let t = self.time(r.obs.header.stamp.as_nanos());
        let mut start = EpisodeEvent {
            kind: EpisodeEventKind::Start as u8,
            env_index: r.telemetry.env_index,
            env_id: r.env_id.clone(),
            seed: r.seed,
            ..Default::default()
        };
        start.header = r.obs.header.clone();
        self.bag
            .write(&format!("{}/episode", self.base), t, &start)?;
        self.bag.write(&format!("{}/obs", self.base), t, &r.obs)?;
        self.bag
            .write(&format!("{}/telemetry", self.base), t, &r.telemetry)?;
        Ok(())
    }

    fn step(&mut self, action: &CarAction, s: &StepOut, cut: bool) -> Result<(), EvalError> {
        let t = self.time(s.obs.header.stamp.as_nanos());
        self.bag
            .write(&format!("{}/action", self.base), t, action)?;
        self.bag.write(&format!("{}/obs", self.base), t, &s.obs)?;
        self.bag
            .write(&format!("{}/telemetry", self.base), t, &s.telemetry)?;
        if s.done {
            self.bag
                .write(&format!("{}/episode", self.base), t, &s.episode)?;
        } else if cut {
            // Cut short by the caller: the episode closes as aborted, with its figures so far.
            let mut end = s.episode.clone();
            end.kind = EpisodeEventKind::End as u8;
            end.end_reason = CUT.into();
            self.bag.write(&format!("{}/episode", self.base), t, &end)?;
        }
        Ok(())
    }

    /// Closes the file (summary and indexes).
    pub fn finish(self) -> Result<PathBuf, EvalError> {
        Ok(self.bag.finish()?.path)
    }
}

/// Runs one episode of `policy` on track `seed` until the simulator ends it (time limit, out
/// of the playfield, lap). A policy error is counted and answered with the safe action; an
/// environment error ends the run. `max_steps` stops early (the episode is then cut short and
/// its figures are those so far).
pub fn run_episode(
    env: &mut dyn EnvClient,
    policy: &mut dyn Policy,
    seed: u64,
    max_steps: Option<u32>,
    mut recorder: Option<&mut EpisodeRecorder>,
) -> Result<EpisodeResult, EvalError> {
    let t0 = Instant::now();
    let reset = env.reset(seed)?;
    if let Some(r) = recorder.as_deref_mut() {
        r.reset(&reset)?;
    }
    policy.reset(seed);
    let mut obs = reset.obs;
    let mut step = 0u32;
    let mut safe = 0u64;
    let mut last_error_logged: Option<Instant> = None;
    let mut own_return = 0.0f64;
    let mut crash_steps = 0u64;
    let mut tally = StepTally::default();
    let end = loop {
        let o = Observation {
            frame: &obs.data,
            width: obs.width,
            height: obs.height,
            step,
        };
        let action = match policy.act(&o) {
            Ok(a) if dropj_env::validate_action(&a).is_ok() => a,
            Ok(a) => {
                safe += 1;
                log_policy_error(
                    &mut last_error_logged,
                    safe,
                    &PolicyError::Failed(format!("action out of range: {a:?}")),
                );
                SAFE_ACTION
            }
            Err(e) => {
                safe += 1;
                log_policy_error(&mut last_error_logged, safe, &e);
                SAFE_ACTION
            }
        };
        let s = env.step(&action)?;
        step += 1;
        let cut = max_steps.is_some_and(|m| step >= m);
        if let Some(r) = recorder.as_deref_mut() {
            r.step(&action, &s, cut)?;
        }
        own_return += f64::from(s.reward);
        crash_steps += u64::from(s.crash);
        tally.step(&action, s.crash);
        if s.done || cut {
            break s;
        }
        obs = s.obs;
    };
    let mut r = EpisodeResult::from_end_event(&policy.name(), &end.episode);
    if !end.done {
        r.end_reason = CUT.into();
        r.steps = step;
    }
    r.seed = seed;
    r.safe_actions = safe;
    r.wall_secs = t0.elapsed().as_secs_f64();
    r.extras = policy.episode_extras();
    r.extras.extend(tally.extras());
    let own_grass = crash_steps as f64 / f64::from(step.max(1));
    if (own_return - r.episode_return).abs() > 0.5 || (own_grass - r.grass_rate).abs() > 1e-3 {
        tracing::warn!(
            seed,
            own_return,
            sim_return = r.episode_return,
            own_grass,
            sim_grass = r.grass_rate,
            "the simulator's episode figures differ from the sum of its steps"
        );
    }
    Ok(r)
}

/// What every method's episode gets beside the simulator's figures, counted per applied
/// action: `braking`, the share of steps that braked (a policy that crawls safely often does
/// so by braking), and `grass_run`, the longest run of consecutive steps on the grass (a car
/// that lost the road and did not find it again reads as the same grass rate as many short
/// excursions).
#[derive(Debug, Default, Clone, Copy)]
struct StepTally {
    steps: u64,
    braking: u64,
    run: u64,
    longest_run: u64,
}

impl StepTally {
    /// One applied `action`, after which the car is on the grass or not.
    fn step(&mut self, action: &CarAction, on_grass: bool) {
        self.steps += 1;
        self.braking += u64::from(action.brake > 0.0);
        self.run = if on_grass { self.run + 1 } else { 0 };
        self.longest_run = self.longest_run.max(self.run);
    }

    /// The extra columns; none before the first step.
    fn extras(&self) -> Vec<(String, f64)> {
        if self.steps == 0 {
            return Vec::new();
        }
        vec![
            ("braking".into(), self.braking as f64 / self.steps as f64),
            ("grass_run".into(), self.longest_run as f64),
        ]
    }
}

fn log_policy_error(last: &mut Option<Instant>, count: u64, e: &PolicyError) {
    if last.is_none_or(|t| t.elapsed() > Duration::from_secs(2)) {
        tracing::warn!(count, "safe action instead: {e}");
        *last = Some(Instant::now());
    }
}

/// The episodes of a recording `dropj collect` wrote (the scripted driver), from its episode
/// END events, in order, with the share of its steps that braked (`braking`) and its longest
/// stretch on the grass in steps (`grass_run`), as [`run_episode`] gives every other method,
/// from the action and the off-road flag each step's telemetry holds.
pub fn driver_results(path: &Path) -> Result<Vec<EpisodeResult>, EvalError> {
    let mut bag = BagReader::open(path)?;
    let topics: Vec<String> = bag
        .channels()
        .iter()
        .filter(|c| c.topic.ends_with("/episode") || c.topic.ends_with("/telemetry"))
        .map(|c| c.topic.clone())
        .collect();
    if !topics.iter().any(|t| t.ends_with("/episode")) {
        return Err(EvalError::Recording {
            path: path.to_path_buf(),
            reason: "no episode topic".into(),
        });
    }
    let bad = |what: &str, e: &dyn std::fmt::Display| EvalError::Recording {
        path: path.to_path_buf(),
        reason: format!("{what}: {e}"),
    };
    let mut out = Vec::new();
    let mut tally = StepTally::default();
    for m in bag.messages(&ReadFilter {
        topics: Some(topics),
        file_order: true,
        ..Default::default()
    })? {
        let m = m?;
        if m.channel.topic.ends_with("/telemetry") {
            let t: CarTelemetry =
                dropj_protocol::decode(&m.data).map_err(|e| bad("telemetry", &e))?;
            // Step 0's telemetry is the reset's: no action led to it.
            if t.step > 0 {
                tally.step(&t.action, t.off_road);
            }
            continue;
        }
        let e: EpisodeEvent =
            dropj_protocol::decode(&m.data).map_err(|e| bad("episode event", &e))?;
        if e.event_kind() == Some(EpisodeEventKind::End) {
            let mut r = EpisodeResult::from_end_event(crate::method::DRIVER, &e);
            r.extras = tally.extras();
            out.push(r);
            tally = StepTally::default();
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dropj_mpc_controller::policy::Constant;

    #[test]
    fn seeds_parse_inclusive_ranges_and_lists() {
        assert_eq!(parse_seeds("0..9").expect("range").len(), 10);
        assert_eq!(parse_seeds("3..=5").expect("range"), vec![3, 4, 5]);
        assert_eq!(parse_seeds("7").expect("one"), vec![7]);
        assert_eq!(parse_seeds("1, 4,9").expect("list"), vec![1, 4, 9]);
        for bad in ["", "9..0", "a..3", "1,1", "1,,2"] {
            assert!(parse_seeds(bad).is_err(), "{bad}");
        }
    }

    fn image(step: u32) -> Image {
        Image {
            header: dropj_protocol::msg::Header {
                stamp: dropj_protocol::msg::Time::from_nanos(u64::from(step) * 20_000_000),
                frame_id: "env0".into(),
            },
            width: 84,
            height: 84,
            encoding: "rgb8".into(),
            step: 84 * 3,
            data: vec![0; 84 * 84 * 3],
            ..Default::default()
        }
    }

    /// Test double of the simulator: a 10-step track, reward +10 on even steps, grass (−1, crash) when steering left.
    struct Fake {
        step: u32,
        ret: f32,
        crashes: u32,
        fail_at: Option<u32>,
    }

    impl EnvClient for Fake {
        fn reset(&mut self, seed: u64) -> Result<ResetOut, EvalError> {
            *self = Fake {
                fail_at: self.fail_at,
                ..Fake::new()
            };
            Ok(ResetOut {
                seed,
                env_id: "Fake-v0".into(),
                obs: image(0),
                telemetry: CarTelemetry::default(),
            })
        }
        fn step(&mut self, a: &CarAction) -> Result<StepOut, EvalError> {
            if self.fail_at == Some(self.step) {
                return Err(EvalError::Env("stopped answering".into()));
            }
            self.step += 1;
            let crash = a.steer < 0.0;
            let reward = if crash {
                -1.0
            } else if self.step.is_multiple_of(2) {
                10.0
            } else {
                0.0
            };
            self.ret += reward;
            self.crashes += u32::from(crash);
            let done = self.step == 10;
            Ok(StepOut {
                reward,
                done,
                crash,
                obs: image(self.step),
                telemetry: CarTelemetry {
                    step: self.step,
                    action: *a,
                    off_road: crash,
                    ..Default::default()
                },
                episode: EpisodeEvent {
                    kind: u8::from(done),
                    seed: 0,
                    steps: self.step,
                    episode_return: self.ret,
                    grass_rate: self.crashes as f32 / self.step as f32,
                    end_reason: if done {
                        "time_limit".into()
                    } else {
                        String::new()
                    },
                    tiles_visited: self.step / 2,
                    ..Default::default()
                },
            })
        }
    }

    impl Fake {
        fn new() -> Self {
            Fake {
                step: 0,
                ret: 0.0,
                crashes: 0,
                fail_at: None,
            }
        }
    }

    /// Steers left on even steps (odd env steps, which give no reward); fails (bad
    /// observation) on step 4.
    struct Zigzag;
    impl Policy for Zigzag {
        fn name(&self) -> String {
            "zigzag".into()
        }
        fn reset(&mut self, _seed: u64) {}
        fn act(&mut self, o: &Observation<'_>) -> Result<CarAction, PolicyError> {
            if o.step == 4 {
                return Err(PolicyError::BadObservation("NaN in z".into()));
            }
            Ok(CarAction {
                steer: if o.step.is_multiple_of(2) { -1.0 } else { 0.0 },
                gas: 0.2,
                brake: if o.step == 7 { 0.3 } else { 0.0 },
            })
        }
        fn episode_extras(&self) -> Vec<(String, f64)> {
            vec![("fidelity".into(), 0.5)]
        }
    }

    #[test]
    fn an_episode_takes_the_simulators_figures_counts_safe_actions_and_records() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("zigzag.mcap");
        let mut rec = EpisodeRecorder::create(&path, "zigzag", BTreeMap::new()).expect("create");
        let mut env = Fake::new();
        let r = run_episode(&mut env, &mut Zigzag, 42, None, Some(&mut rec)).expect("episode");
        // Steps 0, 2, 6, 8 steer left (4 crashes); step 4 fails → the safe action (no crash).
        assert_eq!(r.steps, 10);
        assert_eq!(r.seed, 42);
        assert_eq!(r.safe_actions, 1);
        assert!((r.grass_rate - 0.4).abs() < 1e-6, "{}", r.grass_rate);
        // Rewards: env steps 2, 4, …, 10 give 10 (never crashing), 4 crashes give −1 each.
        assert!(
            (r.episode_return - 46.0).abs() < 1e-6,
            "{}",
            r.episode_return
        );
        assert_eq!(r.extras[0], ("fidelity".to_string(), 0.5));
        assert_eq!(r.extras[1].0, "braking");
        assert_eq!(r.end_reason, "time_limit");
        let rec2 = rec;
        let again = run_episode(&mut env, &mut Constant, 43, Some(3), None).expect("cut");
        assert_eq!((again.steps, again.end_reason.as_str()), (3, CUT));
        rec2.finish().expect("finish");
        let bag = BagReader::open(&path).expect("open");
        let base = recording_base("zigzag");
        assert_eq!(bag.count(&format!("{base}/obs")), 11);
        assert_eq!(bag.count(&format!("{base}/action")), 10);
        assert_eq!(bag.count(&format!("{base}/episode")), 2);
        let ends = driver_results(&path).expect("read back");
        assert_eq!(ends.len(), 1);
        assert!((ends[0].episode_return - 46.0).abs() < 1e-6);
        // The share of braking steps, from the telemetry, as run_episode counts it.
        let braked = |r: &EpisodeResult| r.extras.iter().find(|(k, _)| k == "braking").map(|x| x.1);
        // Step 7 brakes, and so does the safe action of step 4.
        assert_eq!(braked(&r), Some(0.2));
        assert_eq!(braked(&ends[0]), braked(&r));
        // No two crashes in a row: the longest stretch on the grass is one step.
        let run = |r: &EpisodeResult| r.extras.iter().find(|(k, _)| k == "grass_run").map(|x| x.1);
        assert_eq!(run(&r), Some(1.0));
        assert_eq!(run(&ends[0]), run(&r));
    }

    /// Steers left (onto the Fake's grass) on steps 2–5 and 8.
    struct Lost;
    impl Policy for Lost {
        fn name(&self) -> String {
            "lost".into()
        }
        fn reset(&mut self, _seed: u64) {}
        fn act(&mut self, o: &Observation<'_>) -> Result<CarAction, PolicyError> {
            let left = (2..=5).contains(&o.step) || o.step == 8;
            Ok(CarAction {
                steer: if left { -1.0 } else { 0.0 },
                gas: 0.2,
                brake: 0.0,
            })
        }
    }

    #[test]
    fn the_longest_stretch_on_the_grass_is_counted_apart_from_the_grass_rate() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("lost.mcap");
        let mut rec = EpisodeRecorder::create(&path, "lost", BTreeMap::new()).expect("create");
        let r = run_episode(&mut Fake::new(), &mut Lost, 1, None, Some(&mut rec)).expect("run");
        rec.finish().expect("finish");
        assert!((r.grass_rate - 0.5).abs() < 1e-6, "{}", r.grass_rate);
        let run = |r: &EpisodeResult| r.extras.iter().find(|(k, _)| k == "grass_run").map(|x| x.1);
        assert_eq!(run(&r), Some(4.0), "steps 2-5, not the one at 8");
        let back = driver_results(&path).expect("read back");
        assert_eq!(run(&back[0]), Some(4.0), "the same from the telemetry");
    }

    #[test]
    fn a_simulator_that_stops_answering_ends_the_run_with_its_message() {
        let mut env = Fake {
            fail_at: Some(5),
            ..Fake::new()
        };
        let e = run_episode(&mut env, &mut Constant, 1, None, None).expect_err("fails");
        assert!(e.to_string().contains("stopped answering"), "{e}");
    }
}
