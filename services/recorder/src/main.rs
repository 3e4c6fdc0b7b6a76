//! The `dropj-recorder` binary: parses the command line and dispatches to the library
//! (`dropj record …` and `dropj bag …` of the launcher end up here). No logic of its own.

use clap::Parser;
use dropj_recorder::cli::{BagCommand, Cli, Command};
use dropj_recorder::service;

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    dropj_bus::init_tracing();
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
            let n = runtime()?.block_on(service::run_play(args))?;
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

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

fn record(args: dropj_recorder::cli::RecordArgs, in_group: bool) -> anyhow::Result<()> {
    let report = runtime()?.block_on(service::run_record(args, in_group))?;
    print!("{report}");
    Ok(())
}
