//! The broker's HTTP server (axum on the workspace's tokio) and its page: the API of
//! `API.md` and the labelling page (static HTML/JS embedded with `include_str!`).
//!
//! [`Broker`] is the state every handler shares: the query set (made once from D and kept in
//! the store, so a restart resumes it), the store behind a mutex used from `spawn_blocking`
//! (an answer is acknowledged only after its commit), D's episode cache, the decoder thread
//! that owns the world model ([`Decoder`]), and a small cache of decoded clips (the next
//! query's clips are decoded as soon as the query is handed out, so the page's first frame
//! does not wait for the model). Committed answers are sent on a broadcast channel: the
//! binary's bus module publishes them, the WebSocket pushes the status.
//!
//! Bad input never stops the server: each refusal is a 4xx with a JSON `error`, logged and
//! counted under its kind in the store's `refused` table (`/api/status` shows the counts).

use std::collections::{HashMap, VecDeque};
use std::net::SocketAddr;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

use axum::Router;
use axum::body::Bytes;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path as UrlPath, State};
use axum::http::{StatusCode, header};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use serde::Deserialize;
use serde_json::{Value, json};
use tokio::sync::broadcast;

use crate::BrokerError;
use crate::dream::{ClipModel, DreamError, DreamIndex, EpisodeCache, clip_actions, clip_latents};
use crate::protocol::{AnswerError, JustMode, Protocol, Weights, outcome, parse_answer};
use crate::queries::{QuerySpec, SelectionRule, Sizes, make_queries, usable};
use crate::store::{
    Event, Inserted, NewAnswer, QuerySet, RecheckOutcome, RecheckRequest, Store, StoredAnswer,
};

/// The labelling page.
pub const PAGE: &str = include_str!("page.html");

/// Decoded clips by (query position, side), newest first.
type ClipCache = VecDeque<((usize, usize), Arc<Vec<u8>>)>;

type Job = (
    Vec<Vec<f32>>,
    mpsc::SyncSender<Result<Vec<Vec<u8>>, String>>,
);

/// The thread that owns the world model and decodes latents to frames, one batch at a time.
pub struct Decoder {
    tx: mpsc::Sender<Job>,
    size_px: usize,
    hash: String,
}

