//! Cheap insurance that the docs stay true: every crate folder appears in ARCHITECTURE.md's
//! codemap, and the README's first lines give the two newcomer commands that `.ci/run` uses.

use dropj_tests::workspace_root;

#[test]
fn architecture_codemap_lists_every_crate_folder() {
    let root = workspace_root();
    let arch = std::fs::read_to_string(root.join("ARCHITECTURE.md")).expect("ARCHITECTURE.md");
    let mut missing = Vec::new();
    let mut dirs = vec![
        "protocol".to_string(),
        "bus".into(),
        "env".into(),
        "dataset".into(),
    ];
    for entry in std::fs::read_dir(root.join("services"))
        .expect("services/")
        .flatten()
    {
        if entry.path().join("Cargo.toml").is_file() {
            dirs.push(format!("services/{}", entry.file_name().to_string_lossy()));
        }
    }
    for d in dirs {
        if !arch.contains(&format!("`{d}/`")) {
            missing.push(d);
        }
    }
    assert!(
        missing.is_empty(),
        "ARCHITECTURE.md's codemap does not mention {missing:?}"
    );
}

#[test]
fn readme_starts_with_demo_and_test_commands_and_ci_runs_the_test_command() {
    let root = workspace_root();
    let readme = std::fs::read_to_string(root.join("README.md")).expect("README.md");
    let head: String = readme.lines().take(10).collect::<Vec<_>>().join("\n");
    assert!(
        head.contains("make demo") && head.contains("make test"),
        "README head:\n{head}"
    );
    let ci = std::fs::read_to_string(root.join(".ci/run")).expect(".ci/run");
    assert!(
        ci.lines().any(|l| l.trim() == "make test"),
        ".ci/run must call `make test`"
    );
}
