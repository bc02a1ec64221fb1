//! Command-line interface: flags are parsed here and turned into validated configs before any
//! work starts. Every subcommand shares the flag names of the CLI contract in README.md.
use std::fs::{self, OpenOptions};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};

use crate::checkpoint;
use crate::config::{Arch, ConfigBuilder};
use crate::dist::{self, Comm};
use crate::env;
use crate::error::input_error;
use crate::eval::{
    evaluate_observed, Actor, Baseline, EpisodeEnd, EpisodeObserver, NoObserver, ValueUnits,
};
use crate::precision::UpdatePrecision;
use crate::sim::{Model, ObjKind};
use crate::train::{Metrics, Trainer};

/// Recurrent PPO trainer for MuJoCo robots.
#[derive(Debug, Parser)]
#[command(name = "gruppo", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// List the tasks.
    Tasks {
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Print a model's bodies, joints, actuators and sensors.
    Inspect {
        /// MJCF (.xml) or URDF file.
        model: PathBuf,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
        /// How a URDF converts (as `convert` and the `urdf_*` config keys).
        #[command(flatten)]
        conversion: UrdfFlags,
    },
    /// Convert a URDF robot to MJCF (with actuators, floor, free base and IMU).
    Convert(ConvertArgs),
    /// Train a policy.
    Train(TrainArgs),
    /// Evaluate a trained run or a baseline policy.
    Eval(EvalArgs),
    /// Record an exact step-by-step rollout (JSON, CSV or a rerun .rrd replay).
    Rollout(RolloutArgs),
    /// Write a 3D replay of a trained policy's evaluation episodes to a rerun .rrd file.
    Replay(ReplayArgs),
    /// Write a trained actor as one TorchScript or ONNX file (normalizer, network and action
    /// clamp), to run it outside gruppo.
    Export(ExportArgs),
    /// Draw training curves (return, length, losses, entropy, KL, lr) of runs into a PNG.
    Plot {
        /// Run directory (repeat to compare runs in one figure).
        #[arg(long = "run", required = true)]
        runs: Vec<PathBuf>,
        /// Output PNG (default: RUN_DIR/curves.png of the first run, redrawn each time).
        #[arg(short = 'o', long = "out")]
        out: Option<PathBuf>,
        /// Replace an existing file given with -o.
        #[arg(long)]
        force: bool,
    },
    /// Measure throughput of each layer (physics, env, vec-env, policy, collect, train).
    Bench(BenchArgs),
    /// Pin a policy's behaviour in a golden file and check later runs against it.
    Regress {
        #[command(subcommand)]
        action: RegressAction,
    },
}

#[derive(Debug, Args)]
struct RolloutArgs {
    /// Task (taken from the run with --run).
    #[arg(long)]
    task: Option<String>,
    /// Model file instead of the task's built-in one.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Baseline actor.
    #[arg(long, value_enum, conflicts_with_all = ["run", "actions"])]
    policy: Option<Baseline>,
    /// Trained run whose latest checkpoint acts (mean action).
    #[arg(long, conflicts_with = "actions")]
    run: Option<PathBuf>,
    /// File of actions, one per line (JSON array or comma-separated).
    #[arg(long)]
    actions: Option<PathBuf>,
    /// Steps to record (episodes reset and continue).
    #[arg(long)]
    steps: usize,
    /// Reset seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Start exactly at qpos0 with zero velocity.
    #[arg(long)]
    no_reset_noise: bool,
    /// Override one config value (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Output: .json, .csv or .rrd (default: JSON on stdout).
    #[arg(short = 'o', long = "out")]
    out: Option<PathBuf>,
    /// Replace an existing output file.
    #[arg(long)]
    force: bool,
    /// In an .rrd output, also log each observation coordinate as obs/<i>.
    #[arg(long)]
    obs: bool,
}

#[derive(Debug, Args)]
struct BenchArgs {
    /// Task to measure.
    #[arg(long)]
    task: String,
    /// Model file (MJCF or URDF) instead of the task's built-in one.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Envs (default: the task config's num_envs).
    #[arg(long)]
    envs: Option<usize>,
    /// Env worker threads (default: the task config's).
    #[arg(long)]
    threads: Option<usize>,
    /// Length of each timed loop, seconds.
    #[arg(long, default_value_t = 3.0, allow_hyphen_values = true)]
    seconds: f64,
    /// Training iterations for the end-to-end figure.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..))]
    iters: u64,
    /// Override one config value (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Print one JSON line instead of the table.
    #[arg(long)]
    json: bool,
}

fn bench(a: BenchArgs) -> Result<i32> {
    let mut b = ConfigBuilder::for_task(&a.task)?;
    for s in &a.set {
        b = b.set(s)?;
    }
    if let Some(n) = a.envs {
        b = b.set_int_flag("--envs", "num_envs", n as u64)?;
    }
    if let Some(n) = a.threads {
        b = b.set_int_flag("--threads", "threads", n as u64)?;
    }
    let cfg = b.build("bench")?;
    // A week bounds it well inside what a `Duration` holds.
    if !(a.seconds > 0.0 && a.seconds <= 604_800.0) {
        return Err(input_error(format!(
            "--seconds {}: expected a number of seconds in (0, 604800]",
            a.seconds
        )));
    }
    warn_about_precision(&cfg);
    let model = match &a.model {
        Some(p) => Some(Model::load_with(p, &cfg.urdf_options())?),
        None => None,
    };
    let r = crate::bench::run(&cfg, model, a.seconds, a.iters as usize)?;
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        print!("{}", r.table());
    }
    Ok(0)
}

/// Warns where `update_precision = "bf16"` cannot do what it is for.
fn warn_about_precision(cfg: &crate::config::Config) {
    if cfg.update_precision != UpdatePrecision::Bf16 {
        return;
    }
    if cfg.device == crate::config::Device::Cuda {
        eprintln!(
            "warning: update_precision = bf16 sets CPU (oneDNN) products only; on cuda the \
             update multiplies as with f32"
        );
    } else if !crate::precision::cpu_has_bf16() {
        eprintln!(
            "warning: update_precision = bf16 but this CPU has no AVX512-BF16 or AMX, so bf16 \
             products are emulated and no faster (--set update_precision=f32)"
        );
    }
}

