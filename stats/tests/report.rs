//! The evaluation report end to end: a table of seeded episodes for two and for three methods,
//! its markdown, CSV and tests (the same numbers as the test functions called directly), the
//! refusals of bad rows, and the box plots written as PNG files that decode to the right size
//! and show boxes, points and labels.

use dropj_stats::plot::{BoxPlot, box_plot_png, plot_size};
use dropj_stats::report::{Metric, Report, Test};
use dropj_stats::{dunn, kruskal, mann_whitney_u};

/// A deterministic spread of `n` values around `centre` (no random generator needed).
fn spread(n: usize, centre: f64, width: f64, phase: f64) -> Vec<f64> {
    (0..n)
        .map(|i| centre + width * ((i as f64 * 2.399 + phase).sin()))
        .collect()
}

fn report(methods: &[(&str, f64, f64)]) -> Report {
    let mut r = Report::new(Metric::standard()).expect("standard metrics");
    r.add_metric(Metric::new("replans_missed", "missed plans"))
        .expect("an extra column");
    for (k, &(name, ret, grass)) in methods.iter().enumerate() {
        let returns = spread(10, ret, 300.0, k as f64);
        let grass = spread(10, grass, grass * 0.9, 1.0 + k as f64);
        for seed in 0..10u64 {
            let i = seed as usize;
            let values = [
                returns[i],
                grass[i].max(0.0),
                0.0,
                0.0,
                (returns[i] / 8.0).round(),
                1000.0,
                (seed % 3) as f64,
            ];
            r.push(name, seed, &values).expect("a valid row");
        }
    }
    r
}

fn decode(bytes: &[u8]) -> (u32, u32, Vec<u8>, png::ColorType) {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().expect("a PNG header");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("PNG data");
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf, info.color_type)
}

/// The share of pixels that are not white, and the number of distinct colours.
fn ink(rgba: &[u8], channels: usize) -> (f64, usize) {
    let px: Vec<&[u8]> = rgba.chunks(channels).collect();
    let dark = px.iter().filter(|p| p[..3] != [255, 255, 255]).count();
    let mut colours: Vec<[u8; 3]> = px.iter().map(|p| [p[0], p[1], p[2]]).collect();
    colours.sort_unstable();
    colours.dedup();
    (dark as f64 / px.len() as f64, colours.len())
}

#[test]
fn two_methods_get_mann_whitney() {
    let r = report(&[("DROPJ", 2000.0, 0.01), ("constant", 900.0, 0.2)]);
    let tests = r.comparisons();
    assert_eq!(tests.len(), 7);
    let direct = mann_whitney_u(&r.values(0, 0), &r.values(1, 0)).expect("valid");
    match &tests[0].test {
        Test::MannWhitney(m) => assert_eq!(*m, direct),
        other => panic!("return: {other:?}"),
    }
    assert!(direct.p < 0.01, "well separated returns: p = {}", direct.p);
    // chuckhole rate is 0 everywhere: scipy's p is 1 there
    match &tests[2].test {
        Test::MannWhitney(m) => assert_eq!(m.p, 1.0),
        other => panic!("chuckhole rate: {other:?}"),
    }
    let md = r.markdown();
    assert!(
        md.contains("## Mann–Whitney U, two-sided: DROPJ vs constant"),
        "{md}"
    );
    assert!(md.contains("| missed plans |"), "{md}");
    assert!(md.contains("| DROPJ | 10 |"), "{md}");
    assert!(!md.contains("Kruskal"), "{md}");

    let episodes = r.episodes_csv();
    let lines: Vec<&str> = episodes.lines().collect();
    assert_eq!(lines.len(), 21);
    assert_eq!(
        lines[0],
        "method,seed,return,grass_rate,chuckhole_rate,car_rate,tiles,steps,replans_missed"
    );
    assert!(lines[1].starts_with("DROPJ,0,"));
    // values round-trip exactly through the CSV
    let back: f64 = lines[1]
        .split(',')
        .nth(2)
        .expect("return")
        .parse()
        .expect("a number");
    assert_eq!(back, r.values(0, 0)[0]);
    assert_eq!(r.summary_csv().lines().count(), 1 + 2 * 7);
    let tests_csv = r.tests_csv();
    assert!(tests_csv.contains(&format!(
        "return,mann-whitney-u,DROPJ,constant,{},{}",
        direct.u1, direct.p
    )));
}

