//! Every subcommand's command-line arguments, as clap parses them, and the one step that turns
//! each into the validated request its module runs (ripgrep style: the raw parsed flags are
//! kept apart from the checked settings). The checks run in the order the subcommands have
//! always made them: the sweep subcommands that work on an existing folder read its plan
//! first (`--index` is checked against it); the others check their flags before reading any
//! file.

use crate::compare::CompareRequest;
use crate::config_cmd::ConfigRequest;
use crate::eval_cmd::{parse_scenario, EvalRequest, Policies};
use crate::experiment::parse_override;
use crate::export::{parse_formats, ExportRequest};
use crate::robustness::{parse_sweep, RobustnessRequest, STRESS};
use crate::simulate::{parse_init, Commands, SimulateRequest};
use crate::sweep::{
    check_hosts, check_slurm_value, cppo_binary, parse_shard, script_path, CollectRequest,
    LoadedPlan, ParallelRequest, PlanRequest, RunRequest, SlurmRequest, SweepRequest,
};
use crate::train::TrainRequest;
use anyhow::{bail, Result};
use clap::{Parser, Subcommand};
use cppo_dynamics::Physics;
use std::path::PathBuf;

/// Safe reinforcement learning on a Crazyflie 2.x: PPO and Constrained PPO.
#[derive(Parser, Debug)]
#[command(name = "cppo", version, about)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands of `cppo`.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Replay an open-loop RPM sequence through the simulator.
    Simulate(SimulateArgs),
    /// Train one PPO or CPPO run.
    Train(TrainArgs),
    /// Run variants × seeds in parallel, evaluate, and write tables and plots.
    Compare(CompareArgs),
    /// A compare as a sweep: plan runs, run them by index or shard on any machine (Slurm,
    /// GNU parallel), collect the report.
    Sweep(SweepArgs),
    /// Evaluate a checkpoint on held-out episodes.
    Eval(EvalArgs),
    /// Print the default experiment, every key documented.
    Config(ConfigArgs),
    /// Evaluate checkpoints over perturbation sweeps (robustness.csv, robustness.svg).
    Robustness(RobustnessArgs),
    /// Export a trained policy: C99 for microcontrollers, ONNX, or JSON for numpy.
    Export(ExportArgs),
}

/// Arguments of `cppo train`.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Experiment file (TOML).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Run seed (overrides `seed` of the file).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output folder (default: `runs/<algo>-<scenario>-seed<seed>`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Override a setting, e.g. --set algo.pi_lr=1e-3 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Continue from a checkpoint (its folder's curve.csv is extended).
    #[arg(long, value_name = "CHECKPOINT")]
    pub resume: Option<PathBuf>,
    /// Threads of the run (overrides `train.threads`; default: one per core). Changes no
    /// number of the results.
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Replace the run already in --out (its checkpoint, curve, config, summary and eval/).
    #[arg(long, conflicts_with = "resume")]
    pub force: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Arguments of `cppo compare`.
