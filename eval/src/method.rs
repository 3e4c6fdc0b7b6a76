//! The methods an evaluation compares: the learned policy (a row named by `--name`, `mpc`
//! unless given), the baselines that are always in the table (constant, random, the scripted
//! driver), and the diagnostics' rows (the oracle, the pixel rule).

use crate::error::EvalError;

/// The scripted driver's row name.
pub const DRIVER: &str = "driver";

/// An evaluated method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Method {
    /// MPC through the world model and the learned reward.
    Mpc,
    /// The constant [0, 0.2, 0] policy.
    Constant,
    /// Uniform random actions.
    Random,
    /// The simulator's scripted driver (an upper reference on the same tracks).
    Driver,
    /// The same planner with the simulator itself as the model and the true reward rule
    /// (`--diagnose`; see `diagnose.rs`): the planner's upper bound.
    Oracle,
    /// The same planner through the world model, scored by the labeller's safety rule on the
    /// dream's decoded frames (`pixelrule.rs`): how a reward that had learnt exactly the
    /// labels' rule would drive with this world model.
    PixelRule,
}

impl Method {
    /// Every method.
    pub const ALL: [Method; 6] = [
        Method::Mpc,
        Method::Constant,
        Method::Random,
        Method::Driver,
        Method::Oracle,
        Method::PixelRule,
    ];

    /// The name in tables and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Method::Mpc => "mpc",
            Method::Constant => "constant",
            Method::Random => "random",
            Method::Driver => DRIVER,
            Method::Oracle => "oracle",
            Method::PixelRule => dropj_mpc_controller::pixelrule::NAME,
        }
    }

    /// Parses one name.
    pub fn parse(s: &str) -> Result<Method, EvalError> {
        match s.trim() {
            "mpc" => Ok(Method::Mpc),
            "constant" => Ok(Method::Constant),
            "random" => Ok(Method::Random),
            "driver" | "scripted" => Ok(Method::Driver),
            "oracle" => Ok(Method::Oracle),
            "pixel-rule" => Ok(Method::PixelRule),
            other => Err(EvalError::Method(other.to_string())),
        }
    }

    /// The methods of a run: the requested ones, then the baselines that are always in the
    /// table (constant, random, driver), each once.
    pub fn with_baselines(requested: &[Method]) -> Vec<Method> {
        let mut out: Vec<Method> = Vec::new();
        for m in requested
            .iter()
            .copied()
            .chain([Method::Constant, Method::Random, Method::Driver])
        {
            if !out.contains(&m) {
                out.push(m);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn baselines_are_always_in_the_table_once() {
        let m = Method::with_baselines(&[Method::Mpc, Method::Constant]);
        assert_eq!(
            m,
            vec![
                Method::Mpc,
                Method::Constant,
                Method::Random,
                Method::Driver
            ]
        );
        assert!(Method::parse("nope").is_err());
    }
}
