//! The typed training config: read from TOML, overridden by `--set key=value` and CLI flags,
//! validated once, and saved into the run directory.
use std::path::Path;

use anyhow::Result;
use serde::{Deserialize, Serialize};

use crate::error::input_error;

/// Policy network family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Arch {
    /// Encoder → GRU → heads (recurrent; handles partial observability).
    Gru,
    /// Encoder → heads (no memory; for ablations).
    Mlp,
}

/// Where the policy's tensors live during training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Device {
    /// The CPU (the default, and what every published figure here used).
    #[default]
    Cpu,
    /// The first CUDA GPU; needs the CUDA libtorch (`make deps GPU=1`).
    Cuda,
}

impl Device {
    /// The torch device.
    pub fn torch(self) -> tch::Device {
        match self {
            Device::Cpu => tch::Device::Cpu,
            Device::Cuda => tch::Device::Cuda(0),
        }
    }
}

/// How the learning rate changes over training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LrSchedule {
    /// Fixed at `lr`.
    Constant,
    /// Linear from `lr` to 0 over `total_steps`.
    Linear,
    /// KL-adaptive: ÷1.5 when KL > 2·`target_kl`, ×1.5 when KL < `target_kl`/2, kept in
    /// [`lr_min`, `lr_max`].
    Adaptive,
}

/// The actuator a `--model` URDF gets on each revolute, continuous and prismatic joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum UrdfActuator {
    /// A torque motor: gear = the joint's effort limit, ctrl in [-1, 1].
    #[default]
    Motor,
    /// A position servo (a PD controller): ctrl = the target angle within the joint's range,
    /// force limited to the effort limit.
    Position,
}

/// Hidden-layer activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// Hyperbolic tangent.
    Tanh,
    /// Exponential linear unit.
    Elu,
}

