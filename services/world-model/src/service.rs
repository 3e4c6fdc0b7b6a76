//! The world-model service's domain logic, without the bus: [`WorldModelService`] answers
//! encode, decode, dream-reset and (batched) dream-step requests of the `dropj_msgs` world-model
//! types, holds the dream sessions, and describes the weights it serves ([`WmModelVersion`]).
//!
//! Every request is checked before it touches the model (sizes, NaN / infinite values, action
//! ranges, unknown sessions, temperatures); a refused request returns a [`RequestError`], is
//! counted, and changes nothing. Dream steps that arrive together go through the LSTM and the
//! decoder as one batch ([`WorldModelService::step_batch`]). Wiring to Zenoh (queryables, the
//! model-version publisher, the worker thread that owns the model) lives in `main.rs`.

use std::collections::HashMap;

use burn::prelude::*;
use dropj_protocol::msg::{
    Header, Time, WmDecode, WmDecodeReply, WmDreamReset, WmDreamState, WmDreamStep, WmEncode,
    WmEncodeReply, WmModelVersion,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use dropj_model_wm::checkpoint::Manifest;
use dropj_model_wm::frames::{frames_to_tensor, tensor_to_frames};
use dropj_model_wm::mdn::{mixture_mean_host, sample_mixture};
use dropj_model_wm::model::{ModelError, WorldModel, WorldModelState, read_vec, read_vec_n};

/// Most frames or latents in one encode / decode request.
pub const MAX_BATCH: usize = 1024;
/// Longest session id.
pub const MAX_SESSION_ID: usize = 64;

/// Why a request was refused.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    /// Lengths or sizes do not fit the model.
    #[error("bad size: {0}")]
    Shape(String),
    /// A value is NaN or infinite, or out of its range.
    #[error("bad value: {0}")]
    Value(String),
    /// No session with that id (never reset, or evicted).
    #[error("unknown session {0:?} (reset it first)")]
    UnknownSession(String),
    /// The model failed (reading tensors back).
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// How a session makes its next latent.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Mean(f32),
    Sample(f32),
}

struct Session {
    state: WorldModelState,
    step: u32,
    mode: Mode,
    rng: ChaCha8Rng,
    last_used: u64,
}

/// The world model behind request/reply messages, with its dream sessions.
pub struct WorldModelService {
    model: WorldModel,
    device: Device,
    manifest: Manifest,
    checkpoint: String,
    sessions: HashMap<String, Session>,
    max_sessions: usize,
    clock: u64,
    answered: u64,
    refused: u64,
}

fn finite(what: &str, v: &[f32]) -> Result<(), RequestError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(RequestError::Value(format!(
            "{what}[{i}] = {} is not finite",
            v[i]
        ))),
        None => Ok(()),
    }
}

impl WorldModelService {
    /// A service over an inference model loaded from `checkpoint` (shown in model-version
    /// messages), keeping at most `max_sessions` dream sessions (the least recently used one is
    /// dropped to make room).
    pub fn new(
        model: WorldModel,
        manifest: Manifest,
        checkpoint: &str,
        device: Device,
        max_sessions: usize,
    ) -> WorldModelService {
        WorldModelService {
            model,
            device,
            manifest,
            checkpoint: checkpoint.to_string(),
            sessions: HashMap::new(),
            max_sessions: max_sessions.max(1),
            clock: 0,
            answered: 0,
            refused: 0,
        }
    }

    /// SHA-256 of the served weights.
    pub fn hash(&self) -> &str {
        &self.manifest.content_hash
    }

    /// Requests answered so far.
    pub fn answered(&self) -> u64 {
        self.answered
    }

    /// Requests refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Live dream sessions.
    pub fn sessions(&self) -> usize {
        self.sessions.len()
    }

    fn size(&self) -> usize {
        self.model.vae.size_px
    }

    fn tally<T>(&mut self, r: Result<T, RequestError>) -> Result<T, RequestError> {
        match &r {
            Ok(_) => self.answered += 1,
            Err(_) => self.refused += 1,
        }
        r
    }

