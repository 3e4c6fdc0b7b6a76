//! Reading dataset D and decoding its clips.
//!
//! D is what dream play writes: one ROS 2 MCAP file per episode, `dream-<n>.mcap`, with
//! `…/state` (`WmDreamState` [z, c, h] of steps 0 … L), `…/telemetry` (`CarTelemetry`, the raw
//! action that led to step k) and `…/action_scaled` (the same action scaled to [−1, 1], steps
//! 1 … L), read here with `dropj-dataset`'s `BagReader`. [`index`] lists D's episodes with their
//! lengths (a file that does not open, such as a killed one not yet repaired, is reported and
//! left out); [`load_episode`] reads one episode's states and actions; [`EpisodeCache`] keeps a
//! few of them. A D file that disappears after indexing is [`DreamError::Missing`], which the
//! server turns into a clear 410 and counts.
//!
//! [`ClipModel`] embeds the world model (a checkpoint through `dropj-world-model`) to decode
//! the z of a clip's states into rgb8 frames, batched.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use burn::prelude::*;
use dropj_dataset::{BagReader, METADATA_NAME, ReadFilter};
use dropj_model_wm::frames::tensor_to_frames;
use dropj_model_wm::{WorldModel, checkpoint};
use dropj_protocol::msg::{CarAction, CarTelemetry, WmDreamState};

use crate::BrokerError;
use crate::queries::{EpisodeInfo, Segment};

/// Why an episode of D could not be read.
#[derive(Debug, Clone, thiserror::Error)]
pub enum DreamError {
    /// The file is gone (deleted or moved after the queries were made).
    #[error("D file {0} has disappeared (was it moved or deleted?)")]
    Missing(String),
    /// The file is there but unreadable or not laid out as D.
    #[error("D file {file}: {why}")]
    Bad {
        /// The file.
        file: String,
        /// What is wrong.
        why: String,
    },
    /// A segment outside its episode.
    #[error("segment {seg:?} does not fit episode of {steps} steps")]
    Range {
        /// The segment.
        seg: Segment,
        /// The episode's steps.
        steps: usize,
    },
}

/// D's episodes.
#[derive(Debug, Clone)]
pub struct DreamIndex {
    /// The D directory.
    pub dir: PathBuf,
    /// Episodes that open, by file name.
    pub episodes: Vec<EpisodeInfo>,
    /// `file: why` of the files left out.
    pub skipped: Vec<String>,
    /// The world model hash written in D's metadata (the first file's).
    pub model_hash: Option<String>,
    /// The env of the start states (`cr` / `ocr`) from D's metadata.
    pub env: Option<String>,
}

fn topic_ending(r: &BagReader, suffix: &str) -> Option<String> {
    r.channels()
        .into_iter()
        .find(|c| c.topic.ends_with(suffix))
        .map(|c| c.topic.clone())
}

