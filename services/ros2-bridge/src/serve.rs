//! The bridge service (binary only): the dropj bus on one side through `dropj_bus`, DDS on the
//! other through `ros2-client` with a RustDDS participant restricted to the mapping's
//! interfaces (default loopback only), and one task per route between them.
//!
//! Outgoing routes subscribe to a dropj key (the bus counts and skips samples that do not
//! decode), count sequence gaps, convert when the route says so (`CarAction` → `Twist`) and
//! publish on the ROS 2 topic. Incoming routes read the ROS 2 topic, drop what does not
//! deserialize or convert (counted, logged on the 1st, 2nd, 4th … of a kind) and publish on the
//! dropj key with the topic's delivery rule, numbered like every bus publisher. A discovery
//! check every second counts publishers of a routed topic that announce another type.

use anyhow::{Context as _, Result};
use dropj_bus::{Bus, BusArgs};
use dropj_protocol::Message;
use dropj_protocol::msg::{CarAction, CarTelemetry, EpisodeEvent, Image};
use dropj_ros2_bridge::convert::{self, BadInput, Counters, SeqGaps, Twist, worth_logging};
use dropj_ros2_bridge::mapping::{Direction, History, Mapping, Qos, RosType, Route};
use futures::StreamExt;
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::dds::{Context, Node, Publisher, Subscription};
use ros2_client::names::{MessageTypeName, Name, NodeName};
use ros2_client::node_options::NodeOptions;
use ros2_client::qos::{self, QosProfile, WhenFull};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::collections::HashSet;
use std::sync::Arc;
use std::time::Duration;

/// How often the counters are logged.
pub struct ServeOptions {
    /// Seconds between counter reports (0: never).
    pub report_secs: f64,
}

fn ros_qos(q: Qos) -> QosProfile {
    let base = QosProfile::subscription_default();
    let base = if q.reliable {
        base.reliability(qos::Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(100)),
        })
    } else {
        base.reliability_best_effort()
    };
    base.history(match q.history {
        History::KeepAll => qos::History::KeepAll,
        History::KeepLast(depth) => qos::History::KeepLast { depth },
    })
}

fn ros_topic(node: &Node, route: &Route) -> Result<ros2_client::dds::rustdds::Topic> {
    let name = Name::parse(&route.topic)
        .map_err(|e| anyhow::anyhow!("ROS 2 topic {}: {e:?}", route.topic))?;
    let ty = MessageTypeName::new(route.ros_type.package(), route.ros_type.short_name());
    node.create_topic(&name, ty, &ros_qos(route.qos))
        .with_context(|| format!("creating the DDS topic {}", route.dds_topic()))
}

/// One route's running task and its counters.
struct Running {
    route: Route,
    counters: Arc<Counters>,
    task: tokio::task::JoinHandle<()>,
}

/// dropj → ROS 2 for messages of type `M`, published as `R`.
async fn start_out<M, R>(
    bus: &Arc<Bus>,
    node: &mut Node,
    route: &Route,
    map: impl Fn(M) -> Result<R, BadInput> + Send + 'static,
) -> Result<Running>
where
    M: Message,
    R: Serialize + Send + Sync + 'static,
{
    let topic = ros_topic(node, route)?;
    let publisher: Publisher<R> = node
        .create_publisher(&topic, Some(ros_qos(route.qos)))
        .with_context(|| format!("creating a DDS writer on {}", route.dds_topic()))?;
    let key = route.dropj_key(&bus.addr().group);
    let sub = bus.subscribe::<M>(&key).await?;
    let counters = Arc::new(Counters::default());
    let c = counters.clone();
    let dds = route.dds_topic();
    let task = tokio::spawn(async move {
        let mut gaps = SeqGaps::default();
        while let Some(got) = sub.recv().await {
            c.gaps(gaps.observe(&got.key, got.seq));
            match map(got.msg) {
                Ok(out) => match publisher.async_publish(out).await {
                    Ok(()) => c.forwarded(),
                    Err(e) => {
                        let n = c.write_failed();
                        if worth_logging(n) {
                            tracing::warn!(topic = %dds, failed = n, "DDS write failed: {e}");
                        }
                    }
                },
                Err(bad) => {
                    let n = c.dropped(&bad);
                    if worth_logging(n) {
                        tracing::warn!(%key, dropped = n, "dropped: {bad}");
                    }
                }
            }
        }
    });
    Ok(Running {
        route: route.clone(),
        counters,
        task,
    })
}

