//! `eval --diagnose`: the oracle's true scores are those of a direct rollout of the same
//! actions from the same seeded track (a candidate that steers into the grass ranks last), the
//! oracle drives better than the constant policy on a real track, and end to end on loopback
//! the oracle row, `diagnose.md` / `diagnose.csv` / `diagnose-replans.csv` appear with Spearman
//! values in [−1, 1] and an in-process simulator that matched the bus simulator on every step.

use dropj_env::Env;
use dropj_eval::diagnose::{
    Oracle, PlanSpec, Roller, Shadow, ShadowedEnv, TrueRule, argmax_first, sim_config,
};
use dropj_eval::runner::{EnvClient, EvalError, ResetOut, StepOut, run_episode};
use dropj_mpc_controller::candidates::{CandidateSet, EnvKind, H_PREFERENCE, REPLAN_EVERY};
use dropj_mpc_controller::policy::Constant;
use dropj_protocol::msg::{CarAction, CarTelemetry, EpisodeEvent, Header, Image, Time};
use dropj_simulator::CarEnv;
use dropj_simulator::driver::{DriverConfig, ScriptedDriver};
use std::process::Command;

const SEED: u64 = 5;

fn act(steer: f32, gas: f32, brake: f32) -> CarAction {
    CarAction { steer, gas, brake }
}

/// The sum of rewards and crash steps of `prefix` then `tail` from a fresh reset of `SEED`,
/// counting only `tail`'s steps.
fn direct(prefix: &[CarAction], tail: &[CarAction]) -> (f64, u32) {
    let mut env = CarEnv::new(sim_config("cr").expect("cr"));
    env.reset(Some(SEED)).expect("reset");
    for a in prefix {
        env.step(a).expect("prefix step");
    }
    let (mut ret, mut crashes) = (0.0, 0);
    for a in tail {
        let s = env.step(a).expect("step");
        ret += f64::from(s.reward);
        crashes += u32::from(s.info.crash);
        if s.end.is_some() {
            break;
        }
    }
    (ret, crashes)
}

#[test]
fn oracle_scores_are_direct_rollouts_and_a_candidate_into_the_grass_ranks_last() {
    let cfg = sim_config("cr").expect("cr");
    let mut env = CarEnv::new(cfg.clone());
    env.reset(Some(SEED)).expect("reset");
    let mut driver = ScriptedDriver::new(
        DriverConfig {
            excursions_per_min: 0.0,
            key_noise: 0.0,
            ..Default::default()
        },
        1,
    );
    // The driver brings the car up to speed on the road.
    let mut prefix = Vec::new();
    for _ in 0..150 {
        let a = driver.act(&env);
        env.step(&a).expect("drive");
        prefix.push(a);
    }
    let snap = env.snapshot().expect("snapshot");
    let h = 60;
    // Candidate 0: the driver's own next actions (stays on the road).
    let mut ahead = CarEnv::new(cfg.clone());
    ahead.restore(&snap);
    let mut d2 = driver.clone();
    let follow: Vec<CarAction> = (0..h)
        .map(|_| {
            let a = d2.act(&ahead);
            ahead.step(&a).expect("ahead");
            a
        })
        .collect();
    let cands = CandidateSet {
        horizon: h,
        seqs: vec![
            follow,
            vec![act(0.0, 0.2, 0.0); h],
            vec![act(1.0, 1.0, 0.0); h],
            vec![act(-1.0, 1.0, 0.0); h],
        ],
    };
    let rule = TrueRule::default();
    let quiet = Roller::new(&cfg, false)
        .roll(&snap, &cands, &rule, false)
        .expect("roll");
    let rendered = Roller::new(&cfg, true)
        .roll(&snap, &cands, &rule, true)
        .expect("roll rendered");
    for (i, (q, r)) in quiet.iter().zip(&rendered).enumerate() {
        let (ret, crashes) = direct(&prefix, &cands.seqs[i]);
        assert_eq!(
            q.reward, ret,
            "candidate {i}: snapshot rollout = direct rollout"
        );
        assert_eq!(q.crash_steps, crashes, "candidate {i}");
        assert_eq!(
            (q.score, q.crash_steps),
            (r.score, r.crash_steps),
            "rendering does not change the physics"
        );
        assert_eq!(q.score, q.reward, "no penalty: the score is the return");
        assert_eq!(r.frames.len(), h - 1, "frames after actions 1 … H − 1");
        assert_eq!(r.frames[0].len(), 84 * 84 * 3);
    }
    let scores: Vec<f64> = quiet.iter().map(|f| f.score).collect();
    println!(
        "true scores {scores:?}, crash steps {:?}",
        quiet.iter().map(|f| f.crash_steps).collect::<Vec<_>>()
    );
    assert_eq!(quiet[0].crash_steps, 0, "the driver stays on the road");
    assert!(quiet[0].reward > 0.0, "and reaches new tiles");
    for i in [2, 3] {
        assert!(
            quiet[i].crash_steps > 10,
            "full steer at full gas goes to grass"
        );
        assert!(
            scores[i] < scores[0].min(scores[1]),
            "the grass candidates rank last: {scores:?}"
        );
    }
    assert!(
        argmax_first(&scores) < 2,
        "a road candidate is the oracle's pick"
    );
    // A grass penalty lowers exactly the off-road steps.
    let pen = Roller::new(&cfg, false)
        .roll(&snap, &cands, &TrueRule { grass_penalty: 2.0 }, false)
        .expect("penalty");
    for (p, q) in pen.iter().zip(&quiet) {
        assert_eq!(p.score, q.score - 2.0 * f64::from(q.crash_steps));
    }
}

