//! The bus side of `dropj-mpc` (a module of the binary, never of the library): the 50 Hz
//! real-time deployment (`deploy`): obs in, action out, the watchdog's safe action when
//! observations go stale or a plan misses its deadline, the best candidate's dream published
//! as frames (may drop).

use anyhow::Context;
use dropj_bus::{Bus, Publisher, Subscriber};
use dropj_mpc_controller::deploy::{DeployCounters, OnObs, Watchdog};
use dropj_mpc_controller::policy::{Observation, Policy, PolicyError, SAFE_ACTION};
use dropj_protocol::msg::{CarAction, EpisodeEvent, EpisodeEventKind, Image};
use dropj_protocol::topics;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};
use tokio::task::JoinHandle;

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

/// What the controller thread and the watchdog share.
#[derive(Clone)]
struct Shared {
    watchdog: Arc<Mutex<Watchdog>>,
    latest: Arc<(Mutex<Latest>, Condvar)>,
    stop: Arc<AtomicBool>,
    actions: Arc<Publisher<CarAction>>,
}

/// The simulator's topics this deployment uses.
struct Topics {
    actions: Publisher<CarAction>,
    dream: Publisher<Image>,
    obs: Subscriber<Image>,
    episodes: Subscriber<EpisodeEvent>,
}

/// Declares the action and dream publishers and the obs and episode subscribers of the
/// simulator instance `opts.sim_instance`.
async fn open_topics(bus: &Bus, opts: &DeployOptions) -> anyhow::Result<Topics> {
    let group = bus.addr().group.clone();
    let sim_base = format!("dropj/{group}/simulator/{}", opts.sim_instance);
    let action_key = format!("{sim_base}/{}", topics::sim::ACTION.name);
    let actions = bus
        .publisher_at::<CarAction>(&action_key, topics::sim::ACTION.reliability)
        .await?;
    let dream = bus.publisher(topics::mpc::DREAM).await?;
    let obs = bus
        .subscribe::<Image>(&format!("{sim_base}/{}", topics::sim::OBS.name))
        .await?;
    let episodes = bus
        .subscribe::<EpisodeEvent>(&format!("{sim_base}/{}", topics::sim::EPISODE.name))
        .await?;
    tracing::info!(%action_key, period_ms = opts.period.as_millis() as u64, "deploying at the simulator's rate");
    Ok(Topics {
        actions,
        dream,
        obs,
        episodes,
    })
}

/// Observations → the latest slot (older unprocessed ones are replaced: never act on stale);
/// the watchdog learns of each as it arrives, and of each episode start.
fn spawn_listeners(
    obs: Subscriber<Image>,
    episodes: Subscriber<EpisodeEvent>,
    sh: &Shared,
) -> (JoinHandle<()>, JoinHandle<()>) {
    let (latest, w1) = (sh.latest.clone(), sh.watchdog.clone());
    let obs_task = tokio::spawn(async move {
        while let Some(m) = obs.recv().await {
            let now = Instant::now();
            if let Ok(mut w) = w1.lock() {
                w.arrived(now);
            }
            let (lock, cv) = &*latest;
            if let Ok(mut g) = lock.lock() {
                g.obs = Some((m.msg, now));
                cv.notify_one();
            }
        }
    });
    let w2 = sh.watchdog.clone();
    let ep_task = tokio::spawn(async move {
        while let Some(m) = episodes.recv().await {
            if m.msg.event_kind() == Some(EpisodeEventKind::Start)
                && let Ok(mut w) = w2.lock()
            {
                w.episode_started();
            }
        }
    });
    (obs_task, ep_task)
}

/// The next fresh observation and when it arrived, or `None` once the deployment stops.
fn next_observation(sh: &Shared) -> anyhow::Result<Option<(Image, Instant)>> {
    let (lock, cv) = &*sh.latest;
    let mut g = lock
        .lock()
        .map_err(|_| anyhow::anyhow!("observation slot poisoned"))?;
    loop {
        if sh.stop.load(Ordering::Relaxed) || g.closed {
            return Ok(None);
        }
        if let Some(o) = g.obs.take() {
            return Ok(Some(o));
        }
        g = cv
            .wait_timeout(g, Duration::from_millis(50))
            .map_err(|_| anyhow::anyhow!("observation slot poisoned"))?
            .0;
    }
}

