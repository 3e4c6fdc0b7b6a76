//! Asking a service whether its arguments are good, before anything starts: `dropj validate`
//! and `dropj up` run `<binary> --check-args <args…>` (with the environment the process would
//! get) for every dropj service of a group. The binary parses its command line as it would to
//! run — clap refuses an unknown flag or a bad value — checks what parsing cannot see (files
//! that must exist, endpoints), prints every problem on stderr and exits without opening the bus:
//! 0 when there is none, 2 otherwise (see `dropj_app::check_args_mode`).
//!
//! Only binaries named `dropj-*` that declare liveliness (`on_bus = true`) are asked; others are
//! not dropj programs and get no flag they do not know.

use crate::group::Process;
use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The flag put before a service's arguments.
pub const CHECK_ARGS_FLAG: &str = "--check-args";

/// Longest a binary may take to check its arguments.
pub const CHECK_TIMEOUT: Duration = Duration::from_secs(10);

/// Whether the launcher asks `p` to check its arguments.
pub fn is_checked(p: &Process) -> bool {
    p.on_bus
        && p.binary
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with("dropj-"))
}

/// The problems `p` reports in its own arguments (none for processes that are not asked, see
/// [`is_checked`]). `group` and `endpoint` give the environment it would be started with.
pub fn check(p: &Process, group: &str, endpoint: &str) -> Vec<String> {
    if !is_checked(p) {
        return Vec::new();
    }
    let bin = p.binary.display();
    let mut child = match Command::new(&p.binary)
        .arg(CHECK_ARGS_FLAG)
        .args(&p.args)
        .envs(p.launch_env(group, endpoint))
        .env("RUST_LOG", "error")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
    {
        Ok(c) => c,
        Err(e) => return vec![format!("cannot run {bin} to check its arguments: {e}")],
    };
    // Read stderr on a thread so a chatty binary cannot block on a full pipe.
    let reader = child.stderr.take().map(|mut err| {
        std::thread::spawn(move || {
            let mut text = String::new();
            let _ = err.read_to_string(&mut text);
            text
        })
    });
    let deadline = Instant::now() + CHECK_TIMEOUT;
    let status = loop {
        match child.try_wait() {
            Ok(Some(st)) => break Some(st),
            Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(10)),
            Ok(None) | Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                break None;
            }
        }
    };
    let text = reader.and_then(|r| r.join().ok()).unwrap_or_default();
    match status {
        None => vec![format!(
            "{bin} did not finish checking its arguments in {CHECK_TIMEOUT:?} (does it support {CHECK_ARGS_FLAG}?)"
        )],
        Some(st) if st.success() => Vec::new(),
        Some(st) => {
            if text.contains(&format!("unexpected argument '{CHECK_ARGS_FLAG}'")) {
                eprintln!(
                    "dropj: note: `{}` ({bin}) cannot check its arguments yet (it does not know {CHECK_ARGS_FLAG}); they were not checked",
                    p.instance
                );
                return Vec::new();
            }
            let mut lines = problem_lines(&text);
            if lines.is_empty() {
                lines.push(format!(
                    "{bin} refused its arguments ({st}) without saying why"
                ));
            }
            lines
        }
    }
}

/// The lines of a `--check-args` report that say something: clap's usage and help hints go.
fn problem_lines(text: &str) -> Vec<String> {
    text.lines()
        .map(str::trim)
        .filter(|l| {
            !l.is_empty() && !l.starts_with("Usage:") && !l.starts_with("For more information")
        })
        .map(str::to_string)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::group::RestartPolicy;
    use std::collections::BTreeMap;
    use std::path::PathBuf;

    fn process(binary: &str, on_bus: bool) -> Process {
        Process {
            instance: "a".into(),
            args_line: 1,
            service: "ping".into(),
            binary: PathBuf::from(binary),
            args: vec![],
            env: BTreeMap::new(),
            depends_on: vec![],
            restart: RestartPolicy::Never,
            on_bus,
        }
    }

    #[test]
    fn only_dropj_services_on_the_bus_are_asked() {
        assert!(is_checked(&process("/x/dropj-ping", true)));
        assert!(!is_checked(&process("/x/dropj-ping", false)));
        assert!(!is_checked(&process("/bin/sh", true)));
        assert_eq!(
            check(&process("/bin/false", true), "g", "tcp/h:1"),
            Vec::<String>::new()
        );
    }

    #[test]
    fn clap_noise_is_dropped_from_reports() {
        let text = "error: unexpected argument '--x' found\n\n  tip: to pass '--x' as a value, use '-- --x'\n\nUsage: dropj-ping serve [OPTIONS]\n\nFor more information, try '--help'.\n";
        assert_eq!(
            problem_lines(text),
            [
                "error: unexpected argument '--x' found",
                "tip: to pass '--x' as a value, use '-- --x'"
            ]
        );
    }
}