impl Decoder {
    /// Loads the checkpoint `dir` on a thread of its own.
    pub fn spawn(dir: &Path) -> Result<Decoder, BrokerError> {
        let (tx, rx) = mpsc::channel::<Job>();
        let (ready_tx, ready_rx) = mpsc::sync_channel(1);
        let dir = dir.to_path_buf();
        std::thread::Builder::new()
            .name("decoder".into())
            .spawn(move || {
                let model = match ClipModel::load(&dir) {
                    Ok(m) => m,
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                let _ = ready_tx.send(Ok((model.size_px(), model.hash().to_string())));
                while let Ok((zs, reply)) = rx.recv() {
                    let refs: Vec<&[f32]> = zs.iter().map(Vec::as_slice).collect();
                    let _ = reply.send(model.decode(&refs).map_err(|e| e.to_string()));
                }
            })
            .map_err(|e| BrokerError::Model(format!("starting the decoder thread: {e}")))?;
        let (size_px, hash) = ready_rx
            .recv()
            .map_err(|_| BrokerError::Model("the decoder thread ended".into()))??;
        Ok(Decoder { tx, size_px, hash })
    }

    /// Frame side in pixels.
    pub fn size_px(&self) -> usize {
        self.size_px
    }

    /// The model's content hash.
    pub fn hash(&self) -> &str {
        &self.hash
    }

    /// Decodes each z to an rgb8 frame (blocking).
    pub fn decode(&self, zs: Vec<Vec<f32>>) -> Result<Vec<Vec<u8>>, String> {
        let (tx, rx) = mpsc::sync_channel(1);
        self.tx
            .send((zs, tx))
            .map_err(|_| "the decoder thread ended".to_string())?;
        rx.recv()
            .map_err(|_| "the decoder thread ended".to_string())?
    }
}

/// How the broker is set up.
#[derive(Debug, Clone)]
pub struct Settings {
    /// The protocol of a new query set.
    pub protocol: Protocol,
    /// `cr` or `ocr`.
    pub env: String,
    /// Justification row of dropj-multi.
    pub mode: JustMode,
    /// μ weights.
    pub weights: Weights,
    /// Sizes of a new query set.
    pub sizes: Sizes,
    /// Seed of a new query set.
    pub seed: u64,
    /// Labellers to add.
    pub labellers: Vec<String>,
    /// Decoded clips kept.
    pub clip_cache: usize,
}

/// Makes the query set from D, or takes the one the store holds (a restart): a store made for
/// another protocol is refused.
pub fn prepare_queries(
    store: &mut Store,
    index: &DreamIndex,
    cache: &EpisodeCache,
    s: &Settings,
    rule: &dyn SelectionRule,
) -> Result<(QuerySet, Vec<QuerySpec>), BrokerError> {
    if let Some((set, specs)) = store.query_set()? {
        if set.protocol != s.protocol {
            return Err(BrokerError::Config(format!(
                "{} holds a {} query set, not {}: use another --store for another protocol",
                store.path().display(),
                set.protocol.name(),
                s.protocol.name()
            )));
        }
        tracing::info!(queries = specs.len(), "resuming the store's query set");
        return Ok((set, specs));
    }
    let (eps, left_out) = usable(&index.episodes, &s.sizes);
    for l in &left_out {
        tracing::warn!("{l}");
    }
    let mut specs = make_queries(&eps, &s.sizes, s.protocol, rule, s.seed)?;
    for q in &mut specs {
        q.actions = q
            .segments
            .iter()
            .map(|seg| {
                let ep = cache
                    .get(&seg.file)
                    .map_err(|e| BrokerError::Dream(e.to_string()))?;
                clip_actions(&ep, seg, q.t).map_err(|e| BrokerError::Dream(e.to_string()))
            })
            .collect::<Result<_, _>>()?;
    }
    let set = QuerySet {
        protocol: s.protocol,
        env: s.env.clone(),
        seed: s.seed,
        rule: rule.name(),
        sizes: serde_json::to_value(&s.sizes).unwrap_or(Value::Null),
        dream_dir: index.dir.display().to_string(),
        model_hash: index.model_hash.clone(),
    };
    store.init_queries(&set, &specs)?;
    tracing::info!(queries = specs.len(), "made a new query set");
    Ok((set, specs))
}

/// The state the handlers share.
pub struct Broker {
    /// The query set's parameters.
    pub set: QuerySet,
    /// The queries in queue order.
    pub queries: Vec<QuerySpec>,
    by_id: HashMap<String, usize>,
    store: Mutex<Store>,
    episodes: EpisodeCache,
    decoder: Decoder,
    clips: Mutex<ClipCache>,
    decoding: Mutex<()>,
    clip_cache: usize,
    mode: JustMode,
    weights: Weights,
    commits: broadcast::Sender<StoredAnswer>,
    labellers: Vec<String>,
}

impl Broker {
    /// A broker over `store` (with its query set made or resumed) and D's `episodes`.
    pub fn new(
        mut store: Store,
        set: QuerySet,
        queries: Vec<QuerySpec>,
        episodes: EpisodeCache,
        decoder: Decoder,
        s: &Settings,
    ) -> Result<Broker, BrokerError> {
        for l in &s.labellers {
            store.add_labeller(l)?;
        }
        let by_id = queries
            .iter()
            .enumerate()
            .map(|(i, q)| (q.id.clone(), i))
            .collect();
        let (commits, _) = broadcast::channel(4096);
        let labellers = store.labellers()?;
        Ok(Broker {
            set,
            queries,
            by_id,
            store: Mutex::new(store),
            episodes,
            decoder,
            clips: Mutex::new(VecDeque::new()),
            decoding: Mutex::new(()),
            clip_cache: s.clip_cache.max(2),
            mode: s.mode,
            weights: s.weights.clone(),
            commits,
            labellers,
        })
    }

    /// The content hash of the world model that decodes the clips.
    pub fn model_hash(&self) -> &str {
        self.decoder.hash()
    }

    /// Whether `l` is a labeller of the store (labellers are added at start only).
    pub fn is_labeller(&self, l: &str) -> Result<bool, BrokerError> {
        Ok(self.labellers.iter().any(|x| x == l))
    }

    /// Committed answers, as they commit.
    pub fn subscribe(&self) -> broadcast::Receiver<StoredAnswer> {
        self.commits.subscribe()
    }

    /// Runs `f` on the store (blocking: call from a blocking thread).
    pub fn with_store<T>(&self, f: impl FnOnce(&mut Store) -> T) -> T {
        let mut s = self.store.lock().unwrap_or_else(|e| e.into_inner());
        f(&mut s)
    }

