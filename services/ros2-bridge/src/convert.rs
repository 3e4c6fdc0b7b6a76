//! What the bridge does to a message on its way: almost nothing, because dropj messages are
//! ROS 2 messages already (same layout, same CDR). The exceptions live here, bus-free:
//!
//! - **Camera images → the model's input** ([`camera_to_model`]): a robot's `sensor_msgs/Image`
//!   of another encoding (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`) or size becomes a dense
//!   `rgb8` frame, then `size`×`size` through the project's one preprocessing,
//!   [`dropj_preprocess::to_model_input`] (a 96×96 frame is the paper's Car Racing crop; any
//!   other size is a Lanczos resize). The header (stamp, frame id) is carried over unchanged.
//! - **`geometry_msgs/Twist` ⇄ `CarAction`** ([`twist_to_action`], [`action_to_twist`]), with
//!   the scales of the mapping ([`TwistScale`]):
//!   `steer = clamp(−angular.z / max_yaw_rate, −1, 1)` (ROS 2's +z yaw turns left, dropj's
//!   +1 steers right), `gas = clamp(linear.x / max_speed, 0, 1)`,
//!   `brake = clamp(−linear.x / max_speed, 0, 1)`; the other components are ignored. Back:
//!   `linear.x = (gas − brake)·max_speed`, `angular.z = −steer·max_yaw_rate`, the rest 0.
//! - **Sequence accounting** ([`SeqGaps`]): the dropj envelope's per-publisher sequence
//!   numbers, so a frame the bus dropped before it reached the bridge is counted.
//!
//! Bad input (a message that did not deserialize, an unexpected encoding or size, a
//! non-finite command) is a [`BadInput`]: the caller logs it, counts it in [`Counters`] and
//! drops the message; the bridge keeps running.