#[derive(Debug, Subcommand)]
enum RegressAction {
    /// Record a golden trajectory file.
    Record {
        /// Trained run to pin.
        #[arg(long, conflicts_with_all = ["task", "policy"])]
        run: Option<PathBuf>,
        /// Task for a baseline actor.
        #[arg(long, requires = "policy")]
        task: Option<String>,
        /// Baseline actor.
        #[arg(long, value_enum, requires = "task")]
        policy: Option<Baseline>,
        /// Model file instead of the built-in one.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Episodes (episode k resets with seed + k).
        #[arg(long, default_value_t = 1)]
        episodes: usize,
        /// Steps per episode segment.
        #[arg(long, default_value_t = 200)]
        steps: usize,
        /// Seed of episode 0.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Start exactly at qpos0 with zero velocity.
        #[arg(long)]
        no_reset_noise: bool,
        /// Golden file to write.
        #[arg(short = 'o', long = "out")]
        out: PathBuf,
        /// Replace an existing golden.
        #[arg(long)]
        force: bool,
    },
    /// Re-run each golden's inputs and compare (exit 0 all match, 1 a divergence, 2 a golden
    /// that cannot be checked).
    Check {
        /// Golden files, checked in turn.
        #[arg(required = true)]
        golden: Vec<PathBuf>,
        /// Relative tolerance (default 0).
        #[arg(long, allow_hyphen_values = true)]
        rtol: Option<f64>,
        /// Absolute tolerance (default 1e-9 for physics, 1e-5 for policy actions).
        #[arg(long, allow_hyphen_values = true)]
        atol: Option<f64>,
        /// Rewrite the golden with the re-run.
        #[arg(long)]
        bless: bool,
        /// Print one JSON line per golden (`status`: match, diverge, blessed or error).
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Args)]
struct ConvertArgs {
    /// URDF file.
    urdf: PathBuf,
    /// MJCF file to write.
    #[arg(short = 'o', long = "out")]
    out: PathBuf,
    #[command(flatten)]
    conversion: UrdfFlags,
    /// Name mesh files by absolute path (by default those that share a folder below the root
    /// with the output are named by their path from its folder, so both can move together).
    #[arg(long)]
    absolute_mesh_paths: bool,
    /// Replace an existing output file.
    #[arg(long)]
    force: bool,
}

/// The URDF conversion options `convert` and `inspect` take.
#[derive(Debug, Args)]
struct UrdfFlags {
    /// Resolve package://NAME/... under DIR (repeatable).
    #[arg(long = "package-path", value_name = "NAME=DIR")]
    package_path: Vec<String>,
    /// Actuator for each non-fixed joint: motor (gear = effort limit, ctrl ±1) or position.
    #[arg(long, value_enum, default_value_t = crate::config::UrdfActuator::Motor)]
    actuator: crate::config::UrdfActuator,
    /// Stiffness of position actuators.
    #[arg(long, default_value_t = crate::config::DEFAULT_URDF_KP, allow_hyphen_values = true)]
    kp: f64,
    /// Damping of position actuators, on the joint's velocity (0: none).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    kv: f64,
    /// Let MuJoCo replace a link inertia that no rigid body has (one principal moment above
    /// the sum of the other two) by the mean of its moments.
    #[arg(long)]
    balance_inertia: bool,
    /// Keep each link fixed to its parent as a body of its own (by default, on a robot with a
    /// free base, MuJoCo fuses them into their parents: the same dynamics, faster).
    #[arg(long)]
    keep_fixed_links: bool,
}

impl UrdfFlags {
    /// The options these flags give, once checked.
    fn options(&self) -> Result<crate::urdf::UrdfOptions> {
        if !(self.kp.is_finite() && self.kp > 0.0) {
            return Err(input_error(format!(
                "--kp {}: expected a finite stiffness > 0",
                self.kp
            )));
        }
        if !(self.kv.is_finite() && self.kv >= 0.0) {
            return Err(input_error(format!(
                "--kv {}: expected a finite damping >= 0",
                self.kv
            )));
        }
        Ok(crate::urdf::UrdfOptions {
            package_paths: package_paths(&self.package_path)?,
            actuator: crate::urdf::ActuatorKind::new(self.actuator, self.kp, self.kv),
            balance_inertia: self.balance_inertia,
            keep_fixed_links: self.keep_fixed_links,
            ..Default::default()
        })
    }
}

/// Parses `--package-path NAME=DIR` values.
fn package_paths(raw: &[String]) -> Result<Vec<(String, PathBuf)>> {
    raw.iter()
        .map(|s| {
            s.split_once('=')
                .map(|(n, d)| (n.to_string(), PathBuf::from(d)))
                .ok_or_else(|| input_error(format!("--package-path '{s}': expected NAME=DIR")))
        })
        .collect()
}

fn convert(a: ConvertArgs) -> Result<i32> {
    let opts = a.conversion.options()?;
    let same = |p: &Path| fs::canonicalize(p).ok();
    if a.out.exists() && same(&a.out) == same(&a.urdf) {
        return Err(input_error(format!(
            "{}: -o names the input URDF; give the MJCF another name",
            a.out.display()
        )));
    }
    refuse_existing(&a.out, a.force)?;
    let out_dir = match a.out.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let out_dir = fs::canonicalize(out_dir).map_err(|e| {
        input_error(format!(
            "{}: cannot use the output folder {}: {e}",
            a.out.display(),
            out_dir.display()
        ))
    })?;
    let conv = crate::urdf::convert_file(&a.urdf, &opts)?;
    for note in &conv.notes {
        eprintln!("{note}");
    }
    // Compile it once so that a broken result is reported here, not at training time. It
    // compiles in memory, so with the absolute mesh paths; the file differs only in them.
    let source = a.urdf.display().to_string();
    let (compiled, repairs) = Model::compile_conversion_apart(&source, &conv)?;
    let notes = std::iter::once(compiled.fused_note(&conv)).chain(repairs.notes(&source));
    for note in notes.flatten() {
        eprintln!("{note}");
    }
    let mjcf = if a.absolute_mesh_paths {
        conv.mjcf
    } else {
        let relative = crate::urdf::UrdfOptions {
            mesh_paths_from: Some(out_dir),
            ..opts
        };
        crate::urdf::convert_file(&a.urdf, &relative)?.mjcf
    };
    let mjcf = repairs.apply(&mjcf);
    crate::output::write_whole(&a.out, mjcf.as_bytes())?;
    eprintln!("wrote {}", a.out.display());
    Ok(0)
}

#[derive(Debug, Args)]
struct TrainArgs {
    /// Task to train (see `gruppo tasks`); taken from the run when resuming.
    #[arg(long)]
    task: Option<String>,
    /// TOML file whose keys override the task's built-in config.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override one config value (repeatable), e.g. --set lr=1e-3.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Policy network: gru or mlp.
    #[arg(long, value_enum)]
    arch: Option<Arch>,
    /// Total env steps.
    #[arg(long)]
    steps: Option<u64>,
    /// Run seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Number of parallel envs.
    #[arg(long)]
    envs: Option<usize>,
    /// Env worker threads.
    #[arg(long)]
    threads: Option<usize>,
    /// Device for the policy and the update (default: the config's, `cpu`).
    #[arg(long, value_enum)]
    device: Option<crate::config::Device>,
    /// Model file to use instead of the task's built-in one.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Run directory to write.
    #[arg(short = 'o', long = "out", value_name = "RUN_DIR")]
    out: PathBuf,
    /// Continue the run in RUN_DIR from its latest checkpoint.
    #[arg(long, conflicts_with = "force")]
    resume: bool,
    /// Replace an existing run in RUN_DIR.
    #[arg(long)]
    force: bool,
    /// Every K iterations, log a deterministic replay of the policy into train.rrd.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    replay_every: Option<u64>,
    /// Step limit of each training replay (default: the task's episode limit).
    #[arg(long, value_name = "N", requires = "replay_every",
          value_parser = clap::value_parser!(u32).range(1..))]
    replay_steps: Option<u32>,
    /// Do not write train.rrd.
    #[arg(long, conflicts_with = "replay_every")]
    no_rrd: bool,
}

