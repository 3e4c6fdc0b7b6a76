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
//! - No service crate depends on another service crate (a model is linked from its model
//!   crate under `models/`); only tests may link a trainer, to train a tiny model
//!   (dev-dependencies). The consumers of a model link no trainer, no autodiff, no optimiser
//!   and no progress bars (checked on `cargo tree`).
//! - No module imports from a module that imports it back, within each crate.
//! - A binary's `main.rs` holds at most [`MAIN_MAX_LINES`] lines: its arguments and calls
//!   into the library.
//! - Every workspace member is in ARCHITECTURE.md's codemap, every `services/*` folder is a member.
//! - No `#[ignore]`d tests; a test that can skip for a missing tool fails under `CI=true`;
//!   temporary files come from `tempfile` (removed when the test ends), not hand-named paths
//!   in `std::env::temp_dir()`.
//! - Docs name only paths that exist in the repository, and never `shared/` (a clone has none).

use dropj_tests::workspace_root;
use std::path::{Path, PathBuf};

/// The most lines a binary's `main.rs` may have (ARCHITECTURE.md: a main is its clap arguments
/// and a call into the library).
const MAIN_MAX_LINES: usize = 300;

/// The crates that use a trained model and must not link what trains one.
const MODEL_CONSUMERS: &[&str] = &[
    "dropj-mpc-controller",
    "dropj-dream-play",
    "dropj-labeller",
    "dropj-feedback-broker",
];

