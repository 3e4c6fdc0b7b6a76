//! The bus side of `dropj-mpc` (a module of the binary, never of the library): the 50 Hz
//! real-time deployment (`deploy`): obs in, action out, the watchdog's safe action when
//! observations go stale or a plan misses its deadline, the best candidate's dream published
//! as frames (may drop).

use anyhow::Context;
use dropj_bus::Bus;
use dropj_mpc_controller::deploy::{DeployCounters, OnObs, Watchdog};
use dropj_mpc_controller::policy::{Observation, Policy, SAFE_ACTION};
use dropj_protocol::msg::{CarAction, EpisodeEvent, EpisodeEventKind, Image};
use dropj_protocol::topics;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// The latest observation, handed from the subscriber to the controller thread.
#[derive(Default)]
struct Latest {
    obs: Option<(Image, Instant)>,
    closed: bool,
}

/// Real-time deployment options.
pub struct DeployOptions {
    /// The simulator instance to drive (its `obs`, `episode` and `action` keys).
    pub sim_instance: String,
    /// Control period (20 ms at 50 Hz).
    pub period: Duration,
    /// Stop after this long (None: until Ctrl-C).
    pub duration: Option<Duration>,
    /// Publish the dream at most this often.
    pub dream_every: Duration,
}

/// Runs the real-time loop until Ctrl-C or `duration`; returns the counters.
pub async fn deploy(
    bus: Arc<Bus>,
    mut policy: Box<dyn Policy + Send>,
    opts: DeployOptions,
) -> anyhow::Result<DeployCounters> {
    let group = bus.addr().group.clone();
    let sim_base = format!("dropj/{group}/simulator/{}", opts.sim_instance);
    let action_key = format!("{sim_base}/{}", topics::sim::ACTION.name);
    let actions = Arc::new(
        bus.publisher_at::<CarAction>(&action_key, topics::sim::ACTION.reliability)
            .await?,
    );
    let dream_pub = bus.publisher(topics::mpc::DREAM).await?;
    let obs_sub = bus
        .subscribe::<Image>(&format!("{sim_base}/{}", topics::sim::OBS.name))
        .await?;
    let ep_sub = bus
        .subscribe::<EpisodeEvent>(&format!("{sim_base}/{}", topics::sim::EPISODE.name))
        .await?;
    tracing::info!(%action_key, period_ms = opts.period.as_millis() as u64, "deploying at the simulator's rate");

    let watchdog = Arc::new(Mutex::new(Watchdog::new(opts.period)));
    let latest = Arc::new((Mutex::new(Latest::default()), Condvar::new()));
    let stop = Arc::new(AtomicBool::new(false));

    // Observations → the latest slot (older unprocessed ones are replaced: never act on stale);
    // the watchdog learns of each as it arrives.
    let (l2, w1) = (latest.clone(), watchdog.clone());
    let obs_task = tokio::spawn(async move {
        while let Some(m) = obs_sub.recv().await {
            let now = Instant::now();
            if let Ok(mut w) = w1.lock() {
                w.arrived(now);
            }
            let (lock, cv) = &*l2;
            if let Ok(mut g) = lock.lock() {
                g.obs = Some((m.msg, now));
                cv.notify_one();
            }
        }
    });
    let w2 = watchdog.clone();
    let ep_task = tokio::spawn(async move {
        while let Some(m) = ep_sub.recv().await {
            if m.msg.event_kind() == Some(EpisodeEventKind::Start)
                && let Ok(mut w) = w2.lock()
            {
                w.episode_started();
            }
        }
    });

    // The controller thread: one plan per fresh observation.
    let rt = tokio::runtime::Handle::current();
    let (l3, w3, s3, a3) = (
        latest.clone(),
        watchdog.clone(),
        stop.clone(),
        actions.clone(),
    );
    let dream_every = opts.dream_every;
    let controller = std::thread::spawn(move || -> anyhow::Result<()> {
        let mut step = 0u32;
        let mut last_dream: Option<Instant> = None;
        let mut policy_errors = 0u64;
        loop {
            let (img, arrived) = {
                let (lock, cv) = &*l3;
                let mut g = lock
                    .lock()
                    .map_err(|_| anyhow::anyhow!("observation slot poisoned"))?;
                loop {
                    if s3.load(Ordering::Relaxed) || g.closed {
                        return Ok(());
                    }
                    if let Some(o) = g.obs.take() {
                        break o;
                    }
                    g = cv
                        .wait_timeout(g, Duration::from_millis(50))
                        .map_err(|_| anyhow::anyhow!("observation slot poisoned"))?
                        .0;
                }
            };
            let on = w3
                .lock()
                .map_err(|_| anyhow::anyhow!("watchdog poisoned"))?
                .take();
            if on == OnObs::Reset {
                policy.reset(u64::from(step));
                step = 0;
            }
            let obs = Observation {
                frame: &img.data,
                width: img.width,
                height: img.height,
                step,
            };
            let planned = policy.act(&obs);
            step += 1;
            let done = Instant::now();
            let action = {
                let mut w = w3
                    .lock()
                    .map_err(|_| anyhow::anyhow!("watchdog poisoned"))?;
                match planned {
                    Ok(a) if dropj_env::validate_action(&a).is_ok() => {
                        if w.plan_done(arrived, done) {
                            a
                        } else {
                            if w.counters.deadline_safe.is_power_of_two() {
                                tracing::warn!(
                                    missed = w.counters.deadline_safe,
                                    took_ms = done.duration_since(arrived).as_secs_f64() * 1e3,
                                    "plan past its deadline: safe action instead"
                                );
                            }
                            policy.executed(&SAFE_ACTION);
                            SAFE_ACTION
                        }
                    }
                    other => {
                        w.counters.policy_safe += 1;
                        policy_errors += 1;
                        if policy_errors.is_power_of_two() {
                            match other {
                                Err(e) => tracing::warn!(count = policy_errors, "safe action: {e}"),
                                Ok(a) => tracing::warn!(
                                    count = policy_errors,
                                    "safe action: the policy's action {a:?} is out of range"
                                ),
                            }
                        }
                        SAFE_ACTION
                    }
                }
            };
            rt.block_on(a3.put(&action))?;
            if last_dream.is_none_or(|t| t.elapsed() >= dream_every)
                && let Some((w, h, frames)) = policy.dream_frames()
                && !frames.is_empty()
            {
                last_dream = Some(Instant::now());
                let data: Vec<u8> = frames.concat();
                let header = img.header.clone();
                if let Some(strip) = Image::rgb8(header, w, h * frames.len() as u32, data) {
                    // May drop; a failed put is not the controller's problem.
                    let _ = rt.block_on(dream_pub.put(&strip));
                }
            }
        }
    });

    // The watchdog: checked four times a period; stale observations → the safe action.
    let mut check = tokio::time::interval(opts.period / 4);
    check.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let t0 = Instant::now();
    let mut report = tokio::time::interval(Duration::from_secs(5));
    report.tick().await;
    let result: anyhow::Result<()> = loop {
        tokio::select! {
            _ = check.tick() => {
                let due = watchdog
                    .lock()
                    .map(|mut w| (w.tick(Instant::now()), w.counters.stale_safe))
                    .unwrap_or((false, 0));
                if due.0 {
                    if due.1.is_power_of_two() {
                        tracing::warn!(count = due.1, "no fresh observation within two periods: braking");
                    }
                    if let Err(e) = actions.put(&SAFE_ACTION).await {
                        break Err(e.into());
                    }
                }
                if opts.duration.is_some_and(|d| t0.elapsed() >= d) {
                    break Ok(());
                }
                if controller.is_finished() {
                    break Ok(());
                }
            }
            _ = report.tick() => {
                if let Ok(w) = watchdog.lock() {
                    tracing::info!(counters = ?w.counters, "deployment");
                }
            }
            _ = tokio::signal::ctrl_c() => break Ok(()),
        }
    };
    stop.store(true, Ordering::Relaxed);
    {
        let (lock, cv) = &*latest;
        if let Ok(mut g) = lock.lock() {
            g.closed = true;
        }
        cv.notify_all();
    }
    obs_task.abort();
    ep_task.abort();
    let joined = tokio::task::spawn_blocking(move || controller.join())
        .await
        .context("joining the controller thread")?;
    match joined {
        Ok(r) => r?,
        Err(_) => anyhow::bail!("the controller thread panicked"),
    }
    result?;
    let counters = watchdog
        .lock()
        .map(|w| w.counters)
        .map_err(|_| anyhow::anyhow!("watchdog poisoned"))?;
    Ok(counters)
}