#[derive(Debug, Args)]
struct ReplayArgs {
    /// Trained run directory.
    #[arg(long)]
    run: PathBuf,
    /// Checkpoint: its folder, or its name in the run, `step_N` (default: the run's latest).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Number of episodes; episode k uses seed S + k, as `eval` does.
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Seed of episode 0.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Step limit per episode (default: the task's episode limit).
    #[arg(long)]
    steps: Option<u32>,
    /// Also log each observation coordinate as obs/<i>.
    #[arg(long)]
    obs: bool,
    /// Override one config value of the run (repeatable), as `eval --set` does: a fixed
    /// command, say.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Model file to use instead of the one the run trained on.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Output file (default: RUN_DIR/replay-<checkpoint>-seed<S>.rrd).
    #[arg(short = 'o', long = "out")]
    out: Option<PathBuf>,
    /// Replace the output file if it exists.
    #[arg(long)]
    force: bool,
    /// Open the written file in the rerun viewer (`rerun` must be on PATH).
    #[arg(long)]
    spawn: bool,
}

#[derive(Debug, Args)]
struct ExportArgs {
    /// Trained run directory.
    #[arg(long)]
    run: PathBuf,
    /// Checkpoint: its folder, or its name in the run, `step_N` (default: the run's latest).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// File format.
    #[arg(long, value_enum, default_value_t = crate::export::Format::Torchscript)]
    format: crate::export::Format,
    /// Output file (default: RUN_DIR/policy-<checkpoint>.pt, or .onnx); its metadata goes
    /// beside it, with the extension .json.
    #[arg(short = 'o', long = "out")]
    out: Option<PathBuf>,
    /// Replace the output files if they exist.
    #[arg(long)]
    force: bool,
}

#[derive(Debug, Args)]
struct EvalArgs {
    /// Trained run directory.
    #[arg(long, conflicts_with_all = ["task", "policy"])]
    run: Option<PathBuf>,
    /// Checkpoint: its folder, or its name in the run, `step_N` (default: the run's latest).
    #[arg(long, requires = "run")]
    checkpoint: Option<PathBuf>,
    /// Task for a baseline policy.
    #[arg(long, requires = "policy")]
    task: Option<String>,
    /// Baseline actor: zero or random.
    #[arg(long, value_enum, requires = "task")]
    policy: Option<Baseline>,
    /// Number of episodes.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seed of episode 0; episode k uses seed + k.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Sample actions instead of taking the mean.
    #[arg(long)]
    stochastic: bool,
    /// Override one config value of the run (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Model file to use instead of the task's built-in one.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Print one JSON line (the default output is the same JSON).
    #[arg(long)]
    json: bool,
}

/// Signal that ended a training run (0 = none).
static SIGNAL: AtomicUsize = AtomicUsize::new(0);

/// Parses the command line and runs it; returns the process exit code on success paths that
/// still need one (130/143 after a signal).
pub fn run(cli: Cli) -> Result<i32> {
    // `train` handles these signals itself: it finishes the iteration and checkpoints.
    if !matches!(cli.command, Command::Train(_)) {
        crate::output::clean_up_on_signals()?;
    }
    match cli.command {
        Command::Tasks { json } => tasks(json),
        Command::Inspect {
            model,
            json,
            conversion,
        } => inspect(&model, json, &conversion.options()?),
        Command::Convert(a) => convert(a),
        Command::Train(a) => train(a),
        Command::Eval(a) => eval(a),
        Command::Rollout(a) => rollout(a),
        Command::Replay(a) => replay(a),
        Command::Export(a) => export(a),
        Command::Plot { runs, out, force } => {
            // The default file is the run's own figure, drawn from its metrics.jsonl, so
            // redrawing it loses nothing; a file named with -o may be anything.
            let out = match out {
                Some(out) => {
                    refuse_existing(&out, force)?;
                    out
                }
                None => runs[0].join("curves.png"),
            };
            crate::plot::plot_runs(&runs, &out)?;
            eprintln!("wrote {}", out.display());
            Ok(0)
        }
        Command::Bench(a) => bench(a),
        Command::Regress { action } => regress(action),
    }
}

fn tasks(json: bool) -> Result<i32> {
    let all = env::all_tasks();
    if json {
        let v: Vec<_> = all
            .iter()
            .map(|t| {
                let s = t.spec();
                serde_json::json!({
                    "name": s.name, "description": s.description, "obs_dim": s.obs_dim,
                    "act_dim": s.act_dim, "max_steps": s.max_steps,
                })
            })
            .collect();
        println!("{}", serde_json::to_string(&v)?);
    } else {
        let width = all.iter().map(|t| t.spec().name.len()).max().unwrap_or(0);
        for t in all {
            let s = t.spec();
            println!(
                "{:<width$}  obs {:>3}  act {:>2}  {}",
                s.name, s.obs_dim, s.act_dim, s.description
            );
        }
    }
    Ok(0)
}

fn inspect(path: &Path, json: bool, urdf: &crate::urdf::UrdfOptions) -> Result<i32> {
    let m = Model::load_with(path, urdf)?;
    let lists = [
        ("bodies", ObjKind::Body),
        ("joints", ObjKind::Joint),
        ("actuators", ObjKind::Actuator),
        ("sensors", ObjKind::Sensor),
        ("keyframes", ObjKind::Key),
    ];
    // What the quadruped's fall check measures heights from.
    let geoms = m.geoms();
    let ground: Vec<&str> = m
        .ground_geoms()
        .into_iter()
        .map(|g| geoms[g].name.as_str())
        .collect();
    if json {
        let mut obj = serde_json::json!({
            "model": m.source, "nbody": m.nbody(), "njnt": m.njnt(), "nq": m.nq(),
            "nv": m.nv(), "nu": m.nu(), "nsensor": m.nsensor(),
        });
        for (key, kind) in lists {
            obj[key] = serde_json::json!(m.names(kind));
        }
        obj["ground"] = serde_json::json!(ground);
        obj["mass_kg"] = serde_json::json!(m.total_mass());
        println!("{}", serde_json::to_string(&obj)?);
    } else {
        println!(
            "{}: nbody {} njnt {} nq {} nv {} nu {} nsensor {}",
            m.source,
            m.nbody(),
            m.njnt(),
            m.nq(),
            m.nv(),
            m.nu(),
            m.nsensor()
        );
        for (key, kind) in lists {
            println!("{key}: {}", m.names(kind).join(", "));
        }
        println!("ground: {}", ground.join(", "));
        println!("mass: {:.3} kg", m.total_mass());
    }
    Ok(0)
}

/// Files that mark a folder as a gruppo run.
const RUN_MARKERS: [&str; 3] = ["config.toml", "metrics.jsonl", "checkpoints"];

fn is_run_dir(dir: &Path) -> bool {
    RUN_MARKERS.iter().any(|m| dir.join(m).exists())
}

/// The file in a run directory that a training process holds locked while it runs.
const LOCK_FILE: &str = "train.lock";

/// A training process's exclusive hold on its run directory. The kernel drops the `flock`
/// when the process ends, however it ends, so a killed run leaves nothing to clean up.
struct RunLock {
    _file: fs::File,
}

/// Locks `dir` for this process, or names the process that holds it.
fn lock_run_dir(dir: &Path) -> Result<RunLock> {
    use std::os::fd::AsRawFd;
    let path = dir.join(LOCK_FILE);
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    // SAFETY: `flock` on a file descriptor that `file` owns and keeps open.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let e = std::io::Error::last_os_error();
        if e.raw_os_error() != Some(libc::EWOULDBLOCK) {
            // Some network file systems have no locks; training there is still wanted.
            eprintln!(
                "warning: cannot lock {} ({e}); a second train into this run would not be \
                 refused",
                path.display()
            );
            return Ok(RunLock { _file: file });
        }
        let pid = fs::read_to_string(&path).unwrap_or_default();
        return Err(input_error(format!(
            "{}: another gruppo (pid {}) is training in this run; wait for it or stop it \
             first",
            dir.display(),
            pid.trim()
        )));
    }
    file.set_len(0)?;
    write!(file, "{}", std::process::id())?;
    Ok(RunLock { _file: file })
}

