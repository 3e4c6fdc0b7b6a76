//! `dropj-reward` end to end: `train` with a label file of good and bad lines in, a checkpoint
//! out whose manifest names the label file's hash, the label count, the refused count and the
//! held-out figures, which loads into the model it describes, with its curve PNGs; runs of both
//! models killed with SIGKILL and resumed; `--check-args` of `serve` and `train`.

use std::process::Command;

use dropj_model_reward::checkpoint::{self, RewardModel};
use dropj_reward_trainer::curves;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn train_writes_a_checkpoint_with_held_out_figures_and_counts_refused_labels() {
    let (dim, k) = (8, 5);
    let dir = tempfile::tempdir().expect("tempdir");
    let labels = dir.path().join("labels.jsonl");
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut lines = Vec::new();
    let segment = |rng: &mut ChaCha8Rng| {
        let mut grass = 0;
        let rows: Vec<Vec<f32>> = (0..k)
            .map(|_| {
                let mut r: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
                let g = rng.random_bool(0.4);
                r[0] = f32::from(u8::from(g));
                grass += i32::from(g);
                r
            })
            .collect();
        (rows, grass)
    };
    for _ in 0..300 {
        let (a, ga) = segment(&mut rng);
        let (b, gb) = segment(&mut rng);
        let mu = match ga.cmp(&gb) {
            std::cmp::Ordering::Less => 1.0,
            std::cmp::Ordering::Greater => 0.0,
            std::cmp::Ordering::Equal => 0.5,
        };
        lines.push(serde_json::json!({"states_a": a, "states_b": b, "mu": mu}).to_string());
    }
    lines.push(r#"{"states_a": [[0]], "states_b": [[0]], "mu": 0.5}"#.into());
    lines.push(r#"{"states_a": [], "states_b": [], "mu": 2}"#.into());
    std::fs::write(&labels, lines.join("\n")).expect("write");
    let out = dir.path().join("ckpt");
    let run = Command::new(env!("CARGO_BIN_EXE_dropj-reward"))
        .args(["train", "--input", "8", "--segment", "5", "--epochs", "20"])
        .arg("--labels")
        .arg(&labels)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run dropj-reward");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(stderr.contains("2 labels refused"), "{stderr}");
    let m = checkpoint::read_manifest(&out).expect("manifest");
    assert_eq!(m.label_count, 240, "300 good labels, 20 % held out");
    assert_eq!(m.metrics["labels_refused"], 2.0);
    assert_eq!(m.metrics["heldout_pairs"], 60.0);
    assert!(
        m.metrics["heldout_argmax_accuracy"] >= 0.9,
        "held-out argmax accuracy {}",
        m.metrics["heldout_argmax_accuracy"]
    );
    assert_eq!(m.inputs[0].role, "labels");
    assert_eq!(
        m.inputs[0].sha256,
        checkpoint::file_hash(&labels).expect("hash")
    );
    let (model, _) = checkpoint::load(&out, Some(8)).expect("load");
    assert!(matches!(model, RewardModel::Preference(_)));
    for f in [curves::LOSS_PNG, curves::ACCURACY_PNG, curves::CURVES_JSON] {
        assert!(out.join(f).is_file(), "{f} is missing");
    }
    let c: curves::Curves = serde_json::from_str(
        &std::fs::read_to_string(out.join(curves::CURVES_JSON)).expect("curves"),
    )
    .expect("curves.json");
    assert_eq!((c.loss.len(), c.heldout_accuracy.len()), (20, 20));
    assert_eq!(
        c.heldout_accuracy.last().map(|p| p.1),
        Some(m.metrics["heldout_argmax_accuracy"]),
        "the last point of the curve is the manifest's figure"
    );
    assert!(checkpoint::load(&out, Some(547)).is_err());

    // a file of only bad labels trains nothing and says why in one line
    std::fs::write(
        &labels,
        "{\"states_a\": [], \"states_b\": [], \"mu\": 0.5}\n",
    )
    .expect("write");
    let run = Command::new(env!("CARGO_BIN_EXE_dropj-reward"))
        .args(["train", "--input", "8", "--segment", "5"])
        .arg("--labels")
        .arg(&labels)
        .arg("--out")
        .arg(dir.path().join("none"))
        .output()
        .expect("run dropj-reward");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    let last = stderr.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("dropj-reward: error: ") && last.contains("no usable label (refused 1)"),
        "{stderr}"
    );
    assert!(!dir.path().join("none").exists());
}

fn write_grass_labels(path: &std::path::Path, n: usize, seed: u64) {
    let (dim, k) = (8, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let segment = |rng: &mut ChaCha8Rng| {
        let mut grass = 0;
        let rows: Vec<Vec<f32>> = (0..k)
            .map(|_| {
                let mut r: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
                let g = rng.random_bool(0.4);
                r[0] = f32::from(u8::from(g));
                grass += i32::from(g);
                r
            })
            .collect();
        (rows, grass)
    };
    let mut lines = Vec::new();
    for _ in 0..n {
        let (a, ga) = segment(&mut rng);
        let (b, gb) = segment(&mut rng);
        let mu: f32 = match ga.cmp(&gb) {
            std::cmp::Ordering::Less => 1.0,
            std::cmp::Ordering::Greater => 0.0,
            std::cmp::Ordering::Equal => 0.5,
        };
        lines.push(serde_json::json!({"states_a": a, "states_b": b, "mu": mu}).to_string());
    }
    std::fs::write(path, lines.join("\n")).expect("write labels");
}

#[test]
fn a_run_killed_with_sigkill_resumes_to_the_same_weights_as_an_uninterrupted_one() {
    let dir = killed_and_resumed(&[]);
    let m = checkpoint::read_manifest(&dir.path().join("killed")).expect("manifest");
    assert_eq!(m.members, 3, "the paper's ensemble");
    assert!(m.train.get("members").is_none(), "{}", m.train);
}

#[test]
fn a_larger_ensemble_trains_resumes_and_starts_from_the_papers_three() {
    let dir = killed_and_resumed(&["--members", "5"]);
    let out = dir.path().join("killed");
    let m = checkpoint::read_manifest(&out).expect("manifest");
    assert_eq!(m.members, 5);
    assert_eq!(m.train["members"], serde_json::json!(5), "{}", m.train);
    let (model, _) = checkpoint::load(&out, Some(8)).expect("load");
    assert_eq!(model.members(), 5);
    // The first three members start where the paper's three of the same seed start.
    let three = dropj_model_reward::PrefEnsemble::new(8, 0);
    let five = dropj_model_reward::PrefEnsemble::with_members(8, 5, 0);
    assert_eq!(five.members(), 5);
    assert_eq!(&five.params()[..three.params().len()], three.params());
    assert_ne!(
        five.member(3),
        five.member(0),
        "each member draws its own weights"
    );
    // Resuming with another ensemble size is another run: refused (on the run's own labels,
    // which `killed_and_resumed` replaced at its end).
    write_grass_labels(&dir.path().join("labels.jsonl"), 200, 8);
    let run = Command::new(env!("CARGO_BIN_EXE_dropj-reward"))
        .args(["train", "--input", "8", "--segment", "5", "--epochs", "60"])
        .arg("--labels")
        .arg(dir.path().join("labels.jsonl"))
        .arg("--out")
        .arg(&out)
        .args(["--resume", "--members", "4"])
        .output()
        .expect("run");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("another configuration"), "{stderr}");
    // The sparse classifier keeps its own size: refused in one line, nothing written.
    sparse_refuses(
        dir.path(),
        &["--members", "5"],
        "--members applies to preference",
    );
}

/// A sparse run with `flags` (options of preference ensembles only) is refused in one line
/// containing `says`, and writes nothing.
fn sparse_refuses(dir: &std::path::Path, flags: &[&str], says: &str) {
    let sparse = dir.join("sparse.jsonl");
    write_sparse_labels(&sparse, 20, 1);
    let out = dir.join("sparse-refused");
    let run = Command::new(env!("CARGO_BIN_EXE_dropj-reward"))
        .args(["train", "--model", "sparse", "--input", "8"])
        .args(flags)
        .arg("--labels")
        .arg(&sparse)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains(says), "{stderr}");
    assert!(!out.exists(), "a refused run wrote {}", out.display());
}