    fn check_frames(&self, count: usize, size_px: u32, rgb: &[u8]) -> Result<(), RequestError> {
        let s = self.size();
        if size_px as usize != s {
            return Err(RequestError::Shape(format!(
                "frames are {size_px} px, the model takes {s} px"
            )));
        }
        if count == 0 || count > MAX_BATCH {
            return Err(RequestError::Shape(format!(
                "count {count} outside 1..={MAX_BATCH}"
            )));
        }
        if rgb.len() != count * s * s * 3 {
            return Err(RequestError::Shape(format!(
                "{} bytes for {count} frames of {s}×{s}×3 = {} bytes",
                rgb.len(),
                count * s * s * 3
            )));
        }
        Ok(())
    }

    fn decode_frames(&self, z: Vec<f32>, n: usize) -> Result<Vec<Vec<u8>>, RequestError> {
        let d = self.model.z_dim();
        let t = Tensor::<2>::from_data(TensorData::new(z, [n, d]), &self.device);
        Ok(tensor_to_frames(self.model.decode(t))?)
    }

    fn encode_frames(&self, rgb: &[u8], n: usize) -> Result<(Vec<f32>, Vec<f32>), RequestError> {
        let s = self.size();
        let refs: Vec<&[u8]> = rgb.chunks_exact(s * s * 3).take(n).collect();
        let (mu, lv) = self
            .model
            .vae
            .encode(frames_to_tensor(&refs, s, &self.device));
        Ok((read_vec(mu)?, read_vec(lv)?))
    }

    /// Frames → posterior means and log-variances.
    pub fn encode(&mut self, req: &WmEncode) -> Result<WmEncodeReply, RequestError> {
        let r = self.do_encode(req);
        self.tally(r)
    }

    fn do_encode(&self, req: &WmEncode) -> Result<WmEncodeReply, RequestError> {
        let n = req.count as usize;
        self.check_frames(n, req.size_px, &req.rgb)?;
        let (mu, log_var) = self.encode_frames(&req.rgb, n)?;
        Ok(WmEncodeReply {
            model_hash: self.hash().to_string(),
            count: req.count,
            z_dim: self.model.z_dim() as u32,
            mu,
            log_var,
        })
    }

    /// Latents → frames.
    pub fn decode(&mut self, req: &WmDecode) -> Result<WmDecodeReply, RequestError> {
        let r = self.do_decode(req);
        self.tally(r)
    }

    fn do_decode(&self, req: &WmDecode) -> Result<WmDecodeReply, RequestError> {
        let n = req.count as usize;
        let d = self.model.z_dim();
        if n == 0 || n > MAX_BATCH {
            return Err(RequestError::Shape(format!(
                "count {n} outside 1..={MAX_BATCH}"
            )));
        }
        if req.z.len() != n * d {
            return Err(RequestError::Shape(format!(
                "{} values for {n} latents of {d}",
                req.z.len()
            )));
        }
        finite("z", &req.z)?;
        let frames = self.decode_frames(req.z.clone(), n)?;
        Ok(WmDecodeReply {
            model_hash: self.hash().to_string(),
            count: req.count,
            size_px: self.size() as u32,
            rgb: frames.concat(),
        })
    }

    fn reply_state(&self, id: &str, s: &Session, frame: Vec<u8>) -> WmDreamState {
        WmDreamState {
            model_hash: self.hash().to_string(),
            session: id.to_string(),
            step: s.step,
            z: s.state.z.clone(),
            c: s.state.c.clone(),
            h: s.state.h.clone(),
            size_px: self.size() as u32,
            frame,
        }
    }

    /// Creates or replaces a dream session from a seed frame (encoded to μ) or a latent; the
    /// LSTM state starts at zero. The reply holds the decoded seed latent.
    pub fn reset(&mut self, req: &WmDreamReset) -> Result<WmDreamState, RequestError> {
        let r = self.do_reset(req);
        self.tally(r)
    }

