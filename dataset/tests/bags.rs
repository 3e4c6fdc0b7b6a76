//! Round trips of the bag writer, reader, recovery and episode dataset on synthetic simulator
//! recordings (two envs interleaved, episode boundaries sharing a stamp, as the simulator
//! publishes them). No bus here: the cross-process tests live in `services/recorder/tests`.

use dropj_dataset::{
    BagReader, BagWriter, Compression, Dataset, DatasetError, ReadFilter, WriteOptions, recover,
};
use dropj_protocol::msg::{CarAction, CarTelemetry, EpisodeEvent, Header, Image, Time};
use dropj_protocol::{Message, decode};
use std::collections::BTreeMap;
use std::path::Path;

const BASE: &str = "/dropj/test/simulator/sim0";
const W: u32 = 8;
const H: u32 = 6;
const DT_NS: u64 = 20_000_000;

fn frame(env: u32, seed: u64, k: u32) -> Vec<u8> {
    (0..W * H * 3)
        .map(|i| (i as u64 * 7 + seed * 13 + u64::from(k) * 3 + u64::from(env)) as u8)
        .collect()
}

fn action(seed: u64, k: u32) -> CarAction {
    CarAction {
        steer: (k % 3) as f32 - 1.0,
        gas: (seed % 2) as f32,
        brake: if k.is_multiple_of(5) { 0.8 } else { 0.0 },
    }
}

/// Writes what a simulator with `envs` environments publishes: per env a sequence of episodes
/// of the given lengths; the reset after an episode takes no simulated time.
fn write_sim(
    w: &mut BagWriter,
    episodes_per_env: &[Vec<u32>],
    drop_telemetry_step: Option<(u32, u32)>,
) {
    // Simulated clock per env, in steps.
    let mut clock = vec![0u64; episodes_per_env.len()];
    let mut cursor = vec![(0usize, 0u32, true); episodes_per_env.len()]; // (episode, step, need_reset)
    let mut log_ns = 1_000_000_000u64;
    loop {
        let mut any = false;
        for (env, eps) in episodes_per_env.iter().enumerate() {
            let env_u = env as u32;
            let (ep, step, need_reset) = cursor[env];
            if ep >= eps.len() {
                continue;
            }
            any = true;
            let seed = 100 * env as u64 + ep as u64;
            let stamp = Time::from_nanos(clock[env] * DT_NS);
            let header = |frame_id: String| Header { stamp, frame_id };
            log_ns += 1_000;
            let (k, act) = if need_reset {
                let ev = EpisodeEvent {
                    header: header(String::new()),
                    kind: 0,
                    env_index: env_u,
                    env_id: "CarRacing-dropj-v1".into(),
                    seed,
                    ..EpisodeEvent::default()
                };
                w.write(&format!("{BASE}/episode"), log_ns, &ev)
                    .expect("write start");
                (0, CarAction::default())
            } else {
                clock[env] += 1;
                (step + 1, action(seed, step + 1))
            };
            let stamp = Time::from_nanos(clock[env] * DT_NS);
            let img = Image::rgb8(
                Header {
                    stamp,
                    frame_id: format!("env{env}"),
                },
                W,
                H,
                frame(env_u, seed, k),
            )
            .expect("frame size");
            w.write(&format!("{BASE}/obs"), log_ns + 1, &img)
                .expect("write obs");
            let tm = CarTelemetry {
                header: Header {
                    stamp,
                    frame_id: format!("env{env}"),
                },
                env_index: env_u,
                step: k,
                action: act,
                reward: k as f32 * 0.5,
                off_road: k % 4 == 3,
                ..CarTelemetry::default()
            };
            if drop_telemetry_step != Some((env_u, k)) {
                w.write(&format!("{BASE}/telemetry"), log_ns + 2, &tm)
                    .expect("write telemetry");
            }
            if k == eps[ep] {
                let ev = EpisodeEvent {
                    header: Header {
                        stamp,
                        frame_id: String::new(),
                    },
                    kind: 1,
                    env_index: env_u,
                    env_id: "CarRacing-dropj-v1".into(),
                    seed,
                    steps: k,
                    end_reason: "time_limit".into(),
                    episode_return: 1.5,
                    ..EpisodeEvent::default()
                };
                w.write(&format!("{BASE}/episode"), log_ns + 3, &ev)
                    .expect("write end");
                cursor[env] = (ep + 1, 0, true);
            } else {
                cursor[env] = (ep, k, false);
            }
        }
        if !any {
            break;
        }
    }
}

