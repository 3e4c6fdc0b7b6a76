//! `dropj-labeller` (front door `dropj label …`): `run` answers a feedback broker's queries
//! over its HTTP API as a synthetic person, from the decoded frames only; `measure` measures
//! its safety judgement on VAE reconstructions of real recordings against the simulator's
//! off-road flags. `--check-args` checks a command line without running it.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use dropj_labeller::answer::Noise;
use dropj_labeller::client::{RunConfig, run};
use dropj_labeller::judge::Sight;
use dropj_labeller::measure::{MeasureConfig, Reconstruction, measure};
use dropj_vision::EnvKind;
use indicatif::{ProgressBar, ProgressStyle};

const NAME: &str = "dropj-labeller";

/// The synthetic labeller: answers the feedback broker's queries as a person would, from the
/// decoded clip frames and the shown actions only (safety from the colours under the car:
/// grass or kerb, chuckholes, other cars; progress from image motion), with B-Pref's noise
/// models and the paper's robustness settings, seeded.
#[derive(Parser, Debug)]
#[command(name = NAME, version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Answer the broker's queries (next → frames → judge → answer) until its queue is done.
    Run {
        /// The broker's base URL.
        #[arg(long, default_value = "http://127.0.0.1:8095")]
        url: String,
        /// Labeller id: the broker's queue to answer (named with the broker's --labeller).
        #[arg(long, default_value = "synth-0")]
        labeller: String,
        /// Stop after this many answers.
        #[arg(long)]
        limit: Option<u64>,
        /// Seconds to keep retrying a broker that cannot be reached (a restart).
        #[arg(long, default_value_t = 10.0)]
        retry_secs: f64,
        /// Hide the progress bar.
        #[arg(long)]
        quiet: bool,
        /// Print the counts as JSON at the end.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        noise: Noise,
        #[command(flatten)]
        sight: Sight,
    },
    /// Measure the safety judgement on VAE reconstructions of real recordings: recall of safe
    /// and of unsafe clips and their mean, against the recorded off-road flags.
    Measure {
        /// World-model checkpoint directory (its VAE reconstructs the frames).
        #[arg(long)]
        checkpoint: PathBuf,
        /// MCAP recordings of `dropj collect` (files or directories).
        #[arg(long, required = true, num_args = 1..)]
        recordings: Vec<PathBuf>,
        /// Environment of the episodes used: cr or ocr.
        #[arg(long, default_value = "cr")]
        env: String,
        /// Clips in the set.
        #[arg(long, default_value_t = 200)]
        clips: usize,
        /// States per clip.
        #[arg(long, default_value_t = 20)]
        k: usize,
        /// Share of unsafe clips (oversampled; at least 0.25).
        #[arg(long, default_value_t = 0.5)]
        unsafe_share: f64,
        /// Seed of the clip draw.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Directory for the report (labeller-measure.md and .json).
        #[arg(long, default_value = "runs/labeller-measure")]
        out: PathBuf,
        /// Also write a PNG sheet of every misjudged clip into <out>/misjudged.
        #[arg(long)]
        sheets: bool,
        #[command(flatten)]
        sight: Sight,
    },
}