    fn do_reset(&mut self, req: &WmDreamReset) -> Result<WmDreamState, RequestError> {
        let id = req.session.as_str();
        if id.is_empty() || id.len() > MAX_SESSION_ID {
            return Err(RequestError::Value(format!(
                "session id must have 1..={MAX_SESSION_ID} bytes, has {}",
                id.len()
            )));
        }
        let tau = req.temperature;
        if !tau.is_finite() || tau <= 0.0 || tau > 100.0 {
            return Err(RequestError::Value(format!(
                "temperature {tau} outside (0, 100]"
            )));
        }
        let mode = match req.mode {
            WmDreamReset::MODE_MEAN => Mode::Mean(tau),
            WmDreamReset::MODE_SAMPLE => Mode::Sample(tau),
            m => return Err(RequestError::Value(format!("mode {m} is not 0 or 1"))),
        };
        let d = self.model.z_dim();
        let z = if !req.frame.is_empty() {
            self.check_frames(1, req.size_px, &req.frame)?;
            self.encode_frames(&req.frame, 1)?.0
        } else {
            if req.z.len() != d {
                return Err(RequestError::Shape(format!(
                    "give a frame or a latent of {d} values (got {} values)",
                    req.z.len()
                )));
            }
            finite("z", &req.z)?;
            req.z.clone()
        };
        let frame = self.decode_frames(z.clone(), 1)?.pop().unwrap_or_default();
        self.clock += 1;
        let session = Session {
            state: self.model.initial_state(z),
            step: 0,
            mode,
            rng: ChaCha8Rng::seed_from_u64(req.seed),
            last_used: self.clock,
        };
        let reply = self.reply_state(id, &session, frame);
        if !self.sessions.contains_key(id) && self.sessions.len() >= self.max_sessions {
            let oldest = self
                .sessions
                .iter()
                .min_by_key(|(_, s)| s.last_used)
                .map(|(k, _)| k.clone());
            if let Some(k) = oldest {
                tracing::info!(session = %k, "dropping the least recently used dream session");
                self.sessions.remove(&k);
            }
        }
        self.sessions.insert(id.to_string(), session);
        Ok(reply)
    }

    /// Advances dream sessions, one reply per request in order. Valid requests go through the
    /// LSTM and the decoder together (one batch per round; a session named twice is stepped
    /// twice, in order, in successive rounds); refused ones get their error and change nothing.
    pub fn step_batch(&mut self, reqs: &[WmDreamStep]) -> Vec<Result<WmDreamState, RequestError>> {
        let mut out: Vec<Option<Result<WmDreamState, RequestError>>> =
            (0..reqs.len()).map(|_| None).collect();
        let mut pending: Vec<usize> = Vec::new();
        for (i, r) in reqs.iter().enumerate() {
            let check = dropj_env::validate_action(&r.action)
                .map_err(|e| RequestError::Value(e.to_string()))
                .and_then(|_| {
                    if self.sessions.contains_key(&r.session) {
                        Ok(())
                    } else {
                        Err(RequestError::UnknownSession(r.session.clone()))
                    }
                });
            match check {
                Ok(()) => pending.push(i),
                Err(e) => out[i] = Some(Err(e)),
            }
        }
        while !pending.is_empty() {
            // one round: the first pending request of every session
            let mut round = Vec::new();
            let mut later = Vec::new();
            for &i in &pending {
                if round
                    .iter()
                    .any(|&j: &usize| reqs[j].session == reqs[i].session)
                {
                    later.push(i);
                } else {
                    round.push(i);
                }
            }
            match self.step_round(reqs, &round) {
                Ok(replies) => {
                    for (i, rep) in round.iter().zip(replies) {
                        out[*i] = Some(Ok(rep));
                    }
                }
                Err(e) => {
                    let msg = e.to_string();
                    for &i in &round {
                        out[i] = Some(Err(RequestError::Value(format!("model step: {msg}"))));
                    }
                }
            }
            pending = later;
        }
        out.into_iter()
            .map(|r| {
                let r = r.unwrap_or_else(|| Err(RequestError::Value("not processed".into())));
                self.tally(r)
            })
            .collect()
    }

