//! `dropj-world-model serve`: the bus wiring of [`WorldModelService`]. One worker thread owns
//! the model and the sessions; the queryable tasks hand it jobs through a channel and reply
//! with what it returns. The worker drains every job that is waiting before it computes, so
//! dream steps that arrive together run as one batch. The model-version message is published
//! on start and every `--version-every-secs`. Request checking, sessions and batching are the
//! library's (`dropj_world_model::service`); nothing here touches tensors.

use std::path::PathBuf;
use std::sync::mpsc;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use dropj_bus::{Bus, BusArgs, Server};
use dropj_model_wm::checkpoint;
use dropj_protocol::Message;
use dropj_protocol::msg::{
    WmDecode, WmDecodeReply, WmDreamReset, WmDreamState, WmDreamStep, WmEncode, WmEncodeReply,
    WmModelVersion,
};
use dropj_protocol::topics::world_model as topics;
use dropj_world_model::service::{RequestError, WorldModelService};
use tokio::sync::oneshot;

/// Arguments of `serve`.
#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Checkpoint directory to serve.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Most dream sessions kept at once (the least recently used is dropped beyond).
    #[arg(long, default_value_t = 256)]
    max_sessions: usize,
    /// Seconds between model-version messages (one is also sent on start).
    #[arg(long, default_value_t = 5.0)]
    version_every_secs: f64,
    /// Use the wgpu GPU backend (build with --features wgpu).
    #[arg(long)]
    gpu: bool,
    #[command(flatten)]
    bus: BusArgs,
}

impl ServeArgs {
    /// What `--check-args` reports: the checkpoint must load its manifest, the numbers must be
    /// positive, the bus flags must be usable.
    pub fn problems(&self) -> Vec<String> {
        let mut p = self.bus.problems();
        if let Err(e) = checkpoint::read_manifest(&self.checkpoint) {
            p.push(format!(
                "--checkpoint {}: not a readable checkpoint: {e:#}",
                self.checkpoint.display()
            ));
        }
        if self.max_sessions == 0 {
            p.push("--max-sessions 0: must be at least 1".into());
        }
        if !(self.version_every_secs > 0.0 && self.version_every_secs.is_finite()) {
            p.push(format!(
                "--version-every-secs {}: must be a positive number",
                self.version_every_secs
            ));
        }
        p
    }
}

type Reply<T> = oneshot::Sender<Result<T, String>>;

enum Job {
    Encode(WmEncode, Reply<WmEncodeReply>),
    Decode(WmDecode, Reply<WmDecodeReply>),
    Reset(WmDreamReset, Reply<WmDreamState>),
    Step(WmDreamStep, Reply<WmDreamState>),
    Version(oneshot::Sender<WmModelVersion>),
}

/// Runs `serve` on a 2-worker tokio runtime until Ctrl-C or the session closes.
pub fn run(a: ServeArgs) -> anyhow::Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?
        .block_on(serve(a))
}

fn note_refusal(svc: &WorldModelService, what: &str, e: &RequestError) {
    let n = svc.refused();
    if n.is_power_of_two() {
        tracing::warn!(refused = n, "{what} refused: {e}");
    }
}

fn answer<T>(svc: &WorldModelService, what: &str, r: Result<T, RequestError>, tx: Reply<T>) {
    let r = r.map_err(|e| {
        note_refusal(svc, what, &e);
        e.to_string()
    });
    let _ = tx.send(r);
}

/// The worker: owns the service, answers jobs in arrival order, batching runs of steps.
fn worker(mut svc: WorldModelService, rx: mpsc::Receiver<Job>) {
    while let Ok(first) = rx.recv() {
        let mut jobs = vec![first];
        while let Ok(j) = rx.try_recv() {
            jobs.push(j);
        }
        let mut steps: Vec<(WmDreamStep, Reply<WmDreamState>)> = Vec::new();
        let flush = |svc: &mut WorldModelService,
                     steps: &mut Vec<(WmDreamStep, Reply<WmDreamState>)>| {
            if steps.is_empty() {
                return;
            }
            let (reqs, txs): (Vec<_>, Vec<_>) = std::mem::take(steps).into_iter().unzip();
            if reqs.len() > 1 {
                tracing::debug!(batch = reqs.len(), "batched dream steps");
            }
            for (r, tx) in svc.step_batch(&reqs).into_iter().zip(txs) {
                answer(svc, "dream-step", r, tx);
            }
        };
        for job in jobs {
            if let Job::Step(req, tx) = job {
                steps.push((req, tx));
                continue;
            }
            flush(&mut svc, &mut steps);
            match job {
                Job::Encode(req, tx) => {
                    let r = svc.encode(&req);
                    answer(&svc, "encode", r, tx);
                }
                Job::Decode(req, tx) => {
                    let r = svc.decode(&req);
                    answer(&svc, "decode", r, tx);
                }
                Job::Reset(req, tx) => {
                    let r = svc.reset(&req);
                    answer(&svc, "dream-reset", r, tx);
                }
                Job::Version(tx) => {
                    let _ = tx.send(svc.version());
                }
                Job::Step(..) => {}
            }
        }
        flush(&mut svc, &mut steps);
    }
}

