//! Subcommands of the `qvis` binary, one module each.

pub mod bench;
pub mod build;
pub mod inspect;
pub mod pencils;
pub mod query;
pub mod serve;
pub mod stats;
