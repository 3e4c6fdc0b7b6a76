//! What the `dropj-dream-play` commands do, without the bus: their flags (the bus flags are the
//! binary's), the checks `--check-args` reports, loading the model and making the run of a
//! session, and the lines printed when one ends. `main.rs` adds the bus flags and calls these.

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Duration;

use crate::PlayError;
use crate::model::{DreamModel, Grounding};
use crate::record::{RepairReport, RunMeta};
use crate::session::Run;
use crate::start::{EnvKind, WARMUP_STEPS, start_states};
use crate::synth::{EpisodeReport, SynthConfig};
use crate::web::{self, Counters, PlayReport};

/// A session that cannot start.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The sampling temperature is not a positive number.
    #[error("--temperature must be > 0, got {0}")]
    Temperature(f32),
    /// The recordings gave no start state.
    #[error("finding start states")]
    StartStates(#[source] PlayError),
    /// Settings of the synthetic player outside their ranges, `; `-separated.
    #[error("{0}")]
    Ranges(String),
    /// The step rate of browser play is outside (0, [`web::MAX_RATE_HZ`]].
    #[error("--rate must be in (0, {max}] steps/s, got {rate}")]
    Rate {
        /// The rate given.
        rate: f64,
        /// The largest allowed.
        max: f64,
    },
}

/// The flags every playing command shares (`synth`, `play`), the bus flags aside.
#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
    /// World-model checkpoint directory.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Real recordings (MCAP files or directories) to take the start states from.
    #[arg(long, num_args = 1.., required = true)]
    pub recordings: Vec<PathBuf>,
    /// Directory of dataset D (`dream-<episode>.mcap`; a restarted run continues there).
    #[arg(long)]
    pub out: PathBuf,
    /// Environment of the start states.
    #[arg(long, value_enum, default_value_t = EnvKind::Cr)]
    pub env: EnvKind,
    /// Episodes D should hold (T); a restarted run plays the missing ones.
    #[arg(long, default_value_t = 10)]
    pub episodes: u64,
    /// Steps per episode (L).
    #[arg(long, default_value_t = 1000)]
    pub steps: u32,
    /// Sampling temperature τ of the dream step.
    #[arg(long, default_value_t = 1.0)]
    pub temperature: f32,
    /// Grounding of each dream step (beyond the paper): reencode = z <- mu(decode(z)), which
    /// keeps long dreams on the VAE's manifold; off = the reference's step (a residual-head
    /// model's dreams then break into pure green/white frames after about 70 steps); auto =
    /// reencode for a residual MDN head (the quick preset), off for the reference's head.
    #[arg(long, value_enum, default_value_t = Grounding::Auto)]
    pub grounding: Grounding,
    /// Seed of the start-state choice, the sampler and the player.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Do not write the decoded frames (D then holds the states only; `Dataset` cannot load
    /// its episodes, the frames can be decoded again from z).
    #[arg(long)]
    pub no_frames: bool,
    /// Before playing, compare the checkpoint's hash with the model-version of every live
    /// world-model service of the group, and refuse a mismatch.
    #[arg(long)]
    pub check_bus: bool,
}

/// Where a session's D is named: the group and the instance (`dream0` unless given).
#[derive(Debug, Clone, Copy)]
pub struct Naming<'a> {
    /// The group.
    pub group: &'a str,
    /// The instance, if the bus flags name one.
    pub instance: Option<&'a str>,
}

impl Naming<'_> {
    fn instance(&self) -> String {
        self.instance.unwrap_or("dream0").to_string()
    }
}

impl RunArgs {
    /// What `--check-args` reports about these flags.
    pub fn problems(&self) -> Vec<String> {
        let mut p = input_problems(&self.checkpoint, &self.recordings);
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            p.push(format!("--temperature {}: must be > 0", self.temperature));
        }
        if self.steps == 0 || self.episodes == 0 {
            p.push("--steps and --episodes must be at least 1".into());
        }
        p
    }

    /// The checkpoint's model, with the grounding asked for.
    pub fn load_model(&self) -> Result<DreamModel, PlayError> {
        let mut model = DreamModel::load(&self.checkpoint)?;
        model.set_grounding(self.grounding);
        Ok(model)
    }

    /// The run of a session: the start states from the recordings and what D's metadata
    /// says (the player, its settings and rate).
    pub fn prepare<'m>(
        &self,
        model: &'m DreamModel,
        naming: Naming,
        player: String,
        player_config: String,
        rate_hz: f64,
    ) -> Result<Run<'m>, SetupError> {
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return Err(SetupError::Temperature(self.temperature));
        }
        let starts = start_states(model, &self.recordings, self.env, self.seed)
            .map_err(SetupError::StartStates)?;
        tracing::info!(
            count = starts.len(),
            first = %starts[0].source,
            "start states from real recordings"
        );
        Ok(Run {
            model,
            meta: RunMeta {
                group: naming.group.to_string(),
                instance: naming.instance(),
                model_hash: model.hash().to_string(),
                checkpoint: self.checkpoint.display().to_string(),
                env: self.env,
                player,
                player_config,
                rate_hz,
                temperature: self.temperature,
                steps_per_episode: self.steps,
                seed: self.seed,
                start_sources: starts.iter().map(|s| s.source.clone()).collect(),
                frames: !self.no_frames,
                flush_every: Duration::from_millis(500),
            },
            starts,
            out: self.out.clone(),
        })
    }
}