use crate::mapping::TwistScale;
use dropj_protocol::msg::{CarAction, Image};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU64, Ordering};

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Twist`: velocity in free space (linear m/s, angular rad/s).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Linear velocity; `x` forward.
    pub linear: Vector3,
    /// Angular velocity; `z` yaw, counter-clockwise (left) positive.
    pub angular: Vector3,
}

/// Why a message was dropped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BadInput {
    /// It did not deserialize as the mapping's type.
    #[error("not a valid {type_name}: {why}")]
    Undecodable {
        /// The expected ROS 2 type.
        type_name: &'static str,
        /// The decoder's words.
        why: String,
    },
    /// An image encoding the bridge does not convert.
    #[error("image encoding `{0}` is not one of rgb8, bgr8, rgba8, bgra8, mono8")]
    Encoding(String),
    /// An image whose sizes do not add up (or are zero).
    #[error(
        "image {width}×{height} {encoding} with step {step} and {len} data bytes is inconsistent"
    )]
    Size {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Encoding.
        encoding: String,
        /// Row length in bytes.
        step: u32,
        /// Data length.
        len: usize,
    },
    /// A command with NaN or ±∞.
    #[error("command has a non-finite component: {0}")]
    NonFinite(String),
    /// A publisher of the route's topic announces another type.
    #[error("a publisher of {topic} announces type {theirs}; the mapping carries {ours}")]
    WrongType {
        /// The DDS topic.
        topic: String,
        /// Its type name.
        theirs: String,
        /// Ours.
        ours: String,
    },
}

impl BadInput {
    /// The counter this drop goes to.
    fn slot(&self) -> usize {
        match self {
            BadInput::Undecodable { .. } => 0,
            BadInput::Encoding(_) | BadInput::Size { .. } => 1,
            BadInput::NonFinite(_) => 2,
            BadInput::WrongType { .. } => 3,
        }
    }
}

/// Counters of one route.
#[derive(Debug, Default)]
pub struct Counters {
    forwarded: AtomicU64,
    dropped: [AtomicU64; 4],
    seq_gaps: AtomicU64,
    write_failed: AtomicU64,
}

/// A snapshot of [`Counters`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CounterSnapshot {
    /// Messages forwarded.
    pub forwarded: u64,
    /// Dropped: did not deserialize.
    pub undecodable: u64,
    /// Dropped: an image of an unexpected encoding or size.
    pub bad_image: u64,
    /// Dropped: a non-finite command.
    pub non_finite: u64,
    /// Publishers of the topic with another type (seen on discovery).
    pub wrong_type: u64,
    /// Messages missing in the dropj sequence numbers (lost before the bridge).
    pub seq_gaps: u64,
    /// Messages the other side refused (a full reliable DDS send window, a closed bus).
    pub write_failed: u64,
}

impl Counters {
    /// Counts a forwarded message.
    pub fn forwarded(&self) {
        self.forwarded.fetch_add(1, Ordering::Relaxed);
    }
    /// Counts a drop; returns the total of that kind (to rate-limit logs: log on powers of two).
    pub fn dropped(&self, why: &BadInput) -> u64 {
        self.dropped[why.slot()].fetch_add(1, Ordering::Relaxed) + 1
    }
    /// Counts a message the other side refused; returns the total (log on powers of two).
    pub fn write_failed(&self) -> u64 {
        self.write_failed.fetch_add(1, Ordering::Relaxed) + 1
    }
    /// Adds `n` messages missing in the sequence.
    pub fn gaps(&self, n: u64) {
        self.seq_gaps.fetch_add(n, Ordering::Relaxed);
    }
    /// The current values.
    pub fn snapshot(&self) -> CounterSnapshot {
        let d = |i: usize| self.dropped[i].load(Ordering::Relaxed);
        CounterSnapshot {
            forwarded: self.forwarded.load(Ordering::Relaxed),
            undecodable: d(0),
            bad_image: d(1),
            non_finite: d(2),
            wrong_type: d(3),
            seq_gaps: self.seq_gaps.load(Ordering::Relaxed),
            write_failed: self.write_failed.load(Ordering::Relaxed),
        }
    }
}

/// Missing sequence numbers of one dropj publisher stream (per key; a restarted publisher
/// starts again at 0 and is not counted as a gap).
#[derive(Debug, Default)]
pub struct SeqGaps {
    last: std::collections::HashMap<String, u64>,
}

impl SeqGaps {
    /// The messages missing before `seq` on `key` (0 for the first, a repeat or a restart).
    pub fn observe(&mut self, key: &str, seq: u64) -> u64 {
        let gap = match self.last.get(key) {
            Some(&last) if seq > last => seq - last - 1,
            _ => 0,
        };
        self.last.insert(key.to_string(), seq);
        gap
    }
}

/// Log this drop? True for the 1st, 2nd, 4th, 8th … of a kind.
pub fn worth_logging(count: u64) -> bool {
    count.is_power_of_two()
}

/// A camera image made the model's `size`×`size` rgb8 input (see the module text); the
/// header is kept.
pub fn camera_to_model(img: &Image, size: Option<usize>) -> Result<Image, BadInput> {
    let (w, h) = (img.width as usize, img.height as usize);
    let bpp = match img.encoding.as_str() {
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        "mono8" | "8UC1" => 1,
        other => return Err(BadInput::Encoding(other.to_string())),
    };
    let size_err = || BadInput::Size {
        width: img.width,
        height: img.height,
        encoding: img.encoding.clone(),
        step: img.step,
        len: img.data.len(),
    };
    let step = img.step as usize;
    if w == 0 || h == 0 || step < w * bpp || img.data.len() < step * (h - 1) + w * bpp {
        return Err(size_err());
    }
    let mut rgb = Vec::with_capacity(w * h * 3);
    for row in 0..h {
        let line = &img.data[row * step..row * step + w * bpp];
        match img.encoding.as_str() {
            "rgb8" => rgb.extend_from_slice(line),
            "bgr8" => line
                .chunks_exact(3)
                .for_each(|p| rgb.extend([p[2], p[1], p[0]])),
            "rgba8" => line
                .chunks_exact(4)
                .for_each(|p| rgb.extend([p[0], p[1], p[2]])),
            "bgra8" => line
                .chunks_exact(4)
                .for_each(|p| rgb.extend([p[2], p[1], p[0]])),
            _ => line.iter().for_each(|&v| rgb.extend([v, v, v])),
        }
    }
    let (data, ow, oh) = match size {
        Some(s) => (
            dropj_preprocess::to_model_input(&rgb, w, h, s).map_err(|_| size_err())?,
            s,
            s,
        ),
        None => (rgb, w, h),
    };
    Ok(Image {
        header: img.header.clone(),
        height: oh as u32,
        width: ow as u32,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: (ow * 3) as u32,
        data,
    })
}

/// A `Twist` as a `CarAction` (see the module text).
pub fn twist_to_action(t: &Twist, scale: TwistScale) -> Result<CarAction, BadInput> {
    let parts = [
        t.linear.x,
        t.linear.y,
        t.linear.z,
        t.angular.x,
        t.angular.y,
        t.angular.z,
    ];
    if parts.iter().any(|v| !v.is_finite()) {
        return Err(BadInput::NonFinite(format!("{t:?}")));
    }
    let v = t.linear.x / scale.max_speed;
    Ok(CarAction {
        steer: (-t.angular.z / scale.max_yaw_rate).clamp(-1.0, 1.0) as f32,
        gas: v.clamp(0.0, 1.0) as f32,
        brake: (-v).clamp(0.0, 1.0) as f32,
    })
}

/// A `CarAction` as a `Twist` (see the module text).
pub fn action_to_twist(a: &CarAction, scale: TwistScale) -> Twist {
    Twist {
        linear: Vector3 {
            x: (f64::from(a.gas) - f64::from(a.brake)) * scale.max_speed,
            ..Vector3::default()
        },
        angular: Vector3 {
            z: -f64::from(a.steer) * scale.max_yaw_rate,
            ..Vector3::default()
        },
    }
}

/// A `CarAction` from ROS 2, checked before it reaches a simulator or a robot.
pub fn check_action(a: CarAction) -> Result<CarAction, BadInput> {
    if [a.steer, a.gas, a.brake].iter().all(|v| v.is_finite()) {
        Ok(a)
    } else {
        Err(BadInput::NonFinite(format!("{a:?}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dropj_protocol::msg::{Header, Time};

    fn img(w: u32, h: u32, enc: &str, bpp: u32, pad: u32) -> Image {
        let step = w * bpp + pad;
        let data = (0..step * h).map(|i| (i % 251) as u8).collect();
        Image {
            header: Header {
                stamp: Time { sec: 5, nanosec: 7 },
                frame_id: "camera".into(),
            },
            height: h,
            width: w,
            encoding: enc.into(),
            is_bigendian: 0,
            step,
            data,
        }
    }

    #[test]
    fn camera_frames_become_the_models_input_with_their_stamp() {
        let out = camera_to_model(&img(160, 120, "bgr8", 3, 4), Some(84)).expect("converts");
        assert_eq!((out.width, out.height, out.step), (84, 84, 252));
        assert_eq!(out.encoding, "rgb8");
        assert_eq!(out.data.len(), 84 * 84 * 3);
        assert_eq!(out.header.stamp, Time { sec: 5, nanosec: 7 });
        assert_eq!(out.header.frame_id, "camera");
    }

    #[test]
    fn encodings_are_converted_to_rgb_exactly() {
        let bgr = img(2, 1, "bgr8", 3, 0);
        let out = camera_to_model(&bgr, None).expect("converts");
        assert_eq!(out.data, vec![2, 1, 0, 5, 4, 3]);
        let mono = img(2, 1, "mono8", 1, 0);
        assert_eq!(
            camera_to_model(&mono, None).expect("ok").data,
            vec![0, 0, 0, 1, 1, 1]
        );
        let rgba = img(1, 2, "rgba8", 4, 1);
        assert_eq!(
            camera_to_model(&rgba, None).expect("ok").data,
            vec![0, 1, 2, 5, 6, 7]
        );
        // A model-sized rgb8 frame passes unchanged.
        let same = img(84, 84, "rgb8", 3, 0);
        assert_eq!(
            camera_to_model(&same, Some(84)).expect("ok").data,
            same.data
        );
    }

    #[test]
    fn bad_images_are_refused_not_panicked_on() {
        assert!(matches!(
            camera_to_model(&img(4, 4, "yuv422", 2, 0), Some(84)),
            Err(BadInput::Encoding(_))
        ));
        let mut short = img(4, 4, "rgb8", 3, 0);
        short.data.truncate(10);
        assert!(matches!(
            camera_to_model(&short, Some(84)),
            Err(BadInput::Size { .. })
        ));
        let mut narrow = img(4, 4, "rgb8", 3, 0);
        narrow.step = 5;
        assert!(matches!(
            camera_to_model(&narrow, None),
            Err(BadInput::Size { .. })
        ));
        assert!(matches!(
            camera_to_model(&img(0, 4, "rgb8", 3, 0), None),
            Err(BadInput::Size { .. })
        ));
    }

    #[test]
    fn twist_maps_to_car_action_and_back() {
        let s = TwistScale {
            max_speed: 2.0,
            max_yaw_rate: 0.5,
        };
        let t = Twist {
            linear: Vector3 {
                x: 1.0,
                ..Default::default()
            },
            angular: Vector3 {
                z: 0.25,
                ..Default::default()
            },
        };
        let a = twist_to_action(&t, s).expect("finite");
        assert_eq!(
            a,
            CarAction {
                steer: -0.5,
                gas: 0.5,
                brake: 0.0
            }
        );
        assert_eq!(action_to_twist(&a, s), t);
        let back = Twist {
            linear: Vector3 {
                x: -10.0,
                ..Default::default()
            },
            ..Default::default()
        };
        assert_eq!(
            twist_to_action(&back, s).expect("finite"),
            CarAction {
                steer: 0.0,
                gas: 0.0,
                brake: 1.0
            }
        );
        let nan = Twist {
            linear: Vector3 {
                x: f64::NAN,
                ..Default::default()
            },
            ..Default::default()
        };
        assert!(matches!(
            twist_to_action(&nan, s),
            Err(BadInput::NonFinite(_))
        ));
        assert!(
            check_action(CarAction {
                steer: f32::INFINITY,
                gas: 0.0,
                brake: 0.0
            })
            .is_err()
        );
    }

    #[test]
    fn sequence_gaps_and_counters() {
        let mut g = SeqGaps::default();
        assert_eq!(g.observe("a", 0), 0);
        assert_eq!(g.observe("a", 1), 0);
        assert_eq!(g.observe("a", 5), 3);
        assert_eq!(g.observe("b", 9), 0);
        assert_eq!(g.observe("a", 0), 0, "a restart is not a gap");
        let c = Counters::default();
        c.forwarded();
        let bad = BadInput::Encoding("x".into());
        assert_eq!(c.dropped(&bad), 1);
        assert_eq!(c.dropped(&bad), 2);
        c.gaps(3);
        let s = c.snapshot();
        assert_eq!(
            (s.forwarded, s.bad_image, s.seq_gaps, s.undecodable),
            (1, 2, 3, 0)
        );
        assert!(worth_logging(1) && worth_logging(4) && !worth_logging(3));
    }
}
