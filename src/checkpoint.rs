//! Checkpoints: `checkpoints/step_<N>/` holding the weights and Adam moments (safetensors) and
//! everything else needed for an exact resume (JSON). Each is written under a temporary name
//! and renamed into place; `checkpoints/latest` names the newest and is replaced atomically.
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::adam::Adam;
use crate::error::input_error;
use crate::normalizer::ObsNormalizer;
use crate::policy::ActorCritic;
use crate::vec_env::SlotState;

/// The non-tensor part of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    /// gruppo version that wrote it.
    pub gruppo_version: String,
    /// Task the policy was trained on.
    pub task: String,
    /// Observation size of the policy.
    pub obs_dim: usize,
    /// Action size of the policy.
    pub act_dim: usize,
    /// Env steps taken so far.
    pub global_step: u64,
    /// Iterations completed.
    pub iteration: u64,
    /// Wall-clock seconds spent so far (the run's `wall_s` continues from here).
    pub wall_s: f64,
    /// Current learning rate.
    pub lr: f64,
    /// Adam step count.
    pub adam_t: i64,
    /// The run's minibatch-order stream.
    pub rng: ChaCha8Rng,
    /// Each env's action-noise stream (empty in checkpoints written before there was one).
    #[serde(default)]
    pub env_rngs: Vec<ChaCha8Rng>,
    /// Observation statistics.
    pub normalizer: ObsNormalizer,
    /// Every env's exact state.
    pub envs: Vec<SlotState>,
    /// Which envs start an episode at the next step.
    pub starts: Vec<bool>,
    /// Recurrent state of every env, `[B, state_size]` flattened.
    pub recurrent_state: Vec<f32>,
    /// The `--model` file the run trained on (`None`: the task's built-in model).
    #[serde(default)]
    pub model_path: Option<String>,
}

/// Folder holding a run's checkpoints.
pub fn checkpoints_dir(run: &Path) -> PathBuf {
    run.join("checkpoints")
}

/// A run's `step_N` checkpoint folders, oldest first.
fn by_step(run: &Path) -> std::io::Result<Vec<(u64, PathBuf)>> {
    let mut steps: Vec<(u64, PathBuf)> = fs::read_dir(checkpoints_dir(run))?
        .filter_map(|e| {
            let p = e.ok()?.path();
            let step = p
                .file_name()?
                .to_str()?
                .strip_prefix("step_")?
                .parse()
                .ok()?;
            Some((step, p))
        })
        .collect();
    steps.sort();
    Ok(steps)
}

/// The checkpoint `--checkpoint C` names: the folder C, or else the run's checkpoint of
/// that name (`step_N`, or `latest`, the file that names the newest), as users type it.
pub fn resolve(run: &Path, c: &Path) -> Result<PathBuf> {
    if c.is_dir() {
        return Ok(c.to_path_buf());
    }
    if c == Path::new("latest") {
        return latest(run);
    }
    let in_run = checkpoints_dir(run).join(c);
    if c.components().count() == 1 && in_run.is_dir() {
        return Ok(in_run);
    }
    let names: Vec<String> = by_step(run)
        .unwrap_or_default()
        .iter()
        .map(|(s, _)| format!("step_{s}"))
        .collect();
    let have = match names.as_slice() {
        [] => "none".to_string(),
        [one] => one.clone(),
        [first, .., last] => format!("{} of them, {first} to {last}", names.len()),
    };
    Err(input_error(format!(
        "{}: no such checkpoint; expected a checkpoint folder, or the name of one in {} \
         (it has: {have}; latest names the newest)",
        c.display(),
        checkpoints_dir(run).display()
    )))
}

/// Deletes all but the newest `keep` checkpoints (by step); 0 keeps all. The one `latest`
/// names is never deleted.
pub fn prune(run: &Path, keep: usize) -> Result<()> {
    if keep == 0 {
        return Ok(());
    }
    let latest = latest(run).ok();
    let steps = by_step(run)?;
    let n = steps.len().saturating_sub(keep);
    for (_, p) in steps.into_iter().take(n) {
        if Some(&p) != latest.as_ref() {
            fs::remove_dir_all(&p)
                .with_context(|| format!("removing old checkpoint {}", p.display()))?;
        }
    }
    Ok(())
}

