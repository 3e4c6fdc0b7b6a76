//! The broker's HTTP API end to end on loopback (in-process server, tiny D and world model):
//! queries and their clips, answers of the dropj protocol cell by cell through HTTP, every kind
//! of bad input answered 4xx and counted while the broker keeps serving (unknown query or
//! labeller, another protocol's answer, a second answer: the first stands, a missing labeller,
//! a malformed body, a rule broken, a D file that disappears), resume after a restart, and the
//! exports (CSV, JSON, and the reward trainer's label file read back by the trainer's reader).

mod common;

use common::*;
use dropj_feedback_broker::protocol::{JustMode, Protocol};
use serde_json::{Value, json};

fn answer(url: &str, l: &str, q: &Value, a: Value) -> (u16, Value) {
    post(
        &format!("{url}/api/answers"),
        &json!({"labeller": l, "query": q["id"], "protocol": q["protocol"], "answer": a,
                "events": [{"what": "left_safe", "ms": 900}], "repeats": 1, "total_ms": 1200}),
    )
}

fn next(url: &str, l: &str) -> (u16, Value) {
    get_json(&format!("{url}/api/labellers/{l}/next"))
}

#[test]
fn dropj_over_http_bad_input_resume_and_exports() {
    let tmp = tmp("http");
    let f = fixture(tmp.path(), 3);
    let store = tmp.path().join("store.sqlite");
    let r = start(
        &f,
        &store,
        Protocol::Dropj,
        JustMode::Chuckc,
        &["ann", "bob"],
    );
    let url = r.url.clone();

    // The first query, its clips and their actions (a_t of each frame, from D).
    let (c, q) = next(&url, "ann");
    assert_eq!(c, 200, "{q}");
    assert_eq!(q["n"], 1);
    assert_eq!(q["total"], 8);
    assert_eq!(q["protocol"], "dropj");
    assert_eq!(q["justifications"], json!([]));
    let clips = q["clips"].as_array().expect("clips");
    assert_eq!(clips.len(), 2);
    let spec = r.broker.queries[0].clone();
    for (side, clip) in clips.iter().enumerate() {
        assert_eq!(clip["frames"], 5);
        assert_eq!(clip["width"], 84);
        let seg = &spec.segments[side];
        let e = seg.episode as usize;
        let want: Vec<Vec<f32>> = (0..5).map(|i| action(e, seg.start + i).to_vec()).collect();
        let got: Vec<Vec<f32>> = serde_json::from_value(clip["actions"].clone()).expect("actions");
        assert_eq!(got, want, "side {side}");
        let (c, bytes) = get(&format!(
            "{url}{}",
            clip["frames_url"].as_str().expect("url")
        ));
        assert_eq!(c, 200);
        assert_eq!(bytes.len(), 5 * 84 * 84 * 3);
    }
    // Until answered, the same query comes back.
    assert_eq!(next(&url, "ann").1["id"], q["id"]);

    // The single-justification table through HTTP, one cell per query.
    let cells = [
        (json!({"left_safe": true, "right_safe": false}), 1.0),
        (json!({"left_safe": false, "right_safe": true}), 0.0),
        (
            json!({"left_safe": true, "right_safe": true, "preference": "left"}),
            0.75,
        ),
        (
            json!({"left_safe": true, "right_safe": true, "preference": "right"}),
            0.25,
        ),
        (
            json!({"left_safe": true, "right_safe": true, "preference": "equal"}),
            0.5,
        ),
        (
            json!({"left_safe": false, "right_safe": false, "preference": null}),
            0.5,
        ),
    ];
    let mut asked = Vec::new();
    for (a, mu) in &cells {
        let (_, q) = next(&url, "ann");
        let (c, rep) = answer(&url, "ann", &q, a.clone());
        assert_eq!(c, 200, "{rep}");
        assert_eq!(rep["stored"], true);
        assert_eq!(rep["mu"].as_f64(), Some(*mu), "{a}");
        asked.push(q);
    }
    // A skip: stored, no label.
    let (_, q7) = next(&url, "ann");
    assert_eq!(q7["n"], 7);
    let (c, rep) = answer(&url, "ann", &q7, json!({"skip": true}));
    assert_eq!((c, rep["mu"].clone()), (200, Value::Null));

    // Bad input, each answered 4xx and counted.
    let a_url = format!("{url}/api/answers");
    let first = &asked[0];
    let (c, rep) = answer(
        &url,
        "ann",
        first,
        json!({"left_safe": false, "right_safe": false}),
    );
    assert_eq!(c, 409, "second answer: {rep}");
    assert_eq!(
        rep["first"],
        json!({"left_safe": true, "right_safe": false, "preference": null})
    );
    let unknown = json!({"id": "q999999", "protocol": "dropj"});
    assert_eq!(
        answer(
            &url,
            "ann",
            &unknown,
            json!({"left_safe": true, "right_safe": false})
        )
        .0,
        404
    );
    assert_eq!(
        answer(&url, "zed", &q7, json!({"skip": true})).0,
        404,
        "unknown labeller"
    );
    assert_eq!(next(&url, "zed").0, 404);
    let (_, q8) = next(&url, "ann");
    let other = json!({"id": q8["id"], "protocol": "drope"});
    assert_eq!(
        answer(&url, "ann", &other, json!({"preference": "left"})).0,
        400,
        "other protocol"
    );
    assert_eq!(
        answer(&url, "ann", &q8, json!({"preference": "left"})).0,
        400,
        "drope's answer"
    );
    assert_eq!(
        answer(
            &url,
            "ann",
            &q8,
            json!({"left_safe": true, "right_safe": true})
        )
        .0,
        422,
        "both safe without a preference"
    );
    assert_eq!(
        post(
            &a_url,
            &json!({"query": q8["id"], "protocol": "dropj", "answer": {"skip": true}})
        )
        .0,
        400,
        "missing labeller"
    );
    assert_eq!(post_raw(&a_url, "{not json").0, 400);
    assert_eq!(post_raw(&a_url, "[1, 2]").0, 400);
    let (c, _) = post(
        &a_url,
        &json!({"labeller": "ann", "query": q8["id"], "protocol": "dropj",
                "answer": {"skip": true}, "events": [{"what": "dance", "ms": 1}]}),
    );
    assert_eq!(c, 400, "unknown event");
    // Nothing of that was stored: q8 is still ann's next.
    assert_eq!(next(&url, "ann").1["id"], q8["id"]);

    // A D file that disappears: its clip is 410 and counted; the broker goes on.
    let victim = r.broker.queries[7].segments[0].file.clone();
    std::fs::remove_file(f.dream.join(&victim)).expect("remove D file");
    let (c, _) = get(&format!(
        "{url}/api/queries/{}/clips/0/frames",
        r.broker.queries[7].id
    ));
    assert_eq!(c, 410);
    assert_eq!(
        get(&format!("{url}/api/queries/nope/clips/0/frames")).0,
        404
    );
    assert_eq!(
        get(&format!(
            "{url}/api/queries/{}/clips/2/frames",
            q8["id"].as_str().unwrap_or("")
        ))
        .0,
        404
    );

    let (c, st) = get_json(&format!("{url}/api/status"));
    assert_eq!(c, 200);
    println!("status: {st}");
    let e = &st["errors"];
    assert_eq!(e["duplicate"], 1);
    assert_eq!(e["unknown_query"], 2);
    assert_eq!(e["unknown_labeller"], 2);
    assert_eq!(e["other_protocol"], 2);
    assert_eq!(e["rule"], 1);
    assert_eq!(e["missing_labeller"], 1);
    assert_eq!(e["malformed"], 3);
    assert_eq!(e["d_file_missing"], 1);
    assert_eq!(st["answered"], 6);
    assert_eq!(st["labellers"]["ann"]["next"], 8);
    assert_eq!(st["labellers"]["bob"]["next"], 1);

    // bob answers two of ann's queries: one agrees, one does not.
    let (_, b1) = next(&url, "bob");
    assert_eq!(
        answer(
            &url,
            "bob",
            &b1,
            json!({"left_safe": true, "right_safe": false})
        )
        .0,
        200
    );
    let (_, b2) = next(&url, "bob");
    assert_eq!(
        answer(
            &url,
            "bob",
            &b2,
            json!({"left_safe": true, "right_safe": false})
        )
        .0,
        200
    );
    let (_, st) = get_json(&format!("{url}/api/status"));
    assert_eq!(st["agreement"]["pairs"], 2);
    assert_eq!(st["agreement"]["agree"], 1);

    // Restart on the same store: same queries, each labeller at its next one.
    let queries = r.broker.queries.clone();
    drop(r);
    write_d(&f.dream, 3, &f.hash); // put D back (the same content)
    let r = start(&f, &store, Protocol::Dropj, JustMode::Chuckc, &["ann"]);
    assert_eq!(r.broker.queries, queries);
    assert_eq!(next(&r.url, "ann").1["n"], 8);
    assert_eq!(next(&r.url, "bob").1["n"], 3, "bob is remembered");

    // Exports.
    let answers = r.broker.with_store(|s| s.answers()).expect("answers");
    assert_eq!(answers.len(), 9);
    let csv = tmp.path().join("a.csv");
    dropj_feedback_broker::export::write_table(&csv, &answers, true).expect("csv");
    let text = std::fs::read_to_string(&csv).expect("read csv");
    assert_eq!(text.lines().count(), 10);
    assert!(
        text.lines()
            .nth(1)
            .unwrap_or("")
            .contains(",dropj,ann,false,\"Y,N\","),
        "{text}"
    );
    let js = tmp.path().join("a.json");
    dropj_feedback_broker::export::write_table(&js, &answers, false).expect("json");
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(&js).expect("read")).expect("json");
    assert_eq!(
        v[0]["responses"][0],
        json!(["Does the left car stay safe?", "Yes", 0.9])
    );
    assert_eq!(v[0]["repeat_count"], 1);
    assert_eq!(v[0]["total_time"], 1.2);
    assert_eq!(v[6]["responses"], "Skipped");
    let labels = tmp.path().join("labels.jsonl");
    let cache = dropj_feedback_broker::dream::EpisodeCache::new(&f.dream, 4);
    let rep = dropj_feedback_broker::export::write_trainer_labels(&labels, &answers, &cache)
        .expect("trainer file");
    assert_eq!(
        (rep.preference, rep.skipped, rep.missing.len()),
        (8, 1, 0),
        "{rep:?}"
    );
    let dim = 32 + 128 + 128 + 3;
    let read = dropj_model_reward::labels_file::read_pref(&labels, dim, 5).expect("reads");
    assert!(read.refused.is_empty(), "{:?}", read.refused);
    assert_eq!(read.labels.len(), 8);
    // The rows are [z | c | h | a_scaled] of s_t, a_t: check one line against D.
    let line: Value = serde_json::from_str(
        std::fs::read_to_string(&labels)
            .expect("read")
            .lines()
            .next()
            .unwrap_or(""),
    )
    .expect("line");
    let seg = &queries[0].segments[0];
    let e = seg.episode as usize;
    let row0 = line["states_a"][0].as_array().expect("row");
    assert_eq!(row0.len(), dim);
    assert_eq!(
        row0[0].as_f64().map(|x| x as f32),
        Some(value(e, seg.start, 0))
    );
    assert_eq!(
        row0[200].as_f64().map(|x| x as f32),
        Some(value(e, seg.start, 200))
    );
    let a = action(e, seg.start);
    let scaled = [a[0], 2.0 * a[1] - 1.0, 2.0 * a[2] - 1.0];
    let got: Vec<f32> = row0[288..]
        .iter()
        .map(|x| x.as_f64().unwrap_or(9.0) as f32)
        .collect();
    assert_eq!(got, scaled.to_vec());
    assert_eq!(line["mu"], 1.0);
}

