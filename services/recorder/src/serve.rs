//! The bus module of the `dropj-recorder` binary (compiled into the binary only; the library is
//! bus-free): Zenoh subscribers feeding the [`Recorder`] engine on its own writer thread
//! (through a bounded queue: when the writer falls behind, the subscriber callback blocks and
//! the transport slows the publishers down — nothing is dropped by the recorder), the control
//! queryable (start / stop / split / status), the periodic state, signal handling, and bag
//! playback onto the bus. Every sample the recorder takes in is counted in the bus
//! [`dropj_bus::Stats`], so `dropj ps` shows what it received.

use crate::cli::{PlayArgs, RecordArgs};
use anyhow::Context;
use dropj_bus::{Bus, Stats};
use dropj_dataset::DatasetError;
use dropj_protocol::keys::KeyPattern;
use dropj_protocol::msg::{RecorderCommand, RecorderCommandKind, RecorderState};
use dropj_protocol::topics::recorder as topics;
use dropj_protocol::{Envelope, EnvelopeError};
use dropj_recorder::engine::{Incoming, Recorder, RecordingReport};
use dropj_recorder::play::{PlayItem, plan};
use std::collections::HashMap;
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender};
use std::time::{Duration, Instant};
use tokio::sync::oneshot;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

/// What travels from the bus side to the writer thread, in arrival order.
enum Event {
    Sample(Incoming),
    Command(
        RecorderCommandKind,
        String,
        oneshot::Sender<Result<RecorderState, String>>,
    ),
    State(oneshot::Sender<RecorderState>),
}

fn unix_ns() -> u64 {
    dropj_protocol::msg::Time::now().as_nanos()
}

