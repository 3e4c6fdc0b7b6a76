//! Drift test: every registered message type's `.msg` text has the same fields, in the same
//! order, with matching types, as its Rust struct (traced with `serde-reflection`). The `.msg`
//! texts are the MCAP/ROS 2 schemas, so a mismatch would make recordings unreadable by ROS tools.

use dropj_protocol::Message;
use dropj_protocol::schema::{MsgField, parse_msg_fields, registry};
use serde_reflection::{ContainerFormat, Format, Registry, Tracer, TracerConfig};

fn trace_all() -> Registry {
    let mut tracer = Tracer::new(TracerConfig::default());
    macro_rules! trace {
        ($($t:ty),* $(,)?) => { $( tracer.trace_simple_type::<$t>().expect(stringify!($t)); )* };
    }
    dropj_protocol::all_messages!(trace);
    tracer.registry().expect("registry")
}

/// The serde format a ROS field type must have.
fn ros_to_format(ty: &str) -> Result<Format, String> {
    if let Some(inner) = ty.strip_suffix("[]") {
        if inner == "uint8" || inner == "byte" {
            return Ok(Format::Bytes);
        }
        return Ok(Format::Seq(Box::new(ros_to_format(inner)?)));
    }
    if let Some((inner, n)) = ty.strip_suffix(']').and_then(|t| t.split_once('[')) {
        let size: usize = n.parse().map_err(|_| format!("bad array size in `{ty}`"))?;
        return Ok(Format::TupleArray {
            content: Box::new(ros_to_format(inner)?),
            size,
        });
    }
    Ok(match ty {
        "bool" => Format::Bool,
        "int8" => Format::I8,
        "uint8" | "byte" | "char" => Format::U8,
        "int16" => Format::I16,
        "uint16" => Format::U16,
        "int32" => Format::I32,
        "uint32" => Format::U32,
        "int64" => Format::I64,
        "uint64" => Format::U64,
        "float32" => Format::F32,
        "float64" => Format::F64,
        "string" => Format::Str,
        other => Format::TypeName(other.rsplit('/').next().unwrap_or(other).to_string()),
    })
}

fn same(a: &Format, b: &Format) -> bool {
    match (a, b) {
        (Format::Bytes, Format::Seq(x)) | (Format::Seq(x), Format::Bytes) => **x == Format::U8,
        (Format::Seq(x), Format::Seq(y)) => same(x, y),
        _ => a == b,
    }
}

#[test]
fn msg_texts_match_rust_types() {
    let traced = trace_all();
    let mut problems = Vec::new();
    for entry in registry() {
        let short = entry
            .type_name
            .rsplit('/')
            .next()
            .unwrap_or(entry.type_name);
        let Some(ContainerFormat::Struct(rust_fields)) = traced.get(short) else {
            problems.push(format!(
                "{}: Rust struct `{short}` not traced",
                entry.type_name
            ));
            continue;
        };
        let msg_fields: Vec<MsgField> = match parse_msg_fields(entry.definition) {
            Ok(f) => f,
            Err(e) => {
                problems.push(format!("{}: {e}", entry.type_name));
                continue;
            }
        };
        if msg_fields.len() != rust_fields.len() {
            problems.push(format!(
                "{}: .msg has {} fields, Rust struct has {}",
                entry.type_name,
                msg_fields.len(),
                rust_fields.len()
            ));
        }
        for (i, (m, r)) in msg_fields.iter().zip(rust_fields).enumerate() {
            if m.name != r.name {
                problems.push(format!(
                    "{} field {i}: .msg `{}`, Rust `{}`",
                    entry.type_name, m.name, r.name
                ));
            }
            match ros_to_format(&m.ty) {
                Ok(f) if same(&f, &r.value) => {}
                Ok(f) => problems.push(format!(
                    "{} field `{}`: .msg `{}` ({f:?}) vs Rust {:?}",
                    entry.type_name, m.name, m.ty, r.value
                )),
                Err(e) => problems.push(format!("{}: {e}", entry.type_name)),
            }
        }
    }
    assert!(
        problems.is_empty(),
        "drift between .msg texts and Rust types:\n{}",
        problems.join("\n")
    );
}

#[test]
fn schema_text_lists_dependencies_once_in_ros2_style() {
    let text = dropj_protocol::msg::Image::schema_text();
    assert!(text.starts_with("std_msgs/Header header\n"));
    assert!(text.contains("\nMSG: std_msgs/Header\n"), "{text}");
    assert!(text.contains("\nMSG: builtin_interfaces/Time\n"), "{text}");
    assert_eq!(text.matches("MSG: builtin_interfaces/Time").count(), 1);
}

#[test]
fn every_ros_type_used_in_a_msg_is_registered() {
    let names: Vec<String> = registry()
        .iter()
        .map(|e| e.type_name.replacen("/msg/", "/", 1))
        .collect();
    for entry in registry() {
        for f in parse_msg_fields(entry.definition).expect("parse") {
            let base = f.ty.split('[').next().unwrap_or(&f.ty).to_string();
            if ros_to_format(&base).is_ok_and(|fm| matches!(fm, Format::TypeName(_))) {
                let full = if base.contains('/') {
                    base.clone()
                } else {
                    format!("dropj_msgs/{base}")
                };
                assert!(
                    names.contains(&full),
                    "{}: field type `{}` is not registered",
                    entry.type_name,
                    f.ty
                );
            }
        }
    }
}
