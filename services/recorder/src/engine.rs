//! The recording engine, without the bus: takes raw samples (key, attachment, CDR bytes, times),
//! decides what to record (include/exclude patterns are applied by the subscriber; here: type
//! resolution, envelope checks, excluded-own-keys), counts sequence gaps per topic, writes MCAP
//! through [`dropj_dataset::BagWriter`], flushes chunks at a bounded interval, and splits files
//! by size, duration or command.
//!
//! The bus-facing loop (subscribers, control queryable, signals) is the binary's `serve.rs`; it
//! owns one [`Recorder`] on a dedicated writer thread.

use dropj_dataset::{
    BagSummary, BagWriter, DROPS_METADATA_NAME, DatasetError, SeqTracker, WriteOptions,
};
use dropj_protocol::keys::KeyPattern;
use dropj_protocol::msg::{Header, RecorderState, Time};
use dropj_protocol::{Envelope, EnvelopeError, PROTOCOL_VERSION};
use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How a recording is cut and written.
#[derive(Debug, Clone)]
pub struct RecorderConfig {
    /// Directory the files go to (created if missing).
    pub out_dir: PathBuf,
    /// File name prefix; files are `<name>_<index>[_<label>].mcap`.
    pub name: String,
    /// Compression, chunk size and the metadata written at the start of every file.
    pub write: WriteOptions,
    /// Start a new file once the current one reaches this size, bytes.
    pub split_size_bytes: Option<u64>,
    /// Start a new file once the current one is this old.
    pub split_duration: Option<Duration>,
    /// Longest time a received message may stay in an open chunk before it is flushed to disk.
    pub flush_interval: Duration,
    /// Explicit `key pattern → ROS 2 type name` assignments for keys outside the topic table.
    pub type_overrides: Vec<(String, String)>,
    /// Keys that are never recorded (e.g. the recorder's own state), exact or ending in `/**`.
    pub never_record: Vec<String>,
}

/// One sample as it came off the bus.
#[derive(Debug, Clone)]
pub struct Incoming {
    /// Zenoh key expression, e.g. `dropj/demo/simulator/sim0/obs`.
    pub key: String,
    /// The attachment (the dropj envelope), if any.
    pub attachment: Option<Vec<u8>>,
    /// CDR bytes.
    pub data: Vec<u8>,
    /// Receive time, ns since the Unix epoch.
    pub log_time_ns: u64,
    /// Publication time (the sample's timestamp) if known, ns since the Unix epoch.
    pub publish_time_ns: Option<u64>,
}

/// Why a sample was not recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum SkipReason {
    /// No type known for its key (add a `--type` assignment).
    UnknownType,
    /// The sender speaks another protocol version.
    VersionMismatch,
    /// It arrived while recording was stopped.
    Stopped,
    /// One of the recorder's own keys.
    Own,
}

impl std::fmt::Display for SkipReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            SkipReason::UnknownType => "no type known for the key (add --type)",
            SkipReason::VersionMismatch => "another protocol version",
            SkipReason::Stopped => "arrived while stopped",
            SkipReason::Own => "the recorder's own keys",
        })
    }
}

/// One finished file.
#[derive(Debug, Clone)]
pub struct FileReport {
    /// What the file holds.
    pub summary: BagSummary,
    /// Sequence gaps per topic while this file was open (topics without loss are absent).
    pub drops: BTreeMap<String, u64>,
}

/// What a whole recording session wrote.
#[derive(Debug, Clone, Default)]
pub struct RecordingReport {
    /// Files, in order.
    pub files: Vec<FileReport>,
    /// Sequence gaps per topic, over all files.
    pub drops: BTreeMap<String, u64>,
    /// Samples not recorded, by reason.
    pub skipped: BTreeMap<String, u64>,
}

impl std::fmt::Display for RecordingReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let msgs: u64 = self.files.iter().map(|r| r.summary.message_count).sum();
        let bytes: u64 = self.files.iter().map(|r| r.summary.size_bytes).sum();
        writeln!(
            f,
            "recorded {msgs} messages in {} file(s), {}",
            self.files.len(),
            dropj_dataset::human_bytes(bytes)
        )?;
        for r in &self.files {
            writeln!(
                f,
                "  {}  {} messages  {}",
                r.summary.path.display(),
                r.summary.message_count,
                dropj_dataset::human_bytes(r.summary.size_bytes)
            )?;
        }
        let total: u64 = self.drops.values().sum();
        writeln!(f, "dropped before the recorder (sequence gaps): {total}")?;
        for (topic, n) in self.drops.iter().filter(|(_, n)| **n > 0) {
            writeln!(f, "  {topic}: {n}")?;
        }
        for (why, n) in &self.skipped {
            writeln!(f, "not recorded ({why}): {n}")?;
        }
        Ok(())
    }
}

