//! Cheap insurance that the newcomer's path stays true: the README's first lines give the two
//! commands (`make demo`, `make test`) and `.ci/run` calls that same test command. The codemap and
//! the other layout rules are checked by `tidy.rs`, which reads the workspace members.

use dropj_tests::workspace_root;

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