/// The synthetic player's flags.
#[derive(clap::Args, Debug, Clone)]
pub struct SynthFlags {
    /// Target fraction of steps with green under the car.
    #[arg(long, default_value_t = 0.2)]
    pub unsafe_rate: f64,
    /// Probability that a block of 10 steps brakes instead of driving (beyond the paper: the
    /// paper's players braked; 0 keeps the player of earlier D, which never brakes).
    #[arg(long, default_value_t = 0.0)]
    pub brake_prob: f64,
    /// Brake strength of a braking block, 0..1.
    #[arg(long, default_value_t = 0.5)]
    pub brake: f32,
    /// Episodes stepped together.
    #[arg(long, default_value_t = 4)]
    pub batch: usize,
    /// Nominal steps per second of D's stamps (the player itself is unthrottled).
    #[arg(long, default_value_t = 33.0)]
    pub rate: f64,
}

impl SynthFlags {
    /// The settings outside their ranges, one line each.
    pub fn ranges(&self) -> Vec<String> {
        [
            ("--unsafe-rate", self.unsafe_rate),
            ("--brake-prob", self.brake_prob),
            ("--brake", f64::from(self.brake)),
        ]
        .into_iter()
        .filter(|(_, v)| !(0.0..=1.0).contains(v))
        .map(|(flag, v)| format!("{flag} {v}: must be in 0..1"))
        .collect()
    }

    /// The settings outside their ranges as one error, if any.
    pub fn check(&self) -> Result<(), SetupError> {
        let bad = self.ranges();
        if bad.is_empty() {
            Ok(())
        } else {
            Err(SetupError::Ranges(bad.join("; ")))
        }
    }

    /// What `--check-args` reports about these flags.
    pub fn problems(&self) -> Vec<String> {
        let mut p = self.ranges();
        if self.batch == 0 {
            p.push("--batch 0: must be at least 1".into());
        }
        p
    }

    /// The player's configuration, seeded with `seed`.
    pub fn config(&self, seed: u64) -> SynthConfig {
        SynthConfig {
            unsafe_rate: self.unsafe_rate,
            brake_prob: self.brake_prob,
            brake: self.brake,
            seed,
            ..SynthConfig::default()
        }
    }
}

/// Browser play's flags.
#[derive(clap::Args, Debug, Clone)]
pub struct PlayFlags {
    /// Steps per second (the paper's 10 episodes x 30 s of 1000 steps: 33), at most 50.
    #[arg(long, default_value_t = 33.0)]
    pub rate: f64,
    /// Port on 127.0.0.1 (0: any free port).
    #[arg(long, default_value_t = 8090)]
    pub port: u16,
    /// Who plays (the labeller id written into D's metadata as `human:<id>`).
    #[arg(long, default_value = "anonymous")]
    pub labeller: String,
}

impl PlayFlags {
    fn rate_ok(&self) -> bool {
        self.rate > 0.0 && self.rate <= web::MAX_RATE_HZ
    }

    /// The step rate, refused outside (0, [`web::MAX_RATE_HZ`]].
    pub fn check(&self) -> Result<(), SetupError> {
        if self.rate_ok() {
            Ok(())
        } else {
            Err(SetupError::Rate {
                rate: self.rate,
                max: web::MAX_RATE_HZ,
            })
        }
    }

    /// What `--check-args` reports about these flags.
    pub fn problems(&self) -> Vec<String> {
        if self.rate_ok() {
            Vec::new()
        } else {
            vec![format!(
                "--rate {}: must be in (0, {}] steps/s",
                self.rate,
                web::MAX_RATE_HZ
            )]
        }
    }

    /// The player D's metadata names, and its settings.
    pub fn player(&self) -> (String, String) {
        (
            format!("human:{}", self.labeller),
            serde_json::json!({ "keys": "arrows", "rate_hz": self.rate }).to_string(),
        )
    }
}

