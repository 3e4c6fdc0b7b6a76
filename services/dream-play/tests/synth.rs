//! The synthetic player end to end on a tiny trained world model: start states from a real
//! recording (step 50, (c, h) advanced), 10 dream episodes played headless and batched into D,
//! D loaded by `Dataset` with the recorded actions on the key map's values, the same seed
//! playing the same episode, and a second run continuing the numbering; and the player's
//! unsafe fraction, measured in D's decoded frames (green under the car), within ±5 points
//! of its setting over 10 episodes.

mod common;

use dropj_dataset::Dataset;
use dropj_dream_play::model::DreamModel;
use dropj_dream_play::record::{RunMeta, next_episode};
use dropj_dream_play::session::Run;
use dropj_dream_play::start::{EnvKind, start_states};
use dropj_dream_play::synth::{SynthConfig, play};
use dropj_dream_play::vision::look;

fn meta(model: &DreamModel, steps: u32, sources: Vec<String>) -> RunMeta {
    common::run_meta(model, steps, sources)
}

#[test]
fn synthetic_play_writes_d_that_dataset_loads_and_a_restart_continues() {
    let ckpt = common::checkpoint();
    let tmp = common::tmp("synth");
    let dir = tmp.path();
    let rec = dir.join("real.mcap");
    common::write_recording(&rec, 2, 80, 11);
    let model = DreamModel::load(&ckpt).expect("checkpoint loads");
    let starts = start_states(&model, std::slice::from_ref(&rec), EnvKind::Cr, 3).expect("starts");
    assert_eq!(starts.len(), 1, "Car Racing: one start state");
    assert!(
        starts[0].source.ends_with("@step50"),
        "{}",
        starts[0].source
    );
    assert!(
        starts[0].state.c.iter().any(|&v| v != 0.0),
        "c advanced through 50 real steps"
    );
    // Obstacle env: none in a Car Racing recording, and the error says so.
    let err = start_states(&model, std::slice::from_ref(&rec), EnvKind::Ocr, 3)
        .expect_err("no OCR episodes");
    assert!(err.to_string().contains("no usable start state"), "{err}");

    let out = dir.join("d");
    let steps = 150;
    let target = 0.3;
    let cfg = SynthConfig {
        unsafe_rate: target,
        seed: 9,
        ..SynthConfig::default()
    };
    let sources = starts.iter().map(|s| s.source.clone()).collect();
    let run = Run {
        model: &model,
        starts,
        out: out.clone(),
        meta: meta(&model, steps, sources),
    };
    let reports = play(&run, &cfg, 10, 5).expect("plays");
    assert_eq!(reports.len(), 10);
    assert_eq!(next_episode(&out), 10);

    // D, read back like any recording: the fraction in the decoded frames.
    let ds = Dataset::open(std::slice::from_ref(&out)).expect("D opens");
    assert!(ds.skipped().is_empty(), "{:?}", ds.skipped());
    assert_eq!(ds.episodes().len(), 10);
    let (mut n, mut u) = (0usize, 0usize);
    for r in ds.episodes() {
        assert_eq!(r.n_steps, steps);
        assert!(r.env_id.starts_with("Dream-cr-"), "{}", r.env_id);
        let ep = ds.load(r).expect("episode loads");
        for f in &ep.frames[1..] {
            n += 1;
            u += usize::from(look(f, 84).is_unsafe());
        }
        assert!(
            ep.actions
                .iter()
                .all(|a| [-1.0, 0.0, 1.0].contains(&a.steer))
        );
    }
    let measured = u as f64 / n as f64;
    eprintln!("unsafe fraction measured in D: {measured:.3} (target {target})");

    // Deterministic: the same seeds and batching play the same episodes again.
    let out2 = dir.join("d2");
    let run2 = Run {
        out: out2.clone(),
        meta: meta(&model, steps, vec![]),
        starts: run.starts.clone(),
        model: &model,
    };
    play(&run2, &cfg, 5, 5).expect("plays again");
    let ds2 = Dataset::open(std::slice::from_ref(&out2)).expect("D2 opens");
    let first = |d: &Dataset| d.load(&d.episodes()[0]).expect("loads");
    let (a, b) = (first(&ds), first(&ds2));
    assert_eq!(a.frames, b.frames, "same seed, same dream");
    assert_eq!(a.actions, b.actions, "same seed, same player");
    // A restarted run continues with the next episode number.
    let more = play(&run2, &cfg, 6, 1).expect("continues");
    assert_eq!(more.len(), 1);
    assert_eq!(more[0].episode, 5);
}

#[test]
fn synthetic_player_unsafe_fraction_is_within_five_points_of_its_setting() {
    let ckpt = common::checkpoint();
    let tmp = common::tmp("rate");
    let dir = tmp.path();
    let rec = dir.join("real.mcap");
    common::write_recording(&rec, 2, 80, 11);
    let model = DreamModel::load(&ckpt).expect("checkpoint loads");
    let starts = start_states(&model, std::slice::from_ref(&rec), EnvKind::Cr, 3).expect("starts");
    // 100-step episodes: the tiny test model (trained on 32-step sequences for ~40 s) stays
    // steerable that long; it drifts beyond a few hundred dream steps.
    let steps = 100;
    for target in [0.1, 0.3] {
        let out = dir.join(format!("d{target}"));
        let cfg = SynthConfig {
            unsafe_rate: target,
            seed: 9,
            ..SynthConfig::default()
        };
        let run = Run {
            model: &model,
            starts: starts.clone(),
            out: out.clone(),
            meta: meta(&model, steps, vec![]),
        };
        play(&run, &cfg, 10, 5).expect("plays");
        // Measured in D's decoded frames, read back through Dataset.
        let ds = Dataset::open(std::slice::from_ref(&out)).expect("D opens");
        assert_eq!(ds.episodes().len(), 10, "{:?}", ds.skipped());
        let (mut n, mut u) = (0usize, 0usize);
        for r in ds.episodes() {
            let ep = ds.load(r).expect("loads");
            for f in &ep.frames[1..] {
                n += 1;
                u += usize::from(look(f, 84).is_unsafe());
            }
        }
        let measured = u as f64 / n as f64;
        println!("synthetic player: setting {target}, measured {measured:.3} over {n} steps");
        assert!(
            (measured - target).abs() <= 0.05,
            "setting {target}, measured unsafe fraction {measured:.3}"
        );
    }
}
