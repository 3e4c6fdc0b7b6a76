//! [`BagWriter`]: writes dropj messages to one MCAP file the way rosbag2 does (profile `ros2`,
//! schemas `ros2msg` from `dropj-protocol`, message encoding `cdr`), chunked and compressed,
//! with message indexes and a summary so readers can seek.
//!
//! This file knows nothing of the bus, of splitting or of episodes: the recorder decides when to
//! flush and when to start a new file; the episode reader lives in `episodes.rs`.

use crate::DatasetError;
use dropj_protocol::Message;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// Chunk compression of a recording.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// Zstandard (the default): best size, fast enough for 84×84 frames at thousands per second.
    #[default]
    Zstd,
    /// LZ4: faster, larger.
    Lz4,
    /// No compression.
    None,
}

impl Compression {
    fn to_mcap(self) -> Option<mcap::Compression> {
        match self {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        }
    }
}

impl std::str::FromStr for Compression {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "zstd" => Ok(Compression::Zstd),
            "lz4" => Ok(Compression::Lz4),
            "none" => Ok(Compression::None),
            other => Err(format!(
                "unknown compression `{other}`: use zstd, lz4 or none"
            )),
        }
    }
}

impl std::fmt::Display for Compression {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Compression::Zstd => "zstd",
            Compression::Lz4 => "lz4",
            Compression::None => "none",
        })
    }
}

/// Name of the metadata record every dropj recording starts with.
pub const METADATA_NAME: &str = "dropj";
/// Name of the metadata record holding per-topic sequence gaps (written at finish / recover).
pub const DROPS_METADATA_NAME: &str = "dropj.drops";

/// How a recording is written.
#[derive(Debug, Clone)]
pub struct WriteOptions {
    /// Chunk compression.
    pub compression: Compression,
    /// Target uncompressed chunk size, bytes; a chunk is closed once it grows past this.
    pub chunk_size_bytes: u64,
    /// Key/value pairs written as the `dropj` metadata record at the start of the file (dropj
    /// version, group file, configs, seeds). `dropj_version` and `created_unix_ns` are added.
    pub metadata: BTreeMap<String, String>,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            compression: Compression::Zstd,
            chunk_size_bytes: 4 * 1024 * 1024,
            metadata: BTreeMap::new(),
        }
    }
}

/// What a finished recording holds.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct BagSummary {
    /// The file written.
    pub path: PathBuf,
    /// Messages written.
    pub message_count: u64,
    /// Messages per topic.
    pub topic_counts: BTreeMap<String, u64>,
    /// Smallest log time, ns (0 when empty).
    pub start_ns: u64,
    /// Largest log time, ns (0 when empty).
    pub end_ns: u64,
    /// File size, bytes.
    pub size_bytes: u64,
}

/// A `Write + Seek` that publishes the largest position written (the file size so far).
struct Counting<W> {
    inner: W,
    pos: u64,
    len: Arc<AtomicU64>,
}

impl<W: Write> Write for Counting<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        self.len.fetch_max(self.pos, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl<W: Seek> Seek for Counting<W> {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.pos = self.inner.seek(to)?;
        self.len.fetch_max(self.pos, Ordering::Relaxed);
        Ok(self.pos)
    }
}

struct ChannelState {
    id: u16,
    next_seq: u32,
}

/// Writes one MCAP recording. Create, write messages, then [`BagWriter::finish`] to write the
/// summary; a writer dropped without `finish` still tries to finish the file.
pub struct BagWriter {
    path: PathBuf,
    mcap: mcap::Writer<Counting<BufWriter<File>>>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, ChannelState>,
    summary: BagSummary,
    len: Arc<AtomicU64>,
}

