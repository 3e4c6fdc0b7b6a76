//! A build script is required for cargo to consider this crate's build dependencies, which unify
//! the features of crates that build scripts and proc macros use (syn, proc-macro2, …).
fn main() {}
