//! The mapping file (`deploy/ros2*.toml`): which dropj keys go out to which ROS 2 topics, which
//! ROS 2 topics come in to which dropj keys, the ROS 2 type of each, and the DDS side (domain
//! id, node name, namespace, the interfaces DDS may use). [`parse`] checks a file completely and
//! reports every problem with its line, as the launcher does for group files.
//!
//! ```toml
//! [ros2]
//! domain_id = 0                  # ROS_DOMAIN_ID
//! node_name = "dropj_bridge"
//! namespace = "/dropj"           # relative ROS 2 topic names live under it
//! interfaces = ["127.0.0.1"]     # the default: loopback only
//!
//! [[out]]                        # dropj → ROS 2
//! key = "simulator/sim0/obs"     # dropj/<group>/simulator/sim0/obs
//! topic = "sim0/image"           # → rt/dropj/sim0/image
//! type = "sensor_msgs/msg/Image"
//!
//! [[in]]                         # ROS 2 → dropj
//! topic = "sim0/cmd"
//! type = "dropj_msgs/msg/CarAction"
//! key = "simulator/sim0/action"
//! ```
//!
//! The QoS of each mapping is derived from the dropj topic's rule in the topic table
//! ([`dropj_protocol::topics`]): *must not lose* → reliable, keep all (or keep last `depth` when
//! the mapping gives one); *may drop* → best effort, keep last 1. The dropj topic is named by the
//! key's first chunk (the service kind) and last chunk (the topic). Its type must be the
//! mapping's type, except that a `geometry_msgs/msg/Twist` stands for a `CarAction` (see
//! [`crate::convert`] for the documented mapping) and that an incoming `Image` may be resized
//! to the model's input (`model_size`).

use dropj_protocol::topics::{Reliability, TopicInfo, services};
use serde::Deserialize;
use std::net::IpAddr;
use toml::Spanned;

/// A ROS 2 message type the bridge can carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RosType {
    /// `sensor_msgs/msg/Image` (the simulator's frames, a robot's camera).
    Image,
    /// `dropj_msgs/msg/CarTelemetry`.
    CarTelemetry,
    /// `dropj_msgs/msg/EpisodeEvent`.
    EpisodeEvent,
    /// `dropj_msgs/msg/CarAction`.
    CarAction,
    /// `geometry_msgs/msg/Twist`, mapped to and from a `CarAction`.
    Twist,
}

impl RosType {
    /// Every type, in the order listed in errors.
    pub const ALL: [RosType; 5] = [
        RosType::Image,
        RosType::CarTelemetry,
        RosType::EpisodeEvent,
        RosType::CarAction,
        RosType::Twist,
    ];

    /// The ROS 2 name, `<package>/msg/<Type>`.
    pub fn ros_name(self) -> &'static str {
        match self {
            RosType::Image => "sensor_msgs/msg/Image",
            RosType::CarTelemetry => "dropj_msgs/msg/CarTelemetry",
            RosType::EpisodeEvent => "dropj_msgs/msg/EpisodeEvent",
            RosType::CarAction => "dropj_msgs/msg/CarAction",
            RosType::Twist => "geometry_msgs/msg/Twist",
        }
    }

    /// From a ROS 2 name (`pkg/msg/Type`, `pkg/Type` accepted too).
    pub fn from_ros_name(name: &str) -> Option<RosType> {
        let full = match name.split('/').collect::<Vec<_>>()[..] {
            [pkg, ty] => format!("{pkg}/msg/{ty}"),
            _ => name.to_string(),
        };
        RosType::ALL.into_iter().find(|t| t.ros_name() == full)
    }

    /// ROS 2 package of the type.
    pub fn package(self) -> &'static str {
        self.ros_name().split('/').next().unwrap_or_default()
    }

    /// The type's own name (after `msg/`).
    pub fn short_name(self) -> &'static str {
        self.ros_name().rsplit('/').next().unwrap_or_default()
    }

    /// The type name as ROS 2 writes it on the DDS wire, e.g. `sensor_msgs::msg::dds_::Image_`.
    pub fn dds_type_name(self) -> String {
        format!("{}::msg::dds_::{}_", self.package(), self.short_name())
    }

    /// The dropj type this ROS 2 type stands for on the bus.
    pub fn dropj_type(self) -> &'static str {
        match self {
            RosType::Twist => RosType::CarAction.ros_name(),
            t => t.ros_name(),
        }
    }
}

