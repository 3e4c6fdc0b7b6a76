//! Dataset D: every dream episode as one ROS 2 MCAP file written through `dropj-dataset`'s
//! `BagWriter`, `dream-<episode:05>.mcap` in the output directory, so that a restarted session
//! continues with the next episode number ([`next_episode`]) and `Dataset` loads D's episodes
//! like any recording.
//!
//! Topics under `/dropj/<group>/dream-play/<instance>` (one environment, `env_index` 0):
//! - `episode` (`EpisodeEvent`): start, and end with the steps and the unsafe fraction as
//!   `grass_rate`;
//! - `state` (`WmDreamState`, frame left empty): the dream state `[z, c, h]` and the step
//!   index, with the model hash and the episode as `session`, for steps 0 … L;
//! - `telemetry` (`CarTelemetry`): the step index, the raw action that led to the step (zero
//!   at step 0) and `off_road` = green under the car in the decoded frame;
//! - `action_scaled` (`CarAction`): the same action scaled to [−1, 1] (§4), steps 1 … L;
//! - `obs` (`sensor_msgs/Image`, `rgb8`): the decoded frame of each step, unless frames are
//!   turned off (then `Dataset` skips the episodes for want of frames; the state topic still
//!   holds everything, and a frame can be decoded again from z).
//!
//! Header stamps are the dream's own clock, step × 1/rate; log times are the wall clock. The
//! `dropj` metadata record names the model hash, the checkpoint, the start-state source, the
//! player (labeller id or `synthetic` with its config) and the rate. Chunks are flushed at
//! least every `flush_every` (1 s by default, also while paused through [`EpisodeWriter::tick`]),
//! so a kill -9 loses at most that much and `dropj bag recover` repairs the file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use dropj_dataset::{BagSummary, BagWriter, WriteOptions};
use dropj_model_wm::WorldModelState;
use dropj_protocol::msg::{
    CarAction, CarTelemetry, EpisodeEvent, Header, Image, Time, WmDreamState,
};
use serde::Serialize;

use crate::PlayError;
use crate::keys::scale_action;

/// What every episode of a run shares, written into each file's metadata.
#[derive(Debug, Clone, Serialize)]
pub struct RunMeta {
    /// Group and instance naming the topics.
    pub group: String,
    /// Instance name.
    pub instance: String,
    /// SHA-256 of the world model's weights.
    pub model_hash: String,
    /// Checkpoint directory.
    pub checkpoint: String,
    /// Environment of the start states.
    pub env: crate::start::EnvKind,
    /// `human:<labeller id>` or `synthetic`.
    pub player: String,
    /// The player's configuration, JSON.
    pub player_config: String,
    /// Nominal steps per second.
    pub rate_hz: f64,
    /// Sampling temperature τ.
    pub temperature: f32,
    /// Steps per episode L.
    pub steps_per_episode: u32,
    /// Seed of the run.
    pub seed: u64,
    /// Every start state of the run, in order (`<file>#env<i>-seed<s>@step<k>`).
    pub start_sources: Vec<String>,
    /// Write the decoded frames (`obs`).
    pub frames: bool,
    /// Longest time written data may stay unflushed.
    #[serde(skip)]
    pub flush_every: Duration,
}

impl RunMeta {
    /// The MCAP topic prefix of the run.
    pub fn base_topic(&self) -> String {
        dropj_protocol::keys::recording_base(&self.group, "dream-play", &self.instance)
    }

    /// The `env_id` of D's episodes: `Dream-<env>-<first 12 hex digits of the model hash>`.
    pub fn env_id(&self) -> String {
        let short: String = self.model_hash.chars().take(12).collect();
        format!("Dream-{}-{short}", self.env.name())
    }
}

/// The file of episode `n` in `dir`.
pub fn episode_path(dir: &Path, n: u64) -> PathBuf {
    dir.join(format!("dream-{n:05}.mcap"))
}

/// The next free episode number in `dir`: one past the highest `dream-<n>.mcap` (or any file
/// whose name starts so, e.g. a recovered copy), 0 when there is none.
pub fn next_episode(dir: &Path) -> u64 {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return 0;
    };
    rd.filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            let digits: String = name
                .strip_prefix("dream-")?
                .chars()
                .take_while(char::is_ascii_digit)
                .collect();
            digits.parse::<u64>().ok()
        })
        .max()
        .map_or(0, |n| n + 1)
}

