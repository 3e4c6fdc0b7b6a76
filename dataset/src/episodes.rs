//! Episodes of a set of recordings: [`Dataset::open`] indexes every episode of every file
//! (reading only episode events, telemetry and image headers, one chunk at a time — frames are
//! never held), [`Dataset::split`] shuffles and splits by episode, [`Dataset::load`] reads one
//! episode's frames, actions, rewards and off-road flags.
//!
//! An episode is the span between an episode-start and an episode-end event of one environment
//! instance (`base_topic` + `env_index`). Within it, telemetry steps must run 0, 1, …, n without
//! a gap and every step needs its frame; episodes that do not (a recording that dropped
//! messages, started late or stopped early) are listed in [`Dataset::skipped`] with the reason,
//! never silently patched. An episode must lie in one file (the recorder's size/duration splits
//! cut the episode that straddles them; `dropj collect` writes one file per run).
//!
//! Pairing frames with telemetry: both carry the same `header.stamp`. At an episode boundary
//! the last step of one episode and the reset of the next share a stamp (a reset takes no
//! simulated time), so for a stamp seen k times the k-th frame pairs with the k-th telemetry,
//! in file order (both come from one publisher each, in step order).

use crate::DatasetError;
use crate::reader::{BagReader, ReadFilter, RecordedMessage};
use dropj_protocol::Message;
use dropj_protocol::msg::{CarAction, CarTelemetry, EpisodeEvent, EpisodeEventKind, Image};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// One indexed episode: where it is and what it is, without its frames.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRef {
    /// The recording holding it.
    pub file: PathBuf,
    /// Topic prefix of the simulator instance, e.g. `/dropj/demo/simulator/sim0`.
    pub base_topic: String,
    /// Environment index within that simulator.
    pub env_index: u32,
    /// Environment id with version, e.g. `CarRacing-dropj-v1`.
    pub env_id: String,
    /// Seed of the reset.
    pub seed: u64,
    /// Steps (actions); the episode has `n_steps + 1` frames.
    pub n_steps: u32,
    /// Why it ended (`lap_complete`, `time_limit`, ...).
    pub end_reason: String,
    /// Sum of rewards, from the end event.
    pub episode_return: f32,
    /// Simulated time of the reset frame, ns.
    pub start_stamp_ns: u64,
    /// Simulated time of the last frame, ns.
    pub end_stamp_ns: u64,
    /// Log times spanning its frames and telemetry, ns (inclusive).
    pub log_range_ns: (u64, u64),
}

/// An episode that was found but cannot be used, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct SkippedEpisode {
    /// The recording.
    pub file: PathBuf,
    /// Simulator topic prefix.
    pub base_topic: String,
    /// Environment index.
    pub env_index: u32,
    /// Seed from the start event (0 when there is none).
    pub seed: u64,
    /// Why it is unusable.
    pub reason: String,
}

/// One episode in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Environment id with version.
    pub env_id: String,
    /// Seed of the reset.
    pub seed: u64,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// `rgb8` frames, row-major, `frames[k]` = observation after step k (k = 0: reset).
    pub frames: Vec<Vec<u8>>,
    /// `len = frames.len() - 1`; `actions[k]` takes `frames[k]` to `frames[k + 1]`.
    pub actions: Vec<CarAction>,
    /// `rewards[k]` earned by `actions[k]`.
    pub rewards: Vec<f32>,
    /// Off-road after `actions[k]`.
    pub off_road: Vec<bool>,
}

/// A set of recordings read as episodes.
#[derive(Debug, Clone, Default)]
pub struct Dataset {
    episodes: Vec<EpisodeRef>,
    skipped: Vec<SkippedEpisode>,
}

/// The topics of one simulator instance in one file.
#[derive(Debug, Clone)]
struct SimTopics {
    base: String,
    obs: Option<String>,
    telemetry: Option<String>,
    episode: String,
}

#[derive(Debug, Clone, Copy)]
struct TelemRec {
    pos: u64,
    stamp_ns: u64,
    step: u32,
    rank: u32,
    log_ns: u64,
}

