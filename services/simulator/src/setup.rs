//! What the `dropj-simulator` subcommands make of their arguments, without the CLI: the env and
//! the config files ([`sim_config`], [`mix_config`], [`driver_kind`]), the plan and the output
//! file of `collect` ([`CollectArgs`]), the line `collect` prints ([`summary_line`]), and the
//! checks `--check-args` reports beyond the bus flags ([`coverage_problems`],
//! [`bind_problem`]). `main.rs` parses the flags and calls these; nothing here touches the
//! bus.

use crate::collect::{CollectPlan, DriverKind};
use crate::config::{ConfigError, EnvKind, SimConfig};
use crate::coverage::{CoverageError, CoverageReport, coverage_of};
use crate::driver::DriverConfig;
use crate::mix::MixConfig;
use dropj_dataset::BagSummary;
use std::path::{Path, PathBuf};

/// The candidate window `collect --report` uses (the planner's horizon, as `coverage`'s default).
pub const REPORT_WINDOW: usize = 15;
/// The per-component tolerance `collect --report` uses (as `coverage`'s default).
pub const REPORT_TOLERANCE: f32 = 0.2;

/// An argument the simulator cannot use.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// `--env` names no env.
    #[error("unknown env `{0}` (cr, ocr-chuck, ocr-cars)")]
    UnknownEnv(String),
    /// `--driver` names no driver.
    #[error("unknown driver `{0}` (scripted, mix)")]
    UnknownDriver(String),
    /// A config file could not be read.
    #[error("reading {}", .path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A `SimConfig` file was refused.
    #[error("parsing {}", .path.display())]
    SimConfig {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: ConfigError,
    },
    /// A `MixConfig` file was refused.
    #[error("parsing {}", .path.display())]
    MixConfig {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: toml::de::Error,
    },
}

