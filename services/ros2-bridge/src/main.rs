//! `dropj-ros2-bridge` (front door `dropj ros2 …`): `serve` joins a dropj group and a ROS 2
//! domain and carries the routes of a mapping file between them; `check` validates a mapping
//! file and prints its routes. With `--check-args` first it only checks its arguments (what
//! `dropj validate` runs): the bus flags and the whole mapping file, every problem with its line.

mod serve;

use anyhow::{Context as _, Result};
use clap::{Parser, Subcommand};
use dropj_bus::BusArgs;
use dropj_ros2_bridge::mapping::{self, Mapping};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The ROS 2 bridge: dropj topics to and from ROS 2 topics over real DDS (no ROS installation
/// needed). dropj messages are ROS 2 messages already, so a mapping file says only which dropj
/// keys go to which ROS 2 topics and back (see deploy/ros2-sim.toml, deploy/ros2-robot.toml).
/// QoS follows each dropj topic's rule; DDS uses only the mapping's interfaces (default
/// loopback).
#[derive(Parser)]
#[command(name = "dropj-ros2-bridge", version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Bridge a dropj group and a ROS 2 domain by a mapping file, until SIGTERM or Ctrl-C.
    /// Counters per route (forwarded, dropped by reason, sequence gaps) are logged periodically.
    Serve {
        #[command(flatten)]
        bus: BusArgs,
        /// The mapping file (TOML).
        #[arg(long, default_value = "deploy/ros2-sim.toml")]
        mapping: PathBuf,
        /// Seconds between counter reports in the log (0 = only at exit).
        #[arg(long, default_value_t = 10.0)]
        report_secs: f64,
    },
    /// Check a mapping file and print its routes (dropj key, ROS 2 topic, DDS type, QoS).
    Check {
        /// The mapping file (TOML).
        mapping: PathBuf,
        /// The group the keys are resolved in.
        #[arg(long, default_value = "default")]
        group: String,
    },
}

fn load(path: &Path) -> Result<Mapping> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the mapping file {}", path.display()))?;
    mapping::parse(&text).with_context(|| path.display().to_string())
}

/// Every problem `--check-args` reports.
fn problems(cli: &Cli) -> Vec<String> {
    let (path, mut p) = match &cli.cmd {
        Cmd::Serve {
            bus,
            mapping,
            report_secs,
        } => {
            let mut p = bus.problems();
            if !(report_secs.is_finite() && *report_secs >= 0.0) {
                p.push(format!("--report-secs {report_secs}: must be 0 or more"));
            }
            (mapping, p)
        }
        Cmd::Check { mapping, .. } => (mapping, Vec::new()),
    };
    match std::fs::read_to_string(path) {
        Err(e) => p.push(format!("--mapping {}: {e}", path.display())),
        Ok(text) => {
            if let Err(e) = mapping::parse(&text) {
                p.extend(e.0.iter().map(|q| format!("{}: {q}", path.display())));
            }
        }
    }
    p
}

async fn run(cli: Cli) -> Result<()> {
    // RustDDS and ros2-client log through the `log` crate: every discovery event at info and
    // every datagram over 1500 bytes (each camera frame) as a warning. Keep them to errors
    // unless RUST_LOG is set (e.g. RUST_LOG=info,zenoh=warn,rustdds=warn).
    if std::env::var_os("RUST_LOG").is_none() {
        log::set_max_level(log::LevelFilter::Error);
    }
    match cli.cmd {
        Cmd::Serve {
            bus,
            mapping,
            report_secs,
        } => serve::serve(&bus, load(&mapping)?, serve::ServeOptions { report_secs }).await,
        Cmd::Check { mapping, group } => {
            let m = load(&mapping)?;
            println!(
                "node {}/{} in domain {} on {:?}",
                m.ros2.namespace.trim_end_matches('/'),
                m.ros2.node_name,
                m.ros2.domain_id,
                m.ros2.interfaces
            );
            for r in &m.routes {
                println!(
                    "line {:>3}: {}  [DDS {} {}, {:?}]",
                    r.line,
                    r.describe(&group),
                    r.dds_topic(),
                    r.ros_type.dds_type_name(),
                    r.qos
                );
            }
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    let (args, check) = dropj_bus::app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_bus::app::check_report("dropj-ros2-bridge", &problems(&cli));
    }
    dropj_bus::app::main_async("dropj-ros2-bridge", run(cli))
}
