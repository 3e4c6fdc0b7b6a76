//! `dropj-ping`: `serve` answers every Ping it reads with a Pong; `probe` sends Pings and
//! measures round trips. The smallest real dropj group, used by `make demo` before the
//! simulator joins, by the launcher's cross-process tests and by the bus benchmark. With
//! `--check-args` first it only checks its arguments (what `dropj validate` runs).

use anyhow::Result;
use clap::{Parser, Subcommand};
use dropj_bus::{Bus, BusArgs};
use dropj_protocol::msg::Ping;
use dropj_protocol::topics::ping;
use std::time::{Duration, Instant};

/// Bus diagnostics: a ping responder and a round-trip prober.
#[derive(Parser)]
#[command(name = "dropj-ping", version)]
struct Cli {
    #[command(flatten)]
    bus: BusArgs,
    #[command(subcommand)]
    mode: Mode,
}

#[derive(Subcommand)]
enum Mode {
    /// Answer pings: read Ping on the `ping` input key and publish it back on this instance's `pong`.
    Serve {
        /// Key to read pings from (wildcards allowed).
        #[arg(long, env = "DROPJ_INPUT_PING", default_value = "dropj/*/ping/*/ping")]
        ping_key: String,
    },
    /// Send pings on this instance's `ping` topic and time the pongs read on the `pong` input.
    Probe {
        /// Key to read pongs from.
        #[arg(long, env = "DROPJ_INPUT_PONG", default_value = "dropj/*/ping/*/pong")]
        pong_key: String,
        /// Pings to send; 0 = until stopped.
        #[arg(long, default_value_t = 0)]
        count: u64,
        /// Pings per second.
        #[arg(long, default_value_t = 10.0)]
        rate_hz: f64,
        /// Payload bytes per ping.
        #[arg(long, default_value_t = 16)]
        payload_bytes: usize,
        /// Print a summary every this many seconds.
        #[arg(long, default_value_t = 5.0)]
        report_secs: f64,
    },
}

impl Cli {
    /// What `--check-args` reports: the bus flags and the numbers that must be positive.
    fn problems(&self) -> Vec<String> {
        let mut p = self.bus.problems();
        if let Mode::Probe {
            rate_hz,
            report_secs,
            ..
        } = &self.mode
        {
            for (flag, v) in [("--rate-hz", *rate_hz), ("--report-secs", *report_secs)] {
                if !(v > 0.0 && v.is_finite()) {
                    p.push(format!("{flag} {v}: must be a positive number"));
                }
            }
        }
        p
    }
}

async fn run(cli: Cli) -> Result<()> {
    let bus = Bus::open("ping", &cli.bus).await?;
    match cli.mode {
        Mode::Serve { ping_key } => {
            let pings = bus.subscribe::<Ping>(&ping_key).await?;
            let pong = bus.publisher(ping::PONG).await?;
            tracing::info!("answering pings from {ping_key} on {}", pong.key());
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
            loop {
                tokio::select! {
                    got = pings.recv() => match got {
                        Some(p) => pong.put(&p.msg).await?,
                        None => break,
                    },
                    _ = term.recv() => break,
                    _ = tokio::signal::ctrl_c() => break,
                }
            }
        }
        Mode::Probe {
            pong_key,
            count,
            rate_hz,
            payload_bytes,
            report_secs,
        } => {
            let pongs = bus.subscribe::<Ping>(&pong_key).await?;
            let pinger = bus.publisher(ping::PING).await?;
            let epoch = Instant::now();
            let period = Duration::from_secs_f64(1.0 / rate_hz.max(0.001));
            let mut tick = tokio::time::interval(period);
            let mut report = tokio::time::interval(Duration::from_secs_f64(report_secs.max(0.1)));
            report.tick().await;
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
            let mut rtts = Vec::new();
            let (mut sent, mut got) = (0u64, 0u64);
            loop {
                tokio::select! {
                    _ = tick.tick(), if count == 0 || sent < count => {
                        let msg = Ping { seq: sent, sent_ns: epoch.elapsed().as_nanos() as u64, payload: vec![0xA5; payload_bytes] };
                        pinger.put(&msg).await?;
                        sent += 1;
                    }
                    p = pongs.recv() => {
                        let Some(p) = p else { break };
                        got += 1;
                        let now = epoch.elapsed().as_nanos() as u64;
                        rtts.push(Duration::from_nanos(now.saturating_sub(p.msg.sent_ns)));
                        if count > 0 && got >= count { break; }
                    }
                    _ = report.tick() => {
                        let s = dropj_ping::summarize(std::mem::take(&mut rtts));
                        tracing::info!("sent {sent} received {got}; last {} rtt p50 {:?} p99 {:?}", s.n, s.p50, s.p99);
                    }
                    _ = term.recv() => break,
                    _ = tokio::signal::ctrl_c() => break,
                }
            }
            let s = dropj_ping::summarize(rtts);
            println!(
                "sent {sent} received {got} rtt p50 {:?} p99 {:?} max {:?}",
                s.p50, s.p99, s.max
            );
        }
    }
    bus.close().await?;
    Ok(())
}

fn main() -> std::process::ExitCode {
    let (args, check) = dropj_bus::app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_bus::app::check_report("dropj-ping", &cli.problems());
    }
    dropj_bus::app::main_async("dropj-ping", run(cli))
}
