//! `make bench` for the ROS 2 bridge: latency of a dropj bus → DDS → bus round trip through the
//! bridge against a DDS-only round trip on the same machine, p50 / p99 (the goal: bridged
//! ≤ 1.2× raw).
//!
//! - **DDS only**: participant A writes a `CarAction` on `rt/bench/ping`, participant B (the
//!   echo) writes it back on `rt/bench/pong`, A times it. Both are ros2-client nodes on RustDDS,
//!   reliable, in this process.
//! - **Through the bridge**: this process publishes the `CarAction` on the dropj bus at
//!   `dropj/bench/simulator/a/action`; the bridge binary (a child process) carries it to
//!   `rt/bench/out`; the same echo writes it back on `rt/bench/back`; the bridge carries that to
//!   `dropj/bench/simulator/b/action`, where this process times it. So the bridged path is two
//!   bus hops plus two DDS hops, against two DDS hops.
//!
//! One message in flight at a time, the sequence number in `gas`. Runs in a loopback-only
//! network namespace when `unshare -rn` works (as the tests do), else on the host's loopback.

use dropj_bus::{Bus, BusArgs};
use dropj_protocol::msg::CarAction;
use dropj_protocol::topics::Reliability;
use futures::StreamExt;
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::dds::{Context, Node, Publisher, Subscription};
use ros2_client::names::{MessageTypeName, Name, NodeName};
use ros2_client::node_options::NodeOptions;
use ros2_client::qos::{History, QosProfile, WhenFull};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const INNER: &str = "DROPJ_ROS2_BENCH_IN_NETNS";
const DOMAIN: u16 = 42;
const WARMUP: usize = 200;
const ROUNDS: usize = 2000;

fn qos() -> QosProfile {
    QosProfile::subscription_default()
        .reliability_reliable(WhenFull::Wait(Duration::from_millis(100)))
        .history(History::KeepLast { depth: 16 })
}

fn context() -> Context {
    let dp = DomainParticipantBuilder::new(DOMAIN)
        .with_only_networks([std::net::IpAddr::from([127, 0, 0, 1])])
        .build()
        .expect("participant");
    Context::from_domain_participant(dp).expect("context")
}

fn node(ctx: &Context, name: &str) -> Node {
    ctx.new_node(
        NodeName::new("/bench", name).expect("node name"),
        NodeOptions::new().enable_rosout(false),
    )
    .expect("node")
}

fn endpoints(
    node: &mut Node,
    read: &str,
    write: &str,
) -> (Subscription<CarAction>, Publisher<CarAction>) {
    let ty = || MessageTypeName::new("dropj_msgs", "CarAction");
    let rt = node
        .create_topic(&Name::parse(read).expect("name"), ty(), &qos())
        .expect("topic");
    let wt = node
        .create_topic(&Name::parse(write).expect("name"), ty(), &qos())
        .expect("topic");
    let sub = node.create_subscription(&rt, Some(qos())).expect("reader");
    let publ = node.create_publisher(&wt, Some(qos())).expect("writer");
    (sub, publ)
}

