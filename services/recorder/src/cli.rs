//! The command line of the `dropj-recorder` binary (the launcher forwards `dropj record …` and
//! `dropj bag …` here): `record` (the service of a process group), `bag record` (the same engine
//! standalone), `bag info`, `bag play`, `bag recover`. Only argument definitions, their checks
//! (`--check-args`, see [`Cli::problems`]) and their conversion into engine configurations live
//! here.

use dropj_bus::BusArgs;
use dropj_dataset::{Compression, WriteOptions};
use dropj_protocol::keys::KeyPattern;
use dropj_recorder::engine::RecorderConfig;
use dropj_recorder::play::{PlayOptions, parse_remap};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

/// Records dropj keys to MCAP, plays bags back, inspects and recovers them.
#[derive(Debug, clap::Parser)]
#[command(name = "dropj-recorder", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Top-level commands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Run the recorder service of a process group (records `dropj/<group>/**` unless told
    /// otherwise; start/stop/split on command over the bus, at `<recorder>/control`).
    Record(RecordArgs),
    /// Bag tools: record, info, play, recover.
    #[command(subcommand)]
    Bag(BagCommand),
}

/// `bag` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum BagCommand {
    /// Record without a running group (records `dropj/**` unless told otherwise).
    Record(RecordArgs),
    /// Topics, types, counts, duration, size and drops of recordings.
    Info(InfoArgs),
    /// Publish recordings on the bus with their original timing.
    Play(PlayArgs),
    /// Rewrite a recording cut short by a crash into a valid file with a summary.
    Recover(RecoverArgs),
}

