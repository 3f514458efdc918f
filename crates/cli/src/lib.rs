//! Library half of the `cppo` command: each subcommand and the reporting helpers live here so
//! that integration tests and the binary share them.

pub mod experiment;
pub mod plots;
pub mod simulate;
pub mod stats;
pub mod train;
