//! [`BagReader`]: reads a finished MCAP recording through its summary — topics, types, counts,
//! time range, metadata and per-topic drops ([`BagInfo`], what `dropj bag info` prints) — and
//! streams its messages ([`BagReader::messages`]) one chunk at a time, optionally filtered by
//! topic and log time, without loading the file into memory. Also [`recover`], which rewrites a
//! file cut short by a crash (no summary) into a valid one.
//!
//! Decoding message bodies is left to callers (`dropj_protocol::decode`); episodes live in
//! `episodes.rs`.

use crate::writer::{DROPS_METADATA_NAME, METADATA_NAME};
use crate::{BagWriter, Compression, DatasetError, SeqTracker, WriteOptions};
use mcap::sans_io::indexed_reader::{
    IndexedReadEvent, IndexedReader, IndexedReaderOptions, ReadOrder,
};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Largest record we accept (guards allocations against corrupt lengths), bytes.
const RECORD_LIMIT_BYTES: usize = 1 << 30;

/// A channel of a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// MCAP channel id.
    pub id: u16,
    /// Topic, e.g. `/dropj/demo/simulator/sim0/obs`.
    pub topic: String,
    /// Schema name, i.e. the ROS 2 type name (`sensor_msgs/msg/Image`); empty without schema.
    pub type_name: String,
    /// Schema text (`ros2msg`).
    pub schema_text: String,
    /// Message encoding (`cdr`).
    pub message_encoding: String,
}

/// One message read from a recording.
#[derive(Debug, Clone)]
pub struct RecordedMessage {
    /// Its channel.
    pub channel: Arc<ChannelInfo>,
    /// Sequence number (the publisher's, truncated to 32 bits).
    pub sequence: u32,
    /// When the recorder received it, ns since the Unix epoch (or simulated time).
    pub log_time_ns: u64,
    /// When it was published, ns.
    pub publish_time_ns: u64,
    /// CDR bytes with their encapsulation header.
    pub data: Vec<u8>,
}

/// Statistics of one topic of a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    /// Topic.
    pub topic: String,
    /// ROS 2 type name.
    pub type_name: String,
    /// Messages recorded.
    pub count: u64,
    /// Messages lost before the recorder (gaps in the publisher's sequence numbers); `None` when
    /// the file does not say (no `dropj.drops` record).
    pub drops: Option<u64>,
}

/// What `dropj bag info` prints.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BagInfo {
    /// The file.
    pub path: PathBuf,
    /// File size, bytes.
    pub size_bytes: u64,
    /// Messages.
    pub message_count: u64,
    /// First log time, ns.
    pub start_ns: u64,
    /// Last log time, ns.
    pub end_ns: u64,
    /// Chunks.
    pub chunk_count: u32,
    /// Compression of the chunks (`zstd`, `lz4`, `none`, or a mix).
    pub compression: String,
    /// Topics, sorted by name.
    pub topics: Vec<TopicInfo>,
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
}

impl BagInfo {
    /// Duration from the first to the last message, seconds.
    pub fn duration_secs(&self) -> f64 {
        self.end_ns.saturating_sub(self.start_ns) as f64 * 1e-9
    }

    /// Total drops over all topics that report them.
    pub fn total_drops(&self) -> Option<u64> {
        let known: Vec<u64> = self.topics.iter().filter_map(|t| t.drops).collect();
        if known.is_empty() {
            None
        } else {
            Some(known.iter().sum())
        }
    }
}

