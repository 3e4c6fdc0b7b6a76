//! The p-values of dropj-stats against scipy's and scikit-posthocs' on fixed samples: the
//! committed values in golden/stats_reference.json (written by
//! scripts/reference/stats_reference.py), and a live run of that script when python3 has scipy
//! and scikit-posthocs. Tolerance: 1e-11 relative (plus 1e-14 absolute for values near 0);
//! `STATS_SHOW=1` prints every value that differs by more than 1e-13.

use std::path::Path;
use std::process::Command;

use dropj_stats::{Alternative, dunn, kruskal, mann_whitney_u_with, quantile, rankdata, spearman};
use serde_json::Value;

const REL: f64 = 1e-11;
const ABS: f64 = 1e-14;

thread_local! {
    /// The largest relative difference seen by `close` on this thread.
    static WORST: std::cell::Cell<f64> = const { std::cell::Cell::new(0.0) };
}

fn close(what: &str, got: f64, want: f64) -> Result<(), String> {
    let rel = if want == 0.0 {
        (got - want).abs()
    } else {
        ((got - want) / want).abs()
    };
    if std::env::var_os("STATS_SHOW").is_some() && rel > 1e-13 {
        eprintln!("{what}: {rel:e}");
    }
    WORST.with(|w| w.set(w.get().max(rel)));
    if (got - want).abs() <= REL * want.abs() + ABS {
        Ok(())
    } else {
        Err(format!(
            "{what}: got {got:e}, scipy {want:e} (relative {:e})",
            ((got - want) / want).abs()
        ))
    }
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("an array")
        .iter()
        .map(|x| x.as_f64().expect("a number"))
        .collect()
}

fn groups(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().expect("groups").iter().map(floats).collect()
}

fn name(case: &Value) -> &str {
    case["name"].as_str().expect("a name")
}

/// Compares every case of a reference document; returns the mismatches and the number of
/// values compared.
fn compare(reference: &Value) -> (Vec<String>, usize) {
    let mut bad = Vec::new();
    let mut checked = 0;
    let mut check = |r: Result<(), String>| {
        checked += 1;
        if let Err(e) = r {
            bad.push(e);
        }
    };
    for case in reference["mann_whitney"].as_array().expect("mann_whitney") {
        let (a, b) = (floats(&case["a"]), floats(&case["b"]));
        for (key, alt) in [
            ("two-sided", Alternative::TwoSided),
            ("less", Alternative::Less),
            ("greater", Alternative::Greater),
        ] {
            let want = &case[key];
            match mann_whitney_u_with(&a, &b, alt) {
                Ok(r) => {
                    let what = format!("mann_whitney {} {key}", name(case));
                    check(close(
                        &format!("{what} U1"),
                        r.u1,
                        want["u1"].as_f64().expect("u1"),
                    ));
                    check(close(
                        &format!("{what} p"),
                        r.p,
                        want["p"].as_f64().expect("p"),
                    ));
                }
                Err(e) => check(Err(format!("mann_whitney {}: {e}", name(case)))),
            }
        }
    }
    for case in reference["kruskal"].as_array().expect("kruskal") {
        let g = groups(&case["groups"]);
        let (h, p) = (&case["h"], &case["p"]);
        match kruskal(&g) {
            // scipy returns NaN where all values are identical; dropj-stats refuses
            Ok(r) => {
                check(close(
                    &format!("kruskal {} H", name(case)),
                    r.h,
                    h.as_f64().expect("h"),
                ));
                check(close(
                    &format!("kruskal {} p", name(case)),
                    r.p,
                    p.as_f64().expect("p"),
                ));
            }
            Err(e) => check(Err(format!("kruskal {}: {e}", name(case)))),
        }
    }
    for case in reference["dunn"].as_array().expect("dunn") {
        let g = groups(&case["groups"]);
        let (holm, raw) = (groups(&case["p_holm"]), groups(&case["p_raw"]));
        match dunn(&g) {
            Ok(d) => {
                for i in 0..g.len() {
                    for j in 0..g.len() {
                        let what = format!("dunn {} [{i}][{j}]", name(case));
                        check(close(&format!("{what} holm"), d.p_holm[i][j], holm[i][j]));
                        check(close(&format!("{what} raw"), d.p_raw[i][j], raw[i][j]));
                    }
                }
            }
            Err(e) => check(Err(format!("dunn {}: {e}", name(case)))),
        }
    }
    for case in reference["spearman"].as_array().expect("spearman") {
        let (a, b) = (floats(&case["a"]), floats(&case["b"]));
        match spearman(&a, &b) {
            Ok(s) => {
                let rho = case["rho"].as_f64().expect("rho");
                check(close(&format!("spearman {} rho", name(case)), s.rho, rho));
                check(close(
                    &format!("spearman {} p", name(case)),
                    s.p,
                    case["p"].as_f64().expect("p"),
                ));
            }
            Err(e) => check(Err(format!("spearman {}: {e}", name(case)))),
        }
    }
    for case in reference["quantiles"].as_array().expect("quantiles") {
        let x = floats(&case["x"]);
        for (q, want) in floats(&case["q"]).into_iter().zip(floats(&case["values"])) {
            match quantile(&x, q) {
                Ok(v) => check(close(&format!("quantile {} {q}", name(case)), v, want)),
                Err(e) => check(Err(format!("quantile {}: {e}", name(case)))),
            }
        }
    }
    (bad, checked)
}