/// Forwards the requests of one queryable to the worker and replies with its answers.
fn pump<Req, Rep>(
    server: Server<Req, Rep>,
    jobs: mpsc::Sender<Job>,
    make: fn(Req, Reply<Rep>) -> Job,
) -> tokio::task::JoinHandle<()>
where
    Req: Message + Clone + Send + 'static,
    Rep: Message + Send + 'static,
{
    tokio::spawn(async move {
        while let Some(inc) = server.next().await {
            let (tx, rx) = oneshot::channel();
            let req = inc.req.clone();
            if jobs.send(make(req, tx)).is_err() {
                let _ = inc.reply_err("the world-model worker stopped").await;
                break;
            }
            tokio::spawn(async move {
                let sent = match rx.await {
                    Ok(Ok(rep)) => inc.reply(&rep).await,
                    Ok(Err(e)) => inc.reply_err(&e).await,
                    Err(_) => inc.reply_err("the world-model worker stopped").await,
                };
                if let Err(e) = sent {
                    tracing::debug!("reply failed: {e}");
                }
            });
        }
    })
}

async fn serve(a: ServeArgs) -> anyhow::Result<()> {
    let device = dropj_model_wm::device(a.gpu);
    let (model, manifest) = checkpoint::load(&a.checkpoint, None, &device)
        .with_context(|| format!("loading {}", a.checkpoint.display()))?;
    let hash = manifest.content_hash.clone();
    let svc = WorldModelService::new(
        model,
        manifest,
        &a.checkpoint.display().to_string(),
        device,
        a.max_sessions,
    );
    let bus = Bus::open("world-model", &a.bus).await?;
    let key = |name: &str| bus.addr().topic(name);
    let encode = bus
        .serve::<WmEncode, WmEncodeReply>(&key(topics::ENCODE.name))
        .await?;
    let decode = bus
        .serve::<WmDecode, WmDecodeReply>(&key(topics::DECODE.name))
        .await?;
    let reset = bus
        .serve::<WmDreamReset, WmDreamState>(&key(topics::DREAM_RESET.name))
        .await?;
    let step = bus
        .serve::<WmDreamStep, WmDreamState>(&key(topics::DREAM_STEP.name))
        .await?;
    let version = bus.publisher(topics::MODEL_VERSION).await?;
    let (tx, rx) = mpsc::channel::<Job>();
    // Detached: it ends when every job sender is gone (or with the process).
    std::thread::Builder::new()
        .name("world-model".into())
        .spawn(move || worker(svc, rx))
        .context("starting the model thread")?;
    let tasks = vec![
        pump(encode, tx.clone(), Job::Encode),
        pump(decode, tx.clone(), Job::Decode),
        pump(reset, tx.clone(), Job::Reset),
        pump(step, tx.clone(), Job::Step),
    ];
    tracing::info!(base = %bus.addr().base(), %hash, "world model served");
    let every = Duration::from_secs_f64(a.version_every_secs.max(0.1));
    let mut tick = tokio::time::interval(every);
    loop {
        tokio::select! {
            _ = tick.tick() => {
                let (vtx, vrx) = oneshot::channel();
                if tx.send(Job::Version(vtx)).is_err() {
                    break;
                }
                match vrx.await {
                    Ok(v) => {
                        if let Err(e) = version.put(&v).await {
                            tracing::warn!("model-version publish failed: {e}");
                        }
                    }
                    Err(_) => break,
                }
            }
            _ = tokio::signal::ctrl_c() => {
                tracing::info!("interrupted, stopping");
                break;
            }
        }
    }
    for t in tasks {
        t.abort();
    }
    drop(tx);
    bus.close().await?;
    Ok(())
}