    /// Logs a refused request and counts it under `kind` (`/api/status`'s `errors`).
    pub fn refuse(&self, kind: &str, labeller: Option<&str>, query: Option<&str>, why: &str) {
        tracing::warn!(kind, labeller, query, "refused: {why}");
        if let Err(e) = self.with_store(|s| s.record_refused(kind, labeller, query, why)) {
            tracing::error!("counting a refusal: {e}");
        }
    }

    /// The decoded frames of clip `side` of query `pos` (cached), raw RGB8.
    pub fn clip_frames(&self, pos: usize, side: usize) -> Result<Arc<Vec<u8>>, DreamError> {
        // A D file that has gone is reported even when its clip is cached (one stat).
        let file = &self.queries[pos].segments[side].file;
        if !self.episodes.dir().join(file).exists() {
            return Err(DreamError::Missing(file.clone()));
        }
        {
            let c = self.clips.lock().unwrap_or_else(|e| e.into_inner());
            if let Some((_, f)) = c.iter().find(|(k, _)| *k == (pos, side)) {
                return Ok(f.clone());
            }
        }
        // One decode at a time (the decoder is one thread anyway): a request that arrives
        // while its clip is being prefetched waits for it instead of decoding it again.
        let _one = self.decoding.lock().unwrap_or_else(|e| e.into_inner());
        {
            let c = self.clips.lock().unwrap_or_else(|e| e.into_inner());
            if let Some((_, f)) = c.iter().find(|(k, _)| *k == (pos, side)) {
                return Ok(f.clone());
            }
        }
        let q = &self.queries[pos];
        let seg = &q.segments[side];
        let ep = self.episodes.get(&seg.file)?;
        let zs: Vec<Vec<f32>> = clip_latents(&ep, seg, q.t)?
            .into_iter()
            .map(<[f32]>::to_vec)
            .collect();
        let frames = self.decoder.decode(zs).map_err(|why| DreamError::Bad {
            file: seg.file.clone(),
            why,
        })?;
        let bytes = Arc::new(frames.concat());
        let mut c = self.clips.lock().unwrap_or_else(|e| e.into_inner());
        c.push_front(((pos, side), bytes.clone()));
        c.truncate(self.clip_cache);
        Ok(bytes)
    }

    /// Takes a reward trainer's re-check request (blocking): stored and put at the front of
    /// the labeller's queue, or, when it names no committed first answer, counted under its
    /// kind and dropped; a repeated request is counted as `recheck_duplicate` and changes
    /// nothing.
    pub fn recheck(&self, r: &RecheckRequest) -> Result<RecheckOutcome, BrokerError> {
        let out = self.with_store(|s| s.add_recheck(r))?;
        match &out {
            RecheckOutcome::Queued(_) => tracing::info!(
                label = r.label,
                query = %r.query,
                labeller = %r.labeller,
                mu = r.mu,
                mu_hat_mean = r.mu_hat_mean,
                mu_hat_std = r.mu_hat_std,
                "re-check: the query is asked again"
            ),
            RecheckOutcome::Duplicate => self.refuse(
                "recheck_duplicate",
                Some(&r.labeller),
                Some(&r.query),
                &format!("label {} was asked again already", r.label),
            ),
            RecheckOutcome::Refused { kind, why } => {
                self.refuse(kind, Some(&r.labeller), Some(&r.query), why)
            }
        }
        Ok(out)
    }

    /// The API's `Query` object of query `pos` for a labeller (`recheck_of`: the label it asks
    /// again, when it is a re-check).
    pub fn query_json_of(&self, pos: usize, recheck_of: Option<i64>) -> Value {
        let mut v = self.query_json(pos);
        v["recheck_of"] = json!(recheck_of);
        v
    }

    /// The API's `Query` object of query `pos` for a labeller.
    pub fn query_json(&self, pos: usize) -> Value {
        let q = &self.queries[pos];
        let px = self.decoder.size_px();
        let clips: Vec<Value> = q
            .segments
            .iter()
            .enumerate()
            .map(|(side, seg)| {
                json!({
                    "frames": if q.t.is_some() { 1 } else { seg.len },
                    "width": px,
                    "height": px,
                    "actions": q.actions.get(side).cloned().unwrap_or_default(),
                    "frames_url": format!("/api/queries/{}/clips/{side}/frames", q.id),
                })
            })
            .collect();
        let justifications: Vec<&str> = if q.protocol == Protocol::DropjMulti {
            self.mode.offered().iter().map(|j| j.name()).collect()
        } else {
            Vec::new()
        };
        json!({
            "id": q.id,
            "protocol": q.protocol.name(),
            "n": pos + 1,
            "total": self.queries.len(),
            "env": self.set.env,
            "justifications": justifications,
            "clips": clips,
        })
    }