fn assert_matches(reference: &Value, source: &str) {
    WORST.with(|w| w.set(0.0));
    let (bad, checked) = compare(reference);
    eprintln!(
        "{source}: {checked} values compared, largest relative difference {:e}",
        WORST.with(|w| w.get())
    );
    assert!(checked >= 250, "{source}: only {checked} values compared");
    assert!(
        bad.is_empty(),
        "{source}: {} of {checked} values differ from scipy:\n{}",
        bad.len(),
        bad.join("\n")
    );
}

fn golden_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/stats_reference.json")
}

#[test]
fn committed_scipy_values_match() {
    let text = std::fs::read_to_string(golden_path()).expect("the committed reference values");
    let reference: Value = serde_json::from_str(&text).expect("valid JSON");
    assert_matches(&reference, "committed golden values");
}

#[test]
fn a_wrong_value_is_caught() {
    // the comparison itself can fail: one perturbed p-value must be reported
    let text = std::fs::read_to_string(golden_path()).expect("the committed reference values");
    let mut reference: Value = serde_json::from_str(&text).expect("valid JSON");
    let p = reference["kruskal"][0]["p"].as_f64().expect("p");
    reference["kruskal"][0]["p"] = Value::from(p * (1.0 + 1e-8));
    let (bad, _) = compare(&reference);
    assert_eq!(bad.len(), 1, "{bad:?}");
}

#[test]
fn ranks_are_average_ranks() {
    let r = rankdata(&[10.0, 20.0, 10.0, 30.0]);
    assert_eq!(r.ranks, vec![1.5, 3.0, 1.5, 4.0]);
}

#[test]
fn live_scipy_matches() {
    const TEST: &str = "live_scipy_matches";
    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/reference/stats_reference.py");
    let probe = Command::new("python3")
        .args(["-c", "import scipy, scikit_posthocs"])
        .output();
    if !matches!(&probe, Ok(o) if o.status.success()) {
        dropj_tests::skip_unless_ci(
            TEST,
            "python3 with scipy and scikit-posthocs",
            "pip install -r scripts/requirements-test.txt",
        );
        return;
    }
    let out = Command::new("python3")
        .arg(&script)
        .arg("-")
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "{} failed: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let reference: Value = serde_json::from_slice(&out.stdout).expect("the script prints JSON");
    assert_matches(&reference, "live scipy");
}