impl std::fmt::Display for BagInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "Files:             {}", self.path.display())?;
        writeln!(f, "Bag size:          {}", human_bytes(self.size_bytes))?;
        writeln!(
            f,
            "Storage id:        mcap (profile ros2, {} chunks, {})",
            self.chunk_count, self.compression
        )?;
        writeln!(f, "Duration:          {:.3}s", self.duration_secs())?;
        writeln!(f, "Start:             {} ns", self.start_ns)?;
        writeln!(f, "End:               {} ns", self.end_ns)?;
        writeln!(f, "Messages:          {}", self.message_count)?;
        match self.total_drops() {
            Some(d) => writeln!(f, "Dropped (seq gaps): {d}")?,
            None => writeln!(f, "Dropped (seq gaps): unknown (no dropj.drops record)")?,
        }
        writeln!(f, "Topic information:")?;
        for t in &self.topics {
            let drops = t.drops.map_or("?".to_string(), |d| d.to_string());
            writeln!(
                f,
                "  Topic: {} | Type: {} | Count: {} | Drops: {} | Serialization Format: cdr",
                t.topic, t.type_name, t.count, drops
            )?;
        }
        for (name, map) in &self.metadata {
            if name == DROPS_METADATA_NAME {
                continue;
            }
            writeln!(f, "Metadata `{name}`:")?;
            for (k, v) in map {
                let v = if v.len() > 200 {
                    format!("{}… ({} bytes)", truncate_chars(v, 200), v.len())
                } else {
                    v.clone()
                };
                writeln!(f, "  {k}: {}", v.replace('\n', "\n    "))?;
            }
        }
        Ok(())
    }
}

/// Formats a size as `12.3 MiB`.
pub fn human_bytes(n: u64) -> String {
    const UNITS: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = n as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{n} B")
    } else {
        format!("{v:.1} {}", UNITS[u])
    }
}

/// Which messages [`BagReader::messages`] yields.
#[derive(Debug, Clone, Default)]
pub struct ReadFilter {
    /// Only these topics (exact names); `None` = all.
    pub topics: Option<Vec<String>>,
    /// Only log times ≥ this, ns.
    pub start_ns: Option<u64>,
    /// Only log times < this, ns.
    pub end_ns: Option<u64>,
    /// Yield in file (write) order instead of log-time order.
    pub file_order: bool,
}

/// An open, finished recording.
pub struct BagReader {
    path: PathBuf,
    file: File,
    size_bytes: u64,
    summary: mcap::Summary,
    channels: HashMap<u16, Arc<ChannelInfo>>,
}