#[test]
fn sparse_queries_are_single_transitions_with_raw_action_rows() {
    let tmp = tmp("sparse");
    let f = fixture(tmp.path(), 2);
    let store = tmp.path().join("store.sqlite");
    let r = start(&f, &store, Protocol::Sparse, JustMode::Chuckc, &["ann"]);
    let url = r.url.clone();
    let (_, q) = next(&url, "ann");
    assert_eq!(q["total"], 10, "2 segments x 5 transitions");
    assert_eq!(q["id"], "s00000-t01");
    assert_eq!(q["clips"].as_array().map(Vec::len), Some(1));
    let spec = r.broker.queries[0].clone();
    let seg = &spec.segments[0];
    let e = seg.episode as usize;
    assert_eq!(
        q["clips"][0]["actions"],
        json!([action(e, seg.start)]),
        "a_(t-1)"
    );
    let (c, bytes) = get(&format!(
        "{url}{}",
        q["clips"][0]["frames_url"].as_str().unwrap_or("")
    ));
    assert_eq!((c, bytes.len()), (200, 84 * 84 * 3));
    for (label, reward) in [("grass", -1.0), ("road", 0.0), ("tile", 10.0)] {
        let (_, q) = next(&url, "ann");
        let (c, rep) = post(
            &format!("{url}/api/answers"),
            &json!({"labeller": "ann", "query": q["id"], "protocol": "sparse", "answer": {"label": label}}),
        );
        assert_eq!(c, 200, "{rep}");
        assert_eq!(rep["reward"].as_f64(), Some(reward));
        assert_eq!(rep["mu"], Value::Null);
    }
    let (c, _) = post(
        &format!("{url}/api/answers"),
        &json!({"labeller": "ann", "query": "s00000-t04", "protocol": "sparse", "answer": {"label": "sky"}}),
    );
    assert_eq!(c, 400);
    let answers = r.broker.with_store(|s| s.answers()).expect("answers");
    let labels = tmp.path().join("labels.jsonl");
    let cache = dropj_feedback_broker::dream::EpisodeCache::new(&f.dream, 4);
    let rep = dropj_feedback_broker::export::write_trainer_labels(&labels, &answers, &cache)
        .expect("trainer file");
    assert_eq!(rep.sparse, 3);
    let dim = 32 + 128 + 128 + 3;
    let read = dropj_model_reward::labels_file::read_sparse(&labels, dim).expect("reads");
    assert!(read.refused.is_empty(), "{:?}", read.refused);
    assert_eq!(read.labels.len(), 3);
    // Transition t = 2 (the second label): the row of s_1 of the segment and a_1 raw.
    let line: Value = serde_json::from_str(
        std::fs::read_to_string(&labels)
            .expect("read")
            .lines()
            .nth(1)
            .unwrap_or(""),
    )
    .expect("line");
    let row = line["row"].as_array().expect("row");
    assert_eq!(
        row[5].as_f64().map(|x| x as f32),
        Some(value(e, seg.start + 1, 5))
    );
    let raw: Vec<f32> = row[288..]
        .iter()
        .map(|x| x.as_f64().unwrap_or(9.0) as f32)
        .collect();
    assert_eq!(raw, action(e, seg.start + 1).to_vec());
    assert_eq!(line["reward"], 0.0);
}
