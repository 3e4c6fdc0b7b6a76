//! Bus inspection: `dropj ps` (who is alive, with their health counters), `dropj topics` (live
//! key expressions with message rate and bandwidth, like `ros2 topic hz`), `dropj echo`
//! (decodes and prints the messages of a key).

use anyhow::{Result, bail};
use dropj_bus::observer::Observer;
use dropj_protocol::schema::{SchemaEntry, lookup};
use dropj_protocol::topics::services;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Opens a short-lived inspection session connected to `connect`, once gossip has connected it
/// to the group's peers.
pub async fn session(connect: &[String]) -> Result<Observer> {
    Ok(Observer::connect(connect).await?)
}

/// The message type carried by a key, from the topic table (by service kind and topic name).
pub fn type_of_key(key: &str) -> Option<SchemaEntry> {
    let parts: Vec<&str> = key.split('/').collect();
    if parts.len() < 5 || parts[0] != "dropj" {
        return None;
    }
    let (service, topic) = (parts[2], parts[4]);
    let def = services().into_iter().find(|s| s.name == service)?;
    let t = def
        .outputs
        .iter()
        .chain(def.inputs.iter())
        .find(|t| t.name == topic)?;
    lookup(t.type_name)
}

/// `dropj ps`: prints the live processes and their counters. Returns how many are alive.
pub async fn ps(session: &Observer, group: Option<&str>, timeout: Duration) -> Result<usize> {
    let alive = session.alive(group, timeout).await?;
    let status = session.status_of_all(group, timeout).await?;
    println!(
        "{:<12} {:<14} {:<14} {:>8} {:>10} {:>10} {:>10} {:>10}",
        "GROUP", "SERVICE", "INSTANCE", "PID", "UPTIME_S", "RECEIVED", "MALFORMED", "OTHER_VER"
    );
    for a in &alive {
        let st = status
            .iter()
            .find(|s| s.service == a.service && s.instance == a.instance);
        match st {
            Some(s) => println!(
                "{:<12} {:<14} {:<14} {:>8} {:>10.1} {:>10} {:>10} {:>10}",
                a.group,
                a.service,
                a.instance,
                s.pid,
                s.uptime_secs,
                s.received,
                s.malformed,
                s.version_mismatch
            ),
            None => println!(
                "{:<12} {:<14} {:<14} {:>8}",
                a.group, a.service, a.instance, "?"
            ),
        }
    }
    if alive.is_empty() {
        eprintln!(
            "no dropj process is alive{}",
            group
                .map(|g| format!(" in group `{g}`"))
                .unwrap_or_default()
        );
    }
    Ok(alive.len())
}

#[derive(Default)]
struct TopicStat {
    count: u64,
    bytes: u64,
    first: Option<Instant>,
    last: Option<Instant>,
    lost: u64,
    last_seq: Option<u64>,
}

/// The default listening window of `dropj topics`: longer than the slowest periodic topic of
/// dropj (the world model's `model-version`, every 5 s), so every live topic shows.
pub const DEFAULT_TOPICS_WINDOW_SECS: f64 = 6.0;

/// `dropj topics`: listens to `dropj/<group>/**` for `window` and prints per-key rates.
pub async fn topics(session: &Observer, group: Option<&str>, window: Duration) -> Result<()> {
    let key = match group {
        Some(g) => dropj_protocol::keys::group_all(g),
        None => format!("{}/**", dropj_protocol::keys::ROOT),
    };
    let sub = session.subscribe_raw(&key).await?;
    eprintln!(
        "listening on {key} for {:.1} s (--window-secs)…",
        window.as_secs_f64()
    );
    let mut stats: BTreeMap<String, TopicStat> = BTreeMap::new();
    let deadline = tokio::time::Instant::now() + window;
    loop {
        let sample = match tokio::time::timeout_at(deadline, sub.recv()).await {
            Ok(Some(s)) => s,
            _ => break,
        };
        let now = Instant::now();
        let st = stats.entry(sample.key.clone()).or_default();
        st.count += 1;
        st.bytes += sample.payload.len() as u64;
        st.first.get_or_insert(now);
        st.last = Some(now);
        if let Ok(env) = sample.envelope() {
            if let Some(prev) = st.last_seq
                && env.seq > prev + 1
            {
                st.lost += env.seq - prev - 1;
            }
            st.last_seq = Some(env.seq);
        }
    }
    println!(
        "{:<56} {:<30} {:>9} {:>10} {:>12} {:>6}",
        "KEY", "TYPE", "MSGS", "RATE_HZ", "BANDWIDTH", "LOST"
    );
    for (key, st) in &stats {
        let secs = window.as_secs_f64();
        let ty = type_of_key(key).map(|e| e.type_name).unwrap_or("?");
        println!(
            "{:<56} {:<30} {:>9} {:>10.1} {:>10.1}kB/s {:>6}",
            key,
            ty,
            st.count,
            st.count as f64 / secs,
            st.bytes as f64 / secs / 1000.0,
            st.lost
        );
    }
    if stats.is_empty() {
        eprintln!(
            "no messages on {key} in {:.1} s (--window-secs): a topic published less often than that does not show",
            window.as_secs_f64()
        );
    }
    Ok(())
}

/// `dropj echo`: prints each message on `key` decoded by its type (from `type_name` or the topic
/// table). Stops after `count` messages when given.
pub async fn echo(
    session: &Observer,
    key: &str,
    type_name: Option<&str>,
    count: Option<u64>,
) -> Result<()> {
    let entry = match type_name {
        Some(t) => match lookup(t) {
            Some(e) => Some(e),
            None => {
                let known: Vec<&str> = dropj_protocol::schema::registry()
                    .iter()
                    .map(|e| e.type_name)
                    .collect();
                bail!(
                    "unknown message type `{t}`; known types: {}",
                    known.join(", ")
                );
            }
        },
        None => type_of_key(key),
    };
    let sub = session.subscribe_raw(key).await?;
    let mut n = 0;
    while let Some(sample) = sub.recv().await {
        let skey = sample.key.as_str();
        let bytes = &sample.payload;
        let entry = entry.clone().or_else(|| type_of_key(skey));
        let seq = sample
            .envelope()
            .map(|e| format!("seq {} v{}", e.seq, e.version))
            .unwrap_or_else(|_| "no envelope".into());
        match entry {
            Some(e) => match (e.describe)(bytes) {
                Ok(text) => println!("--- {skey} ({}, {seq})\n{text}", e.type_name),
                Err(err) => println!("--- {skey} ({seq}): not a valid {}: {err}", e.type_name),
            },
            None => println!(
                "--- {skey} ({seq}): {} bytes of unknown type (pass --type)",
                bytes.len()
            ),
        }
        n += 1;
        if count.is_some_and(|c| n >= c) {
            break;
        }
    }
    Ok(())
}