/// Every hyperparameter of a training run. `assets/configs/<task>.toml` sets each one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Task name (see `gruppo tasks`).
    pub task: String,
    /// Seed of every random stream in the run.
    pub seed: u64,
    /// Env steps to train for, summed over envs.
    pub total_steps: u64,
    /// Parallel environments.
    pub num_envs: usize,
    /// Threads for stepping envs (torch always uses 1 so that the two never compete).
    pub threads: usize,
    /// Threads for the PPO update: each minibatch is split into this many shares, run on
    /// policy replicas in parallel. Use it only when the other cores are otherwise idle
    /// during the update.
    #[serde(default = "default_update_threads")]
    pub update_threads: usize,
    /// Collect the next rollout while the PPO update runs on another thread, with the
    /// weights from before that update (a policy lag of one iteration). Takes one of
    /// `threads` for the update; needs `threads >= 2` and `update_threads = 1`.
    #[serde(default)]
    pub overlap: bool,
    /// Device for the policy and the update (`cpu` or `cuda`); envs always run on the CPU.
    #[serde(default)]
    pub device: Device,
    /// Precision of the update's matrix products on the CPU: `f32`, or `bf16` (inputs
    /// rounded to bf16, f32 accumulation; fast on CPUs with AMX or AVX512-BF16). Collection,
    /// eval and regress always multiply in f32. Needs `overlap = false`.
    #[serde(default)]
    pub update_precision: crate::precision::UpdatePrecision,
    /// Half-width of the uniform reset noise on qpos and qvel, in [0, 10]; 0 starts exactly
    /// at qpos0 (for exact comparisons with other simulators).
    pub reset_noise_scale: f64,
    /// Forward velocity target of the `quadruped` tasks, in m/s within ±10 (unused by other tasks;
    /// defaults to 1.0 so that configs written before the key existed still load).
    #[serde(default = "default_target_velocity")]
    pub target_velocity: f64,
    /// Width σ² of the `quadruped` tasks' velocity-tracking kernels exp(−err² / σ²), in
    /// (0, 100] ((m/s)² or (rad/s)²; legged_gym's `tracking_sigma`; unused by other tasks).
    #[serde(default = "default_tracking_sigma")]
    pub tracking_sigma: f64,
    /// Standard deviation of Gaussian noise on every observed value of the `quadruped` tasks,
    /// in [0, 10] (0 = exact sensors; unused by other tasks).
    #[serde(default)]
    pub sensor_noise: f64,
    /// `[lo, hi]` of the forward velocity `quadruped-command` draws its commands from, in
    /// m/s in the base's heading frame (unused by other tasks).
    #[serde(default = "default_command_vx")]
    pub command_vx: [f64; 2],
    /// `[lo, hi]` of the commanded lateral velocity (m/s, heading frame, left positive).
    #[serde(default = "default_command_vy")]
    pub command_vy: [f64; 2],
    /// `[lo, hi]` of the commanded yaw rate (rad/s, counter-clockwise positive).
    #[serde(default = "default_command_yaw_rate")]
    pub command_yaw_rate: [f64; 2],
    /// Env steps between two command draws within a `quadruped-command` episode (at least 1;
    /// an episode also draws one at its reset).
    #[serde(default = "default_command_every")]
    pub command_every: u32,
    /// `[lo, hi]` of the factor on every contact's sliding friction, drawn per episode
    /// (`quadruped` tasks; `[1, 1]` = the model's own).
    #[serde(default = "default_friction_scale")]
    pub friction_scale: [f64; 2],
    /// `[lo, hi]` of the mass added to the floating base per episode, in kg (`quadruped`
    /// tasks; `[0, 0]` = none).
    #[serde(default)]
    pub added_mass: [f64; 2],
    /// `[lo, hi]` of the factor on every actuator's force, drawn per episode (`quadruped`
    /// tasks; `[1, 1]` = the model's own).
    #[serde(default = "default_motor_strength")]
    pub motor_strength: [f64; 2],
    /// Env steps between two pushes of the base within an episode (`quadruped` tasks;
    /// 0 = no pushes).
    #[serde(default)]
    pub push_every: u32,
    /// A push sets each horizontal component of the base's velocity to U(±this), in m/s.
    #[serde(default = "default_push_velocity")]
    pub push_velocity: f64,
    /// Track of the `racetrack` tasks (unused by other tasks).
    #[serde(default)]
    pub track: crate::env::Track,
    /// Seed of the generated `wavy` track.
    #[serde(default)]
    pub track_seed: u64,
    /// Actuator of a `--model` URDF's joints, `motor` or `position` (what `gruppo convert
    /// --actuator` sets); built-in robots and MJCF files keep their own.
    #[serde(default)]
    pub urdf_actuator: UrdfActuator,
    /// Stiffness of `urdf_actuator = "position"` servos, finite and > 0 (`convert --kp`).
    #[serde(default = "default_urdf_kp")]
    pub urdf_kp: f64,
    /// Damping of those servos on the joint's velocity, finite and >= 0 (`convert --kv`).
    #[serde(default)]
    pub urdf_kv: f64,
    /// Let MuJoCo replace a `--model` URDF link inertia that no rigid body has by the mean
    /// of its moments (`convert --balance-inertia`).
    #[serde(default)]
    pub urdf_balance_inertia: bool,
    /// Keep each link of a `--model` URDF that is fixed to its parent as a body of its own
    /// (`convert --keep-fixed-links`; by default they are fused into their parents).
    #[serde(default)]
    pub urdf_keep_fixed_links: bool,
    /// `NAME=DIR` entries that resolve a `--model` URDF's `package://NAME/...` files
    /// (`convert --package-path`); a training run stores DIR as an absolute path.
    #[serde(default)]
    pub urdf_package_paths: Vec<String>,

    /// Policy network family.
    pub arch: Arch,
    /// Sizes of the MLP encoder layers before the GRU (or before the heads for `mlp`).
    pub encoder_layers: Vec<i64>,
    /// GRU hidden size.
    pub hidden_size: i64,
    /// One trunk for actor and critic (true) or one each (false).
    pub shared_trunk: bool,
    /// Activation of the encoder layers.
    pub activation: Activation,
    /// Initial log standard deviation of the Gaussian policy.
    pub init_log_std: f64,
    /// Lower clamp of the log-std, so that the std never underflows (at least -20).
    pub log_std_min: f64,
    /// Upper clamp of the log-std, so that the std never explodes (at most 20).
    pub log_std_max: f64,

    /// Env steps per env per iteration (rollout length T).
    pub n_steps: usize,
    /// Training sequence (chunk) length L; must divide `n_steps`.
    pub seq_len: usize,
    /// Passes over the rollout per iteration.
    pub epochs: usize,
    /// Minibatches per epoch; the chunks `num_envs · n_steps / seq_len` are split evenly.
    pub minibatches: usize,
    /// Learning rate (initial value for the schedules).
    pub lr: f64,
    /// Learning-rate schedule: "constant", "linear" or "adaptive".
    pub lr_schedule: LrSchedule,
    /// Lower bound of the adaptive learning rate.
    pub lr_min: f64,
    /// Upper bound of the adaptive learning rate.
    pub lr_max: f64,
    /// KL target of the adaptive schedule and of the early stop.
    pub target_kl: f64,
    /// Stop an iteration's epochs once the approximate KL exceeds 1.5 · `target_kl`.
    pub kl_early_stop: bool,
    /// Discount factor γ, in (0, 1].
    pub gamma: f64,
    /// GAE λ, in [0, 1].
    pub gae_lambda: f64,
    /// PPO ratio clip ε.
    pub clip_eps: f64,
    /// Value-loss clip around the old value (0 disables).
    pub clip_value: f64,
    /// Value-loss coefficient.
    pub vf_coef: f64,
    /// Entropy-bonus coefficient.
    pub ent_coef: f64,
    /// Global gradient-norm clip.
    pub max_grad_norm: f64,
    /// Normalize observations with running statistics.
    pub obs_norm: bool,
    /// Clip normalized observations to ±`obs_clip`.
    pub obs_clip: f64,
    /// Constant factor on rewards before GAE.
    pub reward_scale: f64,
    /// Write a checkpoint every this many iterations (and at the end).
    pub checkpoint_every: usize,
    /// Keep only the newest this many checkpoints (0 keeps all). Defaults to 5 so that
    /// configs written before the key existed still load.
    #[serde(default = "default_keep_checkpoints")]
    pub keep_checkpoints: usize,
    /// Under MPI, compare a hash of the parameters across ranks every this many iterations
    /// (and stop with an error if they differ).
    #[serde(default = "default_param_check_every")]
    pub param_check_every: usize,
}

