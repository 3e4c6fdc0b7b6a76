//! `dropj-mpc`: work in progress this session (the crate's commands land here).

use clap::Parser;

/// Sample-based MPC through the world model and the reward model; deployment over the bus and evaluation with the paper's statistics
#[derive(Parser, Debug)]
#[command(name = "dropj-mpc", version)]
struct Cli {}

fn main() -> std::process::ExitCode {
    let _cli = Cli::parse();
    dropj_app::main_sync("dropj-mpc", || -> anyhow::Result<()> {
        anyhow::bail!("no command yet")
    })
}
