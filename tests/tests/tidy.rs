//! The workspace's invariants, checked by reading the source tree (the way rust-analyzer's
//! `tidy` test does): the shape every service has, where the bus may be opened, which crates may
//! link which, and that the docs name only paths that exist. Each check prints every violation
//! it finds, with the file, so a failure says what to move where.
//!
//! The rules, written down in ARCHITECTURE.md ("Service shape"):
//! - `zenoh::open` appears only in `bus/src/` (and in tests and benches that need a raw peer).
//! - `Bus::open` appears only in a service's binary: `src/main.rs` or a module that `main.rs`
//!   declares (the bus module `src/serve.rs`, the CLI `src/cli.rs`) and `lib.rs` does not.
//! - A service's library (every other file under `src/`) mentions neither `zenoh` nor
//!   `dropj_bus` (the launcher's library may use `dropj_bus`, never `zenoh`).
//! - A service crate depends on another service's crate only to embed a model (the crates in
//!   [`MODEL_CRATES`]); the launcher links none.
//! - Every workspace member is in ARCHITECTURE.md's codemap, every `services/*` folder is a member.
//! - No `#[ignore]`d tests; a test that can skip for a missing tool fails under `CI=true`;
//!   temporary files come from `tempfile` (removed when the test ends), not hand-named paths
//!   in `std::env::temp_dir()`.
//! - Docs name only paths that exist in the repository, and never `shared/` (a clone has none).

use dropj_tests::workspace_root;
use std::path::{Path, PathBuf};

/// Service crates whose library other services may link: they embed a model in-process where
/// latency demands it (the simulator's library is the oracle's model in `dropj eval
/// --diagnose`: the true dynamics, stepped from snapshots). Nothing else of one service is
/// another's business.
const MODEL_CRATES: &[&str] = &[
    "dropj-world-model",
    "dropj-reward-trainer",
    "dropj-simulator",
];

/// Top-level folders a doc path may start with.
const REPO_DIRS: &[&str] = &[
    "protocol",
    "app",
    "bus",
    "hack",
    "env",
    "dataset",
    "kernels",
    "preprocess",
    "services",
    "deploy",
    "scripts",
    "tests",
    "examples",
    ".ci",
];

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn rel(path: &Path) -> String {
    path.strip_prefix(workspace_root())
        .unwrap_or(path)
        .display()
        .to_string()
}

/// Every file under `dir` whose name ends with `ext`, skipping build output and hidden folders.
fn files(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            let name = entry.file_name().to_string_lossy().to_string();
            if path.is_dir() {
                if name != "target" && !name.starts_with('.') && name != "node_modules" {
                    stack.push(path);
                }
            } else if name.ends_with(ext) {
                out.push(path);
            }
        }
    }
    out.sort();
    out
}

fn manifest(path: &Path) -> toml::Table {
    read(path)
        .parse::<toml::Table>()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The workspace members, read from the root Cargo.toml.
fn members() -> Vec<String> {
    let root = manifest(&workspace_root().join("Cargo.toml"));
    root["workspace"]["members"]
        .as_array()
        .expect("workspace.members")
        .iter()
        .map(|m| m.as_str().expect("member path").to_string())
        .collect()
}

/// Folders under `services/` that hold a crate.
fn service_dirs() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(workspace_root().join("services"))
        .expect("services/")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.join("Cargo.toml").is_file())
        .collect();
    dirs.sort();
    dirs
}

/// Lines of `text` with `//` comments and doc comments removed (so docs may name the rules).
fn code_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().filter_map(|(i, line)| {
        let code = match line.find("//") {
            Some(at) => &line[..at],
            None => line,
        };
        (!code.trim().is_empty()).then_some((i + 1, code))
    })
}

fn is_test_or_bench(path: &Path) -> bool {
    let r = rel(path);
    r.starts_with("tests/")
        || r.contains("/tests/")
        || r.contains("/benches/")
        || r.contains("/examples/")
}

/// The modules a service's `main.rs` declares (`mod cli;`, `mod serve;`): compiled into the
/// binary only, so they may use the bus.
fn binary_modules(service_dir: &Path) -> Vec<String> {
    let main = service_dir.join("src/main.rs");
    let Ok(text) = std::fs::read_to_string(main) else {
        return Vec::new();
    };
    code_lines(&text)
        .filter_map(|(_, code)| {
            let code = code.trim();
            let name = code.strip_prefix("mod ")?.strip_suffix(';')?;
            Some(name.trim().to_string())
        })
        .collect()
}

/// A file of a service's binary: `src/main.rs`, `src/bin/…`, or a module `main.rs` declares.
fn is_binary_file(path: &Path) -> bool {
    if is_main(path) {
        return true;
    }
    let r = rel(path);
    let Some(rest) = r.strip_prefix("services/") else {
        return false;
    };
    let Some((service, in_src)) = rest.split_once("/src/") else {
        return false;
    };
    let module = in_src
        .split('/')
        .next()
        .unwrap_or("")
        .trim_end_matches(".rs");
    binary_modules(&workspace_root().join("services").join(service)).contains(&module.to_string())
}