impl std::fmt::Debug for BagReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagReader")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl BagReader {
    /// Opens `path` and reads its summary. A file without a summary (cut short by a crash) is
    /// [`DatasetError::NoSummary`]: run `dropj bag recover` on it.
    pub fn open(path: &Path) -> Result<BagReader, DatasetError> {
        let mut file = File::open(path).map_err(|e| DatasetError::io(path, e))?;
        let size_bytes = file
            .metadata()
            .map_err(|e| DatasetError::io(path, e))?
            .len();
        let mut reader = SummaryReader::new_with_options(
            mcap::sans_io::summary_reader::SummaryReaderOptions::default()
                .with_file_size(size_bytes)
                .with_record_length_limit(RECORD_LIMIT_BYTES),
        );
        while let Some(event) = reader.next_event() {
            match event.map_err(|e| summary_error(path, e))? {
                SummaryReadEvent::ReadRequest(need) => {
                    let n = file
                        .read(reader.insert(need))
                        .map_err(|e| DatasetError::io(path, e))?;
                    reader.notify_read(n);
                }
                SummaryReadEvent::SeekRequest(to) => {
                    let pos = file.seek(to).map_err(|e| DatasetError::io(path, e))?;
                    reader.notify_seeked(pos);
                }
            }
        }
        let summary = reader.finish().ok_or_else(|| DatasetError::NoSummary {
            path: path.to_path_buf(),
        })?;
        let channels = summary
            .channels
            .iter()
            .map(|(&id, ch)| {
                let (type_name, schema_text) = match &ch.schema {
                    Some(s) => (
                        s.name.clone(),
                        String::from_utf8_lossy(&s.data).into_owned(),
                    ),
                    None => (String::new(), String::new()),
                };
                let info = ChannelInfo {
                    id,
                    topic: ch.topic.clone(),
                    type_name,
                    schema_text,
                    message_encoding: ch.message_encoding.clone(),
                };
                (id, Arc::new(info))
            })
            .collect();
        Ok(BagReader {
            path: path.to_path_buf(),
            file,
            size_bytes,
            summary,
            channels,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Channels, sorted by topic.
    pub fn channels(&self) -> Vec<Arc<ChannelInfo>> {
        let mut v: Vec<_> = self.channels.values().cloned().collect();
        v.sort_by(|a, b| a.topic.cmp(&b.topic));
        v
    }

    /// Messages on a topic, from the summary statistics.
    pub fn count(&self, topic: &str) -> u64 {
        let Some(stats) = &self.summary.stats else {
            return 0;
        };
        self.channels
            .values()
            .filter(|c| c.topic == topic)
            .map(|c| {
                stats
                    .channel_message_counts
                    .get(&c.id)
                    .copied()
                    .unwrap_or(0)
            })
            .sum()
    }

    /// Reads every metadata record, by name (a later record of the same name wins).
    pub fn metadata(&mut self) -> Result<BTreeMap<String, BTreeMap<String, String>>, DatasetError> {
        let mut out = BTreeMap::new();
        let indexes = self.summary.metadata_indexes.clone();
        for idx in indexes {
            let len = usize::try_from(idx.length).unwrap_or(usize::MAX);
            if !(9..=RECORD_LIMIT_BYTES).contains(&len) {
                return Err(DatasetError::Invalid {
                    path: self.path.clone(),
                    reason: format!("metadata record `{}` has length {}", idx.name, idx.length),
                });
            }
            let mut buf = vec![0u8; len];
            self.file
                .seek(SeekFrom::Start(idx.offset))
                .map_err(|e| DatasetError::io(&self.path, e))?;
            self.file
                .read_exact(&mut buf)
                .map_err(|e| DatasetError::io(&self.path, e))?;
            match mcap::parse_record(buf[0], &buf[9..]) {
                Ok(mcap::records::Record::Metadata(m)) => {
                    out.insert(m.name, m.metadata);
                }
                Ok(_) => {
                    return Err(DatasetError::Invalid {
                        path: self.path.clone(),
                        reason: format!("metadata index `{}` points at another record", idx.name),
                    });
                }
                Err(e) => return Err(DatasetError::mcap(&self.path, e)),
            }
        }
        Ok(out)
    }

    /// Topics, types, counts, time range, size, drops and metadata.
    pub fn info(&mut self) -> Result<BagInfo, DatasetError> {
        let metadata = self.metadata()?;
        let drops = metadata.get(DROPS_METADATA_NAME);
        let stats = self.summary.stats.clone().unwrap_or_default();
        let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
        for ch in self.channels.values() {
            let count = stats
                .channel_message_counts
                .get(&ch.id)
                .copied()
                .unwrap_or(0);
            let t = topics.entry(ch.topic.clone()).or_insert_with(|| TopicInfo {
                topic: ch.topic.clone(),
                type_name: ch.type_name.clone(),
                count: 0,
                drops: drops.map(|d| d.get(&ch.topic).and_then(|v| v.parse().ok()).unwrap_or(0)),
            });
            t.count += count;
        }
        let mut compressions: Vec<String> = self
            .summary
            .chunk_indexes
            .iter()
            .map(|c| {
                if c.compression.is_empty() {
                    "none".to_string()
                } else {
                    c.compression.clone()
                }
            })
            .collect();
        compressions.sort();
        compressions.dedup();
        Ok(BagInfo {
            path: self.path.clone(),
            size_bytes: self.size_bytes,
            message_count: stats.message_count,
            start_ns: stats.message_start_time,
            end_ns: stats.message_end_time,
            chunk_count: self.summary.chunk_indexes.len() as u32,
            compression: if compressions.is_empty() {
                "none".into()
            } else {
                compressions.join("+")
            },
            topics: topics.into_values().collect(),
            metadata,
        })
    }

    /// Streams messages matching `filter`, decompressing one chunk at a time.
    pub fn messages(&mut self, filter: &ReadFilter) -> Result<Messages<'_>, DatasetError> {
        let mut opts = IndexedReaderOptions::new()
            .with_order(if filter.file_order {
                ReadOrder::File
            } else {
                ReadOrder::LogTime
            })
            .with_record_length_limit(RECORD_LIMIT_BYTES);
        if let Some(topics) = &filter.topics {
            opts = opts.include_topics(topics.clone());
        }
        if let Some(s) = filter.start_ns {
            opts = opts.starting_at(s);
        }
        if let Some(e) = filter.end_ns {
            opts = opts.ending_before(e);
        }
        let reader = IndexedReader::new_with_options(&self.summary, opts)
            .map_err(|e| DatasetError::mcap(&self.path, e))?;
        Ok(Messages {
            bag: self,
            reader,
            buf: Vec::new(),
            failed: false,
        })
    }
}

fn summary_error(path: &Path, e: mcap::McapError) -> DatasetError {
    match e {
        mcap::McapError::BadMagic | mcap::McapError::UnexpectedEof => DatasetError::NoSummary {
            path: path.to_path_buf(),
        },
        e => DatasetError::mcap(path, e),
    }
}

/// Iterator over the messages of a [`BagReader`].
pub struct Messages<'a> {
    bag: &'a mut BagReader,
    reader: IndexedReader,
    buf: Vec<u8>,
    failed: bool,
}

