//! Arrow keys → action for keyboard play, re-exported from `dropj-env` (the one home of the
//! reference key map, shared with dream play).

pub use dropj_env::keyboard::{Key, Keyboard};
