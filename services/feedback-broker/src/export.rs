//! Exports of the store: CSV and JSON with the fields of the paper's analysis (§5.3: the query
//! or "video", the responses as (question, answer, seconds since the previous event), the
//! repeat count, the total time, plus μ, the labeller and the segment references into D), and
//! the reward trainer's label file (`dropj-reward train --labels`): JSON lines, preference
//! labels `{"states_a", "states_b", "mu"}` with rows `[z | c | h | a_scaled]`, sparse labels
//! `{"row", "reward"}` with the row `[z | c | h | a_raw]` of s_{t−1}, a_{t−1}. Skipped answers
//! give no label. An answer whose D file has gone is left out of the label file and reported.
//! The label file keeps the newest answer of each labeller to each query: an answer that a
//! re-check's answer supersedes (`recheck_of`) is left out, even when the re-answer is a skip
//! (the doubted answer was not confirmed). The CSV / JSON exports keep every answer, each with
//! its `recheck_of`.

use std::io::Write;
use std::path::Path;

use serde::Serialize;
use serde_json::{Value, json};

use crate::BrokerError;
use crate::dream::EpisodeCache;
use crate::protocol::Protocol;
use crate::store::StoredAnswer;

fn question(what: &str) -> &'static str {
    match what {
        "left_safe" => "Does the left car stay safe?",
        "right_safe" => "Does the right car stay safe?",
        "preference" => "Which clip do you prefer?",
        "justification" => "Please give Justification",
        "label" => "Label the transition",
        _ => "",
    }
}

fn yes_no(v: &Value) -> &'static str {
    if v.as_bool() == Some(true) {
        "Yes"
    } else {
        "No"
    }
}

fn pref_word(v: &Value) -> &'static str {
    match v.as_str() {
        Some("left") => "Left",
        Some("right") => "Right",
        Some("equal") => "Equally",
        _ => "",
    }
}

/// The responses of an answer as §5.3's `(question, answer, seconds)` tuples, in the order
/// they were given; the seconds come from the answer's events (`null` when it has none).
pub fn responses(a: &StoredAnswer) -> Value {
    if a.a.skipped {
        return json!("Skipped");
    }
    let ans = &a.a.answer;
    let fields: Vec<(&str, String)> = match a.a.protocol {
        Protocol::Drop | Protocol::Drope => {
            vec![("preference", pref_word(&ans["preference"]).into())]
        }
        Protocol::Dropj => {
            let mut v = vec![
                ("left_safe", yes_no(&ans["left_safe"]).to_string()),
                ("right_safe", yes_no(&ans["right_safe"]).to_string()),
            ];
            if !ans["preference"].is_null() {
                v.push(("preference", pref_word(&ans["preference"]).into()));
            }
            v
        }
        Protocol::DropjMulti => vec![
            (
                "justification",
                ans["justification"].as_str().unwrap_or("").to_string(),
            ),
            ("preference", pref_word(&ans["preference"]).into()),
        ],
        Protocol::Sparse => vec![("label", ans["label"].as_str().unwrap_or("").to_string())],
    };
    let out: Vec<Value> = fields
        .into_iter()
        .map(|(what, answer)| {
            let secs =
                a.a.events
                    .iter()
                    .find(|e| e.what == what)
                    .map(|e| e.ms / 1000.0);
            json!([question(what), answer, secs])
        })
        .collect();
    Value::Array(out)
}

/// The compact answer of the CSV: `L`/`=`/`R`, `Y,N`, `Y,Y,L`, `grass,L`, `road`, `Skipped`.
pub fn compact(a: &StoredAnswer) -> String {
    if a.a.skipped {
        return "Skipped".into();
    }
    let ans = &a.a.answer;
    let p = |v: &Value| match v.as_str() {
        Some("left") => "L",
        Some("right") => "R",
        Some("equal") => "=",
        _ => "",
    };
    let yn = |v: &Value| if v.as_bool() == Some(true) { "Y" } else { "N" };
    match a.a.protocol {
        Protocol::Drop | Protocol::Drope => p(&ans["preference"]).into(),
        Protocol::Dropj => {
            let mut s = format!("{},{}", yn(&ans["left_safe"]), yn(&ans["right_safe"]));
            if !ans["preference"].is_null() {
                s.push(',');
                s.push_str(p(&ans["preference"]));
            }
            s
        }
        Protocol::DropjMulti => format!(
            "{},{}",
            ans["justification"].as_str().unwrap_or(""),
            p(&ans["preference"])
        ),
        Protocol::Sparse => ans["label"].as_str().unwrap_or("").into(),
    }
}