/// History of a DDS reader or writer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum History {
    /// Keep every sample until delivered.
    KeepAll,
    /// Keep the last `n`.
    KeepLast(usize),
}

/// The QoS of one mapping on the DDS side, derived from the dropj topic's rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Reliable (retransmit) rather than best effort.
    pub reliable: bool,
    /// History.
    pub history: History,
}

impl Qos {
    /// The rule: must not lose → reliable, keep all (or keep last `depth`); may drop → best
    /// effort, keep last 1.
    pub fn for_rule(rule: Reliability, depth: Option<usize>) -> Qos {
        match rule {
            Reliability::MustNotLose => Qos {
                reliable: true,
                history: depth.map_or(History::KeepAll, History::KeepLast),
            },
            Reliability::MayDrop => Qos {
                reliable: false,
                history: History::KeepLast(1),
            },
        }
    }
}

/// Scales of the `Twist` ⇄ `CarAction` mapping (see [`crate::convert`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistScale {
    /// `linear.x` (m/s) that means full gas; as much backwards means full brake.
    pub max_speed: f64,
    /// `angular.z` (rad/s) that means full steering (positive z = left = steer −1).
    pub max_yaw_rate: f64,
}

impl Default for TwistScale {
    fn default() -> Self {
        TwistScale {
            max_speed: 1.0,
            max_yaw_rate: 1.0,
        }
    }
}

/// The DDS side.
#[derive(Debug, Clone, PartialEq)]
pub struct Ros2Side {
    /// DDS domain id (ROS_DOMAIN_ID), 0..=232.
    pub domain_id: u16,
    /// ROS 2 node name.
    pub node_name: String,
    /// ROS 2 namespace, absolute (`/` or `/a/b`).
    pub namespace: String,
    /// The only local addresses DDS uses (discovery and data).
    pub interfaces: Vec<IpAddr>,
}

/// Which way a mapping goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// dropj → ROS 2.
    Out,
    /// ROS 2 → dropj.
    In,
}

/// One checked mapping.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// Which way.
    pub direction: Direction,
    /// The dropj key relative to `dropj/<group>/`: `<service>/<instance>/<topic>`.
    pub key: String,
    /// The fully-qualified ROS 2 topic name (`/dropj/sim0/image`); on DDS `rt` + this.
    pub topic: String,
    /// The ROS 2 type.
    pub ros_type: RosType,
    /// The dropj topic (name, type, rule) it maps.
    pub dropj: TopicInfo,
    /// QoS on the DDS side.
    pub qos: Qos,
    /// Incoming images: the side of the square model input they are made into.
    pub model_size: Option<usize>,
    /// Twist scales (used when `ros_type` is `Twist`).
    pub twist: TwistScale,
    /// Line of the mapping in its file.
    pub line: usize,
}

impl Route {
    /// The full dropj key in `group`.
    pub fn dropj_key(&self, group: &str) -> String {
        format!("dropj/{group}/{}", self.key)
    }

    /// The topic name on the DDS wire (`rt/dropj/sim0/image`).
    pub fn dds_topic(&self) -> String {
        format!("rt{}", self.topic)
    }

    /// A one-line description for logs and `--check-args`.
    pub fn describe(&self, group: &str) -> String {
        match self.direction {
            Direction::Out => format!(
                "{} → {} ({})",
                self.dropj_key(group),
                self.topic,
                self.ros_type.ros_name()
            ),
            Direction::In => format!(
                "{} ({}) → {}",
                self.topic,
                self.ros_type.ros_name(),
                self.dropj_key(group)
            ),
        }
    }
}

/// A checked mapping file.
#[derive(Debug, Clone, PartialEq)]
pub struct Mapping {
    /// The DDS side.
    pub ros2: Ros2Side,
    /// Every route, outgoing first, each in file order.
    pub routes: Vec<Route>,
}

/// One problem of a mapping file, with its line (1-based; 0 when unknown).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// Line in the file.
    pub line: usize,
    /// What is wrong and what to do.
    pub message: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "line {}: {}", self.line, self.message)
    }
}

