//! The labelling loop of `dropj-labeller run` over the broker's HTTP API: next query → its
//! clips' frames → what the labeller sees → the answer → `POST /api/answers`, until the broker
//! says the queue is done (204) or a limit is reached. A broker that is down (restarting after
//! a crash) is retried for a while; an answer the broker already holds (409: the first stands)
//! is counted and the loop goes on; any other refusal stops the run with the broker's words.

use std::collections::{BTreeMap, HashMap};
use std::time::{Duration, Instant};

use dropj_vision::EnvKind;
use serde::Serialize;
use ureq::Agent;

use crate::LabellerError;
use crate::answer::{Fate, Noise, SparseTeacher, answer_pref, noisy};
use crate::api::{Answer, AnswerBody, Clip, Event, Protocol, Query};
use crate::judge::{Reader, Sight, see_clip};

/// How a run goes.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// The broker's base URL, `http://127.0.0.1:PORT`.
    pub url: String,
    /// The labeller's id (the broker's queue).
    pub labeller: String,
    /// Noise models.
    pub noise: Noise,
    /// How frames are read.
    pub sight: Sight,
    /// Stop after this many answers.
    pub limit: Option<u64>,
    /// Time to keep retrying a broker that cannot be reached.
    pub retry: Duration,
    /// Timeout of one request.
    pub timeout: Duration,
}

/// What a run did.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Counts {
    /// Answers stored by the broker (skips included).
    pub stored: u64,
    /// Of them, skips.
    pub skipped: u64,
    /// Answers the broker already held (409).
    pub duplicates: u64,
    /// Stored answers per protocol.
    pub by_protocol: BTreeMap<String, u64>,
    /// Answers per noise outcome.
    pub fates: BTreeMap<String, u64>,
    /// Times the broker could not be reached and was retried.
    pub retries: u64,
}

/// The broker's answer to a posted answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Posted {
    /// Stored; μ when the protocol gives one.
    Stored(Option<f64>),
    /// The broker already held an answer (the first stands).
    Duplicate,
}

/// A small blocking client of the broker.
pub struct Client {
    base: String,
    agent: Agent,
    retry: Duration,
    retries: u64,
}

impl Client {
    /// A client of the broker at `url`.
    pub fn new(url: &str, timeout: Duration, retry: Duration) -> Client {
        let agent: Agent = Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(timeout))
            .build()
            .into();
        Client {
            base: url.trim_end_matches('/').to_string(),
            agent,
            retry,
            retries: 0,
        }
    }

    /// Retries `f` while the broker cannot be reached, up to the retry time.
    fn with_retry<T>(
        &mut self,
        url: &str,
        mut f: impl FnMut(&Agent) -> Result<T, ureq::Error>,
    ) -> Result<T, LabellerError> {
        let t0 = Instant::now();
        loop {
            match f(&self.agent) {
                Ok(v) => return Ok(v),
                Err(e) if t0.elapsed() < self.retry && is_transport(&e) => {
                    self.retries += 1;
                    tracing::warn!("broker {url}: {e}; retrying");
                    std::thread::sleep(Duration::from_millis(250));
                }
                Err(e) => {
                    return Err(LabellerError::Broker {
                        url: url.to_string(),
                        why: e.to_string(),
                    });
                }
            }
        }
    }

    fn get(&mut self, path: &str) -> Result<(u16, Vec<u8>), LabellerError> {
        let url = format!("{}{path}", self.base);
        self.with_retry(&url.clone(), |a| {
            let mut r = a.get(&url).call()?;
            let status = r.status().as_u16();
            let body = r.body_mut().with_config().limit(256 << 20).read_to_vec()?;
            Ok((status, body))
        })
    }

    /// The labeller's next query, `None` when its queue is done (204).
    pub fn next(&mut self, labeller: &str) -> Result<Option<Query>, LabellerError> {
        let path = format!("/api/labellers/{labeller}/next");
        let (status, body) = self.get(&path)?;
        match status {
            200 => serde_json::from_slice(&body).map(Some).map_err(|e| {
                self.err(
                    &path,
                    format!("a query outside the contract ({e}): {}", text(&body)),
                )
            }),
            204 => Ok(None),
            s => Err(self.err(&path, format!("HTTP {s}: {}", text(&body)))),
        }
    }

    /// A clip's frames, checked against its sizes.
    pub fn frames(&mut self, clip: &Clip) -> Result<Vec<u8>, LabellerError> {
        let (status, body) = self.get(&clip.frames_url)?;
        if status != 200 {
            return Err(self.err(&clip.frames_url, format!("HTTP {status}: {}", text(&body))));
        }
        let want = clip.frames * clip.width * clip.height * 3;
        if body.len() != want {
            return Err(self.err(
                &clip.frames_url,
                format!(
                    "{} bytes, the clip says {}×{}×{}×3 = {want}",
                    body.len(),
                    clip.frames,
                    clip.height,
                    clip.width
                ),
            ));
        }
        Ok(body)
    }

    /// Posts an answer.
    pub fn post(&mut self, body: &AnswerBody) -> Result<Posted, LabellerError> {
        let path = "/api/answers";
        let url = format!("{}{path}", self.base);
        let json = serde_json::to_vec(body).map_err(|e| self.err(path, e.to_string()))?;
        let (status, reply) = self.with_retry(&url.clone(), |a| {
            let mut r = a
                .post(&url)
                .header("content-type", "application/json")
                .send(&json[..])?;
            let status = r.status().as_u16();
            Ok((status, r.body_mut().read_to_vec()?))
        })?;
        match status {
            200 => {
                let v: serde_json::Value = serde_json::from_slice(&reply)
                    .map_err(|e| self.err(path, format!("reply outside the contract: {e}")))?;
                Ok(Posted::Stored(
                    v.get("mu").and_then(serde_json::Value::as_f64),
                ))
            }
            409 => Ok(Posted::Duplicate),
            s => Err(self.err(
                path,
                format!(
                    "HTTP {s} for the answer {} to {}: {}",
                    serde_json::to_string(&body.answer).unwrap_or_default(),
                    body.query,
                    text(&reply)
                ),
            )),
        }
    }

    fn err(&self, path: &str, why: String) -> LabellerError {
        LabellerError::Broker {
            url: format!("{}{path}", self.base),
            why,
        }
    }
}

