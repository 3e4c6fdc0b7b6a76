//! Versioned reward-model checkpoints in the world model's format: a directory with
//! `reward-model.safetensors` (every member's tensors in PyTorch's layout, keys
//! `members.<m>.<layer>.weight|bias` for the preference ensemble and
//! `reward_networks.<m>.<layer>.weight|bias` for the sparse classifier, as the paper's code names
//! them) and `reward-model.json` (format name and version, model kind, input size, members,
//! the SHA-256 content hash of the weights file, the label count, held-out figures, the
//! training configuration and the files the labels came from, with their hashes).
//!
//! Loading recomputes the hash and refuses a mismatch, refuses weights holding NaN or ±∞ and,
//! when the caller names the input size it feeds, a checkpoint of another input size. Saving is
//! crash-safe as the world model's is: both files are written under `.tmp` names, then the
//! weights and then the manifest are renamed into place, and a save killed between the two
//! renames is finished by the next read when the pending manifest's hash matches the weights.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use safetensors::tensor::TensorView;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::mlp::MlpSpec;
use crate::{PrefEnsemble, SparseClassifier};

/// Format name written into every manifest.
pub const FORMAT: &str = "dropj-reward-model";
/// Current manifest version.
pub const FORMAT_VERSION: u32 = 1;
/// Weights file name inside a checkpoint directory.
pub const WEIGHTS_FILE: &str = "reward-model.safetensors";
/// Manifest file name inside a checkpoint directory.
pub const MANIFEST_FILE: &str = "reward-model.json";

/// Checkpoint errors; each prints as one line.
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
    /// The manifest is not valid JSON of the expected shape, or another format or version.
    #[error("{path}: bad manifest: {why}")]
    Manifest {
        /// The file.
        path: PathBuf,
        /// The cause.
        why: String,
    },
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
    /// The checkpoint's input size is not the caller's.
    #[error(
        "checkpoint {path} takes rows of {found} values, but this caller feeds rows of {expected}"
    )]
    InputSize {
        /// The checkpoint directory.
        path: PathBuf,
        /// The checkpoint's input size.
        found: usize,
        /// The caller's.
        expected: usize,
    },
    /// Tensors missing, of the wrong shape or type, or not finite.
    #[error("{path}: {why}")]
    Tensors {
        /// The weights file.
        path: PathBuf,
        /// The cause.
        why: String,
    },
}

/// Which of the two models a checkpoint holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    /// The preference ensemble (DROP, DROPe, DROPJ).
    Preference,
    /// The sparse-label classifier (DROS, ReQueST).
    Sparse,
}

/// A file a training run read, with its SHA-256.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputFile {
    /// What it is (`labels`, `dataset`).
    pub role: String,
    /// Its path as given to the trainer.
    pub path: String,
    /// SHA-256, lower-case hex.
    pub sha256: String,
}

/// The manifest (`reward-model.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// [`FORMAT_VERSION`] at write time.
    pub format_version: u32,
    /// The model.
    pub kind: ModelKind,
    /// Values per input row.
    pub input: usize,
    /// Ensemble members.
    pub members: usize,
    /// SHA-256 of the weights file, lower-case hex ([`save`] fills it).
    pub content_hash: String,
    /// Labels trained on.
    pub label_count: usize,
    /// Held-out figures (e.g. `heldout_argmax_accuracy`).
    pub metrics: BTreeMap<String, f64>,
    /// The training configuration used.
    pub train: serde_json::Value,
    /// The files the labels and states came from.
    pub inputs: Vec<InputFile>,
    /// Where the run stood when this was written (for `--resume`); absent in a checkpoint
    /// written without optimiser state.
    #[serde(default)]
    pub progress: Option<Progress>,
}