/// Writes a checkpoint for `state.global_step` and points `latest` at it.
pub fn save(
    run: &Path,
    state: &TrainState,
    policy: &ActorCritic,
    adam: &Adam,
    config_toml: &str,
) -> Result<PathBuf> {
    let dir = checkpoints_dir(run);
    fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let name = format!("step_{}", state.global_step);
    let tmp = dir.join(format!(".tmp-{name}"));
    let fin = dir.join(&name);
    if tmp.exists() {
        fs::remove_dir_all(&tmp)?;
    }
    let written = write_checkpoint_files(&tmp, state, policy, adam, config_toml);
    if let Err(e) = written {
        // Leave nothing half-written behind (a full disk would stay full).
        let _ = fs::remove_dir_all(&tmp);
        return Err(e.context(format!("writing checkpoint {name} in {}", dir.display())));
    }
    if fin.exists() {
        fs::remove_dir_all(&fin)?;
    }
    fs::rename(&tmp, &fin)?;
    let latest_tmp = dir.join(".latest.tmp");
    fs::write(&latest_tmp, format!("{name}\n"))?;
    fs::rename(&latest_tmp, dir.join("latest"))?;
    Ok(fin)
}

fn write_checkpoint_files(
    tmp: &Path,
    state: &TrainState,
    policy: &ActorCritic,
    adam: &Adam,
    config_toml: &str,
) -> Result<()> {
    fs::create_dir_all(tmp)?;
    let params = policy.named_params();
    write_safetensors(&params, &tmp.join("policy.safetensors"))?;
    let mut moments: Vec<(String, Tensor)> = Vec::new();
    for ((name, m), v) in adam.names().iter().zip(&adam.m).zip(&adam.v) {
        moments.push((format!("m.{name}"), m.shallow_clone()));
        moments.push((format!("v.{name}"), v.shallow_clone()));
    }
    write_safetensors(&moments, &tmp.join("optimizer.safetensors"))?;
    fs::write(tmp.join("state.json"), serde_json::to_vec(state)?)?;
    fs::write(tmp.join("config.toml"), config_toml)?;
    Ok(())
}

/// `Tensor::write_safetensors`, with an I/O failure said as the OS says it ("No space left
/// on device (os error 28)"), where tch shows the error's debug form.
pub fn write_safetensors(tensors: &[(String, Tensor)], path: &Path) -> Result<()> {
    Tensor::write_safetensors(tensors, path).map_err(|e| match e {
        tch::TchError::SafeTensorError {
            err: safetensors::SafeTensorError::IoError(io),
            ..
        } => anyhow::anyhow!("{}: {io}", path.display()),
        e => e.into(),
    })
}

/// The checkpoint folder `latest` names in a run.
pub fn latest(run: &Path) -> Result<PathBuf> {
    let file = checkpoints_dir(run).join("latest");
    let name = fs::read_to_string(&file).map_err(|_| {
        input_error(format!(
            "{}: no checkpoint found (missing {})",
            run.display(),
            file.display()
        ))
    })?;
    let ckpt = checkpoints_dir(run).join(name.trim());
    if !ckpt.is_dir() {
        return Err(input_error(format!(
            "{}: names '{}', which is not a checkpoint folder",
            file.display(),
            name.trim()
        )));
    }
    Ok(ckpt)
}

/// The `--model` file a checkpoint's run trained on, loaded (`None`: the built-in model).
/// A URDF converts with the run's `cfg.urdf_options()`.
pub fn recorded_model(
    ckpt: &Path,
    state: &TrainState,
    cfg: &crate::config::Config,
) -> Result<Option<crate::sim::Model>> {
    let Some(p) = &state.model_path else {
        return Ok(None);
    };
    crate::sim::Model::load_with(Path::new(p), &cfg.urdf_options())
        .map(Some)
        .map_err(|e| {
            let state = ckpt.join("state.json");
            input_error(format!(
                "{}: the run trained on model {p}, which does not load (pass --model PATH if it \
                 moved): {e:#}",
                state.display()
            ))
        })
}