/// The in-process simulator as an `EnvClient` (what the bus simulator answers), for driving
/// the oracle through `run_episode` without a bus.
struct Local(CarEnv);

fn image(data: Vec<u8>) -> Image {
    Image {
        header: Header {
            stamp: Time::from_nanos(0),
            frame_id: "env0".into(),
        },
        width: 84,
        height: 84,
        encoding: "rgb8".into(),
        step: 84 * 3,
        data,
        ..Default::default()
    }
}

impl EnvClient for Local {
    fn reset(&mut self, seed: u64) -> Result<ResetOut, EvalError> {
        let (f, _) = self
            .0
            .reset(Some(seed))
            .map_err(|e| EvalError::Env(e.to_string()))?;
        Ok(ResetOut {
            seed,
            env_id: "cr".into(),
            obs: image(f.data),
            telemetry: CarTelemetry::default(),
        })
    }
    fn step(&mut self, a: &CarAction) -> Result<StepOut, EvalError> {
        let s = self.0.step(a).map_err(|e| EvalError::Env(e.to_string()))?;
        let m = self.0.metrics();
        Ok(StepOut {
            reward: s.reward,
            done: s.end.is_some(),
            crash: s.info.crash,
            obs: image(s.obs.data),
            telemetry: CarTelemetry::default(),
            episode: EpisodeEvent {
                seed: SEED,
                steps: m.steps,
                episode_return: m.episode_return,
                grass_rate: m.grass_rate(),
                tiles_visited: m.tiles_visited,
                ..Default::default()
            },
        })
    }
}

#[test]
fn the_oracle_plans_on_its_shadow_and_beats_the_constant_policy() {
    let cfg = sim_config("cr").expect("cr");
    let shadow = Shadow::shared(cfg.clone());
    let spec = PlanSpec {
        env: EnvKind::Cr,
        horizon: H_PREFERENCE,
        replan_every: REPLAN_EVERY,
        seed: 0,
    };
    let mut oracle = Oracle::new(shadow.clone(), spec, TrueRule::default()).expect("oracle");
    let mut inner = Local(CarEnv::new(cfg.clone()));
    let steps = Some(300);
    let o = {
        let mut env = ShadowedEnv::new(&mut inner, shadow.clone());
        run_episode(&mut env, &mut oracle, SEED, steps, None).expect("oracle episode")
    };
    let c = run_episode(&mut inner, &mut Constant, SEED, steps, None).expect("constant");
    println!("oracle {o:?}\nconstant {c:?}");
    assert_eq!(o.method, "oracle");
    assert_eq!(o.safe_actions, 0, "the shadow stayed in step");
    let s = shadow.lock().expect("shadow");
    assert_eq!(s.mismatches, 0);
    assert_eq!(s.compared, 301);
    assert!(
        o.episode_return > c.episode_return,
        "oracle {} vs constant {}",
        o.episode_return,
        c.episode_return
    );
    let replans = o
        .extras
        .iter()
        .find(|(k, _)| k == "replans")
        .map(|(_, v)| *v)
        .expect("replans");
    assert_eq!(replans, 75.0, "one replan every R = 4 steps");
    let tied = o
        .extras
        .iter()
        .find(|(k, _)| k == "tied_replans")
        .map(|(_, v)| *v)
        .expect("tied_replans");
    assert!(
        (0.0..1.0).contains(&tied),
        "a share, and not every replan tied: {tied}"
    );
}