/// Readies the directory of a new run and locks it (held until the returned lock drops).
fn prepare_run_dir(dir: &Path, force: bool) -> Result<RunLock> {
    // A lock file alone is what a run killed before writing anything leaves behind.
    let nonempty =
        dir.is_dir() && fs::read_dir(dir)?.any(|e| e.is_ok_and(|e| e.file_name() != LOCK_FILE));
    if dir.exists() && !dir.is_dir() {
        return Err(input_error(format!(
            "{}: exists and is not a directory",
            dir.display()
        )));
    }
    if nonempty {
        if !is_run_dir(dir) {
            return Err(input_error(format!(
                "{}: directory is not empty and is not a gruppo run; refusing to write into it",
                dir.display()
            )));
        }
        if !force {
            return Err(input_error(format!(
                "{}: already holds a run; pass --resume to continue it or --force to replace it",
                dir.display()
            )));
        }
        // Never replace a run that is still training.
        drop(lock_run_dir(dir)?);
        fs::remove_dir_all(dir).with_context(|| format!("removing {}", dir.display()))?;
    }
    fs::create_dir_all(dir).map_err(|e| {
        use std::io::ErrorKind::*;
        let msg = format!("{}: cannot create the run folder: {e}", dir.display());
        // A path that cannot hold a folder is the user's to fix; a full disk is not.
        match e.kind() {
            NotFound | NotADirectory | PermissionDenied | ReadOnlyFilesystem => input_error(msg),
            _ => anyhow::anyhow!(msg),
        }
    })?;
    lock_run_dir(dir)
}

/// Keeps the metrics lines up to `global_step`, so that a resumed run continues one curve.
fn truncate_metrics(file: &Path, global_step: u64) -> Result<()> {
    let Ok(text) = fs::read_to_string(file) else {
        return Ok(());
    };
    let kept: String = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v["global_step"].as_u64())
                .is_some_and(|s| s <= global_step)
        })
        .map(|l| format!("{l}\n"))
        .collect();
    crate::output::write_whole(file, kept.as_bytes())
}

fn train(a: TrainArgs) -> Result<i32> {
    let comm: Rc<dyn Comm> = dist::world()?.into();
    if comm.size() == 1 {
        return train_on(a, comm);
    }
    // A rank that fails cannot leave the others waiting in a collective: end the whole job.
    // That includes a panic, which would otherwise unwind into MPI_Finalize and wait there
    // for ranks that wait for it (its message is already on stderr).
    let outcome =
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| train_on(a, comm.clone())));
    match outcome {
        Ok(Ok(code)) => Ok(code),
        Ok(Err(e)) => {
            eprintln!("error: rank {}: {e:#}", comm.rank());
            comm.abort(crate::error::exit_code(&e))
        }
        Err(_) => {
            eprintln!("error: rank {} panicked; ending the MPI job", comm.rank());
            comm.abort(101)
        }
    }
}