#[derive(clap::Args, Debug)]
pub struct CompareArgs {
    /// Compare file (TOML): a base experiment, variants, seeds.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Output folder (default: `compare/<file stem>`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Runs in parallel (default: one per core; never more than there are runs).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Replace the compare already in --out (its runs, tables and plots).
    #[arg(long)]
    pub force: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Arguments of `cppo simulate`.
#[derive(clap::Args, Debug)]
pub struct SimulateArgs {
    /// Physics mode: dyn, pyb, pyb_gnd, pyb_drag, pyb_dw, pyb_gnd_drag_dw (the PYB modes
    /// have a floor, dyn has none).
    #[arg(long, default_value = "pyb")]
    pub physics: Physics,
    /// Control rate in Hz: each RPM row is held for physics-hz / ctrl-hz physics steps.
    #[arg(long, default_value_t = 30)]
    pub ctrl_hz: u32,
    /// Physics rate in Hz (a multiple of --ctrl-hz).
    #[arg(long, default_value_t = 240)]
    pub physics_hz: u32,
    /// Reference CSV to replay: row 0 gives the initial state (x..z, qx..qw, vx..vz,
    /// wx..wz), rows 1.. the commands (rpm0..rpm3).
    #[arg(long, value_name = "IN.csv")]
    pub replay: Option<PathBuf>,
    /// Start position "x,y,z" in m (level, at rest); use with --rpm.
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    pub init: Option<String>,
    /// CSV of commands, columns rpm0..rpm3, one row per control step; use with --init.
    #[arg(long, value_name = "RPMS.csv")]
    pub rpm: Option<PathBuf>,
    /// Output CSV (a file is replaced atomically; a FIFO or device such as /dev/stdout is
    /// written through, never replaced).
    #[arg(long, value_name = "OUT.csv")]
    pub out: PathBuf,
}

/// Options of `cppo sweep plan`.
#[derive(clap::Args, Debug)]
pub struct PlanArgs {
    /// Compare file (TOML): a base experiment, variants, seeds.
    #[arg(value_name = "COMPARE_FILE")]
    pub config: PathBuf,
    /// Sweep folder (default: `sweeps/<file stem>`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Env steps per second of one run on one core, for the estimate (default: measured by
    /// training one epoch of each variant).
    #[arg(long, value_name = "STEPS_PER_S")]
    pub throughput: Option<f64>,
    /// Replace the sweep already in --out (its plan, runs and report).
    #[arg(long)]
    pub force: bool,
}

/// Options of `cppo sweep run`.
#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// Sweep folder (holding plan.json).
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
    /// Run only the run with this index (a Slurm array task id).
    #[arg(
        long,
        value_name = "I",
        conflicts_with = "shard",
        required_unless_present = "shard"
    )]
    pub index: Option<usize>,
    /// Run every N-th run starting at i (runs i, i+N, i+2N, …).
    #[arg(long, value_name = "i/N")]
    pub shard: Option<String>,
    /// Runs in parallel within the shard (default: 0 = one per core).
    #[arg(long, default_value_t = 0)]
    pub jobs: usize,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Options of `cppo sweep collect`.
#[derive(clap::Args, Debug)]
pub struct CollectArgs {
    /// Sweep folder.
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
    /// Report the finished runs even if some are missing or failed (still listed).
    #[arg(long)]
    pub partial: bool,
}

/// Options of `cppo sweep emit slurm`.
#[derive(clap::Args, Debug)]
pub struct SlurmArgs {
    /// Sweep folder (on a file system every node sees).
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
    /// Time limit of each array task, Slurm syntax (e.g. 02:00:00; default: the cluster's).
    #[arg(long)]
    pub time: Option<String>,
    /// CPUs per array task (default: 1; a run is single-threaded).
    #[arg(long, default_value_t = 1)]
    pub cpus_per_task: usize,
    /// Partition (default: the cluster's).
    #[arg(long)]
    pub partition: Option<String>,
    /// Memory per task, Slurm syntax (e.g. 2G; default: the cluster's).
    #[arg(long)]
    pub mem: Option<String>,
    /// At most this many array tasks at once (`--array=0-N%K`; default: no limit).
    #[arg(long, value_name = "K")]
    pub max_parallel: Option<usize>,
    /// The cppo binary the nodes run (default: this one).
    #[arg(long, value_name = "PATH")]
    pub cppo: Option<PathBuf>,
}

/// Options of `cppo sweep emit parallel`.
#[derive(clap::Args, Debug)]
pub struct ParallelArgs {
    /// Sweep folder (on a file system every host sees).
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
    /// ssh hosts, comma-separated (GNU parallel's --sshlogin; `:` is this machine).
    #[arg(long, default_value = ":")]
    pub hosts: String,
    /// Runs at once per host (default: 0 = one per core of the host).
    #[arg(long, default_value_t = 0)]
    pub jobs_per_host: usize,
    /// The cppo binary the hosts run (default: this one).
    #[arg(long, value_name = "PATH")]
    pub cppo: Option<PathBuf>,
}

/// Targets of `cppo sweep emit`.
#[derive(clap::Subcommand, Debug)]
pub enum EmitTarget {
    /// An sbatch job array (one task per run) and a collect job that waits for it.
    Slurm(SlurmArgs),
    /// A GNU parallel command line that runs the sweep over ssh hosts, then collects.
    Parallel(ParallelArgs),
}

/// Subcommands of `cppo sweep`.
#[derive(clap::Subcommand, Debug)]
pub enum SweepCommand {
    /// Resolve a compare file into DIR/plan.json: every run with its content-addressed id.
    Plan(PlanArgs),
    /// Run runs of a plan (finished ones are skipped, interrupted ones resume).
    Run(RunArgs),
    /// Write compare's tables and plots from the finished runs; list missing ones.
    Collect(CollectArgs),
    /// Print or write scripts that run the sweep on a cluster.
    Emit {
        /// Where to run.
        #[command(subcommand)]
        target: EmitTarget,
    },
}

