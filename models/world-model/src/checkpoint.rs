//! Versioned checkpoints: a directory with `world-model.safetensors` (weights, keys `vae.*`
//! and `mdn.*`), `world-model.json` (format name and version, architecture, content hash,
//! metrics, training progress) and, for resuming, the two Adam states in burnpack files.
//!
//! The content hash is the SHA-256 of the safetensors file; loading recomputes it and refuses
//! a file that does not match its manifest, and weights that hold NaN or ±∞ (a diverged run's
//! weights hash as well as any others) are refused naming the tensor. Loading into a requested
//! architecture that differs from the checkpoint's is refused with a message naming the first
//! differing field. Training itself lives in `train.rs`.

use std::fs;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::{ArchConfig, TrainConfig};
use crate::model::WorldModel;

/// Format name written into every manifest.
pub const FORMAT: &str = "dropj-world-model";
/// Current manifest version; older versions are refused (there are none yet).
pub const FORMAT_VERSION: u32 = 1;
/// Weights file name inside a checkpoint directory.
pub const WEIGHTS_FILE: &str = "world-model.safetensors";
/// Manifest file name inside a checkpoint directory.
pub const MANIFEST_FILE: &str = "world-model.json";
/// Adam state of the VAE (burnpack), for resuming.
pub const VAE_OPTIM_FILE: &str = "optim-vae.bpk";
/// Adam state of the MDN-RNN (burnpack), for resuming.
pub const MDN_OPTIM_FILE: &str = "optim-mdn.bpk";
/// Adam state of the VAE when trained on the CPU kernels (safetensors `m`, `v`, metadata `t`).
pub const VAE_ADAM_FILE: &str = "adam-vae.safetensors";
/// Adam state of the MDN-RNN when trained on the CPU kernels.
pub const MDN_ADAM_FILE: &str = "adam-mdn.safetensors";

/// Checkpoint errors.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The manifest is not valid JSON of the expected shape.
    #[error("{path}: bad manifest: {why}")]
    Manifest {
        /// The file.
        path: PathBuf,
        /// The cause.
        why: String,
    },
    /// Another format or version.
    #[error("{0}")]
    Version(String),
    /// The weights do not match the manifest's hash.
    #[error("{path}: content hash {actual} does not match the manifest's {expected}")]
    Hash {
        /// The weights file.
        path: PathBuf,
        /// Hash in the manifest.
        expected: String,
        /// Hash of the file.
        actual: String,
    },
    /// The checkpoint's architecture is not the requested one.
    #[error("checkpoint {path} has another architecture ({preset}): {field}")]
    Architecture {
        /// The checkpoint directory.
        path: PathBuf,
        /// The checkpoint's preset name.
        preset: String,
        /// The first differing field.
        field: String,
    },
    /// Reading or writing tensors failed.
    #[error("{path}: {why}")]
    Tensors {
        /// The file.
        path: PathBuf,
        /// The cause.
        why: String,
    },
    /// A weight tensor holds NaN or an infinity (the hash only proves the file is unchanged).
    #[error(
        "{path}: tensor {tensor} holds {count} non-finite value(s) (first: {first} at index \
         {index}); the run that wrote it diverged: retrain or resume from an earlier checkpoint"
    )]
    NonFinite {
        /// The weights file.
        path: PathBuf,
        /// The tensor's name in the file, e.g. `vae.encoder.0.weight`.
        tensor: String,
        /// How many of its values are not finite.
        count: usize,
        /// The first non-finite value (`NaN`, `inf` or `-inf`).
        first: f64,
        /// Its flat index in the tensor.
        index: usize,
    },
    /// The architecture in the manifest cannot be built.
    #[error("invalid architecture in checkpoint: {0}")]
    Model(String),
}

/// Why a training stage ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StageStop {
    /// It ran its step budget (`vae_max_steps`, `mdn_max_steps`): the same data, configuration
    /// and seed give the same weights, however busy the machine, as long as the thread count
    /// (cores, or `RAYON_NUM_THREADS`) is the same: it decides how the sums are split.
    Steps,
    /// Its validation error stopped improving at the lowest learning rate (early stop): as
    /// reproducible as [`StageStop::Steps`].
    Plateau,
    /// Its wall-clock budget (`vae_max_secs`, `mdn_max_secs`, `--minutes`) ran out first: a
    /// slower or busier machine stops it earlier and trains a different, weaker model.
    Time,
}