/// Echoes every CarAction read on `read` to `write`, forever.
fn spawn_echo(node: &mut Node, read: &str, write: &str) -> tokio::task::JoinHandle<()> {
    let (sub, publ) = endpoints(node, read, write);
    tokio::spawn(async move {
        let stream = sub.async_stream();
        futures::pin_mut!(stream);
        while let Some(Ok((m, _))) = stream.next().await {
            let _ = publ.async_publish(m).await;
        }
    })
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn summary(mut v: Vec<Duration>) -> (Duration, Duration) {
    v.sort();
    (percentile(&v, 0.5), percentile(&v, 0.99))
}

async fn dds_only() -> Vec<Duration> {
    let (ca, cb) = (context(), context());
    let (mut na, mut nb) = (node(&ca, "pinger"), node(&cb, "echo"));
    let _echo = spawn_echo(&mut nb, "/bench/ping", "/bench/pong");
    let (sub, publ) = endpoints(&mut na, "/bench/pong", "/bench/ping");
    let stream = sub.async_stream();
    futures::pin_mut!(stream);
    // Until both directions are matched: probes until one comes back.
    let started = Instant::now();
    loop {
        let probe = CarAction {
            steer: 0.0,
            gas: -1.0,
            brake: 0.0,
        };
        publ.async_publish(probe).await.expect("write");
        if let Ok(Some(Ok(_))) =
            tokio::time::timeout(Duration::from_millis(200), stream.next()).await
        {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the DDS path never came up"
        );
    }
    let mut rtts = Vec::new();
    for seq in 0..WARMUP + ROUNDS {
        let msg = CarAction {
            steer: 0.0,
            gas: seq as f32,
            brake: 0.0,
        };
        let t0 = Instant::now();
        publ.async_publish(msg).await.expect("write");
        loop {
            match tokio::time::timeout(Duration::from_secs(5), stream.next()).await {
                Ok(Some(Ok((m, _)))) if m.gas == seq as f32 => break,
                Ok(Some(_)) => continue,
                _ => panic!("DDS-only round trip {seq} timed out"),
            }
        }
        if seq >= WARMUP {
            rtts.push(t0.elapsed());
        }
    }
    rtts
}

/// Two bus peers in this process: the same round trip with the bus alone (echo on the bus).
async fn bus_only() -> Vec<Duration> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("port")
        .port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let mut args = BusArgs::loopback("busbench", "pinger", "tcp/127.0.0.1:1");
    args.listen = vec![listen.clone()];
    let a = Bus::open("ping", &args).await.expect("bus");
    let b = Bus::open("ping", &BusArgs::loopback("busbench", "echo", &listen))
        .await
        .expect("bus");
    let inbox = b
        .subscribe::<CarAction>("dropj/busbench/simulator/a/action")
        .await
        .expect("subscriber");
    let reply = b
        .publisher_at::<CarAction>(
            "dropj/busbench/simulator/b/action",
            Reliability::MustNotLose,
        )
        .await
        .expect("publisher");
    let echo = tokio::spawn(async move {
        while let Some(m) = inbox.recv().await {
            let _ = reply.put(&m.msg).await;
        }
        drop(b);
    });
    let out = a
        .publisher_at::<CarAction>(
            "dropj/busbench/simulator/a/action",
            Reliability::MustNotLose,
        )
        .await
        .expect("publisher");
    let back = a
        .subscribe::<CarAction>("dropj/busbench/simulator/b/action")
        .await
        .expect("subscriber");
    let rtts = time_bus_round_trips(&out, &back).await;
    echo.abort();
    rtts
}

async fn time_bus_round_trips(
    out: &dropj_bus::Publisher<CarAction>,
    back: &dropj_bus::Subscriber<CarAction>,
) -> Vec<Duration> {
    // Until the whole path is up: probes until one comes back.
    let started = Instant::now();
    loop {
        out.put(&CarAction {
            steer: 0.0,
            gas: -1.0,
            brake: 0.0,
        })
        .await
        .expect("put");
        if let Ok(Some(_)) = tokio::time::timeout(Duration::from_millis(200), back.recv()).await {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the path never came up"
        );
    }
    let mut rtts = Vec::new();
    for seq in 0..WARMUP + ROUNDS {
        let msg = CarAction {
            steer: 0.0,
            gas: seq as f32,
            brake: 0.0,
        };
        let t0 = Instant::now();
        out.put(&msg).await.expect("put");
        loop {
            match tokio::time::timeout(Duration::from_secs(5), back.recv()).await {
                Ok(Some(m)) if m.msg.gas == seq as f32 => break,
                Ok(Some(_)) => continue,
                _ => panic!("round trip {seq} timed out"),
            }
        }
        if seq >= WARMUP {
            rtts.push(t0.elapsed());
        }
    }
    rtts
}

