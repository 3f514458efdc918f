//! The `cppo` command: simulate, train, compare, sweep, eval, config, export.

use clap::Parser;
use cppo_cli::args::Cli;
use cppo_cli::outcome;
use std::process::ExitCode;

fn run() -> anyhow::Result<()> {
    Cli::parse().command.run()
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of stdout went away (`cppo … | head`): end quietly, like other tools.
        Err(e) if outcome::is_broken_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            let code = outcome::exit_code(&e);
            let msg = outcome::shorten_message(&format!("{e:#}"));
            let line = if code == outcome::EXIT_INTERRUPTED {
                format!("{msg}\n")
            } else {
                format!("error: {msg}\n")
            };
            // Nothing more can be reported if stderr is closed too.
            let _ = std::io::Write::write_all(&mut std::io::stderr(), line.as_bytes());
            ExitCode::from(code)
        }
    }
}
