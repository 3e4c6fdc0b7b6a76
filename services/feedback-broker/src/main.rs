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
use dropj_feedback_broker::dream::{EpisodeCache, index};
use dropj_feedback_broker::export;
use dropj_feedback_broker::protocol::{JustMode, Protocol, Weights};
use dropj_feedback_broker::queries::{Sizes, Uniform};
use dropj_feedback_broker::store::Store;
use dropj_feedback_broker::web::{self, Broker, Decoder, Settings};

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

fn settings(a: &ServeArgs, env: String) -> anyhow::Result<Settings> {
    let weights = match &a.weights {
        Some(p) => Weights::load(p)?,
        None => Weights::default(),
    };
    Ok(Settings {
        protocol: a.protocol,
        env,
        mode: a.justifications,
        weights,
        sizes: Sizes {
            pairs: a.pairs,
            k: a.k,
            sparse_segments: a.sparse_segments,
            sparse_len: a.sparse_len,
            episode_steps: a.episode_steps,
        },
        seed: a.seed,
        labellers: a
            .labeller
            .iter()
            .map(|l| l.trim().to_string())
            .filter(|l| !l.is_empty())
            .collect(),
        clip_cache: a.clip_cache,
    })
}

fn open_broker(a: &ServeArgs) -> anyhow::Result<Broker> {
    let d = index(&a.dream)?;
    for s in &d.skipped {
        tracing::warn!("D: left out {s}");
    }
    let decoder = Decoder::spawn(&a.checkpoint)?;
    if let Some(h) = &d.model_hash
        && h != decoder.hash()
        && !a.allow_other_model
    {
        anyhow::bail!(
            "D in {} was dreamt by model {h}, --checkpoint {} is {}: decode with the model D was \
             made with (or pass --allow-other-model)",
            a.dream.display(),
            a.checkpoint.display(),
            decoder.hash()
        );
    }
    let env = a
        .env
        .clone()
        .or_else(|| d.env.clone())
        .unwrap_or_else(|| "cr".into());
    let s = settings(a, env)?;
    let mut store = Store::open(&a.store)?;
    let cache = EpisodeCache::new(&a.dream, 16);
    let (set, queries) = web::prepare_queries(&mut store, &d, &cache, &s, &Uniform)?;
    Ok(Broker::new(store, set, queries, cache, decoder, &s)?)
}

async fn serve_cmd(a: ServeArgs) -> anyhow::Result<()> {
    let a = Arc::new(a);
    let a2 = a.clone();
    let broker = Arc::new(tokio::task::spawn_blocking(move || open_broker(&a2)).await??);
    let stop = Arc::new(AtomicBool::new(false));
    let on_signal = stop.clone();
    // Ctrl-C or SIGTERM stops serving (every acknowledged answer is committed already).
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
        on_signal.store(true, Ordering::Relaxed);
    });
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
    let store = Store::open(&a.store)?;
    let mut answers = store.answers()?;
    if let Some(l) = &a.labeller {
        answers.retain(|x| &x.a.labeller == l);
    }
    if a.csv.is_none() && a.json.is_none() && a.trainer.is_none() {
        anyhow::bail!("nothing to export: give --csv, --json and/or --trainer");
    }
    if let Some(p) = &a.csv {
        export::write_table(p, &answers, true)?;
        println!("{}: {} answers (CSV)", p.display(), answers.len());
    }
    if let Some(p) = &a.json {
        export::write_table(p, &answers, false)?;
        println!("{}: {} answers (JSON)", p.display(), answers.len());
    }
    if let (Some(p), Some(d)) = (&a.trainer, &a.dream) {
        let cache = EpisodeCache::new(d, 16);
        let r = export::write_trainer_labels(p, &answers, &cache)?;
        for m in &r.missing {
            eprintln!("{NAME}: left out {m}");
        }
        println!(
            "{}: {} preference and {} sparse labels ({} skipped, {} superseded by a re-check's \
             answer, {} unreadable from D)",
            p.display(),
            r.preference,
            r.sparse,
            r.skipped,
            r.superseded,
            r.missing.len()
        );
    }
    Ok(())
}

fn status_cmd(store: PathBuf) -> anyhow::Result<()> {
    let s = Store::open(&store)?;
    let (queries, answered) = s.counts()?;
    let v = serde_json::json!({
        "queries": queries,
        "answered": answered,
        "labellers": s.progress()?,
        "errors": s.refused_counts()?,
        "agreement": s.agreement()?,
        "rechecks": s.recheck_counts()?,
    });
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
                if !a.dream.is_dir() {
                    p.push(format!("--dream {}: no such directory", a.dream.display()));
                }
                if let Err(e) = dropj_world_model::checkpoint::read_manifest(&a.checkpoint) {
                    p.push(format!(
                        "--checkpoint {}: not a readable checkpoint: {e}",
                        a.checkpoint.display()
                    ));
                }
                if let Some(w) = &a.weights
                    && let Err(e) = Weights::load(w)
                {
                    p.push(format!("--weights: {e}"));
                }
                if a.labeller.iter().all(|l| l.trim().is_empty()) {
                    p.push("--labeller: at least one labeller id".into());
                }
                if let Some(e) = &a.env
                    && e != "cr"
                    && e != "ocr"
                {
                    p.push(format!("--env {e}: cr or ocr"));
                }
                if a.k == 0
                    || a.k >= a.episode_steps
                    || a.sparse_len < 2
                    || a.sparse_len >= a.episode_steps
                {
                    p.push(format!(
                        "--k {} / --sparse-len {} must fit episodes of --episode-steps {}",
                        a.k, a.sparse_len, a.episode_steps
                    ));
                }
                if let Some(parent) = a.store.parent()
                    && !parent.as_os_str().is_empty()
                    && !parent.is_dir()
                {
                    p.push(format!("--store {}: no such directory", parent.display()));
                }
                p
            }
            Cmd::Export(a) => {
                let mut p = Vec::new();
                if !a.store.is_file() {
                    p.push(format!("--store {}: no such file", a.store.display()));
                }
                if let Some(d) = &a.dream
                    && !d.is_dir()
                {
                    p.push(format!("--dream {}: no such directory", d.display()));
                }
                p
            }
            Cmd::Status { store } => {
                if store.is_file() {
                    Vec::new()
                } else {
                    vec![format!("--store {}: no such file", store.display())]
                }
            }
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