fn train_on(a: TrainArgs, comm: Rc<dyn Comm>) -> Result<i32> {
    let root = comm.rank() == 0;
    let run = a.out.clone();
    let config_file = run.join("config.toml");
    let mut builder = if a.resume {
        ConfigBuilder::from_file(&config_file)?
    } else {
        let task = a
            .task
            .as_deref()
            .ok_or_else(|| input_error("train: --task is required (see `gruppo tasks`)"))?;
        ConfigBuilder::for_task(task)?
    };
    if let Some(f) = &a.config {
        builder = builder.merge_file(f)?;
    }
    for s in &a.set {
        builder = builder.set(s)?;
    }
    if let Some(arch) = a.arch {
        builder = builder.set_value("arch", if arch == Arch::Gru { "gru" } else { "mlp" });
    }
    if let Some(v) = a.steps {
        builder = builder.set_int_flag("--steps", "total_steps", v)?;
    }
    if let Some(v) = a.seed {
        builder = builder.set_int_flag("--seed", "seed", v)?;
    }
    if let Some(v) = a.envs {
        builder = builder.set_int_flag("--envs", "num_envs", v as u64)?;
    }
    if let Some(v) = a.threads {
        builder = builder.set_int_flag("--threads", "threads", v as u64)?;
    }
    if let Some(d) = a.device {
        let name = if d == crate::config::Device::Cuda {
            "cuda"
        } else {
            "cpu"
        };
        builder = builder.set_value("device", name);
    }
    let cfg = builder.build("config")?.with_absolute_package_paths();
    if a.resume {
        let saved = ConfigBuilder::from_file(&config_file)?.build("config")?;
        let changed = cfg.check_resume_of(&saved, &config_file.display().to_string())?;
        if root && !changed.is_empty() {
            eprintln!(
                "note: resuming with changed settings ({}); the curve no longer continues \
                 the run's own",
                changed.join(", ")
            );
        }
    }
    if cfg.overlap && comm.size() > 1 {
        return Err(input_error(
            "overlap = true runs in one process; under MPI pass --threads 1 --set overlap=false",
        ));
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if root && cfg.threads > cores {
        eprintln!(
            "warning: threads = {} but this machine has {cores} core(s); the threads will \
             compete (pass --threads {cores}{})",
            cfg.threads,
            if cfg.overlap && cores < 2 {
                " --set overlap=false"
            } else {
                ""
            }
        );
    }
    if cfg.device == crate::config::Device::Cuda && !tch::Cuda::is_available() {
        return Err(input_error(
            "device = cuda: no CUDA GPU is available (or this gruppo links the CPU-only \
             libtorch; see README, GPU)",
        ));
    }
    if root {
        warn_about_precision(&cfg);
    }
    if let (true, Some(t)) = (a.resume, &a.task) {
        if *t != cfg.task {
            return Err(input_error(format!(
                "--task {t} does not match the run's task '{}'",
                cfg.task
            )));
        }
    }
    let task = env::task_with(&cfg.task, cfg.task_params())?;
    // A resumed run is locked before its checkpoint is read; a new one once all is validated.
    let resumed_lock = match (root, a.resume) {
        (true, true) if !is_run_dir(&run) => {
            return Err(input_error(format!(
                "{}: --resume needs an existing run directory",
                run.display()
            )))
        }
        (true, true) => Some(lock_run_dir(&run)?),
        _ => None,
    };
    let model = match &a.model {
        Some(p) => Some(Model::load_with(p, &cfg.urdf_options())?),
        // A resumed run keeps the model it trained on.
        None if a.resume && is_run_dir(&run) => {
            let ckpt = checkpoint::latest(&run)?;
            checkpoint::recorded_model(&ckpt, &checkpoint::load_state(&ckpt)?, &cfg)?
        }
        None => None,
    };
    if let Some(m) = &model {
        env::check_model(task.as_ref(), m)?;
    }
    if root {
        let urdf = model
            .as_ref()
            .is_some_and(|m| crate::sim::is_urdf_file(Path::new(&m.source)));
        if let Some(note) = unused_urdf_keys(&cfg, urdf) {
            eprintln!("note: {note}");
        }
    }
    let built_in;
    let trained_on = match &model {
        Some(m) => m,
        None => {
            built_in = env::default_model(task.as_ref())?;
            &built_in
        }
    };
    let ranks_here = crate::dist::ranks_on_this_machine(&*comm);
    crate::train::check_memory(&cfg, task.spec(), trained_on, ranks_here)?;
    // Everything is validated; only now touch the run directory (rank 0 alone writes it).
    let _lock = if a.resume {
        resumed_lock
    } else if root {
        Some(prepare_run_dir(&run, a.force)?)
    } else {
        None
    };
    if !root && a.resume && !is_run_dir(&run) {
        return Err(input_error(format!(
            "{}: not visible on rank {}; resuming under MPI needs the run directory on a \
             file system all ranks share",
            run.display(),
            comm.rank()
        )));
    }
    let metrics_file = run.join("metrics.jsonl");
    let mut trainer = if a.resume {
        let ckpt = checkpoint::latest(&run)?;
        let t = Trainer::resume_with_comm(cfg.clone(), model, &ckpt, comm.clone())?;
        if t.global_step >= cfg.total_steps {
            // A finished run resumes to nothing (so scripts may resume until done); a target
            // the run has already passed is a mistake.
            if a.steps.is_some_and(|s| s < t.global_step) {
                return Err(input_error(format!(
                    "{}: the run is at step {} already; pass a --steps above it to train on",
                    run.display(),
                    t.global_step
                )));
            }
            if root {
                eprintln!(
                    "{}: the run is at step {}, total_steps {}: nothing to train (pass a \
                     larger --steps to go on)",
                    run.display(),
                    t.global_step,
                    cfg.total_steps
                );
            }
            return Ok(0);
        }
        if root {
            truncate_metrics(&metrics_file, t.global_step)?;
            eprintln!(
                "resuming {} from {} (step {})",
                run.display(),
                ckpt.display(),
                t.global_step
            );
        }
        t
    } else {
        Trainer::with_comm(cfg.clone(), model, comm.clone())?
    };
    if comm.size() > 1 {
        trainer.check_params_in_sync()?;
        if root {
            eprintln!(
                "training on {} MPI ranks, {} envs each ({} env steps per iteration)",
                comm.size(),
                cfg.num_envs,
                trainer.steps_per_iter()
            );
        }
    }
    // A length asked for on the command line is rounded up to whole iterations; say so.
    let per_iter = trainer.steps_per_iter();
    if root && a.steps.is_some() && cfg.total_steps % per_iter != 0 {
        eprintln!(
            "note: --steps {} is not a multiple of the {per_iter} env steps of an iteration; \
             training runs to step {}",
            cfg.total_steps,
            cfg.total_steps.div_ceil(per_iter) * per_iter
        );
    }
    let mut metrics_out = if root {
        crate::output::write_whole(&config_file, cfg.to_toml().as_bytes())?;
        Some(
            OpenOptions::new()
                .create(true)
                .append(true)
                .open(&metrics_file)
                .with_context(|| format!("opening {}", metrics_file.display()))?,
        )
    } else {
        None
    };
    for (sig, code) in [
        (signal_hook::consts::SIGINT, 130),
        (signal_hook::consts::SIGTERM, 143),
    ] {
        // SAFETY: the handler only swaps an atomic and may call `_exit`, both
        // async-signal-safe.
        // A second signal exits at once (the latest checkpoint on disk is always complete).
        unsafe {
            signal_hook::low_level::register(sig, move || {
                if SIGNAL.swap(code, Ordering::SeqCst) != 0 {
                    signal_hook::low_level::exit(code as i32);
                }
            })
        }?;
    }
    let rrd = if a.no_rrd || !root {
        None
    } else {
        Some(open_train_rrd(
            &run,
            &cfg,
            trainer.global_step,
            a.model.as_deref(),
        )?)
    };
    let bar = if root {
        progress_bar(cfg.total_steps, trainer.global_step, "steps")
    } else {
        None
    };
    let log_every = (cfg.total_steps.div_ceil(trainer.steps_per_iter()) / 20).max(1);
    let mut last: Option<Metrics> = None;
    let mut last_return: Option<f64> = None;
    let mut replays: Vec<(u64, u64)> = Vec::new();
    while !trainer.done() {
        let m = trainer.iterate()?;
        if let Some(out) = &mut metrics_out {
            writeln!(out, "{}", serde_json::to_string(&m)?)?;
            out.flush()?;
        }
        if let Some(rec) = &rrd {
            rec.log_metrics(m.global_step, &m)?;
            if a.replay_every.is_some_and(|k| m.iteration % k == 0) {
                let prefix = format!("replays/iter_{}", m.iteration);
                let mut observer =
                    crate::rrd::ReplayRecorder::training(rec, &prefix, m.global_step);
                trainer.replay(a.replay_steps, &mut observer)?;
                replays.push((m.iteration, m.global_step));
                // Sent again with each replay, so that a file cut short has a layout too.
                rec.send_training_layout(&replays, observer.eye())?;
            }
        }
        last_return = m.episode_return_mean.or(last_return);
        let ret = last_return.map_or("-".to_string(), |r| format!("{r:.1}"));
        match &bar {
            Some(b) => {
                b.set_position(m.global_step.min(cfg.total_steps));
                b.set_message(format!(
                    "return {ret}  sps {:.0}",
                    m.global_step as f64 / m.wall_s
                ));
            }
            None if root && m.iteration % log_every == 0 => {
                let sps = m.global_step as f64 / m.wall_s;
                let left = cfg.total_steps.saturating_sub(m.global_step) as f64 / sps;
                let eta = if left > 0.0 && left.is_finite() {
                    // Rounded up: "0 seconds" to go read as done.
                    let d = std::time::Duration::from_secs(left.ceil() as u64);
                    format!("  eta {}", indicatif::HumanDuration(d))
                } else {
                    String::new()
                };
                eprintln!(
                    "step {:>9}  return {:>8}  sps {sps:>6.0}  wall {:>6.1}s{eta}",
                    m.global_step, ret, m.wall_s
                )
            }
            None => {}
        }
        // Every rank must agree on stopping here, whichever of them got the signal.
        let mut signal_max = [SIGNAL.load(Ordering::SeqCst) as f64];
        comm.allreduce_max(&mut signal_max);
        let signal = signal_max[0] as i64;
        last = Some(m);
        if signal != 0 && trainer.in_flight() {
            // Learn the rollout already collected first, so that the checkpoint holds it.
            trainer.drain();
            continue;
        }
        if trainer.iteration % cfg.checkpoint_every as u64 == 0 || trainer.done() || signal != 0 {
            trainer.save_checkpoint(&run)?;
        }
        if signal != 0 {
            if let Some(b) = &bar {
                b.abandon();
            }
            if root {
                eprintln!(
                    "interrupted at step {}; checkpoint saved, continue with --resume",
                    trainer.global_step
                );
            }
            return Ok(signal as i32);
        }
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    if let Some(rec) = &rrd {
        rec.finish()?;
    }
    if comm.size() > 1 {
        trainer.check_params_in_sync()?;
        // One write per line: `eprintln!` writes the pieces of its format one by one, and
        // mpirun merges the ranks' stderr, so their lines could interleave mid-line.
        let line = format!(
            "rank {}/{}: final parameter hash {:016x}\n",
            comm.rank(),
            comm.size(),
            trainer.params_hash()
        );
        let _ = std::io::stderr().write_all(line.as_bytes());
    }
    if let (Some(m), true) = (last, root) {
        eprintln!(
            "trained {} to step {} in {:.1}s; latest training episode return {}",
            cfg.task,
            m.global_step,
            m.wall_s,
            last_return.map_or("-".to_string(), |r| format!("{r:.1}"))
        );
    }
    Ok(0)
}

/// Opens the run's training recording: `train.rrd`, or on a resume a new segment
/// `train-from-<step>.rrd` with the same recording id, so that the viewer shows both as one.
fn open_train_rrd(
    run: &Path,
    cfg: &crate::config::Config,
    step: u64,
    model: Option<&Path>,
) -> Result<crate::rrd::Recording> {
    let path = if step == 0 {
        run.join("train.rrd")
    } else {
        run.join(format!("train-from-{step}.rrd"))
    };
    let what = crate::rrd::Provenance {
        task: cfg.task.clone(),
        model: model.map_or("built-in".into(), |p| p.display().to_string()),
        seed: cfg.seed,
        checkpoint: None,
    };
    let id = fs::canonicalize(run).unwrap_or_else(|_| run.to_path_buf());
    crate::rrd::create_with_id(
        &path,
        &format!("train {}", run.display()),
        &crate::sim::sha256_hex(id.display().to_string().as_bytes()),
        &what,
    )
}

fn replay(a: ReplayArgs) -> Result<i32> {
    if a.episodes == 0 {
        return Err(input_error("--episodes must be at least 1"));
    }
    if a.steps == Some(0) {
        return Err(input_error("--steps must be at least 1"));
    }
    let loaded =
        checkpoint::load_run_policy(&a.run, a.checkpoint.as_deref(), &a.set, a.model.as_deref())?;
    let task = env::task_with(&loaded.config.task, loaded.config.task_params())?;
    let ckpt = loaded.checkpoint.clone();
    let ckpt_name = ckpt
        .file_name()
        .map_or("checkpoint".into(), |n| n.to_string_lossy().to_string());
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| a.run.join(format!("replay-{ckpt_name}-seed{}.rrd", a.seed)));
    refuse_existing(&out, a.force)?;
    // Every episode runs at once, and the recording lays out each one first.
    crate::vec_env::ensure_envs_fit(a.episodes, &loaded.model)?;
    let what = crate::rrd::Provenance {
        task: loaded.config.task.clone(),
        model: loaded.model.source.clone(),
        seed: a.seed,
        checkpoint: Some(ckpt.display().to_string()),
    };
    let rec = crate::rrd::create(&out, &format!("replay {}", a.run.display()), &what)?;
    let actor = Actor::Policy {
        policy: &loaded.policy,
        normalizer: &loaded.normalizer,
        stochastic: false,
        units: ValueUnits::of(&loaded.config),
    };
    let mut recorder = crate::rrd::ReplayRecorder::following(&rec, a.obs);
    let report = evaluate_observed(
        task,
        &loaded.model,
        &actor,
        a.episodes,
        a.seed,
        a.steps,
        &mut EpisodeProgress::new(&mut recorder, a.episodes),
    )?;
    recorder.send_layout()?;
    rec.finish()?;
    eprintln!(
        "wrote {} ({} episode{}, mean return {:.1})",
        out.display(),
        report.episodes,
        if report.episodes == 1 { "" } else { "s" },
        report.mean_return
    );
    if a.spawn {
        spawn_viewer(&out)?;
    }
    Ok(0)
}

fn export(a: ExportArgs) -> Result<i32> {
    let mut loaded = checkpoint::load_run_policy(&a.run, a.checkpoint.as_deref(), &[], None)?;
    let task = env::task_with(&loaded.config.task, loaded.config.task_params())?;
    let ckpt_name = loaded
        .checkpoint
        .file_name()
        .map_or("checkpoint".into(), |n| n.to_string_lossy().to_string());
    let out = a.out.clone().unwrap_or_else(|| {
        let ext = a.format.extension();
        a.run.join(format!("policy-{ckpt_name}.{ext}"))
    });
    let meta_out = crate::export::meta_path(&out);
    refuse_existing(&out, a.force)?;
    refuse_existing(&meta_out, a.force)?;
    let meta = crate::export::export(&mut loaded, task.as_ref(), &out, a.format)?;
    let (d, h, act) = (meta.obs_dim, meta.state_size, meta.act_dim);
    let interface = match a.format {
        crate::export::Format::Torchscript => format!(
            "forward(obs [B, {d}] f32, state [B, {h}]) -> [B, {act} + {h}] f64, the action then \
             the next state"
        ),
        crate::export::Format::Onnx if h > 0 => format!(
            "inputs obs [B, {d}] f32, state [B, {h}] f32; outputs action [B, {act}] f64, \
             next_state [B, {h}] f32"
        ),
        crate::export::Format::Onnx => {
            format!("input obs [B, {d}] f32; output action [B, {act}] f64")
        }
    };
    eprintln!(
        "wrote {} and {}: {interface}; checked against the policy over {} steps (largest \
         action difference {:.1e})",
        out.display(),
        meta_out.display(),
        meta.checked_steps,
        meta.max_action_difference
    );
    Ok(0)
}

/// Refuses to replace an existing output file unless asked to, and a folder always.
fn refuse_existing(out: &Path, force: bool) -> Result<()> {
    if out.is_dir() {
        return Err(input_error(format!(
            "{}: is a folder; expected the name of an output file",
            out.display()
        )));
    }
    if out.exists() && !force {
        return Err(input_error(format!(
            "{}: already exists; pass --force to replace it",
            out.display()
        )));
    }
    Ok(())
}

fn spawn_viewer(file: &Path) -> Result<()> {
    std::process::Command::new("rerun")
        .arg(file)
        .spawn()
        .map_err(|e| {
            input_error(format!(
                "--spawn: cannot start the rerun viewer ({e}); install it with \
                 `pip install rerun-sdk==0.36.3` or open {} by hand",
                file.display()
            ))
        })?;
    Ok(())
}

/// A progress bar on stderr counting `unit`, or none when stderr is not a terminal.
fn progress_bar(total: u64, pos: u64, unit: &str) -> Option<indicatif::ProgressBar> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let b = indicatif::ProgressBar::new(total);
    b.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{bar:30}} {{pos}}/{{len}} {unit}  {{msg}}  [{{elapsed}}, eta {{eta}}]"
        ))
        .expect("valid template"),
    );
    b.set_position(pos);
    Some(b)
}

