//! The online trainer's logic without the bus (`online.rs`): label intake (new, duplicate,
//! newer answer, stale answer), refusals counted by reason (another world model, another
//! width, the other kind, NaN μ, a class outside −1/0/+10), the retraining trigger, the stable
//! held-out split, one retraining into a versioned checkpoint with curve PNGs and its
//! `RewardModelVersion`, the answer-error rule holding a disputed answer back until its
//! re-answer, and warm starts.

use dropj_model_reward::checkpoint::{self, ModelKind, RewardModel};
use dropj_model_reward::{PrefTrainConfig, SparseTrainConfig};
use dropj_protocol::msg::{FeedbackLabel, LabelSegment, RewardModelVersion};
use dropj_reward_trainer::curves::{ACCURACY_PNG, CURVES_JSON, LOSS_PNG};
use dropj_reward_trainer::online::{
    Intake, LabelPool, OnlineConfig, Refusal, Thresholds, TrainingSet, held_out, next_version,
    recheck_message, retrain, save_retrained, version_dir, version_message,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DIM: usize = 8;
const K: usize = 5;
const WM: &str = "wm-hash-1";

fn cfg(model: ModelKind) -> OnlineConfig {
    OnlineConfig {
        model,
        dim: DIM,
        k: K,
        wm_hash: None,
        retrain_every: 10,
        warm: false,
        heldout: 0.2,
        seed: 3,
        pref: PrefTrainConfig {
            epochs: 20,
            ..PrefTrainConfig::default()
        },
        sparse: SparseTrainConfig {
            epochs: 10,
            ..SparseTrainConfig::default()
        },
        recheck: None,
    }
}

/// A segment of K rows whose feature 0 is the grass indicator; returns the grass count.
fn segment(rng: &mut ChaCha8Rng) -> (Vec<f32>, i32) {
    let mut rows = Vec::with_capacity(K * DIM);
    let mut grass = 0;
    for _ in 0..K {
        let g = rng.random_bool(0.4);
        grass += i32::from(g);
        rows.push(f32::from(u8::from(g)));
        rows.extend((1..DIM).map(|_| rng.random_range(-1.0f32..1.0)));
    }
    (rows, grass)
}

/// A noise-free preference label of the known reward −grass.
fn pref_label(id: u64, rng: &mut ChaCha8Rng) -> FeedbackLabel {
    let (a, ga) = segment(rng);
    let (b, gb) = segment(rng);
    let mu = match ga.cmp(&gb) {
        std::cmp::Ordering::Less => 1.0,
        std::cmp::Ordering::Greater => 0.0,
        std::cmp::Ordering::Equal => 0.5,
    };
    FeedbackLabel {
        label_id: id,
        query_id: format!("q{id:06}"),
        protocol: "drope".into(),
        labeller: "synth-0".into(),
        mu,
        kind: FeedbackLabel::KIND_PREF,
        segment_a: LabelSegment {
            file: "dream-0001.mcap".into(),
            episode: 0,
            start: 10,
            length: K as u32,
        },
        segment_b: LabelSegment {
            file: "dream-0002.mcap".into(),
            episode: 0,
            start: 500,
            length: K as u32,
        },
        wm_hash: WM.into(),
        k: K as u32,
        dim: DIM as u32,
        rows_a: a,
        rows_b: b,
        ..FeedbackLabel::default()
    }
}

#[test]
fn intake_dedups_keeps_the_latest_answer_and_counts_refusals_by_reason() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut pool = LabelPool::new(cfg(ModelKind::Preference)).expect("pool");
    let first = pref_label(1, &mut rng);
    assert_eq!(pool.offer(&first, None), Intake::New);
    assert_eq!(
        pool.wm_hash(),
        Some(WM),
        "the first label's world model is adopted"
    );
    assert_eq!(
        pool.offer(&first, None),
        Intake::Duplicate,
        "replayed and subscribed"
    );

    // a newer answer to the same query replaces it; an older one is ignored
    let mut newer = pref_label(5, &mut rng);
    newer.query_id = first.query_id.clone();
    assert_eq!(pool.offer(&newer, None), Intake::Replaced { previous: 1 });
    let mut older = pref_label(3, &mut rng);
    older.query_id = first.query_id.clone();
    assert_eq!(pool.offer(&older, None), Intake::Stale);
    assert_eq!(pool.len(), 1);

    let refuse = |pool: &mut LabelPool, l: &FeedbackLabel| match pool.offer(l, None) {
        Intake::Refused(r) => r,
        other => panic!("label {} taken: {other:?}", l.label_id),
    };
    let mut other_wm = pref_label(10, &mut rng);
    other_wm.wm_hash = "wm-hash-2".into();
    let r = refuse(&mut pool, &other_wm);
    assert_eq!(r.reason(), "world_model");
    assert_eq!(
        r.to_string(),
        "label 10: states of world model wm-hash-2, but this trainer trains on world model wm-hash-1"
    );
    let mut wide = pref_label(11, &mut rng);
    wide.dim = 2115;
    assert_eq!(refuse(&mut pool, &wide).reason(), "width");
    let mut sparse = pref_label(12, &mut rng);
    sparse.kind = FeedbackLabel::KIND_SPARSE;
    assert_eq!(refuse(&mut pool, &sparse).reason(), "kind");
    let mut nan = pref_label(13, &mut rng);
    nan.mu = f32::NAN;
    let r = refuse(&mut pool, &nan);
    assert_eq!(r.reason(), "bad_values");
    assert!(r.to_string().contains("μ = NaN"), "{r}");
    assert!(!r.to_string().contains('\n'));
    let mut short = pref_label(14, &mut rng);
    short.rows_b.pop();
    assert!(matches!(refuse(&mut pool, &short), Refusal::Bad { .. }));
    let mut inf = pref_label(15, &mut rng);
    inf.rows_a[3] = f32::INFINITY;
    assert_eq!(refuse(&mut pool, &inf).reason(), "bad_values");

    assert_eq!(pool.len(), 1, "nothing refused is held");
    assert_eq!(pool.refused_total(), 6);
    assert_eq!(pool.refused()["bad_values"], 3);
    assert_eq!(pool.refused()["world_model"], 1);
    assert_eq!(
        pool.offer(&nan, None),
        Intake::Duplicate,
        "a refused label replayed is not counted twice"
    );
    assert_eq!(pool.refused_total(), 6);

    // a sparse trainer takes one row of [z|c|h|a_raw] with a class reward
    let mut sp = LabelPool::new(cfg(ModelKind::Sparse)).expect("pool");
    let row: Vec<f32> = (0..DIM).map(|i| i as f32 * 0.1).collect();
    let sl = |id: u64, reward: f32| FeedbackLabel {
        label_id: id,
        query_id: format!("s{id}"),
        protocol: "sparse".into(),
        kind: FeedbackLabel::KIND_SPARSE,
        wm_hash: WM.into(),
        k: 1,
        dim: DIM as u32,
        rows_a: row.clone(),
        reward,
        ..FeedbackLabel::default()
    };
    assert_eq!(sp.offer(&sl(1, 10.0), None), Intake::New);
    match sp.offer(&sl(2, 5.0), None) {
        Intake::Refused(r) => assert!(r.to_string().contains("none of the classes"), "{r}"),
        other => panic!("class 5 taken: {other:?}"),
    }
    assert_eq!(sp.offer(&pref_label(3, &mut rng), None).clone(), {
        Intake::Refused(Refusal::Kind {
            label_id: 3,
            kind: FeedbackLabel::KIND_PREF,
        })
    });
}