/// A mapping file that cannot be used: every problem found.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{} problem(s) in the mapping file:\n  {}", .0.len(), .0.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("\n  "))]
pub struct MappingError(pub Vec<Problem>);

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    #[serde(default)]
    ros2: Option<Spanned<RawRos2>>,
    #[serde(default, rename = "out")]
    outs: Vec<Spanned<RawRoute>>,
    #[serde(default, rename = "in")]
    ins: Vec<Spanned<RawRoute>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRos2 {
    #[serde(default)]
    domain_id: Option<Spanned<i64>>,
    #[serde(default)]
    node_name: Option<Spanned<String>>,
    #[serde(default)]
    namespace: Option<Spanned<String>>,
    #[serde(default)]
    interfaces: Option<Spanned<Vec<String>>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRoute {
    key: Spanned<String>,
    topic: Spanned<String>,
    #[serde(rename = "type")]
    ros_type: Spanned<String>,
    #[serde(default)]
    depth: Option<Spanned<i64>>,
    #[serde(default)]
    model_size: Option<Spanned<i64>>,
    #[serde(default)]
    twist_max_speed: Option<Spanned<f64>>,
    #[serde(default)]
    twist_max_yaw_rate: Option<Spanned<f64>>,
}

/// Default node name.
pub const DEFAULT_NODE_NAME: &str = "dropj_bridge";
/// Default namespace.
pub const DEFAULT_NAMESPACE: &str = "/dropj";

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())]
        .bytes()
        .filter(|&b| b == b'\n')
        .count()
        + 1
}

/// A ROS 2 name segment: letters, digits and `_`, not starting with a digit, no `__`.
fn check_ros_tokens(what: &str, name: &str) -> Result<(), String> {
    let body = name.trim_start_matches('/');
    if body.is_empty() {
        return if name == "/" && what == "namespace" {
            Ok(())
        } else {
            Err(format!("{what} `{name}` is empty"))
        };
    }
    for tok in body.split('/') {
        let ok = !tok.is_empty()
            && tok.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            && !tok.starts_with(|c: char| c.is_ascii_digit())
            && !tok.contains("__");
        if !ok {
            return Err(format!(
                "{what} `{name}`: ROS 2 names are `/`-separated tokens of letters, digits and `_` \
                 (not starting with a digit, no `__`, no empty token)"
            ));
        }
    }
    Ok(())
}

/// The dropj topic a key names (`<service>/<instance>/<topic>`), from the topic table.
fn dropj_topic(key: &str) -> Result<TopicInfo, String> {
    let parts: Vec<&str> = key.split('/').collect();
    let [service, instance, topic] = parts[..] else {
        return Err(format!(
            "key `{key}`: expected `<service>/<instance>/<topic>` (relative to dropj/<group>/), \
             e.g. `simulator/sim0/obs`"
        ));
    };
    for (what, v) in [
        ("service", service),
        ("instance", instance),
        ("topic", topic),
    ] {
        if let Err(e) = dropj_protocol::keys::check_name(what, v) {
            return Err(format!("key `{key}`: {e}"));
        }
    }
    let kinds = services();
    let Some(def) = kinds.iter().find(|s| s.name == service) else {
        let names: Vec<&str> = kinds.iter().map(|s| s.name).collect();
        return Err(format!(
            "key `{key}`: unknown service kind `{service}`; known: {}",
            names.join(", ")
        ));
    };
    def.outputs
        .iter()
        .chain(def.inputs.iter())
        .find(|t| t.name == topic)
        .copied()
        .ok_or_else(|| {
            let mut names: Vec<&str> = def
                .outputs
                .iter()
                .chain(def.inputs.iter())
                .map(|t| t.name)
                .collect();
            names.dedup();
            format!(
                "key `{key}`: service `{service}` has no topic `{topic}`; its topics: {}",
                names.join(", ")
            )
        })
}

/// Parses and checks a mapping file; every problem is reported with its line.
pub fn parse(text: &str) -> Result<Mapping, MappingError> {
    let raw: RawFile = toml::from_str(text).map_err(|e| {
        MappingError(vec![Problem {
            line: e.span().map(|s| line_of(text, s.start)).unwrap_or(0),
            message: e.message().to_string(),
        }])
    })?;
    let mut problems = Problems {
        text,
        found: Vec::new(),
    };
    let side = ros2_side(raw.ros2.as_ref().map(Spanned::get_ref), &mut problems);
    let routes = routes(&raw, &side.namespace, &mut problems);
    if raw.outs.is_empty() && raw.ins.is_empty() {
        problems.found.push(Problem {
            line: 1,
            message: "no mapping: add at least one [[out]] or [[in]] table".into(),
        });
    }
    let mut found = problems.found;
    if found.is_empty() {
        Ok(Mapping { ros2: side, routes })
    } else {
        found.sort_by_key(|p| p.line);
        Err(MappingError(found))
    }
}