fn default_target_velocity() -> f64 {
    1.0
}

fn default_tracking_sigma() -> f64 {
    crate::env::DEFAULT_TRACKING_SIGMA
}

fn default_command_vx() -> [f64; 2] {
    crate::env::DEFAULT_COMMAND_RANGES[0]
}

fn default_command_vy() -> [f64; 2] {
    crate::env::DEFAULT_COMMAND_RANGES[1]
}

fn default_command_yaw_rate() -> [f64; 2] {
    crate::env::DEFAULT_COMMAND_RANGES[2]
}

fn default_command_every() -> u32 {
    crate::env::DEFAULT_COMMAND_EVERY
}

fn default_friction_scale() -> [f64; 2] {
    crate::env::Randomisation::NONE.friction_scale
}

fn default_motor_strength() -> [f64; 2] {
    crate::env::Randomisation::NONE.motor_strength
}

fn default_push_velocity() -> f64 {
    crate::env::Randomisation::NONE.push_velocity
}

/// The servo stiffness `urdf_kp` and `gruppo convert --kp` default to.
pub const DEFAULT_URDF_KP: f64 = 50.0;

fn default_urdf_kp() -> f64 {
    DEFAULT_URDF_KP
}

fn default_keep_checkpoints() -> usize {
    5
}

/// A float as a user would write it: `1e300`, not three hundred digits.
fn shown(x: f64) -> String {
    if x != 0.0 && x.is_finite() && !(1e-4..1e16).contains(&x.abs()) {
        format!("{x:e}")
    } else {
        x.to_string()
    }
}

/// The largest `reset_noise_scale` accepted.
pub const MAX_RESET_NOISE: f64 = 10.0;

/// The bound on `log_std_min` and `log_std_max`, either way.
pub const MAX_LOG_STD: f64 = 20.0;

/// The largest forward speed `target_velocity` accepts either way, in m/s.
pub const MAX_TARGET_VELOCITY: f64 = 10.0;

/// The largest `tracking_sigma` accepted.
pub const MAX_TRACKING_SIGMA: f64 = 100.0;

/// The largest commanded yaw rate accepted either way, in rad/s.
pub const MAX_COMMAND_YAW_RATE: f64 = 10.0;

/// The largest `sensor_noise` accepted.
pub const MAX_SENSOR_NOISE: f64 = 10.0;

/// The largest factor `friction_scale` accepts.
pub const MAX_FRICTION_SCALE: f64 = 10.0;

/// The largest mass `added_mass` accepts either way, in kg.
pub const MAX_ADDED_MASS: f64 = 1000.0;

/// The largest factor `motor_strength` accepts.
pub const MAX_MOTOR_STRENGTH: f64 = 10.0;

/// The largest `push_velocity` accepted, in m/s.
pub const MAX_PUSH_VELOCITY: f64 = 10.0;

fn default_update_threads() -> usize {
    1
}

fn default_param_check_every() -> usize {
    10
}

/// One-line form of a TOML error: the message, plus the line where there is one.
fn toml_error(source: &str, text: Option<&str>, e: &toml::de::Error) -> anyhow::Error {
    let msg = e.message().trim().replace('\n', " ");
    let line = match (text, e.span()) {
        (Some(t), Some(span)) => format!(
            " (line {})",
            t[..span.start.min(t.len())].matches('\n').count() + 1
        ),
        _ => String::new(),
    };
    input_error(format!("{source}{line}: {msg}"))
}

/// Built-in config text of a task, from `assets/configs/<task>.toml`.
pub fn builtin_config_text(task: &str) -> Option<&'static str> {
    match task {
        "cartpole" => Some(include_str!("../assets/configs/cartpole.toml")),
        "cartpole-pomdp" => Some(include_str!("../assets/configs/cartpole-pomdp.toml")),
        "cartpole-swingup" => Some(include_str!("../assets/configs/cartpole-swingup.toml")),
        "cartpole-discrete" => Some(include_str!("../assets/configs/cartpole-discrete.toml")),
        "humanoid" => Some(include_str!("../assets/configs/humanoid.toml")),
        "humanoid-pomdp" => Some(include_str!("../assets/configs/humanoid-pomdp.toml")),
        "walker" => Some(include_str!("../assets/configs/walker.toml")),
        "quadruped" => Some(include_str!("../assets/configs/quadruped.toml")),
        "quadruped-pomdp" => Some(include_str!("../assets/configs/quadruped-pomdp.toml")),
        "quadruped-command" => Some(include_str!("../assets/configs/quadruped-command.toml")),
        "racetrack" => Some(include_str!("../assets/configs/racetrack.toml")),
        "racetrack-continuous" => Some(include_str!("../assets/configs/racetrack-continuous.toml")),
        _ => None,
    }
}

