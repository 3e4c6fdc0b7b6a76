//! The simulator's bus code, compiled into the binary only: the lockstep queryables
//! (`reset`/`step` for several envs, answered by [`Lockstep`]) and the 50 Hz real-time loop
//! (obs/telemetry/episode published, the latest `action` held by [`Realtime`]).

use dropj_bus::Bus;
use dropj_protocol::msg::sim::{SimReset, SimResetReply, SimStep, SimStepReply};
use dropj_protocol::msg::{CarAction, CarTelemetry, EpisodeEvent, Image};
use dropj_protocol::topics;
use dropj_simulator::SimConfig;
use dropj_simulator::lockstep::{Lockstep, Realtime};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::Mutex;

/// Answers `reset` and `step` queries for `envs` envs until the bus closes.
pub async fn serve_lockstep(bus: &Bus, cfg: SimConfig, envs: usize) -> anyhow::Result<()> {
    let ls = Arc::new(Mutex::new(Lockstep::new(&cfg, envs)));
    let reset_key = bus.addr().topic(topics::sim::RESET);
    let step_key = bus.addr().topic(topics::sim::STEP);
    let resets = bus.serve::<SimReset, SimResetReply>(&reset_key).await?;
    let steps = bus.serve::<SimStep, SimStepReply>(&step_key).await?;
    tracing::info!(%reset_key, %step_key, envs, env_id = cfg.kind.env_id(), "lockstep simulator ready");
    let ls2 = ls.clone();
    let reset_task = tokio::spawn(async move {
        while let Some(inc) = resets.next().await {
            let res = ls2.lock().await.reset(&inc.req);
            let sent = match res {
                Ok(rep) => inc.reply(&rep).await,
                Err(e) => {
                    tracing::warn!("reset refused: {e}");
                    inc.reply_err(&e.to_string()).await
                }
            };
            if let Err(e) = sent {
                tracing::warn!("reply failed: {e}");
            }
        }
    });
    while let Some(inc) = steps.next().await {
        let res = ls.lock().await.step(&inc.req);
        let sent = match res {
            Ok(rep) => inc.reply(&rep).await,
            Err(e) => {
                let n = ls.lock().await.rejections.total();
                if n.is_power_of_two() {
                    tracing::warn!(rejected = n, "step refused: {e}");
                }
                inc.reply_err(&e.to_string()).await
            }
        };
        if let Err(e) = sent {
            tracing::warn!("reply failed: {e}");
        }
    }
    reset_task.abort();
    Ok(())
}

/// Steps the env at its clock (50 Hz), publishing what each tick produces and the large view
/// at 10 Hz; the latest `action` received drives it.
pub async fn serve_realtime(bus: &Bus, cfg: SimConfig, seed: u64) -> anyhow::Result<()> {
    let obs = bus.publisher::<Image>(topics::sim::OBS).await?;
    let tel = bus
        .publisher::<CarTelemetry>(topics::sim::TELEMETRY)
        .await?;
    let ep = bus.publisher::<EpisodeEvent>(topics::sim::EPISODE).await?;
    let view = bus.publisher::<Image>(topics::sim::VIEW).await?;
    let actions = bus
        .subscribe::<CarAction>(&bus.addr().topic(topics::sim::ACTION.name))
        .await?;
    let rt = Arc::new(Mutex::new(Realtime::new(&cfg)));
    let rt2 = rt.clone();
    tokio::spawn(async move {
        while let Some(a) = actions.recv().await {
            let mut r = rt2.lock().await;
            if let Err(e) = r.set_action(a.msg) {
                let n = r.rejections.total();
                if n.is_power_of_two() {
                    tracing::warn!(rejected = n, "action refused: {e}");
                }
            }
        }
    });
    tracing::info!(base = %bus.addr().base(), env_id = cfg.kind.env_id(), "real-time simulator at 50 Hz");
    let mut clock = tokio::time::interval(Duration::from_secs_f32(cfg.dt_secs));
    clock.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut tick_no = 0u64;
    loop {
        clock.tick().await;
        let (out, big) = {
            let mut r = rt.lock().await;
            let out = r.tick(seed)?;
            // The large view for people at 10 Hz.
            let big = tick_no
                .is_multiple_of(5)
                .then(|| r.env().render_view(512))
                .flatten();
            (out, big)
        };
        tick_no += 1;
        for e in &out.events {
            ep.put(e).await?;
        }
        if let Some(o) = &out.obs {
            obs.put(o).await?;
            if let Some(f) = big {
                view.put(&dropj_simulator::record::image(
                    &f,
                    o.header.stamp.as_nanos(),
                    0,
                ))
                .await?;
            }
        }
        if let Some(t) = &out.telemetry {
            tel.put(t).await?;
        }
    }
}
