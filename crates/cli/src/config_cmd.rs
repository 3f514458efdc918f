//! `cppo config`: the reference experiment, every key with its default and a comment.
//!
//! The text is `configs/reference.toml`, embedded at build time. The tests check that it
//! parses into [`cppo_algo::ExperimentConfig::default()`] and that it names every key the
//! default experiment serialises to, so a new setting cannot go undocumented.

use anyhow::{Context, Result};
use std::io::Write;

/// The commented reference experiment (`configs/reference.toml`).
pub const REFERENCE: &str = include_str!("../../../configs/reference.toml");

/// What `cppo config` prints without a flag.
pub const USAGE_HINT: &str = "\
usage: cppo config --print-default
  prints the default experiment with every key, its default and a comment;
  save it with `cppo config --print-default > my.toml`, edit, then
  `cppo train --config my.toml`";

/// What `cppo config` prints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigRequest {
    /// `--print-default`: [`REFERENCE`].
    PrintDefault,
    /// No flag: [`USAGE_HINT`].
    Usage,
}

/// Runs `cppo config`: with `--print-default` prints [`REFERENCE`], otherwise a usage hint.
pub fn run(req: &ConfigRequest) -> Result<()> {
    let text = match req {
        ConfigRequest::PrintDefault => REFERENCE.to_string(),
        ConfigRequest::Usage => format!("{USAGE_HINT}\n"),
    };
    write_stdout(&text)
}

/// Writes to stdout; a closed pipe (`cppo config --print-default | head`) is not an error.
pub(crate) fn write_stdout(text: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(e).context("cannot write to stdout")
        }
        _ => Ok(()),
    }
}
