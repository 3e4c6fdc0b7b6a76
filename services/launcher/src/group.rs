//! Group files (`deploy/<group>.toml`): what processes a group runs, and `validate`, which
//! checks a file completely before anything starts and reports every problem with its line.
//!
//! ```toml
//! [group]
//! name = "demo"                       # dropj/<name>/... on the bus
//! endpoint = "tcp/127.0.0.1:7447"     # where the launcher listens; processes connect here
//!
//! [[process]]
//! instance = "pong"                   # unique in the group
//! service = "ping"                    # a service kind of dropj-protocol's topic table
//! args = ["serve"]
//!
//! [[process]]
//! instance = "probe"
//! service = "ping"
//! args = ["probe", "--rate-hz", "20"]
//! depends_on = ["pong"]               # started once `pong` shows liveliness
//! inputs = { pong = "pong/pong" }     # local input `pong` ← topic `pong` of instance `pong`
//! ```
//!
//! [`validate_with`] also asks every process for the problems of its own arguments through a
//! callback (the launcher's [`crate::args_check`] runs `<binary> --check-args <args…>`), so that
//! a missing `--checkpoint`, an unknown flag or a bad port is found before anything starts, all
//! of them at once. The toml parser stops at its first error, so a `[[process]]` with a schema
//! error (a wrong type, an unknown key) is set aside and the file parsed again, until the errors
//! of every process are found; they are reported together, before the other checks run.
//!
//! This module does no I/O except [`resolve_binary`]'s file checks; it cannot start anything.

use dropj_protocol::keys::check_name;
use dropj_protocol::topics::{ServiceDef, services};
use serde::Deserialize;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use toml::Spanned;

/// A parsed group file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupFile {
    /// Group-wide settings.
    pub group: GroupSection,
    /// The processes, in file order.
    #[serde(default, rename = "process")]
    pub processes: Vec<ProcessSpec>,
}

/// `[group]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupSection {
    /// Group name: the second chunk of every key of this group.
    pub name: Spanned<String>,
    /// Zenoh endpoint the launcher listens on and every process connects to.
    #[serde(default = "default_endpoint")]
    pub endpoint: String,
    /// Seconds a process may take to stop after SIGTERM before it is killed.
    #[serde(default = "default_stop_timeout")]
    pub stop_timeout_secs: f64,
    /// Seconds a process may take to show liveliness after it starts.
    #[serde(default = "default_ready_timeout")]
    pub ready_timeout_secs: f64,
    /// Restarts of one process (in a row, without 30 s of healthy running) before giving up.
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
}

fn default_endpoint() -> String {
    dropj_bus::DEFAULT_GROUP_ENDPOINT.to_string()
}
fn default_stop_timeout() -> f64 {
    5.0
}
fn default_ready_timeout() -> f64 {
    30.0
}
fn default_max_restarts() -> u32 {
    5
}

/// When a process that exited is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// After a crash (non-zero exit or a signal); a clean exit 0 ends it. The default.
    #[default]
    OnFailure,
    /// After any exit.
    Always,
    /// Never: the process runs once (e.g. a data collection job).
    Never,
}

impl std::fmt::Display for RestartPolicy {
    /// As written in a group file.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RestartPolicy::OnFailure => "on-failure",
            RestartPolicy::Always => "always",
            RestartPolicy::Never => "never",
        })
    }
}

/// `[[process]]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSpec {
    /// Instance name, unique in the group.
    pub instance: Spanned<String>,
    /// Service kind (see `dropj-protocol`'s `topics::services()`).
    pub service: Spanned<String>,
    /// Executable; defaults to the service's binary, looked up next to `dropj`, then on PATH.
    #[serde(default)]
    pub binary: Option<Spanned<String>>,
    /// Arguments.
    #[serde(default)]
    pub args: Option<Spanned<Vec<String>>>,
    /// Extra environment variables.
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    /// Instances that must be alive before this one starts.
    #[serde(default)]
    pub depends_on: Vec<Spanned<String>>,
    /// Local input name → `<instance>/<topic>` it reads.
    #[serde(default)]
    pub inputs: BTreeMap<String, Spanned<String>>,
    /// Restart policy.
    #[serde(default)]
    pub restart: RestartPolicy,
    /// Whether the process declares liveliness on the bus (false for non-dropj programs: they
    /// count as ready once started).
    #[serde(default = "yes")]
    pub on_bus: bool,
}

fn yes() -> bool {
    true
}