/// ROS 2 → dropj for messages of ROS 2 type `R`, published as `M`.
async fn start_in<R, M>(
    bus: &Arc<Bus>,
    node: &mut Node,
    route: &Route,
    map: impl Fn(R) -> Result<M, BadInput> + Send + 'static,
) -> Result<Running>
where
    R: DeserializeOwned + Send + Sync + 'static,
    M: Message,
{
    let topic = ros_topic(node, route)?;
    let sub: Subscription<R> = node
        .create_subscription(&topic, Some(ros_qos(route.qos)))
        .with_context(|| format!("creating a DDS reader on {}", route.dds_topic()))?;
    let key = route.dropj_key(&bus.addr().group);
    let publisher = bus.publisher_at::<M>(&key, route.dropj.reliability).await?;
    let counters = Arc::new(Counters::default());
    let c = counters.clone();
    let dds = route.dds_topic();
    let type_name = route.ros_type.ros_name();
    let task = tokio::spawn(async move {
        let stream = sub.async_stream();
        futures::pin_mut!(stream);
        while let Some(next) = stream.next().await {
            let mapped = match next {
                Ok((msg, _info)) => map(msg),
                Err(e) => Err(BadInput::Undecodable {
                    type_name,
                    why: format!("{e:?}"),
                }),
            };
            match mapped {
                Ok(m) => match publisher.put(&m).await {
                    Ok(()) => c.forwarded(),
                    Err(e) => {
                        let n = c.write_failed();
                        if worth_logging(n) {
                            tracing::warn!(%key, failed = n, "bus publish failed: {e}");
                        }
                    }
                },
                Err(bad) => {
                    let n = c.dropped(&bad);
                    if worth_logging(n) {
                        tracing::warn!(topic = %dds, dropped = n, "dropped: {bad}");
                    }
                }
            }
        }
    });
    Ok(Running {
        route: route.clone(),
        counters,
        task,
    })
}

fn pass<T>(m: T) -> Result<T, BadInput> {
    Ok(m)
}

async fn start(bus: &Arc<Bus>, node: &mut Node, route: &Route) -> Result<Running> {
    let twist = route.twist;
    let size = route.model_size;
    match (route.direction, route.ros_type) {
        (Direction::Out, RosType::Image) => start_out::<Image, Image>(bus, node, route, pass).await,
        (Direction::Out, RosType::CarTelemetry) => {
            start_out::<CarTelemetry, CarTelemetry>(bus, node, route, pass).await
        }
        (Direction::Out, RosType::EpisodeEvent) => {
            start_out::<EpisodeEvent, EpisodeEvent>(bus, node, route, pass).await
        }
        (Direction::Out, RosType::CarAction) => {
            start_out::<CarAction, CarAction>(bus, node, route, pass).await
        }
        (Direction::Out, RosType::Twist) => {
            start_out::<CarAction, Twist>(bus, node, route, move |a| {
                Ok(convert::action_to_twist(&a, twist))
            })
            .await
        }
        (Direction::In, RosType::Image) => {
            start_in::<Image, Image>(bus, node, route, move |img| match size {
                Some(_) => convert::camera_to_model(&img, size),
                None => Ok(img),
            })
            .await
        }
        (Direction::In, RosType::CarTelemetry) => {
            start_in::<CarTelemetry, CarTelemetry>(bus, node, route, pass).await
        }
        (Direction::In, RosType::EpisodeEvent) => {
            start_in::<EpisodeEvent, EpisodeEvent>(bus, node, route, pass).await
        }
        (Direction::In, RosType::CarAction) => {
            start_in::<CarAction, CarAction>(bus, node, route, convert::check_action).await
        }
        (Direction::In, RosType::Twist) => {
            start_in::<Twist, CarAction>(bus, node, route, move |t| {
                convert::twist_to_action(&t, twist)
            })
            .await
        }
    }
}