#[derive(Debug, Default)]
struct EnvTrack {
    events: Vec<(u64, EpisodeEvent)>,
    telem: Vec<TelemRec>,
    telem_rank: HashMap<u64, u32>,
    /// (stamp, rank) → log time of the frame.
    obs: HashMap<(u64, u32), u64>,
    obs_rank: HashMap<u64, u32>,
}

/// Stamp (ns) and `frame_id` of an encoded `sensor_msgs/Image`, read from the CDR prefix
/// without copying the pixels.
pub(crate) fn image_stamp_and_frame(bytes: &[u8]) -> Option<(u64, &str)> {
    let u32_at = |o: usize| -> Option<u32> {
        Some(u32::from_le_bytes(bytes.get(o..o + 4)?.try_into().ok()?))
    };
    let sec = u32_at(4)? as i32;
    let nanosec = u32_at(8)?;
    let len = u32_at(12)? as usize;
    let raw = bytes.get(16..16 + len)?;
    let s = std::str::from_utf8(raw.strip_suffix(&[0]).unwrap_or(raw)).ok()?;
    let t = dropj_protocol::msg::Time { sec, nanosec };
    Some((t.as_nanos(), s))
}

/// `env<i>` → `i`.
fn env_of_frame(frame_id: &str) -> Option<u32> {
    frame_id.strip_prefix("env")?.parse().ok()
}

fn decode_as<M: Message>(path: &Path, m: &RecordedMessage) -> Result<M, DatasetError> {
    dropj_protocol::decode::<M>(&m.data).map_err(|e| DatasetError::Decode {
        path: path.to_path_buf(),
        topic: m.channel.topic.clone(),
        log_time_ns: m.log_time_ns,
        reason: e.to_string(),
    })
}

fn sim_topics(bag: &BagReader) -> Vec<SimTopics> {
    let chans = bag.channels();
    let find = |topic: &str, ty: &str| {
        chans
            .iter()
            .find(|c| c.topic == topic && c.type_name == ty)
            .map(|c| c.topic.clone())
    };
    chans
        .iter()
        .filter(|c| c.type_name == EpisodeEvent::TYPE_NAME)
        .filter_map(|c| {
            let base = c.topic.rsplit_once('/')?.0.to_string();
            Some(SimTopics {
                obs: find(&format!("{base}/obs"), Image::TYPE_NAME),
                telemetry: find(&format!("{base}/telemetry"), CarTelemetry::TYPE_NAME),
                episode: c.topic.clone(),
                base,
            })
        })
        .collect()
}

/// `*.mcap` files of `paths` (directories are searched one level deep), sorted.
fn expand(paths: &[PathBuf]) -> Result<Vec<PathBuf>, DatasetError> {
    let mut files = Vec::new();
    for p in paths {
        if p.is_dir() {
            let rd = std::fs::read_dir(p).map_err(|e| DatasetError::io(p, e))?;
            let mut found: Vec<PathBuf> = rd
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "mcap"))
                .collect();
            found.sort();
            files.extend(found);
        } else {
            files.push(p.clone());
        }
    }
    Ok(files)
}

impl Dataset {
    /// Indexes every episode of `paths` (MCAP files, or directories of `*.mcap`).
    pub fn open(paths: &[PathBuf]) -> Result<Dataset, DatasetError> {
        let mut ds = Dataset::default();
        for file in expand(paths)? {
            ds.index_file(&file)?;
        }
        Ok(ds)
    }

    /// Every usable episode, in file order.
    pub fn episodes(&self) -> &[EpisodeRef] {
        &self.episodes
    }

    /// Episodes found but unusable, with the reason.
    pub fn skipped(&self) -> &[SkippedEpisode] {
        &self.skipped
    }

    /// Total steps over all usable episodes.
    pub fn total_steps(&self) -> u64 {
        self.episodes.iter().map(|e| u64::from(e.n_steps)).sum()
    }