fn writer_loop(
    mut rec: Recorder,
    rx: Receiver<Event>,
    start: bool,
) -> Result<RecordingReport, DatasetError> {
    if start {
        rec.start("", Instant::now())?;
    }
    let mut failed_writes = 0u64;
    loop {
        let timeout = rec
            .next_deadline()
            .map(|d| d.saturating_duration_since(Instant::now()))
            .unwrap_or(Duration::from_millis(250));
        match rx.recv_timeout(timeout) {
            Ok(Event::Sample(s)) => {
                if let Err(e) = rec.record(&s, Instant::now()) {
                    failed_writes += 1;
                    tracing::error!(
                        "write failed ({failed_writes} so far), recording stopped: {e}"
                    );
                    if let Err(e) = rec.stop() {
                        tracing::error!("cannot finish the file either: {e}");
                    }
                }
            }
            Ok(Event::Command(kind, label, reply)) => {
                let now = Instant::now();
                let res = match kind {
                    RecorderCommandKind::Status => Ok("ok".to_string()),
                    RecorderCommandKind::Start if rec.is_recording() => {
                        Ok("already recording".into())
                    }
                    RecorderCommandKind::Start => rec.start(&label, now).map(|_| "started".into()),
                    RecorderCommandKind::Stop => rec.stop().map(|f| match f {
                        Some(f) => format!("stopped; wrote {}", f.summary.path.display()),
                        None => "not recording".into(),
                    }),
                    RecorderCommandKind::Split => rec.split(&label, now).map(|f| match f {
                        Some(f) => format!("split; wrote {}", f.summary.path.display()),
                        None => "started".into(),
                    }),
                };
                let _ = reply.send(res.map(|m| rec.state(&m)).map_err(|e| e.to_string()));
            }
            Ok(Event::State(reply)) => {
                let _ = reply.send(rec.state(""));
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if let Err(e) = rec.tick(Instant::now()) {
            tracing::error!("flush failed, recording stopped: {e}");
            let _ = rec.stop();
        }
    }
    rec.finish()
}

/// Counts one sample taken in, for `dropj ps`: another protocol version is counted as such (the
/// engine logs it and does not record it); everything else as received, since the recorder
/// also records samples without a dropj envelope.
fn count(stats: &Stats, attachment: Option<&[u8]>) {
    match attachment.map(Envelope::parse_checked) {
        Some(Err(EnvelopeError::VersionMismatch { .. })) => stats.count_version_mismatch(|_| {}),
        _ => stats.count_received(),
    }
}

async fn send(tx: &SyncSender<Event>, ev: Event) -> bool {
    let tx = tx.clone();
    tokio::task::spawn_blocking(move || tx.send(ev).is_ok())
        .await
        .unwrap_or(false)
}

async fn shutdown_signal() {
    #[cfg(unix)]
    {
        let term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate());
        match term {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// Runs the recorder until a signal, the duration limit, or the bus closing; returns what it
/// wrote. `in_group`: default include is the group's keys (`record`) rather than all dropj keys
/// (`bag record`).
pub async fn run_record(args: RecordArgs, in_group: bool) -> anyhow::Result<RecordingReport> {
    let bus = Bus::open("recorder", &args.bus)
        .await
        .context("opening the bus")?;
    let addr = bus.addr().clone();
    let include = if !args.include.is_empty() {
        args.include.clone()
    } else if in_group {
        vec![dropj_protocol::keys::group_all(&addr.group)]
    } else {
        vec!["dropj/**".to_string()]
    };
    for p in &include {
        KeyPattern::new(p)?;
    }
    let mut exclude = Vec::new();
    for p in &args.exclude {
        exclude.push(KeyPattern::new(p)?);
    }
    let cfg = args.recorder_config(&include, &addr.base());
    std::fs::create_dir_all(&cfg.out_dir)
        .with_context(|| format!("creating {}", cfg.out_dir.display()))?;
    let (tx, rx) = std::sync::mpsc::sync_channel::<Event>(args.queue.max(1));
    let start_now = !args.paused;
    let writer = std::thread::Builder::new()
        .name("recorder-writer".into())
        .spawn(move || writer_loop(Recorder::new(cfg), rx, start_now))
        .context("starting the writer thread")?;

    let mut subscribers = Vec::new();
    for pattern in &include {
        let tx = tx.clone();
        let exclude = exclude.clone();
        let stats = bus.stats().clone();
        let sub = bus
            .session()
            .declare_subscriber(pattern.clone())
            .callback(move |sample| {
                if sample.kind() != SampleKind::Put {
                    return;
                }
                let key = sample.key_expr();
                if exclude.iter().any(|x| x.includes(key.as_str())) {
                    return;
                }
                count(&stats, sample.attachment().map(|a| a.to_bytes()).as_deref());
                let log_time_ns = unix_ns();
                let publish_time_ns = sample.timestamp().map(|t| {
                    t.get_time()
                        .to_system_time()
                        .duration_since(std::time::UNIX_EPOCH)
                        .map(|d| d.as_nanos() as u64)
                        .unwrap_or(log_time_ns)
                });
                let inc = Incoming {
                    key: key.as_str().to_string(),
                    attachment: sample.attachment().map(|a| a.to_bytes().into_owned()),
                    data: sample.payload().to_bytes().into_owned(),
                    log_time_ns,
                    publish_time_ns,
                };
                // Blocks while the queue is full: back-pressure instead of loss.
                let _ = tx.send(Event::Sample(inc));
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {pattern}: {e}"))?;
        subscribers.push(sub);
    }
    let control_key = addr.topic(topics::CONTROL.name);
    let server = bus
        .serve::<RecorderCommand, RecorderState>(&control_key)
        .await?;
    let state_pub = bus.publisher(topics::STATE).await?;
    tracing::info!(include = %include.join(","), exclude = %args.exclude.join(","), control = %control_key, "recorder ready");

    let deadline = args
        .duration_secs
        .map(|s| tokio::time::Instant::now() + Duration::from_secs_f64(s.max(0.0)));
    let mut every_sec = tokio::time::interval(Duration::from_secs(1));
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            incoming = server.next() => {
                let Some(incoming) = incoming else { break };
                let Some(kind) = incoming.req.kind() else {
                    let why = format!("unknown recorder command {}", incoming.req.command);
                    if let Err(e) = incoming.reply_err(&why).await { tracing::debug!("reply failed: {e}"); }
                    continue;
                };
                let (otx, orx) = oneshot::channel();
                if !send(&tx, Event::Command(kind, incoming.req.label.clone(), otx)).await {
                    break;
                }
                let res = match orx.await {
                    Ok(Ok(state)) => {
                        if let Err(e) = state_pub.put(&state).await { tracing::debug!("state publish failed: {e}"); }
                        incoming.reply(&state).await
                    }
                    Ok(Err(e)) => incoming.reply_err(&e).await,
                    Err(_) => break,
                };
                if let Err(e) = res { tracing::debug!("reply failed: {e}"); }
            }
            _ = every_sec.tick() => {
                let (otx, orx) = oneshot::channel();
                if !send(&tx, Event::State(otx)).await { break; }
                if let Ok(state) = orx.await
                    && let Err(e) = state_pub.put(&state).await
                {
                    tracing::debug!("state publish failed: {e}");
                }
            }
            _ = async { match deadline { Some(d) => tokio::time::sleep_until(d).await, None => std::future::pending().await } } => break,
            _ = &mut shutdown => {
                tracing::info!("stopping");
                break;
            }
        }
    }
    for s in subscribers {
        if let Err(e) = s.undeclare().await {
            tracing::debug!("undeclare failed: {e}");
        }
    }
    drop(tx);
    let report = tokio::task::spawn_blocking(move || writer.join())
        .await
        .context("joining the writer")?
        .map_err(|_| anyhow::anyhow!("the writer thread panicked"))??;
    if let Err(e) = bus.close().await {
        tracing::debug!("closing the bus: {e}");
    }
    Ok(report)
}

/// Plays recordings on the bus; returns the number of messages published.
pub async fn run_play(args: PlayArgs) -> anyhow::Result<u64> {
    let bus = Bus::open("player", &args.bus)
        .await
        .context("opening the bus")?;
    let session = bus.session().clone();
    let mut publishers: HashMap<String, (zenoh::pubsub::Publisher<'static>, u64)> = HashMap::new();
    let wait = Duration::from_secs_f64(args.wait_subscribers_secs.max(0.0));
    let mut total = 0u64;
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    loop {
        let (itx, mut irx) = tokio::sync::mpsc::channel::<PlayItem>(256);
        let opts = args.options();
        // Reading and decompressing run on a blocking thread, publishing here.
        let reader = tokio::task::spawn_blocking(move || {
            plan(&opts, |item| {
                itx.blocking_send(item).map_err(|_| DatasetError::Invalid {
                    path: Default::default(),
                    reason: "playback stopped".into(),
                })
            })
        });
        let t0 = tokio::time::Instant::now();
        let mut interrupted = false;
        loop {
            let item = tokio::select! {
                item = irx.recv() => item,
                _ = &mut shutdown => { interrupted = true; None }
            };
            let Some(item) = item else { break };
            if !publishers.contains_key(&item.key) {
                let p = session
                    .declare_publisher(item.key.clone())
                    .congestion_control(CongestionControl::Block)
                    .await
                    .map_err(|e| anyhow::anyhow!("publisher for {}: {e}", item.key))?;
                if !wait.is_zero() {
                    let until = Instant::now() + wait;
                    while Instant::now() < until {
                        match p.matching_status().await {
                            Ok(s) if s.matching() => break,
                            _ => tokio::time::sleep(Duration::from_millis(20)).await,
                        }
                    }
                }
                publishers.insert(item.key.clone(), (p, 0));
            }
            tokio::time::sleep_until(t0 + Duration::from_nanos(item.at_ns)).await;
            let Some((p, seq)) = publishers.get_mut(&item.key) else {
                continue;
            };
            p.put(item.data)
                .attachment(Envelope::new(*seq).to_bytes().to_vec())
                .await
                .map_err(|e| anyhow::anyhow!("publishing on {}: {e}", item.key))?;
            *seq += 1;
            total += 1;
        }
        drop(irx);
        let read = reader.await.context("joining the reader")?;
        if interrupted {
            break;
        }
        read?;
        if !args.looped {
            break;
        }
    }
    // Let the last samples leave before the session closes.
    tokio::time::sleep(Duration::from_millis(200)).await;
    drop(publishers);
    if let Err(e) = bus.close().await {
        tracing::debug!("closing the bus: {e}");
    }
    Ok(total)
}