/// Lists the `dream-*.mcap` files of `dir` in name order.
pub fn index(dir: &Path) -> Result<DreamIndex, BrokerError> {
    let rd = std::fs::read_dir(dir)
        .map_err(|e| BrokerError::Dream(format!("{}: {e}", dir.display())))?;
    let mut files: Vec<String> = rd
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.starts_with("dream-") && n.ends_with(".mcap"))
        .collect();
    files.sort();
    let mut out = DreamIndex {
        dir: dir.to_path_buf(),
        episodes: Vec::new(),
        skipped: Vec::new(),
        model_hash: None,
        env: None,
    };
    for name in files {
        let path = dir.join(&name);
        let mut r = match BagReader::open(&path) {
            Ok(r) => r,
            Err(e) => {
                out.skipped.push(format!(
                    "{name}: {e} (a killed dream-play session: `dropj dream repair {name}`)"
                ));
                continue;
            }
        };
        let (Some(state), Some(tm)) = (topic_ending(&r, "/state"), topic_ending(&r, "/telemetry"))
        else {
            out.skipped
                .push(format!("{name}: no state or telemetry topic: not a D file"));
            continue;
        };
        let n_states = r.count(&state) as usize;
        let n_tm = r.count(&tm) as usize;
        if n_states == 0 || n_states != n_tm {
            out.skipped.push(format!(
                "{name}: {n_states} states and {n_tm} telemetry messages (they must match)"
            ));
            continue;
        }
        let md = r
            .metadata()
            .ok()
            .and_then(|mut m| m.remove(METADATA_NAME))
            .unwrap_or_default();
        let episode = md
            .get("episode")
            .and_then(|e| e.parse().ok())
            .or_else(|| {
                name.trim_start_matches("dream-")
                    .trim_end_matches(".mcap")
                    .parse()
                    .ok()
            })
            .unwrap_or(out.episodes.len() as u64);
        if out.model_hash.is_none() {
            out.model_hash = md.get("model_hash").cloned();
            out.env = md.get("env").cloned();
        }
        out.episodes.push(EpisodeInfo {
            file: name,
            episode,
            steps: n_states - 1,
        });
    }
    Ok(out)
}

/// One episode of D in memory.
#[derive(Debug, Clone)]
pub struct DreamEpisode {
    /// z of each state s_0 … s_L.
    pub z: Vec<Vec<f32>>,
    /// `[z | c | h]` of each state s_0 … s_L.
    pub states: Vec<Vec<f32>>,
    /// a_t raw (steer, gas, brake), the action taken in s_t, t = 0 … L − 1.
    pub actions_raw: Vec<[f32; 3]>,
    /// a_t scaled to [−1, 1].
    pub actions_scaled: Vec<[f32; 3]>,
}

fn arr(a: &CarAction) -> [f32; 3] {
    [a.steer, a.gas, a.brake]
}

/// The scaling of §4: 2(a − low)/(high − low) − 1 with low = (−1, 0, 0), high = (1, 1, 1).
pub fn scale(a: [f32; 3]) -> [f32; 3] {
    [a[0], 2.0 * a[1] - 1.0, 2.0 * a[2] - 1.0]
}

/// Reads episode file `file` of `dir`.
pub fn load_episode(dir: &Path, file: &str) -> Result<DreamEpisode, DreamError> {
    let path = dir.join(file);
    let bad = |why: String| DreamError::Bad {
        file: file.to_string(),
        why,
    };
    if !path.exists() {
        return Err(DreamError::Missing(file.to_string()));
    }
    let mut r = BagReader::open(&path).map_err(|e| match std::fs::metadata(&path) {
        Err(_) => DreamError::Missing(file.to_string()),
        Ok(_) => bad(e.to_string()),
    })?;
    let state = topic_ending(&r, "/state").ok_or_else(|| bad("no state topic".into()))?;
    let tm = topic_ending(&r, "/telemetry").ok_or_else(|| bad("no telemetry topic".into()))?;
    let scaled_topic = topic_ending(&r, "/action_scaled");
    let mut topics = vec![state.clone(), tm.clone()];
    topics.extend(scaled_topic.clone());
    let filter = ReadFilter {
        topics: Some(topics),
        file_order: true,
        ..ReadFilter::default()
    };
    let mut states: Vec<Option<WmDreamState>> = Vec::new();
    let mut raw: Vec<Option<[f32; 3]>> = Vec::new();
    let mut scaled: Vec<[f32; 3]> = Vec::new();
    for m in r.messages(&filter).map_err(|e| bad(e.to_string()))? {
        let m = m.map_err(|e| bad(e.to_string()))?;
        if m.channel.topic == state {
            let s: WmDreamState =
                dropj_protocol::decode(&m.data).map_err(|e| bad(format!("state: {e}")))?;
            let k = s.step as usize;
            if states.len() <= k {
                states.resize(k + 1, None);
            }
            states[k] = Some(s);
        } else if m.channel.topic == tm {
            let t: CarTelemetry =
                dropj_protocol::decode(&m.data).map_err(|e| bad(format!("telemetry: {e}")))?;
            let k = t.step as usize;
            if k >= 1 {
                if raw.len() < k {
                    raw.resize(k, None);
                }
                raw[k - 1] = Some(arr(&t.action));
            }
        } else {
            let a: CarAction =
                dropj_protocol::decode(&m.data).map_err(|e| bad(format!("action_scaled: {e}")))?;
            scaled.push(arr(&a));
        }
    }
    let states: Vec<WmDreamState> = states
        .into_iter()
        .enumerate()
        .map(|(k, s)| s.ok_or_else(|| bad(format!("state of step {k} is missing"))))
        .collect::<Result<_, _>>()?;
    let raw: Vec<[f32; 3]> = raw
        .into_iter()
        .enumerate()
        .map(|(k, a)| a.ok_or_else(|| bad(format!("telemetry of step {} is missing", k + 1))))
        .collect::<Result<_, _>>()?;
    if raw.len() + 1 != states.len() {
        return Err(bad(format!(
            "{} states but {} actions",
            states.len(),
            raw.len()
        )));
    }
    // D written by dream play holds the scaled actions; compute them when it does not.
    if scaled.len() != raw.len() {
        scaled = raw.iter().map(|a| scale(*a)).collect();
    }
    Ok(DreamEpisode {
        z: states.iter().map(|s| s.z.clone()).collect(),
        states: states
            .iter()
            .map(|s| [s.z.as_slice(), &s.c, &s.h].concat())
            .collect(),
        actions_raw: raw,
        actions_scaled: scaled,
    })
}