    /// Shuffles the episodes with `seed` and splits them into (train, validation); validation
    /// gets `round(val_fraction × n)` episodes (at least one when `val_fraction > 0` and there
    /// are two or more episodes). Deterministic for a given seed and dataset.
    pub fn split(&self, val_fraction: f64, seed: u64) -> (Vec<EpisodeRef>, Vec<EpisodeRef>) {
        let mut eps = self.episodes.clone();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        eps.shuffle(&mut rng);
        let n = eps.len();
        let frac = if val_fraction.is_finite() {
            val_fraction.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let mut n_val = (n as f64 * frac).round() as usize;
        if frac > 0.0 && n >= 2 {
            n_val = n_val.clamp(1, n - 1);
        }
        let val = eps.split_off(n - n_val.min(n));
        (eps, val)
    }

    fn index_file(&mut self, file: &Path) -> Result<(), DatasetError> {
        let mut bag = BagReader::open(file)?;
        let sims = sim_topics(&bag);
        if sims.is_empty() {
            return Ok(());
        }
        let mut topics = Vec::new();
        for s in &sims {
            topics.push(s.episode.clone());
            topics.extend(s.obs.iter().cloned());
            topics.extend(s.telemetry.iter().cloned());
        }
        // role of each topic: (sim index, 0 = episode, 1 = obs, 2 = telemetry)
        let mut role: HashMap<String, (usize, u8)> = HashMap::new();
        for (i, s) in sims.iter().enumerate() {
            role.insert(s.episode.clone(), (i, 0));
            if let Some(t) = &s.obs {
                role.insert(t.clone(), (i, 1));
            }
            if let Some(t) = &s.telemetry {
                role.insert(t.clone(), (i, 2));
            }
        }
        let mut tracks: BTreeMap<(usize, u32), EnvTrack> = BTreeMap::new();
        let filter = ReadFilter {
            topics: Some(topics),
            file_order: true,
            ..ReadFilter::default()
        };
        for (pos, m) in bag.messages(&filter)?.enumerate() {
            let m = m?;
            let pos = pos as u64;
            let Some(&(sim, r)) = role.get(&m.channel.topic) else {
                continue;
            };
            match r {
                0 => {
                    let ev: EpisodeEvent = decode_as(file, &m)?;
                    tracks
                        .entry((sim, ev.env_index))
                        .or_default()
                        .events
                        .push((pos, ev));
                }
                1 => {
                    let Some((stamp, frame)) = image_stamp_and_frame(&m.data) else {
                        return Err(DatasetError::Decode {
                            path: file.to_path_buf(),
                            topic: m.channel.topic.clone(),
                            log_time_ns: m.log_time_ns,
                            reason: "image header does not decode".into(),
                        });
                    };
                    let Some(env) = env_of_frame(frame) else {
                        continue;
                    };
                    let t = tracks.entry((sim, env)).or_default();
                    let rank = t.obs_rank.entry(stamp).or_insert(0);
                    t.obs.insert((stamp, *rank), m.log_time_ns);
                    *rank += 1;
                }
                _ => {
                    let tm: CarTelemetry = decode_as(file, &m)?;
                    let stamp = tm.header.stamp.as_nanos();
                    let t = tracks.entry((sim, tm.env_index)).or_default();
                    let rank = t.telem_rank.entry(stamp).or_insert(0);
                    t.telem.push(TelemRec {
                        pos,
                        stamp_ns: stamp,
                        step: tm.step,
                        rank: *rank,
                        log_ns: m.log_time_ns,
                    });
                    *rank += 1;
                }
            }
        }
        for ((sim, env), track) in tracks {
            self.build_episodes(file, &sims[sim], env, &track);
        }
        Ok(())
    }

    fn build_episodes(&mut self, file: &Path, sim: &SimTopics, env: u32, t: &EnvTrack) {
        let skip = |seed: u64, reason: String| SkippedEpisode {
            file: file.to_path_buf(),
            base_topic: sim.base.clone(),
            env_index: env,
            seed,
            reason,
        };
        // Telemetry runs: maximal sequences starting at step 0.
        let mut runs: Vec<&[TelemRec]> = Vec::new();
        let mut start: Option<usize> = None;
        for (i, r) in t.telem.iter().enumerate() {
            if r.step == 0 {
                if let Some(s) = start {
                    runs.push(&t.telem[s..i]);
                }
                start = Some(i);
            }
        }
        if let Some(s) = start {
            runs.push(&t.telem[s..]);
        }
        let mut used = vec![false; runs.len()];
        let mut open: Option<&(u64, EpisodeEvent)> = None;
        for item in &t.events {
            let (_, ev) = item;
            match ev.event_kind() {
                Some(EpisodeEventKind::Start) => {
                    if let Some((_, prev)) = open {
                        self.skipped
                            .push(skip(prev.seed, "start event without an end event".into()));
                    }
                    open = Some(item);
                }
                Some(EpisodeEventKind::End) => {
                    let Some((start_pos, s)) = open.take() else {
                        self.skipped.push(skip(
                            ev.seed,
                            "end event without a start event (recording started mid-episode)"
                                .into(),
                        ));
                        continue;
                    };
                    if ev.steps == 0 {
                        self.skipped.push(skip(s.seed, "episode of 0 steps".into()));
                        continue;
                    }
                    // The run of this episode: same reset stamp if the events carry simulated
                    // time, else the first unused run after the start event.
                    let s_stamp = s.header.stamp.as_nanos();
                    let found = runs
                        .iter()
                        .enumerate()
                        .find(|(i, r)| !used[*i] && r[0].stamp_ns == s_stamp)
                        .or_else(|| {
                            runs.iter()
                                .enumerate()
                                .find(|(i, r)| !used[*i] && r[0].pos > *start_pos)
                        })
                        .map(|(i, _)| i);
                    let Some(ri) = found else {
                        self.skipped.push(skip(
                            s.seed,
                            "no telemetry at step 0 for this episode".into(),
                        ));
                        continue;
                    };
                    used[ri] = true;
                    let run = runs[ri];
                    let n = ev.steps as usize;
                    let consecutive = run
                        .iter()
                        .enumerate()
                        .take(n + 1)
                        .all(|(k, r)| r.step as usize == k);
                    if run.len() < n + 1 || !consecutive {
                        let have = run.iter().take_while(|r| (r.step as usize) <= n).count();
                        self.skipped.push(skip(
                            s.seed,
                            format!("telemetry incomplete: {} of {} steps present in order (messages were lost)", have, n + 1),
                        ));
                        continue;
                    }
                    let run = &run[..=n];
                    let mut lo = u64::MAX;
                    let mut hi = 0u64;
                    let mut missing = 0usize;
                    for r in run {
                        lo = lo.min(r.log_ns);
                        hi = hi.max(r.log_ns);
                        match t.obs.get(&(r.stamp_ns, r.rank)) {
                            Some(&l) => {
                                lo = lo.min(l);
                                hi = hi.max(l);
                            }
                            None => missing += 1,
                        }
                    }
                    if missing > 0 {
                        self.skipped.push(skip(
                            s.seed,
                            format!("{missing} of {} frames missing", n + 1),
                        ));
                        continue;
                    }
                    self.episodes.push(EpisodeRef {
                        file: file.to_path_buf(),
                        base_topic: sim.base.clone(),
                        env_index: env,
                        env_id: s.env_id.clone(),
                        seed: s.seed,
                        n_steps: ev.steps,
                        end_reason: ev.end_reason.clone(),
                        episode_return: ev.episode_return,
                        start_stamp_ns: run[0].stamp_ns,
                        end_stamp_ns: run[n].stamp_ns,
                        log_range_ns: (lo, hi),
                    });
                }
                None => {}
            }
        }
        if let Some((_, s)) = open {
            self.skipped.push(skip(
                s.seed,
                "start event without an end event (recording stopped mid-episode)".into(),
            ));
        }
    }

    /// Reads one episode: its frames, actions, rewards and off-road flags.
    pub fn load(&self, ep: &EpisodeRef) -> Result<Episode, DatasetError> {
        let file = ep.file.as_path();
        let invalid = |reason: String| DatasetError::Invalid {
            path: file.to_path_buf(),
            reason,
        };
        let mut bag = BagReader::open(file)?;
        let obs_topic = format!("{}/obs", ep.base_topic);
        let tel_topic = format!("{}/telemetry", ep.base_topic);
        let filter = ReadFilter {
            topics: Some(vec![obs_topic.clone(), tel_topic.clone()]),
            start_ns: Some(ep.log_range_ns.0),
            end_ns: Some(ep.log_range_ns.1.saturating_add(1)),
            file_order: true,
        };
        let n = ep.n_steps as usize;
        let (t0, tn) = (ep.start_stamp_ns, ep.end_stamp_ns);
        let mut telem: Vec<Option<CarTelemetry>> = vec![None; n + 1];
        // Frames by stamp, in file order.
        let mut frames: BTreeMap<u64, Vec<Image>> = BTreeMap::new();
        for m in bag.messages(&filter)? {
            let m = m?;
            if m.channel.topic == tel_topic {
                let tm: CarTelemetry = decode_as(file, &m)?;
                let stamp = tm.header.stamp.as_nanos();
                if tm.env_index != ep.env_index || stamp < t0 || stamp > tn {
                    continue;
                }
                let k = tm.step as usize;
                let mine = (stamp != t0 || k == 0) && (stamp != tn || k == n) && k <= n;
                if mine {
                    telem[k] = Some(tm);
                }
            } else {
                let Some((stamp, frame)) = image_stamp_and_frame(&m.data) else {
                    continue;
                };
                if env_of_frame(frame) != Some(ep.env_index) || stamp < t0 || stamp > tn {
                    continue;
                }
                let img: Image = decode_as(file, &m)?;
                frames.entry(stamp).or_default().push(img);
            }
        }
        let telem: Vec<CarTelemetry> = telem
            .into_iter()
            .enumerate()
            .map(|(k, t)| {
                t.ok_or_else(|| {
                    invalid(format!(
                        "episode seed {}: telemetry of step {k} not found",
                        ep.seed
                    ))
                })
            })
            .collect::<Result<_, _>>()?;
        let mut out = Episode {
            env_id: ep.env_id.clone(),
            seed: ep.seed,
            width: 0,
            height: 0,
            frames: Vec::with_capacity(n + 1),
            actions: Vec::with_capacity(n),
            rewards: Vec::with_capacity(n),
            off_road: Vec::with_capacity(n),
        };
        for (k, tm) in telem.iter().enumerate() {
            let stamp = tm.header.stamp.as_nanos();
            let cands = frames
                .get_mut(&stamp)
                .filter(|c| !c.is_empty())
                .ok_or_else(|| {
                    invalid(format!(
                        "episode seed {}: frame of step {k} not found",
                        ep.seed
                    ))
                })?;
            // At the reset stamp the previous episode's last frame comes first: take the last;
            // at the final stamp the next episode's reset comes after: take the first.
            let img = if k == 0 && cands.len() > 1 {
                cands.pop()
            } else {
                Some(cands.remove(0))
            };
            let img = img.ok_or_else(|| invalid(format!("frame of step {k} not found")))?;
            if img.encoding != "rgb8"
                || img.data.len() != img.width as usize * img.height as usize * 3
            {
                return Err(invalid(format!(
                    "frame of step {k} is {} {}×{} with {} bytes, expected rgb8",
                    img.encoding,
                    img.width,
                    img.height,
                    img.data.len()
                )));
            }
            if k == 0 {
                out.width = img.width;
                out.height = img.height;
            } else if (img.width, img.height) != (out.width, out.height) {
                return Err(invalid(format!(
                    "frame of step {k} changes size to {}×{}",
                    img.width, img.height
                )));
            }
            out.frames.push(img.data);
            if k > 0 {
                out.actions.push(tm.action);
                out.rewards.push(tm.reward);
                out.off_road.push(tm.off_road);
            }
        }
        Ok(out)
    }
}
