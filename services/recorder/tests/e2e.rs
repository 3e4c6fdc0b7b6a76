//! Cross-process tests of the real `dropj-recorder` binary on loopback (explicit endpoints,
//! one port per test): SIGKILL mid-recording then `bag recover`; play a bag while recording it
//! again; `dropj ps`'s counters of a recorder; `--check-args`; a recording read by Python
//! `rosbags` and `mcap` (without python3 or those packages the test skips with the reason on a
//! laptop, and fails under `CI=true`: CI installs them). Every process started is ended.

use dropj_bus::{Bus, BusArgs};
use dropj_dataset::{BagReader, BagWriter, Compression, DatasetError, ReadFilter, WriteOptions};
use dropj_protocol::msg::{
    CarAction, CarTelemetry, EpisodeEvent, Header, Image, RecorderCommand, RecorderCommandKind,
    RecorderState, Time,
};
use dropj_protocol::topics::Reliability;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_dropj-recorder");

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    l.local_addr().expect("addr").port()
}

/// A child process that is killed when the test ends, however it ends.
struct Proc {
    child: Option<Child>,
    log: PathBuf,
}

impl Proc {
    fn spawn(args: &[&str], log: PathBuf) -> Proc {
        let err = std::fs::File::create(&log).expect("log file");
        let out = err.try_clone().expect("clone log");
        let child = Command::new(BIN)
            .args(args)
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err))
            .spawn()
            .expect("spawn dropj-recorder");
        Proc {
            child: Some(child),
            log,
        }
    }

    fn pid(&self) -> u32 {
        self.child.as_ref().map(|c| c.id()).expect("running")
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// SIGKILL.
    fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// SIGINT, then wait up to 20 s for a clean exit.
    fn interrupt(&mut self) -> std::process::ExitStatus {
        let status = Command::new("kill")
            .args(["-INT", &self.pid().to_string()])
            .status()
            .expect("kill -INT");
        assert!(status.success());
        self.wait(Duration::from_secs(20))
    }

    fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let until = Instant::now() + timeout;
        loop {
            let c = self.child.as_mut().expect("running");
            if let Some(st) = c.try_wait().expect("try_wait") {
                self.child = None;
                return st;
            }
            if Instant::now() > until {
                self.kill();
                panic!("process did not exit in {timeout:?}; log:\n{}", self.log());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

fn recorder(group: &str, port: u16, dir: &Path, name: &str, extra: &[&str]) -> Proc {
    std::fs::create_dir_all(dir).expect("out dir");
    let listen = format!("tcp/127.0.0.1:{port}");
    let out = dir.display().to_string();
    let include = format!("dropj/{group}/**");
    let mut args = vec![
        "bag",
        "record",
        "--group",
        group,
        "--instance",
        "rec",
        "--listen",
        &listen,
        "--connect",
        "",
        "--out",
        &out,
        "--name",
        name,
        "-i",
        &include,
    ];
    args.extend_from_slice(extra);
    Proc::spawn(&args, dir.join(format!("{name}.log")))
}

async fn bus(group: &str, port: u16) -> Bus {
    let args = BusArgs::loopback(group, "tester", &format!("tcp/127.0.0.1:{port}"));
    Bus::open("tester", &args).await.expect("open bus")
}

async fn command(
    bus: &Bus,
    group: &str,
    kind: RecorderCommandKind,
) -> Result<RecorderState, dropj_bus::BusError> {
    let key = format!("dropj/{group}/recorder/rec/control");
    bus.query::<RecorderCommand, RecorderState>(
        &key,
        &RecorderCommand::new(kind),
        Duration::from_secs(2),
    )
    .await
}

/// Waits until the recorder answers (its subscriptions are declared before its queryable).
async fn wait_ready(bus: &Bus, group: &str, p: &Proc) {
    let until = Instant::now() + Duration::from_secs(30);
    while command(bus, group, RecorderCommandKind::Status)
        .await
        .is_err()
    {
        assert!(
            Instant::now() < until,
            "recorder not reachable; log:\n{}",
            p.log()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

async fn wait_messages(bus: &Bus, group: &str, n: u64, p: &Proc) -> RecorderState {
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        if let Ok(st) = command(bus, group, RecorderCommandKind::Status).await
            && st.total_messages >= n
        {
            return st;
        }
        assert!(
            Instant::now() < until,
            "recorder did not get {n} messages; log:\n{}",
            p.log()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn steers(path: &Path) -> Vec<f32> {
    let mut bag = BagReader::open(path).expect("open");
    bag.messages(&ReadFilter::default())
        .expect("messages")
        .map(|m| {
            dropj_protocol::decode::<CarAction>(&m.expect("message").data)
                .expect("decode")
                .steer
        })
        .collect()
}

/// Waits until a recovery of the (still open) recording `file` finds at least `n` messages.
fn wait_on_disk(file: &Path, n: u64, p: &Proc) {
    let scratch = tempfile::tempdir().expect("tempdir");
    let (copy, out) = (scratch.path().join("c.mcap"), scratch.path().join("r.mcap"));
    let until = Instant::now() + Duration::from_secs(10);
    loop {
        let found = std::fs::copy(file, &copy)
            .ok()
            .and_then(|_| dropj_dataset::recover(&copy, &out, Compression::None).ok())
            .map_or(0, |r| r.message_count);
        if found >= n {
            return;
        }
        assert!(
            Instant::now() < until,
            "only {found} of {n} messages on disk after 10 s; log:\n{}",
            p.log()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recorder_keeps_messages_after_sigkill_and_recover_rewrites_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let mut rec = recorder(
        "kill",
        port,
        dir.path(),
        "k",
        &["--flush-interval-ms", "200"],
    );
    let bus = bus("kill", port).await;
    wait_ready(&bus, "kill", &rec).await;
    let p = bus
        .publisher_at::<CarAction>("dropj/kill/simulator/sim0/action", Reliability::MustNotLose)
        .await
        .expect("publisher");
    for i in 0..200 {
        p.put(&CarAction {
            steer: i as f32,
            gas: 0.5,
            brake: 0.0,
        })
        .await
        .expect("put");
    }
    wait_messages(&bus, "kill", 200, &rec).await;
    let file = dir.path().join("k_0000.mcap");
    // Within a flush interval the first 200 are on disk: what a recovery of the open file finds.
    wait_on_disk(&file, 200, &rec);
    for i in 200..260 {
        p.put(&CarAction {
            steer: i as f32,
            gas: 0.5,
            brake: 0.0,
        })
        .await
        .expect("put");
    }
    rec.kill();
    assert!(matches!(
        BagReader::open(&file),
        Err(DatasetError::NoSummary { .. })
    ));
    let out = dir.path().join("k_0000.recovered.mcap");
    let st = Command::new(BIN)
        .args(["bag", "recover", &file.display().to_string()])
        .output()
        .expect("run bag recover");
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let got = steers(&out);
    assert!(got.len() >= 200, "only {} messages recovered", got.len());
    let want: Vec<f32> = (0..got.len()).map(|i| i as f32).collect();
    assert_eq!(
        got, want,
        "recovered messages are not the published ones in order"
    );
    let info = Command::new(BIN)
        .args(["bag", "info", &out.display().to_string()])
        .output()
        .expect("info");
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(
        text.contains("dropj_msgs/msg/CarAction") && text.contains("Drops: 0"),
        "{text}"
    );
    bus.close().await.expect("close");
}

fn source_bag(path: &Path) -> usize {
    let mut w = BagWriter::create(path, WriteOptions::default()).expect("create");
    let base = "/dropj/play/simulator/sim0";
    let mut n = 0;
    for k in 0..80u32 {
        let t = 1_000_000_000 + u64::from(k) * 2_000_000;
        let stamp = Time::from_nanos(u64::from(k) * 20_000_000);
        let img = Image::rgb8(
            Header {
                stamp,
                frame_id: "env0".into(),
            },
            4,
            4,
            (0..48).map(|i| (i + k as usize) as u8).collect(),
        )
        .expect("image");
        w.write(&format!("{base}/obs"), t, &img).expect("write");
        let tm = CarTelemetry {
            header: Header {
                stamp,
                frame_id: "env0".into(),
            },
            step: k,
            ..CarTelemetry::default()
        };
        w.write(&format!("{base}/telemetry"), t + 1, &tm)
            .expect("write");
        n += 2;
    }
    w.finish().expect("finish");
    n
}

/// (topic → data in order) of a recording.
fn contents(path: &Path) -> BTreeMap<String, Vec<Vec<u8>>> {
    let mut bag = BagReader::open(path).expect("open");
    let mut out: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    for m in bag
        .messages(&ReadFilter {
            file_order: true,
            ..ReadFilter::default()
        })
        .expect("messages")
    {
        let m = m.expect("message");
        out.entry(m.channel.topic.clone()).or_default().push(m.data);
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn playing_a_bag_while_recording_it_again_gives_the_same_messages() {
    let dir = tempfile::tempdir().expect("tempdir");
    let src = dir.path().join("src.mcap");
    let n = source_bag(&src);
    let port = free_port();
    let out_dir = dir.path().join("again");
    let mut rec = recorder("play", port, &out_dir, "again", &[]);
    let bus = bus("play", port).await;
    wait_ready(&bus, "play", &rec).await;
    let connect = format!("tcp/127.0.0.1:{port}");
    let play = Command::new(BIN)
        .args([
            "bag",
            "play",
            &src.display().to_string(),
            "--group",
            "play",
            "--connect",
            &connect,
            "--wait-subscribers-secs",
            "10",
        ])
        .output()
        .expect("run bag play");
    assert!(
        play.status.success(),
        "{}",
        String::from_utf8_lossy(&play.stderr)
    );
    assert!(String::from_utf8_lossy(&play.stdout).contains(&format!("published {n} messages")));
    wait_messages(&bus, "play", n as u64, &rec).await;
    // Split and stop on command over the bus.
    let st = command(&bus, "play", RecorderCommandKind::Split)
        .await
        .expect("split");
    assert!(
        st.recording && st.files_finished == 1 && st.file.ends_with("again_0001.mcap"),
        "{st:?}"
    );
    let st = command(&bus, "play", RecorderCommandKind::Stop)
        .await
        .expect("stop");
    assert!(!st.recording && st.files_finished == 2, "{st:?}");
    assert!(rec.interrupt().success(), "{}", rec.log());
    let again = out_dir.join("again_0000.mcap");
    assert_eq!(contents(&src), contents(&again));
    assert_eq!(
        BagReader::open(&out_dir.join("again_0001.mcap"))
            .expect("split file")
            .info()
            .expect("info")
            .message_count,
        0
    );
    let info = BagReader::open(&again).expect("open").info().expect("info");
    assert_eq!(info.total_drops(), Some(0));
    assert!(
        rec.log().contains(&format!("recorded {n} messages")),
        "{}",
        rec.log()
    );
    bus.close().await.expect("close");
}

fn python_ready() -> Result<(), String> {
    let out = Command::new("python3")
        .args(["-c", "import rosbags.highlevel, mcap.reader"])
        .output()
        .map_err(|e| format!("no python3: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).into_owned())
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recording_opens_with_python_rosbags_and_mcap_field_by_field() {
    if let Err(why) = python_ready() {
        let what = format!(
            "python3 with rosbags and mcap is not available ({why}); install them with `python3 -m pip install rosbags mcap`"
        );
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "{what} (CI=true: this test must run)"
        );
        eprintln!("SKIPPED: {what}");
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let mut rec = recorder("py", port, dir.path(), "py", &["--meta", "seeds=42"]);
    let bus = bus("py", port).await;
    wait_ready(&bus, "py", &rec).await;
    let base = "dropj/py/simulator/sim0";
    let obs = bus
        .publisher_at::<Image>(&format!("{base}/obs"), Reliability::MustNotLose)
        .await
        .expect("pub");
    let tel = bus
        .publisher_at::<CarTelemetry>(&format!("{base}/telemetry"), Reliability::MustNotLose)
        .await
        .expect("pub");
    let epi = bus
        .publisher_at::<EpisodeEvent>(&format!("{base}/episode"), Reliability::MustNotLose)
        .await
        .expect("pub");
    let n: u32 = 30;
    let ev = |kind: u8, steps: u32| EpisodeEvent {
        header: Header {
            stamp: Time::from_nanos(u64::from(steps) * 20_000_000),
            frame_id: String::new(),
        },
        kind,
        env_index: 0,
        env_id: "CarRacing-dropj-v1".into(),
        seed: 42,
        steps,
        end_reason: if kind == 1 {
            "time_limit".into()
        } else {
            String::new()
        },
        episode_return: if kind == 1 { 12.5 } else { 0.0 },
        ..EpisodeEvent::default()
    };
    epi.put(&ev(0, 0)).await.expect("put");
    for k in 0..n {
        let stamp = Time::from_nanos(u64::from(k) * 20_000_000);
        let data: Vec<u8> = (0..6 * 8 * 3)
            .map(|i| ((k as usize + i) % 256) as u8)
            .collect();
        let img = Image::rgb8(
            Header {
                stamp,
                frame_id: "env0".into(),
            },
            8,
            6,
            data,
        )
        .expect("image");
        obs.put(&img).await.expect("put");
        let tm = CarTelemetry {
            header: Header {
                stamp,
                frame_id: "env0".into(),
            },
            env_index: 0,
            step: k,
            x: k as f32 * 1.5,
            y: -2.0,
            heading_rad: 0.25,
            speed_mps: 3.25,
            action: CarAction {
                steer: if k % 2 == 1 { -1.0 } else { 1.0 },
                gas: 1.0,
                brake: 0.8,
            },
            reward: if k % 3 == 0 { 10.0 } else { -1.0 },
            off_road: k % 4 == 1,
            tiles_visited: k,
            tiles_total: 300,
        };
        tel.put(&tm).await.expect("put");
    }
    epi.put(&ev(1, n)).await.expect("put");
    wait_messages(&bus, "py", u64::from(2 * n + 2), &rec).await;
    assert!(rec.interrupt().success(), "{}", rec.log());
    let file = dir.path().join("py_0000.mcap");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/py/check_readers.py");
    let out = Command::new("python3")
        .args([script, &file.display().to_string(), &n.to_string()])
        .output()
        .expect("run python");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "python readers failed:\n{text}");
    assert!(text.contains("rosbags AnyReader: 62 messages ok"), "{text}");
    assert!(
        text.contains("python mcap reader: 62 messages ok"),
        "{text}"
    );
    // The recording is self-describing.
    let info = BagReader::open(&file).expect("open").info().expect("info");
    assert_eq!(info.metadata["dropj"]["seeds"], "42");
    assert_eq!(info.metadata["dropj"]["group"], "py");
    bus.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_recorders_bus_counters_count_what_it_records() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let rec = recorder("ps", port, dir.path(), "ps", &[]);
    let bus = bus("ps", port).await;
    wait_ready(&bus, "ps", &rec).await;
    let p = bus
        .publisher_at::<CarAction>("dropj/ps/simulator/sim0/action", Reliability::MustNotLose)
        .await
        .expect("publisher");
    for i in 0..50 {
        p.put(&CarAction {
            steer: i as f32,
            gas: 0.0,
            brake: 0.0,
        })
        .await
        .expect("put");
    }
    wait_messages(&bus, "ps", 50, &rec).await;
    let until = Instant::now() + Duration::from_secs(10);
    let st = loop {
        let all = dropj_bus::status_of_all(bus.session(), Some("ps"), Duration::from_secs(1))
            .await
            .expect("status");
        match all.into_iter().find(|s| s.instance == "rec") {
            Some(st) if st.received >= 50 => break st,
            other => assert!(
                Instant::now() < until,
                "the recorder's status never counted 50 received: {other:?}"
            ),
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert_eq!(st.service, "recorder");
    bus.close().await.expect("close");
}

#[test]
fn check_args_reports_every_problem_without_starting() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("not-a-dir");
    std::fs::write(&file, "x").expect("write");
    let out = Command::new(BIN)
        .args([
            "--check-args",
            "record",
            "--out",
            &file.display().to_string(),
            "--connect",
            "tcp/127.0.0.1:99999",
        ])
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("99999") && err.contains("not a directory"),
        "{err}"
    );
    let out = Command::new(BIN)
        .args(["--check-args", "record", "--no-such-flag"])
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--no-such-flag"), "{err}");
    let ok = Command::new(BIN)
        .args([
            "--check-args",
            "record",
            "--out",
            &dir.path().display().to_string(),
        ])
        .output()
        .expect("run");
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
}