impl DreamEpisode {
    /// Steps L.
    pub fn steps(&self) -> usize {
        self.actions_raw.len()
    }

    fn check(&self, seg: &Segment, states_needed: usize) -> Result<(), DreamError> {
        if seg.start + states_needed > self.steps() + 1 {
            return Err(DreamError::Range {
                seg: seg.clone(),
                steps: self.steps(),
            });
        }
        Ok(())
    }

    /// The preference model's rows of a segment: `[z | c | h | a_scaled]` of s_t, a_t for
    /// t = start … start + len − 1.
    pub fn pref_rows(&self, seg: &Segment) -> Result<Vec<Vec<f32>>, DreamError> {
        self.check(seg, seg.len + 1)?;
        Ok((seg.start..seg.start + seg.len)
            .map(|t| [self.states[t].as_slice(), &self.actions_scaled[t]].concat())
            .collect())
    }

    /// The sparse model's row of transition `t` of a segment: `[z | c | h | a_raw]` of
    /// s_{t−1}, a_{t−1}.
    pub fn sparse_row(&self, seg: &Segment, t: usize) -> Result<Vec<f32>, DreamError> {
        if t == 0 || t >= seg.len {
            return Err(DreamError::Range {
                seg: seg.clone(),
                steps: self.steps(),
            });
        }
        self.check(seg, seg.len)?;
        let i = seg.start + t - 1;
        Ok([self.states[i].as_slice(), &self.actions_raw[i]].concat())
    }
}

/// The last few episodes read, shared (an episode of 1000 CR steps is about 2 MiB).
pub struct EpisodeCache {
    dir: PathBuf,
    cap: usize,
    held: Mutex<VecDeque<(String, Arc<DreamEpisode>)>>,
}

impl EpisodeCache {
    /// A cache of `cap` episodes of the D directory `dir`.
    pub fn new(dir: &Path, cap: usize) -> EpisodeCache {
        EpisodeCache {
            dir: dir.to_path_buf(),
            cap: cap.max(1),
            held: Mutex::new(VecDeque::new()),
        }
    }

