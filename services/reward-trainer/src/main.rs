//! `dropj-reward`: the reward trainer's command line. `train` does one training run from a
//! label file (`dropj_reward_trainer::train`) and writes a checkpoint with the held-out figures
//! and training-curve PNGs; bad labels are refused one line each, counted, and never trained
//! on. `serve` is the online trainer on the bus (`serve.rs`): every label of
//! the feedback broker, a new checkpoint every N new labels, announced as
//! `reward-model-version`.

use std::time::Duration;

mod serve;

use clap::{Parser, Subcommand};
use dropj_reward_trainer::sheet::{self, SheetArgs};
use dropj_reward_trainer::train::{TrainArgs, train};
use serve::ServeCli;

const NAME: &str = "dropj-reward";

#[derive(Parser, Debug)]
#[command(
    name = NAME,
    version,
    about = "Train the reward models of DROP/DROPe/DROPJ and DROS/ReQueST",
    long_about = "Train the reward models of DROP/DROPe/DROPJ (the preference ensemble) and \
                  DROS/ReQueST (the sparse-label classifier): `train` does one run from a label \
                  file, `serve` trains online from the feedback broker's labels on the bus. \
                  Every run writes a checkpoint directory (reward-model.safetensors + \
                  reward-model.json with its content hash, loss.png, heldout-accuracy.png)."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Does r̂ go down on grass? r̂ along a real recorded episode in the states the MPC
    /// controller sees there (μ of each frame, (c, h) advanced with the recorded actions and
    /// reset every 50 steps), compared on the simulator's off-road steps and road steps (the
    /// flags only measure; the model never sees them): prints the means, their difference and
    /// a one-sided Mann–Whitney U p-value, and writes sheet.png, steps.csv and summary.json.
    Sheet(SheetArgs),
    /// One training run from a label file; writes a checkpoint directory.
    Train(TrainArgs),
    /// Train online from the feedback broker's labels on the bus: read every committed label
    /// at start (the broker's labels-all queryable), subscribe to new ones, retrain every
    /// --retrain-every new labels into a new checkpoint <out>/v<NNNN> and publish its
    /// reward-model-version. Labels of another world model, another width or the other kind
    /// are refused (logged, counted). With --tau-mean/--tau-std, a preference label the
    /// current model disputes (the paper's answer-error rule) is held back and its query sent
    /// to the broker on `recheck`, once; the re-answer is taken as verified.
    Serve(ServeCli),
}

impl Cli {
    fn problems(&self) -> Vec<String> {
        match &self.cmd {
            Cmd::Serve(s) => s.problems(),
            Cmd::Sheet(s) => s.problems(),
            Cmd::Train(t) => t.problems(),
        }
    }
}

fn main() -> std::process::ExitCode {
    let (args, check) = dropj_bus::app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_bus::app::check_report(NAME, &cli.problems());
    }
    match cli.cmd {
        Cmd::Serve(s) => {
            let cfg = s.config();
            let args = serve::ServeArgs {
                bus: s.bus,
                out: s.out,
                broker: s.broker,
                query_timeout: Duration::from_secs_f64(s.query_timeout),
            };
            dropj_bus::app::main_async(NAME, serve::serve(args, cfg))
        }
        Cmd::Sheet(a) => dropj_app::main_sync(NAME, || sheet::run(a)),
        Cmd::Train(a) => dropj_app::main_sync(NAME, || train(&a)),
    }
}
