//! Library half of the `cppo` command: each subcommand and the reporting helpers live here so
//! that integration tests and the binary share them.

pub mod args;
pub mod compare;
pub mod config_cmd;
pub mod eval_cmd;
pub mod experiment;
pub mod export;
pub mod outcome;
pub mod plots;
pub mod robustness;
pub mod simulate;
pub mod stats;
pub mod sweep;
pub mod train;
