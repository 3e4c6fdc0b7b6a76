//! The reward models against independent definitions: the preference loss and the ensemble's
//! rewards recomputed in f64 from the stored parameters, every gradient against finite
//! differences of that f64 loss, training on noise-free synthetic labels from a known reward
//! (−1 on rows whose "grass" feature is set), the paper's two held-out accuracies, and bad input.

use dropj_model_reward::mlp::MlpSpec;
use dropj_model_reward::pref::accuracy_of;
use dropj_model_reward::{
    PrefEnsemble, PrefLabels, PrefTrainConfig, RewardError, SparseClassifier, SparseLabels,
    SparseTrainConfig, Standardizer,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One member's per-row outputs in f64, straight from PyTorch's formula
/// `y = act(x Wᵀ + b)` with LeakyReLU(0.01) hidden and tanh at the end.
fn member64(spec: &MlpSpec, p: &[f32], rows: &[f32]) -> Vec<f64> {
    let slots = spec.slots();
    let d = spec.input();
    let n = rows.len() / d;
    let mut cur: Vec<f64> = rows.iter().map(|&v| f64::from(v)).collect();
    let mut width = d;
    let layers = spec.layers();
    for l in 0..layers {
        let (w, b) = (&slots[2 * l], &slots[2 * l + 1]);
        let (o, i) = (w.shape[0], w.shape[1]);
        assert_eq!(i, width);
        let mut y = vec![0f64; n * o];
        for r in 0..n {
            for j in 0..o {
                let mut acc = f64::from(p[b.offset + j]);
                for k in 0..i {
                    acc += f64::from(p[w.offset + j * i + k]) * cur[r * i + k];
                }
                y[r * o + j] = if l + 1 < layers {
                    if acc > 0.0 { acc } else { 0.01 * acc }
                } else {
                    acc.tanh()
                };
            }
        }
        cur = y;
        width = o;
    }
    cur
}

/// The paper's loss, written from its definition: per member the batch mean of
/// −[μ·log σ(R₁−R₂) + (1−μ)·log σ(R₂−R₁)], summed over members.
fn loss64(e: &PrefEnsemble, params: &[f32], labels: &PrefLabels) -> f64 {
    let count = e.spec().param_count();
    let mut total = 0.0;
    for m in 0..e.members() {
        let p = &params[m * count..(m + 1) * count];
        let mut sum = 0.0;
        for i in 0..labels.len() {
            let (a, b, mu) = labels.pair(i);
            let r1: f64 = member64(e.spec(), p, a).iter().sum();
            let r2: f64 = member64(e.spec(), p, b).iter().sum();
            let mu = f64::from(mu);
            let ls = |x: f64| -(1.0 + (-x).exp()).ln();
            sum -= mu * ls(r1 - r2) + (1.0 - mu) * ls(r2 - r1);
        }
        total += sum / labels.len() as f64;
    }
    total
}

fn random_labels(dim: usize, k: usize, n: usize, seed: u64) -> PrefLabels {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut l = PrefLabels::new(dim, k);
    for _ in 0..n {
        let a: Vec<f32> = (0..k * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let b: Vec<f32> = (0..k * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        l.push(&a, &b, rng.random_range(0.0..=1.0)).expect("label");
    }
    l
}

#[test]
fn the_loss_matches_its_f64_definition_and_the_gradients_match_finite_differences() {
    let (dim, k) = (6, 3);
    let labels = random_labels(dim, k, 5, 1);
    let e = PrefEnsemble::new(dim, 7);
    let want = loss64(&e, e.params(), &labels);
    let got = e.loss(&labels).expect("loss");
    assert!(
        (got - want).abs() <= 1e-5 * want.abs().max(1.0),
        "loss {got} vs f64 definition {want}"
    );

    let all: Vec<usize> = (0..labels.len()).collect();
    let (l, grad) = e.loss_and_grad(&labels, &[all.clone(), all.clone(), all]);
    assert!((l - want).abs() <= 1e-5 * want.abs().max(1.0));
    let count = e.spec().param_count();
    // Central differences of the f64 loss (the denominators are the f32 steps actually taken)
    // at two step sizes: where they disagree a LeakyReLU
    // kink lies within the step (the loss is not smooth there) and the index is skipped; at
    // most a few may be.
    let fd_at = |idx: usize, h: f32| {
        let mut up = e.params().to_vec();
        up[idx] += h;
        let mut down = e.params().to_vec();
        down[idx] -= h;
        (loss64(&e, &up, &labels) - loss64(&e, &down, &labels))
            / (f64::from(up[idx]) - f64::from(down[idx]))
    };
    let slots = e.spec().slots();
    let (mut checked, mut kinks) = (0, 0);
    for m in 0..e.members() {
        // the first layer, a hidden layer and the output layer
        for s in [&slots[0], &slots[1], &slots[4], &slots[6], &slots[7]] {
            for j in (0..s.len()).step_by(s.len().div_ceil(6)) {
                let idx = m * count + s.offset + j;
                let (fd, fd_small) = (fd_at(idx, 1e-5), fd_at(idx, 1e-6));
                let tol = |v: f64| 1e-3 * v.abs().max(0.01);
                if (fd - fd_small).abs() > tol(fd) {
                    kinks += 1;
                    continue;
                }
                let an = f64::from(grad[idx]);
                assert!(
                    (fd - an).abs() <= tol(fd),
                    "member {m} {}[{j}]: analytic {an} vs finite difference {fd}",
                    s.name
                );
                checked += 1;
            }
        }
    }
    assert!(
        kinks * 10 <= checked,
        "{kinks} kinks against {checked} checks"
    );
    assert!(checked >= 3 * 20, "{checked} gradients checked");

    // the ensemble reward and its gradient with respect to the rows
    let rows: Vec<f32> = labels.pair(0).0.to_vec();
    let r64 = |x: &[f32]| -> Vec<f64> {
        let per: Vec<Vec<f64>> = (0..e.members())
            .map(|m| member64(e.spec(), e.member(m), x))
            .collect();
        (0..per[0].len())
            .map(|i| per.iter().map(|p| p[i]).sum::<f64>() / e.members() as f64)
            .collect()
    };
    let (r, dx) = e.reward_with_input_grad(&rows).expect("grad");
    let rr = e.reward(&rows).expect("reward");
    for (i, (a, b)) in r.iter().zip(r64(&rows)).enumerate() {
        assert!((f64::from(*a) - b).abs() < 1e-5, "r̂[{i}] {a} vs {b}");
        // `reward` splits the rows into blocks per core: equal up to the products' rounding.
        assert!(
            (a - rr[i]).abs() <= 1e-6 * (1.0 + a.abs()),
            "r̂[{i}] {a} vs reward() {}",
            rr[i]
        );
    }
    let fdx = |idx: usize, h: f32| {
        let mut up = rows.clone();
        up[idx] += h;
        let mut down = rows.clone();
        down[idx] -= h;
        (r64(&up)[idx / dim] - r64(&down)[idx / dim]) / (f64::from(up[idx]) - f64::from(down[idx]))
    };
    let (mut checked, mut kinks) = (0, 0);
    for (idx, &an) in dx.iter().enumerate() {
        let (fd, fd_small) = (fdx(idx, 1e-5), fdx(idx, 1e-6));
        let tol = |v: f64| 1e-3 * v.abs().max(0.01);
        if (fd - fd_small).abs() > tol(fd) {
            kinks += 1;
            continue;
        }
        let an = f64::from(an);
        assert!(
            (fd - an).abs() <= tol(fd),
            "∂r̂/∂x[{idx}]: analytic {an} vs finite difference {fd}"
        );
        checked += 1;
    }
    assert!(
        kinks * 10 <= checked,
        "{kinks} kinks against {checked} checks"
    );
    let members = e.member_rewards(&rows).expect("members");
    assert_eq!(members.len(), 3);
    assert_eq!(members[0].len(), k);
}

/// Rows of `dim` features: feature 0 is the grass indicator (set on a share of the rows, in
/// runs, as a car leaving the road does), the rest N(0,1)-like noise. Known reward: −grass.
fn grass_segment(rng: &mut ChaCha8Rng, dim: usize, k: usize) -> (Vec<f32>, f64) {
    let mut rows = vec![0f32; k * dim];
    let start = rng.random_range(0..k);
    let len = if rng.random_bool(0.6) {
        rng.random_range(0..=k)
    } else {
        0
    };
    let mut ret = 0.0;
    for t in 0..k {
        let row = &mut rows[t * dim..(t + 1) * dim];
        for v in row.iter_mut().skip(1) {
            *v = rng.random_range(-1.0..1.0);
        }
        if t >= start && t < start + len {
            row[0] = 1.0;
            ret -= 1.0;
        }
    }
    (rows, ret)
}

fn grass_labels(n: usize, dim: usize, k: usize, seed: u64) -> PrefLabels {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut l = PrefLabels::new(dim, k);
    for _ in 0..n {
        let (a, ra) = grass_segment(&mut rng, dim, k);
        let (b, rb) = grass_segment(&mut rng, dim, k);
        let mu = if ra > rb {
            1.0
        } else if ra < rb {
            0.0
        } else {
            0.5
        };
        l.push(&a, &b, mu).expect("label");
    }
    l
}

#[test]
fn trained_on_noise_free_labels_of_a_known_reward_it_ranks_held_out_pairs() {
    let (dim, k) = (16, 20);
    let train = grass_labels(384, dim, k, 11);
    let held = grass_labels(200, dim, k, 12);
    let mut e = PrefEnsemble::new(dim, 3);
    let before = e.accuracy(&held).expect("accuracy");
    let cfg = PrefTrainConfig {
        epochs: 8,
        ..PrefTrainConfig::default()
    };
    let t0 = std::time::Instant::now();
    let report = e.train(&train, &cfg, |_, _| {}).expect("train");
    let secs = t0.elapsed().as_secs_f64();
    assert_eq!(report.steps, 8 * 3, "⌈384/128⌉ = 3 steps per epoch");
    let acc = e.accuracy(&held).expect("accuracy");
    eprintln!(
        "held-out: argmax {:.3} (before {:.3}), with equal {:.3}; {} steps in {secs:.1} s; \
         loss {:.3} → {:.3}",
        acc.argmax,
        before.argmax,
        acc.with_equal,
        report.steps,
        report.epoch_loss[0],
        report.epoch_loss[report.epoch_loss.len() - 1]
    );
    assert!(acc.argmax >= 0.9, "held-out argmax accuracy {}", acc.argmax);
    assert!(report.epoch_loss[report.epoch_loss.len() - 1] < report.epoch_loss[0]);
    // the learnt reward is lower on grass rows than on road rows
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut rows = Vec::new();
    for i in 0..50 {
        let mut row: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        row[0] = if i % 2 == 0 { 1.0 } else { 0.0 };
        rows.extend(row);
    }
    let r = e.reward(&rows).expect("reward");
    let grass: f32 = r.iter().step_by(2).sum::<f32>() / 25.0;
    let road: f32 = r.iter().skip(1).step_by(2).sum::<f32>() / 25.0;
    assert!(grass < road, "r̂ on grass {grass} vs road {road}");
}

#[test]
fn accuracies_follow_the_papers_rules() {
    // p₀ = σ(R₁ − R₂); "equal" when |p₀ − p₁| = |2p₀ − 1| ≤ 0.3, i.e. |R₁ − R₂| ≤ 2·atanh(0.3)
    let edge = 2.0 * 0.3f64.atanh();
    let returns = [
        (3.0, 1.0),         // first, label first: right
        (1.0, 3.0),         // second, label first: wrong
        (0.0, edge * 0.99), // equal, label equal: right (argmax not counted)
        (0.0, edge * 1.01), // second, label equal: wrong
        (edge * 0.5, 0.0),  // equal by DROPe, first by argmax; label first
    ];
    let mus = [1.0, 0.75, 0.5, 0.5, 1.0];
    let a = accuracy_of(&returns, &mus);
    assert_eq!(a.pairs, 5);
    assert!((a.argmax - 2.0 / 3.0).abs() < 1e-12, "{}", a.argmax);
    assert!((a.with_equal - 2.0 / 5.0).abs() < 1e-12, "{}", a.with_equal);
}

#[test]
fn the_sparse_classifier_learns_grass_road_and_new_tile() {
    let dim = 8;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut labels = SparseLabels::new(dim);
    let mut held = SparseLabels::new(dim);
    for i in 0..900 {
        let mut row: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let class = rng.random_range(0..3);
        row[0] = f32::from(u8::from(class == 0)); // grass
        row[1] = f32::from(u8::from(class == 2)); // new tile
        let reward = [-1.0, 0.0, 10.0][class];
        if i < 600 {
            labels.push(&row, reward).expect("label");
        } else {
            held.push(&row, reward).expect("label");
        }
    }
    let mut c = SparseClassifier::new(dim, 1);
    let cfg = SparseTrainConfig {
        epochs: 10,
        ..SparseTrainConfig::default()
    };
    let report = c.train(&labels, &cfg).expect("train");
    assert_eq!(report.split, (480, 120));
    assert_eq!(report.validation.len(), 2, "validation at epochs 5 and 10");
    assert!([5, 10].contains(&report.best_epoch));
    let (_, acc) = c.loss(&held).expect("held-out");
    assert!(acc >= 0.95, "held-out accuracy {acc}");

    let rewards = c.class_reward(held.rows()).expect("rewards");
    for (r, &y) in rewards.iter().zip(held.classes()).take(20) {
        assert!([-1.0, 0.0, 10.0].contains(r));
        let _ = y;
    }
    let soft = c.soft_reward(held.rows()).expect("soft");
    let kl = c.disagreement(held.rows()).expect("kl");
    for (i, &y) in held.classes().iter().enumerate() {
        assert!(kl[i] >= -1e-6, "KL is never negative");
        assert!((-1.0 - 1e-4..=10.0 + 1e-4).contains(&soft[i]));
        if y == 2 {
            assert!(soft[i] > 0.0, "a new tile's soft reward {}", soft[i]);
        }
    }
}

#[test]
fn bad_input_is_refused_with_one_clear_line() {
    let e = PrefEnsemble::new(4, 0);
    let err = e.reward(&[0.0; 6]).expect_err("6 values are not rows of 4");
    assert_eq!(
        err.to_string(),
        "rows: 6 values are not whole rows of the model's input size 4"
    );
    assert!(e.reward(&[]).is_err());
    assert!(matches!(
        e.reward(&[0.0, f32::NAN, 0.0, 0.0]),
        Err(RewardError::NonFinite { index: 1, .. })
    ));
    let mut e2 = e.clone();
    let err = e2
        .train(
            &PrefLabels::new(4, 20),
            &PrefTrainConfig::default(),
            |_, _| {},
        )
        .expect_err("empty");
    assert_eq!(
        err.to_string(),
        "the label set is empty: nothing to train on"
    );
    let other = random_labels(5, 2, 2, 0);
    let err = e2
        .train(&other, &PrefTrainConfig::default(), |_, _| {})
        .expect_err("other size");
    assert_eq!(
        err.to_string(),
        "label set: 5 values are not whole rows of the model's input size 4"
    );
    assert_eq!(e2, e, "a refused training run changes nothing");
    let mut s = SparseClassifier::new(4, 0);
    let err = s
        .train(&SparseLabels::new(4), &SparseTrainConfig::default())
        .expect_err("empty");
    assert_eq!(err, RewardError::Empty);
}

#[test]
fn the_answer_error_rule_flags_corrupted_answers() {
    let (dim, k) = (16, 20);
    let train = grass_labels(384, dim, k, 21);
    let mut e = PrefEnsemble::new(dim, 5);
    let cfg = PrefTrainConfig {
        epochs: 20,
        ..PrefTrainConfig::default()
    };
    e.train(&train, &cfg, |_, _| {}).expect("train");
    // new answers from the synthetic labeller, every fifth hard answer corrupted (flipped)
    let clean = grass_labels(200, dim, k, 22);
    let mut answered = PrefLabels::new(dim, k);
    let mut corrupted = Vec::new();
    for i in 0..clean.len() {
        let (a, b, mu) = clean.pair(i);
        let flip = i % 5 == 0 && mu != 0.5;
        answered
            .push(a, b, if flip { 1.0 - mu } else { mu })
            .expect("label");
        corrupted.push(flip);
    }
    let mut table = Vec::new();
    for tau in [0.05, 0.1, 0.2, 0.3] {
        let checks = e.check_answers(&answered, tau, tau).expect("checks");
        let flagged: Vec<bool> = checks.iter().map(|c| !c.accept).collect();
        let tp = flagged
            .iter()
            .zip(&corrupted)
            .filter(|(f, c)| **f && **c)
            .count();
        let fp = flagged
            .iter()
            .zip(&corrupted)
            .filter(|(f, c)| **f && !**c)
            .count();
        let positives = corrupted.iter().filter(|c| **c).count();
        let precision = tp as f64 / (tp + fp).max(1) as f64;
        let recall = tp as f64 / positives as f64;
        table.push((tau, precision, recall, tp + fp));
    }
    for (tau, p, r, n) in &table {
        eprintln!("τ_mean = τ_std = {tau}: {n} flagged, precision {p:.3}, recall {r:.3}");
    }
    // every corrupted answer contradicts a confident model: all are caught at every τ
    assert!(table.iter().all(|&(_, _, r, _)| r >= 0.95), "{table:?}");
    // a looser threshold flags fewer clean answers (measured: precision 0.34 at 0.05, 0.92 at
    // 0.3, recall 1.0 at all four)
    assert!(table[3].1 >= table[0].1, "{table:?}");
    assert!(table[3].1 >= 0.8, "precision at τ = 0.3: {table:?}");
}

/// One sparse member's logits in f64 from PyTorch's formula (ReLU hidden, linear output).
fn sparse_member64(spec: &MlpSpec, p: &[f32], rows: &[f32]) -> Vec<f64> {
    let slots = spec.slots();
    let n = rows.len() / spec.input();
    let mut cur: Vec<f64> = rows.iter().map(|&v| f64::from(v)).collect();
    for l in 0..spec.layers() {
        let (w, b) = (&slots[2 * l], &slots[2 * l + 1]);
        let (o, i) = (w.shape[0], w.shape[1]);
        let mut y = vec![0f64; n * o];
        for r in 0..n {
            for j in 0..o {
                let mut acc = f64::from(p[b.offset + j]);
                for k in 0..i {
                    acc += f64::from(p[w.offset + j * i + k]) * cur[r * i + k];
                }
                y[r * o + j] = if l + 1 < spec.layers() {
                    acc.max(0.0)
                } else {
                    acc
                };
            }
        }
        cur = y;
    }
    cur
}

#[test]
fn the_sparse_soft_reward_and_its_input_gradient_match_f64_and_finite_differences() {
    let dim = 5;
    let c = SparseClassifier::new(dim, 9);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let rows: Vec<f32> = (0..3 * dim).map(|_| rng.random_range(-2.0..2.0)).collect();
    let count = c.spec().param_count();
    let soft64 = |x: &[f32]| -> Vec<f64> {
        let n = x.len() / dim;
        let mut out = vec![0f64; n];
        for m in 0..c.members() {
            let l = sparse_member64(c.spec(), &c.params()[m * count..(m + 1) * count], x);
            for (i, o) in out.iter_mut().enumerate() {
                let row = &l[i * 3..i * 3 + 3];
                let z: f64 = row.iter().map(|v| v.exp()).sum();
                let s: f64 = row
                    .iter()
                    .zip([-1.0, 0.0, 10.0])
                    .map(|(v, r)| v.exp() / z * r)
                    .sum();
                *o += s / c.members() as f64;
            }
        }
        out
    };
    let (soft, dx) = c.soft_reward_with_input_grad(&rows).expect("grad");
    let plain = c.soft_reward(&rows).expect("soft");
    for (i, (a, b)) in soft.iter().zip(soft64(&rows)).enumerate() {
        assert!((f64::from(*a) - b).abs() < 1e-4, "soft[{i}] {a} vs {b}");
        assert!((a - plain[i]).abs() < 1e-5);
    }
    let fdx = |idx: usize, h: f32| {
        let mut up = rows.clone();
        up[idx] += h;
        let mut down = rows.clone();
        down[idx] -= h;
        (soft64(&up)[idx / dim] - soft64(&down)[idx / dim])
            / (f64::from(up[idx]) - f64::from(down[idx]))
    };
    let (mut checked, mut kinks) = (0, 0);
    for (idx, &an) in dx.iter().enumerate() {
        let (fd, fd_small) = (fdx(idx, 1e-4), fdx(idx, 1e-5));
        let tol = |v: f64| 1e-3 * v.abs().max(0.01);
        if (fd - fd_small).abs() > tol(fd) {
            kinks += 1;
            continue;
        }
        assert!(
            (fd - f64::from(an)).abs() <= tol(fd),
            "∂soft/∂x[{idx}]: analytic {an} vs finite difference {fd}"
        );
        checked += 1;
    }
    assert!(
        kinks * 5 <= checked,
        "{kinks} kinks against {checked} checks"
    );
}

/// An ensemble of `seed` trained for 3 epochs on `standardized`, and it folded by `st`.
fn fit_and_fold(
    standardized: &PrefLabels,
    st: &Standardizer,
    seed: u64,
) -> (PrefEnsemble, PrefEnsemble) {
    let mut e = PrefEnsemble::new(standardized.dim(), seed);
    let cfg = PrefTrainConfig {
        epochs: 3,
        batch: 8,
        ..PrefTrainConfig::default()
    };
    e.train(standardized, &cfg, |_, _| {}).expect("train");
    let folded = e.folded(st).expect("fold");
    (e, folded)
}

/// Checks that `folded` gives the first sides' raw rows of `labels` the rewards `e` gives their
/// standardised rows; returns those raw rows and the rewards.
fn same_rewards_on_raw_rows(
    e: &PrefEnsemble,
    folded: &PrefEnsemble,
    labels: &PrefLabels,
    standardized: &PrefLabels,
) -> (Vec<f32>, Vec<f32>) {
    let raw: Vec<f32> = labels.rows()[0].to_vec();
    let want = e.reward(standardized.rows()[0]).expect("reward");
    let got = folded.reward(&raw).expect("reward");
    for (w, g) in want.iter().zip(&got) {
        assert!((w - g).abs() < 1e-4, "{w} vs {g}");
    }
    (raw, got)
}

#[test]
fn a_standardised_ensemble_folded_into_raw_rows_gives_the_same_rewards() {
    // Rows with very different scales per value, as [z | c | h | a] has.
    let (dim, k) = (12, 5);
    let mut labels = random_labels(dim, k, 40, 11);
    labels.map_rows(|r| {
        for (i, x) in r.iter_mut().enumerate() {
            *x = *x * (1.0 + i as f32 * 2.0) + i as f32 - 4.0;
        }
    });
    let st = Standardizer::of(&labels);
    assert!(st.std.iter().all(|&s| s >= Standardizer::MIN_STD));
    let mut standardized = labels.clone();
    st.apply(&mut standardized);
    // Standardised rows have mean ~0 and sd ~1 per value.
    let [a, b] = standardized.rows();
    let rows: Vec<f32> = a.iter().chain(b).copied().collect();
    let n = (rows.len() / dim) as f64;
    for i in 0..dim {
        let m: f64 = rows
            .iter()
            .skip(i)
            .step_by(dim)
            .map(|&x| f64::from(x))
            .sum::<f64>()
            / n;
        let v: f64 = rows
            .iter()
            .skip(i)
            .step_by(dim)
            .map(|&x| (f64::from(x) - m).powi(2))
            .sum::<f64>()
            / n;
        assert!(
            m.abs() < 1e-4 && (v - 1.0).abs() < 1e-3,
            "value {i}: mean {m}, var {v}"
        );
    }
    let (e, folded) = fit_and_fold(&standardized, &st, 5);
    let (raw, got) = same_rewards_on_raw_rows(&e, &folded, &labels, &standardized);
    // And it is a different function of raw rows than the unfolded one (the fold did work).
    let unfolded = e.reward(&raw).expect("reward");
    assert!(unfolded.iter().zip(&got).any(|(u, g)| (u - g).abs() > 1e-3));
    // A standardiser of another width is refused.
    let other = Standardizer {
        mean: vec![0.0; dim + 1],
        std: vec![1.0; dim + 1],
    };
    assert!(e.folded(&other).is_err());
}

#[test]
fn a_value_constant_over_the_labels_is_ignored_by_the_folded_ensemble() {
    // Value 4 is the brake of a D whose player never brakes: −1 on every row.
    let (dim, k, brake) = (6, 4, 4);
    let mut labels = random_labels(dim, k, 40, 3);
    labels.map_rows(|r| r[brake] = -1.0);
    let st = Standardizer::of(&labels);
    assert_eq!(st.ignored(), vec![brake]);
    assert!(st.std[brake].is_infinite());
    assert!(st.std.iter().all(|&s| s >= Standardizer::MIN_STD));
    let mut standardized = labels.clone();
    st.apply(&mut standardized);
    assert!(
        standardized.rows()[0]
            .iter()
            .skip(brake)
            .step_by(dim)
            .all(|&x| x == 0.0)
    );
    let (e, folded) = fit_and_fold(&standardized, &st, 9);
    assert!(folded.params().iter().all(|p| p.is_finite()));
    // The training rows get the trained model's rewards ...
    let (raw, got) = same_rewards_on_raw_rows(&e, &folded, &labels, &standardized);
    // ... and a brake the labels never showed changes nothing.
    let mut braking = raw.clone();
    for r in braking.chunks_exact_mut(dim) {
        r[brake] = -0.6;
    }
    assert_eq!(folded.reward(&braking).expect("reward"), got);
    // A value that varies, however little, is not ignored.
    let mut labels = random_labels(dim, k, 40, 3);
    labels.map_rows(|r| r[brake] = -1.0 + 1e-3 * r[0]);
    let st = Standardizer::of(&labels);
    assert!(st.ignored().is_empty());
    assert_eq!(st.std[brake], Standardizer::MIN_STD);
}