    fn step_round(
        &mut self,
        reqs: &[WmDreamStep],
        round: &[usize],
    ) -> Result<Vec<WmDreamState>, RequestError> {
        let states: Vec<WorldModelState> = round
            .iter()
            .filter_map(|&i| self.sessions.get(&reqs[i].session))
            .map(|s| s.state.clone())
            .collect();
        let b = states.len();
        let batch = self.model.batch_from_states(&states, &self.device)?;
        let acts: Vec<f32> = round
            .iter()
            .flat_map(|&i| {
                let a = reqs[i].action;
                [a.steer, a.gas, a.brake]
            })
            .collect();
        let at = Tensor::<2>::from_data(TensorData::new(acts, [b, 3]), &self.device);
        let (p, lstm) = self.model.mdn.step(batch.z, at, batch.lstm);
        let [_, d, k] = p.mean.dims();
        let lm = read_vec_n(p.logmix)?;
        let mu = read_vec_n(p.mean)?;
        let ls = read_vec_n(p.logstd)?;
        let c = read_vec(lstm.c)?;
        let h = read_vec(lstm.h)?;
        let m = self.model.hidden();
        let mut next_z = Vec::with_capacity(b * d);
        for (r, &i) in round.iter().enumerate() {
            let rows = r * d * k..(r + 1) * d * k;
            let Some(s) = self.sessions.get_mut(&reqs[i].session) else {
                return Err(RequestError::UnknownSession(reqs[i].session.clone()));
            };
            let z = match s.mode {
                Mode::Mean(t) => mixture_mean_host(&lm[rows.clone()], &mu[rows], k, t),
                Mode::Sample(t) => sample_mixture(
                    &lm[rows.clone()],
                    &mu[rows.clone()],
                    &ls[rows],
                    k,
                    t,
                    &mut s.rng,
                ),
            };
            next_z.extend_from_slice(&z);
        }
        let frames = self.decode_frames(next_z.clone(), b)?;
        self.clock += 1;
        let mut replies = Vec::with_capacity(b);
        for ((r, &i), frame) in round.iter().enumerate().zip(frames) {
            let id = reqs[i].session.as_str();
            let clock = self.clock;
            let Some(s) = self.sessions.get_mut(id) else {
                return Err(RequestError::UnknownSession(id.to_string()));
            };
            s.state = WorldModelState {
                z: next_z[r * d..(r + 1) * d].to_vec(),
                c: c[r * m..(r + 1) * m].to_vec(),
                h: h[r * m..(r + 1) * m].to_vec(),
            };
            s.step += 1;
            s.last_used = clock;
            let s = &self.sessions[id];
            replies.push(self.reply_state(id, s, frame));
        }
        Ok(replies)
    }