fn parse_kv(s: &str) -> Result<(String, String), String> {
    let (k, v) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}` is not KEY=VALUE"))?;
    if k.is_empty() {
        return Err(format!("`{s}`: empty key"));
    }
    Ok((k.to_string(), v.to_string()))
}

/// Arguments of `record` and `bag record`.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    /// Bus flags.
    #[command(flatten)]
    pub bus: BusArgs,
    /// Directory the recording files go to.
    #[arg(short, long, default_value = "data/recordings")]
    pub out: PathBuf,
    /// File name prefix; files are `<name>_<index>.mcap` (default `rec-<unix seconds>`).
    #[arg(long)]
    pub name: Option<String>,
    /// Key expression to record (repeatable), e.g. `dropj/demo/simulator/**`.
    #[arg(short, long = "include")]
    pub include: Vec<String>,
    /// Key expression not to record (repeatable), e.g. `dropj/*/simulator/*/view`.
    #[arg(short = 'x', long = "exclude")]
    pub exclude: Vec<String>,
    /// Chunk compression: zstd, lz4 or none.
    #[arg(long, default_value = "zstd")]
    pub compression: Compression,
    /// Target uncompressed chunk size, MiB.
    #[arg(long, default_value_t = 4.0)]
    pub chunk_size_mib: f64,
    /// Start a new file when the current one reaches this size, MiB.
    #[arg(long)]
    pub split_size_mib: Option<f64>,
    /// Start a new file when the current one is this old, seconds.
    #[arg(long)]
    pub split_duration_secs: Option<f64>,
    /// Longest time a message stays in memory before it is on disk, ms (what a SIGKILL can lose).
    #[arg(long, default_value_t = 500)]
    pub flush_interval_ms: u64,
    /// Message type of keys outside the topic table: `KEY_EXPR=pkg/msg/Type` (repeatable).
    #[arg(long = "type", value_parser = parse_kv)]
    pub types: Vec<(String, String)>,
    /// Extra metadata for the recording, `KEY=VALUE` (repeatable), e.g. `seeds=0..99`.
    #[arg(long = "meta", value_parser = parse_kv)]
    pub meta: Vec<(String, String)>,
    /// Group file this recording belongs to (its text is stored in the metadata).
    #[arg(long, env = "DROPJ_GROUP_FILE")]
    pub group_file: Option<PathBuf>,
    /// Start stopped; recording begins on a `start` command.
    #[arg(long)]
    pub paused: bool,
    /// Stop and exit after this many seconds.
    #[arg(long)]
    pub duration_secs: Option<f64>,
    /// Samples buffered between the bus and the writer; when full, the bus is slowed down
    /// (publishers with blocking congestion control wait) instead of losing messages.
    #[arg(long, default_value_t = 8192)]
    pub queue: usize,
}

/// Why `pattern` is not a valid key expression, if it is not.
pub fn key_expr_problem(pattern: &str) -> Option<String> {
    KeyPattern::new(pattern).err().map(|e| e.to_string())
}

fn missing(what: &str, path: &std::path::Path) -> Option<String> {
    (!path.is_file()).then(|| format!("{what} {}: no such file", path.display()))
}

impl Cli {
    /// Every problem of the command line that parsing cannot see (what `--check-args`
    /// reports): files that must exist, key expressions, sizes, and the bus flags.
    pub fn problems(&self) -> Vec<String> {
        match &self.command {
            Command::Record(a) | Command::Bag(BagCommand::Record(a)) => a.problems(),
            Command::Bag(BagCommand::Info(a)) => a
                .files
                .iter()
                .filter_map(|f| missing("recording", f))
                .collect(),
            Command::Bag(BagCommand::Play(a)) => {
                let mut p = a.bus.problems();
                p.extend(a.files.iter().filter_map(|f| missing("recording", f)));
                p.extend(a.topics.iter().filter_map(|t| {
                    key_expr_problem(dropj_protocol::keys::key_of_recording_topic(t))
                }));
                p
            }
            Command::Bag(BagCommand::Recover(a)) => {
                missing("recording", &a.file).into_iter().collect()
            }
        }
    }
}

impl RecordArgs {
    /// The problems of these arguments (see [`Cli::problems`]).
    pub fn problems(&self) -> Vec<String> {
        let mut p = self.bus.problems();
        if self.out.exists() && !self.out.is_dir() {
            p.push(format!(
                "--out {}: exists and is not a directory",
                self.out.display()
            ));
        }
        p.extend(
            self.include
                .iter()
                .chain(&self.exclude)
                .filter_map(|k| key_expr_problem(k)),
        );
        p.extend(
            self.group_file
                .as_deref()
                .and_then(|g| missing("--group-file", g)),
        );
        let positive = [
            ("--chunk-size-mib", Some(self.chunk_size_mib)),
            ("--split-size-mib", self.split_size_mib),
            ("--split-duration-secs", self.split_duration_secs),
        ];
        for (flag, v) in positive {
            if let Some(v) = v
                && !(v > 0.0 && v.is_finite())
            {
                p.push(format!("{flag} {v}: must be a positive number"));
            }
        }
        if let Some(d) = self.duration_secs
            && !(d >= 0.0 && d.is_finite())
        {
            p.push(format!("--duration-secs {d}: must be zero or more"));
        }
        p
    }
}

fn mib(x: f64) -> u64 {
    (x.max(0.0) * 1024.0 * 1024.0) as u64
}

impl RecordArgs {
    /// The engine configuration, with the metadata that makes the recording self-describing.
    /// `include` is the resolved include list; `own_base` the recorder's own key prefix.
    pub fn recorder_config(&self, include: &[String], own_base: &str) -> RecorderConfig {
        let name = self.name.clone().unwrap_or_else(|| {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0);
            format!("rec-{secs}")
        });
        let mut metadata = BTreeMap::new();
        metadata.insert("group".into(), self.bus.group.clone());
        metadata.insert("include".into(), include.join(","));
        metadata.insert("exclude".into(), self.exclude.join(","));
        metadata.insert("compression".into(), self.compression.to_string());
        metadata.insert(
            "flush_interval_ms".into(),
            self.flush_interval_ms.to_string(),
        );
        metadata.insert(
            "command_line".into(),
            std::env::args().collect::<Vec<_>>().join(" "),
        );
        if let Some(g) = &self.group_file {
            metadata.insert("group_file".into(), g.display().to_string());
            match std::fs::read_to_string(g) {
                Ok(text) if text.len() <= 1 << 20 => {
                    metadata.insert("group_file_text".into(), text);
                }
                Ok(_) => {
                    tracing::warn!(file = %g.display(), "group file over 1 MiB: only its path is recorded")
                }
                Err(e) => tracing::warn!(file = %g.display(), "cannot read the group file: {e}"),
            }
        }
        for (k, v) in &self.meta {
            metadata.insert(k.clone(), v.clone());
        }
        RecorderConfig {
            out_dir: self.out.clone(),
            name,
            write: WriteOptions {
                compression: self.compression,
                chunk_size_bytes: mib(self.chunk_size_mib).max(1024),
                metadata,
            },
            split_size_bytes: self.split_size_mib.map(mib),
            split_duration: self
                .split_duration_secs
                .map(|s| Duration::from_secs_f64(s.max(0.001))),
            flush_interval: Duration::from_millis(self.flush_interval_ms.max(1)),
            type_overrides: self.types.clone(),
            never_record: vec![format!("{own_base}/**")],
        }
    }
}

/// Arguments of `bag info`.
#[derive(Debug, Clone, clap::Args)]
pub struct InfoArgs {
    /// Recordings (`.mcap` files).
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
}

/// Arguments of `bag play`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlayArgs {
    /// Bus flags.
    #[command(flatten)]
    pub bus: BusArgs,
    /// Recordings, played one after the other.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Playback speed factor (2 = twice as fast; 0 = as fast as possible).
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Play again from the start when done, until interrupted.
    #[arg(long = "loop")]
    pub looped: bool,
    /// Skip the first seconds of the recording.
    #[arg(long, default_value_t = 0.0)]
    pub start_offset_secs: f64,
    /// Only topics matching this key expression (repeatable).
    #[arg(long = "topic")]
    pub topics: Vec<String>,
    /// Publish keys starting with FROM under TO instead: `FROM:=TO` (repeatable).
    #[arg(long = "remap", value_parser = parse_remap)]
    pub remaps: Vec<(String, String)>,
    /// Before publishing a key the first time, wait up to this long for a subscriber.
    #[arg(long, default_value_t = 0.0)]
    pub wait_subscribers_secs: f64,
}

impl PlayArgs {
    /// The playback plan options.
    pub fn options(&self) -> PlayOptions {
        PlayOptions {
            files: self.files.clone(),
            topics: self.topics.clone(),
            remaps: self.remaps.clone(),
            start_offset_secs: self.start_offset_secs,
            rate: self.rate,
        }
    }
}

/// Arguments of `bag recover`.
#[derive(Debug, Clone, clap::Args)]
pub struct RecoverArgs {
    /// The damaged recording.
    pub file: PathBuf,
    /// Output file (default: `<file stem>.recovered.mcap` next to it).
    #[arg(short, long)]
    pub out: Option<PathBuf>,
    /// Compression of the rewritten file.
    #[arg(long, default_value = "zstd")]
    pub compression: Compression,
}

impl RecoverArgs {
    /// The output path.
    pub fn out_path(&self) -> PathBuf {
        self.out.clone().unwrap_or_else(|| {
            let stem = self
                .file
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            self.file.with_file_name(format!("{stem}.recovered.mcap"))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[test]
    fn cli_parses_every_subcommand() {
        let c = Cli::try_parse_from([
            "dropj-recorder",
            "bag",
            "record",
            "--out",
            "/tmp/x",
            "-i",
            "dropj/a/**",
            "--compression",
            "lz4",
            "--split-size-mib",
            "8",
            "--meta",
            "seeds=1..3",
            "--type",
            "dropj/a/b/c/d=dropj_msgs/msg/CarAction",
        ])
        .expect("bag record");
        let Command::Bag(BagCommand::Record(r)) = c.command else {
            panic!("wrong subcommand")
        };
        let cfg = r.recorder_config(&r.include, "dropj/default/recorder/recorder");
        assert_eq!(cfg.split_size_bytes, Some(8 * 1024 * 1024));
        assert_eq!(cfg.write.compression, Compression::Lz4);
        assert_eq!(cfg.write.metadata["seeds"], "1..3");
        assert!(
            Cli::try_parse_from(["dropj-recorder", "bag", "record", "--compression", "brotli"])
                .is_err()
        );
        let c = Cli::try_parse_from([
            "dropj-recorder",
            "bag",
            "play",
            "a.mcap",
            "--rate",
            "2",
            "--remap",
            "dropj/a:=dropj/b",
            "--loop",
        ])
        .expect("play");
        let Command::Bag(BagCommand::Play(p)) = c.command else {
            panic!("wrong subcommand")
        };
        assert!(p.looped);
        assert_eq!(
            p.remaps,
            vec![("dropj/a".to_string(), "dropj/b".to_string())]
        );
        let c = Cli::try_parse_from(["dropj-recorder", "bag", "recover", "/d/x.mcap"])
            .expect("recover");
        let Command::Bag(BagCommand::Recover(r)) = c.command else {
            panic!("wrong subcommand")
        };
        assert_eq!(r.out_path(), PathBuf::from("/d/x.recovered.mcap"));
        assert!(Cli::try_parse_from(["dropj-recorder", "bag", "info"]).is_err());
        assert!(Cli::try_parse_from(["dropj-recorder", "record", "--paused"]).is_ok());
    }

    #[test]
    fn problems_name_every_bad_argument() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = dir.path().join("f");
        std::fs::write(&file, "x").expect("write");
        let c = Cli::try_parse_from([
            "dropj-recorder",
            "record",
            "--out",
            &file.display().to_string(),
            "-i",
            "dropj/**/a**b",
            "--chunk-size-mib",
            "0",
            "--connect",
            "tcp/127.0.0.1:99999",
            "--group-file",
            "/no/such/group.toml",
        ])
        .expect("parses");
        let p = c.problems();
        assert_eq!(p.len(), 5, "{p:#?}");
        for want in [
            "99999",
            "not a directory",
            "a**b",
            "group.toml",
            "--chunk-size-mib",
        ] {
            assert!(p.iter().any(|x| x.contains(want)), "{want} not in {p:#?}");
        }
        let ok =
            Cli::try_parse_from(["dropj-recorder", "record", "--out", "/tmp/x"]).expect("parses");
        assert_eq!(ok.problems(), Vec::<String>::new());
        let c = Cli::try_parse_from(["dropj-recorder", "bag", "play", "/no/such.mcap"])
            .expect("parses");
        assert_eq!(c.problems().len(), 1);
    }
}
