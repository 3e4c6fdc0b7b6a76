//! What the `dropj-feedback` commands do, without the CLI and the bus: `serve` opens its broker
//! ([`ServeOptions::open_broker`]: D, the decoder, the store and the query set), `export`
//! writes the store ([`export_store`]), `status` reads its progress ([`status`]); and the
//! checks `--check-args` reports ([`ServeOptions::problems`], [`export_problems`],
//! [`status_problems`]). `main.rs` parses the flags and calls these.

use std::path::{Path, PathBuf};

use crate::BrokerError;
use crate::dream::{EpisodeCache, index};
use crate::export;
use crate::protocol::{JustMode, Protocol, Weights};
use crate::queries::{Sizes, Uniform};
use crate::store::Store;
use crate::web::{self, Broker, Decoder, Settings};

/// What `serve` opens its broker with: every flag but the address and the bus.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// Directory of dataset D.
    pub dream: PathBuf,
    /// World-model checkpoint directory (decodes the clips).
    pub checkpoint: PathBuf,
    /// SQLite store (created when missing).
    pub store: PathBuf,
    /// Labelling protocol of a new query set.
    pub protocol: Protocol,
    /// Labeller ids as given (trimmed, empty ones dropped, by [`ServeOptions::settings`]).
    pub labellers: Vec<String>,
    /// Environment (`cr` or `ocr`); none: what D's metadata says, else cr.
    pub env: Option<String>,
    /// dropj-multi justification row.
    pub justifications: JustMode,
    /// Weights file; none: the original code's values.
    pub weights: Option<PathBuf>,
    /// Sizes of a new query set.
    pub sizes: Sizes,
    /// Seed of a new query set.
    pub seed: u64,
    /// Decoded clips kept in memory.
    pub clip_cache: usize,
    /// Accept a checkpoint whose hash differs from the model hash D was dreamt with.
    pub allow_other_model: bool,
}

impl ServeOptions {
    /// The broker's settings in `env`.
    pub fn settings(&self, env: String) -> Result<Settings, BrokerError> {
        let weights = match &self.weights {
            Some(p) => Weights::load(p)?,
            None => Weights::default(),
        };
        Ok(Settings {
            protocol: self.protocol,
            env,
            mode: self.justifications,
            weights,
            sizes: self.sizes.clone(),
            seed: self.seed,
            labellers: self
                .labellers
                .iter()
                .map(|l| l.trim().to_string())
                .filter(|l| !l.is_empty())
                .collect(),
            clip_cache: self.clip_cache,
        })
    }

    /// Indexes D (files left out are logged), loads the decoder (refused when it is not the
    /// model D was dreamt with, unless allowed), opens the store and makes or resumes its
    /// query set.
    pub fn open_broker(&self) -> Result<Broker, BrokerError> {
        let d = index(&self.dream)?;
        for s in &d.skipped {
            tracing::warn!("D: left out {s}");
        }
        let decoder = Decoder::spawn(&self.checkpoint)?;
        if let Some(h) = &d.model_hash
            && h != decoder.hash()
            && !self.allow_other_model
        {
            return Err(BrokerError::OtherModel {
                dream: self.dream.display().to_string(),
                dreamt_by: h.clone(),
                checkpoint: self.checkpoint.display().to_string(),
                hash: decoder.hash().to_string(),
            });
        }
        let env = self
            .env
            .clone()
            .or_else(|| d.env.clone())
            .unwrap_or_else(|| "cr".into());
        let s = self.settings(env)?;
        let mut store = Store::open(&self.store)?;
        let cache = EpisodeCache::new(&self.dream, 16);
        let (set, queries) = web::prepare_queries(&mut store, &d, &cache, &s, &Uniform)?;
        Broker::new(store, set, queries, cache, decoder, &s)
    }

