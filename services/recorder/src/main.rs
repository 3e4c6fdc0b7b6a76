//! The `dropj-recorder` binary (`dropj record …` and `dropj bag …` of the launcher end up here):
//! parses the command line ([`cli`]), runs the bus loops ([`serve`]) or the offline bag tools,
//! and prints what they did. With `--check-args` first it only checks its arguments (what
//! `dropj validate` runs).

mod cli;
mod serve;

use clap::Parser;
use cli::{BagCommand, Cli, Command, RecordArgs};
use std::process::ExitCode;

const NAME: &str = "dropj-recorder";

fn main() -> ExitCode {
    let (args, check) = dropj_bus::app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_bus::app::check_report(NAME, &cli.problems());
    }
    dropj_bus::app::main_sync(NAME, || run(cli))
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Record(args) => record(args, true),
        Command::Bag(BagCommand::Record(args)) => record(args, false),
        Command::Bag(BagCommand::Info(args)) => {
            for (i, f) in args.files.iter().enumerate() {
                if i > 0 {
                    println!();
                }
                let info = dropj_dataset::BagReader::open(f)?.info()?;
                print!("{info}");
            }
            Ok(())
        }
        Command::Bag(BagCommand::Play(args)) => {
            let n = dropj_bus::app::runtime()?.block_on(serve::run_play(args))?;
            println!("published {n} messages");
            Ok(())
        }
        Command::Bag(BagCommand::Recover(args)) => {
            let out = args.out_path();
            let rep = dropj_dataset::recover(&args.file, &out, args.compression)?;
            println!(
                "recovered {} messages into {}",
                rep.message_count,
                out.display()
            );
            for (topic, n) in &rep.topic_counts {
                let drops = rep.drops.get(topic).copied().unwrap_or(0);
                println!("  {topic}: {n} messages, {drops} dropped (sequence gaps)");
            }
            match &rep.stopped_because {
                Some(why) => println!("the source ended early (as after a crash): {why}"),
                None => println!("the source was complete"),
            }
            Ok(())
        }
    }
}

fn record(args: RecordArgs, in_group: bool) -> anyhow::Result<()> {
    let report = dropj_bus::app::runtime()?.block_on(serve::run_record(args, in_group))?;
    print!("{report}");
    Ok(())
}