    /// `/api/status`.
    pub fn status(&self) -> Result<Value, BrokerError> {
        self.with_store(|s| {
            let (queries, answered) = s.counts()?;
            Ok(json!({
                "queries": queries,
                "answered": answered,
                "labellers": s.progress()?,
                "errors": s.refused_counts()?,
                "agreement": s.agreement()?,
                "rechecks": s.recheck_counts()?,
                "protocol": self.set.protocol.name(),
                "env": self.set.env,
            }))
        })
    }

    /// Handles a POST of an answer: (HTTP status, JSON body).
    pub fn answer(&self, body: &[u8]) -> (StatusCode, Value) {
        let bad = |code: StatusCode, kind: &str, l: Option<&str>, q: Option<&str>, why: String| {
            self.refuse(kind, l, q, &why);
            (code, json!({ "error": why }))
        };
        let post: AnswerPost = match serde_json::from_slice(body) {
            Ok(p) => p,
            Err(e) => {
                let kind = if e.to_string().contains("`labeller`") {
                    "missing_labeller"
                } else {
                    "malformed"
                };
                return bad(
                    StatusCode::BAD_REQUEST,
                    kind,
                    None,
                    None,
                    format!("malformed answer body: {e}"),
                );
            }
        };
        let (l, qid) = (post.labeller.as_str(), post.query.as_str());
        if l.trim().is_empty() {
            return bad(
                StatusCode::BAD_REQUEST,
                "missing_labeller",
                None,
                Some(qid),
                "the labeller id is empty".into(),
            );
        }
        let known = self.is_labeller(l);
        match known {
            Ok(true) => {}
            Ok(false) => {
                return bad(
                    StatusCode::NOT_FOUND,
                    "unknown_labeller",
                    Some(l),
                    Some(qid),
                    format!("unknown labeller {l:?} (name it with serve --labeller)"),
                );
            }
            Err(e) => {
                return (
                    StatusCode::INTERNAL_SERVER_ERROR,
                    json!({"error": e.to_string()}),
                );
            }
        }
        let Some(&pos) = self.by_id.get(qid) else {
            return bad(
                StatusCode::NOT_FOUND,
                "unknown_query",
                Some(l),
                Some(qid),
                format!("unknown query {qid:?}"),
            );
        };
        let spec = &self.queries[pos];
        if post.protocol != spec.protocol.name() {
            return bad(
                StatusCode::BAD_REQUEST,
                "other_protocol",
                Some(l),
                Some(qid),
                format!(
                    "query {qid} is asked in protocol {}, the answer says {:?}",
                    spec.protocol.name(),
                    post.protocol
                ),
            );
        }
        let valid_events = post
            .events
            .iter()
            .all(|e| EVENT_KINDS.contains(&e.what.as_str()) && e.ms.is_finite() && e.ms >= 0.0);
        if !(valid_events && post.total_ms.is_finite() && post.total_ms >= 0.0) {
            return bad(
                StatusCode::BAD_REQUEST,
                "malformed",
                Some(l),
                Some(qid),
                format!(
                    "events must be {{\"what\": one of {EVENT_KINDS:?}, \"ms\": >= 0}} and total_ms >= 0"
                ),
            );
        }
        let answer = match parse_answer(spec.protocol, self.mode, &post.answer) {
            Ok(a) => a,
            Err(e) => {
                let (code, kind) = match &e {
                    AnswerError::Malformed(_) => (StatusCode::BAD_REQUEST, "malformed"),
                    AnswerError::OtherProtocol { .. } => {
                        (StatusCode::BAD_REQUEST, "other_protocol")
                    }
                    AnswerError::Rule(_) => (StatusCode::UNPROCESSABLE_ENTITY, "rule"),
                };
                return bad(code, kind, Some(l), Some(qid), e.to_string());
            }
        };
        let out = outcome(spec.protocol, self.mode, &self.weights, &answer);
        let new = NewAnswer {
            query: qid.to_string(),
            protocol: spec.protocol,
            labeller: l.to_string(),
            answer: answer.to_json(),
            events: post.events,
            repeats: post.repeats,
            skipped: answer == crate::protocol::Answer::Skip,
            total_ms: post.total_ms,
            mu: out.mu,
            reward: out.reward,
            spec: spec.clone(),
        };
        match self.with_store(|s| s.insert_answer(&new)) {
            Ok(Inserted::Stored(a)) => {
                let _ = self.commits.send(*a);
                (
                    StatusCode::OK,
                    json!({"stored": true, "mu": out.mu, "reward": out.reward}),
                )
            }
            Ok(Inserted::Duplicate(first)) => {
                let why = format!("{l} answered {qid} already (answer {} stands)", first.seq);
                self.refuse("duplicate", Some(l), Some(qid), &why);
                (
                    StatusCode::CONFLICT,
                    json!({"error": why, "first": first.a.answer, "mu": first.a.mu}),
                )
            }
            Err(e) => {
                tracing::error!("storing an answer: {e}");
                (
                    StatusCode::INTERNAL_SERVER_ERROR,
                    json!({"error": format!("not stored: {e}")}),
                )
            }
        }
    }
}

/// The `what` of an answer's events.
pub const EVENT_KINDS: [&str; 6] = [
    "left_safe",
    "right_safe",
    "preference",
    "justification",
    "label",
    "repeat",
];

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AnswerPost {
    labeller: String,
    query: String,
    protocol: String,
    answer: Value,
    #[serde(default)]
    events: Vec<Event>,
    #[serde(default)]
    repeats: u32,
    #[serde(default)]
    total_ms: f64,
}

fn json_response(code: StatusCode, v: &Value) -> Response {
    (
        code,
        [(header::CONTENT_TYPE, "application/json")],
        v.to_string(),
    )
        .into_response()
}

async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<T, Response> {
    tokio::task::spawn_blocking(f).await.map_err(|e| {
        json_response(
            StatusCode::INTERNAL_SERVER_ERROR,
            &json!({"error": format!("worker failed: {e}")}),
        )
    })
}

async fn page() -> Html<&'static str> {
    Html(PAGE)
}