fn is_main(path: &Path) -> bool {
    let r = rel(path);
    r.starts_with("services/") && (r.ends_with("/src/main.rs") || r.contains("/src/bin/"))
}

/// `file:line` of every code line (comments excluded) containing `needle` in the `.rs` files
/// under `dir` that `allowed` does not exempt.
fn uses(dir: &Path, needle: &str, allowed: impl Fn(&Path) -> bool) -> Vec<String> {
    let mut found = Vec::new();
    for path in files(dir, ".rs") {
        if allowed(&path) {
            continue;
        }
        for (line, code) in code_lines(&read(&path)) {
            if code.contains(needle) {
                found.push(format!("{}:{line}", rel(&path)));
            }
        }
    }
    found
}

#[test]
fn zenoh_is_opened_only_by_the_bus_crate() {
    let bad = uses(&workspace_root(), "zenoh::open", |path| {
        rel(path).starts_with("bus/src/") || is_test_or_bench(path)
    });
    assert!(
        bad.is_empty(),
        "zenoh::open outside bus/src/ (add what you need to dropj-bus instead): {bad:#?}"
    );
}

#[test]
fn the_bus_is_opened_only_in_a_service_binary() {
    let services = workspace_root().join("services");
    let bad = uses(&services, "Bus::open", |path| {
        is_test_or_bench(path) || is_binary_file(path)
    });
    assert!(
        bad.is_empty(),
        "Bus::open in a service library; move it to the binary (src/main.rs or src/serve.rs, \
         declared by main.rs): {bad:#?}"
    );
}

#[test]
fn service_libraries_know_nothing_of_the_bus() {
    let mut bad = Vec::new();
    for dir in service_dirs() {
        let launcher = dir.ends_with("launcher");
        let src = dir.join("src");
        let lib = src.join("lib.rs");
        let binary = binary_modules(&dir);
        if lib.is_file() {
            for (line, code) in code_lines(&read(&lib)) {
                let declared = code
                    .trim()
                    .trim_start_matches("pub ")
                    .trim_start_matches("pub(crate) ");
                let module = declared
                    .strip_prefix("mod ")
                    .map(|m| m.trim_end_matches(';').trim());
                if let Some(module) = module.filter(|m| binary.iter().any(|b| b == m)) {
                    bad.push(format!(
                        "{}:{line}: `mod {module}` is a binary module (main.rs declares it)",
                        rel(&lib)
                    ));
                }
            }
        }
        for path in files(&src, ".rs") {
            if is_binary_file(&path) {
                continue;
            }
            for (line, code) in code_lines(&read(&path)) {
                let zenoh = code.contains("zenoh::") || code.contains("use zenoh");
                let bus = code.contains("dropj_bus");
                if zenoh || (bus && !launcher) {
                    bad.push(format!("{}:{line}: {}", rel(&path), code.trim()));
                }
            }
        }
    }
    assert!(
        bad.is_empty(),
        "bus code in a service library (move it to a module of the binary, e.g. src/serve.rs \
         declared by main.rs): {bad:#?}"
    );
}

/// Every `dropj-*` dependency (normal, dev or build) of a manifest.
fn dropj_deps(manifest: &toml::Table) -> Vec<String> {
    let mut out = Vec::new();
    for section in ["dependencies", "dev-dependencies", "build-dependencies"] {
        if let Some(table) = manifest.get(section).and_then(|t| t.as_table()) {
            out.extend(table.keys().filter(|k| k.starts_with("dropj-")).cloned());
        }
    }
    out
}

#[test]
fn services_link_other_services_only_to_embed_a_model() {
    let mut service_crates = Vec::new();
    for dir in service_dirs() {
        let m = manifest(&dir.join("Cargo.toml"));
        service_crates.push(m["package"]["name"].as_str().expect("name").to_string());
    }
    let mut bad = Vec::new();
    for dir in service_dirs() {
        let m = manifest(&dir.join("Cargo.toml"));
        let name = m["package"]["name"].as_str().expect("name");
        for dep in dropj_deps(&m) {
            let is_service = service_crates.contains(&dep);
            let embeds_model = MODEL_CRATES.contains(&dep.as_str());
            if is_service && (!embeds_model || name == "dropj-launcher") {
                bad.push(format!("{name} depends on {dep}"));
            }
        }
    }
    // The workspace's shared dependency table invites links; it lists only the model crates.
    let root = manifest(&workspace_root().join("Cargo.toml"));
    let shared = root["workspace"]["dependencies"]
        .as_table()
        .expect("workspace.dependencies");
    for dep in shared.keys() {
        if service_crates.contains(dep) && !MODEL_CRATES.contains(&dep.as_str()) {
            bad.push(format!(
                "[workspace.dependencies] lists the service crate {dep}"
            ));
        }
    }
    assert!(
        bad.is_empty(),
        "a service links another service's crate (only {MODEL_CRATES:?} may be linked, to \
         embed a model): {bad:#?}"
    );
}