fn make_bag(path: &Path, episodes: &[Vec<u32>], compression: Compression) {
    let mut meta = BTreeMap::new();
    meta.insert("seeds".to_string(), "0..".to_string());
    let mut w = BagWriter::create(
        path,
        WriteOptions {
            compression,
            chunk_size_bytes: 4096,
            metadata: meta,
        },
    )
    .expect("create");
    write_sim(&mut w, episodes, None);
    w.finish().expect("finish");
}

#[test]
fn written_bag_reads_back_with_schemas_counts_and_metadata() {
    let dir = tempfile::tempdir().expect("tempdir");
    for c in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let path = dir.path().join(format!("b-{c}.mcap"));
        make_bag(&path, &[vec![3, 2]], c);
        let mut bag = BagReader::open(&path).expect("open");
        let info = bag.info().expect("info");
        // 2 episodes: 4 + 3 frames, 4 + 3 telemetry, 4 events.
        assert_eq!(info.message_count, 7 + 7 + 4, "{c}");
        assert_eq!(info.compression, c.to_string());
        let obs = info
            .topics
            .iter()
            .find(|t| t.topic == format!("{BASE}/obs"))
            .expect("obs topic");
        assert_eq!(
            (obs.type_name.as_str(), obs.count),
            ("sensor_msgs/msg/Image", 7)
        );
        assert_eq!(info.metadata["dropj"]["seeds"], "0..");
        assert!(info.metadata["dropj"].contains_key("dropj_version"));
        let ch = bag
            .channels()
            .into_iter()
            .find(|c| c.topic.ends_with("/telemetry"))
            .expect("channel");
        assert_eq!(ch.schema_text, CarTelemetry::schema_text());
        assert_eq!(ch.message_encoding, "cdr");
        let msgs: Vec<_> = bag
            .messages(&ReadFilter {
                topics: Some(vec![format!("{BASE}/telemetry")]),
                ..ReadFilter::default()
            })
            .expect("messages")
            .collect::<Result<_, _>>()
            .expect("read");
        let steps: Vec<u32> = msgs
            .iter()
            .map(|m| decode::<CarTelemetry>(&m.data).expect("decode").step)
            .collect();
        assert_eq!(steps, vec![0, 1, 2, 3, 0, 1, 2]);
        assert_eq!(
            msgs.iter().map(|m| m.sequence).collect::<Vec<_>>(),
            (0..7).collect::<Vec<_>>()
        );
        assert!(format!("{info}").contains("Type: sensor_msgs/msg/Image | Count: 7"));
    }
}

#[test]
fn episodes_are_indexed_loaded_and_paired_across_shared_boundary_stamps() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("sim.mcap");
    make_bag(&path, &[vec![3, 5], vec![4]], Compression::Zstd);
    let ds = Dataset::open(&[dir.path().to_path_buf()]).expect("open dataset");
    assert!(ds.skipped().is_empty(), "{:?}", ds.skipped());
    let eps = ds.episodes();
    assert_eq!(eps.len(), 3);
    assert_eq!(ds.total_steps(), 12);
    for r in eps {
        let ep = ds.load(r).expect("load");
        let n = r.n_steps as usize;
        assert_eq!((ep.width, ep.height), (W, H));
        assert_eq!(ep.frames.len(), n + 1);
        assert_eq!(
            (ep.actions.len(), ep.rewards.len(), ep.off_road.len()),
            (n, n, n)
        );
        for k in 0..=n {
            assert_eq!(
                ep.frames[k],
                frame(r.env_index, r.seed, k as u32),
                "seed {} frame {k}",
                r.seed
            );
        }
        for k in 0..n {
            assert_eq!(ep.actions[k], action(r.seed, k as u32 + 1));
            assert_eq!(ep.rewards[k], (k + 1) as f32 * 0.5);
            assert_eq!(ep.off_road[k], (k + 1) % 4 == 3);
        }
        assert_eq!(ep.env_id, "CarRacing-dropj-v1");
    }
    let seeds: Vec<u64> = eps.iter().map(|e| e.seed).collect();
    assert_eq!(
        seeds
            .iter()
            .filter(|&&s| s == 0 || s == 1 || s == 100)
            .count(),
        3
    );
}

#[test]
fn split_is_by_episode_deterministic_and_disjoint() {
    let dir = tempfile::tempdir().expect("tempdir");
    make_bag(
        &dir.path().join("a.mcap"),
        &[vec![1; 6], vec![2; 4]],
        Compression::Lz4,
    );
    let ds = Dataset::open(&[dir.path().join("a.mcap")]).expect("open");
    assert_eq!(ds.episodes().len(), 10);
    let (tr, va) = ds.split(0.2, 7);
    assert_eq!((tr.len(), va.len()), (8, 2));
    let (tr2, va2) = ds.split(0.2, 7);
    assert_eq!((&tr, &va), (&tr2, &va2));
    let key = |e: &dropj_dataset::EpisodeRef| (e.env_index, e.seed);
    for v in &va {
        assert!(!tr.iter().any(|t| key(t) == key(v)));
    }
    let (_, va3) = ds.split(0.2, 8);
    let (tr0, va0) = ds.split(0.0, 1);
    assert_eq!((tr0.len(), va0.len()), (10, 0));
    // Another seed shuffles differently (10 choose 2 = 45 possible sets; these two differ).
    assert_ne!(
        va.iter().map(key).collect::<Vec<_>>(),
        va3.iter().map(key).collect::<Vec<_>>()
    );
}