/// One problem in a group file, with its 1-based line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// 1-based line number (0 when unknown).
    pub line: usize,
    /// What is wrong and what to do.
    pub message: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.line > 0 {
            write!(f, "line {}: {}", self.line, self.message)
        } else {
            f.write_str(&self.message)
        }
    }
}

/// A validated group: what the supervisor runs.
#[derive(Debug, Clone)]
pub struct Group {
    /// Group name.
    pub name: String,
    /// Settings.
    pub settings: GroupSection,
    /// Processes in start order (dependencies first).
    pub processes: Vec<Process>,
}

/// A validated process.
#[derive(Debug, Clone)]
pub struct Process {
    /// Instance name.
    pub instance: String,
    /// Line of its `args` in the group file (of its `instance` when it has none).
    pub args_line: usize,
    /// Service kind.
    pub service: String,
    /// Resolved executable.
    pub binary: PathBuf,
    /// Arguments.
    pub args: Vec<String>,
    /// Environment (extra variables and `DROPJ_INPUT_<NAME>` keys).
    pub env: BTreeMap<String, String>,
    /// Instances it waits for.
    pub depends_on: Vec<String>,
    /// Restart policy.
    pub restart: RestartPolicy,
    /// Declares liveliness.
    pub on_bus: bool,
}

impl Process {
    /// The environment the launcher starts this process with, for the group `group` whose
    /// launcher listens on `endpoint`: the file's `env`, the wired inputs, and the bus flags
    /// (`DROPJ_GROUP`, `DROPJ_INSTANCE`, `DROPJ_CONNECT`, `DROPJ_LISTEN`).
    pub fn launch_env(&self, group: &str, endpoint: &str) -> BTreeMap<String, String> {
        let mut env = self.env.clone();
        env.insert("DROPJ_GROUP".into(), group.to_string());
        env.insert("DROPJ_INSTANCE".into(), self.instance.clone());
        env.insert("DROPJ_CONNECT".into(), endpoint.to_string());
        env.insert(
            "DROPJ_LISTEN".into(),
            dropj_bus::config::EPHEMERAL_LISTEN.to_string(),
        );
        env
    }
}

/// Why a group endpoint cannot be listened on and connected to, if it cannot:
/// it must be `tcp/<host>:<port>` with a port in 1..=65535.
pub fn endpoint_problem(endpoint: &str) -> Option<String> {
    let Some((host, port)) = endpoint
        .strip_prefix("tcp/")
        .and_then(|a| a.rsplit_once(':'))
    else {
        return Some(format!(
            "[group] endpoint `{endpoint}` must be a tcp/<host>:<port> endpoint"
        ));
    };
    match port.parse::<u16>() {
        _ if host.is_empty() => Some(format!(
            "[group] endpoint `{endpoint}` has no host (e.g. tcp/127.0.0.1:7447)"
        )),
        Ok(p) if p > 0 => None,
        _ => Some(format!(
            "[group] endpoint `{endpoint}`: the port `{port}` must be a number in 1..=65535"
        )),
    }
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())]
        .bytes()
        .filter(|&b| b == b'\n')
        .count()
        + 1
}

/// Where to look for service binaries: next to the running `dropj`, then PATH.
pub fn resolve_binary(name: &str, beside: Option<&Path>) -> Option<PathBuf> {
    let p = Path::new(name);
    if p.components().count() > 1 {
        return p.is_file().then(|| p.to_path_buf());
    }
    if let Some(dir) = beside {
        let c = dir.join(name);
        if c.is_file() {
            return Some(c);
        }
    }
    std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join(name))
            .find(|c| c.is_file())
    })
}

/// The line ranges (0-based, end exclusive) of the `[[process]]` blocks of `text`.
fn process_blocks(text: &str) -> Vec<std::ops::Range<usize>> {
    let lines: Vec<&str> = text.lines().collect();
    let mut blocks = Vec::new();
    let mut open: Option<usize> = None;
    for (i, l) in lines.iter().enumerate() {
        let l = l.trim_start();
        if l.starts_with('[') && !l.starts_with("[[process]]") {
            // Another table header ends the block; `[` inside a value rarely starts a line.
            let is_header = l.trim_end().ends_with(']') && !l.contains(',') && !l.contains('"');
            if is_header && let Some(start) = open.take() {
                blocks.push(start..i);
            }
        } else if l.starts_with("[[process]]")
            && let Some(start) = open.replace(i)
        {
            blocks.push(start..i);
        }
    }
    if let Some(start) = open {
        blocks.push(start..lines.len());
    }
    blocks
}