    /// What `--check-args` reports about these flags (the bus flags aside), without loading a
    /// model or binding a port.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        if !self.dream.is_dir() {
            p.push(format!(
                "--dream {}: no such directory",
                self.dream.display()
            ));
        }
        if let Err(e) = dropj_model_wm::checkpoint::read_manifest(&self.checkpoint) {
            p.push(format!(
                "--checkpoint {}: not a readable checkpoint: {e}",
                self.checkpoint.display()
            ));
        }
        if let Some(w) = &self.weights
            && let Err(e) = Weights::load(w)
        {
            p.push(format!("--weights: {e}"));
        }
        if self.labellers.iter().all(|l| l.trim().is_empty()) {
            p.push("--labeller: at least one labeller id".into());
        }
        if let Some(e) = &self.env
            && e != "cr"
            && e != "ocr"
        {
            p.push(format!("--env {e}: cr or ocr"));
        }
        let z = &self.sizes;
        if z.k == 0 || z.k >= z.episode_steps || z.sparse_len < 2 || z.sparse_len >= z.episode_steps
        {
            p.push(format!(
                "--k {} / --sparse-len {} must fit episodes of --episode-steps {}",
                z.k, z.sparse_len, z.episode_steps
            ));
        }
        if let Some(parent) = self.store.parent()
            && !parent.as_os_str().is_empty()
            && !parent.is_dir()
        {
            p.push(format!("--store {}: no such directory", parent.display()));
        }
        p
    }
}

/// What `export` writes.
#[derive(Debug, Clone, Default)]
pub struct ExportOptions {
    /// The SQLite store.
    pub store: PathBuf,
    /// Every answer as CSV here.
    pub csv: Option<PathBuf>,
    /// Every answer as JSON here.
    pub json: Option<PathBuf>,
    /// The reward trainer's label file here (with `dream`).
    pub trainer: Option<PathBuf>,
    /// Directory of dataset D (the trainer's rows are read from it).
    pub dream: Option<PathBuf>,
    /// Only this labeller's answers.
    pub labeller: Option<String>,
}

/// What [`export_store`] has to say as it goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ExportNote {
    /// A file was written: the line saying what it holds.
    Written(String),
    /// A trainer label was left out: D lacks its row.
    LeftOut(String),
}

/// Writes the store's answers (of one labeller, if asked) to each file asked for, in the order
/// CSV, JSON, trainer labels; `note` hears of each file once written and of each label left
/// out.
pub fn export_store(
    o: &ExportOptions,
    note: &mut dyn FnMut(ExportNote),
) -> Result<(), BrokerError> {
    let store = Store::open(&o.store)?;
    let mut answers = store.answers()?;
    if let Some(l) = &o.labeller {
        answers.retain(|x| &x.a.labeller == l);
    }
    if o.csv.is_none() && o.json.is_none() && o.trainer.is_none() {
        return Err(BrokerError::NothingToExport);
    }
    if let Some(p) = &o.csv {
        export::write_table(p, &answers, true)?;
        note(ExportNote::Written(format!(
            "{}: {} answers (CSV)",
            p.display(),
            answers.len()
        )));
    }
    if let Some(p) = &o.json {
        export::write_table(p, &answers, false)?;
        note(ExportNote::Written(format!(
            "{}: {} answers (JSON)",
            p.display(),
            answers.len()
        )));
    }
    if let (Some(p), Some(d)) = (&o.trainer, &o.dream) {
        let cache = EpisodeCache::new(d, 16);
        let r = export::write_trainer_labels(p, &answers, &cache)?;
        for m in &r.missing {
            note(ExportNote::LeftOut(m.clone()));
        }
        note(ExportNote::Written(format!(
            "{}: {} preference and {} sparse labels ({} skipped, {} superseded by a re-check's \
             answer, {} unreadable from D)",
            p.display(),
            r.preference,
            r.sparse,
            r.skipped,
            r.superseded,
            r.missing.len()
        )));
    }
    Ok(())
}

/// A store's progress, errors and agreement, as `status` prints them.
pub fn status(store: &Path) -> Result<serde_json::Value, BrokerError> {
    let s = Store::open(store)?;
    let (queries, answered) = s.counts()?;
    Ok(serde_json::json!({
        "queries": queries,
        "answered": answered,
        "labellers": s.progress()?,
        "errors": s.refused_counts()?,
        "agreement": s.agreement()?,
        "rechecks": s.recheck_counts()?,
    }))
}