/// The flags of `real` (D from real recordings), the bus flags aside.
#[derive(clap::Args, Debug, Clone)]
pub struct RealFlags {
    /// World-model checkpoint directory.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Real recordings (MCAP files or directories) whose episodes become D.
    #[arg(long, num_args = 1.., required = true)]
    pub recordings: Vec<PathBuf>,
    /// Directory of the D written (`dream-<episode>.mcap`; a restarted run continues there).
    #[arg(long)]
    pub out: PathBuf,
    /// Environment of the real episodes taken (the start-state rules below are dream play's:
    /// here every episode starts at step 50).
    #[arg(long, value_enum, default_value_t = EnvKind::Cr)]
    pub env: EnvKind,
    /// Episodes D should hold, one real episode each.
    #[arg(long, default_value_t = 10)]
    pub episodes: u64,
    /// Steps per episode at most (after the 50 of (c, h) warm-up).
    #[arg(long, default_value_t = 1000)]
    pub steps: u32,
    /// Seed of the order the real episodes are taken in.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl RealFlags {
    /// What `--check-args` reports about these flags.
    pub fn problems(&self) -> Vec<String> {
        let mut p = input_problems(&self.checkpoint, &self.recordings);
        if self.steps == 0 || self.episodes == 0 {
            p.push("--steps and --episodes must be at least 1".into());
        }
        p
    }

    /// The checkpoint's model, ungrounded: the real μ replaces every predicted z, so there is
    /// no grounding step to pay for.
    pub fn load_model(&self) -> Result<DreamModel, PlayError> {
        let mut model = DreamModel::load(&self.checkpoint)?;
        model.set_grounding(Grounding::Off);
        Ok(model)
    }

    /// What D's metadata says of real episodes tracked by `model`.
    pub fn meta(&self, model: &DreamModel, naming: Naming) -> Result<RunMeta, serde_json::Error> {
        Ok(RunMeta {
            group: naming.group.to_string(),
            instance: naming.instance(),
            model_hash: model.hash().to_string(),
            checkpoint: self.checkpoint.display().to_string(),
            env: self.env,
            player: "real".into(),
            player_config: serde_json::to_string(&serde_json::json!({
                "recordings": self.recordings,
                "warmup_steps": WARMUP_STEPS,
                "tracking": "mean(0.1), the real mu replacing z",
            }))?,
            rate_hz: 50.0,
            temperature: 0.1,
            steps_per_episode: self.steps,
            seed: self.seed,
            start_sources: Vec::new(),
            frames: true,
            flush_every: Duration::from_millis(500),
        })
    }

    /// Writes the missing episodes of D; `progress(done)` after each.
    pub fn write(
        &self,
        model: &DreamModel,
        meta: &RunMeta,
        mut progress: impl FnMut(u64),
    ) -> Result<Vec<EpisodeReport>, PlayError> {
        crate::real::write_real(
            model,
            &self.recordings,
            self.env,
            meta,
            &self.out,
            self.episodes,
            |done, _| progress(done),
        )
    }
}

/// `--checkpoint` not readable, `--recordings` missing.
pub fn input_problems(checkpoint: &Path, recordings: &[PathBuf]) -> Vec<String> {
    let mut p = Vec::new();
    if let Err(e) = dropj_model_wm::checkpoint::read_manifest(checkpoint) {
        p.push(format!(
            "--checkpoint {}: not a readable checkpoint: {e:#}",
            checkpoint.display()
        ));
    }
    for r in recordings.iter().filter(|r| !r.exists()) {
        p.push(format!(
            "--recordings {}: no such file or directory",
            r.display()
        ));
    }
    p
}

/// What `--check-args` reports about `repair`'s files.
pub fn repair_problems(files: &[PathBuf]) -> Vec<String> {
    files
        .iter()
        .filter(|f| !f.is_file())
        .map(|f| format!("{}: no such file", f.display()))
        .collect()
}

/// The line saying that `out` holds every episode asked for already (`first`, the next one,
/// is not below `episodes`), with what there is not `to_do` then; none when some are missing.
pub fn nothing_left(out: &Path, first: u64, episodes: u64, to_do: &str) -> Option<String> {
    (first >= episodes).then(|| {
        format!(
            "{} already holds episodes 0..{first}; nothing to {to_do} (raise --episodes)",
            out.display()
        )
    })
}

/// Steps and unsafe steps of the episodes played.
fn totals(reports: &[EpisodeReport]) -> (u64, u64) {
    let steps: u64 = reports.iter().map(|r| u64::from(r.steps)).sum();
    let unsafe_steps: u64 = reports.iter().map(|r| u64::from(r.unsafe_steps)).sum();
    (steps, unsafe_steps)
}