/// Reads the JSON state of a checkpoint.
pub fn load_state(ckpt: &Path) -> Result<TrainState> {
    let file = ckpt.join("state.json");
    if !ckpt.is_dir() {
        return Err(input_error(format!(
            "{}: no such checkpoint folder",
            ckpt.display()
        )));
    }
    if !file.exists() {
        return Err(input_error(format!(
            "{}: not a checkpoint folder (no state.json; checkpoints are RUN/checkpoints/step_N)",
            ckpt.display()
        )));
    }
    let bytes = fs::read(&file)
        .map_err(|e| input_error(format!("{}: cannot read checkpoint: {e}", file.display())))?;
    let state: TrainState = serde_json::from_slice(&bytes)
        .map_err(|e| input_error(format!("{}: corrupt checkpoint state: {e}", file.display())))?;
    state.inconsistency().map_or(Ok(state), |why| {
        Err(input_error(format!(
            "{}: corrupt checkpoint state: {why}",
            file.display()
        )))
    })
}

impl TrainState {
    /// What in the state contradicts itself or cannot have been written by a run (a
    /// negative learning rate, a normalizer of another size, ...): these would train wrongly
    /// or panic later. `None` when all is consistent.
    fn inconsistency(&self) -> Option<String> {
        let n = &self.normalizer;
        let envs = self.starts.len();
        let bad =
            |key: &str, want: &str, got: String| Some(format!("{key} = {got}: expected {want}"));
        if !(self.lr.is_finite() && self.lr >= 0.0) {
            return bad("lr", "a finite value >= 0", self.lr.to_string());
        }
        if !(self.wall_s.is_finite() && self.wall_s >= 0.0) {
            return bad("wall_s", "a finite value >= 0", self.wall_s.to_string());
        }
        if self.adam_t < 0 {
            return bad("adam_t", "a count >= 0", self.adam_t.to_string());
        }
        if self.iteration > self.global_step {
            return bad(
                "iteration",
                "at most global_step",
                self.iteration.to_string(),
            );
        }
        if n.mean.len() != self.obs_dim || n.var.len() != self.obs_dim {
            let got = format!("{} means and {} variances", n.mean.len(), n.var.len());
            return bad(
                "normalizer",
                &format!("obs_dim = {} of each", self.obs_dim),
                got,
            );
        }
        if !n.mean.iter().all(|m| m.is_finite())
            || !n.var.iter().all(|v| v.is_finite() && *v >= 0.0)
        {
            return Some(
                "normalizer: a mean or variance is not finite, or a variance is < 0".into(),
            );
        }
        if !(n.count.is_finite() && n.count >= 0.0) {
            return bad(
                "normalizer.count",
                "a finite value >= 0",
                n.count.to_string(),
            );
        }
        if n.clip.is_nan() || n.clip <= 0.0 {
            return bad("normalizer.clip", "a value > 0", n.clip.to_string());
        }
        if self.envs.len() != envs {
            return bad(
                "envs",
                &format!("one per entry of starts ({envs})"),
                self.envs.len().to_string(),
            );
        }
        if !(self.env_rngs.is_empty() || self.env_rngs.len() == envs) {
            let want = format!("one per env ({envs}), or none");
            return bad("env_rngs", &want, self.env_rngs.len().to_string());
        }
        if envs > 0 && !self.recurrent_state.len().is_multiple_of(envs) {
            let want = format!("a multiple of the {envs} envs");
            return bad(
                "recurrent_state",
                &want,
                self.recurrent_state.len().to_string(),
            );
        }
        None
    }
}

fn read_tensors(file: &Path) -> Result<Vec<(String, Tensor)>> {
    Tensor::read_safetensors(file).map_err(|e| {
        input_error(format!(
            "{}: corrupt or truncated checkpoint: {}",
            file.display(),
            e.to_string().lines().next().unwrap_or("")
        ))
    })
}

fn copy_named(file: &Path, dst: &[(String, Tensor)], src: Vec<(String, Tensor)>) -> Result<()> {
    let _guard = tch::no_grad_guard();
    let src: std::collections::HashMap<_, _> = src.into_iter().collect();
    for (name, t) in dst {
        let s = src
            .get(name)
            .ok_or_else(|| input_error(format!("{}: missing tensor '{name}'", file.display())))?;
        if s.size() != t.size() {
            return Err(input_error(format!(
                "{}: tensor '{name}' has shape {:?}, this policy expects {:?}",
                file.display(),
                s.size(),
                t.size()
            )));
        }
        // A run never saves a non-finite weight or moment (such updates are reverted), so
        // one here is damage, and it would only show later as NaN actions.
        if !bool::try_from(s.isfinite().all()).unwrap_or(false) {
            return Err(input_error(format!(
                "{}: tensor '{name}' holds a non-finite value",
                file.display()
            )));
        }
        t.shallow_clone().copy_(s);
    }
    Ok(())
}