impl StageStop {
    /// How the training summary names it.
    pub fn describe(self) -> &'static str {
        match self {
            StageStop::Steps => "its step budget",
            StageStop::Plateau => "a plateau at the lowest learning rate",
            StageStop::Time => "its TIME budget, before its step budget",
        }
    }
}

/// Training progress, so `train --resume` continues where it stopped.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainProgress {
    /// VAE optimiser steps done.
    pub vae_steps: usize,
    /// Whether the VAE stage finished (early stop or budget).
    pub vae_done: bool,
    /// Current VAE learning rate.
    pub vae_lr: f64,
    /// Why the VAE stage ended (`None` while it runs, and in manifests written before this
    /// field existed).
    #[serde(default)]
    pub vae_stop: Option<StageStop>,
    /// MDN-RNN optimiser steps done.
    pub mdn_steps: usize,
    /// Whether the MDN-RNN stage finished.
    pub mdn_done: bool,
    /// Current MDN-RNN learning rate.
    pub mdn_lr: f64,
    /// Why the MDN-RNN stage ended.
    #[serde(default)]
    pub mdn_stop: Option<StageStop>,
    /// VAE validation curve: (step, mean squared error per pixel).
    pub vae_val_curve: Vec<(usize, f64)>,
    /// MDN-RNN validation curve: (step, next-latent mean squared error).
    pub mdn_val_curve: Vec<(usize, f64)>,
    /// Seconds spent training so far.
    pub train_secs: f64,
}

/// The manifest (`world-model.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// [`FORMAT_VERSION`] at write time.
    pub format_version: u32,
    /// The architecture.
    pub arch: ArchConfig,
    /// The training hyper-parameters used.
    pub train: TrainConfig,
    /// SHA-256 of the weights file, lower-case hex.
    pub content_hash: String,
    /// Named metrics (e.g. `vae_val_mse`, `mdn_val_latent_mse`).
    pub metrics: std::collections::BTreeMap<String, f64>,
    /// Training progress.
    pub progress: TrainProgress,
}

impl Manifest {
    /// A manifest of the current format for `arch` trained with `train`: no content hash yet
    /// ([`save`] fills it), no metrics, no progress.
    pub fn new(arch: ArchConfig, train: TrainConfig) -> Manifest {
        Manifest {
            format: FORMAT.into(),
            format_version: FORMAT_VERSION,
            arch,
            train,
            content_hash: String::new(),
            metrics: Default::default(),
            progress: TrainProgress::default(),
        }
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// SHA-256 of a file, hex.
pub fn file_hash(path: &Path) -> Result<String, CheckpointError> {
    let bytes = fs::read(path).map_err(io(path))?;
    Ok(hex(&Sha256::digest(&bytes)))
}

/// Refuses safetensors bytes (the weights file at `path`) with a floating-point tensor that
/// holds NaN or ±∞, naming the first such tensor (in name order).
pub fn check_finite(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    use safetensors::Dtype;
    let st =
        safetensors::SafeTensors::deserialize(bytes).map_err(|e| CheckpointError::Tensors {
            path: path.to_path_buf(),
            why: e.to_string(),
        })?;
    let mut names = st.names();
    names.sort();
    for name in names {
        let view = st.tensor(name).map_err(|e| CheckpointError::Tensors {
            path: path.to_path_buf(),
            why: format!("{name}: {e}"),
        })?;
        let data = view.data();
        let values: Box<dyn Iterator<Item = f64>> = match view.dtype() {
            Dtype::F32 => Box::new(
                data.chunks_exact(4)
                    .map(|b| f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))),
            ),
            Dtype::F64 => Box::new(
                data.chunks_exact(8)
                    .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])),
            ),
            // integers cannot be non-finite; checkpoints hold no other float types
            _ => continue,
        };
        let mut first = None;
        let mut count = 0usize;
        for (i, v) in values.enumerate() {
            if !v.is_finite() {
                count += 1;
                first.get_or_insert((i, v));
            }
        }
        if let Some((index, first)) = first {
            return Err(CheckpointError::NonFinite {
                path: path.to_path_buf(),
                tensor: name.to_string(),
                count,
                first,
                index,
            });
        }
    }
    Ok(())
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Writes weights and manifest into `dir` (created if needed); returns the content hash.
/// The manifest's `content_hash` is overwritten with the hash of the written weights.
///
/// Crash-safe: both files are written in full under `.tmp` names, then the weights and then
/// the manifest are renamed into place. A process killed between the two renames leaves new
/// weights next to the old manifest and the new one still in `world-model.json.tmp`; the next
/// [`read_manifest`] or [`load`] finishes that rename when the pending manifest's hash matches
/// the weights, so a training run killed at any moment resumes from its last checkpoint.
pub fn save(
    dir: &Path,
    model: &WorldModel,
    manifest: &Manifest,
) -> Result<String, CheckpointError> {
    let staged = stage(dir, model, manifest)?;
    let weights = dir.join(WEIGHTS_FILE);
    fs::rename(&staged.weights_tmp, &weights).map_err(io(&weights))?;
    let mpath = dir.join(MANIFEST_FILE);
    if let Err(e) = fs::rename(&staged.manifest_tmp, &mpath) {
        // A reader of this directory (`info`, a loading service) may have finished the rename
        // for us between our two renames; that is success, anything else is not.
        let done = e.kind() == std::io::ErrorKind::NotFound
            && read_manifest(dir).is_ok_and(|m| m.content_hash == staged.hash);
        if !done {
            return Err(io(&mpath)(e));
        }
    }
    Ok(staged.hash)
}