#[test]
fn a_given_world_model_hash_refuses_every_other_one_from_the_start() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut c = cfg(ModelKind::Preference);
    c.wm_hash = Some("expected".into());
    let mut pool = LabelPool::new(c).expect("pool");
    assert!(matches!(
        pool.offer(&pref_label(1, &mut rng), None),
        Intake::Refused(Refusal::WorldModel { .. })
    ));
    assert!(pool.is_empty());
    assert!(
        LabelPool::new(OnlineConfig {
            retrain_every: 0,
            ..cfg(ModelKind::Preference)
        })
        .is_err()
    );
}

#[test]
fn retraining_is_due_every_n_new_labels_and_the_split_is_stable() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut pool = LabelPool::new(cfg(ModelKind::Preference)).expect("pool");
    assert!(pool.snapshot().is_none(), "nothing to train on");
    for id in 1..=9 {
        pool.offer(&pref_label(id, &mut rng), None);
    }
    assert!(!pool.due(), "9 of 10");
    pool.offer(&pref_label(10, &mut rng), None);
    assert!(pool.due());
    let a = pool.snapshot().expect("snapshot");
    assert!(!pool.due(), "the count restarts with each snapshot");
    assert_eq!(pool.pending(), 0);
    assert_eq!((a.labels, a.last_label_id), (10, 10));
    for id in 11..=20 {
        pool.offer(&pref_label(id, &mut rng), None);
    }
    assert!(pool.due());
    let b = pool.snapshot().expect("snapshot");
    assert_ne!(a.digest, b.digest);
    // the same queries are held out in both snapshots
    let held_ids: Vec<bool> = (1..=20u64)
        .map(|id| held_out(&format!("q{id:06}"), 0.2))
        .collect();
    let n_held = held_ids.iter().filter(|&&h| h).count();
    let TrainingSet::Pref { train, held } = &b.set else {
        panic!("a preference snapshot");
    };
    assert_eq!(held.len(), n_held);
    assert_eq!(train.len() + held.len(), 20);
    let TrainingSet::Pref { held: held_a, .. } = &a.set else {
        panic!("a preference snapshot");
    };
    assert_eq!(held_a.len(), held_ids[..10].iter().filter(|&&h| h).count());
    // about a fifth of many queries
    let share = (0..5000)
        .filter(|i| held_out(&format!("q{i}"), 0.2))
        .count() as f64
        / 5000.0;
    assert!((share - 0.2).abs() < 0.02, "held-out share {share}");
}

