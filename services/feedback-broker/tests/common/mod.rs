//! Shared by the broker's tests: a tiny world model (the quick preset, untrained: the broker
//! only decodes, so any weights do), a tiny dataset D in dream play's layout (`dream-<n>.mcap`
//! with `state`, `telemetry`, `action_scaled` and `episode` topics and the `dropj` metadata
//! record naming the model hash), a broker served in-process on a free loopback port, and
//! HTTP helpers.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use burn::prelude::Device;
use dropj_dataset::{BagWriter, WriteOptions};
use dropj_feedback_broker::dream::{EpisodeCache, index};
use dropj_feedback_broker::protocol::{JustMode, Protocol, Weights};
use dropj_feedback_broker::queries::{Sizes, Uniform};
use dropj_feedback_broker::store::Store;
use dropj_feedback_broker::web::{self, Broker, Decoder, Settings};
use dropj_model_wm::checkpoint::{Manifest, save};
use dropj_model_wm::{ArchConfig, TrainConfig, WorldModel};
use dropj_protocol::msg::{CarAction, CarTelemetry, EpisodeEvent, Header, Time, WmDreamState};
use serde_json::Value;

/// Steps per episode of the tiny D.
pub const STEPS: usize = 60;

/// A fresh temp directory for one test.
pub fn tmp(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("dropj-feedback-{name}-"))
        .tempdir()
        .expect("temp dir")
}

/// Saves an untrained quick-preset world model in `dir`; returns its hash.
pub fn checkpoint(dir: &Path) -> String {
    checkpoint_of(dir, ArchConfig::quick())
}

/// Saves an untrained world model of `arch` in `dir`; returns its hash.
pub fn checkpoint_of(dir: &Path, arch: ArchConfig) -> String {
    let model = WorldModel::new(&arch, &Device::flex()).expect("model");
    save(dir, &model, &Manifest::new(arch, TrainConfig::default())).expect("save checkpoint")
}

/// The raw action of step `k` (taken in s_k) of episode `e`: steer in {-1, 0, 1}, gas {0, 1},
/// brake {0, 0.8}, as dream play records them.
pub fn action(e: usize, k: usize) -> [f32; 3] {
    let steer = [-1.0, 0.0, 1.0][(k + e) % 3];
    let gas = if (k / 2 + e).is_multiple_of(2) {
        1.0
    } else {
        0.0
    };
    let brake = if (k + 2 * e).is_multiple_of(5) {
        0.8
    } else {
        0.0
    };
    [steer, gas, brake]
}

/// The state value of dimension `i` of step `k` of episode `e` (so rows can be checked).
pub fn value(e: usize, k: usize, i: usize) -> f32 {
    (e * 1000 + k) as f32 + i as f32 * 1e-3
}

/// Writes `n` episodes of [`STEPS`] steps into `dir` as dream play does.
pub fn write_d(dir: &Path, n: usize, model_hash: &str) {
    write_d_steps(dir, n, STEPS, &ArchConfig::quick(), model_hash);
}