/// The writer of one dream episode.
pub struct EpisodeWriter {
    bag: BagWriter,
    base: String,
    episode: u64,
    seed: u64,
    env_id: String,
    model_hash: String,
    frames: bool,
    dt_ns: u64,
    steps: u32,
    unsafe_steps: u32,
    last_log_ns: u64,
    dirty: bool,
    last_flush: Instant,
    flush_every: Duration,
}

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

fn ds_err(e: dropj_dataset::DatasetError) -> PlayError {
    PlayError::Write(e.to_string())
}

impl EpisodeWriter {
    /// Creates `dream-<episode>.mcap` in `dir` and writes the start event and step 0 (the
    /// start state `state0`, from `source`, and its decoded frame).
    pub fn create(
        dir: &Path,
        episode: u64,
        meta: &RunMeta,
        source: &str,
        state0: &WorldModelState,
        frame0: &[u8],
        unsafe0: bool,
    ) -> Result<EpisodeWriter, PlayError> {
        std::fs::create_dir_all(dir)
            .map_err(|e| PlayError::Write(format!("{}: {e}", dir.display())))?;
        let path = episode_path(dir, episode);
        if path.exists() {
            return Err(PlayError::Write(format!(
                "{} exists already: episodes are never overwritten",
                path.display()
            )));
        }
        let seed = meta.seed.wrapping_mul(1_000_003).wrapping_add(episode);
        let mut md = BTreeMap::new();
        md.insert("kind".into(), "dream".into());
        md.insert("episode".into(), episode.to_string());
        md.insert("episode_seed".into(), seed.to_string());
        md.insert("start_source".into(), source.to_string());
        md.insert("model_hash".into(), meta.model_hash.clone());
        md.insert("checkpoint".into(), meta.checkpoint.clone());
        md.insert("env".into(), meta.env.name().into());
        md.insert("player".into(), meta.player.clone());
        md.insert("player_config".into(), meta.player_config.clone());
        md.insert("rate_hz".into(), meta.rate_hz.to_string());
        md.insert("temperature".into(), meta.temperature.to_string());
        md.insert(
            "steps_per_episode".into(),
            meta.steps_per_episode.to_string(),
        );
        md.insert("seed".into(), meta.seed.to_string());
        md.insert(
            "start_sources".into(),
            serde_json::to_string(&meta.start_sources).unwrap_or_default(),
        );
        md.insert("frames".into(), meta.frames.to_string());
        let bag = BagWriter::create(
            &path,
            WriteOptions {
                metadata: md,
                ..WriteOptions::default()
            },
        )
        .map_err(ds_err)?;
        let rate = if meta.rate_hz.is_finite() && meta.rate_hz > 0.0 {
            meta.rate_hz
        } else {
            33.0
        };
        let mut w = EpisodeWriter {
            bag,
            base: meta.base_topic(),
            episode,
            seed,
            env_id: meta.env_id(),
            model_hash: meta.model_hash.clone(),
            frames: meta.frames,
            dt_ns: (1e9 / rate) as u64,
            steps: 0,
            unsafe_steps: 0,
            last_log_ns: 0,
            dirty: true,
            last_flush: Instant::now(),
            flush_every: meta.flush_every,
        };
        let ev = EpisodeEvent {
            header: w.header(0),
            kind: 0,
            env_index: 0,
            env_id: w.env_id.clone(),
            seed,
            ..EpisodeEvent::default()
        };
        let t = w.log_ns();
        w.bag
            .write(&format!("{}/episode", w.base), t, &ev)
            .map_err(ds_err)?;
        w.write_step(&CarAction::default(), state0, frame0, unsafe0)?;
        w.tick()?;
        Ok(w)
    }

    /// The episode number.
    pub fn episode(&self) -> u64 {
        self.episode
    }

    /// Steps written after the start.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// Steps (after the start) with green under the car.
    pub fn unsafe_steps(&self) -> u32 {
        self.unsafe_steps
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        self.bag.path()
    }

