//! The `dropj` command-line tool: the launcher of process groups (`dropj up`, `dropj validate`),
//! bus inspection (`dropj ps`, `dropj topics`, `dropj echo`) and the front door to service tools
//! (`dropj bag …`, `dropj collect …`, `dropj wm …`, dispatched to the service binaries the way
//! `cargo` runs `cargo-<name>`).
//!
//! [`group`] parses and validates group files without starting anything; [`args_check`] asks
//! each service whether its arguments are good (`<binary> --check-args …`); [`supervisor`] runs
//! groups; [`inspect`] holds the bus tools (through `dropj_bus::observer`: the launcher opens no
//! Zenoh session itself).

pub mod args_check;
pub mod group;
pub mod inspect;
pub mod supervisor;
