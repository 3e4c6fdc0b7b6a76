//! `dropj-feedback`: work in progress this session (the crate's commands land here).

use clap::Parser;

/// The feedback broker: queries from dataset D, every labelling protocol of the paper in a browser page, answers durable in SQLite, labels out
#[derive(Parser, Debug)]
#[command(name = "dropj-feedback", version)]
struct Cli {}

fn main() -> std::process::ExitCode {
    let _cli = Cli::parse();
    dropj_app::main_sync("dropj-feedback", || -> anyhow::Result<()> {
        anyhow::bail!("no command yet")
    })
}
