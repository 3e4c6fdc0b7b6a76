//! The PyTorch references of the benches: scripts of `scripts/reference/` run with the
//! interpreter of `DROPJ_TORCH_PYTHON`, else the repository's `.venv-torch/bin/python` (which
//! `make bench-deps` makes). A bench prints their figures beside its own, or "not measured"
//! with the reason this gives — never a stored figure.

use std::path::PathBuf;
use std::process::{Command, Stdio};

/// The repository root (this crate sits in `tests/`).
fn root() -> PathBuf {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    root.canonicalize().unwrap_or(root)
}

/// Runs `scripts/reference/<script>` with `args` and `--json <file>`, and returns the JSON it
/// wrote; `Err` says why it was not measured (no interpreter, no torch, the script failed).
pub fn run_reference(script: &str, args: &[&str]) -> Result<serde_json::Value, String> {
    let root = root();
    let script = root.join("scripts/reference").join(script);
    let python = match std::env::var("DROPJ_TORCH_PYTHON") {
        Ok(p) => PathBuf::from(p),
        Err(_) => root.join(".venv-torch/bin/python"),
    };
    let check = Command::new(&python)
        .args(["-c", "import torch, numpy"])
        .output()
        .map_err(|e| {
            format!(
                "cannot run {} ({e}): install the reference with `make bench-deps`",
                python.display()
            )
        })?;
    if !check.status.success() {
        return Err(format!(
            "{} cannot import torch and numpy ({}): `make bench-deps` installs them",
            python.display(),
            String::from_utf8_lossy(&check.stderr)
                .lines()
                .last()
                .unwrap_or("no message")
        ));
    }
    let json = tempfile::Builder::new()
        .prefix("dropj-torch-")
        .suffix(".json")
        .tempfile()
        .map_err(|e| format!("a temporary file for the results: {e}"))?;
    let out = Command::new(&python)
        .arg(&script)
        .args(args)
        .arg("--json")
        .arg(json.path())
        .stdout(Stdio::null())
        .output()
        .map_err(|e| format!("cannot run {}: {e}", script.display()))?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = stderr.lines().rev().take(3).collect();
        return Err(format!(
            "{} failed ({}): {}",
            script.display(),
            out.status,
            tail.into_iter().rev().collect::<Vec<_>>().join(" / ")
        ));
    }
    let text = std::fs::read_to_string(json.path())
        .map_err(|e| format!("{}: no results ({e})", json.path().display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: not JSON ({e})", json.path().display()))
}
