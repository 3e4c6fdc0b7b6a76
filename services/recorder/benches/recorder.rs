//! Recorder throughput, side by side with writing the same messages with the `mcap` crate
//! directly (same chunk size and compression), and the on-disk size of 1000 recorded CR steps.
//! Run: `cargo bench -p dropj-recorder --bench recorder` (prints a markdown table).
//!
//! "Recorder" is the engine the service runs on its writer thread (envelope check, type
//! resolution, sequence-gap accounting, `BagWriter`), fed pre-received samples: it measures what
//! the recorder adds on top of MCAP writing, not the bus (see the bus benchmark for that).

use dropj_dataset::{Compression, WriteOptions};
use dropj_protocol::msg::{CarAction, CarTelemetry, EpisodeEvent, Header, Image, Time};
use dropj_protocol::{Envelope, Message};
use dropj_recorder::engine::{Incoming, Recorder, RecorderConfig};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

const CHUNK: u64 = 4 * 1024 * 1024;

/// An 84×84 frame that looks like CarRacing (grass with stripes, a grey road band that moves
/// with the step, a red car, the black indicator bar), so compression sees realistic content.
fn cr_frame(step: u32) -> Vec<u8> {
    let (w, h) = (84usize, 84usize);
    let mut px = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) * 3;
            let stripe = ((x + y + step as usize) / 6).is_multiple_of(2);
            let mut c = if stripe {
                [102, 204, 102]
            } else {
                [102, 230, 102]
            };
            let centre = 42.0 + 18.0 * ((y as f32 + step as f32) * 0.05).sin();
            if (x as f32 - centre).abs() < 12.0 {
                c = [105, 105, 105];
            }
            if (38..46).contains(&x) && (60..70).contains(&y) {
                c = [204, 0, 0];
            }
            if y >= 72 {
                c = [0, 0, 0];
                if y < 80 && x < (step as usize % 40) + 5 {
                    c = [255, 255, 255];
                }
            }
            px[i..i + 3].copy_from_slice(&c);
        }
    }
    px
}

fn image(step: u32) -> Image {
    let stamp = Time::from_nanos(u64::from(step) * 20_000_000);
    Image::rgb8(
        Header {
            stamp,
            frame_id: "env0".into(),
        },
        84,
        84,
        cr_frame(step),
    )
    .expect("84x84 rgb8")
}

fn telemetry(step: u32) -> CarTelemetry {
    CarTelemetry {
        header: Header {
            stamp: Time::from_nanos(u64::from(step) * 20_000_000),
            frame_id: "env0".into(),
        },
        env_index: 0,
        step,
        x: step as f32 * 0.7,
        y: (step as f32 * 0.01).sin() * 100.0,
        heading_rad: step as f32 * 0.001,
        speed_mps: 40.0,
        action: CarAction {
            steer: 0.0,
            gas: 1.0,
            brake: 0.0,
        },
        reward: if step.is_multiple_of(7) { 10.0 } else { -1.0 },
        off_road: step.is_multiple_of(11),
        tiles_visited: step / 4,
        tiles_total: 290,
    }
}

fn sample<M: Message>(key: &str, seq: u64, t: u64, msg: &M) -> Incoming {
    Incoming {
        key: key.to_string(),
        attachment: Some(Envelope::new(seq).to_bytes().to_vec()),
        data: dropj_protocol::encode(msg).expect("encode"),
        log_time_ns: t,
        publish_time_ns: Some(t),
    }
}

fn config(dir: &std::path::Path, name: &str, c: Compression) -> RecorderConfig {
    RecorderConfig {
        out_dir: dir.to_path_buf(),
        name: name.to_string(),
        write: WriteOptions {
            compression: c,
            chunk_size_bytes: CHUNK,
            metadata: BTreeMap::new(),
        },
        split_size_bytes: None,
        split_duration: None,
        flush_interval: Duration::from_millis(500),
        type_overrides: vec![],
        never_record: vec![],
    }
}

/// Seconds for the recorder engine to record `samples`, and the file size.
fn run_recorder(
    dir: &std::path::Path,
    name: &str,
    c: Compression,
    samples: &[Incoming],
) -> (f64, u64) {
    let mut r = Recorder::new(config(dir, name, c));
    let t0 = Instant::now();
    r.start("", t0).expect("start");
    for s in samples {
        r.record(s, Instant::now()).expect("record");
    }
    let rep = r.finish().expect("finish");
    (t0.elapsed().as_secs_f64(), rep.files[0].summary.size_bytes)
}