/// A config being assembled from layers before it is typed and validated.
pub struct ConfigBuilder {
    table: toml::Table,
    /// The task whose built-in config this started from (`None`: from a complete file).
    base_task: Option<String>,
    /// Where each key's value came from (a file, `--set` or a flag), for type errors.
    origins: std::collections::HashMap<String, String>,
}

impl ConfigBuilder {
    /// Starts from the built-in config of `task`.
    pub fn for_task(task: &str) -> Result<Self> {
        let text = builtin_config_text(task).ok_or_else(|| {
            input_error(format!(
                "unknown task '{task}'; valid tasks: {}",
                crate::env::task_names().join(", ")
            ))
        })?;
        let source = format!("assets/configs/{task}.toml");
        let table: toml::Table =
            toml::from_str(text).map_err(|e| toml_error(&source, Some(text), &e))?;
        Ok(Self {
            base_task: Some(task.to_string()),
            ..Self::from_table(table, &source)
        })
    }

    /// Starts from a complete config file (e.g. a run's saved `config.toml`).
    pub fn from_file(path: &Path) -> Result<Self> {
        Self::from_text(&read_text(path)?, &path.display().to_string())
    }

    /// Starts from a complete config held as text (a golden's stored config); `source`
    /// names it in errors.
    pub fn from_text(text: &str, source: &str) -> Result<Self> {
        let table: toml::Table =
            toml::from_str(text).map_err(|e| toml_error(source, Some(text), &e))?;
        Ok(Self::from_table(table, source))
    }

    fn from_table(table: toml::Table, source: &str) -> Self {
        let origins = table
            .keys()
            .map(|k| (k.clone(), source.to_string()))
            .collect();
        Self {
            table,
            base_task: None,
            origins,
        }
    }

    /// Overlays every key of a TOML file.
    pub fn merge_file(mut self, path: &Path) -> Result<Self> {
        let text = read_text(path)?;
        let table: toml::Table = toml::from_str(&text)
            .map_err(|e| toml_error(&path.display().to_string(), Some(&text), &e))?;
        let known = known_keys();
        for (k, v) in table {
            if !known.contains(&k.as_str()) {
                return Err(input_error(format!(
                    "{}: unknown key '{k}'; valid keys: {}",
                    path.display(),
                    known.join(", ")
                )));
            }
            self.origins.insert(k.clone(), path.display().to_string());
            self.table.insert(k, v);
        }
        Ok(self)
    }

    /// Applies one `key=value` override; the value is parsed as TOML, or taken as a string.
    pub fn set(mut self, assignment: &str) -> Result<Self> {
        let (key, raw) = assignment
            .split_once('=')
            .ok_or_else(|| input_error(format!("--set '{assignment}': expected key=value")))?;
        let key = key.trim();
        let known = known_keys();
        if !known.contains(&key) {
            return Err(input_error(format!(
                "--set: unknown key '{key}'; valid keys: {}",
                known.join(", ")
            )));
        }
        let value = match toml::from_str::<toml::Table>(&format!("v = {}", raw.trim())) {
            Ok(mut t) => t.remove("v").expect("parsed table has key v"),
            // TOML's integers are i64: a larger one would become a string of the wrong type.
            Err(_) if raw.trim().parse::<i128>().is_ok() => {
                return Err(input_error(format!(
                    "--set: config key '{key}' = {}: expected an integer at most {}",
                    raw.trim(),
                    i64::MAX
                )))
            }
            Err(_) => toml::Value::String(raw.trim().to_string()),
        };
        self.origins.insert(key.to_string(), "--set".to_string());
        self.table.insert(key.to_string(), value);
        Ok(self)
    }

    /// Sets one key to a typed value (for CLI flags).
    pub fn set_value(mut self, key: &str, value: impl Into<toml::Value>) -> Self {
        self.origins
            .insert(key.to_string(), "the command line".to_string());
        self.table.insert(key.to_string(), value.into());
        self
    }

    /// Sets an integer key from a command-line flag, which errors then name.
    pub fn set_int_flag(mut self, flag: &str, key: &str, value: u64) -> Result<Self> {
        // TOML integers are i64.
        let v = i64::try_from(value)
            .map_err(|_| input_error(format!("{flag} {value}: expected at most {}", i64::MAX)))?;
        self.origins.insert(key.to_string(), flag.to_string());
        self.table.insert(key.to_string(), v.into());
        Ok(self)
    }