/// The line `synth` prints: episodes `first..episodes` played into `out` in `secs`.
pub fn synth_summary(
    first: u64,
    episodes: u64,
    out: &Path,
    reports: &[EpisodeReport],
    secs: f64,
    unsafe_rate: f64,
) -> String {
    let (steps, unsafe_steps) = totals(reports);
    format!(
        "played episodes {first}..{} into {}: {steps} steps in {secs:.1} s ({:.0} steps/s), \
         unsafe {:.1} % (target {:.1} %)",
        episodes,
        out.display(),
        steps as f64 / secs.max(1e-9),
        100.0 * unsafe_steps as f64 / steps.max(1) as f64,
        100.0 * unsafe_rate
    )
}

/// The line `real` prints: episodes `first..episodes` written into `out` in `secs`.
pub fn real_summary(
    first: u64,
    episodes: u64,
    out: &Path,
    reports: &[EpisodeReport],
    secs: f64,
) -> String {
    let (steps, unsafe_steps) = totals(reports);
    format!(
        "wrote real episodes {first}..{} into {}: {steps} steps in {:.1} s, unsafe {:.1} %",
        episodes,
        out.display(),
        secs,
        100.0 * unsafe_steps as f64 / steps.max(1) as f64
    )
}

/// The line `play` prints when the session ends: what was written and what was ignored.
pub fn play_summary(report: &PlayReport, out: &Path, counters: &Counters) -> String {
    let n = |x: &std::sync::atomic::AtomicU64| x.load(Ordering::Relaxed);
    format!(
        "dream play: {} steps in {} episodes written to {}; ignored {} bad messages, {} unknown \
         keys, {} flooded events; {} page connections",
        report.steps,
        report.episodes.len(),
        out.display(),
        n(&counters.bad_messages),
        n(&counters.unknown_keys),
        n(&counters.flooded),
        n(&counters.connects)
    )
}

/// The line `repair` prints for one file.
pub fn repair_summary(file: &Path, r: &RepairReport) -> String {
    format!(
        "{}: {} messages, {} steps{}",
        file.display(),
        r.messages,
        r.steps,
        if r.closed { ", closed as aborted" } else { "" }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(steps: u32, unsafe_steps: u32) -> EpisodeReport {
        EpisodeReport {
            episode: 0,
            steps,
            unsafe_steps,
            path: String::new(),
        }
    }

    #[test]
    fn flags_out_of_range_are_named() {
        let synth = SynthFlags {
            unsafe_rate: 1.5,
            brake_prob: 0.0,
            brake: -0.5,
            batch: 0,
            rate: 33.0,
        };
        assert_eq!(
            synth.problems(),
            [
                "--unsafe-rate 1.5: must be in 0..1",
                "--brake -0.5: must be in 0..1",
                "--batch 0: must be at least 1"
            ]
        );
        assert_eq!(
            synth.check().expect_err("out of range").to_string(),
            "--unsafe-rate 1.5: must be in 0..1; --brake -0.5: must be in 0..1"
        );
        let play = PlayFlags {
            rate: 60.0,
            port: 0,
            labeller: "ann".into(),
        };
        assert_eq!(play.problems(), ["--rate 60: must be in (0, 50] steps/s"]);
        assert_eq!(
            play.check().expect_err("too fast").to_string(),
            "--rate must be in (0, 50] steps/s, got 60"
        );
        assert_eq!(play.player().0, "human:ann");
    }

    #[test]
    fn missing_inputs_are_named() {
        let dir = tempfile::tempdir().expect("temp dir");
        let p = input_problems(&dir.path().join("ckpt"), &[dir.path().join("rec.mcap")]);
        assert_eq!(p.len(), 2, "{p:#?}");
        assert!(p[0].starts_with("--checkpoint "), "{}", p[0]);
        assert!(
            p[1].ends_with("rec.mcap: no such file or directory"),
            "{}",
            p[1]
        );
        assert_eq!(repair_problems(&[dir.path().join("x.mcap")]).len(), 1);
    }

    #[test]
    fn summaries_say_what_was_done() {
        let out = Path::new("d");
        assert_eq!(nothing_left(out, 3, 5, "play"), None);
        assert_eq!(
            nothing_left(out, 5, 5, "play").as_deref(),
            Some("d already holds episodes 0..5; nothing to play (raise --episodes)")
        );
        let reports = [report(100, 10), report(300, 30)];
        assert_eq!(
            synth_summary(2, 4, out, &reports, 2.0, 0.2),
            "played episodes 2..4 into d: 400 steps in 2.0 s (200 steps/s), unsafe 10.0 % \
             (target 20.0 %)"
        );
        assert_eq!(
            real_summary(0, 2, out, &reports, 1.5),
            "wrote real episodes 0..2 into d: 400 steps in 1.5 s, unsafe 10.0 %"
        );
    }
}