impl Iterator for Messages<'_> {
    type Item = Result<RecordedMessage, DatasetError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        loop {
            let event = match self.reader.next_event()? {
                Ok(ev) => ev,
                Err(e) => {
                    self.failed = true;
                    return Some(Err(DatasetError::mcap(&self.bag.path, e)));
                }
            };
            match event {
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    self.buf.resize(length, 0);
                    let res = self
                        .bag
                        .file
                        .seek(SeekFrom::Start(offset))
                        .and_then(|_| self.bag.file.read_exact(&mut self.buf));
                    if let Err(e) = res {
                        self.failed = true;
                        return Some(Err(DatasetError::io(&self.bag.path, e)));
                    }
                    if let Err(e) = self.reader.insert_chunk_record_data(offset, &self.buf) {
                        self.failed = true;
                        return Some(Err(DatasetError::mcap(&self.bag.path, e)));
                    }
                }
                IndexedReadEvent::Message { header, data } => {
                    let Some(channel) = self.bag.channels.get(&header.channel_id).cloned() else {
                        self.failed = true;
                        return Some(Err(DatasetError::Invalid {
                            path: self.bag.path.clone(),
                            reason: format!("message on unknown channel {}", header.channel_id),
                        }));
                    };
                    return Some(Ok(RecordedMessage {
                        channel,
                        sequence: header.sequence,
                        log_time_ns: header.log_time,
                        publish_time_ns: header.publish_time,
                        data: data.to_vec(),
                    }));
                }
            }
        }
    }
}

/// What [`recover`] salvaged.
#[derive(Debug, Clone, Default)]
pub struct RecoverReport {
    /// Messages copied.
    pub message_count: u64,
    /// Messages per topic.
    pub topic_counts: BTreeMap<String, u64>,
    /// Source file size.
    pub source_bytes: u64,
    /// Why reading stopped before the end (a truncated chunk after a crash), if it did.
    pub stopped_because: Option<String>,
    /// Sequence gaps per topic, from the MCAP sequence numbers.
    pub drops: BTreeMap<String, u64>,
}