/// A checkpoint written under temporary names, not yet renamed into place.
struct Staged {
    weights_tmp: PathBuf,
    manifest_tmp: PathBuf,
    hash: String,
}

fn manifest_tmp(dir: &Path) -> PathBuf {
    dir.join(format!("{MANIFEST_FILE}.tmp"))
}

fn stage(dir: &Path, model: &WorldModel, manifest: &Manifest) -> Result<Staged, CheckpointError> {
    fs::create_dir_all(dir).map_err(io(dir))?;
    let tmp = dir.join(format!("{WEIGHTS_FILE}.tmp"));
    // One metadata key only: safetensors writes its metadata map in a HashMap's order, which
    // changes from save to save, so several keys made the file (and the content hash) of the
    // same weights differ. The format version and the preset are in the manifest.
    let mut store = SafetensorsStore::from_file(&tmp)
        .clear_metadata()
        .metadata("format", FORMAT);
    model
        .save_into(&mut store)
        .map_err(|e| CheckpointError::Tensors {
            path: tmp.clone(),
            why: e.to_string(),
        })?;
    let hash = file_hash(&tmp)?;
    let mut m = manifest.clone();
    m.content_hash = hash.clone();
    m.format = FORMAT.into();
    m.format_version = FORMAT_VERSION;
    let text = serde_json::to_string_pretty(&m).map_err(|e| CheckpointError::Manifest {
        path: dir.join(MANIFEST_FILE),
        why: e.to_string(),
    })?;
    let mtmp = manifest_tmp(dir);
    fs::write(&mtmp, text).map_err(io(&mtmp))?;
    Ok(Staged {
        weights_tmp: tmp,
        manifest_tmp: mtmp,
        hash,
    })
}

/// Finishes a [`save`] that was killed between its two renames (see there); otherwise does
/// nothing. A pending manifest that does not describe the weights in place is left alone.
fn finish_interrupted_save(dir: &Path) -> Result<(), CheckpointError> {
    let mtmp = manifest_tmp(dir);
    let weights = dir.join(WEIGHTS_FILE);
    if !mtmp.exists() || !weights.exists() {
        return Ok(());
    }
    let Ok(text) = fs::read_to_string(&mtmp) else {
        return Ok(());
    };
    let pending = serde_json::from_str::<serde_json::Value>(&text)
        .ok()
        .and_then(|v| v.get("content_hash")?.as_str().map(str::to_string));
    if pending.is_some_and(|h| h == file_hash(&weights).unwrap_or_default()) {
        let mpath = dir.join(MANIFEST_FILE);
        fs::rename(&mtmp, &mpath).map_err(io(&mpath))?;
        tracing::warn!(
            "{}: finished a checkpoint save that was interrupted",
            dir.display()
        );
    }
    Ok(())
}

/// Reads and checks the manifest of the checkpoint in `dir`.
pub fn read_manifest(dir: &Path) -> Result<Manifest, CheckpointError> {
    finish_interrupted_save(dir)?;
    let mpath = dir.join(MANIFEST_FILE);
    let text = fs::read_to_string(&mpath).map_err(io(&mpath))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| CheckpointError::Manifest {
            path: mpath.clone(),
            why: e.to_string(),
        })?;
    let format = value.get("format").and_then(|v| v.as_str()).unwrap_or("");
    let version = value.get("format_version").and_then(|v| v.as_u64());
    if format != FORMAT {
        return Err(CheckpointError::Version(format!(
            "{}: format {format:?} is not {FORMAT:?}",
            mpath.display()
        )));
    }
    if version != Some(u64::from(FORMAT_VERSION)) {
        let found = match version {
            Some(v) => format!("format version {v} is not supported"),
            None => "`format_version` is missing or not a number".to_string(),
        };
        return Err(CheckpointError::Version(format!(
            "{}: {found} (this build reads version {FORMAT_VERSION}; a newer checkpoint needs \
             a newer dropj-world-model)",
            mpath.display()
        )));
    }
    serde_json::from_value(value).map_err(|e| CheckpointError::Manifest {
        path: mpath,
        why: e.to_string(),
    })
}