    fn header(&self, step: u32) -> Header {
        Header {
            stamp: Time::from_nanos(u64::from(step) * self.dt_ns),
            frame_id: "env0".into(),
        }
    }

    fn log_ns(&mut self) -> u64 {
        self.last_log_ns = now_ns().max(self.last_log_ns + 1);
        self.last_log_ns
    }

    fn write_step(
        &mut self,
        action: &CarAction,
        state: &WorldModelState,
        frame: &[u8],
        unsafe_: bool,
    ) -> Result<(), PlayError> {
        let k = self.steps;
        let header = self.header(k);
        let t = self.log_ns();
        let side = ((frame.len() / 3) as f64).sqrt() as u32;
        let base = self.base.clone();
        if self.frames {
            let img = Image {
                header: header.clone(),
                height: side,
                width: side,
                encoding: "rgb8".into(),
                is_bigendian: 0,
                step: side * 3,
                data: frame.to_vec(),
            };
            self.bag
                .write(&format!("{base}/obs"), t, &img)
                .map_err(ds_err)?;
        }
        let st = WmDreamState {
            model_hash: self.model_hash.clone(),
            session: format!("episode-{:05}", self.episode),
            step: k,
            z: state.z.clone(),
            c: state.c.clone(),
            h: state.h.clone(),
            size_px: side,
            frame: Vec::new(),
        };
        self.bag
            .write(&format!("{base}/state"), t, &st)
            .map_err(ds_err)?;
        let tm = CarTelemetry {
            header,
            env_index: 0,
            step: k,
            action: *action,
            off_road: unsafe_,
            ..CarTelemetry::default()
        };
        self.bag
            .write(&format!("{base}/telemetry"), t, &tm)
            .map_err(ds_err)?;
        if k > 0 {
            self.bag
                .write(&format!("{base}/action_scaled"), t, &scale_action(action))
                .map_err(ds_err)?;
        }
        self.dirty = true;
        Ok(())
    }

    /// Writes one step: `action` took the dream to `state`, whose decoded frame is `frame`.
    pub fn step(
        &mut self,
        action: &CarAction,
        state: &WorldModelState,
        frame: &[u8],
        unsafe_: bool,
    ) -> Result<(), PlayError> {
        self.steps += 1;
        if unsafe_ {
            self.unsafe_steps += 1;
        }
        self.write_step(action, state, frame, unsafe_)?;
        self.tick()
    }

    /// Flushes when data has waited `flush_every`; call it while nothing is written (pause).
    pub fn tick(&mut self) -> Result<(), PlayError> {
        if self.dirty && self.last_flush.elapsed() >= self.flush_every {
            self.bag.flush().map_err(ds_err)?;
            self.dirty = false;
            self.last_flush = Instant::now();
        }
        Ok(())
    }

    /// Writes the end event (`time_limit`, or `aborted` for a restart or a quit) and closes
    /// the file. An episode of 0 steps is written too (and `Dataset` lists it as skipped).
    pub fn finish(mut self, reason: &str) -> Result<BagSummary, PlayError> {
        let ev = EpisodeEvent {
            header: self.header(self.steps),
            kind: 1,
            env_index: 0,
            env_id: self.env_id.clone(),
            seed: self.seed,
            steps: self.steps,
            end_reason: reason.into(),
            grass_rate: if self.steps == 0 {
                0.0
            } else {
                self.unsafe_steps as f32 / self.steps as f32
            },
            ..EpisodeEvent::default()
        };
        let t = self.log_ns();
        self.bag
            .write(&format!("{}/episode", self.base), t, &ev)
            .map_err(ds_err)?;
        self.bag.finish().map_err(ds_err)
    }
}

/// What [`repair`] did to a killed episode file.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RepairReport {
    /// Messages kept.
    pub messages: u64,
    /// Steps of the episode the file now holds.
    pub steps: u32,
    /// Whether an end event (`aborted`) was added.
    pub closed: bool,
    /// Log time of the last message kept, ns (wall clock).
    pub last_log_ns: u64,
    /// Where the original was moved (`<file>.killed`), when it was replaced.
    pub original: Option<PathBuf>,
}

