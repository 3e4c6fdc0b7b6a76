//! The bus side of `dropj-eval` (a module of the binary, never of the library): the lockstep
//! simulator client an evaluation drives (`BusSim`, an `EnvClient` over the `reset` / `step`
//! queryables) and the simulator process an evaluation starts for itself on a free loopback
//! port.

use anyhow::Context;
use dropj_bus::{Bus, BusArgs};
use dropj_eval::runner::{EnvClient, EvalError, ResetOut, StepOut};
use dropj_protocol::msg::CarAction;
use dropj_protocol::msg::sim::{SimReset, SimResetReply, SimStep, SimStepReply};
use dropj_protocol::topics;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The binary `name` next to this executable; `hint` ends the error when it is missing.
pub fn sibling(name: &str, hint: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("finding this executable")?;
    let dir = exe.parent().context("this executable has no folder")?;
    let p = dir.join(name);
    anyhow::ensure!(p.is_file(), "{} not found: {hint}", p.display());
    Ok(p)
}

/// The `dropj-simulator` binary next to this executable.
fn simulator_binary() -> anyhow::Result<PathBuf> {
    sibling(
        "dropj-simulator",
        "build it (`cargo build --bins`) or give --connect to a running simulator",
    )
}

/// A free loopback port (bound and released).
fn free_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
    Ok(l.local_addr()?.port())
}

/// A lockstep simulator this process started; killed and reaped when dropped.
pub struct SimChild {
    child: Child,
    /// The endpoint it listens on.
    pub endpoint: String,
}

impl Drop for SimChild {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `dropj-simulator serve --env <env>` (lockstep, one env) in `group` as instance
/// `instance`, listening on a free loopback port.
pub fn start_simulator(env: &str, group: &str, instance: &str) -> anyhow::Result<SimChild> {
    let bin = simulator_binary()?;
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // It listens where we connect; its own --connect points at a port nobody serves (it never
    // needs to reach anyone).
    let nowhere = format!("tcp/127.0.0.1:{}", free_port()?);
    let child = Command::new(&bin)
        .args(["serve", "--env", env, "--envs", "1"])
        .args(["--group", group, "--instance", instance])
        .args(["--listen", &endpoint, "--connect", &nowhere])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .with_context(|| format!("starting {}", bin.display()))?;
    tracing::info!(pid = child.id(), %endpoint, "started a lockstep simulator");
    Ok(SimChild { child, endpoint })
}

/// The lockstep client: `reset` / `step` queries to one env of a simulator. Blocking calls, for
/// a thread outside the runtime (`spawn_blocking`).
pub struct BusSim {
    bus: Arc<Bus>,
    rt: tokio::runtime::Handle,
    reset_key: String,
    step_key: String,
    env_index: u32,
    timeout: Duration,
}

impl BusSim {
    /// A client of env `env_index` of simulator `instance` in the bus's group.
    pub fn new(
        bus: Arc<Bus>,
        rt: tokio::runtime::Handle,
        instance: &str,
        env_index: u32,
        timeout: Duration,
    ) -> Self {
        let group = bus.addr().group.clone();
        let base = format!("dropj/{group}/simulator/{instance}");
        BusSim {
            bus,
            rt,
            reset_key: format!("{base}/{}", topics::sim::RESET),
            step_key: format!("{base}/{}", topics::sim::STEP),
            env_index,
            timeout,
        }
    }

    /// Waits until the simulator answers a reset (it may still be starting), up to `within`.
    pub fn wait_ready(&mut self, within: Duration) -> anyhow::Result<()> {
        let t0 = Instant::now();
        let mut last = String::new();
        while t0.elapsed() < within {
            let req = SimReset {
                env_index: self.env_index,
                has_seed: true,
                seed: 0,
            };
            match self.rt.block_on(self.bus.query::<SimReset, SimResetReply>(
                &self.reset_key,
                &req,
                Duration::from_millis(500),
            )) {
                Ok(_) => return Ok(()),
                Err(e) => last = e.to_string(),
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        anyhow::bail!(
            "the simulator at {} did not answer within {within:?} ({last})",
            self.reset_key
        )
    }
}

impl EnvClient for BusSim {
    fn reset(&mut self, seed: u64) -> Result<ResetOut, EvalError> {
        let req = SimReset {
            env_index: self.env_index,
            has_seed: true,
            seed,
        };
        let rep: SimResetReply = self
            .rt
            .block_on(self.bus.query(&self.reset_key, &req, self.timeout))
            .map_err(|e| EvalError::Env(e.to_string()))?;
        Ok(ResetOut {
            seed: rep.seed,
            env_id: rep.env_id,
            obs: rep.obs,
            telemetry: rep.telemetry,
        })
    }

    fn step(&mut self, action: &CarAction) -> Result<StepOut, EvalError> {
        let req = SimStep {
            env_index: self.env_index,
            action: *action,
        };
        let rep: SimStepReply = self
            .rt
            .block_on(self.bus.query(&self.step_key, &req, self.timeout))
            .map_err(|e| EvalError::Env(e.to_string()))?;
        Ok(StepOut {
            reward: rep.reward,
            done: rep.terminated || rep.truncated,
            crash: rep.crash,
            obs: rep.obs,
            telemetry: rep.telemetry,
            episode: rep.episode,
        })
    }
}

/// Opens the evaluation's bus: connected to `connect`, listening on an ephemeral port.
pub async fn open_eval_bus(group: &str, connect: &str) -> anyhow::Result<Arc<Bus>> {
    let args = BusArgs::loopback(group, "eval", connect);
    Ok(Arc::new(Bus::open("eval", &args).await?))
}
