//! The reference key map and the action scaling, re-exported from `dropj-env` (their one home,
//! shared with the simulator's keyboard play and the models that read scaled actions).

pub use dropj_env::keyboard::{Key, Keyboard, scale_action};