/// The problems found in one file so far, in the order found.
struct Problems<'t> {
    text: &'t str,
    found: Vec<Problem>,
}

impl Problems<'_> {
    /// The line of a span of the file.
    fn at(&self, span: std::ops::Range<usize>) -> usize {
        line_of(self.text, span.start)
    }

    /// A problem at the line of `span`.
    fn bad(&mut self, span: std::ops::Range<usize>, message: String) {
        let line = self.at(span);
        self.found.push(Problem { line, message });
    }
}

/// `[ros2]`: each field given and valid replaces its default.
fn ros2_side(raw: Option<&RawRos2>, problems: &mut Problems) -> Ros2Side {
    let mut side = Ros2Side {
        domain_id: 0,
        node_name: DEFAULT_NODE_NAME.to_string(),
        namespace: DEFAULT_NAMESPACE.to_string(),
        interfaces: vec![IpAddr::from([127, 0, 0, 1])],
    };
    let Some(r) = raw else {
        return side;
    };
    if let Some(v) = r.domain_id.as_ref().and_then(|d| domain_id(d, problems)) {
        side.domain_id = v;
    }
    if let Some(v) = r.node_name.as_ref().and_then(|n| node_name(n, problems)) {
        side.node_name = v;
    }
    if let Some(v) = r.namespace.as_ref().and_then(|n| namespace(n, problems)) {
        side.namespace = v;
    }
    if let Some(v) = r.interfaces.as_ref().and_then(|l| interfaces(l, problems)) {
        side.interfaces = v;
    }
    side
}

fn domain_id(d: &Spanned<i64>, problems: &mut Problems) -> Option<u16> {
    match u16::try_from(*d.get_ref()) {
        Ok(v) if v <= 232 => Some(v),
        _ => {
            problems.bad(
                d.span(),
                format!(
                    "domain_id {}: must be in 0..=232 (ROS_DOMAIN_ID)",
                    d.get_ref()
                ),
            );
            None
        }
    }
}

fn node_name(n: &Spanned<String>, problems: &mut Problems) -> Option<String> {
    let name = n.get_ref();
    if name.contains('/') {
        problems.bad(n.span(), format!("node_name `{name}` must not contain `/`"));
    } else if let Err(e) = check_ros_tokens("node_name", name) {
        problems.bad(n.span(), e);
    } else {
        return Some(name.clone());
    }
    None
}

/// An absolute namespace without its trailing `/` (`/` itself stays).
fn namespace(n: &Spanned<String>, problems: &mut Problems) -> Option<String> {
    let ns = n.get_ref();
    if !ns.starts_with('/') {
        problems.bad(
            n.span(),
            format!("namespace `{ns}` must be absolute (start with `/`)"),
        );
    } else if let Err(e) = check_ros_tokens("namespace", ns) {
        problems.bad(n.span(), e);
    } else {
        let trimmed = ns.trim_end_matches('/');
        return Some(if trimmed.is_empty() { "/" } else { trimmed }.to_string());
    }
    None
}

/// The valid addresses of the list (none: keep the default), each bad one a problem.
fn interfaces(list: &Spanned<Vec<String>>, problems: &mut Problems) -> Option<Vec<IpAddr>> {
    let mut ips = Vec::new();
    for s in list.get_ref() {
        match s.parse::<IpAddr>() {
            Ok(ip) if ip.is_unspecified() => problems.bad(
                list.span(),
                format!("interface `{s}` is every interface; name the addresses DDS may use"),
            ),
            Ok(ip) => ips.push(ip),
            Err(_) => problems.bad(
                list.span(),
                format!("interface `{s}` is not an IP address (e.g. 127.0.0.1)"),
            ),
        }
    }
    if list.get_ref().is_empty() {
        problems.bad(
            list.span(),
            "interfaces is empty: name at least one address (127.0.0.1 = loopback only)".into(),
        );
    }
    (!ips.is_empty()).then_some(ips)
}

