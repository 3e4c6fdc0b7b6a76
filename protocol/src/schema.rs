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
    let msg = crate::decode::<M>(bytes)?;
    // JSON written by serde keeps the fields in declaration order (the `.msg` order); read back
    // into `Ordered`, which keeps it too (serde_json's own Value sorts keys).
    let ordered = serde_json::to_string(&msg)
        .ok()
        .and_then(|json| serde_json::from_str::<Ordered>(&json).ok());
    Ok(match ordered {
        Some(value) => {
            let mut out = String::new();
            write_yaml(&mut out, &value, 0);
            out.trim_end().to_string()
        }
        // Every protocol type serialises to JSON; keep a readable fallback all the same.
        None => format!("{msg:#?}"),
    })
}

/// Arrays longer than this are shown by their first elements and their length (frames hold
/// tens of thousands of bytes).
const SHOWN_ITEMS: usize = 16;

/// A decoded message as a tree whose objects keep their fields in order.
enum Ordered {
    Scalar(String),
    Array(Vec<Ordered>),
    Object(Vec<(String, Ordered)>),
}

impl<'de> serde::Deserialize<'de> for Ordered {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = Ordered;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON value")
            }
            fn visit_bool<E>(self, v: bool) -> Result<Ordered, E> {
                Ok(Ordered::Scalar(v.to_string()))
            }
            fn visit_i64<E>(self, v: i64) -> Result<Ordered, E> {
                Ok(Ordered::Scalar(v.to_string()))
            }
            fn visit_u64<E>(self, v: u64) -> Result<Ordered, E> {
                Ok(Ordered::Scalar(v.to_string()))
            }
            fn visit_f64<E>(self, v: f64) -> Result<Ordered, E> {
                Ok(Ordered::Scalar(format!("{v:?}")))
            }
            fn visit_str<E>(self, v: &str) -> Result<Ordered, E> {
                Ok(Ordered::Scalar(format!("{v:?}")))
            }
            fn visit_unit<E>(self) -> Result<Ordered, E> {
                Ok(Ordered::Scalar("null".into()))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut a: A,
            ) -> Result<Ordered, A::Error> {
                let mut items = Vec::new();
                while let Some(item) = a.next_element()? {
                    items.push(item);
                }
                Ok(Ordered::Array(items))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut a: A,
            ) -> Result<Ordered, A::Error> {
                let mut fields = Vec::new();
                while let Some((k, v)) = a.next_entry::<String, Ordered>()? {
                    fields.push((k, v));
                }
                Ok(Ordered::Object(fields))
            }
        }
        d.deserialize_any(Visit)
    }
}

/// The message as `ros2 topic echo` shows one: `field: value` lines in YAML, nested fields
/// indented, long arrays cut to their first [`SHOWN_ITEMS`] elements and their length.
fn write_yaml(out: &mut String, value: &Ordered, indent: usize) {
    let pad = "  ".repeat(indent);
    match value {
        Ordered::Object(fields) => {
            for (name, field) in fields {
                match field {
                    Ordered::Object(inner) if !inner.is_empty() => {
                        out.push_str(&format!("{pad}{name}:\n"));
                        write_yaml(out, field, indent + 1);
                    }
                    _ => out.push_str(&format!("{pad}{name}: {}\n", inline(field))),
                }
            }
        }
        other => out.push_str(&format!("{pad}{}\n", inline(other))),
    }
}

fn inline(value: &Ordered) -> String {
    match value {
        Ordered::Scalar(text) => text.clone(),
        Ordered::Array(items) => {
            let shown: Vec<String> = items.iter().take(SHOWN_ITEMS).map(inline).collect();
            if items.len() > SHOWN_ITEMS {
                format!("[{}, ...] ({} items)", shown.join(", "), items.len())
            } else {
                format!("[{}]", shown.join(", "))
            }
        }
        Ordered::Object(fields) => {
            let shown: Vec<String> = fields
                .iter()
                .map(|(k, v)| format!("{k}: {}", inline(v)))
                .collect();
            format!("{{{}}}", shown.join(", "))
        }
    }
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
            $crate::msg::world_model::WmModelVersion,
            $crate::msg::feedback::LabelSegment,
            $crate::msg::feedback::FeedbackLabel,
            $crate::msg::feedback::LabelsRequest,
            $crate::msg::feedback::LabelBatch,
            $crate::msg::reward::RewardModelVersion,
            $crate::msg::reward::LabelRecheck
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::sim::CarAction;

    #[test]
    fn echo_shows_fields_not_debug_output() {
        let bytes = crate::encode(&CarAction {
            steer: -1.0,
            gas: 1.0,
            brake: 0.0,
        })
        .expect("encode");
        let text = describe::<CarAction>(&bytes).expect("describe");
        assert_eq!(text, "steer: -1.0\ngas: 1.0\nbrake: 0.0");
    }

    #[test]
    fn long_arrays_are_cut_with_their_length() {
        let json = r#"{"header": {"frame_id": "car"}, "data": [7, 7, 7, 7, 7, 7, 7, 7, 7, 7,
            7, 7, 7, 7, 7, 7, 7, 7, 7, 7]}"#;
        let v: Ordered = serde_json::from_str(json).expect("json");
        let mut out = String::new();
        write_yaml(&mut out, &v, 0);
        assert!(out.contains("header:\n  frame_id: \"car\""), "{out}");
        assert!(
            out.contains("data: [7, 7,") && out.contains("...] (20 items)"),
            "{out}"
        );
    }
}