/// What a model's consumer never links: the trainers, burn's autodiff and optimisers, and
/// progress bars (the model crates show none).
const TRAINER_CRATES: &[&str] = &[
    "dropj-world-model",
    "dropj-reward-trainer",
    "burn-autodiff",
    "burn-optim",
    "indicatif",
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
    "models",
    "eval",
    "stats",
    "vision",
    "docs",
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

/// The `dropj-*` normal dependencies of a manifest.
fn normal_dropj_deps(manifest: &toml::Table) -> Vec<String> {
    manifest
        .get("dependencies")
        .and_then(|t| t.as_table())
        .map(|t| {
            t.keys()
                .filter(|k| k.starts_with("dropj-"))
                .cloned()
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn no_service_crate_depends_on_another_service_crate() {
    let mut service_crates = Vec::new();
    for dir in service_dirs() {
        let m = manifest(&dir.join("Cargo.toml"));
        service_crates.push(m["package"]["name"].as_str().expect("name").to_string());
    }
    let mut bad = Vec::new();
    for dir in service_dirs() {
        let m = manifest(&dir.join("Cargo.toml"));
        let name = m["package"]["name"].as_str().expect("name");
        for dep in normal_dropj_deps(&m) {
            if service_crates.contains(&dep) {
                bad.push(format!("{name} depends on {dep}"));
            }
        }
    }
    // The workspace's shared dependency table invites links; it lists no service crate.
    let root = manifest(&workspace_root().join("Cargo.toml"));
    let shared = root["workspace"]["dependencies"]
        .as_table()
        .expect("workspace.dependencies");
    for dep in shared.keys() {
        if service_crates.contains(dep) {
            bad.push(format!(
                "[workspace.dependencies] lists the service crate {dep}"
            ));
        }
    }
    assert!(
        bad.is_empty(),
        "a service links another service's crate (link the model crate under models/ \
         instead): {bad:#?}"
    );
}

/// The packages in `cargo tree -p <package> -e normal`, leaving out the workspace-hack crate
/// (which unifies features on purpose, so that `-p` builds reuse the workspace build).
fn normal_tree(package: &str) -> Vec<String> {
    let out = std::process::Command::new(env!("CARGO"))
        .current_dir(workspace_root())
        .args([
            "tree",
            "--offline",
            "--locked",
            "-p",
            package,
            "-e",
            "normal",
        ])
        .args([
            "--prune",
            "dropj-workspace-hack",
            "--prefix",
            "none",
            "-f",
            "{p}",
        ])
        .output()
        .expect("run cargo tree");
    assert!(
        out.status.success(),
        "cargo tree -p {package}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_string)
        .collect()
}

/// The directory of the workspace member named `package`.
fn member_dir(package: &str) -> PathBuf {
    let root = workspace_root();
    members()
        .into_iter()
        .map(|m| root.join(m))
        .find(|d| manifest(&d.join("Cargo.toml"))["package"]["name"].as_str() == Some(package))
        .unwrap_or_else(|| panic!("no member {package}"))
}

#[test]
fn a_models_consumers_link_no_trainer() {
    // The check reads what it should: the trainer itself links autodiff and progress bars.
    let trainer = normal_tree("dropj-world-model");
    for t in ["burn-autodiff", "indicatif"] {
        assert!(
            trainer.iter().any(|p| p == t),
            "the trainer's tree lacks {t}: {trainer:?}"
        );
    }
    let mut bad = Vec::new();
    // The model crates: no trainer, no autodiff or optimiser, no CLI, no progress bars, no bus.
    for model in ["dropj-model-wm", "dropj-model-reward"] {
        let tree = normal_tree(model);
        for t in TRAINER_CRATES
            .iter()
            .chain(&["clap", "dropj-bus", "zenoh", "tokio"])
        {
            if tree.iter().any(|p| p == t) {
                bad.push(format!("{model} links {t}"));
            }
        }
    }
    for consumer in MODEL_CONSUMERS {
        let tree = normal_tree(consumer);
        assert!(
            tree.iter().any(|p| p == "dropj-model-wm"),
            "{consumer}: cargo tree does not list dropj-model-wm; is the check reading it?"
        );
        // A consumer may show progress bars of its own work (it lists indicatif itself), never
        // get them through what it links.
        let own = manifest(&member_dir(consumer).join("Cargo.toml"));
        let own_bars = own
            .get("dependencies")
            .and_then(|d| d.as_table())
            .is_some_and(|d| d.contains_key("indicatif"));
        for t in TRAINER_CRATES {
            if *t == "indicatif" && own_bars {
                continue;
            }
            if tree.iter().any(|p| p == t) {
                bad.push(format!("{consumer} links {t}"));
            }
        }
    }
    // Deployment drives no simulator in-process: the oracle and the diagnosis are dropj-eval's.
    let mpc = normal_tree("dropj-mpc-controller");
    for sim in ["dropj-simulator", "rapier2d"] {
        if mpc.iter().any(|p| p == sim) {
            bad.push(format!("dropj-mpc-controller links {sim}"));
        }
    }
    assert!(
        bad.is_empty(),
        "a consumer of a trained model links what trains one (use the model crates), or the \
         controller links the simulator: {bad:#?}"
    );
}

/// The module a source file is, as a path from its crate's root (`src/a/b.rs` and
/// `src/a/b/mod.rs` are `a::b`; `lib.rs` and `main.rs` are the root, ``).
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).expect("under src");
    let mut parts: Vec<String> = rel
        .iter()
        .map(|c| c.to_string_lossy().trim_end_matches(".rs").to_string())
        .collect();
    if matches!(
        parts.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        parts.pop();
    }
    parts.join("::")
}

/// The modules of `modules` that `text` (the file of module `me`) names through `crate::…`
/// paths, each resolved to the longest module that exists; itself left out.
fn imports(text: &str, me: &str, modules: &[String]) -> Vec<String> {
    let mut out = Vec::new();
    for (_, line) in code_lines(text) {
        let mut rest = line;
        while let Some(i) = rest.find("crate::") {
            let tail = &rest[i + "crate::".len()..];
            let path: String = tail
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == ':')
                .collect();
            let segs: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
            for n in (1..=segs.len()).rev() {
                let m = segs[..n].join("::");
                if modules.contains(&m) {
                    if m != me && !me.starts_with(&format!("{m}::")) && !out.contains(&m) {
                        out.push(m);
                    }
                    break;
                }
            }
            rest = &tail[path.len().min(tail.len())..];
            if path.is_empty() {
                break;
            }
        }
    }
    out
}

#[test]
fn no_module_imports_from_a_module_that_imports_it_back() {
    let root = workspace_root();
    let mut bad = Vec::new();
    for member in members() {
        let src = root.join(&member).join("src");
        if !src.is_dir() {
            continue;
        }
        let files: Vec<PathBuf> = files(&src, "rs")
            .into_iter()
            .filter(|f| !f.starts_with(src.join("bin")))
            .collect();
        let modules: Vec<String> = files.iter().map(|f| module_of(&src, f)).collect();
        let edges: Vec<(String, Vec<String>)> = files
            .iter()
            .zip(&modules)
            .map(|(f, m)| (m.clone(), imports(&read(f), m, &modules)))
            .collect();
        let deps = |m: &str| -> &[String] {
            edges
                .iter()
                .find(|(n, _)| n == m)
                .map_or(&[], |(_, d)| d.as_slice())
        };
        // A cycle through `m`: a path of imports from one of m's imports back to m.
        for (m, direct) in &edges {
            let mut seen: Vec<String> = Vec::new();
            let mut stack: Vec<Vec<String>> = direct.iter().map(|d| vec![d.clone()]).collect();
            while let Some(path) = stack.pop() {
                let last = path.last().expect("non-empty").clone();
                if &last == m {
                    let cycle = std::iter::once(m.clone()).chain(path).collect::<Vec<_>>();
                    bad.push(format!("{member}: {}", cycle.join(" → ")));
                    break;
                }
                if seen.contains(&last) {
                    continue;
                }
                seen.push(last.clone());
                for d in deps(&last) {
                    let mut p = path.clone();
                    p.push(d.clone());
                    stack.push(p);
                }
            }
        }
    }
    assert!(
        bad.is_empty(),
        "import cycles between modules (move what both need into a module of its own): \
         {bad:#?}"
    );
}

#[test]
fn import_cycle_detection_reads_crate_paths() {
    let modules: Vec<String> = ["a", "b", "b::c"].iter().map(|s| s.to_string()).collect();
    let text = "use crate::b::c::Thing;\nfn f() { crate::a::g(); }\n// crate::b in a comment\n";
    assert_eq!(imports(text, "x", &modules), vec!["b::c", "a"]);
    assert_eq!(
        imports("use crate::b::{X, Y};", "b::c", &modules),
        Vec::<String>::new()
    );
    assert_eq!(module_of(Path::new("src"), Path::new("src/b/c.rs")), "b::c");
    assert_eq!(module_of(Path::new("src"), Path::new("src/b/mod.rs")), "b");
    assert_eq!(module_of(Path::new("src"), Path::new("src/lib.rs")), "");
}

#[test]
fn every_main_is_its_arguments_and_a_call_into_the_library() {
    let root = workspace_root();
    let mut bad = Vec::new();
    for member in members() {
        let main = root.join(&member).join("src/main.rs");
        if main.is_file() {
            let n = read(&main).lines().count();
            if n > MAIN_MAX_LINES {
                bad.push(format!("{}: {n} lines", rel(&main)));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "main.rs over {MAIN_MAX_LINES} lines (move the orchestration into the library, in named \
         steps): {bad:#?}"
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
        // The notebook is dated history: it names the paths of its day, moved verbatim.
        let history = rel(&doc).starts_with("docs/notebook/");
        for path in doc_paths(&text).into_iter().filter(|_| !history) {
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
        let text = read(&path);
        // Doc comments name paths from the repository root or from their crate's folder
        // (`tests/parity.rs` in a crate's source is that crate's test).
        let docs: String = text
            .lines()
            .map(str::trim_start)
            .filter(|l| l.starts_with("///") || l.starts_with("//!"))
            .map(|l| l.trim_start_matches('/').trim_start_matches('!'))
            .collect::<Vec<_>>()
            .join(" ");
        let crate_dir = path
            .ancestors()
            .find(|d| d.join("Cargo.toml").is_file())
            .unwrap_or(&root)
            .to_path_buf();
        for p in doc_paths(&docs) {
            if !root.join(&p).exists() && !crate_dir.join(&p).exists() {
                bad.push(format!(
                    "{}: a doc comment names `{p}`, which does not exist",
                    rel(&path)
                ));
            }
        }
        for (n, line) in text.lines().enumerate() {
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