/// An evaluation's observer that also counts finished episodes on a progress bar.
struct EpisodeProgress<'a> {
    inner: &'a mut dyn EpisodeObserver,
    bar: Option<indicatif::ProgressBar>,
}

impl<'a> EpisodeProgress<'a> {
    fn new(inner: &'a mut dyn EpisodeObserver, episodes: usize) -> Self {
        let bar = progress_bar(episodes as u64, 0, "episodes");
        Self { inner, bar }
    }
}

impl Drop for EpisodeProgress<'_> {
    fn drop(&mut self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

impl EpisodeObserver for EpisodeProgress<'_> {
    fn begin(&mut self, k: usize, seed: Option<u64>, env: &env::Env, obs: &[f32]) -> Result<()> {
        self.inner.begin(k, seed, env, obs)
    }
    fn step(
        &mut self,
        k: usize,
        env: &env::Env,
        action: &[f32],
        obs: &[f32],
        step: &env::Step,
    ) -> Result<()> {
        self.inner.step(k, env, action, obs, step)
    }
    fn end(&mut self, k: usize, ret: f64, length: u32, how: EpisodeEnd) -> Result<()> {
        if let Some(b) = &self.bar {
            b.inc(1);
        }
        self.inner.end(k, ret, length, how)
    }
    fn value(&mut self, k: usize, value: f64, gamma: f64) -> Result<()> {
        self.inner.value(k, value, gamma)
    }
}

