//! A trained actor as one file, to run the policy outside gruppo: TorchScript (libtorch from
//! C++, `torch.jit.load` from Python) or ONNX (onnxruntime, and the runtimes robots deploy
//! with). Either holds the observation normalizer, the actor's encoder, GRU and head, and the
//! clamp of the action to each actuator's range; a JSON file beside it says what the inputs
//! and outputs hold. The TorchScript module is traced from the policy's own forward, and
//! returns the action and the next state side by side in one f64 tensor (tch's tracing gives
//! a method one return value); the ONNX graph is built from the weights. The critic is left
//! out: acting needs none.
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use prost::Message;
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
    /// The file's format.
    pub file_format: Format,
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
    /// The export's own check: over this many steps of one env, the file gave the policy's
    /// actions to within `max_action_difference` (exactly for TorchScript).
    pub checked_steps: usize,
    /// The largest difference between an exported action and the policy's in that check
    /// (continuous actions only).
    pub max_action_difference: f64,
}

/// Where the metadata of `module` goes: its name with `.json` added (`policy.pt.json`), so
/// that a TorchScript and an ONNX export of one checkpoint keep theirs apart.
pub fn meta_path(module: &Path) -> PathBuf {
    let mut name = module.as_os_str().to_owned();
    name.push(".json");
    PathBuf::from(name)
}

/// The file format of an exported policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// TorchScript (`torch.jit.load`, `torch::jit::load`): one method `forward(obs, state)`.
    Torchscript,
    /// ONNX (onnxruntime and the runtimes robots deploy with): inputs `obs`, `state`;
    /// outputs `action`, `next_state`.
    Onnx,
}

impl Format {
    /// The file extension of the format.
    pub fn extension(self) -> &'static str {
        match self {
            Format::Torchscript => "pt",
            Format::Onnx => "onnx",
        }
    }
}

/// Largest difference the ONNX check accepts between the graph's action and the policy's:
/// the graph's products sum in another order than libtorch's.
pub const ONNX_TOLERANCE: f64 = 1e-4;