#[test]
fn episode_with_lost_telemetry_is_skipped_with_the_reason() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("lossy.mcap");
    let mut w = BagWriter::create(&path, WriteOptions::default()).expect("create");
    write_sim(&mut w, &[vec![4, 3]], Some((0, 4)));
    w.finish().expect("finish");
    let ds = Dataset::open(&[path]).expect("open");
    assert_eq!(ds.episodes().len(), 1);
    assert_eq!(ds.episodes()[0].n_steps, 3);
    assert_eq!(ds.skipped().len(), 1);
    assert!(
        ds.skipped()[0].reason.contains("telemetry incomplete"),
        "{}",
        ds.skipped()[0].reason
    );
}

#[test]
fn truncated_recording_is_recovered_up_to_the_last_flushed_chunk() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("crash.mcap");
    let mut w = BagWriter::create(
        &path,
        WriteOptions {
            chunk_size_bytes: 1 << 30,
            ..WriteOptions::default()
        },
    )
    .expect("create");
    for i in 0..50u32 {
        w.write(
            "/dropj/t/x/y/act",
            u64::from(i) + 1,
            &CarAction {
                steer: i as f32,
                gas: 0.0,
                brake: 0.0,
            },
        )
        .expect("write");
    }
    w.flush().expect("flush");
    for i in 50..60u32 {
        w.write(
            "/dropj/t/x/y/act",
            u64::from(i) + 1,
            &CarAction {
                steer: i as f32,
                gas: 0.0,
                brake: 0.0,
            },
        )
        .expect("write");
    }
    w.flush().expect("flush");
    let flushed_len = std::fs::metadata(&path).expect("stat").len();
    // Simulate a kill: copy the file as it is now (unfinished), plus half a chunk of garbage.
    let crashed = dir.path().join("crashed.mcap");
    let mut bytes = std::fs::read(&path).expect("read");
    assert_eq!(bytes.len() as u64, flushed_len);
    bytes.extend_from_slice(&[0x06, 0xff, 0xff, 0, 0, 0, 0, 0, 0, 1, 2, 3]);
    std::fs::write(&crashed, &bytes).expect("write crashed");
    drop(w);
    assert!(matches!(
        BagReader::open(&crashed),
        Err(DatasetError::NoSummary { .. })
    ));
    let out = dir.path().join("recovered.mcap");
    let report = recover(&crashed, &out, Compression::Zstd).expect("recover");
    assert_eq!(report.message_count, 60);
    assert!(report.stopped_because.is_some());
    let mut bag = BagReader::open(&out).expect("recovered opens");
    let info = bag.info().expect("info");
    assert_eq!(info.message_count, 60);
    assert_eq!(info.topics[0].drops, Some(0));
    assert!(info.metadata["dropj"].contains_key("recovered_from"));
    let steers: Vec<f32> = bag
        .messages(&ReadFilter::default())
        .expect("messages")
        .map(|m| {
            decode::<CarAction>(&m.expect("msg").data)
                .expect("decode")
                .steer
        })
        .collect();
    assert_eq!(steers, (0..60).map(|i| i as f32).collect::<Vec<_>>());
}

#[test]
fn recover_counts_sequence_gaps_as_drops() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("gaps.mcap");
    let mut w = BagWriter::create(&path, WriteOptions::default()).expect("create");
    let bytes = dropj_protocol::encode(&CarAction::default()).expect("encode");
    for (i, seq) in [0u32, 1, 2, 5, 6, 9].into_iter().enumerate() {
        w.write_encoded(
            "/a",
            CarAction::TYPE_NAME,
            &CarAction::schema_text(),
            i as u64,
            i as u64,
            seq,
            &bytes,
        )
        .expect("write");
    }
    w.finish().expect("finish");
    let out = dir.path().join("out.mcap");
    let report = recover(&path, &out, Compression::None).expect("recover");
    assert_eq!(report.drops["/a"], 4);
    assert!(
        report.stopped_because.is_none(),
        "{:?}",
        report.stopped_because
    );
    let info = BagReader::open(&out).expect("open").info().expect("info");
    assert_eq!(info.total_drops(), Some(4));
}
