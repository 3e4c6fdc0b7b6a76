//! The [`Policy`] trait every evaluated method implements (one action per real environment step
//! from the preprocessed 84×84 observation), and the baselines that need no model: the constant
//! [0, 0.2, 0] policy (the planner's tie-break default), seeded uniform random actions. The MPC
//! policy wraps the planner's `Controller`; the simulator's scripted driver needs the
//! simulator's own state and is run by the simulator itself (see `eval.rs`).

use dropj_protocol::msg::CarAction;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The safe action the watchdog publishes: no steering, no gas, brake (the keyboard's brake
/// value; ≥ 0.9 would lock the wheels).
pub const SAFE_ACTION: CarAction = CarAction {
    steer: 0.0,
    gas: 0.0,
    brake: 0.8,
};

/// The constant baseline and the planner's first candidate: straight on, gas 0.2.
pub const CONSTANT_ACTION: CarAction = CarAction {
    steer: 0.0,
    gas: 0.2,
    brake: 0.0,
};

/// What a policy sees at one step.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// The preprocessed frame, 84×84 RGB, row-major (`width * height * 3` bytes).
    pub frame: &'a [u8],
    /// Frame width, px.
    pub width: u32,
    /// Frame height, px.
    pub height: u32,
    /// Step index within the episode (0 right after reset).
    pub step: u32,
}

/// Why a policy produced no action for an observation (the caller counts it and acts safely).
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The observation is not usable (wrong size, NaN after preprocessing, …).
    #[error("bad observation: {0}")]
    BadObservation(String),
    /// The policy itself failed (model error).
    #[error("policy failed: {0}")]
    Failed(String),
    /// The policy could not be set up from its flags (a missing model, an unknown name).
    #[error("{0}")]
    Setup(String),
}