    /// Types and validates the config; `source` names where it came from in errors that
    /// no one key explains.
    pub fn build(self, source: &str) -> Result<Config> {
        let table = toml::Value::Table(self.table.clone());
        let cfg: Config = serde_path_to_error::deserialize(table).map_err(|e| {
            let msg = e.inner().message().trim().replace('\n', " ");
            // The path's first segment is the top-level key whose value did not type.
            let key = e.path().iter().next().map(|s| s.to_string());
            match key.as_deref().and_then(|k| Some((k, self.table.get(k)?))) {
                Some((k, v)) => {
                    let from = self.origins.get(k).map_or(source, String::as_str);
                    input_error(format!("{from}: config key '{k}' = {v}: {msg}"))
                }
                None => input_error(format!("{source}: {msg}")),
            }
        })?;
        // Another task's built-in config would carry the wrong hyperparameters.
        if let Some(base) = self.base_task.as_deref().filter(|&b| b != cfg.task) {
            let from = self.origins.get("task").map_or(source, String::as_str);
            return Err(input_error(format!(
                "{from}: config key 'task' = \"{}\" differs from --task {base}, whose \
                 built-in config this starts from; pass --task {} instead",
                cfg.task, cfg.task
            )));
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path)
        .map_err(|e| input_error(format!("{}: cannot read: {e}", path.display())))
}

/// Every config key, in declaration order.
pub fn known_keys() -> Vec<&'static str> {
    vec![
        "task",
        "seed",
        "total_steps",
        "num_envs",
        "threads",
        "update_threads",
        "overlap",
        "device",
        "update_precision",
        "reset_noise_scale",
        "target_velocity",
        "tracking_sigma",
        "sensor_noise",
        "command_vx",
        "command_vy",
        "command_yaw_rate",
        "command_every",
        "friction_scale",
        "added_mass",
        "motor_strength",
        "push_every",
        "push_velocity",
        "track",
        "track_seed",
        "urdf_actuator",
        "urdf_kp",
        "urdf_kv",
        "urdf_balance_inertia",
        "urdf_keep_fixed_links",
        "urdf_package_paths",
        "arch",
        "encoder_layers",
        "hidden_size",
        "shared_trunk",
        "activation",
        "init_log_std",
        "log_std_min",
        "log_std_max",
        "n_steps",
        "seq_len",
        "epochs",
        "minibatches",
        "lr",
        "lr_schedule",
        "lr_min",
        "lr_max",
        "target_kl",
        "kl_early_stop",
        "gamma",
        "gae_lambda",
        "clip_eps",
        "clip_value",
        "vf_coef",
        "ent_coef",
        "max_grad_norm",
        "obs_norm",
        "obs_clip",
        "reward_scale",
        "checkpoint_every",
        "keep_checkpoints",
        "param_check_every",
    ]
}

impl Config {
    /// The task options this config sets.
    pub fn task_params(&self) -> crate::env::TaskParams {
        crate::env::TaskParams {
            reset_noise_scale: self.reset_noise_scale,
            target_velocity: self.target_velocity,
            tracking_sigma: self.tracking_sigma,
            sensor_noise: self.sensor_noise,
            command_ranges: [self.command_vx, self.command_vy, self.command_yaw_rate],
            command_every: self.command_every,
            randomisation: crate::env::Randomisation {
                friction_scale: self.friction_scale,
                added_mass: self.added_mass,
                motor_strength: self.motor_strength,
                push_every: self.push_every,
                push_velocity: self.push_velocity,
            },
            track: self.track,
            track_seed: self.track_seed,
        }
    }

    /// How a `--model` URDF is converted under this config.
    pub fn urdf_options(&self) -> crate::urdf::UrdfOptions {
        crate::urdf::UrdfOptions {
            actuator: crate::urdf::ActuatorKind::new(
                self.urdf_actuator,
                self.urdf_kp,
                self.urdf_kv,
            ),
            balance_inertia: self.urdf_balance_inertia,
            keep_fixed_links: self.urdf_keep_fixed_links,
            package_paths: self
                .urdf_package_paths
                .iter()
                .filter_map(|e| e.split_once('='))
                .map(|(name, dir)| (name.to_string(), std::path::PathBuf::from(dir)))
                .collect(),
            ..Default::default()
        }
    }

    /// This config with each relative DIR of `urdf_package_paths` made absolute from the
    /// current folder, so that a run's later commands find the files from any folder.
    pub fn with_absolute_package_paths(mut self) -> Self {
        let here = std::env::current_dir().unwrap_or_default();
        for entry in &mut self.urdf_package_paths {
            if let Some((name, dir)) = entry.split_once('=') {
                if Path::new(dir).is_relative() {
                    *entry = format!("{name}={}", here.join(dir).display());
                }
            }
        }
        self
    }

    /// Training chunks per rollout: `num_envs · n_steps / seq_len`.
    pub fn num_chunks(&self) -> usize {
        self.num_envs * self.n_steps / self.seq_len
    }

    /// Threads that step envs: all of `threads`, less the one `overlap` gives the update.
    pub fn env_threads(&self) -> usize {
        if self.overlap {
            self.threads - 1
        } else {
            self.threads
        }
    }

    /// Env steps per iteration.
    pub fn steps_per_iter(&self) -> u64 {
        (self.num_envs * self.n_steps) as u64
    }

    /// Iterations needed to reach `total_steps`.
    pub fn num_iters(&self) -> u64 {
        self.total_steps.div_ceil(self.steps_per_iter())
    }

