//! Golden bytes: every protocol type encodes to exactly the CDR bytes that an independent
//! serializer (Python `rosbags`, see `tests/golden/make_golden.py`) writes for the same value, and
//! decodes back to the same value. The values live in `tests/golden/values.json`, shared by both
//! sides; every type of `all_messages!` must have one.

use dropj_protocol::{Message, decode, encode};

fn golden_dir() -> String {
    format!("{}/tests/golden", env!("CARGO_MANIFEST_DIR"))
}

fn hex(name: &str) -> Option<Vec<u8>> {
    let text = std::fs::read_to_string(format!("{}/{name}.hex", golden_dir())).ok()?;
    let text = text.trim();
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).ok())
        .collect()
}

/// Checks one type: JSON value → Rust value → CDR == rosbags' CDR, and decode(rosbags' CDR) ==
/// the value (compared through its re-encoding, so types need no PartialEq).
fn check<M: Message>(values: &serde_json::Value, problems: &mut Vec<String>) {
    let short = M::TYPE_NAME.rsplit('/').next().unwrap_or(M::TYPE_NAME);
    let Some(json) = values.get(M::TYPE_NAME) else {
        problems.push(format!(
            "{}: no value in values.json (extend make_golden.py)",
            M::TYPE_NAME
        ));
        return;
    };
    let value: M = match serde_json::from_value(json.clone()) {
        Ok(v) => v,
        Err(e) => {
            problems.push(format!(
                "{}: values.json entry does not fit the Rust type: {e}",
                M::TYPE_NAME
            ));
            return;
        }
    };
    let Some(expected) = hex(short) else {
        problems.push(format!(
            "{}: no {short}.hex (run make golden)",
            M::TYPE_NAME
        ));
        return;
    };
    let ours = encode(&value).expect("encode");
    if ours != expected {
        problems.push(format!(
            "{}: our CDR bytes differ from rosbags'\n ours:    {ours:02x?}\n rosbags: {expected:02x?}",
            M::TYPE_NAME
        ));
        return;
    }
    match decode::<M>(&expected) {
        Ok(back) if encode(&back).expect("re-encode") == expected => {}
        Ok(_) => problems.push(format!(
            "{}: decode of golden bytes lost information",
            M::TYPE_NAME
        )),
        Err(e) => problems.push(format!("{}: cannot decode golden bytes: {e}", M::TYPE_NAME)),
    }
}

#[test]
fn every_type_matches_rosbags_bytes() {
    let path = format!("{}/values.json", golden_dir());
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let values: serde_json::Value = serde_json::from_str(&text).expect("values.json");
    let mut problems = Vec::new();
    macro_rules! check_all {
        ($($t:ty),* $(,)?) => { $( check::<$t>(&values, &mut problems); )* };
    }
    dropj_protocol::all_messages!(check_all);
    assert!(
        problems.is_empty(),
        "golden mismatches:\n{}",
        problems.join("\n")
    );
}