/// Seconds for the `mcap` crate alone to write the same bytes.
fn run_mcap(
    dir: &std::path::Path,
    name: &str,
    c: Compression,
    samples: &[Incoming],
    type_name: &str,
    schema: &str,
) -> f64 {
    let path = dir.join(format!("{name}.mcap"));
    let t0 = Instant::now();
    let file =
        std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&path).expect("create"));
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .compression(match c {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        })
        .chunk_size(Some(CHUNK))
        .compression_threads(0)
        .create(file)
        .expect("writer");
    let schema_id = w
        .add_schema(type_name, "ros2msg", schema.as_bytes())
        .expect("schema");
    let ch = w
        .add_channel(
            schema_id,
            &format!("/{}", samples[0].key),
            "cdr",
            &BTreeMap::new(),
        )
        .expect("channel");
    for (i, s) in samples.iter().enumerate() {
        let header = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: i as u32,
            log_time: s.log_time_ns,
            publish_time: s.log_time_ns,
        };
        w.write_to_known_channel(&header, &s.data).expect("write");
    }
    w.finish().expect("finish");
    let f = w.into_inner().into_inner().expect("flush");
    f.sync_data().expect("sync");
    t0.elapsed().as_secs_f64()
}

fn main() {
    let dir = tempfile::tempdir().expect("tempdir");
    let n_frames = 3000u32;
    let n_small = 100_000u32;
    let frames: Vec<Incoming> = (0..n_frames)
        .map(|k| {
            sample(
                "dropj/b/simulator/sim0/obs",
                u64::from(k),
                u64::from(k) * 20_000_000,
                &image(k),
            )
        })
        .collect();
    let small: Vec<Incoming> = (0..n_small)
        .map(|k| {
            let a = CarAction {
                steer: (k % 3) as f32 - 1.0,
                gas: 1.0,
                brake: 0.0,
            };
            sample(
                "dropj/b/simulator/sim0/action",
                u64::from(k),
                u64::from(k) * 1_000_000,
                &a,
            )
        })
        .collect();
    println!(
        "| workload | compression | recorder msg/s | recorder MB/s | mcap crate msg/s | mcap crate MB/s | recorder / mcap | file size |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|");
    let runs = [
        (
            "84×84×3 frames",
            &frames,
            Image::TYPE_NAME,
            Image::schema_text(),
        ),
        (
            "CarAction (16 B)",
            &small,
            CarAction::TYPE_NAME,
            CarAction::schema_text(),
        ),
    ];
    for (label, samples, ty, schema) in runs {
        let bytes: usize = samples.iter().map(|s| s.data.len()).sum();
        for c in [Compression::Zstd, Compression::None] {
            // Alternate the two writers (best of 3 each) so that neither always runs while the
            // other's file is still being written back by the OS.
            let (mut tr, mut tm, mut size) = (f64::INFINITY, f64::INFINITY, 0);
            for i in 0..3 {
                let (t, sz) = run_recorder(dir.path(), &format!("r{i}-{c}"), c, samples);
                if t < tr {
                    (tr, size) = (t, sz);
                }
                tm = tm.min(run_mcap(
                    dir.path(),
                    &format!("m{i}-{c}"),
                    c,
                    samples,
                    ty,
                    &schema,
                ));
                for f in [format!("r{i}-{c}_0000.mcap"), format!("m{i}-{c}.mcap")] {
                    let _ = std::fs::remove_file(dir.path().join(f));
                }
            }
            let n = samples.len() as f64;
            let mb = bytes as f64 / 1e6;
            println!(
                "| {label} ×{} | {c} | {:.0} | {:.1} | {:.0} | {:.1} | {:.2} | {} |",
                samples.len(),
                n / tr,
                mb / tr,
                n / tm,
                mb / tm,
                tm / tr,
                dropj_dataset::human_bytes(size)
            );
        }
    }
    // 1000 CR steps: one obs frame and one telemetry per step, plus the episode's two events.
    println!();
    println!(
        "| 1000 recorded CR steps (obs 84×84 + telemetry + 2 episode events) | compression | size on disk | bytes/step |"
    );
    println!("|---|---|---:|---:|");
    for c in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let mut steps = Vec::new();
        let ev = EpisodeEvent {
            kind: 0,
            env_id: "CarRacing-dropj-v1".into(),
            seed: 1,
            ..EpisodeEvent::default()
        };
        steps.push(sample("dropj/b/simulator/sim0/episode", 0, 0, &ev));
        for k in 0..1000u32 {
            let t = u64::from(k) * 20_000_000;
            steps.push(sample(
                "dropj/b/simulator/sim0/obs",
                u64::from(k),
                t,
                &image(k),
            ));
            steps.push(sample(
                "dropj/b/simulator/sim0/telemetry",
                u64::from(k),
                t + 1,
                &telemetry(k),
            ));
        }
        let end = EpisodeEvent {
            kind: 1,
            steps: 999,
            ..ev
        };
        steps.push(sample(
            "dropj/b/simulator/sim0/episode",
            1,
            20_000_000_000,
            &end,
        ));
        let (_, size) = run_recorder(dir.path(), &format!("cr-{c}"), c, &steps);
        println!(
            "| CR steps ×1000 | {c} | {} | {:.0} |",
            dropj_dataset::human_bytes(size),
            size as f64 / 1000.0
        );
    }
}