/// What is sent for a plan that finished at `done`: the plan's action if it is valid and in
/// time, else the safe action (counted, and logged at powers of two).
fn action_to_send(
    planned: Result<CarAction, PolicyError>,
    w: &mut Watchdog,
    arrived: Instant,
    done: Instant,
    policy: &mut dyn Policy,
    policy_errors: &mut u64,
) -> CarAction {
    match planned {
        Ok(a) if dropj_env::validate_action(&a).is_ok() => {
            if w.plan_done(arrived, done) {
                return a;
            }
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
        other => {
            w.counters.policy_safe += 1;
            *policy_errors += 1;
            if policy_errors.is_power_of_two() {
                match other {
                    Err(e) => tracing::warn!(count = *policy_errors, "safe action: {e}"),
                    Ok(a) => tracing::warn!(
                        count = *policy_errors,
                        "safe action: the policy's action {a:?} is out of range"
                    ),
                }
            }
            SAFE_ACTION
        }
    }
}

/// The best candidate's dream as one tall strip of frames (may drop; a failed put is not the
/// controller's problem).
fn publish_dream(
    rt: &tokio::runtime::Handle,
    dream: &Publisher<Image>,
    policy: &mut dyn Policy,
    header: &dropj_protocol::msg::Header,
) -> bool {
    let Some((w, h, frames)) = policy.dream_frames() else {
        return false;
    };
    if frames.is_empty() {
        return false;
    }
    let data: Vec<u8> = frames.concat();
    if let Some(strip) = Image::rgb8(header.clone(), w, h * frames.len() as u32, data) {
        let _ = rt.block_on(dream.put(&strip));
    }
    true
}

/// The controller thread: one plan per fresh observation, its action (or the safe one) sent,
/// the dream published at most every `dream_every`.
fn spawn_controller(
    sh: Shared,
    mut policy: Box<dyn Policy + Send>,
    dream: Publisher<Image>,
    dream_every: Duration,
) -> std::thread::JoinHandle<anyhow::Result<()>> {
    let rt = tokio::runtime::Handle::current();
    std::thread::spawn(move || -> anyhow::Result<()> {
        let mut step = 0u32;
        let mut last_dream: Option<Instant> = None;
        let mut policy_errors = 0u64;
        while let Some((img, arrived)) = next_observation(&sh)? {
            let on = sh
                .watchdog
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
                let mut w = sh
                    .watchdog
                    .lock()
                    .map_err(|_| anyhow::anyhow!("watchdog poisoned"))?;
                action_to_send(
                    planned,
                    &mut w,
                    arrived,
                    done,
                    policy.as_mut(),
                    &mut policy_errors,
                )
            };
            rt.block_on(sh.actions.put(&action))?;
            if last_dream.is_none_or(|t| t.elapsed() >= dream_every)
                && publish_dream(&rt, &dream, policy.as_mut(), &img.header)
            {
                last_dream = Some(Instant::now());
            }
        }
        Ok(())
    })
}

/// The watchdog: checked four times a period; stale observations → the safe action. Returns
/// at Ctrl-C, after `duration`, or when the controller thread ends.
async fn watch(
    sh: &Shared,
    opts: &DeployOptions,
    controller: &std::thread::JoinHandle<anyhow::Result<()>>,
) -> anyhow::Result<()> {
    let mut check = tokio::time::interval(opts.period / 4);
    check.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let t0 = Instant::now();
    let mut report = tokio::time::interval(Duration::from_secs(5));
    report.tick().await;
    loop {
        tokio::select! {
            _ = check.tick() => {
                let due = sh.watchdog
                    .lock()
                    .map(|mut w| (w.tick(Instant::now()), w.counters.stale_safe))
                    .unwrap_or((false, 0));
                if due.0 {
                    if due.1.is_power_of_two() {
                        tracing::warn!(count = due.1, "no fresh observation within two periods: braking");
                    }
                    sh.actions.put(&SAFE_ACTION).await?;
                }
                if opts.duration.is_some_and(|d| t0.elapsed() >= d) || controller.is_finished() {
                    return Ok(());
                }
            }
            _ = report.tick() => {
                if let Ok(w) = sh.watchdog.lock() {
                    tracing::info!(counters = ?w.counters, "deployment");
                }
            }
            _ = tokio::signal::ctrl_c() => return Ok(()),
        }
    }
}

/// Runs the real-time loop until Ctrl-C or `duration`; returns the counters.
pub async fn deploy(
    bus: Arc<Bus>,
    policy: Box<dyn Policy + Send>,
    opts: DeployOptions,
) -> anyhow::Result<DeployCounters> {
    let t = open_topics(&bus, &opts).await?;
    let sh = Shared {
        watchdog: Arc::new(Mutex::new(Watchdog::new(opts.period))),
        latest: Arc::new((Mutex::new(Latest::default()), Condvar::new())),
        stop: Arc::new(AtomicBool::new(false)),
        actions: Arc::new(t.actions),
    };
    let (obs_task, ep_task) = spawn_listeners(t.obs, t.episodes, &sh);
    let controller = spawn_controller(sh.clone(), policy, t.dream, opts.dream_every);
    let result = watch(&sh, &opts, &controller).await;
    // Stop: the controller thread sees the flag or the closed slot at its next wait.
    sh.stop.store(true, Ordering::Relaxed);
    {
        let (lock, cv) = &*sh.latest;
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
    let counters = sh
        .watchdog
        .lock()
        .map(|w| w.counters)
        .map_err(|_| anyhow::anyhow!("watchdog poisoned"))?;
    Ok(counters)
}
