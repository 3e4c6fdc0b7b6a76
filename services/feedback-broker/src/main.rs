//! `dropj-feedback` (launched as `dropj feedback …`): `serve` makes (or resumes) the query set
//! from dataset D and serves the labelling page and its HTTP API, publishing each committed
//! label on the bus; `export` writes the store as CSV / JSON or as the reward trainer's label
//! file; `status` prints a store's progress. Argument parsing and printing only; the work is
//! done by the library (and `serve.rs`, the bus module).

use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

mod serve;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use dropj_bus::BusArgs;
use dropj_feedback_broker::protocol::{JustMode, Protocol};
use dropj_feedback_broker::queries::Sizes;
use dropj_feedback_broker::start::{self, ExportNote, ExportOptions, ServeOptions};
use dropj_feedback_broker::web;

/// The feedback broker: pairs of dream segments as clips in a browser page, every labelling
/// protocol of the paper, answers durable in SQLite, labels out on the bus.
///
/// A person labels with `serve` and opens the printed URL; the synthetic labeller
/// (`dropj label`) answers through the same HTTP API (services/feedback-broker/API.md).
#[derive(Parser, Debug)]
#[command(name = "dropj-feedback", version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Serve the labelling page and the API. The first start makes the query set from D and
    /// keeps it in the store; a restart with the same store resumes it (each labeller at its
    /// next unanswered query).
    Serve(ServeArgs),
    /// Export the store: CSV / JSON for the analysis, or the reward trainer's label file.
    Export(ExportArgs),
    /// Print a store's progress, errors and agreement as JSON.
    Status {
        /// The SQLite store.
        #[arg(long)]
        store: PathBuf,
    },
}

#[derive(Args, Debug)]
struct ServeArgs {
    /// Directory of dataset D (`dream-<n>.mcap`, written by `dropj dream`).
    #[arg(long)]
    dream: PathBuf,
    /// World-model checkpoint directory (decodes the clips; must be the model D was dreamt with).
    #[arg(long)]
    checkpoint: PathBuf,
    /// SQLite store (created when missing; a restart resumes it).
    #[arg(long)]
    store: PathBuf,
    /// Labelling protocol of a new query set.
    #[arg(long, value_enum)]
    protocol: Protocol,
    /// Labeller ids (repeat or comma-separate); each gets a queue. The store remembers them.
    #[arg(long, value_delimiter = ',', required = true)]
    labeller: Vec<String>,
    /// Port (0: any free port; the URL is printed).
    #[arg(long, default_value_t = 8095)]
    port: u16,
    /// Address to bind: loopback unless told otherwise.
    #[arg(long, default_value = "127.0.0.1")]
    bind: IpAddr,
    /// Environment (`cr` or `ocr`); default: what D's metadata says, else cr.
    #[arg(long)]
    env: Option<String>,
    /// dropj-multi justification row: chuckc (Default|Grass|Chuckhole) or chuckccar (+ Car).
    #[arg(long, value_enum, default_value_t = JustMode::Chuckc)]
    justifications: JustMode,
    /// Weights file (TOML: w_s, w_def, [chuckc], [chuckccar]); default: the original code's
    /// values (see services/feedback-broker/weights/).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Preference pairs of a new query set (the study: 600).
    #[arg(long, default_value_t = 600)]
    pairs: usize,
    /// Segment length k of a preference clip.
    #[arg(long, default_value_t = 20)]
    k: usize,
    /// Sparse segments (DROS: 90), 49 transitions each.
    #[arg(long, default_value_t = 90)]
    sparse_segments: usize,
    /// States per sparse segment.
    #[arg(long, default_value_t = 50)]
    sparse_len: usize,
    /// Episode length L of D drawn from (others are left out).
    #[arg(long, default_value_t = 1000)]
    episode_steps: usize,
    /// Seed of a new query set.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Decoded clips kept in memory.
    #[arg(long, default_value_t = 64)]
    clip_cache: usize,
    /// Serve without the bus (no labels published, no label queryable; the store and
    /// `export --trainer` still hold every label).
    #[arg(long)]
    no_bus: bool,
    /// Accept a checkpoint whose hash differs from the model hash D was dreamt with.
    #[arg(long)]
    allow_other_model: bool,
    #[command(flatten)]
    bus: BusArgs,
}

#[derive(Args, Debug)]
struct ExportArgs {
    /// The SQLite store.
    #[arg(long)]
    store: PathBuf,
    /// Write every answer as CSV here.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Write every answer as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the reward trainer's label file (JSON lines) here; needs --dream.
    #[arg(long, requires = "dream")]
    trainer: Option<PathBuf>,
    /// Directory of dataset D (for --trainer: the rows are read from it).
    #[arg(long)]
    dream: Option<PathBuf>,
    /// Only this labeller's answers.
    #[arg(long)]
    labeller: Option<String>,
}