/// Arguments of `cppo sweep`.
#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: SweepCommand,
}

/// Arguments of `cppo eval`.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Checkpoint written by `cppo train` or `cppo compare` (it stores the experiment to
    /// evaluate on; a policy-only model file has none and is refused).
    #[arg(long, value_name = "FILE")]
    pub checkpoint: PathBuf,
    /// Episodes to run.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Evaluation seed (episode seeds are drawn from it; held out from training).
    #[arg(long, default_value_t = 1_000_000)]
    pub seed: u64,
    /// Evaluate only the stochastic policy (sampled actions), into eval.json.
    #[arg(long, conflicts_with = "deterministic")]
    pub stochastic: bool,
    /// Evaluate only the deterministic policy (mean actions).
    #[arg(long)]
    pub deterministic: bool,
    /// Evaluate on another scenario than the one trained on.
    #[arg(long, value_name = "NAME")]
    pub scenario: Option<String>,
    /// Output folder (default: the checkpoint's folder/eval).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// Arguments of `cppo config`.
#[derive(clap::Args, Debug)]
pub struct ConfigArgs {
    /// Print the default experiment with every key documented.
    #[arg(long)]
    pub print_default: bool,
}

/// Arguments of `cppo robustness`.
#[derive(clap::Args, Debug)]
pub struct RobustnessArgs {
    /// Checkpoint to evaluate (repeatable: e.g. one per seed; rows per checkpoint and pooled).
    #[arg(long = "checkpoint", value_name = "FILE", required = true)]
    pub checkpoints: Vec<PathBuf>,
    /// A perturbation sweep KEY=LO:HI:N (N evenly spaced values; repeatable).
    #[arg(long = "sweep", value_name = "KEY=LO:HI:N")]
    pub sweeps: Vec<String>,
    /// Add the default stress set.
    #[arg(long)]
    pub stress: bool,
    /// Evaluate every combination of the sweeps instead of one sweep at a time.
    #[arg(long)]
    pub grid: bool,
    /// Episodes per point and checkpoint.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Evaluation seed (episode seeds are drawn from it; held out from training).
    #[arg(long, default_value_t = 1_000_000)]
    pub seed: u64,
    /// Keep the checkpoint's own `env.perturb` as the base instead of switching it off.
    #[arg(long)]
    pub keep_perturb: bool,
    /// Points evaluated in parallel (default: one per core).
    #[arg(long, default_value_t = 0)]
    pub jobs: usize,
    /// Output folder (default: the first checkpoint's folder/robustness).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Arguments of `cppo export`.
#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// Checkpoint written by `cppo train`.
    #[arg(long, value_name = "FILE")]
    pub checkpoint: PathBuf,
    /// Output format: c, onnx or json; several separated by commas (c,onnx,json).
    #[arg(long, value_name = "FORMAT")]
    pub format: String,
    /// Output folder (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Also write this many rollout observations with the Rust policy's outputs to
    /// test_vectors.csv (0: none).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub test_vectors: usize,
    /// Seed of the rollout episodes (test vectors and the C file's embedded tests).
    #[arg(long, default_value_t = 1_000_000)]
    pub seed: u64,
}

impl Command {
    /// Validates the arguments into the subcommand's request and runs it.
    pub fn run(&self) -> Result<()> {
        match self {
            Command::Simulate(args) => crate::simulate::run(&args.request()?),
            Command::Train(args) => crate::train::train(&args.request()?),
            Command::Compare(args) => crate::compare::compare(&args.request()),
            Command::Sweep(args) => crate::sweep::run(&args.request()?),
            Command::Eval(args) => crate::eval_cmd::run(&args.request()?),
            Command::Config(args) => crate::config_cmd::run(&args.request()),
            Command::Robustness(args) => crate::robustness::run(&args.request()?),
            Command::Export(args) => crate::export::run(&args.request()?),
        }
    }
}