#[test]
fn three_methods_get_kruskal_and_dunn_holm() {
    let r = report(&[
        ("DROP", 2100.0, 0.03),
        ("DROPe", 2200.0, 0.02),
        ("DROPJ", 1500.0, 0.001),
    ]);
    let groups: Vec<Vec<f64>> = (0..3).map(|i| r.values(i, 0)).collect();
    let k = kruskal(&groups).expect("valid");
    let d = dunn(&groups).expect("valid");
    let tests = r.comparisons();
    match &tests[0].test {
        Test::KruskalDunn { kruskal, dunn } => {
            assert_eq!(*kruskal, k);
            assert_eq!(*dunn, d);
        }
        other => panic!("return: {other:?}"),
    }
    // all zero: Kruskal–Wallis is undefined, and the report says why instead of failing
    match &tests[3].test {
        Test::Undefined(why) => assert!(why.contains("identical"), "{why}"),
        other => panic!("car rate: {other:?}"),
    }
    let md = r.markdown();
    assert!(md.contains("## Kruskal–Wallis"), "{md}");
    assert!(
        md.contains("### Dunn's test, Holm-adjusted p: return"),
        "{md}"
    );
    assert!(md.contains("| DROPJ | "), "{md}");
    assert!(!md.contains("Mann–Whitney"), "{md}");
    let tests_csv = r.tests_csv();
    assert!(tests_csv.contains(&format!("return,kruskal-wallis,,,{},{}", k.h, k.p)));
    assert!(tests_csv.contains(&format!(
        "return,dunn-holm,DROP,DROPJ,{},{}",
        d.z[0][2], d.p_holm[0][2]
    )));
    assert!(tests_csv.contains("car_rate,undefined,"));
}

#[test]
fn bad_rows_and_columns_are_refused() {
    let mut r = Report::new(Metric::standard()).expect("standard metrics");
    assert!(r.push("m", 0, &[1.0, 2.0]).is_err(), "too few values");
    assert!(
        r.push("m", 0, &[1.0, f64::NAN, 0.0, 0.0, 1.0, 1.0])
            .is_err(),
        "NaN"
    );
    assert!(r.push(" ", 0, &[0.0; 6]).is_err(), "no name");
    assert!(
        r.add_metric(Metric::new("tiles", "tiles again")).is_err(),
        "duplicate key"
    );
    assert!(
        r.add_metric(Metric::new("a/b", "slash")).is_err(),
        "a key that is no file name"
    );
    r.push("m", 0, &[0.0; 6]).expect("a valid row");
    assert!(
        r.add_metric(Metric::new("late", "late")).is_err(),
        "a column after episodes"
    );
    assert!(Report::new(Vec::new()).is_err());
    let dir = tempfile::tempdir().expect("a temporary directory");
    let empty = Report::new(Metric::standard()).expect("standard metrics");
    assert!(empty.write(dir.path()).is_err());
    // one method: a table, no tests
    assert!(r.markdown().contains("No tests"));
}