fn eval(a: EvalArgs) -> Result<i32> {
    if a.episodes == 0 {
        return Err(input_error("--episodes must be at least 1"));
    }
    let run_eval = |task, model: &Model, actor: &Actor| {
        let mut none = NoObserver;
        let mut progress = EpisodeProgress::new(&mut none, a.episodes);
        evaluate_observed(task, model, actor, a.episodes, a.seed, None, &mut progress)
    };
    let report = match (&a.run, &a.task, a.policy) {
        (Some(run), _, _) => {
            let loaded = checkpoint::load_run_policy(
                run,
                a.checkpoint.as_deref(),
                &a.set,
                a.model.as_deref(),
            )?;
            let task = env::task_with(&loaded.config.task, loaded.config.task_params())?;
            let model = loaded.model.clone();
            let actor = Actor::Policy {
                policy: &loaded.policy,
                normalizer: &loaded.normalizer,
                stochastic: a.stochastic,
                units: ValueUnits::of(&loaded.config),
            };
            run_eval(task, &model, &actor)?
        }
        (None, Some(t), Some(p)) => {
            let mut builder = ConfigBuilder::for_task(t)?;
            for s in &a.set {
                builder = builder.set(s)?;
            }
            let cfg = builder.build("--set")?;
            let task = env::task_with(t, cfg.task_params())?;
            let model = load_model(&task, a.model.as_deref(), &cfg)?;
            run_eval(task, &model, &Actor::Baseline(p))?
        }
        _ => {
            return Err(input_error(
                "eval: give --run RUN_DIR, or --task T with --policy zero|random",
            ))
        }
    };
    println!("{}", serde_json::to_string(&report)?);
    Ok(0)
}

/// Which set `urdf_*` config keys this run ignores, and why (`None`: all take effect).
fn unused_urdf_keys(cfg: &crate::config::Config, model_is_urdf: bool) -> Option<String> {
    use crate::config::{UrdfActuator, DEFAULT_URDF_KP};
    let servo = cfg.urdf_actuator == UrdfActuator::Position;
    let gains: Vec<&str> = [
        ("urdf_kp", cfg.urdf_kp != DEFAULT_URDF_KP),
        ("urdf_kv", cfg.urdf_kv != 0.0),
    ]
    .iter()
    .filter_map(|&(k, set)| set.then_some(k))
    .collect();
    if !model_is_urdf {
        let mut set = gains;
        if servo {
            set.insert(0, "urdf_actuator");
        }
        for (key, on) in [
            ("urdf_balance_inertia", cfg.urdf_balance_inertia),
            ("urdf_keep_fixed_links", cfg.urdf_keep_fixed_links),
            ("urdf_package_paths", !cfg.urdf_package_paths.is_empty()),
        ] {
            if on {
                set.push(key);
            }
        }
        return (!set.is_empty()).then(|| {
            format!(
                "ignoring {}: the urdf_* keys apply to a --model URDF, and this run's model is \
                 not one",
                set.join(", ")
            )
        });
    }
    (!servo && !gains.is_empty()).then(|| {
        format!(
            "ignoring {}: servo gains apply with urdf_actuator = \"position\", and the URDF's \
             joints get torque motors",
            gains.join(", ")
        )
    })
}

fn load_model(
    task: &Arc<dyn env::Task>,
    path: Option<&Path>,
    cfg: &crate::config::Config,
) -> Result<Model> {
    let m = match path {
        Some(p) => Model::load_with(p, &cfg.urdf_options())?,
        None => env::default_model(task.as_ref())?,
    };
    env::check_model(task.as_ref(), &m)?;
    Ok(m)
}

fn baseline_config(
    task: &str,
    set: &[String],
    no_reset_noise: bool,
) -> Result<crate::config::Config> {
    let mut b = ConfigBuilder::for_task(task)?;
    for s in set {
        b = b.set(s)?;
    }
    if no_reset_noise {
        b = b.set_value("reset_noise_scale", 0.0);
    }
    b.build("--set")
}