#[test]
fn a_retraining_is_a_versioned_checkpoint_with_curves_and_a_version_message() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let c = cfg(ModelKind::Preference);
    let mut pool = LabelPool::new(c.clone()).expect("pool");
    for id in 1..=300 {
        pool.offer(&pref_label(id, &mut rng), None);
    }
    let mut bad = pref_label(301, &mut rng);
    bad.mu = 1.5;
    pool.offer(&bad, None);
    let snap = pool.snapshot().expect("snapshot");
    let r = retrain(&snap, &c, None).expect("retrain");
    let out = tempfile::tempdir().expect("tempdir");
    assert_eq!(next_version(out.path()), 1);
    let dir = version_dir(out.path(), next_version(out.path()));
    assert!(dir.ends_with("v0001"));
    let hash = save_retrained(&dir, &r).expect("save");
    assert_eq!(
        next_version(out.path()),
        2,
        "a restart continues the numbering"
    );
    for f in [LOSS_PNG, ACCURACY_PNG, CURVES_JSON] {
        assert!(dir.join(f).is_file(), "{f}");
    }
    let (model, m) = checkpoint::load(&dir, Some(DIM)).expect("load");
    assert!(matches!(model, RewardModel::Preference(_)));
    assert_eq!(m.content_hash, hash);
    let acc = m.metrics["heldout_argmax_accuracy"];
    assert!(
        acc >= 0.9,
        "held-out argmax accuracy {acc} on noise-free labels"
    );
    assert_eq!(m.metrics["labels_refused"], 1.0);
    assert_eq!(m.label_count + m.metrics["heldout_pairs"] as usize, 300);
    assert_eq!(m.inputs[0].sha256, snap.digest);
    assert_eq!(m.inputs[1].role, "world-model");
    assert_eq!(m.inputs[1].sha256, WM);
    assert_eq!(r.curves.loss.len(), 20);
    assert_eq!(r.curves.heldout_accuracy.len(), 20);
    assert!(
        r.curves.loss[19].1 < r.curves.loss[0].1,
        "the loss goes down"
    );

    let v = version_message(&m, &hash, &dir.display().to_string(), WM, 1);
    assert_eq!(v.kind, RewardModelVersion::KIND_PREF);
    assert_eq!(v.content_hash, hash);
    assert_eq!(v.dim as usize, DIM);
    assert_eq!(v.last_label_id, 300);
    assert_eq!(v.labels_refused, 1);
    assert_eq!(f64::from(v.heldout_argmax_accuracy), acc as f32 as f64);
    let back =
        dropj_protocol::decode::<RewardModelVersion>(&dropj_protocol::encode(&v).expect("encode"))
            .expect("decode");
    assert_eq!(back, v);

    // warm start: the next version starts from these weights, so after one epoch it is
    // already as good, where a fresh start is not
    let warm_cfg = OnlineConfig {
        warm: true,
        pref: PrefTrainConfig {
            epochs: 1,
            ..c.pref.clone()
        },
        ..c.clone()
    };
    let warm = retrain(&snap, &warm_cfg, Some(&r.model)).expect("warm");
    let cold = retrain(
        &snap,
        &OnlineConfig {
            warm: false,
            ..warm_cfg.clone()
        },
        Some(&r.model),
    )
    .expect("cold");
    let w = warm.manifest.metrics["train_loss_last_epoch"];
    let f = cold.manifest.metrics["train_loss_last_epoch"];
    assert!(w < f, "warm-started loss {w} vs from scratch {f}");
}

