//! Prints every episode of the recordings given as one JSON line: the reset seed, the env id
//! and the per-step rewards (`rewards[k]` earned by `actions[k]`), for scripts that need the
//! env's own return of a stretch of a recording (`scripts/env-order-labels.py`).
//!
//! `cargo run -p dropj-dataset --example episode_rewards -- RECORDINGS...`

fn main() -> anyhow::Result<()> {
    let paths: Vec<std::path::PathBuf> = std::env::args().skip(1).map(Into::into).collect();
    if paths.is_empty() {
        anyhow::bail!("usage: episode_rewards RECORDINGS... (MCAP files or directories)");
    }
    let ds = dropj_dataset::Dataset::open(&paths)?;
    for r in ds.episodes() {
        let ep = ds.load(r)?;
        println!(
            "{}",
            serde_json::json!({ "seed": r.seed, "env_id": r.env_id, "rewards": ep.rewards })
        );
    }
    Ok(())
}