fn rollout(a: RolloutArgs) -> Result<i32> {
    use crate::regress::{record, Actor as R};
    if a.steps == 0 {
        return Err(input_error("--steps must be at least 1"));
    }
    if let Some(out) = &a.out {
        refuse_existing(out, a.force)?;
    }
    let mut set = a.set.clone();
    if a.no_reset_noise {
        set.push("reset_noise_scale=0".into());
    }
    let loaded = match &a.run {
        Some(run) => Some(checkpoint::load_run_policy(
            run,
            None,
            &set,
            a.model.as_deref(),
        )?),
        None => None,
    };
    let cfg = match &loaded {
        Some(l) => l.config.clone(),
        None => {
            let t = a
                .task
                .as_deref()
                .ok_or_else(|| input_error("rollout: give --task T (or --run RUN_DIR)"))?;
            baseline_config(t, &a.set, a.no_reset_noise)?
        }
    };
    let task = env::task_with(&cfg.task, cfg.task_params())?;
    let model = match &loaded {
        Some(l) => l.model.clone(),
        None => load_model(&task, a.model.as_deref(), &cfg)?,
    };
    let rows;
    let actor = match (&loaded, &a.actions, a.policy) {
        (Some(l), _, _) => R::Policy(l),
        (None, Some(f), _) => {
            rows = crate::regress::read_actions(f, task.spec().act_dim)?;
            if rows.len() < a.steps {
                return Err(input_error(format!(
                    "{}: has {} actions, --steps asks for {}",
                    f.display(),
                    rows.len(),
                    a.steps
                )));
            }
            R::Actions(&rows)
        }
        (None, None, Some(Baseline::Random)) => R::Random,
        (None, None, Some(Baseline::Zero)) => R::Zero,
        (None, None, None) => {
            return Err(input_error(
                "rollout: give --policy zero|random, --run RUN_DIR or --actions FILE",
            ))
        }
    };
    if a.out
        .as_ref()
        .and_then(|p| p.extension())
        .and_then(|e| e.to_str())
        == Some("rrd")
    {
        let out = a.out.clone().unwrap_or_default();
        let what = crate::rrd::Provenance {
            task: cfg.task.clone(),
            model: model.source.clone(),
            seed: a.seed,
            checkpoint: a.run.as_ref().map(|r| r.display().to_string()),
        };
        let rec = crate::rrd::create(&out, &format!("rollout {}", cfg.task), &what)?;
        let mut observer = crate::rrd::ReplayRecorder::following(&rec, a.obs);
        crate::regress::record_observed(task, &model, &actor, a.seed, a.steps, &mut observer)?;
        observer.send_layout()?;
        rec.finish()?;
        eprintln!("wrote {} ({} steps)", out.display(), a.steps);
        return Ok(0);
    }
    let steps = record(task, &model, &actor, a.seed, a.steps)?;
    let text = match a
        .out
        .as_ref()
        .and_then(|p| p.extension())
        .and_then(|e| e.to_str())
    {
        Some("csv") => crate::regress::to_csv(&steps),
        Some("json") | None => {
            serde_json::to_string(
                &serde_json::json!({"task": cfg.task, "seed": a.seed, "steps": steps}),
            )? + "\n"
        }
        Some(other) => {
            return Err(input_error(format!(
                "-o: unsupported output type '.{other}' (use .json, .csv or .rrd)"
            )))
        }
    };
    match &a.out {
        Some(p) => crate::output::write_whole(p, text.as_bytes())?,
        None => print!("{text}"),
    }
    Ok(0)
}

fn regress(action: RegressAction) -> Result<i32> {
    use crate::regress::{record_golden, write_golden, GoldenInputs, GoldenPolicy, Tolerance};
    match action {
        RegressAction::Record {
            run,
            task,
            policy,
            model,
            episodes,
            steps,
            seed,
            no_reset_noise,
            out,
            force,
        } => {
            refuse_existing(&out, force)?;
            if episodes == 0 || steps == 0 {
                return Err(input_error("--episodes and --steps must be at least 1"));
            }
            let (config, gp) = match (&run, &task, policy) {
                (Some(r), _, _) => {
                    let cfg = ConfigBuilder::from_file(&r.join("config.toml"))?.build("config")?;
                    (cfg, GoldenPolicy::Run)
                }
                (None, Some(t), Some(p)) => (
                    baseline_config(t, &[], no_reset_noise)?,
                    if p == Baseline::Zero {
                        GoldenPolicy::Zero
                    } else {
                        GoldenPolicy::Random
                    },
                ),
                _ => {
                    return Err(input_error(
                        "regress record: give --run RUN_DIR, or --task T with --policy zero|random",
                    ))
                }
            };
            let inputs = GoldenInputs {
                config,
                model_path: model,
                seed,
                steps,
                episodes,
                policy: gp,
                run: run.clone(),
                checkpoint: None,
            };
            let g = record_golden(&inputs, run.map(|r| r.display().to_string()))?;
            write_golden(&out, &g)?;
            // A segment resets and goes on where an episode ends inside it; say how often, so
            // that "1 episode" is not read as one uninterrupted episode.
            let ends = g
                .episodes
                .iter()
                .flat_map(|e| e.iter().rev().skip(1))
                .filter(|r| r.terminated || r.truncated)
                .count();
            eprintln!(
                "recorded {} ({episodes} episode{} x {steps} steps{})",
                out.display(),
                if episodes == 1 { "" } else { "s" },
                match ends {
                    0 => String::new(),
                    1 => ", with 1 reset inside".into(),
                    n => format!(", with {n} resets inside"),
                }
            );
            Ok(0)
        }
        RegressAction::Check {
            golden,
            rtol,
            atol,
            bless,
            json,
        } => {
            for (flag, v) in [("--rtol", rtol), ("--atol", atol)] {
                if let Some(v) = v.filter(|v| !(v.is_finite() && *v >= 0.0)) {
                    return Err(input_error(format!(
                        "{flag} {v}: expected a finite tolerance >= 0"
                    )));
                }
            }
            let tol = (rtol.is_some() || atol.is_some()).then(|| Tolerance {
                atol: atol.unwrap_or(0.0),
                rtol: rtol.unwrap_or(0.0),
            });
            // Every golden is checked even after one fails, as a test runner does; the exit
            // code is the worst of theirs.
            let single = golden.len() == 1;
            let (mut worst, mut counts) = (0, [0usize; 3]);
            for g in &golden {
                let code = match check_one(g, tol, bless, json) {
                    Ok(code) => code,
                    Err(e) if single && !json => return Err(e),
                    Err(e) => {
                        eprintln!("error: {e:#}");
                        if json {
                            let line = serde_json::json!({
                                "golden": g.display().to_string(),
                                "status": "error",
                                "error": format!("{e:#}"),
                            });
                            println!("{line}");
                        }
                        let code = crate::error::exit_code(&e);
                        if single {
                            code
                        } else {
                            code.max(2)
                        }
                    }
                };
                counts[code.clamp(0, 2) as usize] += 1;
                worst = worst.max(code);
            }
            if !single && !json {
                println!(
                    "regress: {} goldens: {} match{}, {} diverge, {} could not be checked",
                    golden.len(),
                    counts[0],
                    if bless { " or were blessed" } else { "" },
                    counts[1],
                    counts[2]
                );
            }
            Ok(worst)
        }
    }
}

/// `regress check` of one golden, printed as text or as one JSON line: 0 if it matches (or
/// was blessed), 1 if it diverges.
fn check_one(
    golden: &Path,
    tol: Option<crate::regress::Tolerance>,
    bless: bool,
    json: bool,
) -> Result<i32> {
    use crate::regress::{check_golden, write_golden};
    let report = check_golden(golden, tol)?;
    let c = &report.comparison;
    if bless {
        write_golden(golden, &report.fresh)?;
        eprintln!(
            "blessed {}: rewrote it from the current run ({} steps)",
            golden.display(),
            c.total
        );
    }
    let status = match (&c.first, bless) {
        (_, true) => "blessed",
        (None, false) => "match",
        (Some(_), false) => "diverge",
    };
    if json {
        let line = serde_json::json!({
            "golden": golden.display().to_string(),
            "status": status,
            "matched": c.matched,
            "total": c.total,
            "first_divergence": c.first,
            "causes": report.causes,
        });
        println!("{line}");
    } else if !bless {
        match &c.first {
            None => println!("regress: {}: all {} steps match", golden.display(), c.total),
            Some(d) => {
                println!("regress: {}: first divergence at {d}", golden.display());
                for cause in &report.causes {
                    println!("regress: cause: {cause}");
                }
                println!("regress: {} of {} steps matched", c.matched, c.total);
            }
        }
    }
    Ok(i32::from(status == "diverge"))
}
