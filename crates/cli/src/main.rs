//! The `cppo` command.
use std::process::ExitCode;
use clap::Parser;
#[derive(Parser)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}
#[derive(clap::Subcommand)]
enum Cmd {
    Simulate(cppo_cli::simulate::SimulateArgs),
}
fn main() -> ExitCode {
    match Cli::parse().cmd {
        Cmd::Simulate(a) => match cppo_cli::simulate::run(&a) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(1)
            }
        },
    }
}