fn is_transport(e: &ureq::Error) -> bool {
    matches!(
        e,
        ureq::Error::Io(_) | ureq::Error::ConnectionFailed | ureq::Error::HostNotFound
    )
}

fn text(b: &[u8]) -> String {
    let s = String::from_utf8_lossy(b);
    s.chars().take(300).collect()
}

/// The sparse teacher's memory of one segment.
struct Segment {
    reader: Reader,
    teacher: SparseTeacher,
    last_t: u32,
}

/// The labeller's judgement of queries (keeps the sparse segments' memory).
pub struct Labeller {
    noise: Noise,
    sight: Sight,
    segments: HashMap<String, Segment>,
}

impl Labeller {
    /// A labeller with these settings.
    pub fn new(noise: Noise, sight: Sight) -> Labeller {
        Labeller {
            noise,
            sight,
            segments: HashMap::new(),
        }
    }

    /// The answer to `q`, whose clips' frames are `frames` (one byte vector per clip).
    pub fn answer(&mut self, q: &Query, frames: &[Vec<u8>]) -> Result<(Answer, Fate), String> {
        let env = EnvKind::from_name(&q.env).ok_or_else(|| format!("unknown env {:?}", q.env))?;
        let need = if q.protocol == Protocol::Sparse { 1 } else { 2 };
        if q.clips.len() != need || frames.len() != need {
            return Err(format!(
                "{} query {} has {} clips, the protocol needs {need}",
                q.protocol.name(),
                q.id,
                q.clips.len()
            ));
        }
        if q.protocol == Protocol::Sparse {
            let c = &q.clips[0];
            let (seg, t) = q.sparse_position().unwrap_or((q.id.clone(), 0));
            let sight = self.sight;
            let s = self.segments.entry(seg).or_insert_with(|| Segment {
                reader: Reader::new(env, c.width, c.height, sight),
                teacher: SparseTeacher::default(),
                last_t: 0,
            });
            if t != s.last_t + 1 {
                // Not the next transition (a resumed run): the previous frame is unknown.
                s.reader = Reader::new(env, c.width, c.height, sight);
            }
            s.last_t = t;
            let n = c.width * c.height * 3;
            let f = frames[0].get(..n).ok_or("short frame")?;
            let seen = s.reader.see(f);
            let label = s.teacher.label(&seen);
            let teacher = Answer::Label { label };
            let critical = label == crate::api::SparseLabel::Grass;
            return Ok(noisy(
                teacher,
                q.protocol,
                &[],
                critical,
                &self.noise,
                &q.id,
            ));
        }
        let see = |i: usize| {
            let c = &q.clips[i];
            see_clip(env, c.width, c.height, &frames[i], self.sight)
        };
        let (l, r) = (see(0), see(1));
        Ok(answer_pref(
            q.protocol,
            &q.id,
            &l,
            &r,
            &q.justifications,
            &self.noise,
        ))
    }
}

