//! The start-up every dropj binary shares, so that all `main`s look alike: logs set up the same
//! way, one runtime, and a failure printed for a person (the error's chain on one line, exit
//! code 1) instead of `anyhow`'s Debug output.
//!
//! ```no_run
//! # async fn run() -> Result<(), std::io::Error> { Ok(()) }
//! fn main() -> std::process::ExitCode {
//!     dropj_app::main_async("dropj-example", run())
//! }
//! ```
//!
//! `dropj-bus` re-exports this crate as `dropj_bus::app`; binaries that may be built without the
//! bus (the world model's offline commands) use `dropj_app` directly.
//!
//! Logs go to stderr with the `RUST_LOG` filter (default `info,zenoh=warn`), in colour only when
//! stderr is a terminal: a launcher's pipe or a log file gets plain text.
//!
//! This crate knows nothing of the bus, the models or any service.

use std::fmt::Display;
use std::future::Future;
use std::io::IsTerminal;
use std::process::{ExitCode, Termination};

/// The log filter used when `RUST_LOG` is unset.
pub const DEFAULT_LOG_FILTER: &str = "info,zenoh=warn";

/// Sets up `tracing` for a binary: `RUST_LOG` filter (default [`DEFAULT_LOG_FILTER`]), logs on
/// stderr, ANSI colours only when stderr is a terminal. A second call does nothing.
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_LOG_FILTER));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .try_init();
}

/// The line a failed binary prints: `<name>: error: <cause>: <cause>…`.
pub fn error_line(name: &str, error: &impl Display) -> String {
    format!("{name}: error: {error:#}")
}

fn exit_code<T: Termination, E: Display>(name: &str, result: Result<T, E>) -> ExitCode {
    match result {
        Ok(done) => done.report(),
        Err(e) => {
            eprintln!("{}", error_line(name, &e));
            ExitCode::FAILURE
        }
    }
}

/// A synchronous binary's `main`: sets up logs, runs `body`, and turns its result into an exit
/// code (an error is printed with its chain and gives 1; `Ok` may carry `()` or an [`ExitCode`]).
pub fn main_sync<T: Termination, E: Display>(
    name: &str,
    body: impl FnOnce() -> Result<T, E>,
) -> ExitCode {
    init_tracing();
    exit_code(name, body())
}

/// An async binary's `main`: sets up logs, runs `body` on a 2-worker tokio runtime (the
/// machines dropj targets have 2 cores), and turns its result into an exit code.
pub fn main_async<T: Termination, E: Display>(
    name: &str,
    body: impl Future<Output = Result<T, E>>,
) -> ExitCode {
    init_tracing();
    match runtime() {
        Ok(rt) => exit_code(name, rt.block_on(body)),
        Err(e) => {
            eprintln!("{name}: error: cannot start the async runtime: {e}");
            ExitCode::FAILURE
        }
    }
}

/// The runtime [`main_async`] uses, for binaries that need one inside a synchronous `main`.
pub fn runtime() -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
}

/// The flag `dropj validate` puts before a service's own arguments to ask it only to check them
/// (`dropj-ping --check-args serve --rate-hz 20`): the binary parses its command line as usual
/// (clap refuses an unknown flag or a bad value with exit code 2), checks what parsing cannot
/// (paths that must exist, endpoints), prints every problem on stderr and exits without
/// starting anything — 0 when there is none, 2 otherwise.
pub const CHECK_ARGS_FLAG: &str = "--check-args";

/// This process's command line without a leading [`CHECK_ARGS_FLAG`], and whether it was
/// there. A `main` parses the returned arguments (`Cli::parse_from(args)`) and, in check mode,
/// ends with [`check_report`] instead of running.
pub fn check_args_mode() -> (Vec<std::ffi::OsString>, bool) {
    split_check_flag(std::env::args_os().collect())
}

fn split_check_flag(mut args: Vec<std::ffi::OsString>) -> (Vec<std::ffi::OsString>, bool) {
    let check = args.get(1).is_some_and(|a| a == CHECK_ARGS_FLAG);
    if check {
        args.remove(1);
    }
    (args, check)
}

/// Ends a `--check-args` run: prints each problem as `<name>: <problem>` on stderr and returns
/// exit code 0 when there are none, 2 otherwise (clap's code for a bad command line).
pub fn check_report(name: &str, problems: &[String]) -> ExitCode {
    for p in problems {
        eprintln!("{name}: {p}");
    }
    if problems.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("outer")]
    struct Outer(#[source] std::io::Error);

    #[test]
    fn error_line_is_one_line_without_debug_output() {
        let e = std::io::Error::other("cannot open x.toml");
        let line = error_line("dropj-x", &e);
        assert_eq!(line, "dropj-x: error: cannot open x.toml");
        // A thiserror type prints its own message; anyhow's `{:#}` adds the chain.
        let line = error_line("dropj-x", &Outer(std::io::Error::other("inner")));
        assert!(!line.contains("Outer("), "{line}");
    }

    #[test]
    fn main_sync_maps_results_to_exit_codes() {
        assert_eq!(
            main_sync("t", || Ok::<(), std::io::Error>(())),
            ExitCode::SUCCESS
        );
        assert_eq!(
            main_sync("t", || Err::<(), _>(std::io::Error::other("no"))),
            ExitCode::FAILURE
        );
        assert_eq!(
            main_async("t", async { Err::<(), _>(std::io::Error::other("no")) }),
            ExitCode::FAILURE
        );
    }

    #[test]
    fn the_check_flag_is_taken_only_in_first_place() {
        let os = |v: &[&str]| v.iter().map(std::ffi::OsString::from).collect::<Vec<_>>();
        assert_eq!(
            split_check_flag(os(&["x", "--check-args", "serve"])),
            (os(&["x", "serve"]), true)
        );
        assert_eq!(
            split_check_flag(os(&["x", "serve", "--check-args"])),
            (os(&["x", "serve", "--check-args"]), false)
        );
        assert_eq!(check_report("t", &[]), ExitCode::SUCCESS);
        assert_eq!(check_report("t", &["bad".into()]), ExitCode::from(2));
    }
}
