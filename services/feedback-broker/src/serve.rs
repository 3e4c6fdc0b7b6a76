//! The binary's bus module: each committed label is published on `labels` (must not lose:
//! a cursor of the last published answer is kept in the store, so labels committed while the
//! bus was slow, or before a kill, are published after the restart; the trainer de-duplicates
//! by `label_id`), and the `labels-all` queryable replies with pages of every committed label,
//! so the reward trainer can read the whole set again at any time.
//!
//! Re-checks: the broker subscribes to `recheck` of every reward trainer of its group
//! (`dropj/<group>/reward-trainer/*/recheck`). Each valid `LabelRecheck` is stored and puts
//! its query at the front of the queue of the labeller who answered it
//! ([`Broker::recheck`]); a sample that is not a `LabelRecheck` of this protocol version, or
//! one naming no committed first answer, is logged, counted in `/api/status`'s `errors` and
//! dropped.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use dropj_bus::{Bus, BusArgs};
use dropj_feedback_broker::dream::EpisodeCache;
use dropj_feedback_broker::export::feedback_label;
use dropj_feedback_broker::store::RecheckRequest;
use dropj_feedback_broker::web::Broker;
use dropj_protocol::keys::ROOT;
use dropj_protocol::msg::{FeedbackLabel, Header, LabelBatch, LabelRecheck, LabelsRequest, Time};
use dropj_protocol::topics::{feedback, reward};
use dropj_protocol::{Envelope, Message};

const CURSOR: &str = "bus_published_seq";

/// Labels of the answers after `after`, at most `max` of them (skips give none), with the
/// sequence number of the last answer looked at and whether more remain.
fn labels_after(
    b: &Broker,
    d: &EpisodeCache,
    hash: &str,
    after: i64,
    max: usize,
) -> anyhow::Result<(Vec<FeedbackLabel>, i64, bool)> {
    let answers = b.with_store(|s| s.answers_after(after))?;
    let mut out = Vec::new();
    let mut last = after;
    for a in &answers {
        if out.len() >= max {
            return Ok((out, last, true));
        }
        match feedback_label(a, d, hash) {
            Ok(Some(l)) => out.push(l),
            Ok(None) => {}
            Err(why) => tracing::warn!(query = %a.a.query, "label not publishable: {why}"),
        }
        last = a.seq;
    }
    Ok((out, last, false))
}

/// The key of every reward trainer's re-check requests in `group`.
pub fn recheck_key(group: &str) -> String {
    format!("{ROOT}/{group}/reward-trainer/*/{}", reward::RECHECK.name)
}

/// Decodes one `recheck` sample: the dropj envelope of this protocol version, then a
/// `LabelRecheck` with finite figures.
fn decode_recheck(
    key: &str,
    attachment: Option<&[u8]>,
    payload: &[u8],
) -> Result<RecheckRequest, String> {
    Envelope::parse_checked(attachment.unwrap_or(&[])).map_err(|e| e.to_string())?;
    let m: LabelRecheck = dropj_protocol::decode(payload).map_err(|e| e.to_string())?;
    let figures = [m.mu, m.mu_hat_mean, m.mu_hat_std, m.tau_mean, m.tau_std];
    if !figures.iter().all(|x| x.is_finite()) {
        return Err(format!(
            "{} of label {} has a figure that is not finite: {figures:?}",
            LabelRecheck::TYPE_NAME,
            m.label_id
        ));
    }
    Ok(RecheckRequest {
        label: i64::try_from(m.label_id).unwrap_or(i64::MAX),
        query: m.query_id,
        labeller: m.labeller,
        mu: m.mu,
        mu_hat_mean: m.mu_hat_mean,
        mu_hat_std: m.mu_hat_std,
        tau_mean: m.tau_mean,
        tau_std: m.tau_std,
        reward_hash: m.reward_hash,
        from: key.to_string(),
    })
}

/// Takes re-check requests until the session closes: each valid one is stored (the query is
/// asked again), every other one is counted and dropped; nothing here ends the broker.
async fn take_rechecks(bus: &Bus, b: Arc<Broker>) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    let key = recheck_key(&bus.addr().group);
    let sub = bus
        .session()
        .declare_subscriber(key.clone())
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
    tracing::info!(%key, "re-check requests taken");
    Ok(tokio::spawn(async move {
        while let Ok(sample) = sub.recv_async().await {
            let from = sample.key_expr().as_str().to_string();
            let att = sample.attachment().map(|a| a.to_bytes().into_owned());
            let payload = sample.payload().to_bytes().into_owned();
            let b2 = b.clone();
            let r = tokio::task::spawn_blocking(move || {
                match decode_recheck(&from, att.as_deref(), &payload) {
                    Ok(req) => b2.recheck(&req).map(|_| ()),
                    Err(why) => {
                        b2.refuse(
                            "recheck_malformed",
                            None,
                            None,
                            &format!("a sample on {from} is not a valid re-check: {why}"),
                        );
                        Ok(())
                    }
                }
            })
            .await;
            match r {
                Ok(Ok(())) => {}
                Ok(Err(e)) => tracing::error!("storing a re-check: {e}"),
                Err(e) => tracing::error!("re-check worker failed: {e}"),
            }
        }
    }))
}