#[test]
fn a_standardised_run_killed_with_sigkill_resumes_to_the_same_weights() {
    let dir = killed_and_resumed(&["--standardize"]);
    let m = checkpoint::read_manifest(&dir.path().join("killed")).expect("manifest");
    assert_eq!(
        m.train["standardize"],
        serde_json::json!(true),
        "{}",
        m.train
    );
    // The sparse classifier has no standardised form: refused in one line, nothing written.
    sparse_refuses(
        dir.path(),
        &["--standardize"],
        "--standardize applies to preference",
    );
}

/// Trains to the end once, and once killed with SIGKILL after epoch 3 and resumed; both end
/// with the same content hash. Returns the directory (`whole`, `killed`).
fn killed_and_resumed(flags: &'static [&'static str]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    let labels = dir.path().join("labels.jsonl");
    write_grass_labels(&labels, 200, 8);
    let train = |out: &std::path::Path, extra: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_dropj-reward"));
        c.args(["train", "--input", "8", "--segment", "5", "--epochs", "60"])
            .arg("--labels")
            .arg(&labels)
            .arg("--out")
            .arg(out)
            .args(flags)
            .args(extra)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped());
        c
    };
    let whole = dir.path().join("whole");
    let run = train(&whole, &[]).output().expect("run");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let want = checkpoint::read_manifest(&whole).expect("manifest");

    let killed = dir.path().join("killed");
    let mut child = train(&killed, &[]).spawn().expect("spawn");
    let t0 = std::time::Instant::now();
    let mut at_kill = 0;
    while at_kill < 3 && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(2));
        at_kill = checkpoint::read_manifest(&killed)
            .ok()
            .and_then(|m| m.progress)
            .map_or(0, |p| p.epochs_done);
    }
    let sent = child.kill(); // SIGKILL
    let _ = child.wait();
    sent.expect("SIGKILL");
    assert!(at_kill >= 3, "no checkpoint after 60 s");
    assert!(
        at_kill < 60,
        "killed after epoch {at_kill}: the run had already finished"
    );
    let run = train(&killed, &["--resume"]).output().expect("resume");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(stderr.contains("resuming"), "{stderr}");
    let got = checkpoint::read_manifest(&killed).expect("manifest");
    assert_eq!(
        got.content_hash, want.content_hash,
        "killed after epoch {at_kill} and resumed: other weights"
    );
    assert_eq!(
        got.metrics["heldout_argmax_accuracy"],
        want.metrics["heldout_argmax_accuracy"]
    );
    let adam_files = std::fs::read_dir(&killed)
        .expect("dir")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("adam-"))
        .count();
    assert_eq!(adam_files, 1, "stale optimiser states are removed");

    // resuming on other labels is refused in one line
    write_grass_labels(&labels, 200, 9);
    let run = train(&killed, &["--resume"]).output().expect("resume");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("was trained on another label file"),
        "{stderr}"
    );
    dir
}