/// Writes `n` episodes of `steps` steps of a model of `arch` into `dir` as dream play does.
pub fn write_d_steps(dir: &Path, n: usize, steps: usize, arch: &ArchConfig, model_hash: &str) {
    std::fs::create_dir_all(dir).expect("D dir");
    let (zd, m) = (arch.vae.z_dim, arch.mdn.hidden);
    let base = dropj_protocol::keys::recording_base("test", "dream-play", "dream0");
    for e in 0..n {
        let mut md = BTreeMap::new();
        md.insert("kind".to_string(), "dream".to_string());
        md.insert("episode".to_string(), e.to_string());
        md.insert("env".to_string(), "cr".to_string());
        md.insert("model_hash".to_string(), model_hash.to_string());
        let path = dir.join(format!("dream-{e:05}.mcap"));
        let mut w = BagWriter::create(
            &path,
            WriteOptions {
                metadata: md,
                ..WriteOptions::default()
            },
        )
        .expect("create D file");
        let mut t = 1u64;
        let header = |k: usize| Header {
            stamp: Time::from_nanos(k as u64 * 30_000_000),
            frame_id: "env0".into(),
        };
        let start = EpisodeEvent {
            header: header(0),
            kind: 0,
            env_id: "Dream-cr-test".into(),
            ..EpisodeEvent::default()
        };
        w.write(&format!("{base}/episode"), t, &start)
            .expect("write");
        for k in 0..=steps {
            t += 1;
            let v = |off: usize, len: usize| (0..len).map(|i| value(e, k, off + i)).collect();
            let st = WmDreamState {
                model_hash: model_hash.into(),
                session: format!("episode-{e:05}"),
                step: k as u32,
                z: v(0, zd),
                c: v(zd, m),
                h: v(zd + m, m),
                size_px: 84,
                frame: Vec::new(),
            };
            w.write(&format!("{base}/state"), t, &st).expect("write");
            let a = if k == 0 { [0.0; 3] } else { action(e, k - 1) };
            let a = CarAction {
                steer: a[0],
                gas: a[1],
                brake: a[2],
            };
            let tm = CarTelemetry {
                header: header(k),
                step: k as u32,
                action: a,
                ..CarTelemetry::default()
            };
            w.write(&format!("{base}/telemetry"), t, &tm)
                .expect("write");
            if k > 0 {
                let s = CarAction {
                    steer: a.steer,
                    gas: 2.0 * a.gas - 1.0,
                    brake: 2.0 * a.brake - 1.0,
                };
                w.write(&format!("{base}/action_scaled"), t, &s)
                    .expect("write");
            }
        }
        let end = EpisodeEvent {
            header: header(steps),
            kind: 1,
            env_id: "Dream-cr-test".into(),
            steps: steps as u32,
            end_reason: "time_limit".into(),
            ..EpisodeEvent::default()
        };
        w.write(&format!("{base}/episode"), t + 1, &end)
            .expect("write");
        w.finish().expect("finish D file");
    }
}

/// A checkpoint and a D of `episodes` episodes in `root`.
pub struct Fixture {
    /// Checkpoint directory.
    pub ckpt: PathBuf,
    /// D directory.
    pub dream: PathBuf,
    /// Model hash.
    pub hash: String,
}

/// Makes the checkpoint and D in `root`.
pub fn fixture(root: &Path, episodes: usize) -> Fixture {
    let ckpt = root.join("wm");
    let hash = checkpoint(&ckpt);
    let dream = root.join("d");
    write_d(&dream, episodes, &hash);
    Fixture { ckpt, dream, hash }
}

/// Small sizes for the tiny D.
pub fn sizes() -> Sizes {
    Sizes {
        pairs: 8,
        k: 5,
        sparse_segments: 2,
        sparse_len: 6,
        episode_steps: STEPS,
    }
}

