//! `cargo bench -p dropj-bus --bench bus`: round-trip latency (p50/p99) and one-way throughput
//! through the bus module (typed, CDR-encoded, enveloped), side by side with raw Zenoh carrying
//! the same bytes in the same run, for a 16-byte message and an 84×84×3 frame. Two sessions in
//! one process, connected over loopback TCP (as two processes of a group are).
//!
//! The echo-throughput phase keeps at most [`WINDOW`] messages in flight (the sender takes a
//! permit per message, the receiver returns one per echo). Without a window, a flood of frames
//! published with `CongestionControl::Block` in both directions over the one link stalls: the
//! echo side's subscriber queue fills while its own echo `put` waits for the link, whose
//! receiving end is in turn waiting on a full queue. A window is what a real request/response
//! client does anyway, and both paths run with the same one.

use dropj_bus::{Bus, BusArgs};
use dropj_protocol::msg::Ping;
use dropj_protocol::topics::Reliability;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::Semaphore;
use zenoh::qos::CongestionControl;

const RTT_N: usize = 2000;
const TPUT_N: usize = 20_000;
const TPUT_N_FRAME: usize = 3000;
/// Messages in flight at most during the echo-throughput phase.
const WINDOW: usize = 64;

fn pct(mut v: Vec<Duration>, q: f64) -> Duration {
    v.sort_unstable();
    let r = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[r - 1]
}

struct Row {
    p50: Duration,
    p99: Duration,
    msgs_per_s: f64,
}

async fn bus_pair(port: u16) -> (Bus, Bus) {
    let ep = format!("tcp/127.0.0.1:{port}");
    let mut a = BusArgs::loopback("bench", "echo", "tcp/127.0.0.1:1");
    a.listen = vec![ep.clone()];
    a.connect = vec![];
    let echo = Bus::open("ping", &a).await.expect("echo bus");
    let prober = Bus::open("ping", &BusArgs::loopback("bench", "probe", &ep))
        .await
        .expect("probe bus");
    tokio::time::sleep(Duration::from_millis(500)).await;
    (echo, prober)
}

async fn typed(payload: usize, port: u16, tput_n: usize) -> Row {
    let (echo, prober) = bus_pair(port).await;
    let sub = echo
        .subscribe::<Ping>("bench/typed/ping")
        .await
        .expect("sub");
    let back = echo
        .publisher_at::<Ping>("bench/typed/pong", Reliability::MustNotLose)
        .await
        .expect("pub");
    let echo_task = tokio::spawn(async move {
        while let Some(r) = sub.recv().await {
            if r.msg.seq == u64::MAX {
                break;
            }
            if back.put(&r.msg).await.is_err() {
                break;
            }
        }
    });
    let out = prober
        .publisher_at::<Ping>("bench/typed/ping", Reliability::MustNotLose)
        .await
        .expect("pub");
    let pongs = prober
        .subscribe::<Ping>("bench/typed/pong")
        .await
        .expect("sub");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut rtts = Vec::with_capacity(RTT_N);
    for i in 0..(RTT_N + 100) {
        let msg = Ping {
            seq: i as u64,
            sent_ns: 0,
            payload: vec![7u8; payload],
        };
        let t = Instant::now();
        out.put(&msg).await.expect("put");
        pongs.recv().await.expect("pong");
        if i >= 100 {
            rtts.push(t.elapsed());
        }
    }
    // Throughput: the echo side answers each; count pongs.
    // As in the raw case: the sender runs in its own task, the receiver here.
    let window = Arc::new(Semaphore::new(WINDOW));
    let t = Instant::now();
    let out = Arc::new(out);
    let sender_out = out.clone();
    let sender_window = window.clone();
    let sender = tokio::spawn(async move {
        for i in 0..tput_n {
            sender_window.acquire().await.expect("window").forget();
            let msg = Ping {
                seq: i as u64,
                sent_ns: 0,
                payload: vec![7u8; payload],
            };
            sender_out.put(&msg).await.expect("put");
        }
    });
    for _ in 0..tput_n {
        pongs.recv().await.expect("pong");
        window.add_permits(1);
    }
    sender.await.expect("sender");
    let rate = tput_n as f64 / t.elapsed().as_secs_f64();
    out.put(&Ping {
        seq: u64::MAX,
        sent_ns: 0,
        payload: vec![],
    })
    .await
    .expect("stop");
    let _ = echo_task.await;
    let _ = prober.close().await;
    let _ = echo.close().await;
    Row {
        p50: pct(rtts.clone(), 0.5),
        p99: pct(rtts, 0.99),
        msgs_per_s: rate,
    }
}

