//! `dropj-ros2-bridge`'s bus-free library: the mapping file ([`mapping`]) and what happens to a
//! message between dropj and ROS 2 ([`convert`]). dropj messages are ROS 2 messages in CDR
//! already, so the bridge is a mapping, not a translation: keys ↔ topics (`rt/` prefix, type
//! names as ROS 2 writes them, `sensor_msgs::msg::dds_::Image_`), QoS from the dropj topic's
//! rule, and the few conversions a robot needs (camera frames → the model's input, `Twist` ⇄
//! `CarAction`). The DDS participant and the bus are opened by the binary (`serve.rs`) only.

pub mod convert;
pub mod mapping;

pub use convert::{BadInput, CounterSnapshot, Counters, SeqGaps, Twist, Vector3};
pub use mapping::{Direction, Mapping, MappingError, Problem, Qos, RosType, Route, parse};