/// Loads weights into `policy`, after checking that the checkpoint matches its sizes.
pub fn load_policy(
    ckpt: &Path,
    state: &TrainState,
    task: &str,
    policy: &ActorCritic,
) -> Result<()> {
    if state.task != task {
        return Err(input_error(format!(
            "{}: checkpoint was trained on task '{}', not '{task}'",
            ckpt.display(),
            state.task
        )));
    }
    let (obs, act) = (policy.spec.obs_dim as usize, policy.spec.act_dim as usize);
    if state.obs_dim != obs || state.act_dim != act {
        return Err(input_error(format!(
            "{}: checkpoint has observation size {} and action size {}; the task has {obs} and {act}",
            ckpt.display(),
            state.obs_dim,
            state.act_dim
        )));
    }
    let file = ckpt.join("policy.safetensors");
    copy_named(&file, &policy.named_params(), read_tensors(&file)?)
}

/// Loads Adam's moments and step count.
pub fn load_optimizer(ckpt: &Path, state: &TrainState, adam: &mut Adam) -> Result<()> {
    let file = ckpt.join("optimizer.safetensors");
    let mut dst = Vec::new();
    for ((name, m), v) in adam.names().iter().zip(&adam.m).zip(&adam.v) {
        dst.push((format!("m.{name}"), m.shallow_clone()));
        dst.push((format!("v.{name}"), v.shallow_clone()));
    }
    copy_named(&file, &dst, read_tensors(&file)?)?;
    adam.t = state.adam_t;
    Ok(())
}

/// A trained policy ready to act: its config, network and observation statistics.
pub struct LoadedPolicy {
    /// The run's config.
    pub config: crate::config::Config,
    /// The network with the checkpoint's weights.
    pub policy: ActorCritic,
    /// The checkpoint's observation statistics.
    pub normalizer: ObsNormalizer,
    /// The checkpoint folder it came from.
    pub checkpoint: PathBuf,
    /// Env steps the checkpoint had trained for.
    pub global_step: u64,
    /// The model the run trained on.
    pub model: crate::sim::Model,
}

/// Loads the policy of a run: `checkpoint` if given, else the one `latest` names; the model
/// is `model` if given, else the one the run trained on.
pub fn load_run_policy(
    run: &Path,
    checkpoint: Option<&Path>,
    overrides: &[String],
    model: Option<&Path>,
) -> Result<LoadedPolicy> {
    let cfg_file = run.join("config.toml");
    if !cfg_file.is_file() {
        return Err(input_error(format!(
            "{}: not a training run (no config.toml)",
            run.display()
        )));
    }
    let mut builder = crate::config::ConfigBuilder::from_file(&cfg_file)?;
    for s in overrides {
        builder = builder.set(s)?;
    }
    let config = builder.build(&cfg_file.display().to_string())?;
    let ckpt = match checkpoint {
        Some(c) => resolve(run, c)?,
        None => latest(run)?,
    };
    let state = load_state(&ckpt)?;
    let task = crate::env::task_with(&config.task, config.task_params())?;
    let model = match model {
        Some(p) => crate::sim::Model::load_with(p, &config.urdf_options())?,
        None => match recorded_model(&ckpt, &state, &config)? {
            Some(m) => m,
            None => crate::env::default_model(task.as_ref())?,
        },
    };
    crate::env::check_model(task.as_ref(), &model)?;
    let spec = task.spec();
    // The weights come from the checkpoint; the init seed does not matter.
    let policy = ActorCritic::new(crate::policy::PolicySpec::for_task(&config, spec), 0);
    load_policy(&ckpt, &state, &config.task, &policy)?;
    Ok(LoadedPolicy {
        config,
        policy,
        normalizer: state.normalizer,
        checkpoint: ckpt,
        global_step: state.global_step,
        model,
    })
}
