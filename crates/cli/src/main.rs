//! The `cppo` command: simulate, train, compare, sweep, eval, config, export.

use clap::{Parser, Subcommand};
use cppo_cli::experiment::parse_override;
use cppo_cli::outcome;
use cppo_cli::train::{train, TrainRequest};
use std::path::PathBuf;
use std::process::ExitCode;

/// Safe reinforcement learning on a Crazyflie 2.x: PPO and Constrained PPO.
#[derive(Parser, Debug)]
#[command(name = "cppo", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Replay an open-loop RPM sequence through the simulator.
    Simulate(cppo_cli::simulate::SimulateArgs),
    /// Train one PPO or CPPO run.
    Train(TrainArgs),
    /// Run variants × seeds in parallel, evaluate, and write tables and plots.
    Compare(CompareArgs),
    /// A compare as a sweep: plan runs, run them by index or shard on any machine (Slurm,
    /// GNU parallel), collect the report.
    Sweep(cppo_cli::sweep::SweepArgs),
    /// Evaluate a checkpoint on held-out episodes.
    Eval(cppo_cli::eval_cmd::EvalArgs),
    /// Print the default experiment, every key documented.
    Config(cppo_cli::config_cmd::ConfigArgs),
    /// Evaluate checkpoints over perturbation sweeps (robustness.csv, robustness.svg).
    Robustness(cppo_cli::robustness::RobustnessArgs),
    /// Export a trained policy: C99 for microcontrollers, ONNX, or JSON for numpy.
    Export(cppo_cli::export::ExportArgs),
}

#[derive(clap::Args, Debug)]
struct TrainArgs {
    /// Experiment file (TOML).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Run seed (overrides `seed` of the file).
    #[arg(long)]
    seed: Option<u64>,
    /// Output folder (default: `runs/<algo>-<scenario>-seed<seed>`).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Override a setting, e.g. --set algo.pi_lr=1e-3 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Continue from a checkpoint (its folder's curve.csv is extended).
    #[arg(long, value_name = "CHECKPOINT")]
    resume: Option<PathBuf>,
    /// Threads of the run (overrides `train.threads`; default: one per core). Changes no
    /// number of the results.
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// Replace the run already in --out (its checkpoint, curve, config, summary and eval/).
    #[arg(long, conflicts_with = "resume")]
    force: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(clap::Args, Debug)]
struct CompareArgs {
    /// Compare file (TOML): a base experiment, variants, seeds.
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Output folder (default: `compare/<file stem>`).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Runs in parallel (default: one per core; never more than there are runs).
    #[arg(long)]
    jobs: Option<usize>,
    /// Replace the compare already in --out (its runs, tables and plots).
    #[arg(long)]
    force: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Simulate(args) => cppo_cli::simulate::run(&args),
        Command::Train(a) => {
            let mut overrides = a
                .set
                .iter()
                .map(|s| parse_override(s))
                .collect::<anyhow::Result<Vec<_>>>()?;
            if let Some(t) = a.threads {
                overrides.push(parse_override(&format!("train.threads={t}"))?);
            }
            train(&TrainRequest {
                config: a.config,
                seed: a.seed,
                out: a.out,
                overrides,
                resume: a.resume,
                force: a.force,
                quiet: a.quiet,
            })
        }
        Command::Compare(a) => {
            let out = a.out.unwrap_or_else(|| {
                let stem = a
                    .config
                    .file_stem()
                    .map_or("compare".into(), |s| s.to_string_lossy().into_owned());
                PathBuf::from("compare").join(stem)
            });
            cppo_cli::compare::compare(&cppo_cli::compare::CompareRequest {
                config: a.config,
                out,
                jobs: a.jobs.unwrap_or(0),
                force: a.force,
                quiet: a.quiet,
            })
        }
        Command::Sweep(args) => cppo_cli::sweep::run(&args),
        Command::Eval(args) => cppo_cli::eval_cmd::run(&args),
        Command::Config(args) => cppo_cli::config_cmd::run(&args),
        Command::Robustness(args) => cppo_cli::robustness::run(&args),
        Command::Export(args) => cppo_cli::export::run(&args),
    }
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