impl BagWriter {
    /// Creates (truncates) `path` and writes the header and the `dropj` metadata record.
    pub fn create(path: &Path, opts: WriteOptions) -> Result<BagWriter, DatasetError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))?;
        }
        let file = File::create(path).map_err(|e| DatasetError::io(path, e))?;
        let len = Arc::new(AtomicU64::new(0));
        let sink = Counting {
            inner: BufWriter::with_capacity(1 << 20, file),
            pos: 0,
            len: len.clone(),
        };
        let mcap = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("dropj-dataset ", env!("CARGO_PKG_VERSION")))
            .compression(opts.compression.to_mcap())
            .chunk_size(Some(opts.chunk_size_bytes.max(1)))
            // One thread: the recorder already runs the writer on its own thread, and dropj
            // machines are small.
            .compression_threads(0)
            .create(sink)
            .map_err(|e| DatasetError::mcap(path, e))?;
        let mut writer = BagWriter {
            path: path.to_path_buf(),
            mcap,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            summary: BagSummary {
                path: path.to_path_buf(),
                ..BagSummary::default()
            },
            len,
        };
        let mut metadata = opts.metadata;
        metadata.insert("dropj_version".into(), env!("CARGO_PKG_VERSION").into());
        metadata
            .entry("created_unix_ns".into())
            .or_insert_with(|| dropj_protocol::msg::Time::now().as_nanos().to_string());
        writer.write_metadata(METADATA_NAME, metadata)?;
        Ok(writer)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Bytes handed to the file so far (closed chunks; the open chunk is not counted until it
    /// closes).
    pub fn size_bytes(&self) -> u64 {
        self.len.load(Ordering::Relaxed)
    }

    /// Messages written so far.
    pub fn message_count(&self) -> u64 {
        self.summary.message_count
    }

    /// Writes a named metadata record (e.g. seeds, configs) into the data section.
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), DatasetError> {
        self.mcap
            .write_metadata(&mcap::records::Metadata {
                name: name.to_string(),
                metadata,
            })
            .map_err(|e| DatasetError::mcap(&self.path, e))
    }

    fn channel_for(
        &mut self,
        topic: &str,
        type_name: &str,
        schema_text: &str,
    ) -> Result<&mut ChannelState, DatasetError> {
        if !self.channels.contains_key(topic) {
            // First message on this topic: declare its schema and channel.
            let schema_id = match self.schemas.get(type_name) {
                Some(&id) => id,
                None => {
                    let id = self
                        .mcap
                        .add_schema(type_name, "ros2msg", schema_text.as_bytes())
                        .map_err(|e| DatasetError::mcap(&self.path, e))?;
                    self.schemas.insert(type_name.to_string(), id);
                    id
                }
            };
            let id = self
                .mcap
                .add_channel(schema_id, topic, "cdr", &BTreeMap::new())
                .map_err(|e| DatasetError::mcap(&self.path, e))?;
            self.channels
                .insert(topic.to_string(), ChannelState { id, next_seq: 0 });
        }
        // Present: inserted above when missing.
        self.channels
            .get_mut(topic)
            .ok_or_else(|| DatasetError::Invalid {
                path: self.path.clone(),
                reason: format!("channel for {topic} vanished"),
            })
    }

    /// Encodes `msg` and writes it on `topic` (an MCAP topic such as
    /// `/dropj/demo/simulator/sim0/obs`) with `log_time_ns` as log and publish time and the next
    /// sequence number of that channel.
    pub fn write<M: Message>(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        msg: &M,
    ) -> Result<(), DatasetError> {
        let bytes = dropj_protocol::encode(msg).map_err(|e| DatasetError::Encode {
            topic: topic.to_string(),
            reason: e.to_string(),
        })?;
        let (channel_id, seq) = match self.channels.get_mut(topic) {
            Some(ch) => (ch.id, ch.next_seq),
            None => {
                let ch = self.channel_for(topic, M::TYPE_NAME, &M::schema_text())?;
                (ch.id, ch.next_seq)
            }
        };
        if let Some(ch) = self.channels.get_mut(topic) {
            ch.next_seq = seq.wrapping_add(1);
        }
        self.write_raw(channel_id, topic, log_time_ns, log_time_ns, seq, &bytes)
    }

    /// Writes already encoded CDR bytes (with their encapsulation header), as received from the
    /// bus. `type_name` and `schema_text` define the channel's schema the first time `topic`
    /// is seen; `sequence` is the publisher's sequence number (truncated to 32 bits).
    #[allow(clippy::too_many_arguments)]
    pub fn write_encoded(
        &mut self,
        topic: &str,
        type_name: &str,
        schema_text: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        sequence: u32,
        cdr_bytes: &[u8],
    ) -> Result<(), DatasetError> {
        let channel_id = {
            let ch = self.channel_for(topic, type_name, schema_text)?;
            ch.next_seq = sequence.wrapping_add(1);
            ch.id
        };
        self.write_raw(
            channel_id,
            topic,
            log_time_ns,
            publish_time_ns,
            sequence,
            cdr_bytes,
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn write_raw(
        &mut self,
        channel_id: u16,
        topic: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        sequence: u32,
        data: &[u8],
    ) -> Result<(), DatasetError> {
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        self.mcap
            .write_to_known_channel(&header, data)
            .map_err(|e| DatasetError::mcap(&self.path, e))?;
        let s = &mut self.summary;
        if s.message_count == 0 {
            s.start_ns = log_time_ns;
            s.end_ns = log_time_ns;
        } else {
            s.start_ns = s.start_ns.min(log_time_ns);
            s.end_ns = s.end_ns.max(log_time_ns);
        }
        s.message_count += 1;
        match s.topic_counts.get_mut(topic) {
            Some(c) => *c += 1,
            None => {
                s.topic_counts.insert(topic.to_string(), 1);
            }
        }
        Ok(())
    }

    /// Closes the current chunk and pushes everything written so far to the operating system, so
    /// that a crash after this call loses nothing written before it.
    pub fn flush(&mut self) -> Result<(), DatasetError> {
        self.mcap
            .flush()
            .map_err(|e| DatasetError::mcap(&self.path, e))
    }

    /// Writes the summary, footer and end magic and returns what the file holds.
    pub fn finish(mut self) -> Result<BagSummary, DatasetError> {
        self.mcap
            .finish()
            .map_err(|e| DatasetError::mcap(&self.path, e))?;
        let mut summary = std::mem::take(&mut self.summary);
        let path = self.path.clone();
        // `finish` leaves the end of the file in the buffer: flush it and report its errors.
        let sink = self.mcap.into_inner();
        let file = sink
            .inner
            .into_inner()
            .map_err(|e| DatasetError::io(&path, e.into_error()))?;
        file.sync_data().map_err(|e| DatasetError::io(&path, e))?;
        summary.size_bytes = sink.len.load(Ordering::Relaxed);
        Ok(summary)
    }
}