async fn next(State(b): State<Arc<Broker>>, UrlPath(labeller): UrlPath<String>) -> Response {
    let b2 = b.clone();
    let r = blocking(move || {
        let known = b2.is_labeller(&labeller)?;
        if !known {
            b2.refuse(
                "unknown_labeller",
                Some(&labeller),
                None,
                "asked for the next query",
            );
            return Ok(None);
        }
        Ok::<_, BrokerError>(Some(b2.with_store(|s| s.next_item(&labeller))?))
    })
    .await;
    match r {
        Err(resp) => resp,
        Ok(Err(e)) => json_response(
            StatusCode::INTERNAL_SERVER_ERROR,
            &json!({"error": e.to_string()}),
        ),
        Ok(Ok(None)) => json_response(
            StatusCode::NOT_FOUND,
            &json!({"error": "unknown labeller (name it with serve --labeller)"}),
        ),
        Ok(Ok(Some(None))) => StatusCode::NO_CONTENT.into_response(),
        Ok(Ok(Some(Some(item)))) => {
            let pos = item.pos;
            // Decode this query's clips now and the following query's after them, so the
            // page's first frame does not wait for the model.
            let pre = b.clone();
            tokio::task::spawn_blocking(move || {
                for p in [pos, pos + 1]
                    .into_iter()
                    .filter(|p| *p < pre.queries.len())
                {
                    for side in 0..pre.queries[p].segments.len() {
                        if let Err(e) = pre.clip_frames(p, side) {
                            tracing::debug!("prefetch of {p}/{side}: {e}");
                        }
                    }
                }
            });
            json_response(StatusCode::OK, &b.query_json_of(pos, item.recheck_of))
        }
    }
}