/// Training progress and the optimiser state file that goes with these weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// Epochs finished.
    pub epochs_done: usize,
    /// Optimiser steps taken.
    pub steps: usize,
    /// Mean training loss of each finished epoch.
    pub epoch_loss: Vec<f64>,
    /// The Adam state's file in the checkpoint directory (`adam-<hash prefix>.safetensors`:
    /// named by content, so a save killed half-way never pairs weights with another run's
    /// moments).
    pub adam_file: String,
    /// SHA-256 of that file.
    pub adam_hash: String,
    /// Adam's step count.
    pub adam_t: u64,
    /// Sparse runs: (epoch, loss, accuracy) of each validation pass so far.
    #[serde(default)]
    pub validation: Vec<(usize, f64, f64)>,
    /// Sparse runs: the epoch and validation loss of the best weights so far (the weights file
    /// holds them; the run's current weights are the tensor `current` of the Adam file).
    #[serde(default)]
    pub best: Option<(usize, f64)>,
}

impl Manifest {
    /// The world-model hash this model was trained on: an input of role `world-model` (its
    /// `sha256` is the world model's content hash), or `train.world_model_hash`.
    pub fn world_model_hash(&self) -> Option<String> {
        self.inputs
            .iter()
            .find(|i| i.role == "world-model" || i.role == "world_model")
            .map(|i| i.sha256.clone())
            .or_else(|| {
                self.train
                    .get("world_model_hash")
                    .and_then(|v| v.as_str())
                    .map(str::to_string)
            })
    }

    /// A manifest for `model` trained on `label_count` labels; no hash, metrics or inputs yet.
    pub fn new(model: &RewardModel, label_count: usize, train: serde_json::Value) -> Manifest {
        Manifest {
            format: FORMAT.into(),
            format_version: FORMAT_VERSION,
            kind: model.kind(),
            input: model.input(),
            members: model.members(),
            content_hash: String::new(),
            label_count,
            metrics: BTreeMap::new(),
            train,
            inputs: Vec::new(),
            progress: None,
        }
    }
}

/// Either model, as a checkpoint holds it.
#[derive(Debug, Clone, PartialEq)]
pub enum RewardModel {
    /// The preference ensemble.
    Preference(PrefEnsemble),
    /// The sparse classifier.
    Sparse(SparseClassifier),
}

impl RewardModel {
    /// Its kind.
    pub fn kind(&self) -> ModelKind {
        match self {
            RewardModel::Preference(_) => ModelKind::Preference,
            RewardModel::Sparse(_) => ModelKind::Sparse,
        }
    }

    /// Values per input row.
    pub fn input(&self) -> usize {
        match self {
            RewardModel::Preference(m) => m.input(),
            RewardModel::Sparse(m) => m.input(),
        }
    }

    /// Ensemble members.
    pub fn members(&self) -> usize {
        match self {
            RewardModel::Preference(m) => m.members(),
            RewardModel::Sparse(m) => m.members(),
        }
    }