/// Parses the file. A schema error (a wrong type, an unknown or missing key) inside a
/// `[[process]]` stops the toml parser, so the block is blanked (lines kept, so later lines keep
/// their numbers) and the parse retried, until every such error is found; they are returned
/// together. A syntax error, or one outside the process blocks, ends the search.
fn parse(text: &str) -> Result<GroupFile, Vec<Problem>> {
    let mut current = text.to_string();
    let mut problems = Vec::new();
    let blocks = process_blocks(text);
    loop {
        let e = match toml::from_str::<GroupFile>(&current) {
            Ok(f) if problems.is_empty() => return Ok(f),
            Ok(_) => return Err(problems),
            Err(e) => e,
        };
        let line = e.span().map(|s| line_of(&current, s.start)).unwrap_or(0);
        problems.push(Problem {
            line,
            message: e.message().to_string(),
        });
        let Some(block) = blocks.iter().find(|b| line > 0 && b.contains(&(line - 1))) else {
            return Err(problems);
        };
        let blanked: Vec<&str> = current
            .lines()
            .enumerate()
            .map(|(i, l)| if block.contains(&i) { "" } else { l })
            .collect();
        let next = blanked.join("\n");
        if next == current || problems.len() > blocks.len() {
            return Err(problems);
        }
        current = next;
    }
}

/// Parses and validates a group file's text without asking the processes about their
/// arguments. Returns the group, or every problem found.
pub fn validate(text: &str, beside: Option<&Path>) -> Result<Group, Vec<Problem>> {
    validate_with(text, beside, &|_, _, _| Vec::new())
}

/// Parses and validates a group file's text; `check_args(process, group, endpoint)` returns
/// the problems a process finds in its own arguments (called for every process whose binary
/// was found). Returns the group, or every problem found.
pub fn validate_with(
    text: &str,
    beside: Option<&Path>,
    check_args: &dyn Fn(&Process, &str, &str) -> Vec<String>,
) -> Result<Group, Vec<Problem>> {
    let file: GroupFile = parse(text)?;
    let mut v = Validation {
        text,
        problems: Vec::new(),
    };
    let name = file.group.name.get_ref().clone();
    v.check_group(&file);
    v.check_instances(&file.processes);
    let defs: HashMap<&'static str, ServiceDef> =
        services().into_iter().map(|s| (s.name, s)).collect();
    let by_name: HashMap<&str, &ProcessSpec> = file
        .processes
        .iter()
        .map(|p| (p.instance.get_ref().as_str(), p))
        .collect();
    let ctx = GroupContext {
        name: &name,
        beside,
        defs: &defs,
        by_name: &by_name,
    };
    let mut processes = Vec::new();
    for p in &file.processes {
        let process = v.process(p, &ctx);
        if !process.binary.as_os_str().is_empty() {
            for message in check_args(&process, &name, &file.group.endpoint) {
                v.problems.push(Problem {
                    line: process.args_line,
                    message: format!("`{}`: {message}", process.instance),
                });
            }
        }
        processes.push(process);
    }
    let order = v.start_order(processes, &by_name);
    let mut problems = v.problems;
    if problems.is_empty() {
        Ok(Group {
            name,
            settings: file.group,
            processes: order,
        })
    } else {
        problems.sort_by_key(|p| p.line);
        Err(problems)
    }
}

/// What every process of a group is checked against.
struct GroupContext<'a> {
    /// The group's name.
    name: &'a str,
    /// Where `dropj` is (binaries are looked up there first).
    beside: Option<&'a Path>,
    /// The service kinds by name.
    defs: &'a HashMap<&'static str, ServiceDef>,
    /// The group's processes by instance name.
    by_name: &'a HashMap<&'a str, &'a ProcessSpec>,
}

/// The problems of one group file so far, in the order found.
struct Validation<'t> {
    text: &'t str,
    problems: Vec<Problem>,
}

