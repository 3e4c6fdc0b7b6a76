//! `dropj-labeller`: work in progress this session (the crate's commands land here).

use clap::Parser;

/// The synthetic labeller: answers the feedback broker's queries as a person would, from the decoded clip frames only
#[derive(Parser, Debug)]
#[command(name = "dropj-labeller", version)]
struct Cli {}

fn main() -> std::process::ExitCode {
    let _cli = Cli::parse();
    dropj_app::main_sync("dropj-labeller", || -> anyhow::Result<()> {
        anyhow::bail!("no command yet")
    })
}
