//! The supervisor behind `dropj up`: starts a validated [`Group`]'s processes in dependency order,
//! interleaves their logs with a prefix, waits for each to show liveliness before starting its
//! dependents, restarts crashed processes with exponential back-off (giving up loudly after
//! `max_restarts`), and on Ctrl-C / SIGTERM stops them in reverse order — SIGTERM first, SIGKILL
//! after `stop_timeout_secs`.
//!
//! A process that exits while the launcher waits for its liveliness ends the start-up at once,
//! with its exit status and the last lines of its stderr: a service that refuses its arguments
//! does not cost `ready_timeout_secs`.
//!
//! The launcher's own session (a [`dropj_bus::observer::Observer`]) listens on the group
//! endpoint: every process connects to it (and learns its peers by gossip), so a group needs no
//! router.

use crate::group::{Group, Process, RestartPolicy};
use anyhow::{Result, bail};
use dropj_bus::observer::Observer;
use dropj_protocol::keys::ServiceAddr;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::collections::{HashMap, VecDeque};
use std::io::IsTerminal;
use std::process::Stdio;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::Command;
use tokio::sync::mpsc;

/// A process stays "healthy" after this long; its restart counter resets.
const HEALTHY_AFTER: Duration = Duration::from_secs(30);
/// First restart delay; doubles per consecutive restart up to [`MAX_BACKOFF`].
const FIRST_BACKOFF: Duration = Duration::from_millis(250);
const MAX_BACKOFF: Duration = Duration::from_secs(10);

const COLORS: [&str; 6] = ["36", "33", "35", "32", "34", "31"];

/// Lines of a process's stderr kept for the report when it exits during start-up or gives up.
pub const STDERR_TAIL_LINES: usize = 10;
/// How long the watcher waits, after a process exited, for the rest of its stderr (a child of
/// the process may hold the pipe open longer).
const STDERR_DRAIN: Duration = Duration::from_secs(1);

/// A started process: its pid and whether the watcher has seen it end.
struct Handle {
    pid: u32,
    alive: Arc<AtomicBool>,
}

struct Running {
    spec: Process,
    child: Option<Handle>,
    started: Instant,
    restarts: u32,
    color: &'static str,
    prefix_width: usize,
}

enum Event {
    Exited {
        instance: String,
        status: String,
        success: bool,
        /// The last [`STDERR_TAIL_LINES`] lines of its stderr.
        tail: Vec<String>,
    },
}

impl Event {
    fn instance(&self) -> &str {
        match self {
            Event::Exited { instance, .. } => instance,
        }
    }
}

/// The stderr tail as lines to print below a report (a note when the process wrote none).
fn tail_report(tail: &[String]) -> String {
    if tail.is_empty() {
        return "\n    (it wrote nothing on stderr)".to_string();
    }
    let mut out = String::from("\n    the last lines of its stderr:");
    for line in tail {
        out.push_str("\n    | ");
        out.push_str(line);
    }
    out
}

/// How the start-up of one process ended.
enum Startup {
    Ready(Result<()>),
    Exited(Event),
    Stop,
}

/// Fails with one clear line when the group endpoint's port is taken.
pub fn check_endpoint_free(endpoint: &str) -> Result<()> {
    let addr = endpoint.strip_prefix("tcp/").unwrap_or(endpoint);
    match std::net::TcpListener::bind(addr) {
        Ok(l) => {
            drop(l);
            Ok(())
        }
        Err(e) => bail!(
            "group endpoint {endpoint} is not available ({e}): is another `dropj up` running? Stop it, or set another `endpoint` in the [group] section"
        ),
    }
}