fn read(path: &Path) -> Result<String, SetupError> {
    std::fs::read_to_string(path).map_err(|source| SetupError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// The driver mix of `--mix-config` (the defaults without one).
pub fn mix_config(path: Option<&Path>) -> Result<MixConfig, SetupError> {
    match path {
        Some(p) => toml::from_str(&read(p)?).map_err(|source| SetupError::MixConfig {
            path: p.to_path_buf(),
            source,
        }),
        None => Ok(MixConfig::default()),
    }
}

/// The driver `--driver` names.
pub fn driver_kind(name: &str) -> Result<DriverKind, SetupError> {
    DriverKind::parse(name).ok_or_else(|| SetupError::UnknownDriver(name.to_string()))
}

/// The env configuration of `--env` and `--config` (the file's `kind` is replaced by `env`).
pub fn sim_config(env: &str, path: Option<&Path>) -> Result<SimConfig, SetupError> {
    let kind = EnvKind::parse(env).ok_or_else(|| SetupError::UnknownEnv(env.to_string()))?;
    let mut cfg = match path {
        Some(p) => SimConfig::from_toml(&read(p)?).map_err(|source| SetupError::SimConfig {
            path: p.to_path_buf(),
            source,
        })?,
        None => SimConfig::default(),
    };
    cfg.kind = kind;
    Ok(cfg)
}

/// The arguments of `collect`.
#[derive(Debug, Clone)]
pub struct CollectArgs {
    /// Environment: cr, ocr-chuck or ocr-cars.
    pub env: String,
    /// Episodes to record.
    pub episodes: u32,
    /// Output folder.
    pub out: PathBuf,
    /// Seed of the first episode.
    pub seed: u64,
    /// A SimConfig TOML file.
    pub config: Option<PathBuf>,
    /// Deliberate grass excursions per simulated minute (scripted driver only).
    pub excursions_per_min: Option<f32>,
    /// Driver: `scripted` or `mix`.
    pub driver: String,
    /// A MixConfig TOML file.
    pub mix_config: Option<PathBuf>,
}

impl CollectArgs {
    /// What to collect: the env, the driver and its configuration, the episodes and seed, in
    /// the `collect` group as instance `sim0`.
    pub fn plan(&self) -> Result<CollectPlan, SetupError> {
        let sim = sim_config(&self.env, self.config.as_deref())?;
        let driver_kind = driver_kind(&self.driver)?;
        let mix = mix_config(self.mix_config.as_deref())?;
        let mut driver = DriverConfig::default();
        if let Some(r) = self.excursions_per_min {
            driver.excursions_per_min = r;
        }
        Ok(CollectPlan {
            sim,
            driver_kind,
            driver,
            mix,
            episodes: self.episodes,
            seed: self.seed,
            group: "collect".into(),
            instance: "sim0".into(),
        })
    }

    /// The recording's path: `<out>/<env>-s<seed>-n<episodes>.mcap`.
    pub fn path(&self) -> PathBuf {
        self.out.join(format!(
            "{}-s{}-n{}.mcap",
            self.env, self.seed, self.episodes
        ))
    }
}

/// The line `collect` prints about its recording: path, messages, size, simulated time and the
/// messages per topic.
pub fn summary_line(summary: &BagSummary) -> String {
    let per_topic: Vec<String> = summary
        .topic_counts
        .iter()
        .map(|(topic, n)| format!("{n} on {topic}"))
        .collect();
    format!(
        "wrote {} ({} messages, {:.1} MB, {:.1} s simulated): {}",
        summary.path.display(),
        summary.message_count,
        summary.size_bytes as f64 / 1e6,
        (summary.end_ns - summary.start_ns) as f64 / 1e9,
        per_topic.join(", ")
    )
}

/// The coverage figures `collect --report` prints about a new recording.
pub fn collect_report(path: PathBuf) -> Result<CoverageReport, CoverageError> {
    coverage_of(&[path], REPORT_WINDOW, REPORT_TOLERANCE)
}

/// What `--check-args` reports about `coverage`'s arguments: missing paths, a window under 2.
pub fn coverage_problems(paths: &[PathBuf], window: usize) -> Vec<String> {
    let mut p: Vec<String> = paths
        .iter()
        .filter(|p| !p.exists())
        .map(|path| format!("{} does not exist", path.display()))
        .collect();
    if window < 2 {
        p.push("--window must be at least 2".into());
    }
    p
}

/// What `--check-args` reports about `play --bind`: an address that is not `<ip>:<port>`.
pub fn bind_problem(bind: &str) -> Option<String> {
    bind.parse::<std::net::SocketAddr>()
        .is_err()
        .then(|| format!("--bind `{bind}` is not a <ip>:<port> address"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The chain `main` prints (`dropj-simulator: error: <chain>`).
    fn chain(e: SetupError) -> String {
        format!("{:#}", anyhow::Error::from(e))
    }

    fn collect_args() -> CollectArgs {
        CollectArgs {
            env: "ocr-chuck".into(),
            episodes: 3,
            out: PathBuf::from("data/collect"),
            seed: 7,
            config: None,
            excursions_per_min: None,
            driver: "scripted".into(),
            mix_config: None,
        }
    }

    #[test]
    fn unknown_names_say_what_is_known() {
        assert_eq!(
            chain(sim_config("mars", None).expect_err("no such env")),
            "unknown env `mars` (cr, ocr-chuck, ocr-cars)"
        );
        assert_eq!(
            chain(driver_kind("robot").expect_err("no such driver")),
            "unknown driver `robot` (scripted, mix)"
        );
        assert_eq!(driver_kind("mix").expect("mix"), DriverKind::Mix);
    }

    #[test]
    fn config_files_name_the_file_then_the_cause() {
        let dir = tempfile::tempdir().expect("temp dir");
        let missing = dir.path().join("missing.toml");
        let e = chain(sim_config("cr", Some(&missing)).expect_err("missing file"));
        assert!(
            e.starts_with(&format!("reading {}: ", missing.display())),
            "{e}"
        );
        let bad = dir.path().join("bad.toml");
        std::fs::write(&bad, "no_such_field = 1\n").expect("write");
        let e = chain(sim_config("cr", Some(&bad)).expect_err("unknown field"));
        assert!(
            e.starts_with(&format!("parsing {}: ", bad.display())),
            "{e}"
        );
        let e = chain(mix_config(Some(&bad)).expect_err("unknown field"));
        assert!(
            e.starts_with(&format!("parsing {}: ", bad.display())),
            "{e}"
        );
        assert!(mix_config(None).is_ok());
    }

    #[test]
    fn the_env_flag_replaces_the_kind_of_the_config_file() {
        let dir = tempfile::tempdir().expect("temp dir");
        let file = dir.path().join("sim.toml");
        std::fs::write(&file, toml::to_string(&SimConfig::default()).expect("toml"))
            .expect("write");
        let cfg = sim_config("ocr-cars", Some(&file)).expect("config");
        assert_eq!(cfg.kind, EnvKind::parse("ocr-cars").expect("kind"));
    }

    #[test]
    fn a_collect_plan_follows_its_arguments() {
        let mut args = collect_args();
        args.excursions_per_min = Some(2.5);
        let plan = args.plan().expect("plan");
        assert_eq!(plan.sim.kind, EnvKind::parse("ocr-chuck").expect("kind"));
        assert_eq!(plan.driver_kind, DriverKind::Scripted);
        assert_eq!(plan.driver.excursions_per_min, 2.5);
        assert_eq!((plan.episodes, plan.seed), (3, 7));
        assert_eq!(
            (plan.group.as_str(), plan.instance.as_str()),
            ("collect", "sim0")
        );
        assert_eq!(
            args.path(),
            PathBuf::from("data/collect/ocr-chuck-s7-n3.mcap")
        );
        args.driver = "robot".into();
        assert!(args.plan().is_err());
    }

    #[test]
    fn the_summary_line_gives_size_time_and_topics() {
        let summary = BagSummary {
            path: PathBuf::from("out/cr-s0-n1.mcap"),
            message_count: 3,
            topic_counts: [("/a".to_string(), 2), ("/b".to_string(), 1)]
                .into_iter()
                .collect(),
            start_ns: 1_000_000_000,
            end_ns: 3_500_000_000,
            size_bytes: 2_345_678,
        };
        assert_eq!(
            summary_line(&summary),
            "wrote out/cr-s0-n1.mcap (3 messages, 2.3 MB, 2.5 s simulated): 2 on /a, 1 on /b"
        );
    }

    #[test]
    fn check_args_problems_of_coverage_and_play() {
        let dir = tempfile::tempdir().expect("temp dir");
        let missing = dir.path().join("none.mcap");
        assert_eq!(
            coverage_problems(&[dir.path().to_path_buf(), missing.clone()], 1),
            vec![
                format!("{} does not exist", missing.display()),
                "--window must be at least 2".to_string()
            ]
        );
        assert!(coverage_problems(&[dir.path().to_path_buf()], 2).is_empty());
        assert_eq!(bind_problem("127.0.0.1:8765"), None);
        assert_eq!(
            bind_problem("localhost").as_deref(),
            Some("--bind `localhost` is not a <ip>:<port> address")
        );
    }
}
