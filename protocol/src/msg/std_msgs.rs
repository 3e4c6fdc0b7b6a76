//! Standard ROS 2 messages that dropj uses as they are: `builtin_interfaces/Time`,
//! `std_msgs/Header`, `sensor_msgs/Image` (frames travel as `rgb8`).

use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`: a point in time (Unix epoch, or simulated time in a lockstep
/// simulator).
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds, 0..1e9.
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds since the epoch.
    pub fn from_nanos(ns: u64) -> Self {
        Time {
            sec: (ns / 1_000_000_000) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }
    /// Nanoseconds since the epoch (0 for negative times).
    pub fn as_nanos(self) -> u64 {
        if self.sec < 0 {
            0
        } else {
            self.sec as u64 * 1_000_000_000 + self.nanosec as u64
        }
    }
    /// Now, by the system clock.
    pub fn now() -> Self {
        let d = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        Self::from_nanos(d.as_nanos() as u64)
    }
}

crate::impl_message!(
    Time,
    "builtin_interfaces/msg/Time",
    "int32 sec\nuint32 nanosec\n"
);

/// `std_msgs/msg/Header`: a stamp and a coordinate frame id.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    /// When the data was produced.
    pub stamp: Time,
    /// Coordinate frame of the data (e.g. `car0/camera`), may be empty.
    pub frame_id: String,
}

crate::impl_message!(
    Header,
    "std_msgs/msg/Header",
    "builtin_interfaces/Time stamp\nstring frame_id\n",
    deps = [Time]
);

/// `sensor_msgs/msg/Image`: an uncompressed image. dropj frames are `rgb8`, row-major,
/// `step = 3 * width`.
#[derive(Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Image {
    /// Acquisition time and camera frame.
    pub header: Header,
    /// Rows, pixels.
    pub height: u32,
    /// Columns, pixels.
    pub width: u32,
    /// Pixel encoding; dropj uses `rgb8`.
    pub encoding: String,
    /// 0 (little endian); meaningless for 8-bit encodings.
    pub is_bigendian: u8,
    /// Row length in bytes (3 × width for rgb8).
    pub step: u32,
    /// Pixel bytes, `height × step`.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

impl std::fmt::Debug for Image {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Image")
            .field("header", &self.header)
            .field("height", &self.height)
            .field("width", &self.width)
            .field("encoding", &self.encoding)
            .field("is_bigendian", &self.is_bigendian)
            .field("step", &self.step)
            .field("data", &format_args!("<{} bytes>", self.data.len()))
            .finish()
    }
}

impl Image {
    /// An `rgb8` image from row-major RGB bytes. Returns `None` when `data` is not `w × h × 3`.
    pub fn rgb8(header: Header, width: u32, height: u32, data: Vec<u8>) -> Option<Self> {
        if data.len() != width as usize * height as usize * 3 {
            return None;
        }
        Some(Image {
            header,
            height,
            width,
            encoding: "rgb8".to_string(),
            is_bigendian: 0,
            step: width * 3,
            data,
        })
    }
}

crate::impl_message!(
    Image,
    "sensor_msgs/msg/Image",
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n",
    deps = [Header]
);