/// The type of a key, resolved once per key.
#[derive(Debug, Clone)]
struct KeyType {
    type_name: Arc<str>,
    schema_text: Arc<str>,
}

/// What the engine knows about a key, worked out on its first sample.
#[derive(Debug, Clone)]
struct KeyInfo {
    /// MCAP topic: the key with a leading `/`.
    topic: Arc<str>,
    /// One of the recorder's own keys.
    own: bool,
    /// Its type, if known.
    ty: Option<KeyType>,
}

struct OpenFile {
    writer: BagWriter,
    opened: Instant,
    last_flush: Instant,
    dirty: bool,
    drops: BTreeMap<String, u64>,
}

/// The recording engine. Call [`Recorder::record`] per sample and [`Recorder::tick`]
/// regularly (at least every flush interval); [`Recorder::finish`] at the end.
pub struct Recorder {
    cfg: RecorderConfig,
    file: Option<OpenFile>,
    next_index: u32,
    seqs: SeqTracker,
    keys: HashMap<String, KeyInfo>,
    skipped: BTreeMap<SkipReason, u64>,
    finished: Vec<FileReport>,
    total_messages: u64,
    total_drops: BTreeMap<String, u64>,
}

fn key_matches(pattern: &str, key: &str) -> bool {
    match KeyPattern::new(pattern) {
        Ok(p) => p.includes(key),
        Err(_) => pattern == key,
    }
}

/// The ROS 2 type of `key` from the protocol's topic table: `dropj/<group>/<service>/<instance>/<topic>`
/// with `<topic>` an output or input of `<service>`.
pub fn type_from_topic_table(key: &str) -> Option<&'static str> {
    let addr = dropj_protocol::keys::ServiceAddr::parse(key)?;
    let topic = key.strip_prefix(&addr.base())?.strip_prefix('/')?;
    let def = dropj_protocol::topics::service(&addr.service)?;
    def.outputs
        .iter()
        .chain(def.inputs.iter())
        .find(|t| t.name == topic)
        .map(|t| t.type_name)
}

impl Recorder {
    /// A recorder that is not yet recording (call [`Recorder::start`]).
    pub fn new(cfg: RecorderConfig) -> Recorder {
        Recorder {
            cfg,
            file: None,
            next_index: 0,
            seqs: SeqTracker::default(),
            keys: HashMap::new(),
            skipped: BTreeMap::new(),
            finished: Vec::new(),
            total_messages: 0,
            total_drops: BTreeMap::new(),
        }
    }

    /// True while a file is open.
    pub fn is_recording(&self) -> bool {
        self.file.is_some()
    }

    /// Opens a new file (no-op while recording). `label` is appended to the file name.
    pub fn start(&mut self, label: &str, now: Instant) -> Result<(), DatasetError> {
        if self.file.is_some() {
            return Ok(());
        }
        let label: String = label
            .chars()
            .filter(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == '-')
            .take(64)
            .collect();
        let index = self.next_index;
        self.next_index += 1;
        let mut fname = format!("{}_{index:04}", self.cfg.name);
        if !label.is_empty() {
            fname.push('_');
            fname.push_str(&label);
        }
        fname.push_str(".mcap");
        let path = self.cfg.out_dir.join(fname);
        let mut opts = self.cfg.write.clone();
        opts.metadata
            .insert("recording".into(), self.cfg.name.clone());
        opts.metadata
            .insert("split_index".into(), index.to_string());
        if !label.is_empty() {
            opts.metadata.insert("label".into(), label);
        }
        let writer = BagWriter::create(&path, opts)?;
        tracing::info!(file = %path.display(), "recording");
        self.file = Some(OpenFile {
            writer,
            opened: now,
            last_flush: now,
            dirty: false,
            drops: BTreeMap::new(),
        });
        Ok(())
    }