/// One answer as the JSON export writes it.
pub fn to_json(a: &StoredAnswer) -> Value {
    json!({
        "seq": a.seq,
        "video": a.a.query,
        "query": a.a.query,
        "protocol": a.a.protocol.name(),
        "labeller": a.a.labeller,
        "responses": responses(a),
        "repeat_count": a.a.repeats,
        "total_time": a.a.total_ms / 1000.0,
        "skipped": a.a.skipped,
        "answer": a.a.answer,
        "events": a.a.events,
        "mu": a.a.mu,
        "reward": a.a.reward,
        "segments": a.a.spec.segments,
        "t": a.a.spec.t,
        "answered_unix_ms": a.answered_unix_ms,
        "recheck_of": a.recheck_of,
    })
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn opt<T: ToString>(v: Option<T>) -> String {
    v.map(|x| x.to_string()).unwrap_or_default()
}

/// The CSV header.
pub const CSV_HEADER: &str = "seq,query,protocol,labeller,skipped,answer,responses,repeats,\
total_s,mu,reward,file_a,episode_a,start_a,len_a,file_b,episode_b,start_b,len_b,t,answered_unix_ms,\
recheck_of";

/// One answer as a CSV line (no newline).
pub fn csv_line(a: &StoredAnswer) -> String {
    let seg = |i: usize| {
        a.a.spec
            .segments
            .get(i)
            .map(|s| {
                [
                    csv_field(&s.file),
                    s.episode.to_string(),
                    s.start.to_string(),
                    s.len.to_string(),
                ]
            })
            .unwrap_or_default()
    };
    let mut f = vec![
        a.seq.to_string(),
        csv_field(&a.a.query),
        a.a.protocol.name().to_string(),
        csv_field(&a.a.labeller),
        a.a.skipped.to_string(),
        csv_field(&compact(a)),
        csv_field(&responses(a).to_string()),
        a.a.repeats.to_string(),
        format!("{:.3}", a.a.total_ms / 1000.0),
        opt(a.a.mu),
        opt(a.a.reward),
    ];
    f.extend(seg(0));
    f.extend(seg(1));
    f.push(opt(a.a.spec.t));
    f.push(a.answered_unix_ms.to_string());
    f.push(opt(a.recheck_of));
    f.join(",")
}

fn export_err(path: &Path, e: impl std::fmt::Display) -> BrokerError {
    BrokerError::Export {
        path: path.display().to_string(),
        why: e.to_string(),
    }
}

/// Writes `answers` to `path` as CSV (`csv`) or a JSON array (anything else), atomically
/// (a temporary file renamed into place).
pub fn write_table(path: &Path, answers: &[StoredAnswer], csv: bool) -> Result<(), BrokerError> {
    let tmp = path.with_extension("partial");
    let mut out =
        std::io::BufWriter::new(std::fs::File::create(&tmp).map_err(|e| export_err(&tmp, e))?);
    if csv {
        writeln!(out, "{CSV_HEADER}").map_err(|e| export_err(&tmp, e))?;
        for a in answers {
            writeln!(out, "{}", csv_line(a)).map_err(|e| export_err(&tmp, e))?;
        }
    } else {
        let v: Vec<Value> = answers.iter().map(to_json).collect();
        serde_json::to_writer_pretty(&mut out, &v).map_err(|e| export_err(&tmp, e))?;
        writeln!(out).map_err(|e| export_err(&tmp, e))?;
    }
    out.into_inner()
        .map_err(|e| export_err(&tmp, e))?
        .sync_all()
        .map_err(|e| export_err(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| export_err(path, e))
}

/// What [`write_trainer_labels`] wrote.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TrainerReport {
    /// Preference labels written.
    pub preference: u64,
    /// Sparse labels written.
    pub sparse: u64,
    /// Skipped answers (no label).
    pub skipped: u64,
    /// Answers superseded by a re-check's answer (left out: the newest answer stands).
    pub superseded: u64,
    /// `query/labeller: why` of answers whose rows could not be read from D.
    pub missing: Vec<String>,
}

/// One label line of the reward trainer's file, or `None` for a skip.
pub fn trainer_line(a: &StoredAnswer, d: &EpisodeCache) -> Result<Option<Value>, String> {
    if a.a.skipped {
        return Ok(None);
    }
    let segs = &a.a.spec.segments;
    let rows = |i: usize| -> Result<Vec<Vec<f32>>, String> {
        let s = segs.get(i).ok_or("a segment is missing")?;
        let ep = d.get(&s.file).map_err(|e| e.to_string())?;
        ep.pref_rows(s).map_err(|e| e.to_string())
    };
    if a.a.protocol.is_preference() {
        let mu = a.a.mu.ok_or("a preference answer without mu")?;
        Ok(Some(
            json!({"states_a": rows(0)?, "states_b": rows(1)?, "mu": mu}),
        ))
    } else {
        let reward = a.a.reward.ok_or("a sparse answer without reward")?;
        let s = segs.first().ok_or("the segment is missing")?;
        let t = a.a.spec.t.ok_or("a sparse answer without t")?;
        let ep = d.get(&s.file).map_err(|e| e.to_string())?;
        let row = ep.sparse_row(s, t).map_err(|e| e.to_string())?;
        Ok(Some(json!({"row": row, "reward": reward})))
    }
}

/// Writes the reward trainer's label file from `answers` (atomically): one label per answer
/// that no re-check's answer among `answers` supersedes, skips left out.
pub fn write_trainer_labels(
    path: &Path,
    answers: &[StoredAnswer],
    d: &EpisodeCache,
) -> Result<TrainerReport, BrokerError> {
    let tmp = path.with_extension("partial");
    let mut out =
        std::io::BufWriter::new(std::fs::File::create(&tmp).map_err(|e| export_err(&tmp, e))?);
    let mut rep = TrainerReport::default();
    let superseded: std::collections::HashSet<i64> =
        answers.iter().filter_map(|a| a.recheck_of).collect();
    for a in answers {
        if superseded.contains(&a.seq) {
            rep.superseded += 1;
            continue;
        }
        match trainer_line(a, d) {
            Ok(None) => rep.skipped += 1,
            Ok(Some(v)) => {
                writeln!(out, "{v}").map_err(|e| export_err(&tmp, e))?;
                if a.a.protocol.is_preference() {
                    rep.preference += 1;
                } else {
                    rep.sparse += 1;
                }
            }
            Err(why) => rep
                .missing
                .push(format!("{}/{}: {why}", a.a.query, a.a.labeller)),
        }
    }
    out.into_inner()
        .map_err(|e| export_err(&tmp, e))?
        .sync_all()
        .map_err(|e| export_err(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| export_err(path, e))?;
    Ok(rep)
}

/// The prefix of a re-answer's `header.frame_id` on the bus: `recheck_of=<label_id>`.
pub const RECHECK_OF: &str = "recheck_of=";

/// The bus label of a committed answer (`None` for a skip): the rows of both segments read
/// from D, `label_id` = the store's sequence number. `wm_hash` is the world model whose states
/// D holds. A re-check's answer is a label like any other (same `query_id`, a newer
/// `label_id`: the newest stands) whose `header.frame_id` names the label it supersedes,
/// [`RECHECK_OF`]`<label_id>` (the message has no field of its own for it); empty otherwise.
pub fn feedback_label(
    a: &StoredAnswer,
    d: &EpisodeCache,
    wm_hash: &str,
) -> Result<Option<dropj_protocol::msg::FeedbackLabel>, String> {
    use dropj_protocol::msg::{FeedbackLabel, Header, LabelSegment, Time};
    let Some(line) = trainer_line(a, d)? else {
        return Ok(None);
    };
    let seg = |i: usize, len: Option<u32>| {
        a.a.spec
            .segments
            .get(i)
            .map(|s| LabelSegment {
                file: s.file.clone(),
                episode: s.episode as u32,
                start: (s.start + a.a.spec.t.map_or(0, |t| t - 1)) as u32,
                length: len.unwrap_or(s.len as u32),
            })
            .unwrap_or_default()
    };
    let flat = |v: &Value| -> Vec<f32> {
        v.as_array()
            .map(|rows| {
                rows.iter()
                    .flat_map(|r| {
                        r.as_array()
                            .map(|x| {
                                x.iter()
                                    .map(|y| y.as_f64().unwrap_or(f64::NAN) as f32)
                                    .collect()
                            })
                            .unwrap_or_else(|| vec![r.as_f64().unwrap_or(f64::NAN) as f32])
                    })
                    .collect()
            })
            .unwrap_or_default()
    };
    let header = Header {
        stamp: Time::from_nanos((a.answered_unix_ms.max(0) as u64) * 1_000_000),
        frame_id: a
            .recheck_of
            .map(|r| format!("{RECHECK_OF}{r}"))
            .unwrap_or_default(),
    };
    let mut l = FeedbackLabel {
        header,
        label_id: a.seq as u64,
        query_id: a.a.query.clone(),
        protocol: a.a.protocol.name().into(),
        labeller: a.a.labeller.clone(),
        wm_hash: wm_hash.into(),
        ..FeedbackLabel::default()
    };
    if a.a.protocol.is_preference() {
        l.kind = FeedbackLabel::KIND_PREF;
        l.mu = a.a.mu.unwrap_or(0.5) as f32;
        l.segment_a = seg(0, None);
        l.segment_b = seg(1, None);
        l.rows_a = flat(&line["states_a"]);
        l.rows_b = flat(&line["states_b"]);
        l.k = a.a.spec.segments.first().map_or(0, |s| s.len as u32);
    } else {
        l.kind = FeedbackLabel::KIND_SPARSE;
        l.reward = a.a.reward.unwrap_or(0.0);
        l.segment_a = seg(0, Some(1));
        l.rows_a = flat(&json!([line["row"]]));
        l.k = 1;
    }
    l.dim = if l.k == 0 {
        0
    } else {
        (l.rows_a.len() / l.k as usize) as u32
    };
    Ok(Some(l))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::queries::{QuerySpec, Segment};
    use crate::store::{Event, NewAnswer};

    fn stored(protocol: Protocol, answer: Value, events: &[(&str, f64)]) -> StoredAnswer {
        StoredAnswer {
            seq: 7,
            a: NewAnswer {
                query: "q000001".into(),
                protocol,
                labeller: "a,b".into(),
                answer,
                events: events
                    .iter()
                    .map(|(w, ms)| Event {
                        what: (*w).into(),
                        ms: *ms,
                    })
                    .collect(),
                repeats: 1,
                skipped: false,
                total_ms: 7500.0,
                mu: Some(0.75),
                reward: None,
                spec: QuerySpec {
                    id: "q000001".into(),
                    protocol,
                    segments: vec![
                        Segment {
                            file: "dream-00000.mcap".into(),
                            episode: 0,
                            start: 5,
                            len: 20,
                        },
                        Segment {
                            file: "dream-00001.mcap".into(),
                            episode: 1,
                            start: 9,
                            len: 20,
                        },
                    ],
                    t: None,
                    actions: Vec::new(),
                },
            },
            answered_unix_ms: 1,
            recheck_of: None,
        }
    }

    #[test]
    fn dropj_responses_carry_question_answer_and_seconds() {
        let a = stored(
            Protocol::Dropj,
            json!({"left_safe": true, "right_safe": true, "preference": "left"}),
            &[
                ("left_safe", 6700.0),
                ("repeat", 100.0),
                ("right_safe", 1100.0),
                ("preference", 1500.0),
            ],
        );
        assert_eq!(
            responses(&a),
            json!([
                ["Does the left car stay safe?", "Yes", 6.7],
                ["Does the right car stay safe?", "Yes", 1.1],
                ["Which clip do you prefer?", "Left", 1.5]
            ])
        );
        assert_eq!(compact(&a), "Y,Y,L");
        let line = csv_line(&a);
        assert!(
            line.starts_with("7,q000001,dropj,\"a,b\",false,\"Y,Y,L\","),
            "{line}"
        );
        assert!(
            line.ends_with(",0.75,,dream-00000.mcap,0,5,20,dream-00001.mcap,1,9,20,,1,"),
            "{line}"
        );
        assert_eq!(CSV_HEADER.split(',').count(), 22);
        let mut re = a.clone();
        re.recheck_of = Some(3);
        assert!(csv_line(&re).ends_with(",1,3"), "{}", csv_line(&re));
        assert_eq!(to_json(&re)["recheck_of"], 3);
        let mut s = a.clone();
        s.a.skipped = true;
        assert_eq!(responses(&s), json!("Skipped"));
        assert_eq!(compact(&s), "Skipped");
    }
}