/// One evaluated method: called once per real environment step.
pub trait Policy {
    /// Short name used in tables and file names (`mpc`, `constant`, `random`).
    fn name(&self) -> String;
    /// A new episode begins (its track seed); clears per-episode state.
    fn reset(&mut self, seed: u64);
    /// The action for this observation.
    fn act(&mut self, obs: &Observation<'_>) -> Result<CarAction, PolicyError>;
    /// Per-episode extra figures (column name → value), read after the episode; each becomes a
    /// column of the table (diagnostics add theirs here).
    fn episode_extras(&self) -> Vec<(String, f64)> {
        Vec::new()
    }
    /// The env executed `a` instead of the last action returned (the watchdog's safe action).
    fn executed(&mut self, _a: &CarAction) {}
    /// What the policy expects to see next, as decoded frames (`width`, `height`, one rgb8
    /// frame each), for a viewer; `None` when it has no model of the future.
    fn dream_frames(&mut self) -> Option<DreamFrames> {
        None
    }
}

/// Decoded frames of a predicted future: width, height and one rgb8 frame per step.
pub type DreamFrames = (u32, u32, Vec<Vec<u8>>);

/// The constant [0, 0.2, 0] policy.
#[derive(Debug, Default, Clone)]
pub struct Constant;

impl Policy for Constant {
    fn name(&self) -> String {
        "constant".into()
    }
    fn reset(&mut self, _seed: u64) {}
    fn act(&mut self, _obs: &Observation<'_>) -> Result<CarAction, PolicyError> {
        Ok(CONSTANT_ACTION)
    }
}

/// Uniform random actions over the action space (steer in [−1, 1], gas and brake in [0, 1]),
/// seeded per episode from `seed ^ episode seed`, so a run is reproducible.
#[derive(Debug, Clone)]
pub struct UniformRandom {
    seed: u64,
    rng: ChaCha8Rng,
}

impl UniformRandom {
    /// A random policy whose streams derive from `seed`.
    pub fn new(seed: u64) -> Self {
        UniformRandom {
            seed,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl Policy for UniformRandom {
    fn name(&self) -> String {
        "random".into()
    }
    fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(self.seed ^ seed.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    }
    fn act(&mut self, _obs: &Observation<'_>) -> Result<CarAction, PolicyError> {
        Ok(CarAction {
            steer: self.rng.random_range(-1.0..=1.0),
            gas: self.rng.random_range(0.0..=1.0),
            brake: self.rng.random_range(0.0..=1.0),
        })
    }
}

/// Checks an observation's shape before a model sees it.
pub fn check_observation(obs: &Observation<'_>) -> Result<(), PolicyError> {
    let want = obs.width as usize * obs.height as usize * 3;
    if obs.frame.len() != want || obs.width == 0 {
        return Err(PolicyError::BadObservation(format!(
            "{} bytes for a {}x{} rgb8 frame (want {want})",
            obs.frame.len(),
            obs.width,
            obs.height
        )));
    }
    Ok(())
}

/// The simulator's env names (`cr`, `ocr-chuck`, `ocr-cars`) as the planner's candidate sets
/// (`cr`, `chuckc`, `chuckccar`).
pub fn planner_env(env: &str) -> Result<crate::candidates::EnvKind, PolicyError> {
    let name = match env {
        "cr" => "cr",
        "ocr-chuck" | "chuckc" => "chuckc",
        "ocr-cars" | "chuckccar" => "chuckccar",
        other => other,
    };
    name.parse().map_err(PolicyError::Failed)
}

/// How the MPC plans: the paper's settings by default (`Default`: seed 0, R = 4, H by the
/// reward model's kind, the 15 candidates).
#[derive(Debug, Clone, PartialEq)]
pub struct PlannerOptions {
    /// Seed of the candidate stream.
    pub seed: u64,
    /// Plan with a reward model recorded against another world model (experiments only).
    pub allow_wm_mismatch: bool,
    /// R: replan every R steps.
    pub replan_every: usize,
    /// H; `None`: 15 for a preference model, 25 for a sparse one.
    pub horizon: Option<usize>,
    /// The cross-entropy method instead of the 15 candidates.
    pub cem: bool,
    /// Ensemble pessimism κ: reward mean − κ·std (0: the paper's mean).
    pub pessimism: f32,
    /// Scores within this much of the best count as tied, ties to the first (0: the paper).
    pub tie_tolerance: f32,
    /// The winner must beat the first candidate in every reward member's own score.
    pub tie_agreement: bool,
    /// A braking winner must beat the best non-braking candidate by more than this.
    pub brake_margin: f32,
    /// (c, h) reset every this many steps (the paper: 50).
    pub reset_every: usize,
    /// Replay the last this many (μ, a) into a reset (c, h) (0: the paper's zero state).
    pub warm_start: usize,
}

impl Default for PlannerOptions {
    fn default() -> Self {
        PlannerOptions {
            seed: 0,
            allow_wm_mismatch: false,
            replan_every: crate::candidates::REPLAN_EVERY,
            horizon: None,
            cem: false,
            pessimism: 0.0,
            tie_tolerance: 0.0,
            tie_agreement: false,
            brake_margin: 0.0,
            reset_every: crate::candidates::RESET_EVERY,
            warm_start: 0,
        }
    }
}

/// The controller's settings for `env` from the planner options of the command line.
fn controller_config(
    env: &str,
    opts: &PlannerOptions,
) -> Result<crate::controller::ControllerConfig, PolicyError> {
    Ok(crate::controller::ControllerConfig {
        env: planner_env(env)?,
        seed: opts.seed,
        allow_wm_mismatch: opts.allow_wm_mismatch,
        replan_every: opts.replan_every,
        horizon: opts.horizon,
        pessimism: opts.pessimism,
        tie_tolerance: opts.tie_tolerance,
        tie_agreement: opts.tie_agreement,
        brake_margin: opts.brake_margin,
        reset_every: opts.reset_every,
        warm_start: opts.warm_start,
        mode: if opts.cem {
            crate::controller::PlanMode::Cem(Default::default())
        } else {
            crate::controller::PlanMode::Paper
        },
        ..Default::default()
    })
}

/// MPC through the world model and the learned reward: the planner's [`Controller`], with the
/// per-episode planning figures (replans, mean plan time, refused observations) as extra
/// columns, and the winner's latents decoded for the dream viewer.
///
/// [`Controller`]: crate::controller::Controller
pub struct Mpc {
    name: &'static str,
    ctl: crate::controller::Controller,
    decoder: Option<(dropj_model_wm::WorldModel, burn::prelude::Device)>,
    at_reset: crate::controller::ControllerStats,
}

impl Mpc {
    /// Loads both checkpoints; refuses a reward model of another input size or one trained on
    /// another world model (unless `allow_wm_mismatch`).
    pub fn load(
        wm: &std::path::Path,
        reward: &std::path::Path,
        env: &str,
        opts: &PlannerOptions,
    ) -> Result<Mpc, PolicyError> {
        let ctl = crate::controller::Controller::load(wm, reward, controller_config(env, opts)?)
            .map_err(|e| PolicyError::Failed(e.to_string()))?;
        Ok(Mpc {
            name: "mpc",
            ctl,
            decoder: None,
            at_reset: Default::default(),
        })
    }

    /// The same planner through the world model of `wm`, scored by the pixel rule on the
    /// dream's decoded frames instead of a learned reward ([`crate::pixelrule`]); H defaults
    /// to the preference models' 15.
    pub fn pixel_rule(
        wm: &std::path::Path,
        env: &str,
        opts: &PlannerOptions,
        sight: dropj_vision::sight::Sight,
    ) -> Result<Mpc, PolicyError> {
        let cfg = controller_config(env, opts)?;
        let device = dropj_model_wm::device(false);
        let (model, _) = dropj_model_wm::checkpoint::load(wm, None, &device)
            .map_err(|e| PolicyError::Failed(format!("{}: {e}", wm.display())))?;
        let net = dropj_model_wm::hostnet::HostWorldModel::from_burn(&model)
            .map_err(|e| PolicyError::Failed(e.to_string()))?;
        let scorer =
            crate::pixelrule::PixelRuleScorer::new(model, device, net.size_px(), cfg.env, sight);
        let horizon = cfg.horizon.unwrap_or(crate::candidates::H_PREFERENCE);
        let ctl = crate::controller::Controller::with_scorer(net, Box::new(scorer), horizon, cfg)
            .map_err(|e| PolicyError::Failed(e.to_string()))?;
        Ok(Mpc {
            name: crate::pixelrule::NAME,
            ctl,
            decoder: None,
            at_reset: Default::default(),
        })
    }

    /// Also loads the world model's decoder, so [`Policy::dream_frames`] can show the plan.
    pub fn with_decoder(mut self, wm: &std::path::Path) -> Result<Mpc, PolicyError> {
        let device = dropj_model_wm::device(false);
        let (model, _) = dropj_model_wm::checkpoint::load(wm, None, &device)
            .map_err(|e| PolicyError::Failed(format!("{}: {e}", wm.display())))?;
        self.decoder = Some((model, device));
        Ok(self)
    }

    /// The controller.
    pub fn controller(&self) -> &crate::controller::Controller {
        &self.ctl
    }
}

impl Policy for Mpc {
    fn name(&self) -> String {
        self.name.into()
    }
    fn reset(&mut self, seed: u64) {
        self.ctl.reset_episode(seed);
        self.at_reset = self.ctl.stats().clone();
    }
    fn act(&mut self, obs: &Observation<'_>) -> Result<CarAction, PolicyError> {
        check_observation(obs)?;
        self.ctl.step(obs.frame).map_err(|e| match e {
            crate::MpcError::NonFinite { .. } | crate::MpcError::Frame(_) => {
                PolicyError::BadObservation(e.to_string())
            }
            e => PolicyError::Failed(e.to_string()),
        })
    }
    fn executed(&mut self, a: &CarAction) {
        self.ctl.executed(*a);
    }
    fn episode_extras(&self) -> Vec<(String, f64)> {
        let (now, then) = (self.ctl.stats(), &self.at_reset);
        let replans = now.replans - then.replans;
        vec![
            ("replans".into(), replans as f64),
            (
                "plan_ms".into(),
                1e3 * (now.plan_secs - then.plan_secs) / (replans.max(1) as f64),
            ),
            ("refused_obs".into(), (now.refused - then.refused) as f64),
        ]
    }
    fn dream_frames(&mut self) -> Option<DreamFrames> {
        use burn::prelude::{Tensor, TensorData};
        let (model, device) = self.decoder.as_ref()?;
        let plan = self.ctl.last_plan()?;
        let d = model.z_dim();
        let flat: Vec<f32> = plan
            .latents
            .iter()
            .flat_map(|z| z.iter().copied())
            .collect();
        if plan.latents.is_empty() || flat.len() != d * plan.latents.len() {
            return None;
        }
        let z = Tensor::from_data(TensorData::new(flat, [plan.latents.len(), d]), device);
        let frames = dropj_model_wm::frames::tensor_to_frames(model.decode(z)).ok()?;
        let side = frames
            .first()
            .map(|f| ((f.len() / 3) as f64).sqrt() as u32)?;
        Some((side, side, frames))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(frame: &[u8]) -> Observation<'_> {
        Observation {
            frame,
            width: 2,
            height: 2,
            step: 0,
        }
    }

    #[test]
    fn random_actions_are_in_range_seeded_and_differ_between_episodes() {
        let f = [0u8; 12];
        let mut a = UniformRandom::new(7);
        let mut b = UniformRandom::new(7);
        a.reset(3);
        b.reset(3);
        let xs: Vec<CarAction> = (0..200).map(|_| a.act(&obs(&f)).expect("act")).collect();
        let ys: Vec<CarAction> = (0..200).map(|_| b.act(&obs(&f)).expect("act")).collect();
        assert_eq!(xs, ys, "same seeds, same actions");
        assert!(xs.iter().all(|x| dropj_env::validate_action(x).is_ok()));
        assert!(xs.iter().any(|x| x.steer < -0.5) && xs.iter().any(|x| x.steer > 0.5));
        b.reset(4);
        let zs: Vec<CarAction> = (0..200).map(|_| b.act(&obs(&f)).expect("act")).collect();
        assert_ne!(xs, zs, "another episode, other actions");
    }

    #[test]
    fn constant_is_the_tie_break_default_and_the_safe_action_brakes() {
        let f = [0u8; 12];
        let mut c = Constant;
        assert_eq!(c.act(&obs(&f)).expect("act"), CONSTANT_ACTION);
        assert_eq!((SAFE_ACTION.gas, SAFE_ACTION.brake > 0.0), (0.0, true));
        assert!(dropj_env::validate_action(&SAFE_ACTION).is_ok());
    }

    #[test]
    fn observations_of_the_wrong_size_are_refused() {
        assert!(check_observation(&obs(&[0u8; 12])).is_ok());
        assert!(check_observation(&obs(&[0u8; 11])).is_err());
    }
}