fn problems(cli: &Cli) -> Vec<String> {
    let mut p = Vec::new();
    match &cli.cmd {
        Cmd::Run {
            url,
            labeller,
            noise,
            retry_secs,
            ..
        } => {
            if !url.starts_with("http://") {
                p.push(format!(
                    "--url {url}: only plain http://host:port is spoken"
                ));
            }
            if labeller.is_empty() {
                p.push("--labeller is empty".into());
            }
            if let Err(e) = noise.check() {
                p.push(e);
            }
            if !(retry_secs.is_finite() && *retry_secs >= 0.0) {
                p.push(format!("--retry-secs {retry_secs} is not ≥ 0"));
            }
        }
        Cmd::Measure {
            checkpoint,
            recordings,
            env,
            clips,
            k,
            unsafe_share,
            ..
        } => {
            if !checkpoint.join("world-model.json").is_file() {
                p.push(format!(
                    "--checkpoint {}: no world-model.json there",
                    checkpoint.display()
                ));
            }
            for r in recordings {
                if !r.exists() {
                    p.push(format!("--recordings {}: does not exist", r.display()));
                }
            }
            if EnvKind::from_name(env).is_none() {
                p.push(format!("--env {env}: cr or ocr"));
            }
            if *clips == 0 || *k == 0 {
                p.push("--clips and --k must be ≥ 1".into());
            }
            if !(0.25..=1.0).contains(unsafe_share) {
                p.push(format!("--unsafe-share {unsafe_share}: 0.25 ..= 1"));
            }
        }
    }
    p
}

fn bar(len: u64, quiet: bool) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::new(len);
    if let Ok(s) = ProgressStyle::with_template("{bar:40} {pos}/{len} {msg} [{elapsed}<{eta}]") {
        b.set_style(s);
    }
    b
}

fn go(cli: Cli) -> anyhow::Result<()> {
    let p = problems(&cli);
    if !p.is_empty() {
        anyhow::bail!("{}", p.join("; "));
    }
    match cli.cmd {
        Cmd::Run {
            url,
            labeller,
            limit,
            retry_secs,
            quiet,
            json,
            noise,
            sight,
        } => {
            let cfg = RunConfig {
                url: url.clone(),
                labeller: labeller.clone(),
                noise,
                sight,
                limit,
                retry: Duration::from_secs_f64(retry_secs),
                timeout: Duration::from_secs(30),
            };
            let pb = bar(0, quiet);
            let counts = run(&cfg, |q, c| {
                pb.set_length(q.total);
                pb.set_position(q.n);
                pb.set_message(format!(
                    "{} stored, {} skipped, {} duplicate",
                    c.stored, c.skipped, c.duplicates
                ));
            })?;
            pb.finish_and_clear();
            eprintln!(
                "{labeller} at {url}: {} answers stored ({} skipped), {} already answered, by \
                 protocol {:?}, noise {:?}, {} retries",
                counts.stored,
                counts.skipped,
                counts.duplicates,
                counts.by_protocol,
                counts.fates,
                counts.retries
            );
            if json {
                println!("{}", serde_json::to_string(&counts)?);
            }
            Ok(())
        }
        Cmd::Measure {
            checkpoint,
            recordings,
            env,
            clips,
            k,
            unsafe_share,
            seed,
            out,
            sheets,
            sight,
        } => {
            let env = EnvKind::from_name(&env).context("env")?;
            let recon = Reconstruction::load(&checkpoint)?;
            let cfg = MeasureConfig {
                clips,
                k,
                seed,
                unsafe_share,
                sight,
            };
            std::fs::create_dir_all(&out).with_context(|| format!("{}", out.display()))?;
            let sheet_dir = sheets.then(|| out.join("misjudged"));
            let pb = bar(0, false);
            let report = measure(
                &recon,
                &checkpoint,
                &recordings,
                env,
                &cfg,
                sheet_dir.as_deref(),
                |d, n| {
                    pb.set_length(n as u64);
                    pb.set_position(d as u64);
                },
            )?;
            pb.finish_and_clear();
            let md = report.markdown();
            print!("{md}");
            let mdp = out.join("labeller-measure.md");
            std::fs::write(&mdp, &md).with_context(|| format!("{}", mdp.display()))?;
            let jp = out.join("labeller-measure.json");
            std::fs::write(&jp, serde_json::to_string_pretty(&report)?)
                .with_context(|| format!("{}", jp.display()))?;
            eprintln!("written {} and {}", mdp.display(), jp.display());
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    let (args, check) = dropj_app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_app::check_report(NAME, &problems(&cli));
    }
    dropj_app::main_sync(NAME, || go(cli))
}