/// Repairs the episode file `path` of a killed session in place: `dropj-dataset`'s `recover`
/// salvages every complete chunk, the episode is closed with an `aborted` end event at its last
/// complete step (when it has no end event), and the result replaces the file; the original is
/// kept as `<file>.killed` (not `*.mcap`, so `Dataset` does not read it). A file that opens
/// and holds an end event is left alone.
pub fn repair(path: &Path) -> Result<RepairReport, PlayError> {
    use dropj_dataset::{BagReader, Compression, METADATA_NAME, ReadFilter};
    use dropj_protocol::Message;
    let tmp1 = path.with_extension("mcap.recovering");
    let tmp2 = path.with_extension("mcap.repairing");
    let io = |p: &Path, e: std::io::Error| PlayError::Write(format!("{}: {e}", p.display()));
    dropj_dataset::recover(path, &tmp1, Compression::Zstd).map_err(ds_err)?;
    let mut src = BagReader::open(&tmp1).map_err(ds_err)?;
    let mut md = src.metadata().map_err(ds_err)?;
    let dropj_md = md.remove(METADATA_NAME).unwrap_or_default();
    let mut out = BagWriter::create(
        &tmp2,
        WriteOptions {
            metadata: dropj_md.clone(),
            ..WriteOptions::default()
        },
    )
    .map_err(ds_err)?;
    for (name, m) in md {
        out.write_metadata(&name, m).map_err(ds_err)?;
    }
    let mut report = RepairReport::default();
    let mut start: Option<EpisodeEvent> = None;
    let mut ended = false;
    let mut base = String::new();
    let mut last_stamp = Time::default();
    let (mut off_road, mut steps_seen) = (0u32, 0u32);
    let filter = ReadFilter {
        file_order: true,
        ..ReadFilter::default()
    };
    for m in src.messages(&filter).map_err(ds_err)? {
        let m = m.map_err(ds_err)?;
        let ch = &m.channel;
        if ch.type_name == EpisodeEvent::TYPE_NAME {
            if let Ok(ev) = dropj_protocol::decode::<EpisodeEvent>(&m.data) {
                if ev.kind == 0 {
                    base = ch.topic.rsplit_once('/').map_or("", |x| x.0).to_string();
                    start = Some(ev);
                } else {
                    ended = true;
                }
            }
        } else if ch.type_name == CarTelemetry::TYPE_NAME
            && let Ok(tm) = dropj_protocol::decode::<CarTelemetry>(&m.data)
        {
            report.steps = tm.step;
            last_stamp = tm.header.stamp;
            if tm.step > 0 {
                steps_seen += 1;
                off_road += u32::from(tm.off_road);
            }
        }
        out.write_encoded(
            &ch.topic,
            &ch.type_name,
            &ch.schema_text,
            m.log_time_ns,
            m.publish_time_ns,
            m.sequence,
            &m.data,
        )
        .map_err(ds_err)?;
        report.messages += 1;
        report.last_log_ns = report.last_log_ns.max(m.log_time_ns);
    }
    if let (Some(s), false) = (&start, ended) {
        let ev = EpisodeEvent {
            header: Header {
                stamp: last_stamp,
                frame_id: "env0".into(),
            },
            kind: 1,
            env_index: s.env_index,
            env_id: s.env_id.clone(),
            seed: s.seed,
            steps: report.steps,
            end_reason: "aborted".into(),
            grass_rate: if steps_seen == 0 {
                0.0
            } else {
                off_road as f32 / steps_seen as f32
            },
            ..EpisodeEvent::default()
        };
        out.write(&format!("{base}/episode"), report.last_log_ns + 1, &ev)
            .map_err(ds_err)?;
        report.closed = true;
    }
    out.finish().map_err(ds_err)?;
    std::fs::remove_file(&tmp1).map_err(|e| io(&tmp1, e))?;
    let killed = path.with_extension("mcap.killed");
    std::fs::rename(path, &killed).map_err(|e| io(path, e))?;
    std::fs::rename(&tmp2, path).map_err(|e| io(&tmp2, e))?;
    report.original = Some(killed);
    Ok(report)
}