    /// Finishes the current file (summary, drops record) and stops recording.
    pub fn stop(&mut self) -> Result<Option<FileReport>, DatasetError> {
        let Some(mut f) = self.file.take() else {
            return Ok(None);
        };
        let drops: BTreeMap<String, String> = f
            .drops
            .iter()
            .map(|(k, v)| (k.clone(), v.to_string()))
            .collect();
        f.writer.write_metadata(DROPS_METADATA_NAME, drops)?;
        let summary = f.writer.finish()?;
        tracing::info!(file = %summary.path.display(), messages = summary.message_count, "file finished");
        let report = FileReport {
            summary,
            drops: f.drops,
        };
        self.finished.push(report.clone());
        Ok(Some(report))
    }

    /// Finishes the current file and opens the next one.
    pub fn split(&mut self, label: &str, now: Instant) -> Result<Option<FileReport>, DatasetError> {
        let was = self.stop()?;
        self.start(label, now)?;
        Ok(was)
    }

    fn key_info(&mut self, key: &str) -> KeyInfo {
        if let Some(k) = self.keys.get(key) {
            return k.clone();
        }
        let own = self.cfg.never_record.iter().any(|p| key_matches(p, key));
        let ty = if own { None } else { self.resolve(key) };
        let info = KeyInfo {
            topic: dropj_protocol::keys::recording_topic(key).into(),
            own,
            ty,
        };
        self.keys.insert(key.to_string(), info.clone());
        info
    }

    fn resolve(&mut self, key: &str) -> Option<KeyType> {
        let name = self
            .cfg
            .type_overrides
            .iter()
            .find(|(pat, _)| key_matches(pat, key))
            .map(|(_, ty)| ty.clone())
            .or_else(|| type_from_topic_table(key).map(str::to_string));
        let resolved = name.and_then(|n| {
            let entry = dropj_protocol::schema::lookup(&n)?;
            Some(KeyType {
                type_name: entry.type_name.into(),
                schema_text: entry.schema_text.into(),
            })
        });
        if resolved.is_none() {
            tracing::warn!(
                key,
                "no message type known for this key: not recorded (pass --type '{key}=pkg/msg/Type')"
            );
        }
        resolved
    }

    fn skip(&mut self, why: SkipReason) {
        *self.skipped.entry(why).or_insert(0) += 1;
    }

    /// Records one sample (or counts why not), then splits or flushes if due.
    pub fn record(&mut self, s: &Incoming, now: Instant) -> Result<(), DatasetError> {
        let info = self.key_info(&s.key);
        if info.own {
            self.skip(SkipReason::Own);
            return Ok(());
        }
        let seq = match s.attachment.as_deref().map(Envelope::parse_checked) {
            Some(Ok(env)) => Some(env.seq),
            Some(Err(EnvelopeError::VersionMismatch { theirs, .. })) => {
                if !self.skipped.contains_key(&SkipReason::VersionMismatch) {
                    tracing::warn!(key = %s.key, theirs, ours = PROTOCOL_VERSION, "sender speaks another protocol version: not recorded");
                }
                self.skip(SkipReason::VersionMismatch);
                return Ok(());
            }
            // Not a dropj envelope: record without loss accounting.
            Some(Err(EnvelopeError::Missing { .. })) | None => None,
        };
        let topic: &str = &info.topic;
        // Sequence numbers are followed even while stopped, so a restart is not a gap.
        let lost = seq.map_or(0, |q| self.seqs.observe(topic, q));
        let Some(ty) = info.ty.as_ref() else {
            self.skip(SkipReason::UnknownType);
            return Ok(());
        };
        let Some(f) = self.file.as_mut() else {
            self.skip(SkipReason::Stopped);
            return Ok(());
        };
        if lost > 0 {
            tracing::debug!(topic, lost, "sequence gap");
            *f.drops.entry(topic.to_string()).or_insert(0) += lost;
            *self.total_drops.entry(topic.to_string()).or_insert(0) += lost;
        }
        f.writer.write_encoded(
            topic,
            &ty.type_name,
            &ty.schema_text,
            s.log_time_ns,
            s.publish_time_ns.unwrap_or(s.log_time_ns),
            seq.unwrap_or(0) as u32,
            &s.data,
        )?;
        f.dirty = true;
        self.total_messages += 1;
        let too_big = self
            .cfg
            .split_size_bytes
            .is_some_and(|lim| f.writer.size_bytes() >= lim);
        if too_big {
            self.split("", now)?;
            return Ok(());
        }
        self.tick(now)
    }

