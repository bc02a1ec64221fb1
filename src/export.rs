//! A trained actor as one TorchScript file, to run the policy outside gruppo: on a robot's
//! computer through libtorch, or in Python through `torch.jit.load`. The observation
//! normalizer, the actor's encoder, GRU and head, and the clamp of the action to each
//! actuator's range are traced into one `forward(obs, state)`, which returns the action and
//! the next state side by side in one f64 tensor (a traced method returns one value); a JSON
//! file beside it says what the inputs and outputs hold. The critic is left out: acting needs
//! none.
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use tch::{CModule, Kind, Tensor};

use crate::checkpoint::LoadedPolicy;
use crate::env::{Env, Task};

/// Version of the exported module's interface and of its metadata; a change to either that a
/// caller would notice raises it.
pub const FORMAT: u32 = 1;

/// Steps of the export's check (the module against the policy it came from).
const CHECK_STEPS: usize = 200;

/// What an exported policy takes and gives, written beside it as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExportMeta {
    /// [`FORMAT`] of the module and of this file.
    pub format: u32,
    /// gruppo version that exported it.
    pub gruppo_version: String,
    /// Task the policy was trained on; docs/TASKS.md gives its observation layout.
    pub task: String,
    /// The checkpoint folder it came from.
    pub checkpoint: String,
    /// Env steps the checkpoint had trained for.
    pub global_step: u64,
    /// The model the run trained on (`built-in` or its file).
    pub model: String,
    /// Network family (`gru` or `mlp`).
    pub arch: String,
    /// Width of `obs`: the task's raw observation, as gruppo's env returns it (f32).
    pub obs_dim: usize,
    /// Width of the action: the first `act_dim` columns of the output.
    pub act_dim: usize,
    /// Width of `state`: the actor's GRU state, zeros at an episode's start, and the last
    /// `state_size` columns of the output the next one; 0 for `mlp`.
    pub state_size: usize,
    /// Whether the module normalizes `obs` itself with the checkpoint's statistics (it
    /// always does when training did).
    pub obs_normalized: bool,
    /// Continuous tasks: each action value's range `[lo, hi]` (the actuator's ctrlrange; ±∞
    /// where unlimited), which the module clamps the mean action to. For a task that
    /// MuJoCo's actuators drive, the action is the `data.ctrl` gruppo writes.
    pub action_ranges: Vec<[f64; 2]>,
    /// Discrete tasks: the control each action index applies (the action is then one value,
    /// the index of the most likely action). Empty for continuous tasks.
    pub discrete_ctrl: Vec<f64>,
    /// The model's actuators, in action order.
    pub actuators: Vec<String>,
    /// Seconds between two actions: the model's timestep times `frame_skip`.
    pub control_dt_s: f64,
    /// Physics steps per action.
    pub frame_skip: usize,
    /// The export's own check: the module, loaded back from its file, gave exactly the
    /// policy's actions over this many steps of one env.
    pub checked_steps: usize,
}

/// Where the metadata of `module` goes: the same name with `.json`.
pub fn meta_path(module: &Path) -> PathBuf {
    module.with_extension("json")
}

/// Traces the actor of `loaded` into `out` (TorchScript) and writes its [`ExportMeta`] to
/// [`meta_path`]`(out)`, each whole. Before writing, the module is saved, loaded back and
/// run beside the policy on one env for [`CHECK_STEPS`] steps; any difference in an action
/// is an error and nothing is written.
pub fn export(loaded: &mut LoadedPolicy, task: &dyn Task, out: &Path) -> Result<ExportMeta> {
    tch::set_num_threads(1);
    let _guard = tch::no_grad_guard();
    // Traced tensors that need gradients cannot become the module's constants.
    loaded.policy.vs.freeze();
    let spec = task.spec().clone();
    let model = &loaded.model;
    let ranges = crate::env::action_ranges(task, model);
    let module = trace(loaded, &ranges, !spec.discrete_ctrl.is_empty())?;
    let partial = crate::output::Partial::new(out);
    module.save(partial.path()).map_err(|e| {
        anyhow::anyhow!(
            "writing {}: {e}{}",
            out.display(),
            crate::error::full_disk_note(out)
        )
    })?;
    let reloaded = CModule::load(partial.path())
        .with_context(|| format!("{}: loading the written module back", out.display()))?;
    let checked_steps = check(loaded, task, &reloaded, CHECK_STEPS)?;
    let meta = ExportMeta {
        format: FORMAT,
        gruppo_version: env!("CARGO_PKG_VERSION").to_string(),
        task: spec.name.to_string(),
        checkpoint: loaded.checkpoint.display().to_string(),
        global_step: loaded.global_step,
        model: model.source.clone(),
        arch: format!("{:?}", loaded.config.arch).to_lowercase(),
        obs_dim: spec.obs_dim,
        act_dim: spec.act_dim,
        state_size: loaded.policy.actor_state_size() as usize,
        obs_normalized: loaded.normalizer.enabled,
        action_ranges: if spec.discrete_ctrl.is_empty() {
            ranges
        } else {
            Vec::new()
        },
        discrete_ctrl: spec.discrete_ctrl.to_vec(),
        actuators: model.names(crate::sim::ObjKind::Actuator),
        control_dt_s: model.timestep_s() * spec.frame_skip as f64,
        frame_skip: spec.frame_skip,
        checked_steps,
    };
    let json = serde_json::to_string_pretty(&meta)? + "\n";
    crate::output::write_whole(&meta_path(out), json.as_bytes())?;
    partial.commit()?;
    Ok(meta)
}