    /// The domain-randomisation keys: ranges with lo <= hi, and no key away from its
    /// default for a task that does not randomise.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    fn validate_randomisation(&self) -> Result<()> {
        let bad = |key: &str, want: &str, got: String| {
            Err(input_error(format!(
                "config key '{key}' = {got}: expected {want}"
            )))
        };
        let pair = |[lo, hi]: [f64; 2]| format!("[{}, {}]", shown(lo), shown(hi));
        // A range of positive factors: 0 leaves no friction to walk on, or a limp robot.
        let factors = |key: &str, [lo, hi]: [f64; 2], max: f64, on: &str| {
            if lo > 0.0 && lo <= hi && hi <= max {
                return Ok(());
            }
            bad(
                key,
                &format!("[lo, hi] with 0 < lo <= hi <= {max} (a factor on {on})"),
                pair([lo, hi]),
            )
        };
        // Past 10 the contacts stick.
        factors(
            "friction_scale",
            self.friction_scale,
            MAX_FRICTION_SCALE,
            "friction",
        )?;
        let [lo, hi] = self.added_mass;
        if !(-MAX_ADDED_MASS <= lo && lo <= hi && hi <= MAX_ADDED_MASS) {
            return bad(
                "added_mass",
                &format!("[lo, hi] with -{MAX_ADDED_MASS} <= lo <= hi <= {MAX_ADDED_MASS} (kg)"),
                pair(self.added_mass),
            );
        }
        factors(
            "motor_strength",
            self.motor_strength,
            MAX_MOTOR_STRENGTH,
            "actuator force",
        )?;
        if !(0.0..=MAX_PUSH_VELOCITY).contains(&self.push_velocity) {
            return bad(
                "push_velocity",
                &format!("a speed in [0, {MAX_PUSH_VELOCITY}] m/s"),
                shown(self.push_velocity),
            );
        }
        let r = self.task_params().randomisation;
        if r.any() && !self.task.starts_with("quadruped") {
            let (key, got) = if r.friction_scale != crate::env::Randomisation::NONE.friction_scale {
                ("friction_scale", pair(r.friction_scale))
            } else if r.added_mass != crate::env::Randomisation::NONE.added_mass {
                ("added_mass", pair(r.added_mass))
            } else if r.motor_strength != crate::env::Randomisation::NONE.motor_strength {
                ("motor_strength", pair(r.motor_strength))
            } else {
                ("push_every", r.push_every.to_string())
            };
            return Err(input_error(format!(
                "config key '{key}' = {got}: task '{}' does not randomise its physics; only \
                 the quadruped tasks do",
                self.task
            )));
        }
        Ok(())
    }

    /// Checks every range and divisibility rule; the error names the key and what is valid.
    // `!(x > 0.0)` is deliberate: it also rejects NaN.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn validate(&self) -> Result<()> {
        let bad = |key: &str, want: &str, got: String| {
            Err(input_error(format!(
                "config key '{key}' = {got}: expected {want}"
            )))
        };
        if crate::env::task(&self.task).is_err() {
            let want = format!("one of {}", crate::env::task_names().join(", "));
            return bad("task", &want, format!("'{}'", self.task));
        }
        if self.num_envs == 0 {
            return bad("num_envs", "at least 1", self.num_envs.to_string());
        }
        // U(±scale) on every qpos and qvel: past a few units no robot stays finite, and
        // the run failed later on a NaN action, naming no key.
        if !(0.0..=MAX_RESET_NOISE).contains(&self.reset_noise_scale) {
            return bad(
                "reset_noise_scale",
                &format!("a value in [0, {MAX_RESET_NOISE}] (noise on every qpos and qvel)"),
                shown(self.reset_noise_scale),
            );
        }
        // No legged robot here reaches 10 m/s; far beyond what one reaches, the tracking
        // reward is 0 for any gait, and the run trained on the other terms without a word.
        if !(-MAX_TARGET_VELOCITY..=MAX_TARGET_VELOCITY).contains(&self.target_velocity) {
            return bad(
                "target_velocity",
                &format!("a forward speed in [-{MAX_TARGET_VELOCITY}, {MAX_TARGET_VELOCITY}] m/s"),
                shown(self.target_velocity),
            );
        }
        // A width of 0 or NaN makes every tracking reward NaN or 0; past 100 any gait
        // earns the whole term.
        if !(self.tracking_sigma > 0.0 && self.tracking_sigma <= MAX_TRACKING_SIGMA) {
            return bad(
                "tracking_sigma",
                &format!("a kernel width in (0, {MAX_TRACKING_SIGMA}]"),
                shown(self.tracking_sigma),
            );
        }
        // The same bounds as target_velocity's, for the same reason; lo > hi is a typo
        // that would otherwise draw from the swapped range without a word.
        let command_keys = [
            ("command_vx", self.command_vx, MAX_TARGET_VELOCITY, "m/s"),
            ("command_vy", self.command_vy, MAX_TARGET_VELOCITY, "m/s"),
            (
                "command_yaw_rate",
                self.command_yaw_rate,
                MAX_COMMAND_YAW_RATE,
                "rad/s",
            ),
        ];
        for (key, [lo, hi], max, unit) in command_keys {
            if !((-max..=max).contains(&lo) && (-max..=max).contains(&hi) && lo <= hi) {
                return bad(
                    key,
                    &format!("[lo, hi] with -{max} <= lo <= hi <= {max} ({unit})"),
                    format!("[{}, {}]", shown(lo), shown(hi)),
                );
            }
        }
        if self.command_every == 0 {
            return bad("command_every", "at least 1 (env steps)", "0".to_string());
        }
        self.validate_randomisation()?;
        // The standard deviation of the noise on every observed value: past that, the
        // observations carry no signal, and huge ones failed later on a NaN action.
        if !(0.0..=MAX_SENSOR_NOISE).contains(&self.sensor_noise) {
            return bad(
                "sensor_noise",
                &format!("a value in [0, {MAX_SENSOR_NOISE}] (the noise's standard deviation)"),
                shown(self.sensor_noise),
            );
        }
        // MuJoCo takes any gain, but a servo with kp <= 0 or NaN pushes away from its target.
        if !(self.urdf_kp.is_finite() && self.urdf_kp > 0.0) {
            return bad("urdf_kp", "a finite stiffness > 0", shown(self.urdf_kp));
        }
        if !(self.urdf_kv.is_finite() && self.urdf_kv >= 0.0) {
            return bad("urdf_kv", "a finite damping >= 0", shown(self.urdf_kv));
        }
        let malformed = |e: &String| {
            e.split_once('=')
                .is_none_or(|(name, dir)| name.is_empty() || name.contains('/') || dir.is_empty())
        };
        if let Some(e) = self.urdf_package_paths.iter().find(|e| malformed(e)) {
            return bad(
                "urdf_package_paths",
                "a list of \"NAME=DIR\" entries (package name, then its folder)",
                format!("[.., \"{e}\", ..]"),
            );
        }
        if self.update_threads == 0 || self.update_threads > 64 {
            return bad("update_threads", "1 to 64", self.update_threads.to_string());
        }
        if self.threads == 0 {
            return bad("threads", "at least 1", self.threads.to_string());
        }
        if self.overlap && self.threads < 2 {
            return bad(
                "threads",
                "at least 2 with overlap = true (one runs the update; or set overlap = false)",
                self.threads.to_string(),
            );
        }
        if self.overlap && self.update_threads > 1 {
            return bad(
                "update_threads",
                "1 with overlap = true (the update shares the cores with collection)",
                self.update_threads.to_string(),
            );
        }
        if self.overlap && self.update_precision == crate::precision::UpdatePrecision::Bf16 {
            return bad(
                "update_precision",
                "f32 with overlap = true (collection runs beside the update, and the bf16 \
                 switch is process-wide; or set overlap = false)",
                "bf16".into(),
            );
        }
        if self.total_steps == 0 {
            return bad("total_steps", "at least 1", "0".into());
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("lr", "a finite value > 0", shown(self.lr));
        }
        // Keys that must be finite numbers, beyond the range checks around them; where a
        // limit may be infinite (clip_eps, target_kl, max_grad_norm, obs_clip) it means none.
        let finite = [
            ("lr_max", self.lr_max),
            ("log_std_min", self.log_std_min),
            ("log_std_max", self.log_std_max),
            ("vf_coef", self.vf_coef),
            ("ent_coef", self.ent_coef),
        ];
        if let Some((key, v)) = finite.iter().find(|(_, v)| !v.is_finite()) {
            return bad(key, "a finite number", v.to_string());
        }
        if !(self.lr_min > 0.0 && self.lr_min <= self.lr_max) {
            return bad("lr_min", "0 < lr_min <= lr_max", shown(self.lr_min));
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return bad("gamma", "a value in (0, 1]", shown(self.gamma));
        }
        if !(0.0..=1.0).contains(&self.gae_lambda) {
            return bad("gae_lambda", "a value in [0, 1]", shown(self.gae_lambda));
        }
        if !(self.clip_eps > 0.0) {
            return bad("clip_eps", "a value > 0", shown(self.clip_eps));
        }
        if !(self.clip_value >= 0.0 && self.clip_value.is_finite()) {
            return bad(
                "clip_value",
                "a finite value >= 0 (0 disables)",
                shown(self.clip_value),
            );
        }
        if self.vf_coef < 0.0 {
            return bad("vf_coef", "a value >= 0", shown(self.vf_coef));
        }
        if !(self.target_kl > 0.0) {
            return bad("target_kl", "a value > 0", shown(self.target_kl));
        }
        if !(self.max_grad_norm > 0.0) {
            return bad("max_grad_norm", "a value > 0", shown(self.max_grad_norm));
        }
        if !(self.obs_clip > 0.0) {
            return bad("obs_clip", "a value > 0", shown(self.obs_clip));
        }
        if !(self.reward_scale > 0.0 && self.reward_scale.is_finite()) {
            return bad(
                "reward_scale",
                "a finite value > 0",
                shown(self.reward_scale),
            );
        }
        // e^±20 spans noise from 2e-9 to 5e8 in action units; past it the log-probs go
        // non-finite (and past f32's range libtorch's clamp panicked).
        for (key, v) in [
            ("log_std_min", self.log_std_min),
            ("log_std_max", self.log_std_max),
        ] {
            if !(-MAX_LOG_STD..=MAX_LOG_STD).contains(&v) {
                return bad(
                    key,
                    &format!(
                        "a value in [-{MAX_LOG_STD}, {MAX_LOG_STD}] (the log of the action \
                         noise's standard deviation)"
                    ),
                    shown(v),
                );
            }
        }
        if !(self.log_std_min < self.log_std_max) {
            return bad(
                "log_std_min",
                "less than log_std_max",
                shown(self.log_std_min),
            );
        }
        if !(self.log_std_min..=self.log_std_max).contains(&self.init_log_std) {
            return bad(
                "init_log_std",
                "a value within [log_std_min, log_std_max]",
                shown(self.init_log_std),
            );
        }
        if self.hidden_size <= 0 && self.arch == Arch::Gru {
            return bad(
                "hidden_size",
                "at least 1 for arch = \"gru\"",
                self.hidden_size.to_string(),
            );
        }
        if self.encoder_layers.iter().any(|&n| n <= 0) {
            return bad(
                "encoder_layers",
                "positive layer sizes",
                format!("{:?}", self.encoder_layers),
            );
        }
        if self.arch == Arch::Mlp && self.encoder_layers.is_empty() {
            return bad(
                "encoder_layers",
                "at least one layer for arch = \"mlp\"",
                "[]".into(),
            );
        }
        if self.n_steps == 0 || self.seq_len == 0 || !self.n_steps.is_multiple_of(self.seq_len) {
            return bad(
                "seq_len",
                &format!("a positive divisor of n_steps ({})", self.n_steps),
                self.seq_len.to_string(),
            );
        }
        if self.epochs == 0 {
            return bad("epochs", "at least 1", "0".into());
        }
        if self.minibatches == 0 || !self.num_chunks().is_multiple_of(self.minibatches) {
            return bad(
                "minibatches",
                &format!(
                    "a positive divisor of num_envs * n_steps / seq_len ({})",
                    self.num_chunks()
                ),
                self.minibatches.to_string(),
            );
        }
        if self.param_check_every == 0 {
            return bad("param_check_every", "at least 1", "0".into());
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every", "at least 1", "0".into());
        }
        Ok(())
    }

    /// The config as TOML text, as saved into a run directory.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("config serializes")
    }

    /// Checks a resumed run's config against the run's saved one. A resume restores the
    /// RNGs, the normalizer, the learning rate (except under the linear schedule, which
    /// recomputes it) and the network, so changing those keys would be written to
    /// `config.toml` without taking effect: refused. Keys that do take effect and change
    /// the run's course come back as notes ("key: old -> new"); the run's length and how
    /// it is computed may change freely.
    pub fn check_resume_of(&self, saved: &Config, run_config: &str) -> Result<Vec<String>> {
        const FREE: [&str; 9] = [
            "total_steps",
            "threads",
            "update_threads",
            "overlap",
            "device",
            "update_precision",
            "checkpoint_every",
            "keep_checkpoints",
            "param_check_every",
        ];
        const RESTORED: [&str; 4] = ["seed", "obs_norm", "obs_clip", "init_log_std"];
        const NETWORK: [&str; 6] = [
            "task",
            "arch",
            "encoder_layers",
            "hidden_size",
            "shared_trunk",
            "activation",
        ];
        let table =
            |c: &Config| -> toml::Table { toml::from_str(&c.to_toml()).expect("round-trips") };
        let (old, new) = (table(saved), table(self));
        let show =
            |t: &toml::Table, key: &str| t.get(key).map_or("unset".into(), |v| v.to_string());
        let mut notes = Vec::new();
        for key in known_keys() {
            if FREE.contains(&key) || old.get(key) == new.get(key) {
                continue;
            }
            let why = if RESTORED.contains(&key) {
                "a resume restores it from the checkpoint, so the change would not take effect"
            } else if key == "lr" && self.lr_schedule != LrSchedule::Linear {
                "a resume restores the learning rate from the checkpoint (only lr_schedule = \
                 \"linear\" recomputes it from lr)"
            } else if key == "task" {
                "the checkpoint was trained on the run's task"
            } else if NETWORK.contains(&key) {
                "the checkpoint's network was built with the run's value"
            } else {
                notes.push(format!("{key}: {} -> {}", show(&old, key), show(&new, key)));
                continue;
            };
            return Err(input_error(format!(
                "--resume: config key '{key}' = {} differs from the run's {} ({run_config}): \
                 {why}; start a new run to change it",
                show(&new, key),
                show(&old, key)
            )));
        }
        Ok(notes)
    }
}