/// Joins the group and serves until `stop`.
pub async fn run(
    args: BusArgs,
    b: Arc<Broker>,
    dream: PathBuf,
    hash: String,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<()> {
    let bus = Bus::open("feedback-broker", &args)
        .await
        .context("joining the group (or run with --no-bus)")?;
    let publisher = bus.publisher(feedback::LABELS).await?;
    let key = bus.addr().topic(feedback::LABELS_ALL.name);
    let server = bus.serve::<LabelsRequest, LabelBatch>(&key).await?;
    let d = Arc::new(EpisodeCache::new(&dream, 16));
    tracing::info!(%key, "labels on the bus");
    let rechecks = take_rechecks(&bus, b.clone()).await?;

    let (b2, d2, h2, stop2) = (b.clone(), d.clone(), hash.clone(), stop.clone());
    let queryable = tokio::spawn(async move {
        loop {
            let next = tokio::select! {
                n = server.next() => n,
                _ = async { while !stop2.load(Ordering::Relaxed) { tokio::time::sleep(Duration::from_millis(100)).await } } => None,
            };
            let Some(inc) = next else { return };
            let req = inc.req.clone();
            let after_req = req.after_label_id;
            let max = if req.max_labels == 0 {
                feedback::LABELS_PAGE_MAX
            } else {
                req.max_labels.min(feedback::LABELS_PAGE_MAX)
            } as usize;
            let (b3, d3, h3) = (b2.clone(), d2.clone(), h2.clone());
            let page = tokio::task::spawn_blocking(move || {
                let after = i64::try_from(req.after_label_id).unwrap_or(i64::MAX);
                let total = b3.with_store(|s| {
                    s.answers()
                        .map(|v| v.iter().filter(|a| !a.a.skipped).count())
                })?;
                let (labels, last, more) = labels_after(&b3, &d3, &h3, after, max)?;
                Ok::<_, anyhow::Error>((labels, last, more, total))
            })
            .await;
            let r = match page {
                Ok(Ok((labels, _last, more, total))) => {
                    let batch = LabelBatch {
                        header: Header {
                            stamp: Time::from_nanos(now_ns()),
                            frame_id: String::new(),
                        },
                        last_label_id: labels.last().map_or(after_req, |l| l.label_id),
                        labels,
                        more,
                        total: total as u64,
                    };
                    inc.reply(&batch).await
                }
                Ok(Err(e)) => inc.reply_err(&format!("reading the store: {e}")).await,
                Err(e) => inc.reply_err(&format!("worker failed: {e}")).await,
            };
            if let Err(e) = r {
                tracing::warn!("labels-all reply: {e}");
            }
        }
    });

    // The publisher: from the stored cursor, every answer committed since.
    let mut commits = b.subscribe();
    let mut cursor: i64 = {
        let b3 = b.clone();
        tokio::task::spawn_blocking(move || b3.with_store(|s| s.get_meta(CURSOR)))
            .await??
            .and_then(|v| v.parse().ok())
            .unwrap_or(0)
    };
    while !stop.load(Ordering::Relaxed) {
        let (b3, d3, h3) = (b.clone(), d.clone(), hash.clone());
        let (labels, last, more) =
            tokio::task::spawn_blocking(move || labels_after(&b3, &d3, &h3, cursor, 256)).await??;
        for l in &labels {
            publisher.put(l).await.context("publishing a label")?;
        }
        if last != cursor {
            cursor = last;
            let b3 = b.clone();
            tokio::task::spawn_blocking(move || {
                b3.with_store(|s| s.set_meta(CURSOR, &last.to_string()))
            })
            .await??;
        }
        if !more {
            tokio::select! {
                _ = commits.recv() => {}
                _ = tokio::time::sleep(Duration::from_millis(500)) => {}
            }
        }
    }
    queryable.abort();
    rechecks.abort();
    bus.close().await?;
    Ok(())
}

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}