fn write_sparse_labels(path: &std::path::Path, n: usize, seed: u64) {
    let dim = 8;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut lines = Vec::new();
    for i in 0..n {
        let class = i % 3;
        let mut row: Vec<f32> = (0..dim).map(|_| rng.random_range(-0.5..0.5)).collect();
        row[class] += 1.5;
        let reward = [-1.0, 0.0, 10.0][class];
        lines.push(serde_json::json!({"row": row, "reward": reward}).to_string());
    }
    std::fs::write(path, lines.join("\n")).expect("write labels");
}

#[test]
fn a_sparse_run_killed_with_sigkill_resumes_to_the_same_weights_as_an_uninterrupted_one() {
    let dir = tempfile::tempdir().expect("tempdir");
    let labels = dir.path().join("sparse.jsonl");
    write_sparse_labels(&labels, 150, 3);
    let train = |out: &std::path::Path, extra: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_dropj-reward"));
        c.args([
            "train", "--model", "sparse", "--input", "8", "--epochs", "60",
        ])
        .arg("--labels")
        .arg(&labels)
        .arg("--out")
        .arg(out)
        .args(extra)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped());
        c
    };
    let whole = dir.path().join("whole");
    let run = train(&whole, &[]).output().expect("run");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let want = checkpoint::read_manifest(&whole).expect("manifest");
    assert!(
        want.metrics["heldout_accuracy"] >= 0.9,
        "{:?}",
        want.metrics
    );
    assert!(whole.join(curves::ACCURACY_PNG).is_file());

    let killed = dir.path().join("killed");
    let mut child = train(&killed, &[]).spawn().expect("spawn");
    let t0 = std::time::Instant::now();
    let mut at_kill = 0;
    while at_kill < 10 && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(2));
        at_kill = checkpoint::read_manifest(&killed)
            .ok()
            .and_then(|m| m.progress)
            .map_or(0, |p| p.epochs_done);
    }
    let sent = child.kill(); // SIGKILL
    let _ = child.wait();
    sent.expect("SIGKILL");
    assert!(at_kill >= 10, "no checkpoint after 60 s");
    assert!(
        at_kill < 60,
        "killed after epoch {at_kill}: the run had already finished"
    );
    let run = train(&killed, &["--resume"]).output().expect("resume");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(stderr.contains("resuming"), "{stderr}");
    let got = checkpoint::read_manifest(&killed).expect("manifest");
    assert_eq!(
        got.content_hash, want.content_hash,
        "killed after epoch {at_kill} and resumed: other weights"
    );
    assert_eq!(got.metrics["best_epoch"], want.metrics["best_epoch"]);
    let (model, _) = checkpoint::load_sparse(&killed, 8).expect("load");
    assert_eq!(model.members(), 4);

    // a preference checkpoint is not a sparse run to resume
    let pref = dir.path().join("pref.jsonl");
    write_grass_labels(&pref, 20, 1);
    let p_out = dir.path().join("p");
    let run = Command::new(env!("CARGO_BIN_EXE_dropj-reward"))
        .args(["train", "--input", "8", "--segment", "5", "--epochs", "1"])
        .arg("--labels")
        .arg(&pref)
        .arg("--out")
        .arg(&p_out)
        .output()
        .expect("run");
    assert!(run.status.success());
    let run = train(&p_out, &["--resume"]).output().expect("resume");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("not a sparse classifier"), "{stderr}");
}