/// Every `[[out]]`, then every `[[in]]`, in file order; the ones with a problem are left out.
fn routes(raw: &RawFile, namespace: &str, problems: &mut Problems) -> Vec<Route> {
    let mut routes: Vec<Route> = Vec::new();
    for (direction, list) in [(Direction::Out, &raw.outs), (Direction::In, &raw.ins)] {
        for spanned in list {
            if let Some(route) = route(direction, spanned, namespace, &routes, problems) {
                routes.push(route);
            }
        }
    }
    routes
}

/// One route table checked against the topic table and the routes before it.
fn route(
    direction: Direction,
    spanned: &Spanned<RawRoute>,
    namespace: &str,
    earlier: &[Route],
    problems: &mut Problems,
) -> Option<Route> {
    let line = problems.at(spanned.span());
    let r = spanned.get_ref();
    let table = match direction {
        Direction::Out => "[[out]]",
        Direction::In => "[[in]]",
    };
    let ros_type = route_type(table, &r.ros_type, problems);
    let key = r.key.get_ref().clone();
    if key.starts_with("dropj/") || key.starts_with('/') {
        problems.bad(
            r.key.span(),
            format!(
                "key `{key}`: write it relative to dropj/<group>/ (e.g. \
                 `simulator/sim0/obs`); the group is the bridge's own (--group)"
            ),
        );
        return None;
    }
    let dropj = match dropj_topic(&key) {
        Ok(t) => Some(t),
        Err(e) => {
            problems.bad(r.key.span(), e);
            None
        }
    };
    let topic = topic_name(&r.topic, namespace, problems);
    let depth = depth(r.depth.as_ref(), problems);
    let model_size = model_size(r.model_size.as_ref(), direction, ros_type, problems);
    let twist = twist_scale(r, ros_type, problems);
    let (Some(ros_type), Some(dropj)) = (ros_type, dropj) else {
        return None;
    };
    if dropj.type_name != ros_type.dropj_type() {
        problems.bad(
            r.ros_type.span(),
            format!(
                "{table} `{key}` carries {} but the mapping says {}: the types must match \
                 (a geometry_msgs/msg/Twist stands for a dropj_msgs/msg/CarAction)",
                dropj.type_name,
                ros_type.ros_name()
            ),
        );
        return None;
    }
    if depth.is_some() && dropj.reliability == Reliability::MayDrop {
        problems.bad(
            r.depth.as_ref().map_or(r.key.span(), |d| d.span()),
            format!(
                "depth: `{key}` may drop (best effort, keep last 1); a depth applies to \
                 topics that must not lose"
            ),
        );
    }
    check_unique_topic(&topic, r.topic.span(), earlier, problems);
    Some(Route {
        direction,
        key,
        topic,
        ros_type,
        dropj,
        qos: Qos::for_rule(dropj.reliability, depth),
        model_size,
        twist,
        line,
    })
}

/// A ROS 2 topic has one route: a second one is a problem.
fn check_unique_topic(
    topic: &str,
    span: std::ops::Range<usize>,
    earlier: &[Route],
    problems: &mut Problems,
) {
    if let Some(first) = earlier.iter().find(|e| e.topic == topic) {
        problems.bad(
            span,
            format!(
                "topic `{topic}` is mapped twice (first on line {}); one ROS 2 topic \
                 has one route (in both directions the bridge would hear itself)",
                first.line
            ),
        );
    }
}

/// The route's ROS 2 type, or a problem naming the types the bridge carries.
fn route_type(table: &str, name: &Spanned<String>, problems: &mut Problems) -> Option<RosType> {
    let ros_type = RosType::from_ros_name(name.get_ref());
    if ros_type.is_none() {
        let names: Vec<&str> = RosType::ALL.iter().map(|t| t.ros_name()).collect();
        problems.bad(
            name.span(),
            format!(
                "{table} type `{}` is not a type the bridge carries; known: {}",
                name.get_ref(),
                names.join(", ")
            ),
        );
    }
    ros_type
}

/// The fully-qualified topic name (a relative one lives under `namespace`), checked.
fn topic_name(topic: &Spanned<String>, namespace: &str, problems: &mut Problems) -> String {
    let topic_raw = topic.get_ref();
    let full = if topic_raw.starts_with('/') {
        topic_raw.clone()
    } else if namespace == "/" {
        format!("/{topic_raw}")
    } else {
        format!("{namespace}/{topic_raw}")
    };
    if let Err(e) = check_ros_tokens("topic", &full) {
        problems.bad(topic.span(), e);
    }
    full
}