#[test]
fn a_disputed_answer_is_held_back_until_its_re_answer() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut c = cfg(ModelKind::Preference);
    c.heldout = 0.0;
    c.recheck = Some(Thresholds {
        tau_mean: 0.3,
        tau_std: 0.3,
    });
    let mut pool = LabelPool::new(c.clone()).expect("pool");
    // no model yet: every answer is taken (the paper's initial error-free set)
    for id in 1..=300 {
        assert_eq!(pool.offer(&pref_label(id, &mut rng), None), Intake::New);
    }
    let snap = pool.snapshot().expect("snapshot");
    let r = retrain(&snap, &c, None).expect("retrain");
    let RewardModel::Preference(judge) = &r.model else {
        panic!("a preference model");
    };
    // a clear-cut wrong answer: a segment with no grass against one all on grass, answered
    // "the grassy one is better"
    let mut wrong = pref_label(400, &mut rng);
    for t in 0..K {
        wrong.rows_a[t * DIM] = 0.0;
        wrong.rows_b[t * DIM] = 1.0;
    }
    wrong.mu = 0.0;
    let check = match pool.offer(&wrong, Some(judge)) {
        Intake::Disputed(check) => check,
        other => panic!("wrong answer taken: {other:?}"),
    };
    assert!(!check.accept && check.mu_hat_mean > 0.7, "{check:?}");
    assert_eq!(pool.disputed(), 1);
    assert_eq!(pool.pending(), 0, "a disputed answer is not trained on");
    let th = c.recheck.expect("thresholds");
    let msg = recheck_message(&wrong, &check, &th, "reward-hash");
    assert_eq!(
        (msg.label_id, msg.query_id.as_str(), msg.mu),
        (400, "q000400", 0.0)
    );
    assert_eq!(msg.tau_mean, 0.3);
    // the right answer is taken by the same rule
    let mut right = wrong.clone();
    right.label_id = 401;
    right.query_id = "q-right".into();
    right.mu = 1.0;
    assert_eq!(pool.offer(&right, Some(judge)), Intake::New);
    // the re-answer of the disputed query is taken as verified, even if it stands by the
    // first answer
    let mut again = wrong.clone();
    again.label_id = 402;
    assert_eq!(pool.offer(&again, Some(judge)), Intake::New);
    assert_eq!(pool.disputed(), 0);
    // and a later answer to it is not sent back a second time
    let mut third = wrong.clone();
    third.label_id = 403;
    assert_eq!(
        pool.offer(&third, Some(judge)),
        Intake::Replaced { previous: 402 }
    );
}

#[test]
fn the_sparse_model_retrains_online_too() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let c = cfg(ModelKind::Sparse);
    let mut pool = LabelPool::new(c.clone()).expect("pool");
    for id in 1..=120u64 {
        let class = (id % 3) as usize;
        let mut row: Vec<f32> = (0..DIM).map(|_| rng.random_range(-0.3f32..0.3)).collect();
        row[class] += 2.0;
        let l = FeedbackLabel {
            label_id: id,
            query_id: format!("s{id}"),
            protocol: "sparse".into(),
            kind: FeedbackLabel::KIND_SPARSE,
            wm_hash: WM.into(),
            k: 1,
            dim: DIM as u32,
            rows_a: row,
            reward: [-1.0, 0.0, 10.0][class],
            ..FeedbackLabel::default()
        };
        assert_eq!(pool.offer(&l, None), Intake::New);
    }
    let snap = pool.snapshot().expect("snapshot");
    let r = retrain(&snap, &c, None).expect("retrain");
    assert!(matches!(r.model, RewardModel::Sparse(_)));
    assert_eq!(r.curves.loss.len(), 10);
    assert_eq!(
        r.curves.heldout_accuracy.len(),
        2,
        "validation every 5 epochs"
    );
    let acc = r.manifest.metrics["heldout_accuracy"];
    assert!(acc >= 0.9, "validation accuracy {acc}");
    let v = version_message(&r.manifest, "h", "dir", WM, 0);
    assert_eq!(v.kind, RewardModelVersion::KIND_SPARSE);
    assert_eq!(v.heldout_argmax_accuracy, acc as f32);
    assert_eq!(v.heldout_equal_accuracy, RewardModelVersion::NOT_MEASURED);
}