const NAME: &str = "dropj-feedback";

impl ServeArgs {
    /// The flags the library opens the broker with.
    fn options(&self) -> ServeOptions {
        ServeOptions {
            dream: self.dream.clone(),
            checkpoint: self.checkpoint.clone(),
            store: self.store.clone(),
            protocol: self.protocol,
            labellers: self.labeller.clone(),
            env: self.env.clone(),
            justifications: self.justifications,
            weights: self.weights.clone(),
            sizes: Sizes {
                pairs: self.pairs,
                k: self.k,
                sparse_segments: self.sparse_segments,
                sparse_len: self.sparse_len,
                episode_steps: self.episode_steps,
            },
            seed: self.seed,
            clip_cache: self.clip_cache,
            allow_other_model: self.allow_other_model,
        }
    }
}

impl ExportArgs {
    fn options(&self) -> ExportOptions {
        ExportOptions {
            store: self.store.clone(),
            csv: self.csv.clone(),
            json: self.json.clone(),
            trainer: self.trainer.clone(),
            dream: self.dream.clone(),
            labeller: self.labeller.clone(),
        }
    }
}

/// Ctrl-C or SIGTERM sets `stop`, which stops serving (every acknowledged answer is committed
/// already).
fn stop_on_signal(stop: Arc<AtomicBool>) {
    tokio::spawn(async move {
        let term = async {
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(mut s) => {
                    s.recv().await;
                }
                Err(_) => std::future::pending::<()>().await,
            }
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term => {}
        }
        stop.store(true, Ordering::Relaxed);
    });
}

/// `serve`: opens the broker, then serves the page and the API (and the bus, unless
/// `--no-bus`) until a signal.
async fn serve_cmd(a: ServeArgs) -> anyhow::Result<()> {
    let options = a.options();
    let broker = Arc::new(tokio::task::spawn_blocking(move || options.open_broker()).await??);
    let stop = Arc::new(AtomicBool::new(false));
    stop_on_signal(stop.clone());
    let addr = SocketAddr::new(a.bind, a.port);
    let first = a.labeller.first().cloned().unwrap_or_default();
    let n = broker.queries.len();
    let protocol = broker.set.protocol.name();
    let server = tokio::spawn(web::serve(
        web::router(broker.clone()),
        addr,
        stop.clone(),
        move |bound| {
            println!(
                "feedback broker: open http://{bound}/?labeller={first} ({n} {protocol} queries)"
            );
        },
    ));
    let bus = if a.no_bus {
        tracing::info!("--no-bus: labels stay in the store (export --trainer reads them)");
        None
    } else {
        // The rows are D's states: the model that dreamt D (its metadata), else the decoder's.
        let hash = broker
            .set
            .model_hash
            .clone()
            .unwrap_or_else(|| broker.model_hash().to_string());
        let dream = a.dream.clone();
        Some(tokio::spawn(serve::run(
            a.bus.clone(),
            broker.clone(),
            dream,
            hash,
            stop.clone(),
        )))
    };
    let served = server.await?;
    stop.store(true, Ordering::Relaxed);
    if let Some(b) = bus {
        b.await??;
    }
    served?;
    Ok(())
}

fn export_cmd(a: ExportArgs) -> anyhow::Result<()> {
    start::export_store(&a.options(), &mut |note| match note {
        ExportNote::Written(line) => println!("{line}"),
        ExportNote::LeftOut(m) => eprintln!("{NAME}: left out {m}"),
    })?;
    Ok(())
}

fn status_cmd(store: PathBuf) -> anyhow::Result<()> {
    let v = start::status(&store)?;
    println!("{}", serde_json::to_string_pretty(&v)?);
    Ok(())
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Serve(a) => serve_cmd(a).await,
        Cmd::Export(a) => tokio::task::spawn_blocking(move || export_cmd(a))
            .await?
            .context("export"),
        Cmd::Status { store } => tokio::task::spawn_blocking(move || status_cmd(store)).await?,
    }
}

impl Cli {
    /// What `--check-args` (`dropj validate`) reports, without loading a model or binding a port.
    fn problems(&self) -> Vec<String> {
        match &self.cmd {
            Cmd::Serve(a) => {
                let mut p = if a.no_bus {
                    Vec::new()
                } else {
                    a.bus.problems()
                };
                p.extend(a.options().problems());
                p
            }
            Cmd::Export(a) => start::export_problems(&a.options()),
            Cmd::Status { store } => start::status_problems(store),
        }
    }
}

fn main() -> std::process::ExitCode {
    let (args, check) = dropj_bus::app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_bus::app::check_report(NAME, &cli.problems());
    }
    dropj_bus::app::main_async(NAME, run(cli))
}