#[test]
fn report_files_are_written_and_plots_decode() {
    let r = report(&[
        ("DROPJ", 2000.0, 0.01),
        ("constant [0, 0.2, 0]", 900.0, 0.2),
        ("random", 100.0, 0.6),
    ]);
    let dir = tempfile::tempdir().expect("a temporary directory");
    let out = dir.path().join("eval");
    let files = r.write(&out).expect("written");
    for p in [
        &files.markdown,
        &files.episodes_csv,
        &files.summary_csv,
        &files.tests_csv,
    ] {
        let text = std::fs::read_to_string(p).expect("readable");
        assert!(!text.is_empty(), "{}", p.display());
    }
    assert_eq!(
        std::fs::read_to_string(&files.markdown).expect("readable"),
        r.markdown()
    );
    assert_eq!(files.plots.len(), 7);
    assert_eq!(files.plots[0], out.join("box-return.png"));
    let (w, h) = plot_size(3);
    for p in &files.plots {
        let bytes = std::fs::read(p).expect("readable");
        let (pw, ph, pixels, colour) = decode(&bytes);
        assert_eq!((pw, ph), (w, h), "{}", p.display());
        let channels = match colour {
            png::ColorType::Rgba => 4,
            png::ColorType::Rgb => 3,
            other => panic!("{}: colour type {other:?}", p.display()),
        };
        let (share, colours) = ink(&pixels, channels);
        assert!(
            share > 0.02 && share < 0.6,
            "{}: {share} of the pixels inked",
            p.display()
        );
        assert!(colours >= 5, "{}: {colours} colours", p.display());
    }
}

#[test]
fn plots_show_their_data() {
    let plot = |shift: f64| BoxPlot {
        title: "return".into(),
        y_label: "return".into(),
        groups: vec![
            ("A".into(), spread(10, 1000.0 + shift, 200.0, 0.0)),
            ("B".into(), vec![1500.0; 10]),
        ],
    };
    let a = box_plot_png(&plot(0.0)).expect("drawn");
    let b = box_plot_png(&plot(400.0)).expect("drawn");
    assert_ne!(decode(&a).2, decode(&b).2, "other data, same picture");
    assert_eq!(
        box_plot_png(&plot(0.0)).expect("drawn"),
        a,
        "not deterministic"
    );
    let (w, h, px, _) = decode(&a);
    assert_eq!((w, h), plot_size(2));
    // the median line's colour appears in both boxes' columns
    let channels = px.len() / (w * h) as usize;
    let red_cols: Vec<u32> = (0..w)
        .filter(|&x| {
            (0..h).any(|y| {
                let i = ((y * w + x) as usize) * channels;
                px[i..i + 3] == [140, 20, 20]
            })
        })
        .collect();
    assert!(red_cols.iter().any(|&x| x < w / 2) && red_cols.iter().any(|&x| x > w / 2));
    let empty = BoxPlot {
        title: "t".into(),
        y_label: "y".into(),
        groups: vec![],
    };
    assert!(box_plot_png(&empty).is_err());
    let bad = BoxPlot {
        title: "t".into(),
        y_label: "y".into(),
        groups: vec![("A".into(), vec![f64::INFINITY])],
    };
    assert!(box_plot_png(&bad).is_err());
}

#[test]
fn episodes_csv_reads_back_and_merges() {
    let r = report(&[("DROPJ", 2000.0, 0.01), ("constant, braking", 900.0, 0.2)]);
    let text = r.episodes_csv();
    let back = Report::from_episodes_csv(&text).expect("its own CSV");
    // keys round-trip; an extra column's label is made from its key
    let keys = |r: &Report| {
        r.metrics()
            .iter()
            .map(|m| m.key.clone())
            .collect::<Vec<_>>()
    };
    assert_eq!(keys(&back), keys(&r));
    assert_eq!(back.metrics()[6].label, "replans missed");
    assert_eq!(back.methods(), r.methods());
    // a second file of the same columns adds a method; the tests switch to Kruskal–Wallis
    let other = report(&[("random", 100.0, 0.6)]);
    let mut merged = back.clone();
    assert_eq!(merged.push_episodes_csv(&other.episodes_csv()), Ok(10));
    assert_eq!(merged.methods().len(), 3);
    assert!(matches!(
        merged.comparisons()[0].test,
        Test::KruskalDunn { .. }
    ));
    // other columns, a bad number or a bad seed: refused with the row, nothing added
    let mut fixed = back.clone();
    let bad_header = "method,seed,return\nA,0,1\n";
    assert!(fixed.push_episodes_csv(bad_header).is_err());
    let mut lines: Vec<String> = other.episodes_csv().lines().map(String::from).collect();
    lines[3] = lines[3].replacen(",2,", ",two,", 1);
    let err = fixed
        .push_episodes_csv(&lines.join("\n"))
        .expect_err("a bad seed");
    assert!(err.to_string().contains("row 4"), "{err}");
    assert_eq!(fixed, back, "a refused file adds nothing");
    assert!(Report::from_episodes_csv("").is_err());
    assert!(Report::from_episodes_csv("seed,method,return\n").is_err());
    // an unknown column gets a label from its key
    let custom = Report::from_episodes_csv("method,seed,mean_speed\nA,0,3.5\n").expect("valid");
    assert_eq!(custom.metrics()[0].label, "mean speed");
}

