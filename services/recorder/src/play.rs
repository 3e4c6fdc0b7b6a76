//! Bag playback planning, without the bus: which messages of which files are published, on
//! which key (topic filter and remap), and when (original log-time spacing, scaled by the rate,
//! from a start offset). The plan is a pure function of the files and the options, so the same
//! bag played twice publishes the same messages in the same order.
//!
//! Publishing (publishers, matching, sleeping) is in the binary's `serve.rs`.

use dropj_dataset::{BagReader, DatasetError, ReadFilter};
use dropj_protocol::keys::{KeyPattern, key_of_recording_topic};
use std::path::PathBuf;

/// What to play and how.
#[derive(Debug, Clone)]
pub struct PlayOptions {
    /// Files, played one after the other in this order (e.g. the splits of one recording).
    pub files: Vec<PathBuf>,
    /// Only topics matching one of these key-expression patterns (without or with the leading
    /// `/`); empty = all.
    pub topics: Vec<String>,
    /// `from:=to` key prefixes: a key starting with `from` is published under `to` + the rest.
    pub remaps: Vec<(String, String)>,
    /// Skip the first seconds of the recording.
    pub start_offset_secs: f64,
    /// Playback speed: 2.0 plays twice as fast; 0 or less = as fast as possible.
    pub rate: f64,
}

/// One message to publish.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlayItem {
    /// Key to publish on (no leading `/`).
    pub key: String,
    /// ROS 2 type name.
    pub type_name: String,
    /// CDR bytes.
    pub data: Vec<u8>,
    /// When to publish it, ns after the start of playback.
    pub at_ns: u64,
}

/// Parses `from:=to`.
pub fn parse_remap(s: &str) -> Result<(String, String), String> {
    let (a, b) = s
        .split_once(":=")
        .ok_or_else(|| format!("remap `{s}` is not FROM:=TO"))?;
    let strip = |x: &str| x.trim().trim_start_matches('/').to_string();
    if a.trim().is_empty() || b.trim().is_empty() {
        return Err(format!("remap `{s}`: both sides must be non-empty"));
    }
    Ok((strip(a), strip(b)))
}

fn topic_matches(patterns: &[String], key: &str) -> bool {
    if patterns.is_empty() {
        return true;
    }
    patterns.iter().any(|p| {
        let p = key_of_recording_topic(p);
        match KeyPattern::new(p) {
            Ok(pe) => pe.includes(key),
            Err(_) => p == key,
        }
    })
}

fn remap(remaps: &[(String, String)], key: &str) -> String {
    for (from, to) in remaps {
        if let Some(rest) = key.strip_prefix(from.as_str())
            && (rest.is_empty() || rest.starts_with('/'))
        {
            return format!("{to}{rest}");
        }
    }
    key.to_string()
}

/// Visits every message to publish, in order (files in the given order, messages in log-time
/// order within each file, ties in file order). Timing is continuous across files.
pub fn plan(
    opts: &PlayOptions,
    mut visit: impl FnMut(PlayItem) -> Result<(), DatasetError>,
) -> Result<u64, DatasetError> {
    let mut first_log: Option<u64> = None;
    let mut count = 0u64;
    let offset_ns = (opts.start_offset_secs.max(0.0) * 1e9) as u64;
    for file in &opts.files {
        let mut bag = BagReader::open(file)?;
        let topics: Vec<String> = bag
            .channels()
            .iter()
            .filter(|c| topic_matches(&opts.topics, key_of_recording_topic(&c.topic)))
            .map(|c| c.topic.clone())
            .collect();
        if topics.is_empty() {
            continue;
        }
        let filter = ReadFilter {
            topics: Some(topics),
            ..ReadFilter::default()
        };
        for m in bag.messages(&filter)? {
            let m = m?;
            let base = *first_log.get_or_insert(m.log_time_ns);
            let since = m.log_time_ns.saturating_sub(base);
            if since < offset_ns {
                continue;
            }
            let rel = since - offset_ns;
            let at_ns = if opts.rate > 0.0 {
                (rel as f64 / opts.rate) as u64
            } else {
                0
            };
            let key = remap(&opts.remaps, key_of_recording_topic(&m.channel.topic));
            visit(PlayItem {
                key,
                type_name: m.channel.type_name.clone(),
                data: m.data,
                at_ns,
            })?;
            count += 1;
        }
    }
    Ok(count)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dropj_dataset::{BagWriter, WriteOptions};
    use dropj_protocol::msg::{CarAction, Ping};

    fn bag(dir: &std::path::Path) -> PathBuf {
        let p = dir.join("p.mcap");
        let mut w = BagWriter::create(&p, WriteOptions::default()).expect("create");
        for i in 0..10u64 {
            let t = 1_000_000_000 + i * 100_000_000;
            w.write(
                "/dropj/g/simulator/s0/action",
                t,
                &CarAction {
                    steer: i as f32,
                    gas: 0.0,
                    brake: 0.0,
                },
            )
            .expect("write");
            w.write(
                "/dropj/g/ping/p0/ping",
                t + 1,
                &Ping {
                    seq: i,
                    sent_ns: t,
                    payload: vec![],
                },
            )
            .expect("write");
        }
        w.finish().expect("finish");
        p
    }

    fn collect(opts: &PlayOptions) -> Vec<PlayItem> {
        let mut out = Vec::new();
        plan(opts, |it| {
            out.push(it);
            Ok(())
        })
        .expect("plan");
        out
    }

    #[test]
    fn plan_is_deterministic_filtered_remapped_offset_and_scaled() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = bag(dir.path());
        let all = PlayOptions {
            files: vec![p.clone()],
            topics: vec![],
            remaps: vec![],
            start_offset_secs: 0.0,
            rate: 1.0,
        };
        let a = collect(&all);
        assert_eq!(a.len(), 20);
        assert_eq!(a, collect(&all));
        assert_eq!(a[0].key, "dropj/g/simulator/s0/action");
        assert_eq!(a[1].at_ns, 1);
        assert_eq!(a[2].at_ns, 100_000_000);
        let opts = PlayOptions {
            topics: vec!["/dropj/g/simulator/**".into()],
            remaps: vec![parse_remap("/dropj/g:=dropj/replay").expect("remap")],
            start_offset_secs: 0.5,
            rate: 2.0,
            ..all.clone()
        };
        let b = collect(&opts);
        assert_eq!(b.len(), 5);
        assert_eq!(b[0].key, "dropj/replay/simulator/s0/action");
        assert_eq!(b[0].at_ns, 0);
        assert_eq!(b[1].at_ns, 50_000_000);
        let steer = dropj_protocol::decode::<CarAction>(&b[0].data)
            .expect("decode")
            .steer;
        assert_eq!(steer, 5.0);
        assert!(parse_remap("nope").is_err());
    }
}
