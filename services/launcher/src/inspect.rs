//! Bus inspection: `dropj ps` (who is alive, with their health counters), `dropj topics` (live
//! key expressions with message rate and bandwidth, like `ros2 topic hz`), `dropj echo`
//! (decodes and prints the messages of a key).

use anyhow::{Result, bail};
use dropj_protocol::Envelope;
use dropj_protocol::schema::{SchemaEntry, lookup};
use dropj_protocol::topics::services;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Opens a short-lived inspection session connected to `connect`.
pub async fn session(connect: &[String]) -> Result<zenoh::Session> {
    let config = dropj_bus::config::peer_config(
        &[dropj_bus::config::EPHEMERAL_LISTEN.to_string()],
        connect,
    )?;
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("cannot open the bus: {e}"))?;
    settle(&session).await;
    Ok(session)
}

/// Waits until gossip has connected this session to the group's peers: peers do not answer
/// queries for each other, so `ps` right after opening would see only the endpoint's owner.
/// Returns once the peer count has been non-zero and unchanged for 300 ms, or after 2 s.
async fn settle(session: &zenoh::Session) {
    let start = Instant::now();
    let (mut last, mut stable_since) = (0usize, Instant::now());
    while start.elapsed() < Duration::from_secs(2) {
        let n = session.info().peers_zid().await.count();
        if n != last {
            (last, stable_since) = (n, Instant::now());
        } else if n > 0 && stable_since.elapsed() >= Duration::from_millis(300) {
            return;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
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
pub async fn ps(session: &zenoh::Session, group: Option<&str>, timeout: Duration) -> Result<usize> {
    let alive = dropj_bus::alive(session, group, timeout).await?;
    let status = dropj_bus::status_of_all(session, group, timeout).await?;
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

/// `dropj topics`: listens to `dropj/<group>/**` for `window` and prints per-key rates.
pub async fn topics(session: &zenoh::Session, group: Option<&str>, window: Duration) -> Result<()> {
    let key = match group {
        Some(g) => format!("dropj/{g}/**"),
        None => "dropj/**".to_string(),
    };
    let sub = session
        .declare_subscriber(key)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut stats: BTreeMap<String, TopicStat> = BTreeMap::new();
    let deadline = tokio::time::Instant::now() + window;
    loop {
        let sample = match tokio::time::timeout_at(deadline, sub.recv_async()).await {
            Ok(Ok(s)) => s,
            _ => break,
        };
        let now = Instant::now();
        let st = stats
            .entry(sample.key_expr().as_str().to_string())
            .or_default();
        st.count += 1;
        st.bytes += sample.payload().len() as u64;
        st.first.get_or_insert(now);
        st.last = Some(now);
        if let Some(env) = sample
            .attachment()
            .and_then(|a| Envelope::parse(&a.to_bytes()).ok())
        {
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
        eprintln!("no messages in {window:?}");
    }
    Ok(())
}

/// `dropj echo`: prints each message on `key` decoded by its type (from `type_name` or the topic
/// table). Stops after `count` messages when given.
pub async fn echo(
    session: &zenoh::Session,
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
    let sub = session
        .declare_subscriber(key.to_string())
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut n = 0;
    while let Ok(sample) = sub.recv_async().await {
        let skey = sample.key_expr().as_str().to_string();
        let bytes = sample.payload().to_bytes();
        let entry = entry.clone().or_else(|| type_of_key(&skey));
        let seq = sample
            .attachment()
            .and_then(|a| Envelope::parse(&a.to_bytes()).ok())
            .map(|e| format!("seq {} v{}", e.seq, e.version))
            .unwrap_or_else(|| "no envelope".into());
        match entry {
            Some(e) => match (e.describe)(&bytes) {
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
