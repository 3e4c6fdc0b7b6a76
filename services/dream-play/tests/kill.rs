//! A synthetic session killed with SIGKILL mid-episode: the file it was writing is repaired
//! (`dropj-dream-play repair`: `dropj-dataset`'s recover of the complete chunks, the episode
//! closed as aborted), loads in `Dataset` with its steps, lost at most the last second before
//! the kill (log times are the wall clock), and a restarted session continues with the next
//! episode number.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use dropj_dataset::Dataset;
use dropj_dream_play::record::{episode_path, next_episode};

fn synth(
    ckpt: &std::path::Path,
    rec: &std::path::Path,
    out: &std::path::Path,
    episodes: &str,
    steps: &str,
) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dropj-dream-play"));
    c.arg("synth")
        .arg("--checkpoint")
        .arg(ckpt)
        .arg("--recordings")
        .arg(rec)
        .arg("--out")
        .arg(out)
        .args(["--episodes", episodes, "--steps", steps, "--batch", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    c
}

#[test]
fn a_killed_session_loses_at_most_a_second_and_the_next_one_continues() {
    let ckpt = common::checkpoint();
    let tmp = common::tmp("kill");
    let dir = tmp.path();
    let rec = dir.join("real.mcap");
    common::write_recording(&rec, 1, 60, 2);
    let out = dir.join("d");
    let mut child = synth(&ckpt, &rec, &out, "1", "1000000")
        .spawn()
        .expect("start dropj-dream-play synth");
    let file = episode_path(&out, 0);
    let t0 = Instant::now();
    while std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0) < 200_000 {
        assert!(t0.elapsed() < Duration::from_secs(30), "no data written");
        assert!(
            child.try_wait().expect("wait").is_none(),
            "synth exited early"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(1500));
    child.kill().expect("SIGKILL");
    let killed_at = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .expect("clock")
        .as_nanos() as u64;
    child.wait().expect("reaped");

    assert!(
        Dataset::open(std::slice::from_ref(&out)).is_err()
            || Dataset::open(std::slice::from_ref(&out))
                .map(|d| d.episodes().is_empty())
                .unwrap_or(true),
        "a killed file has no usable episode before repair"
    );
    let r = dropj_dream_play::record::repair(&file).expect("repairs");
    let lost_s = killed_at.saturating_sub(r.last_log_ns) as f64 / 1e9;
    println!(
        "repaired: {} messages, {} steps, {lost_s:.2} s lost",
        r.messages, r.steps
    );
    assert!(r.closed);
    assert!(r.steps > 10, "{r:?}");
    assert!(lost_s <= 1.0, "lost {lost_s:.2} s of the episode");

    let ds = Dataset::open(std::slice::from_ref(&out)).expect("D opens after repair");
    assert!(ds.skipped().is_empty(), "{:?}", ds.skipped());
    assert_eq!(ds.episodes().len(), 1);
    assert_eq!(ds.episodes()[0].n_steps, r.steps);
    assert_eq!(ds.episodes()[0].end_reason, "aborted");
    let ep = ds.load(&ds.episodes()[0]).expect("loads");
    assert_eq!(ep.actions.len(), r.steps as usize);

    // The next session continues with episode 1.
    assert_eq!(next_episode(&out), 1);
    let st = synth(&ckpt, &rec, &out, "2", "30").status().expect("runs");
    assert!(st.success());
    let ds = Dataset::open(std::slice::from_ref(&out)).expect("D opens");
    assert_eq!(ds.episodes().len(), 2);
    assert!(episode_path(&out, 1).exists());
}