fn depth(depth: Option<&Spanned<i64>>, problems: &mut Problems) -> Option<usize> {
    match depth {
        Some(d) if *d.get_ref() < 1 || *d.get_ref() > 100_000 => {
            problems.bad(
                d.span(),
                format!("depth {}: must be in 1..=100000", d.get_ref()),
            );
            None
        }
        Some(d) => Some(*d.get_ref() as usize),
        None => None,
    }
}

/// `model_size`: only of incoming images, in 1..=4096.
fn model_size(
    size: Option<&Spanned<i64>>,
    direction: Direction,
    ros_type: Option<RosType>,
    problems: &mut Problems,
) -> Option<usize> {
    let s = size?;
    let problem = if direction == Direction::Out {
        "model_size applies to incoming images ([[in]]) only".to_string()
    } else if ros_type != Some(RosType::Image) {
        "model_size applies to sensor_msgs/msg/Image only".to_string()
    } else if !(1..=4096).contains(s.get_ref()) {
        format!("model_size {}: must be in 1..=4096", s.get_ref())
    } else {
        return Some(*s.get_ref() as usize);
    };
    problems.bad(s.span(), problem);
    None
}

/// The Twist scales given (only for a `geometry_msgs/msg/Twist`, positive), else the defaults.
fn twist_scale(r: &RawRoute, ros_type: Option<RosType>, problems: &mut Problems) -> TwistScale {
    let mut twist = TwistScale::default();
    for (v, slot, name) in [
        (&r.twist_max_speed, &mut twist.max_speed, "twist_max_speed"),
        (
            &r.twist_max_yaw_rate,
            &mut twist.max_yaw_rate,
            "twist_max_yaw_rate",
        ),
    ] {
        let Some(v) = v else { continue };
        if ros_type != Some(RosType::Twist) {
            problems.bad(
                v.span(),
                format!("{name} applies to geometry_msgs/msg/Twist only"),
            );
        } else if !(v.get_ref().is_finite() && *v.get_ref() > 0.0) {
            problems.bad(
                v.span(),
                format!("{name} {}: must be a positive number", v.get_ref()),
            );
        } else {
            *slot = *v.get_ref();
        }
    }
    twist
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[ros2]
domain_id = 7
node_name = "bridge"
namespace = "/car"

[[out]]
key = "simulator/sim0/obs"
topic = "image"
type = "sensor_msgs/msg/Image"

[[out]]
key = "simulator/sim0/episode"
topic = "/episode"
type = "dropj_msgs/msg/EpisodeEvent"
depth = 16

[[in]]
topic = "cmd_vel"
type = "geometry_msgs/msg/Twist"
key = "simulator/sim0/action"
twist_max_speed = 2.0
"#;

    #[test]
    fn a_good_file_gives_routes_with_the_topic_rules_qos() {
        let m = parse(GOOD).expect("valid");
        assert_eq!(m.ros2.domain_id, 7);
        assert_eq!(m.ros2.namespace, "/car");
        assert_eq!(m.ros2.interfaces, vec![IpAddr::from([127, 0, 0, 1])]);
        assert_eq!(m.routes.len(), 3);
        let obs = &m.routes[0];
        assert_eq!(obs.topic, "/car/image");
        assert_eq!(obs.dds_topic(), "rt/car/image");
        assert_eq!(obs.dropj_key("g"), "dropj/g/simulator/sim0/obs");
        assert_eq!(
            obs.qos,
            Qos {
                reliable: false,
                history: History::KeepLast(1)
            }
        );
        assert_eq!(obs.line, 7);
        let ep = &m.routes[1];
        assert_eq!(ep.key, "simulator/sim0/episode");
        assert_eq!(ep.topic, "/episode");
        assert_eq!(
            ep.qos,
            Qos {
                reliable: true,
                history: History::KeepLast(16)
            }
        );
        let cmd = &m.routes[2];
        assert_eq!(cmd.direction, Direction::In);
        assert_eq!(cmd.ros_type, RosType::Twist);
        assert_eq!(
            cmd.qos,
            Qos {
                reliable: true,
                history: History::KeepAll
            }
        );
        assert_eq!(cmd.twist.max_speed, 2.0);
    }

    #[test]
    fn dds_type_names_are_as_ros2_writes_them() {
        assert_eq!(
            RosType::Image.dds_type_name(),
            "sensor_msgs::msg::dds_::Image_"
        );
        assert_eq!(
            RosType::CarAction.dds_type_name(),
            "dropj_msgs::msg::dds_::CarAction_"
        );
        assert_eq!(
            RosType::from_ros_name("geometry_msgs/Twist"),
            Some(RosType::Twist)
        );
        assert_eq!(RosType::from_ros_name("std_msgs/msg/String"), None);
    }

    #[test]
    fn every_problem_is_reported_with_its_line() {
        let text = r#"[ros2]
domain_id = 300
interfaces = ["0.0.0.0", "eth0"]

[[out]]
key = "simulator/sim0/obs"
topic = "image"
type = "std_msgs/msg/String"

[[out]]
key = "simulator/sim0/telemetry"
topic = "image"
type = "sensor_msgs/msg/Image"

[[in]]
key = "nosuch/x/y"
topic = "9bad"
type = "dropj_msgs/msg/CarAction"
depth = 0
"#;
        let err = parse(text).expect_err("invalid");
        let lines: Vec<usize> = err.0.iter().map(|p| p.line).collect();
        let text_of = |l: usize| {
            err.0
                .iter()
                .filter(|p| p.line == l)
                .map(|p| p.message.clone())
                .collect::<Vec<_>>()
                .join(" | ")
        };
        assert!(text_of(2).contains("0..=232"), "{err}");
        assert!(text_of(3).contains("every interface"), "{err}");
        assert!(text_of(3).contains("`eth0` is not an IP"), "{err}");
        assert!(
            text_of(8).contains("not a type the bridge carries"),
            "{err}"
        );
        assert!(
            text_of(13).contains("carries dropj_msgs/msg/CarTelemetry"),
            "{err}"
        );
        assert!(
            text_of(16).contains("unknown service kind `nosuch`"),
            "{err}"
        );
        assert!(text_of(17).contains("ROS 2 names"), "{err}");
        assert!(text_of(19).contains("depth 0"), "{err}");
        assert!(lines.windows(2).all(|w| w[0] <= w[1]));
    }

    #[test]
    fn schema_errors_have_lines_and_an_empty_file_is_refused() {
        let err = parse("[[out]]\nkey = 3\ntopic = \"a\"\ntype = \"x\"\n").expect_err("bad");
        assert_eq!(err.0[0].line, 2, "{err}");
        let err = parse("[[out]]\nkey = \"a/b/c\"\ntopic = \"a\"\ntype = \"x\"\nextra = 1\n")
            .expect_err("bad");
        assert!(err.0[0].message.contains("extra"), "{err}");
        let err = parse("[ros2]\ndomain_id = 1\n").expect_err("empty");
        assert!(err.0[0].message.contains("no mapping"), "{err}");
    }

    #[test]
    fn twist_stands_for_car_action_and_model_size_for_incoming_images() {
        let ok = "[[in]]\nkey = \"simulator/robot/obs\"\ntopic = \"camera\"\ntype = \"sensor_msgs/msg/Image\"\nmodel_size = 84\n\n[[out]]\nkey = \"simulator/robot/action\"\ntopic = \"cmd_vel\"\ntype = \"geometry_msgs/msg/Twist\"\n";
        let m = parse(ok).expect("valid");
        assert_eq!(m.routes[0].direction, Direction::Out);
        assert_eq!(m.routes[1].model_size, Some(84));
        let bad = "[[out]]\nkey = \"simulator/robot/obs\"\ntopic = \"camera\"\ntype = \"geometry_msgs/msg/Twist\"\nmodel_size = 84\n";
        let err = parse(bad).expect_err("bad");
        assert!(err.to_string().contains("incoming images"), "{err}");
        assert!(err.to_string().contains("the types must match"), "{err}");
    }

    #[test]
    fn the_deploy_mappings_are_valid() {
        for name in ["ros2-sim.toml", "ros2-robot.toml"] {
            let path = format!("{}/../../deploy/{name}", env!("CARGO_MANIFEST_DIR"));
            let text = std::fs::read_to_string(&path).expect("deploy mapping exists");
            if let Err(e) = parse(&text) {
                panic!("{path}: {e}");
            }
        }
    }
}