impl Validation<'_> {
    /// The line of a span of the file.
    fn at(&self, span: std::ops::Range<usize>) -> usize {
        line_of(self.text, span.start)
    }

    fn push(&mut self, line: usize, message: String) {
        self.problems.push(Problem { line, message });
    }

    /// `[group]`: the name, the endpoint, and that there is a process at all.
    fn check_group(&mut self, file: &GroupFile) {
        if let Err(e) = check_name("group", file.group.name.get_ref()) {
            self.push(self.at(file.group.name.span()), e.to_string());
        }
        if let Some(message) = endpoint_problem(&file.group.endpoint) {
            self.push(0, message);
        }
        if file.processes.is_empty() {
            self.push(0, "the group has no [[process]]".into());
        }
    }

    /// Instance names: valid, and unique in the group.
    fn check_instances(&mut self, processes: &[ProcessSpec]) {
        let mut seen: HashMap<String, usize> = HashMap::new();
        for p in processes {
            let inst = p.instance.get_ref();
            let line = self.at(p.instance.span());
            if let Err(e) = check_name("instance", inst) {
                self.push(line, e.to_string());
            }
            if let Some(first) = seen.insert(inst.clone(), line) {
                self.push(
                    line,
                    format!(
                        "duplicate instance `{inst}` (first at line {first}); instance names must be unique"
                    ),
                );
            }
        }
    }

    /// One `[[process]]` checked and resolved: its service, binary, dependencies and inputs.
    fn process(&mut self, p: &ProcessSpec, ctx: &GroupContext) -> Process {
        let inst = p.instance.get_ref().clone();
        let def = self.service_def(p, ctx.defs);
        let binary = self.binary(p, def, ctx.beside);
        self.check_depends_on(p, ctx.by_name);
        let mut env = p.env.clone();
        for (local, src) in &p.inputs {
            let Some(def) = def else { continue };
            if let Some((var, key)) = self.input(p, def, local, src, ctx) {
                env.insert(var, key);
            }
        }
        let args_line = p
            .args
            .as_ref()
            .map(|a| self.at(a.span()))
            .unwrap_or(self.at(p.instance.span()));
        Process {
            instance: inst,
            args_line,
            service: p.service.get_ref().clone(),
            binary,
            args: p
                .args
                .as_ref()
                .map(|a| a.get_ref().clone())
                .unwrap_or_default(),
            env,
            depends_on: p.depends_on.iter().map(|d| d.get_ref().clone()).collect(),
            restart: p.restart,
            on_bus: p.on_bus,
        }
    }

    /// The process's service kind, or a problem naming the known ones.
    fn service_def<'d>(
        &mut self,
        p: &ProcessSpec,
        defs: &'d HashMap<&'static str, ServiceDef>,
    ) -> Option<&'d ServiceDef> {
        let svc = p.service.get_ref();
        let def = defs.get(svc.as_str());
        if def.is_none() {
            let known: Vec<&str> = defs
                .keys()
                .copied()
                .collect::<std::collections::BTreeSet<_>>()
                .into_iter()
                .collect();
            self.push(
                self.at(p.service.span()),
                format!(
                    "unknown service `{svc}`; known services: {}",
                    known.join(", ")
                ),
            );
        }
        def
    }

    /// The process's executable (its `binary`, else its service's), resolved; empty when it
    /// has none or it is not found (a problem).
    fn binary(
        &mut self,
        p: &ProcessSpec,
        def: Option<&ServiceDef>,
        beside: Option<&Path>,
    ) -> PathBuf {
        let bin_name = p
            .binary
            .as_ref()
            .map(|b| b.get_ref().clone())
            .or(def.map(|d| d.binary.to_string()));
        let Some(bin) = &bin_name else {
            return PathBuf::new();
        };
        if let Some(b) = resolve_binary(bin, beside) {
            return b;
        }
        self.push(
            p.binary.as_ref().map(|b| self.at(b.span())).unwrap_or(self.at(p.service.span())),
            format!(
                "binary `{bin}` not found next to dropj{} or on PATH; build it with `cargo build --release --workspace` (or `make build`)",
                beside.map(|d| format!(" ({})", d.display())).unwrap_or_default()
            ),
        );
        PathBuf::new()
    }

    /// `depends_on`: instances of the group, not the process itself.
    fn check_depends_on(&mut self, p: &ProcessSpec, by_name: &HashMap<&str, &ProcessSpec>) {
        let inst = p.instance.get_ref();
        for d in &p.depends_on {
            if !by_name.contains_key(d.get_ref().as_str()) {
                self.push(
                    self.at(d.span()),
                    format!("`{inst}` depends on unknown instance `{}`", d.get_ref()),
                );
            } else if d.get_ref() == inst {
                self.push(self.at(d.span()), format!("`{inst}` depends on itself"));
            }
        }
    }

    /// One input `local = "<instance>/<topic>"` of a process of service `def`: the
    /// `DROPJ_INPUT_<LOCAL>` variable and the key it names, or the problem that stops it.
    fn input(
        &mut self,
        p: &ProcessSpec,
        def: &ServiceDef,
        local: &str,
        src: &Spanned<String>,
        ctx: &GroupContext,
    ) -> Option<(String, String)> {
        let (inst, svc) = (p.instance.get_ref(), p.service.get_ref());
        let line = self.at(src.span());
        let Some(input) = def.inputs.iter().find(|t| t.name == local) else {
            let names: Vec<&str> = def.inputs.iter().map(|t| t.name).collect();
            self.push(
                line,
                format!(
                    "service `{svc}` has no input `{local}`; its inputs: {}",
                    if names.is_empty() {
                        "none".to_string()
                    } else {
                        names.join(", ")
                    }
                ),
            );
            return None;
        };
        let Some((src_inst, src_topic)) = src.get_ref().split_once('/') else {
            self.push(
                line,
                format!(
                    "input `{local}` must be `<instance>/<topic>`, got `{}`",
                    src.get_ref()
                ),
            );
            return None;
        };
        let Some(src_proc) = ctx.by_name.get(src_inst) else {
            self.push(
                line,
                format!("input `{local}` reads from unknown instance `{src_inst}`"),
            );
            return None;
        };
        let src_svc = src_proc.service.get_ref();
        let src_def = ctx.defs.get(src_svc.as_str())?;
        match src_def.outputs.iter().find(|t| t.name == src_topic) {
            None => {
                let names: Vec<&str> = src_def.outputs.iter().map(|t| t.name).collect();
                self.push(
                    line,
                    format!("`{src_inst}` ({src_svc}) publishes no topic `{src_topic}`; it publishes: {}", names.join(", ")),
                );
                None
            }
            Some(out) if out.type_name != input.type_name => {
                self.push(
                    line,
                    format!(
                        "type mismatch: `{src_inst}/{src_topic}` carries {}, input `{local}` of `{inst}` expects {}",
                        out.type_name, input.type_name
                    ),
                );
                None
            }
            Some(_) => {
                let name = ctx.name;
                let key = format!("dropj/{name}/{src_svc}/{src_inst}/{src_topic}");
                Some((
                    format!("DROPJ_INPUT_{}", local.to_uppercase().replace('-', "_")),
                    key,
                ))
            }
        }
    }

    /// Start order: a topological sort (dependencies on unknown instances ignored); a cycle
    /// is a problem.
    fn start_order(
        &mut self,
        processes: Vec<Process>,
        by_name: &HashMap<&str, &ProcessSpec>,
    ) -> Vec<Process> {
        let mut order = Vec::new();
        let mut done: HashSet<String> = HashSet::new();
        let mut pending = processes;
        while !pending.is_empty() {
            let before = pending.len();
            let mut rest = Vec::new();
            for p in pending {
                if p.depends_on
                    .iter()
                    .all(|d| done.contains(d) || !by_name.contains_key(d.as_str()))
                {
                    done.insert(p.instance.clone());
                    order.push(p);
                } else {
                    rest.push(p);
                }
            }
            if rest.len() == before {
                let names: Vec<&str> = rest.iter().map(|p| p.instance.as_str()).collect();
                self.push(0, format!("dependency cycle among: {}", names.join(", ")));
                break;
            }
            pending = rest;
        }
        order
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(text: &str, expected: &[&str]) {
        let tmp = tempfile::tempdir().expect("temp dir");
        match validate(text, Some(tmp.path())) {
            Ok(_) => assert!(
                expected.is_empty(),
                "expected problems {expected:?}, got none"
            ),
            Err(problems) => {
                let got: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
                assert_eq!(got.len(), expected.len(), "got {got:#?}");
                for (g, e) in got.iter().zip(expected) {
                    assert!(g.contains(e), "expected `{e}` in `{g}`");
                }
            }
        }
    }

    #[test]
    fn every_problem_is_reported_with_its_line() {
        let text = r#"
[group]
name = "demo"

[[process]]
instance = "a"
service = "pingg"
binary = "/bin/sh"

[[process]]
instance = "a"
service = "ping"
binary = "/bin/sh"
depends_on = ["zz"]
inputs = { ping = "nobody/ping", pong = "a/health" }
"#;
        check(
            text,
            &[
                "line 7: unknown service `pingg`",
                "line 11: duplicate instance `a` (first at line 6)",
                "line 14: `a` depends on unknown instance `zz`",
                "line 15: input `ping` reads from unknown instance `nobody`",
                "line 15: type mismatch: `a/health` carries dropj_msgs/msg/ServiceStatus",
            ],
        );
    }

    #[test]
    fn syntax_errors_and_missing_binaries_are_reported() {
        check(
            "[group]\nname = \"x\"\n[[process]]\ninstance = 3\n",
            &["line 4: invalid type"],
        );
        check(
            "[group]\nname = \"x\"\n[[process]]\ninstance = \"a\"\nservice = \"ping\"\nbinary = \"no-such-binary-xyz\"\n",
            &["line 6: binary `no-such-binary-xyz` not found"],
        );
    }

    #[test]
    fn valid_group_is_ordered_by_dependencies_and_wires_inputs() {
        let text = r#"
[group]
name = "demo"
[[process]]
instance = "probe"
service = "ping"
binary = "/bin/sh"
depends_on = ["pong"]
inputs = { pong = "pong/pong" }
[[process]]
instance = "pong"
service = "ping"
binary = "/bin/sh"
"#;
        let g = validate(text, None).expect("valid");
        let order: Vec<&str> = g.processes.iter().map(|p| p.instance.as_str()).collect();
        assert_eq!(order, ["pong", "probe"]);
        assert_eq!(
            g.processes[1]
                .env
                .get("DROPJ_INPUT_PONG")
                .map(String::as_str),
            Some("dropj/demo/ping/pong/pong")
        );
    }

    #[test]
    fn schema_errors_of_every_process_are_reported_together() {
        let text = "[group]\nname = \"d\"\n[[process]]\ninstance = \"a\"\nservice = \"ping\"\nargs = \"serve\"\n[[process]]\ninstance = \"b\"\nservice = \"ping\"\n[[process]]\ninstance = \"c\"\nservice = \"ping\"\nrestart = \"sometimes\"\nbinary = \"/bin/sh\"\n[[process]]\ninstance = \"d\"\nservce = \"ping\"\n";
        check(
            text,
            &[
                "line 6: invalid type: string \"serve\", expected a sequence",
                "line 13: unknown variant `sometimes`",
                "line 17: unknown field `servce`",
            ],
        );
        assert_eq!(process_blocks(text), vec![2..6, 6..9, 9..14, 14..17]);
    }

    #[test]
    fn bad_endpoints_and_argument_problems_are_all_reported() {
        let text = "[group]\nname = \"d\"\nendpoint = \"tcp/127.0.0.1:99999\"\n[[process]]\ninstance = \"a\"\nservice = \"ping\"\nbinary = \"/bin/sh\"\nargs = [\"x\"]\n[[process]]\ninstance = \"b\"\nservice = \"ping\"\nbinary = \"/bin/sh\"\n";
        let seen = std::cell::RefCell::new(Vec::new());
        let check = |p: &Process, group: &str, endpoint: &str| {
            seen.borrow_mut()
                .push((p.instance.clone(), group.to_string(), endpoint.to_string()));
            vec![format!("bad args {:?}", p.args), "second".to_string()]
        };
        let problems = validate_with(text, None, &check).expect_err("invalid");
        let got: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
        assert_eq!(
            got,
            [
                "[group] endpoint `tcp/127.0.0.1:99999`: the port `99999` must be a number in 1..=65535",
                "line 8: `a`: bad args [\"x\"]",
                "line 8: `a`: second",
                "line 10: `b`: bad args []",
                "line 10: `b`: second",
            ]
        );
        assert_eq!(seen.borrow()[0].1, "d");
        assert_eq!(endpoint_problem("tcp/127.0.0.1:7447"), None);
        assert!(endpoint_problem("tcp/:7447").is_some());
        assert!(endpoint_problem("tcp/127.0.0.1:0").is_some());
        assert!(endpoint_problem("udp/127.0.0.1:1").is_some());
    }

    #[test]
    fn dependency_cycles_are_reported() {
        let text = "[group]\nname = \"d\"\n[[process]]\ninstance = \"a\"\nservice = \"ping\"\nbinary = \"/bin/sh\"\ndepends_on = [\"b\"]\n[[process]]\ninstance = \"b\"\nservice = \"ping\"\nbinary = \"/bin/sh\"\ndepends_on = [\"a\"]\n";
        check(text, &["dependency cycle among: a, b"]);
    }
}