    /// The D directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Episode `file`, read on first use. A file that has disappeared is reported even when
    /// a copy is cached, so a moved D is noticed.
    pub fn get(&self, file: &str) -> Result<Arc<DreamEpisode>, DreamError> {
        if !self.dir.join(file).exists() {
            return Err(DreamError::Missing(file.to_string()));
        }
        {
            let held = self.held.lock().unwrap_or_else(|e| e.into_inner());
            if let Some((_, e)) = held.iter().find(|(f, _)| f == file) {
                return Ok(e.clone());
            }
        }
        let ep = Arc::new(load_episode(&self.dir, file)?);
        let mut held = self.held.lock().unwrap_or_else(|e| e.into_inner());
        held.push_front((file.to_string(), ep.clone()));
        held.truncate(self.cap);
        Ok(ep)
    }
}

/// The world model's decoder, embedded.
pub struct ClipModel {
    model: WorldModel,
    device: Device,
    hash: String,
}

impl ClipModel {
    /// Loads the checkpoint directory `dir` on the CPU (checked: format, hash, finite weights).
    pub fn load(dir: &Path) -> Result<ClipModel, BrokerError> {
        let device = dropj_model_wm::device(false);
        let (model, manifest) = checkpoint::load(dir, None, &device)
            .map_err(|e| BrokerError::Model(format!("{}: {e}", dir.display())))?;
        Ok(ClipModel {
            model,
            device,
            hash: manifest.content_hash,
        })
    }

    /// SHA-256 of the weights.
    pub fn hash(&self) -> &str {
        &self.hash
    }

    /// Frame side in pixels.
    pub fn size_px(&self) -> usize {
        self.model.vae.size_px
    }

    /// Latent dimension d.
    pub fn z_dim(&self) -> usize {
        self.model.z_dim()
    }

    /// Decodes each z to an rgb8 frame of `size_px()²`, in one batch.
    pub fn decode(&self, zs: &[&[f32]]) -> Result<Vec<Vec<u8>>, BrokerError> {
        if zs.is_empty() {
            return Ok(Vec::new());
        }
        let d = self.z_dim();
        if let Some(z) = zs.iter().find(|z| z.len() != d) {
            return Err(BrokerError::Model(format!(
                "a state's z has {} values, the model's latent has {d} (D was made with another model?)",
                z.len()
            )));
        }
        let flat: Vec<f32> = zs.iter().flat_map(|z| z.iter().copied()).collect();
        let z = Tensor::from_data(TensorData::new(flat, [zs.len(), d]), &self.device);
        tensor_to_frames(self.model.decode(z)).map_err(|e| BrokerError::Model(e.to_string()))
    }
}

/// The actions a query shows: per clip, a_t of each frame (preference) or the one a_{t−1}
/// (sparse, transition `t`).
pub fn clip_actions(
    ep: &DreamEpisode,
    seg: &Segment,
    t: Option<usize>,
) -> Result<Vec<[f32; 3]>, DreamError> {
    match t {
        None => {
            ep.check(seg, seg.len + 1)?;
            Ok(ep.actions_raw[seg.start..seg.start + seg.len].to_vec())
        }
        Some(t) => {
            if t == 0 || t >= seg.len {
                return Err(DreamError::Range {
                    seg: seg.clone(),
                    steps: ep.steps(),
                });
            }
            ep.check(seg, seg.len)?;
            Ok(vec![ep.actions_raw[seg.start + t - 1]])
        }
    }
}

/// The z of the frames a clip shows: s_start … s_{start+len−1} (preference) or s_{start+t}
/// (sparse).
pub fn clip_latents<'e>(
    ep: &'e DreamEpisode,
    seg: &Segment,
    t: Option<usize>,
) -> Result<Vec<&'e [f32]>, DreamError> {
    let range = match t {
        None => seg.start..seg.start + seg.len,
        Some(t) => seg.start + t..seg.start + t + 1,
    };
    if range.end > ep.z.len() {
        return Err(DreamError::Range {
            seg: seg.clone(),
            steps: ep.steps(),
        });
    }
    Ok(ep.z[range].iter().map(Vec::as_slice).collect())
}