async fn frames(
    State(b): State<Arc<Broker>>,
    UrlPath((id, side)): UrlPath<(String, String)>,
) -> Response {
    let Some(&pos) = b.by_id.get(&id) else {
        let b2 = b.clone();
        let _ = blocking(move || b2.refuse("unknown_query", None, Some(&id), "frames asked")).await;
        return json_response(StatusCode::NOT_FOUND, &json!({"error": "unknown query"}));
    };
    let n = b.queries[pos].segments.len();
    let Some(side) = side.parse::<usize>().ok().filter(|s| *s < n) else {
        return json_response(
            StatusCode::NOT_FOUND,
            &json!({"error": format!("query {id} has clips 0..{}", n - 1)}),
        );
    };
    let b2 = b.clone();
    match blocking(move || b2.clip_frames(pos, side)).await {
        Err(r) => r,
        Ok(Ok(bytes)) => {
            let q = &b.queries[pos];
            let k = if q.t.is_some() {
                1
            } else {
                q.segments[side].len
            };
            let px = b.decoder.size_px();
            (
                StatusCode::OK,
                [
                    (header::CONTENT_TYPE, "application/octet-stream".to_string()),
                    (header::HeaderName::from_static("x-frames"), k.to_string()),
                    (header::HeaderName::from_static("x-width"), px.to_string()),
                    (header::HeaderName::from_static("x-height"), px.to_string()),
                ],
                bytes.as_ref().clone(),
            )
                .into_response()
        }
        Ok(Err(e)) => {
            let (code, kind) = match e {
                DreamError::Missing(_) => (StatusCode::GONE, "d_file_missing"),
                _ => (StatusCode::UNPROCESSABLE_ENTITY, "d_file_bad"),
            };
            let why = e.to_string();
            let b3 = b.clone();
            let w2 = why.clone();
            let _ = blocking(move || b3.refuse(kind, None, Some(&id), &w2)).await;
            json_response(code, &json!({ "error": why }))
        }
    }
}

async fn answers(State(b): State<Arc<Broker>>, body: Bytes) -> Response {
    match blocking(move || b.answer(&body)).await {
        Ok((code, v)) => json_response(code, &v),
        Err(r) => r,
    }
}

async fn status(State(b): State<Arc<Broker>>) -> Response {
    match blocking(move || b.status()).await {
        Ok(Ok(v)) => json_response(StatusCode::OK, &v),
        Ok(Err(e)) => json_response(
            StatusCode::INTERNAL_SERVER_ERROR,
            &json!({"error": e.to_string()}),
        ),
        Err(r) => r,
    }
}

async fn ws(State(b): State<Arc<Broker>>, up: WebSocketUpgrade) -> Response {
    up.on_upgrade(move |socket| push_status(socket, b))
}

async fn push_status(mut socket: WebSocket, b: Arc<Broker>) {
    let mut commits = b.subscribe();
    loop {
        let b2 = b.clone();
        let Ok(Ok(v)) = tokio::task::spawn_blocking(move || b2.status()).await else {
            return;
        };
        if socket
            .send(Message::Text(v.to_string().into()))
            .await
            .is_err()
        {
            return;
        }
        tokio::select! {
            r = commits.recv() => {
                if matches!(r, Err(broadcast::error::RecvError::Closed)) {
                    return;
                }
            }
            _ = tokio::time::sleep(Duration::from_secs(2)) => {}
            m = socket.recv() => {
                if !matches!(m, Some(Ok(_))) {
                    return;
                }
            }
        }
    }
}

/// The router of the page and the API.
pub fn router(b: Arc<Broker>) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/api/labellers/{labeller}/next", get(next))
        .route("/api/queries/{id}/clips/{side}/frames", get(frames))
        .route("/api/answers", post(answers))
        .route("/api/status", get(status))
        .route("/api/ws", get(ws))
        .with_state(b)
}

/// Serves `router` on `addr` until `stop` is set; `bound` is told the address bound.
pub async fn serve(
    router: Router,
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    bound: impl FnOnce(SocketAddr),
) -> Result<(), BrokerError> {
    if !addr.ip().is_loopback() {
        tracing::warn!(
            "{addr} is not a loopback address: the page is reachable from other machines"
        );
    }
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|e| BrokerError::Config(format!("binding {addr}: {e}")))?;
    let local = listener
        .local_addr()
        .map_err(|e| BrokerError::Config(e.to_string()))?;
    bound(local);
    // TCP_NODELAY: a frame follows its status message at once; with Nagle's algorithm the
    // second write waited for the page's delayed ACK (about 40 ms on loopback).
    let listener = axum::serve::ListenerExt::tap_io(listener, |tcp| {
        if let Err(e) = tcp.set_nodelay(true) {
            tracing::debug!("TCP_NODELAY on a page connection: {e}");
        }
    });
    axum::serve(listener, router)
        .with_graceful_shutdown(async move {
            while !stop.load(Ordering::Relaxed) {
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        })
        .await
        .map_err(|e| BrokerError::Config(format!("serving: {e}")))
}