/// Loads the checkpoint in `dir`; with `expect` set, refuses another architecture.
pub fn load(
    dir: &Path,
    expect: Option<&ArchConfig>,
    device: &Device,
) -> Result<(WorldModel, Manifest), CheckpointError> {
    let manifest = read_manifest(dir)?;
    if let Some(want) = expect
        && let Some(field) = manifest.arch.mismatch(want)
    {
        return Err(CheckpointError::Architecture {
            path: dir.to_path_buf(),
            preset: manifest.arch.name.clone(),
            field,
        });
    }
    let weights = dir.join(WEIGHTS_FILE);
    let bytes = fs::read(&weights).map_err(io(&weights))?;
    let actual = hex(&Sha256::digest(&bytes));
    if actual != manifest.content_hash {
        return Err(CheckpointError::Hash {
            path: weights,
            expected: manifest.content_hash.clone(),
            actual,
        });
    }
    check_finite(&weights, &bytes)?;
    drop(bytes);
    let mut model = WorldModel::new(&manifest.arch, device)
        .map_err(|e| CheckpointError::Model(e.to_string()))?;
    let mut store = SafetensorsStore::from_file(&weights);
    let result = model
        .load_from(&mut store)
        .map_err(|e| CheckpointError::Tensors {
            path: weights.clone(),
            why: e.to_string(),
        })?;
    if !result.errors.is_empty() || !result.missing.is_empty() {
        return Err(CheckpointError::Tensors {
            path: weights,
            why: format!(
                "{} errors, {} missing tensors{}{}",
                result.errors.len(),
                result.missing.len(),
                result
                    .errors
                    .first()
                    .map(|e| format!("; first error: {e}"))
                    .unwrap_or_default(),
                result
                    .missing
                    .first()
                    .map(|(path, _)| format!("; first missing: {path}"))
                    .unwrap_or_default()
            ),
        });
    }
    Ok((model, manifest))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> ArchConfig {
        let mut a = ArchConfig::quick();
        a.mdn.hidden = 16;
        a
    }

    fn manifest(arch: &ArchConfig) -> Manifest {
        Manifest::new(arch.clone(), TrainConfig::default())
    }

    #[test]
    fn the_same_weights_always_get_the_same_content_hash() {
        let device = Device::flex();
        let arch = tiny();
        let model = WorldModel::new(&arch, &device).expect("model");
        let hashes: Vec<String> = (0..4)
            .map(|_| {
                let tmp_dir = tempfile::tempdir().expect("temp dir");
                save(tmp_dir.path(), &model, &manifest(&arch)).expect("save")
            })
            .collect();
        assert!(hashes.iter().all(|h| *h == hashes[0]), "{hashes:?}");
    }

    #[test]
    fn save_load_round_trip_keeps_weights_and_refuses_changes() {
        let device = Device::flex();
        let tmp_dir = tempfile::tempdir().expect("temp dir");
        let dir = tmp_dir.path().to_path_buf();
        let arch = tiny();
        let model = WorldModel::new(&arch, &device).expect("model");
        let hash = save(&dir, &model, &manifest(&arch)).expect("save");
        assert_eq!(hash.len(), 64);
        let (loaded, m) = load(&dir, Some(&arch), &device).expect("load");
        assert_eq!(m.content_hash, hash);
        let w0 = model.mdn.head.weight.val().into_data();
        let w1 = loaded.mdn.head.weight.val().into_data();
        assert_eq!(w0, w1);

        // another architecture is refused, naming the field
        let mut other = arch.clone();
        other.mdn.mixtures = 7;
        let err = load(&dir, Some(&other), &device).expect_err("must refuse");
        let msg = err.to_string();
        assert!(
            msg.contains("mdn.mixtures: checkpoint 5, requested 7"),
            "{msg}"
        );

        // tampered weights are refused
        let wpath = dir.join(WEIGHTS_FILE);
        let mut bytes = fs::read(&wpath).expect("read");
        let last = bytes.len() - 1;
        bytes[last] ^= 0xff;
        fs::write(&wpath, bytes).expect("write");
        assert!(matches!(
            load(&dir, None, &device),
            Err(CheckpointError::Hash { .. })
        ));
    }

    #[test]
    fn weights_with_nan_are_refused_naming_the_tensor_although_the_hash_matches() {
        let device = Device::flex();
        let tmp_dir = tempfile::tempdir().expect("temp dir");
        let dir = tmp_dir.path().to_path_buf();
        let arch = tiny();
        let mut model = WorldModel::new(&arch, &device).expect("model");
        let w = model.mdn.head.weight.clone();
        model.mdn.head.weight = w.map(|t| {
            let (shape, device) = (t.shape(), t.device());
            let mut v: Vec<f32> = t.try_into_vec_as::<f32>().expect("read");
            v[3] = f32::NAN;
            v[7] = f32::INFINITY;
            Tensor::from_data(TensorData::new(v, shape), &device)
        });
        // `save` writes the hash of what it wrote: the hash check alone would pass
        save(&dir, &model, &manifest(&arch)).expect("save");
        let err = load(&dir, None, &device).expect_err("NaN weights must be refused");
        match &err {
            CheckpointError::NonFinite {
                tensor,
                count,
                index,
                first,
                ..
            } => {
                assert_eq!(tensor, "mdn.head.weight");
                assert_eq!((*count, *index), (2, 3));
                assert!(first.is_nan());
            }
            other => panic!("expected NonFinite, got {other}"),
        }
        let msg = err.to_string();
        assert!(
            msg.contains("tensor mdn.head.weight holds 2 non-finite"),
            "{msg}"
        );
        // the same weights made finite again load
        let fine = WorldModel::new(&arch, &device).expect("model");
        save(&dir, &fine, &manifest(&arch)).expect("save");
        load(&dir, None, &device).expect("finite weights load");
    }

    #[test]
    fn an_unknown_format_version_is_reported_without_debug_formatting() {
        let device = Device::flex();
        let tmp_dir = tempfile::tempdir().expect("temp dir");
        let dir = tmp_dir.path().to_path_buf();
        let arch = tiny();
        let model = WorldModel::new(&arch, &device).expect("model");
        save(&dir, &model, &manifest(&arch)).expect("save");
        let mpath = dir.join(MANIFEST_FILE);
        let text = fs::read_to_string(&mpath).expect("read");
        let mut v: serde_json::Value = serde_json::from_str(&text).expect("json");
        v["format_version"] = serde_json::json!(2);
        fs::write(&mpath, v.to_string()).expect("write");
        let msg = read_manifest(&dir).expect_err("version 2").to_string();
        assert!(msg.contains("format version 2 is not supported"), "{msg}");
        assert!(!msg.contains("Some("), "{msg}");
        v.as_object_mut().expect("object").remove("format_version");
        fs::write(&mpath, v.to_string()).expect("write");
        let msg = read_manifest(&dir).expect_err("no version").to_string();
        assert!(msg.contains("`format_version` is missing"), "{msg}");
        assert!(!msg.contains("None"), "{msg}");
    }

    #[test]
    fn a_save_killed_between_its_renames_is_finished_by_the_next_load() {
        let device = Device::flex();
        let tmp_dir = tempfile::tempdir().expect("temp dir");
        let dir = tmp_dir.path().to_path_buf();
        let arch = tiny();
        let first = WorldModel::new(&arch, &device).expect("model");
        let h1 = save(&dir, &first, &manifest(&arch)).expect("save");
        // the next save gets as far as renaming its weights, then the process dies
        let second = WorldModel::new(&arch, &device).expect("model");
        let staged = stage(&dir, &second, &manifest(&arch)).expect("stage");
        fs::rename(&staged.weights_tmp, dir.join(WEIGHTS_FILE)).expect("rename");
        assert_ne!(staged.hash, h1);
        let (loaded, m) = load(&dir, Some(&arch), &device).expect("recovered");
        assert_eq!(m.content_hash, staged.hash);
        assert!(!manifest_tmp(&dir).exists());
        assert_eq!(
            loaded.mdn.head.weight.val().into_data(),
            second.mdn.head.weight.val().into_data()
        );
        // killed before any rename: the old checkpoint stays as it was
        let third = WorldModel::new(&arch, &device).expect("model");
        let _ = stage(&dir, &third, &manifest(&arch)).expect("stage");
        let (_, m) = load(&dir, Some(&arch), &device).expect("old one intact");
        assert_eq!(m.content_hash, staged.hash);
    }
}