/// The traced module: `forward(obs [B, obs_dim] f32, state [B, state_size]) -> [B, act_dim +
/// state_size] f64`, the action then the next state, for any B. The state may come in as f32
/// or as the f64 the output holds it in (which holds every f32 exactly).
fn trace(loaded: &LoadedPolicy, ranges: &[[f64; 2]], discrete: bool) -> Result<CModule> {
    let policy = &loaded.policy;
    let norm = &loaded.normalizer;
    let f64s = |v: Vec<f64>| Tensor::from_slice(&v);
    let mean = f64s(norm.mean.clone());
    // As `ObsNormalizer::normalize_into` computes it, in f64, so the numbers are the same.
    let std = f64s(norm.var.iter().map(|v| (v + 1e-8).sqrt()).collect());
    let lo = f64s(ranges.iter().map(|r| r[0]).collect());
    let hi = f64s(ranges.iter().map(|r| r[1]).collect());
    let (d, h) = (policy.spec.obs_dim, policy.actor_state_size());
    let example = [
        Tensor::zeros([1, d], (Kind::Float, tch::Device::Cpu)),
        Tensor::zeros([1, h], (Kind::Float, tch::Device::Cpu)),
    ];
    let mut forward = |xs: &[Tensor]| -> Vec<Tensor> {
        let x = if norm.enabled {
            ((xs[0].to_kind(Kind::Double) - &mean) / &std)
                .clamp(-norm.clip, norm.clip)
                .to_kind(Kind::Float)
        } else {
            xs[0].shallow_clone()
        };
        let h = xs[1].to_kind(Kind::Float).unsqueeze(0);
        let (head, next) = policy.actor_step(&x.unsqueeze(0), &h);
        let head = head.squeeze_dim(0);
        let action = if discrete {
            head.argmax(-1, true).to_kind(Kind::Double)
        } else {
            // As the env clamps each action to its range before it writes the control.
            head.to_kind(Kind::Double).maximum(&lo).minimum(&hi)
        };
        vec![Tensor::cat(
            &[action, next.squeeze_dim(0).to_kind(Kind::Double)],
            1,
        )]
    };
    CModule::create_by_tracing("gruppo_policy", "forward", &example, &mut forward)
        .context("tracing the policy into TorchScript")
}

/// Steps one env for `steps` steps (resetting it when an episode ends) on the actions of
/// `loaded`'s policy, as `eval` computes them, and checks that `module` gives each of them
/// exactly; returns `steps`.
pub fn check(
    loaded: &LoadedPolicy,
    task: &dyn Task,
    module: &CModule,
    steps: usize,
) -> Result<usize> {
    let _guard = tch::no_grad_guard();
    let task = crate::env::task_with(task.spec().name, loaded.config.task_params())?;
    let spec = task.spec().clone();
    let (d, a) = (spec.obs_dim, spec.act_dim);
    let ranges = crate::env::action_ranges(task.as_ref(), &loaded.model);
    let discrete = !spec.discrete_ctrl.is_empty();
    let policy = &loaded.policy;
    let mut env = Env::new(task, &loaded.model)?;
    let mut obs = env.reset(Some(0));
    let mut norm = vec![0f32; d];
    let mut state = policy.zero_state(1);
    let mut mstate = Tensor::zeros(
        [1, policy.actor_state_size()],
        (Kind::Float, tch::Device::Cpu),
    );
    let mut start = true;
    for step in 0..steps {
        loaded.normalizer.normalize_into(&obs, &mut norm);
        let x = Tensor::from_slice(&norm).view([1, 1, d as i64]);
        let starts = crate::policy::starts_tensor(&[start]);
        let out = policy.forward(&x, &state, &starts, false);
        let width = policy.spec.head_dim() as usize;
        let mut head = vec![0f32; width];
        out.mean.contiguous().view([-1]).copy_data(&mut head, width);
        let action: Vec<f64> = if discrete {
            vec![crate::policy::argmax(&head) as f64]
        } else {
            head.iter()
                .zip(&ranges)
                .map(|(&m, r)| (m as f64).clamp(r[0], r[1]))
                .collect()
        };
        let raw = Tensor::from_slice(&obs).view([1, d as i64]);
        let (got, next) = run(module, a, &raw, &mstate)?;
        if got != action {
            anyhow::bail!(
                "the exported module's action at step {step} is {got:?}; the policy's is \
                 {action:?}"
            );
        }
        state = out.state;
        mstate = next;
        let act: Vec<f32> = if discrete {
            vec![action[0] as f32]
        } else {
            head[..a].to_vec()
        };
        let t = env.step(&act)?;
        obs = t.obs;
        start = t.terminated || t.truncated;
        if start {
            obs = env.reset(Some(step as u64 + 1));
            state = policy.zero_state(1);
            mstate = mstate.zeros_like();
        }
    }
    Ok(steps)
}

/// One call of an exported module whose action is `act_dim` wide: the actions (row-major
/// `[B, act_dim]`) and the next state (`[B, state_size]`, f64).
pub fn run(
    module: &CModule,
    act_dim: usize,
    obs: &Tensor,
    state: &Tensor,
) -> Result<(Vec<f64>, Tensor)> {
    let out = module
        .forward_ts(&[obs, state])
        .context("running the exported module")?;
    let a = act_dim as i64;
    let width = out.size().get(1).copied().unwrap_or(0);
    if out.dim() != 2 || width < a || out.kind() != Kind::Double {
        anyhow::bail!(
            "the exported module returned a {:?} tensor of shape {:?}; expected f64 [B, {a} + \
             state size]",
            out.kind(),
            out.size()
        );
    }
    let action = Vec::<f64>::try_from(out.narrow(1, 0, a).contiguous().view([-1]))?;
    Ok((action, out.narrow(1, a, width - a)))
}