#[test]
fn a_shadow_on_another_track_is_caught_and_stops_the_oracle() {
    let cfg = sim_config("cr").expect("cr");
    let shadow = Shadow::shared(cfg.clone());
    let spec = PlanSpec {
        env: EnvKind::Cr,
        horizon: H_PREFERENCE,
        replan_every: REPLAN_EVERY,
        seed: 0,
    };
    let mut oracle = Oracle::new(shadow.clone(), spec, TrueRule::default()).expect("oracle");
    // The "bus simulator" ends every reset on another seed than the one asked for.
    struct Other(Local);
    impl EnvClient for Other {
        fn reset(&mut self, seed: u64) -> Result<ResetOut, EvalError> {
            self.0.reset(seed + 1)
        }
        fn step(&mut self, a: &CarAction) -> Result<StepOut, EvalError> {
            self.0.step(a)
        }
    }
    let mut inner = Other(Local(CarEnv::new(cfg)));
    let mut env = ShadowedEnv::new(&mut inner, shadow.clone());
    let r = run_episode(&mut env, &mut oracle, SEED, Some(20), None).expect("episode");
    assert!(shadow.lock().expect("shadow").mismatches >= 1);
    assert_eq!(r.safe_actions, 20, "no plan from a shadow out of step");
}

fn read(path: &std::path::Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn eval_diagnose_adds_the_oracle_row_and_writes_the_fidelity_figures() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (wm, rw, out) = (
        tmp.path().join("wm"),
        tmp.path().join("rw"),
        tmp.path().join("eval"),
    );
    let (input, hash) = dropj_tests::fixtures::world_model(&wm);
    dropj_tests::fixtures::reward(&rw, input, &hash);
    let o = Command::new(env!("CARGO_BIN_EXE_dropj-eval"))
        .args(["--wm", wm.to_str().expect("utf8")])
        .args(["--reward", rw.to_str().expect("utf8")])
        .args(["--seeds", "3..4", "--max-steps", "80", "--diagnose"])
        .args([
            "--diagnose-every",
            "1",
            "--out",
            out.to_str().expect("utf8"),
        ])
        .output()
        .expect("run dropj-eval");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    println!("{stdout}\n{stderr}");
    assert!(o.status.success(), "eval --diagnose failed: {stderr}");
    for m in ["mpc", "oracle", "constant"] {
        assert!(
            stdout.contains(&format!("{m:>8} track   3")),
            "{m}: {stdout}"
        );
    }
    let table = read(&out.join("table.md"));
    assert!(table.contains("oracle"), "{table}");
    assert!(out.join("recordings/oracle.mcap").is_file());
    let md = read(&out.join("diagnose.md"));
    assert!(md.contains("| oracle |") && md.contains("| mpc |"), "{md}");
    assert!(md.contains("| pace |"), "{md}");
    assert!(stdout.contains("Oracle MPC"), "printed next to the table");
    // The shadow matched the bus simulator on every step of both shadowed methods.
    let steps = 2 * 2 * (80 + 1);
    assert!(
        md.contains(&format!("on {steps} of {steps} compared steps")),
        "{md}"
    );
    let csv = read(&out.join("diagnose.csv"));
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 2, "one row per mpc episode: {csv}");
    for r in &rows {
        let f: Vec<&str> = r.split(',').collect();
        assert_eq!(f[1], "20", "80 steps, a replan every 4: {r}");
        assert_eq!(f[2], "20", "every replan diagnosed: {r}");
    }
    let reps = read(&out.join("diagnose-replans.csv"));
    let mut defined = 0;
    for line in reps.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        for col in [3, 4, 5] {
            if f[col].is_empty() {
                continue;
            }
            let v: f64 = f[col].parse().expect("a number");
            assert!((-1.0..=1.0).contains(&v), "ρ {v} in {line}");
            defined += 1;
        }
        let truth: Vec<f64> = f[11]
            .split(' ')
            .map(|x| x.parse().expect("score"))
            .collect();
        assert_eq!(truth.len(), 15, "S = 15 true scores");
        let pace: f64 = f[13].parse().expect("every replan has a pace");
        assert!((0.0..=1.0).contains(&pace), "pace {pace} in {line}");
        assert_eq!(f[14].split(' ').count(), 15, "a pace per candidate: {line}");
    }
    assert_eq!(reps.lines().count(), 1 + 40);
    assert!(defined > 0, "some ρ is defined: {reps}");
    let last = stdout.lines().last().expect("output");
    assert!(last.starts_with("table: "), "{last}");
}

#[test]
fn check_args_refuses_bad_diagnose_settings() {
    let o = Command::new(env!("CARGO_BIN_EXE_dropj-eval"))
        .args(["--check-args", "--method", "constant", "--diagnose"])
        .args(["--diagnose-every", "0", "--oracle-horizon", "1"])
        .arg("--oracle-grass-penalty=-1")
        .output()
        .expect("run dropj-eval");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    for needle in [
        "--diagnose-every 0",
        "--oracle-horizon",
        "--oracle-grass-penalty -1",
    ] {
        assert!(stderr.contains(needle), "{needle}: {stderr}");
    }
    let o = Command::new(env!("CARGO_BIN_EXE_dropj-eval"))
        .args(["--check-args", "--method", "constant", "--diagnose"])
        .output()
        .expect("run dropj-eval");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}
