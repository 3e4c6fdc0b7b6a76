//! D from real recordings (`dropj dream real`) on the tiny road-world model: the tracked
//! states agree with the start-state rule of dream play at step 50, the episodes land in D's
//! layout with the real actions and the model's hash, a second call continues the numbering,
//! and asking for more real episodes than there are is refused before anything is written.

mod common;

use dropj_dataset::Dataset;
use dropj_dream_play::model::{DreamModel, Grounding};
use dropj_dream_play::real::{tracked_states, write_real};
use dropj_dream_play::record::{RunMeta, next_episode};
use dropj_dream_play::start::{EnvKind, WARMUP_STEPS, states_of_episode};

fn meta(model: &DreamModel, steps: u32) -> RunMeta {
    RunMeta {
        player: "real".into(),
        rate_hz: 50.0,
        temperature: 0.1,
        seed: 4,
        ..common::run_meta(model, steps, Vec::new())
    }
}

#[test]
fn real_episodes_become_d_with_the_tracked_states_and_the_real_actions() {
    let ckpt = common::checkpoint();
    let tmp = common::tmp("real");
    let dir = tmp.path();
    let rec = dir.join("real.mcap");
    common::write_recording(&rec, 3, 80, 21);
    let mut model = DreamModel::load(&ckpt).expect("checkpoint loads");
    model.set_grounding(Grounding::Off);

    // The tracked states are the start-state rule's at every step: at step 50 the same
    // state a dream would start from, z the real frame's μ at every step.
    let real = Dataset::open(std::slice::from_ref(&rec)).expect("recording opens");
    let ep = real.load(&real.episodes()[0]).expect("episode loads");
    let tracked =
        tracked_states(&model, &ep.frames, ep.width, ep.height, &ep.actions).expect("tracks");
    assert_eq!(tracked.len(), ep.frames.len());
    assert!(
        tracked[0].c.iter().all(|&v| v == 0.0),
        "(c, h) start at zero"
    );
    assert!(tracked[1].c.iter().any(|&v| v != 0.0), "and advance");
    let start = states_of_episode(
        &model,
        &ep.frames,
        ep.width,
        ep.height,
        &ep.actions,
        &[WARMUP_STEPS],
    )
    .expect("start state");
    let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5);
    assert!(close(&tracked[WARMUP_STEPS].z, &start[0].z), "z at step 50");
    assert!(close(&tracked[WARMUP_STEPS].c, &start[0].c), "c at step 50");
    assert!(close(&tracked[WARMUP_STEPS].h, &start[0].h), "h at step 50");

    // Too many episodes asked for: refused, nothing written.
    let out = dir.join("d");
    let write = |episodes: u64, seen: &mut Vec<(u64, u64)>| {
        write_real(
            &model,
            std::slice::from_ref(&rec),
            EnvKind::Cr,
            &meta(&model, 20),
            &out,
            episodes,
            |done, total| seen.push((done, total)),
        )
    };
    let err = write(4, &mut Vec::new()).expect_err("3 real episodes, 4 asked for");
    assert!(err.to_string().contains("4 were asked for"), "{err}");
    assert_eq!(next_episode(&out), 0);

    // Two episodes of 20 steps, then a second call adds the third.
    let mut seen = Vec::new();
    let reports = write(2, &mut seen).expect("writes");
    assert_eq!(seen, vec![(1, 2), (2, 2)]);
    assert_eq!(reports.len(), 2);
    assert!(reports.iter().all(|r| r.steps == 20));
    let more = write(3, &mut Vec::new()).expect("continues");
    assert_eq!(more.len(), 1);
    assert_eq!(more[0].episode, 2);

    // D reads back like dream play's: the model's env id, and the real actions of steps
    // 50 … 69 of the episode it came from (each real episode used once).
    let d = Dataset::open(std::slice::from_ref(&out)).expect("D opens");
    assert!(d.skipped().is_empty(), "{:?}", d.skipped());
    assert_eq!(d.episodes().len(), 3);
    let sources: Vec<_> = real
        .episodes()
        .iter()
        .map(|r| real.load(r).expect("loads"))
        .collect();
    let mut used = Vec::new();
    for r in d.episodes() {
        assert_eq!(r.n_steps, 20);
        assert!(r.env_id.starts_with("Dream-cr-"), "{}", r.env_id);
        let dep = d.load(r).expect("D episode loads");
        assert_eq!(dep.frames.len(), 21);
        let from = sources
            .iter()
            .position(|s| s.actions[WARMUP_STEPS..WARMUP_STEPS + 20] == dep.actions[..])
            .expect("the actions are a real episode's, from step 50");
        used.push(from);
    }
    used.sort_unstable();
    used.dedup();
    assert_eq!(used.len(), 3, "each real episode once");
}
