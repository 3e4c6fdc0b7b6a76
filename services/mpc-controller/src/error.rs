//! Why the planner or the controller refused: one error type for the library's planning
//! path, every message one line meant for people (what happened, to what, what to do).

/// A refusal of the planner or the controller.
#[derive(Debug, thiserror::Error)]
pub enum MpcError {
    /// The world model could not be read into the host kernels, or a model file is unusable.
    #[error("world model: {0}")]
    Model(String),
    /// The reward model's input size does not fit the world model's state.
    #[error(
        "the reward model takes {reward} values per row, but this world model's [z | c | h | a] has {expected} (z {z} + c {m} + h {m} + 3): it was trained on another world model"
    )]
    InputSize {
        /// The reward model's input.
        reward: usize,
        /// d + 2m + 3.
        expected: usize,
        /// d.
        z: usize,
        /// m.
        m: usize,
    },
    /// The reward model was trained on states of another world model.
    #[error(
        "the reward model was trained on world model {recorded}, this world model is {actual}; use the world model it was trained on (or allow the mismatch for an experiment)"
    )]
    WorldModelHash {
        /// The hash the reward manifest records.
        recorded: String,
        /// The loaded world model's content hash.
        actual: String,
    },
    /// An observation frame of the wrong size.
    #[error("observation frame: {0}")]
    Frame(String),
    /// NaN or ±∞ where a number was needed (an observation's μ, a state, a reward).
    #[error("{what}: value {index} is {value}, not a finite number")]
    NonFinite {
        /// What held it.
        what: String,
        /// The first bad index.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A state, candidate set or configuration of the wrong shape.
    #[error("{0}")]
    Shape(String),
    /// The reward model refused its rows.
    #[error("reward model: {0}")]
    Reward(String),
    /// A scorer other than the reward model failed.
    #[error("scorer {name}: {why}")]
    Scorer {
        /// The scorer.
        name: String,
        /// The cause.
        why: String,
    },
}

/// The first non-finite value of `v`, as an [`MpcError::NonFinite`] naming `what`.
pub fn check_finite(what: &str, v: &[f32]) -> Result<(), MpcError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(MpcError::NonFinite {
            what: what.into(),
            index,
            value: v[index],
        }),
        None => Ok(()),
    }
}

impl From<dropj_model_wm::hostnet::HostNetError> for MpcError {
    fn from(e: dropj_model_wm::hostnet::HostNetError) -> Self {
        use dropj_model_wm::hostnet::HostNetError;
        match e {
            HostNetError::Model(m) => MpcError::Model(m),
            HostNetError::Frame(m) => MpcError::Frame(m),
        }
    }
}