impl TrainArgs {
    /// The `--set` overrides (and `--threads` as `train.threads`), parsed.
    pub fn request(&self) -> Result<TrainRequest> {
        let mut overrides = self
            .set
            .iter()
            .map(|s| parse_override(s))
            .collect::<Result<Vec<_>>>()?;
        if let Some(threads) = self.threads {
            overrides.push(parse_override(&format!("train.threads={threads}"))?);
        }
        Ok(TrainRequest {
            config: self.config.clone(),
            seed: self.seed,
            out: self.out.clone(),
            overrides,
            resume: self.resume.clone(),
            force: self.force,
            quiet: self.quiet,
        })
    }
}

impl CompareArgs {
    /// The output folder resolved (default `compare/<file stem>`).
    pub fn request(&self) -> CompareRequest {
        let out = self.out.clone().unwrap_or_else(|| {
            let stem = self
                .config
                .file_stem()
                .map_or("compare".into(), |s| s.to_string_lossy().into_owned());
            PathBuf::from("compare").join(stem)
        });
        CompareRequest {
            config: self.config.clone(),
            out,
            jobs: self.jobs.unwrap_or(0),
            force: self.force,
            quiet: self.quiet,
        }
    }
}

impl SimulateArgs {
    /// Where the commands come from: `--replay`, or `--init` (parsed) with `--rpm`.
    pub fn request(&self) -> Result<SimulateRequest> {
        let commands = match (&self.replay, &self.init, &self.rpm) {
            (Some(path), None, None) => Commands::Replay(path.clone()),
            (None, Some(init), Some(path)) => Commands::Rpm {
                init: parse_init(init)?,
                rpm: path.clone(),
            },
            _ => bail!("give either --replay IN.csv, or --init X,Y,Z together with --rpm RPMS.csv"),
        };
        Ok(SimulateRequest {
            physics: self.physics,
            ctrl_hz: self.ctrl_hz,
            physics_hz: self.physics_hz,
            commands,
            out: self.out.clone(),
        })
    }
}

impl SweepArgs {
    /// The subcommand's flags checked.
    pub fn request(&self) -> Result<SweepRequest> {
        Ok(match &self.command {
            SweepCommand::Plan(args) => SweepRequest::Plan(args.request()?),
            SweepCommand::Run(args) => SweepRequest::Run(args.request()?),
            SweepCommand::Collect(args) => SweepRequest::Collect(CollectRequest {
                dir: args.dir.clone(),
                partial: args.partial,
            }),
            SweepCommand::Emit { target } => match target {
                EmitTarget::Slurm(args) => SweepRequest::Slurm(args.request()?),
                EmitTarget::Parallel(args) => SweepRequest::Parallel(args.request()?),
            },
        })
    }
}

impl PlanArgs {
    /// The folder resolved (default `sweeps/<file stem>`), `--throughput` checked.
    pub fn request(&self) -> Result<PlanRequest> {
        let out = self.out.clone().unwrap_or_else(|| {
            let stem = self
                .config
                .file_stem()
                .map_or("sweep".into(), |s| s.to_string_lossy().into_owned());
            PathBuf::from("sweeps").join(stem)
        });
        if let Some(t) = self.throughput {
            if !(t.is_finite() && t > 0.0) {
                bail!("--throughput {t}: expected a positive number of env steps per second");
            }
        }
        Ok(PlanRequest {
            config: self.config.clone(),
            out,
            throughput: self.throughput,
            force: self.force,
        })
    }
}

impl RunArgs {
    /// The plan read, `--index` (below the number of runs) or `--shard` checked.
    pub fn request(&self) -> Result<RunRequest> {
        let plan = LoadedPlan::load(&self.dir)?;
        let planned = plan.runs.len();
        let indices: Vec<usize> = match (self.index, &self.shard) {
            (Some(index), _) => {
                if index >= planned {
                    bail!(
                        "--index {index}: the plan has {planned} runs (0 to {})",
                        planned - 1
                    );
                }
                vec![index]
            }
            (None, Some(shard)) => {
                let (index, count) = parse_shard(shard)?;
                (index..planned).step_by(count).collect()
            }
            (None, None) => bail!("sweep run needs --index I or --shard i/N"),
        };
        Ok(RunRequest {
            plan,
            indices,
            jobs: self.jobs,
            quiet: self.quiet,
        })
    }
}