#[test]
fn two_models_under_one_name_are_never_pooled() {
    let mut a = report(&[("mpc", 1500.0, 0.01)]);
    a.set_model("mpc", "reward-aaaa").expect("first model");
    assert_eq!(a.model("mpc"), Some("reward-aaaa"));
    let text = a.episodes_csv();
    assert!(text.starts_with("method,seed,model,"), "{text}");
    let back = Report::from_episodes_csv(&text).expect("its own CSV");
    assert_eq!(back.model("mpc"), Some("reward-aaaa"));
    assert_eq!(back.methods(), a.methods());
    // the same model again merges
    let mut merged = back.clone();
    assert_eq!(merged.push_episodes_csv(&text), Ok(10));
    // another model under the same name is refused, naming both, and nothing is added
    let mut b = report(&[("mpc", 900.0, 0.2)]);
    b.set_model("mpc", "reward-bbbb").expect("first model");
    let mut refused = back.clone();
    let err = refused
        .push_episodes_csv(&b.episodes_csv())
        .expect_err("two models under one name");
    assert!(
        err.to_string().contains("reward-aaaa") && err.to_string().contains("reward-bbbb"),
        "{err}"
    );
    assert_eq!(refused, back, "a refused file adds nothing");
    assert!(a.set_model("mpc", "reward-bbbb").is_err());
    // named apart, both stay
    let mut c = report(&[("drope", 900.0, 0.2)]);
    c.set_model("drope", "reward-bbbb").expect("first model");
    let mut apart = back.clone();
    assert_eq!(apart.push_episodes_csv(&c.episodes_csv()), Ok(10));
    assert_eq!(apart.methods().len(), 2);
    // "model" is the column's, never a metric's key
    assert!(Report::from_episodes_csv("method,seed,model\nA,0,x\n").is_err());
}

#[test]
fn the_binary_merges_files_into_one_report() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let a = dir.path().join("a.csv");
    let b = dir.path().join("b.csv");
    std::fs::write(&a, report(&[("DROPJ", 2000.0, 0.01)]).episodes_csv()).expect("written");
    std::fs::write(&b, report(&[("constant", 900.0, 0.2)]).episodes_csv()).expect("written");
    let out = dir.path().join("report");
    let bin = env!("CARGO_BIN_EXE_dropj-stats");
    let run = std::process::Command::new(bin)
        .args(["report", "--title", "Merged"])
        .arg("--out")
        .arg(&out)
        .arg(&a)
        .arg(&b)
        .output()
        .expect("the binary runs");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.starts_with("# Merged"), "{stdout}");
    assert!(
        stdout.contains("Mann–Whitney U, two-sided: DROPJ vs constant"),
        "{stdout}"
    );
    assert!(out.join("box-return.png").is_file());
    assert!(out.join("tests.csv").is_file());
    // --check-args: a missing file is reported, exit code 2, nothing written
    let check = std::process::Command::new(bin)
        .args(["--check-args", "report", "--out"])
        .arg(dir.path().join("never"))
        .arg(dir.path().join("missing.csv"))
        .output()
        .expect("the binary runs");
    assert_eq!(check.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&check.stderr).contains("missing.csv"));
    assert!(!dir.path().join("never").exists());
    let ok = std::process::Command::new(bin)
        .args(["--check-args", "report", "--out"])
        .arg(&out)
        .arg(&a)
        .output()
        .expect("the binary runs");
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
}