#[test]
fn check_args_reports_every_problem_without_starting() {
    let dir = tempfile::tempdir().expect("tempdir");
    let check = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_dropj-reward"))
            .arg("--check-args")
            .args(args)
            .output()
            .expect("run dropj-reward");
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let out = dir.path().join("serve");
    let out_s = out.to_str().expect("utf-8 path");
    let (code, stderr) = check(&["serve", "--out", out_s]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(!out.exists(), "a check creates nothing");
    let (code, stderr) = check(&[
        "serve",
        "--out",
        out_s,
        "--retrain-every",
        "0",
        "--heldout",
        "1.5",
        "--tau-mean=-1",
        "--tau-std",
        "0.1",
        "--broker",
        "a/b",
        "--connect",
        "tcp/127.0.0.1:99999",
    ]);
    assert_eq!(code, Some(2), "{stderr}");
    for want in [
        "--retrain-every must be at least 1",
        "--heldout 1.5 is not in [0, 1)",
        "--tau-mean -1 must be a number",
        "--broker",
        "99999",
    ] {
        assert!(stderr.contains(want), "{want:?} not in {stderr}");
    }
    assert!(
        stderr.lines().all(|l| l.starts_with("dropj-reward: ")),
        "{stderr}"
    );
    let (code, stderr) = check(&["serve", "--out", out_s, "--tau-mean", "0.1"]);
    assert_eq!(code, Some(2), "--tau-mean needs --tau-std: {stderr}");
    let (code, stderr) = check(&["train", "--labels", "/nonexistent.jsonl", "--out", out_s]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("no such file"), "{stderr}");
}