/// Runs the group until a signal asks it to stop, or a process gives up. Returns the exit code.
pub async fn up(group: Group) -> Result<i32> {
    check_endpoint_free(&group.settings.endpoint)?;
    let session = Observer::listen(&group.settings.endpoint).await?;
    let width = group
        .processes
        .iter()
        .map(|p| p.instance.len())
        .max()
        .unwrap_or(4);
    let (tx, mut rx) = mpsc::unbounded_channel::<Event>();
    let mut running: HashMap<String, Running> = HashMap::new();
    let mut order: Vec<String> = Vec::new();
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let mut sigint = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    eprintln!(
        "dropj up: group `{}` on {}",
        group.name, group.settings.endpoint
    );

    let mut code = 0;
    // Start in dependency order, waiting for liveliness.
    for (idx, spec) in group.processes.iter().enumerate() {
        let mut r = Running {
            spec: spec.clone(),
            child: None,
            started: Instant::now(),
            restarts: 0,
            color: COLORS[idx % COLORS.len()],
            prefix_width: width,
        };
        start(&group, &mut r, &tx)?;
        order.push(spec.instance.clone());
        let ready = wait_ready(&session, &group, spec);
        tokio::pin!(ready);
        // Exits of processes started earlier are handled after the start-up, in order.
        let mut later = Vec::new();
        let outcome = loop {
            tokio::select! {
                // Readiness first: a process off the bus is ready at once, even if it already
                // exited (its exit then goes through the restart policy).
                biased;
                res = &mut ready => break Startup::Ready(res),
                Some(ev) = rx.recv() => {
                    if ev.instance() == spec.instance {
                        break Startup::Exited(ev);
                    }
                    later.push(ev);
                }
                _ = sigterm.recv() => break Startup::Stop,
                _ = sigint.recv() => break Startup::Stop,
            }
        };
        for ev in later {
            let _ = tx.send(ev);
        }
        match outcome {
            Startup::Ready(Ok(())) => {}
            Startup::Ready(Err(e)) => {
                eprintln!("dropj up: {e:#}");
                code = 1;
            }
            Startup::Exited(Event::Exited { status, tail, .. }) => {
                r.child = None;
                eprintln!(
                    "dropj up: ERROR `{}` exited during start-up, before it showed liveliness ({status}); stopping the group{}",
                    spec.instance,
                    tail_report(&tail)
                );
                code = 1;
            }
            Startup::Stop => {
                running.insert(spec.instance.clone(), r);
                return Ok(stop_all(&group, &mut running, &order).await);
            }
        }
        running.insert(spec.instance.clone(), r);
        if code != 0 {
            break;
        }
    }
    if code == 0 {
        eprintln!(
            "dropj up: all {} processes alive; Ctrl-C stops the group",
            order.len()
        );
        loop {
            tokio::select! {
                _ = sigterm.recv() => break,
                _ = sigint.recv() => break,
                Some(Event::Exited { instance, status, success, tail }) = rx.recv() => {
                    let Some(r) = running.get_mut(&instance) else { continue };
                    r.child = None;
                    let restart = match r.spec.restart {
                        RestartPolicy::Always => true,
                        RestartPolicy::OnFailure => !success,
                        RestartPolicy::Never => false,
                    };
                    if !restart {
                        eprintln!("dropj up: `{instance}` exited ({status}); not restarted (restart = \"{}\")", r.spec.restart);
                        if running.values().all(|r| r.child.is_none()) { break; }
                        continue;
                    }
                    if r.started.elapsed() > HEALTHY_AFTER { r.restarts = 0; }
                    if r.restarts >= group.settings.max_restarts {
                        eprintln!(
                            "dropj up: ERROR `{instance}` crashed {} times in a row ({status}); giving up and stopping the group{}",
                            r.restarts + 1,
                            tail_report(&tail)
                        );
                        code = 1;
                        break;
                    }
                    let delay = (FIRST_BACKOFF * 2u32.saturating_pow(r.restarts)).min(MAX_BACKOFF);
                    r.restarts += 1;
                    eprintln!("dropj up: `{instance}` exited ({status}); restart {}/{} in {delay:?}", r.restarts, group.settings.max_restarts);
                    tokio::time::sleep(delay).await;
                    if let Err(e) = start(&group, r, &tx) {
                        eprintln!("dropj up: ERROR cannot restart `{instance}`: {e:#}");
                        code = 1;
                        break;
                    }
                }
            }
        }
    }
    let stop_code = stop_all(&group, &mut running, &order).await;
    if let Err(e) = session.close().await {
        tracing::debug!("closing the launcher session: {e}");
    }
    Ok(code.max(stop_code))
}