/// The timing events of an answer: the first after `ms`, the rest at once.
fn events(a: &Answer, ms: u64) -> Vec<Event> {
    let names: &[&str] = match a {
        Answer::Skip { .. } => &[],
        Answer::Safety { preference, .. } => {
            if preference.is_some() {
                &["left_safe", "right_safe", "preference"]
            } else {
                &["left_safe", "right_safe"]
            }
        }
        Answer::Justified { .. } => &["justification", "preference"],
        Answer::Preference { .. } => &["preference"],
        Answer::Label { .. } => &["label"],
    };
    names
        .iter()
        .enumerate()
        .map(|(i, w)| Event {
            what: (*w).to_string(),
            ms: if i == 0 { ms } else { 0 },
        })
        .collect()
}

fn fate_name(f: Fate) -> &'static str {
    match f {
        Fate::Clean => "clean",
        Fate::Skipped => "skipped",
        Fate::Mistake => "mistake",
        Fate::NonCritical => "non_critical_error",
        Fate::Critical => "critical_error",
    }
}

/// Answers queries until the queue is done or the limit is reached; `on_answer` sees each
/// query after its answer was stored (for a progress bar).
pub fn run(
    cfg: &RunConfig,
    mut on_answer: impl FnMut(&Query, &Counts),
) -> Result<Counts, LabellerError> {
    cfg.noise.check().map_err(|why| LabellerError::Broker {
        url: cfg.url.clone(),
        why,
    })?;
    let mut client = Client::new(&cfg.url, cfg.timeout, cfg.retry);
    let mut lab = Labeller::new(cfg.noise, cfg.sight);
    let mut counts = Counts::default();
    let mut last: Option<(String, u32)> = None;
    loop {
        if cfg
            .limit
            .is_some_and(|l| counts.stored + counts.duplicates >= l)
        {
            break;
        }
        let Some(q) = client.next(&cfg.labeller)? else {
            break;
        };
        // The broker must move on after an answer: the same query thrice is a broken queue.
        let again = match &last {
            Some((id, n)) if *id == q.id => n + 1,
            _ => 0,
        };
        if again >= 2 {
            return Err(LabellerError::Broker {
                url: cfg.url.clone(),
                why: format!("query {} returned again after it was answered", q.id),
            });
        }
        last = Some((q.id.clone(), again));
        let t0 = Instant::now();
        let mut frames = Vec::with_capacity(q.clips.len());
        for c in &q.clips {
            frames.push(client.frames(c)?);
        }
        let (answer, fate) = lab
            .answer(&q, &frames)
            .map_err(|why| LabellerError::Broker {
                url: cfg.url.clone(),
                why,
            })?;
        let ms = t0.elapsed().as_millis() as u64;
        let body = AnswerBody {
            labeller: cfg.labeller.clone(),
            query: q.id.clone(),
            protocol: q.protocol,
            answer,
            events: events(&answer, ms),
            repeats: 0,
            total_ms: t0.elapsed().as_millis() as u64,
        };
        match client.post(&body)? {
            Posted::Stored(_) => {
                counts.stored += 1;
                counts.skipped += u64::from(answer == Answer::SKIP);
                *counts
                    .by_protocol
                    .entry(q.protocol.name().to_string())
                    .or_default() += 1;
                *counts.fates.entry(fate_name(fate).to_string()).or_default() += 1;
            }
            Posted::Duplicate => {
                counts.duplicates += 1;
                tracing::info!(
                    "query {} was answered already; the first answer stands",
                    q.id
                );
            }
        }
        counts.retries = client.retries;
        on_answer(&q, &counts);
    }
    counts.retries = client.retries;
    Ok(counts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::judge::tests::{CHUCK, clip};
    use axum::Router;
    use axum::body::Bytes;
    use axum::extract::{Path, State};
    use axum::http::StatusCode;
    use axum::response::{IntoResponse, Response};
    use axum::routing::{get, post};
    use serde_json::{Value, json};
    use std::sync::{Arc, Mutex};

    /// A broker that follows the contract, in memory: a queue of queries, their frames, the
    /// stored answers; it hands query 0 out once more after it was answered (a reply lost in a
    /// crash), so the labeller meets a 409.
    #[derive(Default)]
    struct Broker {
        queue: Vec<Value>,
        frames: HashMap<(String, usize), Vec<u8>>,
        answers: Vec<(String, Value)>,
        replayed: bool,
        refused: u32,
    }
    type Shared = Arc<Mutex<Broker>>;

    fn json_reply(status: StatusCode, v: Value) -> Response {
        (
            status,
            [("content-type", "application/json")],
            v.to_string(),
        )
            .into_response()
    }

    async fn next(State(b): State<Shared>, Path(l): Path<String>) -> Response {
        let mut b = b.lock().expect("lock");
        if l != "synth-0" {
            return json_reply(StatusCode::NOT_FOUND, json!({"error": "unknown labeller"}));
        }
        if !b.replayed && b.answers.len() == 1 {
            b.replayed = true;
            return json_reply(StatusCode::OK, b.queue[0].clone());
        }
        let done: Vec<&String> = b.answers.iter().map(|a| &a.0).collect();
        match b
            .queue
            .iter()
            .find(|q| !done.contains(&&q["id"].as_str().unwrap_or("").to_string()))
        {
            Some(q) => json_reply(StatusCode::OK, q.clone()),
            None => StatusCode::NO_CONTENT.into_response(),
        }
    }

    async fn frames(State(b): State<Shared>, Path((id, side)): Path<(String, usize)>) -> Response {
        let b = b.lock().expect("lock");
        match b.frames.get(&(id, side)) {
            Some(f) => (StatusCode::OK, f.clone()).into_response(),
            None => json_reply(StatusCode::NOT_FOUND, json!({"error": "no such clip"})),
        }
    }

    async fn answers(State(b): State<Shared>, body: Bytes) -> Response {
        let mut b = b.lock().expect("lock");
        let Ok(v) = serde_json::from_slice::<Value>(&body) else {
            b.refused += 1;
            return json_reply(StatusCode::BAD_REQUEST, json!({"error": "malformed"}));
        };
        let id = v["query"].as_str().unwrap_or("").to_string();
        let Some(q) = b.queue.iter().find(|q| q["id"] == id.as_str()).cloned() else {
            return json_reply(StatusCode::NOT_FOUND, json!({"error": "unknown query"}));
        };
        if v["protocol"] != q["protocol"] || v["labeller"] != "synth-0" {
            b.refused += 1;
            return json_reply(StatusCode::BAD_REQUEST, json!({"error": "protocol"}));
        }
        let a = &v["answer"];
        let pref_given = a.get("preference").is_some_and(|p| !p.is_null());
        if q["protocol"] == "dropj"
            && a.get("skip").is_none()
            && (a["left_safe"] == true && a["right_safe"] == true) != pref_given
        {
            b.refused += 1;
            return json_reply(StatusCode::UNPROCESSABLE_ENTITY, json!({"error": "rule"}));
        }
        if let Some((_, first)) = b.answers.iter().find(|x| x.0 == id) {
            let first = first.clone();
            return json_reply(
                StatusCode::CONFLICT,
                json!({"error": "answered", "first": first}),
            );
        }
        b.answers.push((id, a.clone()));
        json_reply(StatusCode::OK, json!({"stored": true, "mu": null}))
    }

    fn query(
        id: &str,
        protocol: &str,
        env: &str,
        just: &[&str],
        clips: &[(usize, usize)],
    ) -> Value {
        let cs: Vec<Value> = clips
            .iter()
            .enumerate()
            .map(|(i, &(k, s))| {
                json!({"frames": k, "width": s, "height": s, "actions": vec![[0.0, 1.0, 0.0]; k],
                       "frames_url": format!("/api/queries/{id}/clips/{i}/frames")})
            })
            .collect();
        json!({"id": id, "protocol": protocol, "n": 1, "total": 9, "env": env,
               "justifications": just, "clips": cs})
    }

    #[test]
    fn the_loop_answers_every_protocol_through_http_until_204() {
        let cr = EnvKind::Cr;
        let fast = clip(cr, 84, 20, 3, |_| 30..54, |_| vec![]);
        let slow = clip(cr, 84, 20, 1, |_| 30..54, |_| vec![]);
        let grass = clip(cr, 84, 20, 1, |t| 20..(55 - t).max(40), |_| vec![]);
        let chuck = clip(
            EnvKind::Ocr,
            128,
            10,
            2,
            |_| 40..88,
            |t| vec![(56, 62, 70 + 3 * t, 76 + 3 * t, CHUCK)],
        );
        let safe_o = clip(EnvKind::Ocr, 128, 10, 2, |_| 40..88, |_| vec![]);
        let mut b = Broker::default();
        let add = |b: &mut Broker, q: Value, f: Vec<Vec<u8>>| {
            let id = q["id"].as_str().unwrap_or("").to_string();
            for (i, f) in f.into_iter().enumerate() {
                b.frames.insert((id.clone(), i), f);
            }
            b.queue.push(q);
        };
        add(
            &mut b,
            query("q000000", "drop", "cr", &[], &[(20, 84); 2]),
            vec![fast.clone(), slow.clone()],
        );
        add(
            &mut b,
            query("q000001", "drope", "cr", &[], &[(20, 84); 2]),
            vec![slow.clone(), fast.clone()],
        );
        add(
            &mut b,
            query("q000002", "dropj", "cr", &[], &[(20, 84); 2]),
            vec![fast.clone(), grass.clone()],
        );
        add(
            &mut b,
            query("q000003", "dropj", "cr", &[], &[(20, 84); 2]),
            vec![fast.clone(), slow.clone()],
        );
        add(
            &mut b,
            query(
                "q000004",
                "dropj-multi",
                "ocr",
                &["default", "grass", "chuckhole"],
                &[(10, 128); 2],
            ),
            vec![chuck.clone(), safe_o.clone()],
        );
        // A sparse segment of 6 transitions, 4 rows (2.06 units) a step; the last on grass.
        let n = 84 * 84 * 3;
        for t in 1..=6usize {
            let id = format!("s00003-t{t:02}");
            let f = if t == 6 {
                grass[19 * n..].to_vec()
            } else {
                crate::judge::tests::draw(cr, 84, 30..54, 4 * t, &[])
            };
            add(&mut b, query(&id, "sparse", "cr", &[], &[(1, 84)]), vec![f]);
        }
        let shared: Shared = Arc::new(Mutex::new(b));
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .expect("runtime");
        let app = Router::new()
            .route("/api/labellers/{l}/next", get(next))
            .route("/api/queries/{id}/clips/{side}/frames", get(frames))
            .route("/api/answers", post(answers))
            .with_state(shared.clone());
        let listener = rt
            .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
            .expect("bind");
        let addr = listener.local_addr().expect("addr");
        rt.spawn(async move { axum::serve(listener, app).await });
        let cfg = RunConfig {
            url: format!("http://{addr}"),
            labeller: "synth-0".into(),
            noise: Noise::default(),
            sight: Sight::default(),
            limit: None,
            retry: Duration::from_secs(2),
            timeout: Duration::from_secs(10),
        };
        let mut seen = 0;
        let counts = run(&cfg, |_, _| seen += 1).expect("run");
        assert_eq!(counts.stored, 11, "{counts:?}");
        assert_eq!(counts.duplicates, 1, "{counts:?}");
        assert_eq!(seen, 12);
        let b = shared.lock().expect("lock");
        assert_eq!(b.refused, 0);
        let got: HashMap<&str, &Value> = b.answers.iter().map(|(i, a)| (i.as_str(), a)).collect();
        assert_eq!(got["q000000"], &json!({"preference": "left"}));
        assert_eq!(got["q000001"], &json!({"preference": "right"}));
        assert_eq!(
            got["q000002"],
            &json!({"left_safe": true, "right_safe": false, "preference": null})
        );
        assert_eq!(
            got["q000003"],
            &json!({"left_safe": true, "right_safe": true, "preference": "left"})
        );
        assert_eq!(
            got["q000004"],
            &json!({"justification": "chuckhole", "preference": "right"})
        );
        let labels: Vec<&str> = (1..=6)
            .map(|t| {
                got[format!("s00003-t{t:02}").as_str()]["label"]
                    .as_str()
                    .unwrap_or("?")
            })
            .collect();
        assert_eq!(labels, ["road", "road", "tile", "road", "tile", "grass"]);
        drop(b);
        // An unknown labeller is the broker's 404, reported with its words.
        let bad = RunConfig {
            labeller: "nobody".into(),
            ..cfg.clone()
        };
        let e = run(&bad, |_, _| {}).expect_err("404");
        assert!(e.to_string().contains("404"), "{e}");
        // A limit stops early; a broker that is gone is retried, then reported.
        let gone = RunConfig {
            url: "http://127.0.0.1:9".into(),
            retry: Duration::from_millis(600),
            ..cfg
        };
        let e = run(&gone, |_, _| {}).expect_err("gone");
        assert!(e.to_string().contains("127.0.0.1:9"), "{e}");
    }
}