impl SlurmArgs {
    /// The plan read; the folder and binary paths, then the Slurm values checked.
    pub fn request(&self) -> Result<SlurmRequest> {
        let plan = LoadedPlan::load(&self.dir)?;
        let dir = script_path(&plan.dir, "the sweep folder")?;
        let cppo = cppo_binary(&self.cppo)?;
        if self.cpus_per_task == 0 {
            bail!("--cpus-per-task 0: expected at least 1");
        }
        if self.max_parallel == Some(0) {
            bail!("--max-parallel 0: expected at least 1");
        }
        for (flag, value) in [
            ("--time", &self.time),
            ("--partition", &self.partition),
            ("--mem", &self.mem),
        ] {
            if let Some(value) = value {
                check_slurm_value(flag, value)?;
            }
        }
        Ok(SlurmRequest {
            plan,
            dir,
            cppo,
            time: self.time.clone(),
            cpus_per_task: self.cpus_per_task,
            partition: self.partition.clone(),
            mem: self.mem.clone(),
            max_parallel: self.max_parallel,
        })
    }
}

impl ParallelArgs {
    /// The plan read; the folder and binary paths, then `--hosts` checked.
    pub fn request(&self) -> Result<ParallelRequest> {
        let plan = LoadedPlan::load(&self.dir)?;
        let dir = script_path(&plan.dir, "the sweep folder")?;
        let cppo = cppo_binary(&self.cppo)?;
        check_hosts(&self.hosts)?;
        Ok(ParallelRequest {
            plan,
            dir,
            cppo,
            hosts: self.hosts.clone(),
            jobs_per_host: self.jobs_per_host,
        })
    }
}

impl EvalArgs {
    /// `--episodes` and `--scenario` checked, the output folder resolved (default: the
    /// checkpoint's folder/eval).
    pub fn request(&self) -> Result<EvalRequest> {
        if self.episodes == 0 {
            bail!("--episodes 0: must be at least 1");
        }
        let scenario = self.scenario.as_deref().map(parse_scenario).transpose()?;
        let out = self.out.clone().unwrap_or_else(|| {
            self.checkpoint
                .parent()
                .map_or_else(|| PathBuf::from("eval"), |p| p.join("eval"))
        });
        let policies = if self.stochastic {
            Policies::Stochastic
        } else if self.deterministic {
            Policies::Deterministic
        } else {
            Policies::Both
        };
        Ok(EvalRequest {
            checkpoint: self.checkpoint.clone(),
            episodes: self.episodes,
            seed: self.seed,
            policies,
            scenario,
            out,
        })
    }
}

impl ConfigArgs {
    /// What to print.
    pub fn request(&self) -> ConfigRequest {
        if self.print_default {
            ConfigRequest::PrintDefault
        } else {
            ConfigRequest::Usage
        }
    }
}

impl RobustnessArgs {
    /// `--episodes` checked, the sweeps parsed (with the stress set for `--stress`), the
    /// output folder resolved (default: the first checkpoint's folder/robustness).
    pub fn request(&self) -> Result<RobustnessRequest> {
        if self.episodes == 0 {
            bail!("--episodes 0: must be at least 1");
        }
        let mut sweeps = self
            .sweeps
            .iter()
            .map(|s| parse_sweep(s))
            .collect::<Result<Vec<_>>>()?;
        if self.stress {
            for (key, lo, hi, points) in STRESS {
                sweeps.push(parse_sweep(&format!("{key}={lo}:{hi}:{points}"))?);
            }
        }
        if sweeps.is_empty() {
            bail!("nothing to evaluate: give --sweep KEY=LO:HI:N (repeatable) or --stress");
        }
        // clap requires at least one --checkpoint.
        let out = self.out.clone().unwrap_or_else(|| {
            self.checkpoints
                .first()
                .and_then(|c| c.parent())
                .map_or_else(|| PathBuf::from("robustness"), |d| d.join("robustness"))
        });
        Ok(RobustnessRequest {
            checkpoints: self.checkpoints.clone(),
            sweeps,
            grid: self.grid,
            episodes: self.episodes,
            seed: self.seed,
            keep_perturb: self.keep_perturb,
            jobs: self.jobs,
            out,
            quiet: self.quiet,
        })
    }
}

impl ExportArgs {
    /// `--format` parsed.
    pub fn request(&self) -> Result<ExportRequest> {
        Ok(ExportRequest {
            checkpoint: self.checkpoint.clone(),
            formats: parse_formats(&self.format)?,
            out: self.out.clone(),
            test_vectors: self.test_vectors,
            seed: self.seed,
        })
    }
}