/// Writes the actor of `loaded` to `out` in `format` and its [`ExportMeta`] to
/// [`meta_path`]`(out)`, each whole. Before anything is written the export is run beside the
/// policy on one env for [`CHECK_STEPS`] steps: TorchScript loaded back from its file must
/// give every action exactly, ONNX (read by [`OnnxRunner`], gruppo's reading of the operator
/// spec) within [`ONNX_TOLERANCE`] (and the same action index, but at a [`near_tie`]);
/// otherwise it is an error and nothing is written.
pub fn export(
    loaded: &mut LoadedPolicy,
    task: &dyn Task,
    out: &Path,
    format: Format,
) -> Result<ExportMeta> {
    tch::set_num_threads(1);
    let _guard = tch::no_grad_guard();
    // Traced tensors that need gradients cannot become the module's constants.
    loaded.policy.vs.freeze();
    let spec = task.spec().clone();
    let model = &loaded.model;
    let ranges = crate::env::action_ranges(task, model);
    let discrete = !spec.discrete_ctrl.is_empty();
    let a = spec.act_dim;
    let partial = crate::output::Partial::new(out);
    let write_error = |e: &dyn std::fmt::Display| {
        anyhow::anyhow!(
            "writing {}: {e}{}",
            out.display(),
            crate::error::full_disk_note(out)
        )
    };
    let max_difference = match format {
        Format::Torchscript => {
            let module = trace(loaded, &ranges, discrete)?;
            module.save(partial.path()).map_err(|e| write_error(&e))?;
            let reloaded = CModule::load(partial.path())
                .with_context(|| format!("{}: loading the written module back", out.display()))?;
            check(loaded, task, CHECK_STEPS, 0.0, |obs, state| {
                run(&reloaded, a, obs, state)
            })?
        }
        Format::Onnx => {
            let bytes = onnx_model(loaded, &ranges, discrete)?;
            let runner = OnnxRunner::new(&bytes, a)?;
            let diff = check(loaded, task, CHECK_STEPS, ONNX_TOLERANCE, |obs, state| {
                runner.run(obs, state)
            })?;
            std::fs::write(partial.path(), &bytes).map_err(|e| write_error(&e))?;
            diff
        }
    };
    let meta = ExportMeta {
        format: FORMAT,
        file_format: format,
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
        action_ranges: if discrete { Vec::new() } else { ranges },
        discrete_ctrl: spec.discrete_ctrl.to_vec(),
        actuators: model.names(crate::sim::ObjKind::Actuator),
        control_dt_s: model.timestep_s() * spec.frame_skip as f64,
        frame_skip: spec.frame_skip,
        checked_steps: CHECK_STEPS,
        max_action_difference: max_difference,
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
/// `loaded`'s policy, as `eval` computes them, and checks that `act` (an export: raw
/// observations `[1, obs_dim]` and its state in, the actions and next state out) gives each
/// of them within `tolerance`; returns the largest difference seen.
pub fn check(
    loaded: &LoadedPolicy,
    task: &dyn Task,
    steps: usize,
    tolerance: f64,
    mut act: impl FnMut(&Tensor, &Tensor) -> Result<(Vec<f64>, Tensor)>,
) -> Result<f64> {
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
    let zero = || {
        Tensor::zeros(
            [1, policy.actor_state_size()],
            (Kind::Float, tch::Device::Cpu),
        )
    };
    let mut export_state = zero();
    let mut start = true;
    let mut worst = 0f64;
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
        let (got, next) = act(&raw, &export_state)?;
        let diff = got
            .iter()
            .zip(&action)
            .map(|(g, w)| (g - w).abs())
            .fold(0f64, f64::max);
        let same = if discrete {
            got == action || (tolerance > 0.0 && near_tie(&head, got[0], action[0]))
        } else {
            diff <= tolerance
        };
        if got.len() != action.len() || !same {
            anyhow::bail!(
                "the exported policy's action at step {step} is {got:?}; the policy's is \
                 {action:?}"
            );
        }
        if !discrete {
            worst = worst.max(diff);
        }
        state = out.state;
        export_state = next.to_kind(Kind::Float);
        let act_now: Vec<f32> = if discrete {
            vec![action[0] as f32]
        } else {
            head[..a].to_vec()
        };
        let t = env.step(&act_now)?;
        obs = t.obs;
        start = t.terminated || t.truncated;
        if start {
            obs = env.reset(Some(step as u64 + 1));
            state = policy.zero_state(1);
            export_state = zero();
        }
    }
    Ok(worst)
}

/// Whether two action indices of a Categorical head with `logits` are a near-tie, which an
/// export whose sums differ in their last bits may break the other way.
pub fn near_tie(logits: &[f32], a: f64, b: f64) -> bool {
    let logit = |i: f64| logits.get(i as usize).copied().map(f64::from);
    matches!((logit(a), logit(b)), (Some(x), Some(y)) if (x - y).abs() <= NEAR_TIE)
}

/// Logits closer than this are a near-tie (see [`near_tie`]).
pub const NEAR_TIE: f64 = 1e-5;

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

/// The actor as an ONNX model: inputs `obs` (f32 `[batch, obs_dim]`) and, for a GRU,
/// `state` (f32 `[batch, hidden]`); outputs `action` (f64 `[batch, act_dim]`) and, for a GRU,
/// `next_state`. The same steps as the TorchScript module: the normalizer in f64, the
/// encoder (`Gemm` and `Elu` or `Tanh`), one `GRU` step (PyTorch's gates reordered to
/// ONNX's z, r, h, with `linear_before_reset`), the head, and the clamp or the argmax.
fn onnx_model(loaded: &LoadedPolicy, ranges: &[[f64; 2]], discrete: bool) -> Result<Vec<u8>> {
    use crate::onnx::{dtype, Attr, Graph};
    let policy = &loaded.policy;
    let spec = &policy.spec;
    let params: std::collections::HashMap<String, Tensor> =
        policy.named_params().into_iter().collect();
    let floats = |name: &str| -> Result<(Vec<i64>, Vec<f32>)> {
        let t = params
            .get(name)
            .with_context(|| format!("the policy has no parameter '{name}'"))?;
        Ok((t.size(), Vec::<f32>::try_from(t.contiguous().view([-1]))?))
    };
    let (d, h, a) = (spec.obs_dim, policy.actor_state_size(), spec.act_dim);
    let mut g = Graph::default();
    g.input("obs", dtype::FLOAT, d);
    if h > 0 {
        g.input("state", dtype::FLOAT, h);
    }
    let mut x = "obs".to_string();
    let norm = &loaded.normalizer;
    if norm.enabled {
        let std: Vec<f64> = norm.var.iter().map(|v| (v + 1e-8).sqrt()).collect();
        g.f64s("obs_mean", &[d], &norm.mean);
        g.f64s("obs_std", &[d], &std);
        g.f64s("obs_clip_lo", &[], &[-norm.clip]);
        g.f64s("obs_clip_hi", &[], &[norm.clip]);
        let to = |t| [("to", Attr::Int(t))];
        g.node(
            "Cast",
            &["obs"],
            &["obs_f64"],
            &to(i64::from(dtype::DOUBLE)),
        );
        g.node("Sub", &["obs_f64", "obs_mean"], &["obs_centred"], &[]);
        g.node("Div", &["obs_centred", "obs_std"], &["obs_scaled"], &[]);
        let clip_in = ["obs_scaled", "obs_clip_lo", "obs_clip_hi"];
        g.node("Clip", &clip_in, &["obs_clipped"], &[]);
        g.node(
            "Cast",
            &["obs_clipped"],
            &["x"],
            &to(i64::from(dtype::FLOAT)),
        );
        x = "x".into();
    }
    let linear = |g: &mut Graph, x: &str, param: &str, out: &str| -> Result<()> {
        let (wd, w) = floats(&format!("{param}.weight"))?;
        let (bd, b) = floats(&format!("{param}.bias"))?;
        g.f32s(&format!("{param}.weight"), &wd, &w);
        g.f32s(&format!("{param}.bias"), &bd, &b);
        let inputs = [x, &format!("{param}.weight"), &format!("{param}.bias")];
        g.node("Gemm", &inputs, &[out], &[("transB", Attr::Int(1))]);
        Ok(())
    };
    for i in 0..spec.encoder_layers.len() {
        let (pre, out) = (format!("enc{i}_pre"), format!("enc{i}"));
        linear(&mut g, &x, &format!("actor.enc{i}"), &pre)?;
        match spec.activation {
            crate::config::Activation::Elu => {
                g.node("Elu", &[&pre], &[&out], &[("alpha", Attr::Float(1.0))])
            }
            crate::config::Activation::Tanh => g.node("Tanh", &[&pre], &[&out], &[]),
        }
        x = out;
    }
    if h > 0 {
        // PyTorch stacks the gates r, z, n; ONNX z, r, h.
        let hs = h as usize;
        let reorder = |v: &[f32], row: usize| {
            [
                &v[hs * row..2 * hs * row],
                &v[..hs * row],
                &v[2 * hs * row..],
            ]
            .concat()
        };
        let (wd, wih) = floats("actor.gru.weight_ih_l0")?;
        let (_, whh) = floats("actor.gru.weight_hh_l0")?;
        let (_, bih) = floats("actor.gru.bias_ih_l0")?;
        let (_, bhh) = floats("actor.gru.bias_hh_l0")?;
        let input = wd[1];
        g.f32s("gru_W", &[1, 3 * h, input], &reorder(&wih, input as usize));
        g.f32s("gru_R", &[1, 3 * h, h], &reorder(&whh, hs));
        g.f32s(
            "gru_B",
            &[1, 6 * h],
            &[reorder(&bih, 1), reorder(&bhh, 1)].concat(),
        );
        g.i64s("axis0", &[1], &[0]);
        g.node("Unsqueeze", &[&x, "axis0"], &["gru_x"], &[]);
        g.node("Unsqueeze", &["state", "axis0"], &["gru_h0"], &[]);
        let gru_in = ["gru_x", "gru_W", "gru_R", "gru_B", "", "gru_h0"];
        let gru_attrs = [
            ("hidden_size", Attr::Int(h)),
            ("linear_before_reset", Attr::Int(1)),
        ];
        g.node("GRU", &gru_in, &["gru_y", "gru_h"], &gru_attrs);
        g.node("Squeeze", &["gru_h", "axis0"], &["next_state"], &[]);
        x = "next_state".into();
    }
    linear(&mut g, &x, "mean_head", "head")?;
    if discrete {
        let argmax = [("axis", Attr::Int(1)), ("keepdims", Attr::Int(1))];
        g.node("ArgMax", &["head"], &["index"], &argmax);
        let to = [("to", Attr::Int(i64::from(dtype::DOUBLE)))];
        g.node("Cast", &["index"], &["action"], &to);
    } else {
        g.f64s(
            "action_lo",
            &[a],
            &ranges.iter().map(|r| r[0]).collect::<Vec<_>>(),
        );
        g.f64s(
            "action_hi",
            &[a],
            &ranges.iter().map(|r| r[1]).collect::<Vec<_>>(),
        );
        let to = [("to", Attr::Int(i64::from(dtype::DOUBLE)))];
        g.node("Cast", &["head"], &["head_f64"], &to);
        g.node("Max", &["head_f64", "action_lo"], &["above_lo"], &[]);
        g.node("Min", &["above_lo", "action_hi"], &["action"], &[]);
    }
    g.output("action", dtype::DOUBLE, a);
    if h > 0 {
        g.output("next_state", dtype::FLOAT, h);
    }
    let name = format!("gruppo {:?} policy", spec.arch).to_lowercase();
    let metadata = [
        ("task", loaded.config.task.clone()),
        ("checkpoint", loaded.checkpoint.display().to_string()),
    ];
    Ok(g.into_model(&name, &metadata))
}

/// An ONNX graph as [`onnx_model`] writes them, run by gruppo's own reading of the ONNX
/// operators it uses (on libtorch's kernels). It is how `export` checks an ONNX file with no
/// ONNX runtime at hand; onnxruntime runs the same files in `benches/deploy_gymnasium.py`.
pub struct OnnxRunner {
    graph: crate::onnx::GraphProto,
    constants: std::collections::HashMap<String, Tensor>,
    act_dim: usize,
}

impl OnnxRunner {
    /// Reads the model `bytes` of a policy whose action is `act_dim` wide.
    pub fn new(bytes: &[u8], act_dim: usize) -> Result<Self> {
        use crate::onnx::dtype;
        let graph = crate::onnx::ModelProto::decode(bytes)?
            .graph
            .context("the ONNX model has no graph")?;
        let mut constants = std::collections::HashMap::new();
        for t in &graph.initializer {
            let kind = match t.data_type {
                dtype::FLOAT => Kind::Float,
                dtype::DOUBLE => Kind::Double,
                dtype::INT64 => Kind::Int64,
                other => anyhow::bail!("initializer '{}' has ONNX type {other}", t.name),
            };
            let v = Tensor::from_data_size(&t.raw_data, &t.dims, kind);
            constants.insert(t.name.clone(), v);
        }
        Ok(Self {
            graph,
            constants,
            act_dim,
        })
    }

    /// The operators of the graph's nodes, in order.
    pub fn ops(&self) -> Vec<&str> {
        self.graph.node.iter().map(|n| n.op_type.as_str()).collect()
    }

    /// The graph's input and output names.
    pub fn interface(&self) -> (Vec<&str>, Vec<&str>) {
        fn names(v: &[crate::onnx::ValueInfoProto]) -> Vec<&str> {
            v.iter().map(|i| i.name.as_str()).collect()
        }
        (names(&self.graph.input), names(&self.graph.output))
    }

    /// One call: the actions (row-major `[B, act_dim]`) and the next state (`[B, 0]` for a
    /// graph without one).
    pub fn run(&self, obs: &Tensor, state: &Tensor) -> Result<(Vec<f64>, Tensor)> {
        let mut values: std::collections::HashMap<&str, Tensor> = (self.constants.iter())
            .map(|(k, v)| (k.as_str(), v.shallow_clone()))
            .collect();
        evaluate(&self.graph, &mut values, self.act_dim, obs, state)
    }
}

/// Runs `graph`'s nodes on `values` (its constants) and the inputs.
fn evaluate<'g>(
    graph: &'g crate::onnx::GraphProto,
    values: &mut std::collections::HashMap<&'g str, Tensor>,
    act_dim: usize,
    obs: &Tensor,
    state: &Tensor,
) -> Result<(Vec<f64>, Tensor)> {
    use crate::onnx::dtype;
    values.insert("obs", obs.shallow_clone());
    values.insert("state", state.shallow_clone());
    for n in &graph.node {
        let input = |i: usize| -> Result<&Tensor> {
            let name = n.input.get(i).map_or("", String::as_str);
            values
                .get(name)
                .with_context(|| format!("{} node '{}': no value '{name}'", n.op_type, n.name))
        };
        let int = |name: &str| n.attribute.iter().find(|a| a.name == name).map(|a| a.i);
        let axes = || -> Result<Vec<i64>> { Ok(Vec::<i64>::try_from(input(1)?)?) };
        let out: Vec<Tensor> = match n.op_type.as_str() {
            "Cast" => {
                let kind = match int("to") {
                    Some(t) if t == i64::from(dtype::DOUBLE) => Kind::Double,
                    Some(t) if t == i64::from(dtype::FLOAT) => Kind::Float,
                    t => anyhow::bail!("Cast to ONNX type {t:?}"),
                };
                vec![input(0)?.to_kind(kind)]
            }
            "Sub" => vec![input(0)? - input(1)?],
            "Div" => vec![input(0)? / input(1)?],
            "Max" => vec![input(0)?.maximum(input(1)?)],
            "Min" => vec![input(0)?.minimum(input(1)?)],
            "Clip" => vec![input(0)?.maximum(input(1)?).minimum(input(2)?)],
            // Y = A · Bᵀ + C (alpha = beta = 1, transB = 1: the only form written).
            "Gemm" => vec![input(0)?.matmul(&input(1)?.tr()) + input(2)?],
            "Elu" => vec![input(0)?.elu()],
            "Tanh" => vec![input(0)?.tanh()],
            "Unsqueeze" => vec![input(0)?.unsqueeze(axes()?[0])],
            "Squeeze" => vec![input(0)?.squeeze_dim(axes()?[0])],
            "ArgMax" => vec![input(0)?.argmax(int("axis").unwrap_or(0), true)],
            "GRU" => {
                // ONNX's GRU, one direction, gates z, r, h, linear_before_reset = 1:
                // z = σ(x Wzᵀ + h Rzᵀ + Wbz + Rbz), r likewise,
                // h̃ = tanh(x Whᵀ + r ⊙ (h Rhᵀ + Rbh) + Wbh), h' = (1 − z) ⊙ h̃ + z ⊙ h.
                let (x, w, r, b) = (
                    input(0)?,
                    input(1)?.get(0),
                    input(2)?.get(0),
                    input(3)?.get(0),
                );
                let mut hidden = input(5)?.get(0);
                let gates = |m: &Tensor| m.chunk(3, 0);
                let (wg, rg, bg) = (gates(&w), gates(&r), b.chunk(6, 0));
                let mut ys = Vec::new();
                for t in 0..x.size()[0] {
                    let xt = x.get(t);
                    let part = |k: usize| xt.matmul(&wg[k].tr()) + &bg[k];
                    let rec = |k: usize, h: &Tensor| h.matmul(&rg[k].tr()) + &bg[3 + k];
                    let z = (part(0) + rec(0, &hidden)).sigmoid();
                    let rr = (part(1) + rec(1, &hidden)).sigmoid();
                    let cand = (part(2) + rr * rec(2, &hidden)).tanh();
                    hidden = (1.0 - &z) * cand + z * &hidden;
                    ys.push(hidden.unsqueeze(0));
                }
                vec![Tensor::stack(&ys, 0), hidden.unsqueeze(0)]
            }
            other => anyhow::bail!("ONNX operator {other} is not one export writes"),
        };
        for (name, v) in n.output.iter().zip(out) {
            values.insert(name, v);
        }
    }
    let action = values
        .get("action")
        .context("the ONNX graph has no output 'action'")?;
    let rows = action.size()[0];
    let next = match values.get("next_state") {
        Some(s) => s.shallow_clone(),
        None => Tensor::zeros([rows, 0], (Kind::Float, tch::Device::Cpu)),
    };
    if action.size() != [rows, act_dim as i64] {
        anyhow::bail!("the ONNX graph's action has shape {:?}", action.size());
    }
    Ok((Vec::<f64>::try_from(action.contiguous().view([-1]))?, next))
}