    fn parts(&self) -> (&MlpSpec, &[f32], &'static str) {
        match self {
            RewardModel::Preference(m) => (m.spec(), m.params(), "members"),
            RewardModel::Sparse(m) => (m.spec(), m.params(), "reward_networks"),
        }
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// SHA-256 of a file, hex.
pub fn file_hash(path: &Path) -> Result<String, CheckpointError> {
    let bytes = fs::read(path).map_err(io(path))?;
    Ok(hex(&Sha256::digest(&bytes)))
}

fn weights_bytes(model: &RewardModel, path: &Path) -> Result<Vec<u8>, CheckpointError> {
    let (spec, params, prefix) = model.parts();
    let count = spec.param_count();
    let slots = spec.slots();
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for m in 0..model.members() {
        let member = &params[m * count..(m + 1) * count];
        for s in &slots {
            let bytes: Vec<u8> = member[s.range()]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect();
            owned.push((format!("{prefix}.{m}.{}", s.name), s.shape.clone(), bytes));
        }
    }
    let bad = |e: safetensors::SafeTensorError| CheckpointError::Tensors {
        path: path.to_path_buf(),
        why: e.to_string(),
    };
    let mut views = Vec::with_capacity(owned.len());
    for (name, shape, bytes) in &owned {
        views.push((
            name.clone(),
            TensorView::new(safetensors::Dtype::F32, shape.clone(), bytes).map_err(bad)?,
        ));
    }
    // No metadata: safetensors keeps it in a HashMap, whose order (and so the file's bytes and
    // content hash) changes from process to process; format and version are in the manifest.
    safetensors::serialize(views, None).map_err(bad)
}

fn manifest_tmp(dir: &Path) -> PathBuf {
    dir.join(format!("{MANIFEST_FILE}.tmp"))
}

/// Writes `model` and `manifest` into `dir` (created if needed), crash-safe (see the module
/// docs); returns the content hash, which overwrites the manifest's, as do kind, input size and
/// member count.
pub fn save(
    dir: &Path,
    model: &RewardModel,
    manifest: &Manifest,
) -> Result<String, CheckpointError> {
    let (wtmp, mtmp, hash) = stage(dir, model, manifest)?;
    let weights = dir.join(WEIGHTS_FILE);
    fs::rename(&wtmp, &weights).map_err(io(&weights))?;
    let mpath = dir.join(MANIFEST_FILE);
    if let Err(e) = fs::rename(&mtmp, &mpath) {
        // A reader may have finished the rename between our two renames: that is success.
        let done = e.kind() == std::io::ErrorKind::NotFound
            && read_manifest(dir).is_ok_and(|m| m.content_hash == hash);
        if !done {
            return Err(io(&mpath)(e));
        }
    }
    Ok(hash)
}

fn stage(
    dir: &Path,
    model: &RewardModel,
    manifest: &Manifest,
) -> Result<(PathBuf, PathBuf, String), CheckpointError> {
    fs::create_dir_all(dir).map_err(io(dir))?;
    let wtmp = dir.join(format!("{WEIGHTS_FILE}.tmp"));
    let bytes = weights_bytes(model, &wtmp)?;
    let hash = hex(&Sha256::digest(&bytes));
    fs::write(&wtmp, &bytes).map_err(io(&wtmp))?;
    let mut m = manifest.clone();
    m.format = FORMAT.into();
    m.format_version = FORMAT_VERSION;
    m.kind = model.kind();
    m.input = model.input();
    m.members = model.members();
    m.content_hash = hash.clone();
    let mtmp = manifest_tmp(dir);
    let text = serde_json::to_string_pretty(&m).map_err(|e| CheckpointError::Manifest {
        path: mtmp.clone(),
        why: e.to_string(),
    })?;
    fs::write(&mtmp, text).map_err(io(&mtmp))?;
    Ok((wtmp, mtmp, hash))
}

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
    let bad = |why: String| CheckpointError::Manifest {
        path: mpath.clone(),
        why,
    };
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let format = value.get("format").and_then(|v| v.as_str()).unwrap_or("");
    if format != FORMAT {
        return Err(bad(format!("format {format:?} is not {FORMAT:?}")));
    }
    match value.get("format_version").and_then(|v| v.as_u64()) {
        Some(v) if v == u64::from(FORMAT_VERSION) => {}
        Some(v) => {
            return Err(bad(format!(
                "format version {v} is not supported (this build reads {FORMAT_VERSION})"
            )));
        }
        None => return Err(bad("`format_version` is missing or not a number".into())),
    }
    serde_json::from_value(value).map_err(|e| bad(e.to_string()))
}

/// Loads the checkpoint in `dir`; with `expect_input` set, refuses another input size.
pub fn load(
    dir: &Path,
    expect_input: Option<usize>,
) -> Result<(RewardModel, Manifest), CheckpointError> {
    let manifest = read_manifest(dir)?;
    if let Some(want) = expect_input
        && want != manifest.input
    {
        return Err(CheckpointError::InputSize {
            path: dir.to_path_buf(),
            found: manifest.input,
            expected: want,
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
    let bad = |why: String| CheckpointError::Tensors {
        path: weights.clone(),
        why,
    };
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let (spec, prefix) = match manifest.kind {
        ModelKind::Preference => (crate::pref::member_spec(manifest.input), "members"),
        ModelKind::Sparse => (
            crate::sparse::member_spec(manifest.input),
            "reward_networks",
        ),
    };
    let mut params = Vec::with_capacity(manifest.members * spec.param_count());
    for m in 0..manifest.members {
        for s in spec.slots() {
            let name = format!("{prefix}.{m}.{}", s.name);
            let view = st
                .tensor(&name)
                .map_err(|e| bad(format!("tensor {name}: {e}")))?;
            if view.dtype() != safetensors::Dtype::F32 || view.shape() != s.shape.as_slice() {
                return Err(bad(format!(
                    "tensor {name} is {:?} {:?}, expected F32 {:?}",
                    view.dtype(),
                    view.shape(),
                    s.shape
                )));
            }
            let start = params.len();
            params.extend(
                view.data()
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            );
            if let Some(i) = params[start..].iter().position(|v| !v.is_finite()) {
                return Err(bad(format!(
                    "tensor {name} holds a non-finite value ({} at index {i}); the run that \
                     wrote it diverged",
                    params[start + i]
                )));
            }
        }
    }
    let to_tensors = |e: crate::RewardError| bad(e.to_string());
    let model = match manifest.kind {
        ModelKind::Preference => RewardModel::Preference(
            PrefEnsemble::from_params(manifest.input, manifest.members, params)
                .map_err(to_tensors)?,
        ),
        ModelKind::Sparse => RewardModel::Sparse(
            SparseClassifier::from_params(manifest.input, manifest.members, params)
                .map_err(to_tensors)?,
        ),
    };
    Ok((model, manifest))
}

/// Loads the preference ensemble in `dir` for callers that feed rows of `input` values (MPC);
/// refuses another input size and a sparse checkpoint.
pub fn load_pref(dir: &Path, input: usize) -> Result<(PrefEnsemble, Manifest), CheckpointError> {
    match load(dir, Some(input))? {
        (RewardModel::Preference(m), man) => Ok((m, man)),
        (RewardModel::Sparse(_), _) => Err(CheckpointError::Manifest {
            path: dir.join(MANIFEST_FILE),
            why: "holds a sparse-label classifier, not a preference ensemble".into(),
        }),
    }
}

/// Loads the sparse-label classifier in `dir` (DROS, ReQueST); refuses another input size and
/// a preference checkpoint.
pub fn load_sparse(
    dir: &Path,
    input: usize,
) -> Result<(SparseClassifier, Manifest), CheckpointError> {
    match load(dir, Some(input))? {
        (RewardModel::Sparse(m), man) => Ok((m, man)),
        (RewardModel::Preference(_), _) => Err(CheckpointError::Manifest {
            path: dir.join(MANIFEST_FILE),
            why: "holds a preference ensemble, not a sparse-label classifier".into(),
        }),
    }
}

/// Writes Adam's moments into `dir` under a name made from their hash and returns the
/// [`Progress`] that names them; call before [`save`] with the manifest carrying it, then
/// [`remove_stale_adam`] after.
pub fn save_adam(
    dir: &Path,
    adam: &dropj_kernels::adam::Adam,
    epochs_done: usize,
    steps: usize,
    epoch_loss: Vec<f64>,
) -> Result<Progress, CheckpointError> {
    save_adam_with(dir, adam, &[], epochs_done, steps, epoch_loss)
}

/// As [`save_adam`], with more named f32 vectors in the same file (a sparse run's `current`
/// weights), read back with [`load_progress_tensor`].
pub fn save_adam_with(
    dir: &Path,
    adam: &dropj_kernels::adam::Adam,
    extra: &[(&str, &[f32])],
    epochs_done: usize,
    steps: usize,
    epoch_loss: Vec<f64>,
) -> Result<Progress, CheckpointError> {
    fs::create_dir_all(dir).map_err(io(dir))?;
    let tmp = dir.join("adam.safetensors.tmp");
    let bad = |e: safetensors::SafeTensorError| CheckpointError::Tensors {
        path: tmp.clone(),
        why: e.to_string(),
    };
    let m: Vec<u8> = adam.m.iter().flat_map(|v| v.to_le_bytes()).collect();
    let v: Vec<u8> = adam.v.iter().flat_map(|v| v.to_le_bytes()).collect();
    let n = adam.m.len();
    let extra_bytes: Vec<(String, Vec<u8>, usize)> = extra
        .iter()
        .map(|(name, v)| {
            (
                name.to_string(),
                v.iter().flat_map(|x| x.to_le_bytes()).collect(),
                v.len(),
            )
        })
        .collect();
    let mut views = vec![
        (
            "m".to_string(),
            TensorView::new(safetensors::Dtype::F32, vec![n], &m).map_err(bad)?,
        ),
        (
            "v".to_string(),
            TensorView::new(safetensors::Dtype::F32, vec![n], &v).map_err(bad)?,
        ),
    ];
    for (name, bytes, len) in &extra_bytes {
        views.push((
            name.clone(),
            TensorView::new(safetensors::Dtype::F32, vec![*len], bytes).map_err(bad)?,
        ));
    }
    let bytes = safetensors::serialize(views, None).map_err(bad)?;
    let hash = hex(&Sha256::digest(&bytes));
    fs::write(&tmp, &bytes).map_err(io(&tmp))?;
    let name = format!("adam-{}.safetensors", &hash[..16]);
    let path = dir.join(&name);
    fs::rename(&tmp, &path).map_err(io(&path))?;
    Ok(Progress {
        epochs_done,
        steps,
        epoch_loss,
        adam_file: name,
        adam_hash: hash,
        adam_t: adam.t,
        validation: Vec::new(),
        best: None,
    })
}

/// Removes the Adam files in `dir` other than the one `progress` names.
pub fn remove_stale_adam(dir: &Path, progress: &Progress) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if name.starts_with("adam-") && name.ends_with(".safetensors") && name != progress.adam_file
        {
            let _ = fs::remove_file(e.path());
        }
    }
}

/// Loads the Adam state a manifest's progress names, checking its hash and size.
pub fn load_adam(
    dir: &Path,
    progress: &Progress,
    params: usize,
) -> Result<dropj_kernels::adam::Adam, CheckpointError> {
    let path = dir.join(&progress.adam_file);
    let bytes = fs::read(&path).map_err(io(&path))?;
    let actual = hex(&Sha256::digest(&bytes));
    if actual != progress.adam_hash {
        return Err(CheckpointError::Hash {
            path,
            expected: progress.adam_hash.clone(),
            actual,
        });
    }
    let bad = |why: String| CheckpointError::Tensors {
        path: path.clone(),
        why,
    };
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let read = |name: &str| -> Result<Vec<f32>, CheckpointError> {
        let view = st
            .tensor(name)
            .map_err(|e| bad(format!("tensor {name}: {e}")))?;
        if view.dtype() != safetensors::Dtype::F32 || view.shape() != [params] {
            return Err(bad(format!(
                "tensor {name} is {:?} {:?}, expected F32 [{params}]",
                view.dtype(),
                view.shape()
            )));
        }
        Ok(view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    };
    let mut adam = crate::pref::pytorch_adam(params);
    adam.m = read("m")?;
    adam.v = read("v")?;
    adam.t = progress.adam_t;
    Ok(adam)
}

/// A named f32 vector of `len` values from the Adam file of `progress` (see
/// [`save_adam_with`]); the file's hash is checked.
pub fn load_progress_tensor(
    dir: &Path,
    progress: &Progress,
    name: &str,
    len: usize,
) -> Result<Vec<f32>, CheckpointError> {
    let path = dir.join(&progress.adam_file);
    let bytes = fs::read(&path).map_err(io(&path))?;
    let actual = hex(&Sha256::digest(&bytes));
    if actual != progress.adam_hash {
        return Err(CheckpointError::Hash {
            path,
            expected: progress.adam_hash.clone(),
            actual,
        });
    }
    let bad = |why: String| CheckpointError::Tensors {
        path: path.clone(),
        why,
    };
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let view = st
        .tensor(name)
        .map_err(|e| bad(format!("tensor {name}: {e}")))?;
    if view.dtype() != safetensors::Dtype::F32 || view.shape() != [len] {
        return Err(bad(format!(
            "tensor {name} is {:?} {:?}, expected F32 [{len}]",
            view.dtype(),
            view.shape()
        )));
    }
    let v: Vec<f32> = view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(bad(format!(
            "tensor {name} holds a non-finite value at index {i}"
        )));
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp() -> (tempfile::TempDir, PathBuf) {
        let t = tempfile::tempdir().expect("temporary directory");
        let d = t.path().join("ckpt");
        (t, d)
    }

    #[test]
    fn round_trip_keeps_weights_and_refuses_another_input_size_and_tampering() {
        let (_t, dir) = tmp();
        let model = RewardModel::Preference(PrefEnsemble::new(12, 1));
        let mut man = Manifest::new(&model, 7, serde_json::json!({"epochs": 1}));
        man.metrics.insert("heldout_argmax_accuracy".into(), 0.9);
        let hash = save(&dir, &model, &man).expect("save");
        assert_eq!(hash, file_hash(&dir.join(WEIGHTS_FILE)).expect("hash"));
        // the same weights always hash the same (the bytes hold nothing but the tensors)
        assert_eq!(
            weights_bytes(&model, &dir).expect("bytes"),
            weights_bytes(&model.clone(), &dir).expect("bytes")
        );
        let (back, m) = load(&dir, Some(12)).expect("load");
        assert_eq!(back, model);
        assert_eq!((m.label_count, m.content_hash.as_str()), (7, hash.as_str()));
        assert_eq!(m.metrics["heldout_argmax_accuracy"], 0.9);

        let e = load(&dir, Some(547)).expect_err("another input size");
        assert!(
            e.to_string()
                .ends_with("takes rows of 12 values, but this caller feeds rows of 547"),
            "{e}"
        );

        assert_eq!(
            load_pref(&dir, 12).expect("typed load").0,
            PrefEnsemble::new(12, 1)
        );
        let e = load_sparse(&dir, 12).expect_err("not a sparse model");
        assert!(
            e.to_string()
                .ends_with("holds a preference ensemble, not a sparse-label classifier"),
            "{e}"
        );
        let sparse = RewardModel::Sparse(SparseClassifier::new(5, 2));
        let (_t2, sdir) = tmp();
        save(
            &sdir,
            &sparse,
            &Manifest::new(&sparse, 3, serde_json::Value::Null),
        )
        .expect("save");
        assert_eq!(load(&sdir, None).expect("load").0, sparse);

        let w = dir.join(WEIGHTS_FILE);
        let mut bytes = fs::read(&w).expect("read");
        let last = bytes.len() - 1;
        bytes[last] ^= 0x55;
        fs::write(&w, bytes).expect("write");
        assert!(matches!(
            load(&dir, None),
            Err(CheckpointError::Hash { .. })
        ));
    }

    #[test]
    fn a_save_killed_between_its_renames_is_finished_by_the_next_load() {
        let (_t, dir) = tmp();
        let first = RewardModel::Preference(PrefEnsemble::new(4, 1));
        let man = Manifest::new(&first, 1, serde_json::Value::Null);
        save(&dir, &first, &man).expect("save");
        let second = RewardModel::Preference(PrefEnsemble::new(4, 2));
        let (wtmp, _, h2) = stage(&dir, &second, &man).expect("stage");
        fs::rename(&wtmp, dir.join(WEIGHTS_FILE)).expect("rename");
        let (m, manifest) = load(&dir, Some(4)).expect("recovered");
        assert_eq!((m, manifest.content_hash), (second.clone(), h2.clone()));
        // killed before any rename: the checkpoint in place stays
        let third = RewardModel::Preference(PrefEnsemble::new(4, 3));
        stage(&dir, &third, &man).expect("stage");
        assert_eq!(load(&dir, Some(4)).expect("intact").1.content_hash, h2);
    }

    #[test]
    fn non_finite_weights_are_refused_naming_the_tensor() {
        let (_t, dir) = tmp();
        let good = PrefEnsemble::new(3, 1);
        let mut p = good.params().to_vec();
        p[5] = f32::NAN;
        let bad = RewardModel::Preference(PrefEnsemble::from_params(3, 3, p).expect("params"));
        save(&dir, &bad, &Manifest::new(&bad, 1, serde_json::Value::Null)).expect("save");
        let e = load(&dir, None).expect_err("NaN");
        assert!(
            e.to_string()
                .contains("tensor members.0.0.weight holds a non-finite value (NaN at index 5)"),
            "{e}"
        );
    }
}