/// Runs the bridge until SIGTERM or Ctrl-C.
pub async fn serve(bus_args: &BusArgs, mapping: Mapping, opts: ServeOptions) -> Result<()> {
    let bus = Arc::new(Bus::open("ros2-bridge", bus_args).await?);
    let side = &mapping.ros2;
    let participant = DomainParticipantBuilder::new(side.domain_id)
        .with_only_networks(side.interfaces.iter().copied())
        .build()
        .with_context(|| {
            format!(
                "opening the DDS participant in domain {} on {:?}",
                side.domain_id, side.interfaces
            )
        })?;
    let context = Context::from_domain_participant(participant)
        .context("wrapping the DDS participant in a ROS 2 context")?;
    let mut node = context
        .new_node(
            NodeName::new(&side.namespace, &side.node_name)
                .map_err(|e| anyhow::anyhow!("node name: {e:?}"))?,
            NodeOptions::new().enable_rosout(false),
        )
        .map_err(|e| anyhow::anyhow!("creating the ROS 2 node: {e:?}"))?;
    let mut running = Vec::new();
    for route in &mapping.routes {
        running.push(start(&bus, &mut node, route).await?);
        tracing::info!(
            "route (line {}): {} [{}, {:?}]",
            route.line,
            route.describe(&bus.addr().group),
            route.ros_type.dds_type_name(),
            route.qos
        );
    }
    let spinner = node
        .spinner()
        .map_err(|e| anyhow::anyhow!("ROS 2 spinner: {e:?}"))?;
    let spin = tokio::spawn(async move {
        if let Err(e) = spinner.spin().await {
            tracing::error!("ROS 2 spinner stopped: {e:?}");
        }
    });
    tracing::info!(
        node = %format!("{}/{}", side.namespace.trim_end_matches('/'), side.node_name),
        domain = side.domain_id,
        interfaces = ?side.interfaces,
        "bridge up: {} route(s)",
        running.len()
    );

    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let mut discovery = tokio::time::interval(Duration::from_secs(1));
    let report_every = Duration::from_secs_f64(opts.report_secs.max(0.1));
    let mut report = tokio::time::interval(report_every);
    report.tick().await;
    let mut wrong_seen: HashSet<(String, String)> = HashSet::new();
    loop {
        tokio::select! {
            _ = discovery.tick() => {
                for t in context.discovered_topics() {
                    for r in &running {
                        let ours = r.route.ros_type.dds_type_name();
                        if t.name == r.route.dds_topic() && t.type_name != ours
                            && wrong_seen.insert((t.name.clone(), t.type_name.clone()))
                        {
                            let bad = BadInput::WrongType { topic: t.name.clone(), theirs: t.type_name.clone(), ours };
                            let n = r.counters.dropped(&bad);
                            tracing::warn!(count = n, "{bad}: its messages are not bridged");
                        }
                    }
                }
            }
            _ = report.tick(), if opts.report_secs > 0.0 => {
                for r in &running {
                    let s = r.counters.snapshot();
                    tracing::info!(route = %r.route.describe(&bus.addr().group), ?s, "counters");
                }
            }
            _ = term.recv() => break,
            _ = tokio::signal::ctrl_c() => break,
        }
    }
    // Readers and writers go before the node and the participant (RustDDS complains otherwise).
    for r in running {
        r.task.abort();
        let _ = r.task.await;
        let s = r.counters.snapshot();
        tracing::info!(route = %r.route.describe(&bus.addr().group), ?s, "final counters");
    }
    // Dropping the node tells its spinner to stop; then the participant goes.
    drop(node);
    if tokio::time::timeout(Duration::from_secs(2), spin)
        .await
        .is_err()
    {
        tracing::debug!("the ROS 2 spinner did not stop within 2 s");
    }
    drop(context);
    if let Ok(bus) = Arc::try_unwrap(bus) {
        bus.close().await?;
    }
    Ok(())
}