    /// Flushes the open chunk when the flush interval has passed since the last flush, and
    /// splits when the file is older than the split duration.
    pub fn tick(&mut self, now: Instant) -> Result<(), DatasetError> {
        let Some(f) = self.file.as_mut() else {
            return Ok(());
        };
        if self
            .cfg
            .split_duration
            .is_some_and(|d| now.duration_since(f.opened) >= d)
        {
            self.split("", now)?;
            return Ok(());
        }
        if f.dirty && now.duration_since(f.last_flush) >= self.cfg.flush_interval {
            f.writer.flush()?;
            f.last_flush = now;
            f.dirty = false;
        }
        Ok(())
    }

    /// When the next [`Recorder::tick`] has something to do at the latest.
    pub fn next_deadline(&self) -> Option<Instant> {
        let f = self.file.as_ref()?;
        let flush = f.dirty.then(|| f.last_flush + self.cfg.flush_interval);
        let split = self.cfg.split_duration.map(|d| f.opened + d);
        match (flush, split) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// The state, as the control queryable answers it.
    pub fn state(&self, message: &str) -> RecorderState {
        RecorderState {
            header: Header {
                stamp: Time::now(),
                frame_id: String::new(),
            },
            recording: self.file.is_some(),
            file: self
                .file
                .as_ref()
                .map(|f| f.writer.path().display().to_string())
                .unwrap_or_default(),
            files_finished: self.finished.len() as u32,
            file_messages: self.file.as_ref().map_or(0, |f| f.writer.message_count()),
            total_messages: self.total_messages,
            file_bytes: self.file.as_ref().map_or(0, |f| f.writer.size_bytes()),
            drops: self.total_drops.values().sum(),
            skipped: self.skipped.values().sum(),
            message: message.to_string(),
        }
    }

    /// Finishes the open file and reports everything written.
    pub fn finish(mut self) -> Result<RecordingReport, DatasetError> {
        self.stop()?;
        Ok(RecordingReport {
            files: self.finished,
            drops: self.total_drops,
            skipped: self
                .skipped
                .iter()
                .map(|(k, v)| (k.to_string(), *v))
                .collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dropj_dataset::{BagReader, Compression};
    use dropj_protocol::msg::CarAction;

    fn cfg(dir: &std::path::Path) -> RecorderConfig {
        RecorderConfig {
            out_dir: dir.to_path_buf(),
            name: "t".into(),
            write: WriteOptions {
                compression: Compression::Lz4,
                ..WriteOptions::default()
            },
            split_size_bytes: None,
            split_duration: None,
            flush_interval: Duration::from_millis(100),
            type_overrides: vec![(
                "dropj/x/custom/**".into(),
                "dropj_msgs/msg/CarAction".into(),
            )],
            never_record: vec!["dropj/x/recorder/r0/**".into()],
        }
    }

    fn sample(key: &str, seq: Option<u64>, t: u64) -> Incoming {
        Incoming {
            key: key.into(),
            attachment: seq.map(|s| Envelope::new(s).to_bytes().to_vec()),
            data: dropj_protocol::encode(&CarAction {
                steer: t as f32,
                gas: 0.0,
                brake: 0.0,
            })
            .expect("encode"),
            log_time_ns: t,
            publish_time_ns: None,
        }
    }

    #[test]
    fn types_come_from_the_topic_table_or_overrides() {
        assert_eq!(
            type_from_topic_table("dropj/g/simulator/sim0/obs"),
            Some("sensor_msgs/msg/Image")
        );
        assert_eq!(
            type_from_topic_table("dropj/g/simulator/sim0/action"),
            Some("dropj_msgs/msg/CarAction")
        );
        assert_eq!(type_from_topic_table("dropj/g/simulator/sim0/nope"), None);
        assert_eq!(type_from_topic_table("other/g/simulator/sim0/obs"), None);
    }

    #[test]
    fn gaps_are_counted_per_topic_and_unknown_or_own_keys_skipped() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut r = Recorder::new(cfg(dir.path()));
        let now = Instant::now();
        r.start("", now).expect("start");
        for s in [0, 1, 4, 5] {
            r.record(&sample("dropj/x/simulator/s/action", Some(s), s + 1), now)
                .expect("record");
        }
        r.record(&sample("dropj/x/custom/a", Some(0), 10), now)
            .expect("record");
        r.record(&sample("dropj/x/what/ever/thing", Some(0), 11), now)
            .expect("record");
        r.record(&sample("dropj/x/recorder/r0/state", Some(0), 12), now)
            .expect("record");
        let st = r.state("");
        assert_eq!((st.total_messages, st.drops, st.skipped), (5, 2, 2));
        let report = r.finish().expect("finish");
        assert_eq!(report.drops["/dropj/x/simulator/s/action"], 2);
        let mut bag = BagReader::open(&report.files[0].summary.path).expect("open");
        let info = bag.info().expect("info");
        let t = info
            .topics
            .iter()
            .find(|t| t.topic == "/dropj/x/simulator/s/action")
            .expect("topic");
        assert_eq!((t.count, t.drops), (4, Some(2)));
        assert_eq!(info.metadata["dropj"]["recording"], "t");
    }

    #[test]
    fn split_by_size_and_by_command_and_stop_skips() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut c = cfg(dir.path());
        c.split_size_bytes = Some(1);
        c.write.chunk_size_bytes = 1; // every message closes a chunk: the size grows at once
        let mut r = Recorder::new(c);
        let now = Instant::now();
        r.start("first", now).expect("start");
        r.record(&sample("dropj/x/simulator/s/action", Some(0), 1), now)
            .expect("record");
        r.record(&sample("dropj/x/simulator/s/action", Some(1), 2), now)
            .expect("record");
        r.stop().expect("stop");
        r.record(&sample("dropj/x/simulator/s/action", Some(2), 3), now)
            .expect("record while stopped");
        r.start("", now).expect("start");
        r.record(&sample("dropj/x/simulator/s/action", Some(3), 4), now)
            .expect("record");
        let rep = r.finish().expect("finish");
        let names: Vec<String> = rep
            .files
            .iter()
            .map(|f| {
                f.summary
                    .path
                    .file_name()
                    .expect("name")
                    .to_string_lossy()
                    .into_owned()
            })
            .collect();
        assert!(names[0].ends_with("_0000_first.mcap"), "{names:?}");
        assert!(rep.files.len() >= 3, "{names:?}");
        // No gap across the stop: the skipped sample was seen.
        assert_eq!(rep.drops.values().sum::<u64>(), 0);
        assert_eq!(rep.skipped[&SkipReason::Stopped.to_string()], 1);
        let total: u64 = rep.files.iter().map(|f| f.summary.message_count).sum();
        assert_eq!(total, 3);
    }

    #[test]
    fn split_by_duration_on_tick() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut c = cfg(dir.path());
        c.split_duration = Some(Duration::from_millis(10));
        let mut r = Recorder::new(c);
        let t0 = Instant::now();
        r.start("", t0).expect("start");
        r.record(&sample("dropj/x/simulator/s/action", Some(0), 1), t0)
            .expect("record");
        r.tick(t0 + Duration::from_millis(5)).expect("tick");
        assert_eq!(r.state("").files_finished, 0);
        r.tick(t0 + Duration::from_millis(11)).expect("tick");
        assert_eq!(r.state("").files_finished, 1);
        assert!(r.state("").file.ends_with("t_0001.mcap"));
        let rep = r.finish().expect("finish");
        assert_eq!(rep.files.len(), 2);
    }

    #[test]
    fn flush_interval_bounds_what_a_crash_loses() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut r = Recorder::new(cfg(dir.path()));
        let t0 = Instant::now();
        r.start("", t0).expect("start");
        r.record(&sample("dropj/x/simulator/s/action", Some(0), 1), t0)
            .expect("record");
        assert!(r.next_deadline().is_some());
        r.tick(t0 + Duration::from_millis(150)).expect("tick");
        let path = dir.path().join("t_0000.mcap");
        let copy = dir.path().join("copy.mcap");
        std::fs::copy(&path, &copy).expect("copy while open");
        let out = dir.path().join("rec.mcap");
        let rep = dropj_dataset::recover(&copy, &out, Compression::None).expect("recover");
        assert_eq!(rep.message_count, 1);
        drop(r);
    }
}