#[test]
fn every_member_depends_on_the_workspace_hack() {
    // Without it a `-p` build resolves other features and compiles zenoh and rapier2d again.
    let root = workspace_root();
    let mut bad = Vec::new();
    for member in members() {
        if member == "hack" {
            continue;
        }
        let m = manifest(&root.join(&member).join("Cargo.toml"));
        if !dropj_deps(&m).iter().any(|d| d == "dropj-workspace-hack") {
            bad.push(member);
        }
    }
    assert!(
        bad.is_empty(),
        "members without dropj-workspace-hack (run `make hakari`): {bad:?}"
    );
}

#[test]
fn every_member_is_in_the_codemap_and_every_service_is_a_member() {
    let root = workspace_root();
    let arch = read(&root.join("ARCHITECTURE.md"));
    let members = members();
    let missing: Vec<&String> = members
        .iter()
        .filter(|m| !arch.contains(&format!("`{m}/`")))
        .collect();
    assert!(
        missing.is_empty(),
        "ARCHITECTURE.md's codemap does not mention {missing:?}"
    );
    for dir in service_dirs() {
        let r = rel(&dir);
        assert!(members.contains(&r), "{r} is not a workspace member");
    }
}

#[test]
fn no_test_is_ignored_and_skips_fail_under_ci() {
    let root = workspace_root();
    let mut ignored = Vec::new();
    let mut silent_skips = Vec::new();
    for path in files(&root, ".rs") {
        if rel(&path) == "tests/tests/tidy.rs" {
            continue;
        }
        let text = read(&path);
        for (line, code) in code_lines(&text) {
            if code.contains("#[ignore") {
                ignored.push(format!("{}:{line}", rel(&path)));
            }
        }
        let skips = text.contains("SKIPPED") || text.contains("skipping");
        let ci_aware = text.contains("\"CI\"") || text.contains("skip_unless_ci");
        if is_test_or_bench(&path) && !rel(&path).contains("/benches/") && skips && !ci_aware {
            silent_skips.push(rel(&path));
        }
    }
    assert!(
        ignored.is_empty(),
        "#[ignore]d tests (timing belongs in `make bench`): {ignored:#?}"
    );
    assert!(
        silent_skips.is_empty(),
        "tests that skip without failing under CI=true (use dropj_tests::skip_unless_ci): \
         {silent_skips:#?}"
    );
}

#[test]
fn temporary_files_come_from_tempfile() {
    let bad = uses(&workspace_root(), "env::temp_dir()", |path| {
        rel(path) == "tests/tests/tidy.rs" || rel(path).contains("/benches/")
    });
    assert!(
        bad.is_empty(),
        "hand-named temporary paths (use tempfile::tempdir(), removed when it drops): {bad:#?}"
    );
}

/// Backticked tokens of a markdown text that look like paths in this repository.
fn doc_paths(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (i, chunk) in text.split('`').enumerate() {
        if i % 2 == 0 || chunk.contains(' ') || chunk.contains('<') || chunk.contains('*') {
            continue;
        }
        let path = chunk
            .split(':')
            .next()
            .unwrap_or(chunk)
            .trim_end_matches('/');
        let top = path.split('/').next().unwrap_or("");
        if path.contains('/') && REPO_DIRS.contains(&top) && !path.contains("..") {
            out.push(path.to_string());
        }
    }
    out
}

#[test]
fn docs_name_only_paths_that_exist() {
    let root = workspace_root();
    let mut bad = Vec::new();
    for doc in files(&root, ".md") {
        let text = read(&doc);
        let doc_dir = doc.parent().unwrap_or(&root).to_path_buf();
        for path in doc_paths(&text) {
            // A path is from the repository root, or from the doc's own folder (a crate README).
            if !root.join(&path).exists() && !doc_dir.join(&path).exists() {
                bad.push(format!("{}: `{path}` does not exist", rel(&doc)));
            }
        }
        for (n, line) in text.lines().enumerate() {
            if line.contains("shared/") {
                bad.push(format!(
                    "{}:{}: cites shared/, which a clone does not have",
                    rel(&doc),
                    n + 1
                ));
            }
        }
    }
    for path in files(&root, ".rs") {
        if rel(&path) == "tests/tests/tidy.rs" {
            continue;
        }
        for (n, line) in read(&path).lines().enumerate() {
            if line.contains("/work/")
                || line.contains("shared/bench")
                || line.contains("shared/reference")
            {
                bad.push(format!(
                    "{}:{}: cites a path outside the repository",
                    rel(&path),
                    n + 1
                ));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "docs and sources name missing paths: {bad:#?}"
    );
}

#[test]
fn doc_path_extraction_finds_repo_paths_only() {
    let text = "see `services/simulator/src/env.rs:42`, `dropj/<group>/x`, `make test`, \
                `deploy/sim.toml` and `shared/paper/`";
    assert_eq!(
        doc_paths(text),
        vec!["services/simulator/src/env.rs", "deploy/sim.toml"]
    );
}