async fn raw(payload: usize, port: u16, tput_n: usize) -> Row {
    let ep = format!("tcp/127.0.0.1:{port}");
    let cfg_a = dropj_bus::config::peer_config(std::slice::from_ref(&ep), &[]).expect("cfg");
    let cfg_b = dropj_bus::config::peer_config(&["tcp/127.0.0.1:0".into()], &[ep]).expect("cfg");
    let a = zenoh::open(cfg_a).await.expect("a");
    let b = zenoh::open(cfg_b).await.expect("b");
    tokio::time::sleep(Duration::from_millis(500)).await;
    // Same bytes as the typed case: an encoded Ping, sent as opaque payload.
    let bytes = dropj_protocol::encode(&Ping {
        seq: 1,
        sent_ns: 0,
        payload: vec![7u8; payload],
    })
    .expect("enc");
    let sub = a.declare_subscriber("bench/raw/ping").await.expect("sub");
    let back = a
        .declare_publisher("bench/raw/pong")
        .congestion_control(CongestionControl::Block)
        .await
        .expect("pub");
    let echo_task = tokio::spawn(async move {
        while let Ok(s) = sub.recv_async().await {
            if s.payload().is_empty() {
                break;
            }
            if back.put(s.payload().clone()).await.is_err() {
                break;
            }
        }
    });
    let out = b
        .declare_publisher("bench/raw/ping")
        .congestion_control(CongestionControl::Block)
        .await
        .expect("pub");
    let pongs = b.declare_subscriber("bench/raw/pong").await.expect("sub");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut rtts = Vec::with_capacity(RTT_N);
    for i in 0..(RTT_N + 100) {
        let t = Instant::now();
        out.put(bytes.clone()).await.expect("put");
        pongs.recv_async().await.expect("pong");
        if i >= 100 {
            rtts.push(t.elapsed());
        }
    }
    let window = Arc::new(Semaphore::new(WINDOW));
    let t = Instant::now();
    let out = Arc::new(out);
    let sender_out = out.clone();
    let sender_bytes = bytes.clone();
    let sender_window = window.clone();
    let sender = tokio::spawn(async move {
        for _ in 0..tput_n {
            sender_window.acquire().await.expect("window").forget();
            sender_out.put(sender_bytes.clone()).await.expect("put");
        }
    });
    for _ in 0..tput_n {
        pongs.recv_async().await.expect("pong");
        window.add_permits(1);
    }
    let rate = tput_n as f64 / t.elapsed().as_secs_f64();
    sender.await.expect("sender");
    out.put(Vec::<u8>::new()).await.expect("stop");
    let _ = echo_task.await;
    let _ = b.close().await;
    let _ = a.close().await;
    Row {
        p50: pct(rtts.clone(), 0.5),
        p99: pct(rtts, 0.99),
        msgs_per_s: rate,
    }
}

/// Per-figure medians over rounds.
fn median(rows: Vec<Row>) -> Row {
    let mid = rows.len() / 2;
    let mut p50: Vec<Duration> = rows.iter().map(|r| r.p50).collect();
    let mut p99: Vec<Duration> = rows.iter().map(|r| r.p99).collect();
    let mut rate: Vec<f64> = rows.iter().map(|r| r.msgs_per_s).collect();
    p50.sort_unstable();
    p99.sort_unstable();
    rate.sort_unstable_by(f64::total_cmp);
    Row {
        p50: p50[mid],
        p99: p99[mid],
        msgs_per_s: rate[mid],
    }
}

fn us(d: Duration) -> String {
    format!("{:.1}", d.as_secs_f64() * 1e6)
}

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(4)
        .enable_all()
        .build()
        .expect("rt");
    rt.block_on(async {
        println!("## Bus: round trip and echo throughput, dropj-bus vs raw Zenoh (same run)\n");
        println!(
            "{} · {} cores · `cargo bench -p dropj-bus --bench bus` · {RTT_N} round trips, then {TPUT_N} (16 B) / {TPUT_N_FRAME} (frame) echoed messages, at most {WINDOW} in flight\n",
            std::process::Command::new("date").arg("-u").arg("+%Y-%m-%d").output().map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string()).unwrap_or_default(),
            std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
        );
        println!("| message | path | RTT p50 µs | RTT p99 µs | echoed msg/s | p50 ratio bus/raw | msg/s ratio bus/raw |");
        println!("|---|---|---|---|---|---|---|");
        let rounds: usize = std::env::var("DROPJ_BENCH_ROUNDS").ok().and_then(|v| v.parse().ok()).unwrap_or(5).max(1);
        let mut port = 17_600u16 + (std::process::id() % 1000) as u16;
        for (name, payload, n) in [("16 B", 16usize, TPUT_N), ("84×84×3 frame", 84 * 84 * 3, TPUT_N_FRAME)] {
            // Alternate raw and typed rounds so both see the same machine load; report medians.
            let (mut raws, mut typeds) = (Vec::new(), Vec::new());
            for _ in 0..rounds {
                port += 2;
                raws.push(raw(payload, port, n).await);
                port += 2;
                typeds.push(typed(payload, port, n).await);
            }
            let (r, t) = (median(raws), median(typeds));
            println!("| {name} | raw zenoh | {} | {} | {:.0} | | |", us(r.p50), us(r.p99), r.msgs_per_s);
            println!(
                "| {name} | dropj-bus | {} | {} | {:.0} | {:.2} | {:.2} |",
                us(t.p50),
                us(t.p99),
                t.msgs_per_s,
                t.p50.as_secs_f64() / r.p50.as_secs_f64(),
                t.msgs_per_s / r.msgs_per_s
            );
        }
        println!("\nMedians of {rounds} alternating rounds (DROPJ_BENCH_ROUNDS).");
    });
}
