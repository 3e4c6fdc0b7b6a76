//! The registry of every message type (name → full `.msg` schema text, for MCAP `ros2msg`
//! channels and `dropj echo`) and a small parser of `.msg` texts, used by the drift test that
//! keeps each text in step with its Rust type.

use crate::Message;

/// The separator ROS 2 puts between a message definition and its dependencies.
pub const SCHEMA_SEPARATOR: &str =
    "================================================================================";

/// Composes the full schema text: `definition`, then `SEPARATOR\nMSG: <name>\n<text>` per
/// dependency.
pub fn compose_schema_text(definition: &str, deps: &[(&str, &str)]) -> String {
    let mut out = definition.trim_end().to_string();
    out.push('\n');
    for (name, text) in deps {
        out.push_str(SCHEMA_SEPARATOR);
        out.push('\n');
        // rosbag2 writes `MSG: pkg/Type` without the `/msg/` part.
        out.push_str("MSG: ");
        out.push_str(&name.replacen("/msg/", "/", 1));
        out.push('\n');
        out.push_str(text.trim_end());
        out.push('\n');
    }
    out
}

/// One registered message type.
#[derive(Debug, Clone)]
pub struct SchemaEntry {
    /// ROS 2 type name.
    pub type_name: &'static str,
    /// The type's own definition.
    pub definition: &'static str,
    /// Full schema text (with dependencies).
    pub schema_text: String,
    /// Decodes CDR bytes of this type and formats the message for people (`dropj echo`).
    pub describe: fn(&[u8]) -> Result<String, crate::DecodeError>,
}

fn describe<M: Message + std::fmt::Debug>(bytes: &[u8]) -> Result<String, crate::DecodeError> {
    crate::decode::<M>(bytes).map(|m| format!("{m:#?}"))
}

fn entry<M: Message + std::fmt::Debug>() -> SchemaEntry {
    SchemaEntry {
        type_name: M::TYPE_NAME,
        definition: M::DEFINITION,
        schema_text: M::schema_text(),
        describe: describe::<M>,
    }
}

/// Calls `$callback!(T1, T2, …)` with every message type of the protocol: the one list of all
/// types. **Add each new message type here** (the registry, MCAP schemas, `dropj echo` and the
/// drift test all read this list).
#[macro_export]
macro_rules! all_messages {
    ($callback:ident) => {
        $callback!(
            $crate::msg::std_msgs::Time,
            $crate::msg::std_msgs::Header,
            $crate::msg::std_msgs::Image,
            $crate::msg::sim::CarAction,
            $crate::msg::sim::CarTelemetry,
            $crate::msg::sim::EpisodeEvent,
            $crate::msg::sim::SimReset,
            $crate::msg::sim::SimResetReply,
            $crate::msg::sim::SimStep,
            $crate::msg::sim::SimStepReply,
            $crate::msg::diag::Ping,
            $crate::msg::diag::ServiceStatus,
            $crate::msg::recorder::RecorderCommand,
            $crate::msg::recorder::RecorderState,
            $crate::msg::world_model::WmEncode,
            $crate::msg::world_model::WmEncodeReply,
            $crate::msg::world_model::WmDecode,
            $crate::msg::world_model::WmDecodeReply,
            $crate::msg::world_model::WmDreamReset,
            $crate::msg::world_model::WmDreamStep,
            $crate::msg::world_model::WmDreamState,
            $crate::msg::world_model::WmModelVersion
        )
    };
}

/// Every message type of the protocol (see [`all_messages!`]).
pub fn registry() -> Vec<SchemaEntry> {
    macro_rules! entries {
        ($($t:ty),* $(,)?) => { vec![$(entry::<$t>()),*] };
    }
    crate::all_messages!(entries)
}

/// Looks a type up by its ROS 2 name (`pkg/msg/Type`, or `pkg/Type`).
pub fn lookup(type_name: &str) -> Option<SchemaEntry> {
    registry()
        .into_iter()
        .find(|e| e.type_name == type_name || e.type_name.replacen("/msg/", "/", 1) == type_name)
}

/// One field of a `.msg` definition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MsgField {
    /// Field type as written (`float32`, `uint8[]`, `std_msgs/Header`, `float32[3]`).
    pub ty: String,
    /// Field name.
    pub name: String,
}

/// Parses the fields of a `.msg` text: skips comments, blank lines and constants (`TYPE NAME=V`).
pub fn parse_msg_fields(text: &str) -> Result<Vec<MsgField>, String> {
    let mut fields = Vec::new();
    for (idx, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let mut parts = line.split_whitespace();
        let (Some(ty), Some(name)) = (parts.next(), parts.next()) else {
            return Err(format!(
                "line {}: expected `TYPE NAME`, got `{raw}`",
                idx + 1
            ));
        };
        if name.contains('=') || parts.next().is_some_and(|p| p.starts_with('=')) {
            continue; // a constant
        }
        fields.push(MsgField {
            ty: ty.to_string(),
            name: name.to_string(),
        });
    }
    Ok(fields)
}