/// Reads `src` record by record up to the last complete chunk (it may lack a summary, be cut
/// short in the middle of a chunk, or be complete) and writes everything readable to `dst` as a
/// valid, finished recording with a summary. Metadata records are kept (the `dropj` record gains
/// `recovered_from`); a fresh `dropj.drops` record is computed from sequence numbers.
pub fn recover(
    src: &Path,
    dst: &Path,
    compression: Compression,
) -> Result<RecoverReport, DatasetError> {
    if src == dst {
        return Err(DatasetError::Invalid {
            path: src.to_path_buf(),
            reason: "recover writes a new file: give an output path other than the input".into(),
        });
    }
    let mut file = File::open(src).map_err(|e| DatasetError::io(src, e))?;
    let source_bytes = file.metadata().map_err(|e| DatasetError::io(src, e))?.len();
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LIMIT_BYTES),
    );
    let mut report = RecoverReport {
        source_bytes,
        ..RecoverReport::default()
    };
    let mut writer: Option<BagWriter> = None;
    let mut pending_metadata: Vec<mcap::records::Metadata> = Vec::new();
    let mut schemas: HashMap<u16, (String, String)> = HashMap::new();
    let mut channels: HashMap<u16, (String, u16)> = HashMap::new();
    let mut seqs = SeqTracker::default();
    let mut opened = false;
    loop {
        let Some(event) = reader.next_event() else {
            break;
        };
        let event = match event {
            Ok(e) => e,
            Err(e) => {
                report.stopped_because = Some(e.to_string());
                break;
            }
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let n = file
                    .read(reader.insert(need))
                    .map_err(|e| DatasetError::io(src, e))?;
                reader.notify_read(n);
            }
            LinearReadEvent::Record { data, opcode } => {
                let record = match mcap::parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) => {
                        report.stopped_because = Some(e.to_string());
                        break;
                    }
                };
                use mcap::records::Record;
                match record {
                    Record::Header(_) => opened = true,
                    Record::Schema { header, data } => {
                        schemas.insert(
                            header.id,
                            (
                                header.name.clone(),
                                String::from_utf8_lossy(&data).into_owned(),
                            ),
                        );
                    }
                    Record::Channel(ch) => {
                        channels.insert(ch.id, (ch.topic.clone(), ch.schema_id));
                    }
                    Record::Metadata(m) if m.name != DROPS_METADATA_NAME => {
                        pending_metadata.push(m);
                    }
                    Record::Message { header, data } => {
                        let Some((topic, schema_id)) = channels.get(&header.channel_id) else {
                            continue;
                        };
                        let (type_name, schema_text) =
                            schemas.get(schema_id).cloned().unwrap_or_default();
                        let w = match &mut writer {
                            Some(w) => w,
                            None => writer.insert(open_recovered(
                                src,
                                dst,
                                compression,
                                &mut pending_metadata,
                            )?),
                        };
                        w.write_encoded(
                            topic,
                            &type_name,
                            &schema_text,
                            header.log_time,
                            header.publish_time,
                            header.sequence,
                            &data,
                        )?;
                        seqs.observe(topic, u64::from(header.sequence));
                        report.message_count += 1;
                        *report.topic_counts.entry(topic.clone()).or_insert(0) += 1;
                    }
                    Record::DataEnd(_) | Record::Footer(_) => break,
                    _ => {}
                }
            }
        }
    }
    if !opened {
        return Err(DatasetError::Invalid {
            path: src.to_path_buf(),
            reason: "not an MCAP file (no header record)".into(),
        });
    }
    let mut w = match writer {
        Some(w) => w,
        None => open_recovered(src, dst, compression, &mut pending_metadata)?,
    };
    // Metadata seen after the first message.
    for m in pending_metadata.drain(..) {
        w.write_metadata(&m.name, m.metadata)?;
    }
    report.drops = seqs.gaps();
    w.write_metadata(DROPS_METADATA_NAME, seqs.gaps_metadata())?;
    w.finish()?;
    Ok(report)
}

fn open_recovered(
    src: &Path,
    dst: &Path,
    compression: Compression,
    pending: &mut Vec<mcap::records::Metadata>,
) -> Result<BagWriter, DatasetError> {
    let mut base = BTreeMap::new();
    let mut others = Vec::new();
    for m in pending.drain(..) {
        if m.name == METADATA_NAME {
            base = m.metadata;
        } else {
            others.push(m);
        }
    }
    base.insert("recovered_from".into(), src.display().to_string());
    let mut w = BagWriter::create(
        dst,
        WriteOptions {
            compression,
            metadata: base,
            ..WriteOptions::default()
        },
    )?;
    for m in others {
        w.write_metadata(&m.name, m.metadata)?;
    }
    Ok(w)
}

/// The longest prefix of `s` of at most `max` bytes that ends on a character boundary.
fn truncate_chars(s: &str, max: usize) -> &str {
    let mut end = max.min(s.len());
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}