    /// The model-version announcement (hash, checkpoint, architecture, training config,
    /// metrics, counters).
    pub fn version(&self) -> WmModelVersion {
        let json =
            |v: serde_json::Result<String>| v.unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"));
        WmModelVersion {
            header: Header {
                stamp: Time::now(),
                frame_id: String::new(),
            },
            content_hash: self.hash().to_string(),
            checkpoint: self.checkpoint.clone(),
            preset: self.manifest.arch.name.clone(),
            arch_json: json(serde_json::to_string(&self.manifest.arch)),
            train_json: json(serde_json::to_string(&self.manifest.train)),
            metrics_json: json(serde_json::to_string(&self.manifest.metrics)),
            answered: self.answered,
            refused: self.refused,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dropj_model_wm::config::{ArchConfig, TrainConfig};
    use dropj_protocol::msg::CarAction;

    fn service() -> WorldModelService {
        let device = Device::flex();
        let mut arch = ArchConfig::quick();
        arch.mdn.hidden = 16;
        let model = WorldModel::new(&arch, &device).expect("model");
        let manifest = Manifest {
            content_hash: "feed".into(),
            ..Manifest::new(arch, TrainConfig::default())
        };
        WorldModelService::new(model, manifest, "mem", device, 2)
    }

    fn reset_z(id: &str, mode: u8) -> WmDreamReset {
        WmDreamReset {
            session: id.into(),
            z: vec![0.1; 32],
            mode,
            temperature: 0.1,
            seed: 1,
            ..Default::default()
        }
    }

    fn step(id: &str, steer: f32) -> WmDreamStep {
        WmDreamStep {
            session: id.into(),
            action: CarAction {
                steer,
                gas: 0.5,
                brake: 0.0,
            },
        }
    }

    #[test]
    fn encode_decode_and_bad_sizes() {
        let mut s = service();
        let rgb = vec![128u8; 2 * 84 * 84 * 3];
        let e = s
            .encode(&WmEncode {
                count: 2,
                size_px: 84,
                rgb: rgb.clone(),
            })
            .expect("encode");
        assert_eq!((e.mu.len(), e.log_var.len(), e.z_dim), (64, 64, 32));
        assert_eq!(e.model_hash, "feed");
        let d = s
            .decode(&WmDecode {
                count: 2,
                z: e.mu.clone(),
            })
            .expect("decode");
        assert_eq!(d.rgb.len(), rgb.len());
        assert!(
            s.encode(&WmEncode {
                count: 2,
                size_px: 84,
                rgb: rgb[1..].to_vec(),
            })
            .is_err()
        );
        assert!(
            s.encode(&WmEncode {
                count: 1,
                size_px: 64,
                rgb: vec![0; 64 * 64 * 3],
            })
            .is_err()
        );
        let mut z = e.mu.clone();
        z[3] = f32::NAN;
        assert!(s.decode(&WmDecode { count: 2, z }).is_err());
        assert!(s.decode(&WmDecode { count: 1, z: e.mu }).is_err());
        assert_eq!((s.answered(), s.refused()), (2, 4));
    }

    #[test]
    fn batched_steps_equal_single_steps_and_refusals_change_nothing() {
        let mut a = service();
        for id in ["x", "y"] {
            a.reset(&reset_z(id, WmDreamReset::MODE_MEAN))
                .expect("reset");
        }
        // batched: x, y, a NaN step, an unknown session, x again (second round)
        let mut nan = step("y", 0.0);
        nan.action.gas = f32::NAN;
        let reps = a.step_batch(&[
            step("x", 0.5),
            step("y", -0.5),
            nan,
            step("zz", 0.0),
            step("x", 0.5),
        ]);
        assert!(reps[2].is_err() && reps[3].is_err());
        let x2 = reps[4].as_ref().expect("x twice");
        assert_eq!(x2.step, 2);
        assert_eq!(reps[1].as_ref().expect("y").step, 1);
        assert_eq!(x2.frame.len(), 84 * 84 * 3);
        assert_eq!((x2.c.len(), x2.h.len()), (16, 16));
        // one at a time on a fresh service with the same weights gives the same states
        let mut b = WorldModelService::new(
            a.model.clone(),
            a.manifest.clone(),
            "mem",
            a.device.clone(),
            2,
        );
        b.reset(&reset_z("x", WmDreamReset::MODE_MEAN))
            .expect("reset");
        b.step_batch(&[step("x", 0.5)]);
        let single = b.step_batch(&[step("x", 0.5)]).remove(0).expect("step");
        let diff = single
            .z
            .iter()
            .zip(&x2.z)
            .map(|(p, q)| (p - q).abs())
            .fold(0f32, f32::max);
        assert!(diff < 1e-5, "batched and single steps differ by {diff}");
        assert_eq!(a.refused(), 2);
        // a third session evicts the least recently used one (y)
        a.reset(&reset_z("z", WmDreamReset::MODE_SAMPLE))
            .expect("reset");
        assert_eq!(a.sessions(), 2);
        assert!(a.step_batch(&[step("y", 0.0)])[0].is_err());
        assert!(a.step_batch(&[step("z", 0.0)])[0].is_ok());
        // bad resets
        let mut r = reset_z("w", 7);
        assert!(a.reset(&r).is_err());
        r.mode = 0;
        r.temperature = 0.0;
        assert!(a.reset(&r).is_err());
        r.temperature = 1.0;
        r.z.pop();
        assert!(a.reset(&r).is_err());
        let v = a.version();
        assert_eq!(v.content_hash, "feed");
        assert_eq!(v.preset, "quick");
        assert!(v.refused >= 5);
    }
}