async fn bridged(bridge_bin: &str, dir: &std::path::Path) -> Vec<Duration> {
    let mapping = dir.join("bench.toml");
    std::fs::write(
        &mapping,
        format!(
            "[ros2]\ndomain_id = {DOMAIN}\nnode_name = \"bench_bridge\"\nnamespace = \"/bench\"\n\n\
             [[out]]\nkey = \"simulator/a/action\"\ntopic = \"out\"\ntype = \"dropj_msgs/msg/CarAction\"\n\n\
             [[in]]\ntopic = \"back\"\ntype = \"dropj_msgs/msg/CarAction\"\nkey = \"simulator/b/action\"\n"
        ),
    )
    .expect("mapping");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("port")
        .port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let mut args = BusArgs::loopback("bench", "pinger", "tcp/127.0.0.1:1");
    args.listen = vec![listen.clone()];
    let bus = Bus::open("ping", &args).await.expect("bus");
    let mut child = Command::new(bridge_bin)
        .args([
            "serve",
            "--group",
            "bench",
            "--instance",
            "bridge",
            "--report-secs",
            "0",
        ])
        .args(["--connect", &listen, "--mapping"])
        .arg(&mapping)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start the bridge");
    let cb = context();
    let mut nb = node(&cb, "echo");
    let _echo = spawn_echo(&mut nb, "/bench/out", "/bench/back");
    let out = bus
        .publisher_at::<CarAction>("dropj/bench/simulator/a/action", Reliability::MustNotLose)
        .await
        .expect("publisher");
    let back = bus
        .subscribe::<CarAction>("dropj/bench/simulator/b/action")
        .await
        .expect("subscriber");
    let rtts = time_bus_round_trips(&out, &back).await;
    let _ = child.kill();
    let _ = child.wait();
    rtts
}

fn main() {
    if std::env::var(INNER).is_err() {
        let usable = Command::new("unshare")
            .args(["-rn", "true"])
            .status()
            .is_ok_and(|s| s.success());
        if usable {
            let exe = std::env::current_exe().expect("bench executable");
            let status = Command::new("unshare")
                .args([
                    "-rn",
                    "sh",
                    "-c",
                    "ip link set lo up && ip link set lo multicast on && \
                     ip route add 224.0.0.0/4 dev lo && exec \"$0\" \"$@\"",
                ])
                .arg(exe)
                .args(std::env::args().skip(1))
                .env(INNER, "1")
                .status()
                .expect("run in a namespace");
            std::process::exit(status.code().unwrap_or(1));
        }
    }
    let bridge_bin = env!("CARGO_BIN_EXE_dropj-ros2-bridge");
    let dir = tempfile::tempdir().expect("tempdir");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let raw = rt.block_on(dds_only());
    let bus = rt.block_on(bus_only());
    let via = rt.block_on(bridged(bridge_bin, dir.path()));
    let (rp50, rp99) = summary(raw);
    let (bp50, bp99) = summary(via);
    let (up50, up99) = summary(bus);
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    println!("## ROS 2 bridge: round trips, {ROUNDS} sequential CarActions (reliable), loopback");
    println!();
    println!("| path | p50 µs | p99 µs | p50 vs DDS only | p99 vs DDS only |");
    println!("|---|---|---|---|---|");
    println!(
        "| DDS only (ros2-client on RustDDS, two participants) | {:.0} | {:.0} | 1.00× | 1.00× |",
        us(rp50),
        us(rp99)
    );
    println!(
        "| bus only (two bus peers, echo on the bus) | {:.0} | {:.0} | {:.2}× | {:.2}× |",
        us(up50),
        us(up99),
        us(up50) / us(rp50),
        us(up99) / us(rp99)
    );
    println!(
        "| bus → bridge → DDS → echo → DDS → bridge → bus | {:.0} | {:.0} | {:.2}× | {:.2}× |",
        us(bp50),
        us(bp99),
        us(bp50) / us(rp50),
        us(bp99) / us(rp99)
    );
    println!();
    println!(
        "Goal: bridged ≤ 1.2× DDS only. The bridged path is the bus-only round trip plus the DDS-only one (two bus hops, two DDS hops), plus the bridge's decode and re-encode."
    );
}
