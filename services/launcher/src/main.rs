//! `dropj`: thin entry point; see the library for the logic.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// dropj — learn safe driving from human preferences in a world model, deploy with MPC.
///
/// Processes talk over Eclipse Zenoh on loopback by default (no router to install). Start a
/// process group with `dropj up deploy/<group>.toml`; inspect it with `dropj ps`, `dropj topics`
/// and `dropj echo`.
#[derive(Parser)]
#[command(name = "dropj", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(clap::Args, Clone)]
struct Conn {
    /// Zenoh endpoint of the group to inspect (the group's `endpoint`).
    #[arg(long, default_value = dropj_bus::DEFAULT_GROUP_ENDPOINT, env = "DROPJ_CONNECT", value_delimiter = ',')]
    connect: Vec<String>,
    /// Only this group (default: every group reachable there).
    #[arg(long)]
    group: Option<String>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Start every process of a group file, supervise them, stop them on Ctrl-C / SIGTERM.
    Up {
        /// The group file, e.g. deploy/ping.toml.
        file: PathBuf,
    },
    /// Check a group file (services, binaries, instances, dependencies, topic wiring, and each
    /// service's own arguments through `<binary> --check-args …`) without starting anything;
    /// prints every problem with its line.
    Validate {
        /// The group file.
        file: PathBuf,
    },
    /// List live processes with pid, uptime and message counters.
    Ps {
        #[command(flatten)]
        conn: Conn,
        /// How long to wait for answers, in seconds.
        #[arg(long, default_value_t = 1.0)]
        timeout_secs: f64,
    },
    /// Live key expressions with message rate, bandwidth and lost messages (like `ros2 topic hz`).
    Topics {
        #[command(flatten)]
        conn: Conn,
        /// Measuring window, in seconds: a topic published less often than this may not show
        /// (the slowest dropj topic, the world model's `model-version`, comes every 5 s).
        #[arg(long, default_value_t = dropj_launcher::inspect::DEFAULT_TOPICS_WINDOW_SECS)]
        window_secs: f64,
    },
    /// Print the messages published on a key expression (wildcards allowed), decoded.
    Echo {
        /// Key expression, e.g. dropj/demo/simulator/sim0/telemetry.
        key: String,
        /// ROS 2 type name, when the topic table does not know the key (e.g. dropj_msgs/msg/CarAction).
        #[arg(long = "type")]
        type_name: Option<String>,
        /// Stop after this many messages.
        #[arg(long)]
        count: Option<u64>,
        #[command(flatten)]
        conn: Conn,
    },
    /// Recordings: `dropj bag record|info|play|recover …` (runs `dropj-recorder bag …`).
    #[command(disable_help_flag = true)]
    Bag {
        /// Arguments for `dropj-recorder bag`; try `dropj bag --help`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Record a group's traffic to MCAP as a service (runs `dropj-recorder record …`).
    #[command(disable_help_flag = true)]
    Record {
        /// Arguments for `dropj-recorder record`; try `dropj record --help`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Collect "real-world" episodes with the scripted driver (runs `dropj-simulator collect …`).
    #[command(disable_help_flag = true)]
    Collect {
        /// Arguments for `dropj-simulator collect`; try `dropj collect --help`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// World model: `dropj wm train|eval|…` (runs `dropj-world-model …`).
    #[command(disable_help_flag = true)]
    Wm {
        /// Arguments for `dropj-world-model`; try `dropj wm --help`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Dream play: `dropj dream synth|play …` (runs `dropj-dream-play …`).
    #[command(disable_help_flag = true)]
    Dream {
        /// Arguments for `dropj-dream-play`; try `dropj dream --help`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Reward model: `dropj reward train|serve|sheet …` (runs `dropj-reward …`).
    #[command(disable_help_flag = true)]
    Reward {
        /// Arguments for `dropj-reward`; try `dropj reward --help`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Feedback broker: `dropj feedback serve|export|…` (runs `dropj-feedback …`).
    #[command(disable_help_flag = true)]
    Feedback {
        /// Arguments for `dropj-feedback`; try `dropj feedback --help`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Synthetic labeller: `dropj label …` (runs `dropj-labeller …`).
    #[command(disable_help_flag = true)]
    Label {
        /// Arguments for `dropj-labeller`; try `dropj label --help`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// MPC controller: `dropj mpc …` (runs `dropj-mpc …`).
    #[command(disable_help_flag = true)]
    Mpc {
        /// Arguments for `dropj-mpc`; try `dropj mpc --help`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Evaluation: `dropj eval …` (runs `dropj-eval …`).
    #[command(disable_help_flag = true)]
    Eval {
        /// Arguments for `dropj-eval`; try `dropj eval --help`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// ROS 2 bridge: `dropj ros2 serve|check …` (runs `dropj-ros2-bridge …`).
    #[command(disable_help_flag = true)]
    Ros2 {
        /// Arguments for `dropj-ros2-bridge`; try `dropj ros2 --help`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Simulator tools: `dropj sim serve|play|…` (runs `dropj-simulator …`).
    #[command(disable_help_flag = true)]
    Sim {
        /// Arguments for `dropj-simulator`; try `dropj sim --help`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
}

fn beside_exe() -> Option<PathBuf> {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(|d| d.to_path_buf()))
}

/// Runs `binary prefix… args…` and returns its exit code (like cargo's external subcommands).
fn dispatch(binary: &str, prefix: &[&str], args: &[String]) -> Result<ExitCode> {
    let Some(path) = dropj_launcher::group::resolve_binary(binary, beside_exe().as_deref()) else {
        bail!("`{binary}` is not installed next to dropj or on PATH; build it with `make build`");
    };
    let status = std::process::Command::new(&path)
        .args(prefix)
        .args(args)
        .status()
        .with_context(|| format!("cannot run {}", path.display()))?;
    Ok(ExitCode::from(
        status.code().unwrap_or(1).clamp(0, 255) as u8
    ))
}

fn read_group(file: &PathBuf) -> Result<Result<dropj_launcher::group::Group, String>> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("cannot read group file {}", file.display()))?;
    Ok(dropj_launcher::group::validate_with(
        &text,
        beside_exe().as_deref(),
        &dropj_launcher::args_check::check,
    )
    .map_err(|problems| {
        problems
            .iter()
            .map(|p| format!("{}:{p}", file.display()))
            .collect::<Vec<_>>()
            .join("\n")
    }))
}

async fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Cmd::Up { file } => match read_group(&file)? {
            Ok(group) => {
                let code = dropj_launcher::supervisor::up(group).await?;
                Ok(ExitCode::from(code as u8))
            }
            Err(problems) => {
                eprintln!("{problems}");
                Ok(ExitCode::from(2))
            }
        },
        Cmd::Validate { file } => match read_group(&file)? {
            Ok(group) => {
                println!(
                    "{}: ok — group `{}`, {} processes",
                    file.display(),
                    group.name,
                    group.processes.len()
                );
                Ok(ExitCode::SUCCESS)
            }
            Err(problems) => {
                eprintln!("{problems}");
                Ok(ExitCode::from(2))
            }
        },
        Cmd::Ps { conn, timeout_secs } => {
            let session = dropj_launcher::inspect::session(&conn.connect).await?;
            let n = dropj_launcher::inspect::ps(
                &session,
                conn.group.as_deref(),
                Duration::from_secs_f64(timeout_secs),
            )
            .await?;
            Ok(if n > 0 {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Cmd::Topics { conn, window_secs } => {
            let session = dropj_launcher::inspect::session(&conn.connect).await?;
            dropj_launcher::inspect::topics(
                &session,
                conn.group.as_deref(),
                Duration::from_secs_f64(window_secs),
            )
            .await?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Echo {
            key,
            type_name,
            count,
            conn,
        } => {
            let session = dropj_launcher::inspect::session(&conn.connect).await?;
            tokio::select! {
                res = dropj_launcher::inspect::echo(&session, &key, type_name.as_deref(), count) => res?,
                _ = tokio::signal::ctrl_c() => {}
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Bag { args } => dispatch("dropj-recorder", &["bag"], &args),
        Cmd::Record { args } => dispatch("dropj-recorder", &["record"], &args),
        Cmd::Collect { args } => dispatch("dropj-simulator", &["collect"], &args),
        Cmd::Wm { args } => dispatch("dropj-world-model", &[], &args),
        Cmd::Dream { args } => dispatch("dropj-dream-play", &[], &args),
        Cmd::Reward { args } => dispatch("dropj-reward", &[], &args),
        Cmd::Sim { args } => dispatch("dropj-simulator", &[], &args),
        Cmd::Feedback { args } => dispatch("dropj-feedback", &[], &args),
        Cmd::Label { args } => dispatch("dropj-labeller", &[], &args),
        Cmd::Mpc { args } => dispatch("dropj-mpc", &[], &args),
        Cmd::Eval { args } => dispatch("dropj-eval", &[], &args),
        Cmd::Ros2 { args } => dispatch("dropj-ros2-bridge", &[], &args),
    }
}

fn main() -> ExitCode {
    dropj_bus::app::main_async("dropj", run(Cli::parse()))
}