/// A broker serving in-process on a free loopback port.
pub struct Running {
    /// `http://127.0.0.1:<port>`.
    pub url: String,
    /// The shared state.
    pub broker: Arc<Broker>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Running {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Opens (or resumes) the store `store` over `f` and serves it.
pub fn start(
    f: &Fixture,
    store: &Path,
    protocol: Protocol,
    mode: JustMode,
    labellers: &[&str],
) -> Running {
    start_sized(f, store, protocol, mode, labellers, sizes())
}

/// [`start`] with other sizes.
pub fn start_sized(
    f: &Fixture,
    store: &Path,
    protocol: Protocol,
    mode: JustMode,
    labellers: &[&str],
    sizes: Sizes,
) -> Running {
    let d = index(&f.dream).expect("index D");
    let decoder = Decoder::spawn(&f.ckpt).expect("decoder");
    let s = Settings {
        protocol,
        env: if protocol == Protocol::DropjMulti {
            "ocr".into()
        } else {
            "cr".into()
        },
        mode,
        weights: Weights::default(),
        sizes,
        seed: 1,
        labellers: labellers.iter().map(|l| l.to_string()).collect(),
        clip_cache: 8,
    };
    let mut st = Store::open(store).expect("store");
    let cache = EpisodeCache::new(&f.dream, 4);
    let (set, queries) = web::prepare_queries(&mut st, &d, &cache, &s, &Uniform).expect("queries");
    let broker = Arc::new(Broker::new(st, set, queries, cache, decoder, &s).expect("broker"));
    let stop = Arc::new(AtomicBool::new(false));
    let (tx, rx) = std::sync::mpsc::channel();
    let (b2, stop2) = (broker.clone(), stop.clone());
    let thread = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .expect("runtime");
        rt.block_on(async move {
            let addr = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
            let r = web::serve(web::router(b2), addr, stop2, move |a| {
                let _ = tx.send(a);
            })
            .await;
            if let Err(e) = r {
                eprintln!("serve: {e}");
            }
        });
    });
    let addr = rx
        .recv_timeout(std::time::Duration::from_secs(10))
        .expect("server bound");
    Running {
        url: format!("http://{addr}"),
        broker,
        stop,
        thread: Some(thread),
    }
}

/// GET `url`: (status, body bytes).
pub fn get(url: &str) -> (u16, Vec<u8>) {
    match ureq::get(url).call() {
        Ok(r) => {
            let code = r.status();
            let mut v = Vec::new();
            std::io::Read::read_to_end(&mut r.into_reader(), &mut v).expect("body");
            (code, v)
        }
        Err(ureq::Error::Status(code, r)) => {
            let mut v = Vec::new();
            std::io::Read::read_to_end(&mut r.into_reader(), &mut v).expect("body");
            (code, v)
        }
        Err(e) => panic!("GET {url}: {e}"),
    }
}

/// GET `url` as JSON (`Null` for an empty body).
pub fn get_json(url: &str) -> (u16, Value) {
    let (c, b) = get(url);
    (c, serde_json::from_slice(&b).unwrap_or(Value::Null))
}

/// POST raw `body` to `url`: (status, JSON reply).
pub fn post_raw(url: &str, body: &str) -> (u16, Value) {
    let r = ureq::post(url)
        .set("content-type", "application/json")
        .send_string(body);
    let (code, text) = match r {
        Ok(r) => (r.status(), r.into_string().unwrap_or_default()),
        Err(ureq::Error::Status(code, r)) => (code, r.into_string().unwrap_or_default()),
        Err(e) => panic!("POST {url}: {e}"),
    };
    (code, serde_json::from_str(&text).unwrap_or(Value::Null))
}

/// POST `body` as JSON.
pub fn post(url: &str, body: &Value) -> (u16, Value) {
    post_raw(url, &body.to_string())
}

/// `dropj-feedback serve` as a process over `f`'s D and model with the store `store` and
/// `args`; returns it (killed and reaped when dropped) and the page's base URL it printed.
pub fn spawn_serve(f: &Fixture, store: &Path, args: &[&str]) -> (dropj_tests::Kill, String) {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    let mut child = dropj_tests::Kill(
        Command::new(env!("CARGO_BIN_EXE_dropj-feedback"))
            .arg("serve")
            .arg("--dream")
            .arg(&f.dream)
            .arg("--checkpoint")
            .arg(&f.ckpt)
            .arg("--store")
            .arg(store)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start dropj-feedback serve"),
    );
    let mut lines = BufReader::new(child.0.stdout.take().expect("stdout")).lines();
    let url = loop {
        let line = lines
            .next()
            .expect("the broker printed its address")
            .expect("stdout line");
        if let Some(u) = line.split_whitespace().find(|w| w.starts_with("http://")) {
            break u.split("/?").next().unwrap_or(u).to_string();
        }
    };
    (child, url)
}