fn start(group: &Group, r: &mut Running, tx: &mpsc::UnboundedSender<Event>) -> Result<()> {
    let spec = &r.spec;
    let mut cmd = Command::new(&spec.binary);
    cmd.args(&spec.args)
        .envs(spec.launch_env(&group.name, &group.settings.endpoint))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .kill_on_drop(true);
    let mut child = cmd.spawn().map_err(|e| {
        anyhow::anyhow!(
            "cannot start `{}` ({}): {e}",
            spec.instance,
            spec.binary.display()
        )
    })?;
    let pid = child.id().unwrap_or(0);
    // Colour only on a terminal: a pipe or a log file gets plain text.
    let prefix = if std::io::stderr().is_terminal() {
        format!(
            "\x1b[{}m{:>w$} |\x1b[0m",
            r.color,
            spec.instance,
            w = r.prefix_width
        )
    } else {
        format!("{:>w$} |", spec.instance, w = r.prefix_width)
    };
    eprintln!(
        "{prefix} started (pid {pid}): {} {}",
        spec.binary.display(),
        spec.args.join(" ")
    );
    if let Some(out) = child.stdout.take() {
        tokio::spawn(pump(out, prefix.clone(), None));
    }
    let tail = Arc::new(Mutex::new(VecDeque::with_capacity(STDERR_TAIL_LINES)));
    let stderr_pump = child
        .stderr
        .take()
        .map(|err| tokio::spawn(pump(err, prefix.clone(), Some(tail.clone()))));
    r.started = Instant::now();
    let alive = Arc::new(AtomicBool::new(true));
    r.child = Some(Handle {
        pid,
        alive: alive.clone(),
    });
    let instance = spec.instance.clone();
    let tx = tx.clone();
    // The watcher owns the child: it reaps it and reports the exit.
    tokio::spawn(async move {
        let (status, success) = match child.wait().await {
            Ok(st) if st.success() => ("exit code 0".to_string(), true),
            Ok(st) => match (
                st.code(),
                std::os::unix::process::ExitStatusExt::signal(&st),
            ) {
                (Some(c), _) => (format!("exit code {c}"), false),
                (None, Some(sig)) => (
                    format!(
                        "killed by {}",
                        Signal::try_from(sig)
                            .map(|s| s.as_str().to_string())
                            .unwrap_or(sig.to_string())
                    ),
                    false,
                ),
                _ => ("ended".to_string(), false),
            },
            Err(e) => (format!("wait failed: {e}"), false),
        };
        alive.store(false, Ordering::SeqCst);
        if let Some(p) = stderr_pump {
            let _ = tokio::time::timeout(STDERR_DRAIN, p).await;
        }
        let tail = tail
            .lock()
            .map(|t| t.iter().cloned().collect())
            .unwrap_or_default();
        let _ = tx.send(Event::Exited {
            instance,
            status,
            success,
            tail,
        });
    });
    Ok(())
}

/// Copies a child's output to our stderr with its prefix, keeping the last lines in `tail`.
async fn pump<R: tokio::io::AsyncRead + Unpin>(
    reader: R,
    prefix: String,
    tail: Option<Arc<Mutex<VecDeque<String>>>>,
) {
    let mut lines = BufReader::new(reader).lines();
    while let Ok(Some(line)) = lines.next_line().await {
        eprintln!("{prefix} {line}");
        if let Some(Ok(mut t)) = tail.as_ref().map(|t| t.lock()) {
            if t.len() == STDERR_TAIL_LINES {
                t.pop_front();
            }
            t.push_back(line);
        }
    }
}

async fn wait_ready(session: &Observer, group: &Group, spec: &Process) -> Result<()> {
    if !spec.on_bus {
        return Ok(());
    }
    let addr = ServiceAddr::new(&group.name, &spec.service, &spec.instance)?;
    let deadline = Instant::now() + Duration::from_secs_f64(group.settings.ready_timeout_secs);
    loop {
        let alive = session
            .alive(Some(&group.name), Duration::from_millis(500))
            .await?;
        if alive.contains(&addr) {
            return Ok(());
        }
        if Instant::now() > deadline {
            bail!(
                "`{}` showed no liveliness at {} within {} s: does it open the bus? (set on_bus = false for non-dropj programs)",
                spec.instance,
                addr.liveliness(),
                group.settings.ready_timeout_secs
            );
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Stops every process in reverse start order: SIGTERM, then SIGKILL after the timeout.
async fn stop_all(group: &Group, running: &mut HashMap<String, Running>, order: &[String]) -> i32 {
    let timeout = Duration::from_secs_f64(group.settings.stop_timeout_secs);
    let mut code = 0;
    for instance in order.iter().rev() {
        let Some(r) = running.get_mut(instance) else {
            continue;
        };
        let Some(handle) = r.child.take() else {
            continue;
        };
        if !handle.alive.load(Ordering::SeqCst) {
            continue;
        }
        let pid = Pid::from_raw(handle.pid as i32);
        let _ = kill(pid, Signal::SIGTERM);
        if wait_gone(&handle, timeout).await {
            eprintln!("dropj up: stopped `{instance}`");
        } else {
            eprintln!("dropj up: `{instance}` ignored SIGTERM for {timeout:?}; killing it");
            let _ = kill(pid, Signal::SIGKILL);
            wait_gone(&handle, Duration::from_secs(2)).await;
            code = 1;
        }
    }
    code
}

async fn wait_gone(handle: &Handle, timeout: Duration) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if !handle.alive.load(Ordering::SeqCst) {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    !handle.alive.load(Ordering::SeqCst)
}