/// What `--check-args` reports about `export`'s files.
pub fn export_problems(o: &ExportOptions) -> Vec<String> {
    let mut p = status_problems(&o.store);
    if let Some(d) = &o.dream
        && !d.is_dir()
    {
        p.push(format!("--dream {}: no such directory", d.display()));
    }
    p
}

/// What `--check-args` reports about a `--store` that must exist.
pub fn status_problems(store: &Path) -> Vec<String> {
    if store.is_file() {
        Vec::new()
    } else {
        vec![format!("--store {}: no such file", store.display())]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn serve_options(dir: &Path) -> ServeOptions {
        ServeOptions {
            dream: dir.join("no-dream"),
            checkpoint: dir.join("no-checkpoint"),
            store: dir.join("no-dir/store.sqlite"),
            protocol: Protocol::Drop,
            labellers: vec![" ".into()],
            env: Some("mars".into()),
            justifications: JustMode::Chuckc,
            weights: None,
            sizes: Sizes {
                pairs: 600,
                k: 0,
                sparse_segments: 90,
                sparse_len: 50,
                episode_steps: 1000,
            },
            seed: 0,
            clip_cache: 64,
            allow_other_model: false,
        }
    }

    #[test]
    fn serve_problems_name_every_bad_flag() {
        let dir = tempfile::tempdir().expect("temp dir");
        let p = serve_options(dir.path()).problems();
        let starts = [
            "--dream ",
            "--checkpoint ",
            "--labeller: at least one labeller id",
            "--env mars: cr or ocr",
            "--k 0 / --sparse-len 50 must fit episodes of --episode-steps 1000",
            "--store ",
        ];
        assert_eq!(p.len(), starts.len(), "{p:#?}");
        for (got, want) in p.iter().zip(starts) {
            assert!(got.starts_with(want), "expected `{want}…`, got `{got}`");
        }
    }

    #[test]
    fn settings_trim_the_labellers() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut o = serve_options(dir.path());
        o.labellers = vec![" ann ".into(), "".into(), "bo".into()];
        let s = o.settings("ocr".into()).expect("settings");
        assert_eq!(s.labellers, ["ann", "bo"]);
        assert_eq!(s.env, "ocr");
    }

    #[test]
    fn an_export_of_nothing_is_refused_after_the_store_opens() {
        let dir = tempfile::tempdir().expect("temp dir");
        let store = dir.path().join("store.sqlite");
        let mut notes = Vec::new();
        let o = ExportOptions {
            store: store.clone(),
            ..Default::default()
        };
        let e = export_store(&o, &mut |n| notes.push(n)).expect_err("nothing to export");
        assert_eq!(
            e.to_string(),
            "nothing to export: give --csv, --json and/or --trainer"
        );
        let csv = dir.path().join("answers.csv");
        let o = ExportOptions {
            store,
            csv: Some(csv.clone()),
            ..Default::default()
        };
        export_store(&o, &mut |n| notes.push(n)).expect("export");
        assert_eq!(
            notes,
            [ExportNote::Written(format!(
                "{}: 0 answers (CSV)",
                csv.display()
            ))]
        );
    }

    #[test]
    fn another_model_than_ds_is_refused_naming_both() {
        let e = BrokerError::OtherModel {
            dream: "d".into(),
            dreamt_by: "aaa".into(),
            checkpoint: "c".into(),
            hash: "bbb".into(),
        };
        assert_eq!(
            e.to_string(),
            "D in d was dreamt by model aaa, --checkpoint c is bbb: decode with the model D was \
             made with (or pass --allow-other-model)"
        );
    }

    #[test]
    fn check_args_problems_of_export_and_status() {
        let dir = tempfile::tempdir().expect("temp dir");
        let o = ExportOptions {
            store: dir.path().join("none.sqlite"),
            dream: Some(dir.path().join("none")),
            ..Default::default()
        };
        assert_eq!(export_problems(&o).len(), 2);
        assert_eq!(status_problems(dir.path()).len(), 1);
    }
}
