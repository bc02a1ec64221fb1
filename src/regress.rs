//! Scripted rollouts and golden trajectories: `gruppo rollout` records exactly what an actor
//! did step by step, and `gruppo regress` pins such a trajectory in a golden file and checks
//! later runs against it, naming the first divergence.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::checkpoint::LoadedPolicy;
use crate::env::{Env, Task};
use crate::error::input_error;
use crate::eval::{EpisodeEnd, EpisodeObserver, NoObserver};
use crate::policy::starts_tensor;
use crate::sim::Model;
use crate::vec_env::derive_seed;

/// One env step as recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Step index within the segment, from 0.
    pub step: usize,
    /// Observation the step returned (after an episode end: the final observation).
    pub obs: Vec<f32>,
    /// Action given to the env (before clipping).
    pub action: Vec<f32>,
    /// Reward.
    pub reward: f64,
    /// Named reward terms.
    pub terms: BTreeMap<String, f64>,
    /// Terminal state reached.
    pub terminated: bool,
    /// Time limit reached.
    pub truncated: bool,
}

/// Refuses, in one line, a recording of `steps` steps whose records alone need more memory
/// than the machine has left: each holds its observation and action besides its fields.
fn ensure_records_fit(steps: u64, spec: &crate::env::TaskSpec) -> Result<()> {
    let per_step = std::mem::size_of::<StepRecord>() + 4 * (spec.obs_dim + spec.act_dim);
    crate::memory::ensure_fits(
        &format!("a recording of {steps} steps"),
        steps.saturating_mul(per_step as u64),
        crate::memory::available_bytes(),
        "lower --steps or --episodes",
    )
}

/// Who acts in a scripted rollout.
pub enum Actor<'a> {
    /// All-zero actions.
    Zero,
    /// Uniform in each actuator's ctrlrange, from a stream seeded by the rollout seed.
    Random,
    /// A trained policy, deterministic (mean action).
    Policy(&'a LoadedPolicy),
    /// A fixed action sequence, one row per step.
    Actions(&'a [Vec<f32>]),
    /// A trained policy whose own actions are recorded, while the env steps with the action of
    /// the same step in these records, where they have one. A golden check runs this way, so
    /// that the policy's rounding on another CPU (MKL and libtorch pick their kernels by the
    /// instruction set) is judged on the action alone and does not carry into the physics.
    PolicyOn(&'a LoadedPolicy, &'a [StepRecord]),
}

/// Runs `steps` env steps from `reset(seed)`, resetting (without reseeding) after each
/// episode end, and records every step.
pub fn record(
    task: Arc<dyn Task>,
    model: &Model,
    actor: &Actor,
    seed: u64,
    steps: usize,
) -> Result<Vec<StepRecord>> {
    record_observed(task, model, actor, seed, steps, &mut NoObserver)
}

/// [`record`], showing every step to `observer`; the episodes are numbered from 0.
pub fn record_observed(
    task: Arc<dyn Task>,
    model: &Model,
    actor: &Actor,
    seed: u64,
    steps: usize,
    observer: &mut dyn EpisodeObserver,
) -> Result<Vec<StepRecord>> {
    tch::set_num_threads(1);
    let _guard = tch::no_grad_guard();
    ensure_records_fit(steps as u64, task.spec())?;
    let ctrl = crate::env::action_ranges(task.as_ref(), model);
    let mut env = Env::new(task, model)?;
    let spec = env.spec().clone();
    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(seed, 0x0ac7));
    let mut obs = env.reset(Some(seed));
    let mut start = true;
    let (mut episode, mut ep_return, mut ep_len) = (0usize, 0.0f64, 0u32);
    observer.begin(episode, Some(seed), &env, &obs)?;
    let mut state = match actor {
        Actor::Policy(p) | Actor::PolicyOn(p, _) => Some(p.policy.zero_state(1)),
        _ => None,
    };
    let mut out = Vec::with_capacity(steps);
    for step in 0..steps {
        let discrete = spec.discrete_ctrl;
        let action: Vec<f32> = match actor {
            Actor::Zero if !discrete.is_empty() => {
                vec![
                    crate::eval::baseline_discrete(crate::eval::Baseline::Zero, discrete, &mut rng)
                        as f32,
                ]
            }
            Actor::Random if !discrete.is_empty() => {
                vec![crate::eval::baseline_discrete(
                    crate::eval::Baseline::Random,
                    discrete,
                    &mut rng,
                ) as f32]
            }
            Actor::Zero => vec![0.0; spec.act_dim],
            Actor::Random => ctrl
                .iter()
                .map(|&[lo, hi]| {
                    if lo.is_finite() && hi.is_finite() {
                        rng.random_range(lo..=hi) as f32
                    } else {
                        rng.random_range(-1.0..=1.0)
                    }
                })
                .collect(),
            Actor::Actions(rows) => rows.get(step).cloned().ok_or_else(|| {
                input_error(format!(
                    "the action file has {} rows; {steps} steps asked",
                    rows.len()
                ))
            })?,
            Actor::Policy(p) | Actor::PolicyOn(p, _) => {
                let mut norm = vec![0f32; obs.len()];
                p.normalizer.normalize_into(&obs, &mut norm);
                let o = Tensor::from_slice(&norm).view([1, 1, obs.len() as i64]);
                let h = state.take().expect("policy state");
                let fwd = p.policy.forward(&o, &h, &starts_tensor(&[start]), false);
                state = Some(fwd.state);
                let units = crate::eval::ValueUnits::of(&p.config);
                observer.value(
                    episode,
                    units.unscale(fwd.value.double_value(&[0, 0])),
                    units.gamma,
                )?;
                let h = p.policy.spec.head_dim() as usize;
                let mut head = vec![0f32; h];
                fwd.mean.contiguous().view([-1]).copy_data(&mut head, h);
                if discrete.is_empty() {
                    head
                } else {
                    vec![crate::policy::argmax(&head) as f32]
                }
            }
        };
        let applied = match actor {
            Actor::PolicyOn(_, rows) => rows.get(step).map_or(&action, |r| &r.action),
            _ => &action,
        };
        let t = env.step(applied)?;
        let st = crate::env::Step {
            reward: t.reward,
            terminated: t.terminated,
            truncated: t.truncated,
            sim_reset: false,
        };
        observer.step(episode, &env, applied, &t.obs, &st)?;
        ep_return += t.reward;
        ep_len += 1;
        out.push(StepRecord {
            step,
            obs: t.obs.clone(),
            action,
            reward: t.reward,
            terms: t.info.iter().map(|(n, v)| (n.to_string(), *v)).collect(),
            terminated: t.terminated,
            truncated: t.truncated,
        });
        start = t.terminated || t.truncated;
        if start {
            let how = if t.terminated {
                EpisodeEnd::Terminated
            } else {
                EpisodeEnd::Truncated
            };
            observer.end(episode, ep_return, ep_len, how)?;
            (episode, ep_return, ep_len) = (episode + 1, 0.0, 0);
        }
        obs = if start { env.reset(None) } else { t.obs };
        if start && step + 1 < steps {
            observer.begin(episode, None, &env, &obs)?;
        }
    }
    if ep_len > 0 {
        observer.end(episode, ep_return, ep_len, EpisodeEnd::StepLimit)?;
    }
    Ok(out)
}

/// Reads an action file: one action per line, as a JSON array or comma-separated numbers.
pub fn read_actions(path: &Path, act_dim: usize) -> Result<Vec<Vec<f32>>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| input_error(format!("{}: cannot read: {e}", path.display())))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let row: Option<Vec<f32>> = if line.starts_with('[') {
            serde_json::from_str(line).ok()
        } else {
            line.split(',').map(|x| x.trim().parse().ok()).collect()
        };
        let row = row.ok_or_else(|| {
            input_error(format!(
                "{}:{}: expected a JSON array or comma-separated numbers",
                path.display(),
                i + 1
            ))
        })?;
        if row.len() != act_dim {
            return Err(input_error(format!(
                "{}:{}: action has {} values, the task expects {act_dim}",
                path.display(),
                i + 1,
                row.len()
            )));
        }
        if let Some(k) = row.iter().position(|a| !a.is_finite()) {
            return Err(input_error(format!(
                "{}:{}: action value {} is {}; actions must be finite",
                path.display(),
                i + 1,
                k + 1,
                row[k]
            )));
        }
        rows.push(row);
    }
    Ok(rows)
}

/// Writes steps as CSV: step, obs_*, action_*, reward, one column per term, flags.
pub fn to_csv(steps: &[StepRecord]) -> String {
    let Some(first) = steps.first() else {
        return String::new();
    };
    let mut s = String::from("step");
    (0..first.obs.len()).for_each(|i| s += &format!(",obs_{i}"));
    (0..first.action.len()).for_each(|i| s += &format!(",action_{i}"));
    s += ",reward";
    first.terms.keys().for_each(|k| s += &format!(",{k}"));
    s += ",terminated,truncated\n";
    for r in steps {
        s += &r.step.to_string();
        r.obs
            .iter()
            .chain(&r.action)
            .for_each(|x| s += &format!(",{x}"));
        s += &format!(",{}", r.reward);
        r.terms.values().for_each(|x| s += &format!(",{x}"));
        s += &format!(",{},{}\n", r.terminated as u8, r.truncated as u8);
    }
    s
}

/// Which actor a golden was recorded with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GoldenPolicy {
    /// Zero actions.
    Zero,
    /// Seeded random actions.
    Random,
    /// A trained run's checkpoint.
    Run,
}

/// The golden file format this gruppo writes and reads.
pub const GOLDEN_FORMAT: u32 = 1;

/// A golden file: the inputs that matter and the trajectories they produced.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Golden {
    /// File format version.
    pub format: u32,
    /// gruppo version that recorded it.
    pub gruppo_version: String,
    /// The git commit that gruppo was built from, where known: the version stays the same
    /// across commits that change the converter, an env or the policy code.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gruppo_commit: Option<String>,
    /// MuJoCo version it ran on.
    pub mujoco_version: String,
    /// Task name.
    pub task: String,
    /// Model file (`None`: the task's built-in model).
    pub model_path: Option<String>,
    /// sha256 of the model text.
    pub model_sha256: String,
    /// sha256 of the compiled model ([`Model::compiled_sha256`]); goldens recorded before it
    /// existed have none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_compiled_sha256: Option<String>,
    /// The resolved config, as TOML.
    pub config: String,
    /// Seed of episode 0; segment k is reset with seed + k.
    pub seed: u64,
    /// Steps per segment.
    pub steps: usize,
    /// The actor.
    pub policy: GoldenPolicy,
    /// Run directory (relative paths resolve against the golden's folder first).
    pub run: Option<String>,
    /// Checkpoint folder used.
    pub checkpoint: Option<String>,
    /// sha256 of the checkpoint's `policy.safetensors`.
    pub checkpoint_sha256: Option<String>,
    /// One trajectory per episode.
    pub episodes: Vec<Vec<StepRecord>>,
}

/// Absolute/relative tolerance `|got − want| ≤ atol + rtol · |want|`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    /// Absolute part.
    pub atol: f64,
    /// Relative part.
    pub rtol: f64,
}

impl Tolerance {
    /// Physics fields (observations, rewards, terms).
    pub const PHYSICS: Tolerance = Tolerance {
        atol: 1e-9,
        rtol: 0.0,
    };
    /// Policy outputs (actions of a trained policy).
    pub const POLICY: Tolerance = Tolerance {
        atol: 1e-5,
        rtol: 0.0,
    };

    fn ok(&self, want: f64, got: f64) -> bool {
        (got - want).abs() <= self.atol + self.rtol * want.abs() || (want.is_nan() && got.is_nan())
    }
}

/// The first place where a re-run differs from a golden.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Divergence {
    /// Episode index.
    pub episode: usize,
    /// Step index.
    pub step: usize,
    /// Field name (`obs`, `action`, `reward`, `terms.<name>`, `terminated`, `truncated`,
    /// `length`).
    pub field: String,
    /// Index within a vector field.
    pub index: Option<usize>,
    /// Golden value.
    pub expected: String,
    /// Re-run value.
    pub got: String,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let idx = self.index.map_or(String::new(), |i| format!("[{i}]"));
        write!(
            f,
            "episode {}, step {}, field {}{idx}: expected {}, got {}",
            self.episode, self.step, self.field, self.expected, self.got
        )
    }
}

/// Outcome of comparing trajectories.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// Steps that matched in every field.
    pub matched: usize,
    /// Steps in the golden.
    pub total: usize,
    /// The first divergence, if any.
    pub first: Option<Divergence>,
}

/// Compares re-run trajectories against a golden's; `action_tol` applies to actions,
/// `physics_tol` to everything else.
pub fn compare(
    want: &[Vec<StepRecord>],
    got: &[Vec<StepRecord>],
    physics_tol: Tolerance,
    action_tol: Tolerance,
) -> Comparison {
    let total = want.iter().map(Vec::len).sum();
    let mut matched = 0;
    let mut first = None;
    for (e, (w_ep, g_ep)) in want.iter().zip(got).enumerate() {
        for (w, g) in w_ep.iter().zip(g_ep) {
            match step_divergence(e, w, g, physics_tol, action_tol) {
                None => matched += 1,
                Some(d) => {
                    first.get_or_insert(d);
                }
            }
        }
        // An episode that now ends sooner, or runs on past the golden's end.
        if g_ep.len() != w_ep.len() {
            first.get_or_insert(Divergence {
                episode: e,
                step: w_ep.len().min(g_ep.len()),
                field: "length".into(),
                index: None,
                expected: w_ep.len().to_string(),
                got: g_ep.len().to_string(),
            });
        }
    }
    if first.is_none() && want.len() != got.len() {
        first = Some(Divergence {
            episode: want.len().min(got.len()),
            step: 0,
            field: "episodes".into(),
            index: None,
            expected: want.len().to_string(),
            got: got.len().to_string(),
        });
    }
    Comparison {
        matched,
        total,
        first,
    }
}

fn step_divergence(
    e: usize,
    w: &StepRecord,
    g: &StepRecord,
    pt: Tolerance,
    at: Tolerance,
) -> Option<Divergence> {
    let d = |field: &str, index: Option<usize>, a: String, b: String| Divergence {
        episode: e,
        step: w.step,
        field: field.to_string(),
        index,
        expected: a,
        got: b,
    };
    for (field, wv, gv, tol) in [
        ("action", &w.action, &g.action, at),
        ("obs", &w.obs, &g.obs, pt),
    ] {
        if wv.len() != gv.len() {
            return Some(d(
                &format!("{field}.len"),
                None,
                wv.len().to_string(),
                gv.len().to_string(),
            ));
        }
        if let Some(i) = (0..wv.len()).find(|&i| !tol.ok(wv[i] as f64, gv[i] as f64)) {
            return Some(d(field, Some(i), wv[i].to_string(), gv[i].to_string()));
        }
    }
    if !pt.ok(w.reward, g.reward) {
        return Some(d(
            "reward",
            None,
            w.reward.to_string(),
            g.reward.to_string(),
        ));
    }
    for (name, &wv) in &w.terms {
        let gv = g.terms.get(name).copied().unwrap_or(f64::NAN);
        if !pt.ok(wv, gv) {
            return Some(d(
                &format!("terms.{name}"),
                None,
                wv.to_string(),
                gv.to_string(),
            ));
        }
    }
    if w.terminated != g.terminated {
        return Some(d(
            "terminated",
            None,
            w.terminated.to_string(),
            g.terminated.to_string(),
        ));
    }
    if w.truncated != g.truncated {
        return Some(d(
            "truncated",
            None,
            w.truncated.to_string(),
            g.truncated.to_string(),
        ));
    }
    None
}

/// Resolves a path stored in a golden: relative to the golden's folder if it exists there.
pub fn resolve_near(golden: &Path, stored: &str) -> PathBuf {
    let p = Path::new(stored);
    if p.is_absolute() {
        return p.to_path_buf();
    }
    let near = golden.parent().unwrap_or(Path::new(".")).join(p);
    if near.exists() {
        near
    } else {
        p.to_path_buf()
    }
}

/// Reads a golden file.
pub fn read_golden(path: &Path) -> Result<Golden> {
    let bytes = std::fs::read(path)
        .map_err(|e| input_error(format!("{}: cannot read golden: {e}", path.display())))?;
    let g: Golden =
        serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_slice(&bytes))
            .map_err(|e| {
                let at = match e.path().to_string() {
                    p if p == "." => String::new(),
                    p => format!("key '{p}': "),
                };
                input_error(format!(
                    "{}: not a gruppo golden file: {at}{}",
                    path.display(),
                    e.inner()
                ))
            })?;
    if g.format != GOLDEN_FORMAT {
        return Err(input_error(format!(
            "{}: golden format {}, this gruppo reads format {GOLDEN_FORMAT}",
            path.display(),
            g.format
        )));
    }
    // A golden without steps would pass every check while pinning nothing.
    if let Some(e) = g.episodes.iter().position(Vec::is_empty) {
        return Err(input_error(format!(
            "{}: episode {e} holds no steps; record the golden again",
            path.display()
        )));
    }
    if g.episodes.is_empty() {
        return Err(input_error(format!(
            "{}: holds no episodes; record the golden again",
            path.display()
        )));
    }
    // Every episode is recorded for exactly `steps` steps, so that is what a check re-runs.
    if let Some((e, ep)) = g
        .episodes
        .iter()
        .enumerate()
        .find(|(_, ep)| ep.len() != g.steps)
    {
        return Err(input_error(format!(
            "{}: key 'steps' is {} but episode {e} holds {} steps; record the golden again",
            path.display(),
            g.steps,
            ep.len()
        )));
    }
    Ok(g)
}

/// Writes a golden file atomically.
pub fn write_golden(path: &Path, g: &Golden) -> Result<()> {
    crate::output::write_whole(path, serde_json::to_string(g)?.as_bytes())
}

/// What a golden re-runs: everything but the trajectories.
#[derive(Debug, Clone)]
pub struct GoldenInputs {
    /// The resolved config (task, reset noise, ...). For `Run` it is the run's config.
    pub config: crate::config::Config,
    /// Model file (`None`: built-in).
    pub model_path: Option<PathBuf>,
    /// Seed of episode 0.
    pub seed: u64,
    /// Steps per episode segment.
    pub steps: usize,
    /// Number of segments; segment k resets with seed + k.
    pub episodes: usize,
    /// Actor.
    pub policy: GoldenPolicy,
    /// Run directory for `Run`.
    pub run: Option<PathBuf>,
    /// Checkpoint (default: the run's latest).
    pub checkpoint: Option<PathBuf>,
}

/// Trajectories and the hashes of what produced them.
pub struct Recorded {
    /// One trajectory per episode.
    pub episodes: Vec<Vec<StepRecord>>,
    /// sha256 of the model text.
    pub model_sha256: String,
    /// sha256 of the compiled model.
    pub model_compiled_sha256: String,
    /// Checkpoint folder used, and the sha256 of its weights.
    pub checkpoint: Option<(PathBuf, String)>,
}

/// Re-runs golden inputs; with `applied`, a policy's episodes step with the actions of these
/// (see [`Actor::PolicyOn`]).
pub fn run_inputs(x: &GoldenInputs, applied: Option<&[Vec<StepRecord>]>) -> Result<Recorded> {
    let loaded = match x.policy {
        GoldenPolicy::Run => {
            let run = x
                .run
                .as_deref()
                .ok_or_else(|| input_error("policy 'run' needs a run directory"))?;
            Some(crate::checkpoint::load_run_policy(
                run,
                x.checkpoint.as_deref(),
                &[],
                x.model_path.as_deref(),
            )?)
        }
        _ => None,
    };
    let cfg = loaded.as_ref().map_or(&x.config, |l| &l.config);
    let task = crate::env::task_with(&cfg.task, cfg.task_params())?;
    let model = match (&loaded, &x.model_path) {
        (Some(l), _) => l.model.clone(),
        (None, Some(p)) => Model::load_with(p, &cfg.urdf_options())?,
        (None, None) => crate::env::default_model(task.as_ref())?,
    };
    let actor = |k: usize| match (&loaded, applied) {
        (Some(l), Some(eps)) => Actor::PolicyOn(l, eps.get(k).map_or(&[], Vec::as_slice)),
        (Some(l), None) => Actor::Policy(l),
        (None, _) if x.policy == GoldenPolicy::Zero => Actor::Zero,
        (None, _) => Actor::Random,
    };
    ensure_records_fit(
        (x.episodes as u64).saturating_mul(x.steps as u64),
        task.spec(),
    )?;
    let episodes = (0..x.episodes)
        .map(|k| {
            record(
                task.clone(),
                &model,
                &actor(k),
                x.seed.wrapping_add(k as u64),
                x.steps,
            )
        })
        .collect::<Result<Vec<_>>>()?;
    let checkpoint = match &loaded {
        Some(l) => {
            let w = std::fs::read(l.checkpoint.join("policy.safetensors"))?;
            Some((l.checkpoint.clone(), crate::sim::sha256_hex(&w)))
        }
        None => None,
    };
    Ok(Recorded {
        episodes,
        model_sha256: model.sha256.clone(),
        model_compiled_sha256: model.compiled_sha256(),
        checkpoint,
    })
}

/// Records a golden; `run_label` is how the run path is stored (e.g. relative to the golden).
pub fn record_golden(x: &GoldenInputs, run_label: Option<String>) -> Result<Golden> {
    let r = run_inputs(x, None)?;
    let config = match x.policy {
        GoldenPolicy::Run => {
            let run = x.run.as_deref().expect("checked by run_inputs");
            std::fs::read_to_string(run.join("config.toml"))?
        }
        _ => x.config.to_toml(),
    };
    let task = toml::from_str::<crate::config::Config>(&config)
        .map(|c| c.task)
        .unwrap_or_default();
    Ok(Golden {
        format: GOLDEN_FORMAT,
        gruppo_version: env!("CARGO_PKG_VERSION").to_string(),
        gruppo_commit: option_env!("GRUPPO_GIT_COMMIT").map(str::to_string),
        mujoco_version: crate::sim::mujoco_version().to_string(),
        task,
        model_path: x.model_path.as_ref().map(|p| p.display().to_string()),
        model_sha256: r.model_sha256,
        model_compiled_sha256: Some(r.model_compiled_sha256),
        config,
        seed: x.seed,
        steps: x.steps,
        policy: x.policy,
        run: run_label,
        checkpoint: r.checkpoint.as_ref().map(|c| c.0.display().to_string()),
        checkpoint_sha256: r.checkpoint.map(|c| c.1),
        episodes: r.episodes,
    })
}

/// The inputs stored in a golden at `path`.
pub fn golden_inputs(path: &Path, g: &Golden) -> Result<GoldenInputs> {
    let source = format!("{}: stored config", path.display());
    let config = crate::config::ConfigBuilder::from_text(&g.config, &source)
        .and_then(|b| b.build(&source))
        .map_err(|e| {
            // Type errors name the source already; range errors name only the key.
            let msg = format!("{e:#}");
            if msg.starts_with(&source) {
                e
            } else {
                input_error(format!("{source}: {msg}"))
            }
        })?;
    if config.task != g.task {
        return Err(input_error(format!(
            "{}: key 'task' is '{}' but the stored config's task is '{}'",
            path.display(),
            g.task,
            config.task
        )));
    }
    let run = g.run.as_deref().map(|r| resolve_near(path, r));
    // The checkpoint is the run's latest at check time, so that swapping it is detected.
    Ok(GoldenInputs {
        config,
        model_path: g.model_path.as_deref().map(|m| resolve_near(path, m)),
        seed: g.seed,
        steps: g.steps,
        episodes: g.episodes.len(),
        policy: g.policy,
        run,
        checkpoint: None,
    })
}

/// Result of `regress check`.
pub struct CheckReport {
    /// Step-by-step comparison.
    pub comparison: Comparison,
    /// Likely causes found by comparing the inputs (a changed model or checkpoint, by hash) and
    /// the versions of MuJoCo and gruppo.
    pub causes: Vec<String>,
    /// The re-run, as a golden (for `--bless`).
    pub fresh: Golden,
}

/// The first 12 characters of a hash, as causes print it (a hand-edited golden's may be
/// shorter, or not hex at all).
fn short_hash(h: &str) -> String {
    h.chars().take(12).collect()
}

/// Re-runs a golden and compares; `tol` overrides both default tolerances.
pub fn check_golden(path: &Path, tol: Option<Tolerance>) -> Result<CheckReport> {
    let g = read_golden(path)?;
    let inputs = golden_inputs(path, &g)?;
    // What the golden names (its model, its run) may be gone: say which golden named it.
    let named = |e: anyhow::Error| {
        let msg = format!("{}: {e:#}", path.display());
        match e.downcast_ref::<crate::error::InputError>() {
            Some(_) => input_error(msg),
            None => anyhow::anyhow!(msg),
        }
    };
    let fresh = record_golden(&inputs, g.run.clone()).map_err(named)?;
    let (pt, at) = match tol {
        Some(t) => (t, t),
        None if g.policy == GoldenPolicy::Run => (Tolerance::PHYSICS, Tolerance::POLICY),
        None => (Tolerance::PHYSICS, Tolerance::PHYSICS),
    };
    // A policy is judged on its actions, and the physics on the golden's own actions: on
    // another CPU the first action can differ in its last bits, and fed back, that grows
    // past the physics tolerance within a few steps. `fresh` stays the closed-loop run
    // that `--bless` writes.
    let comparison = if g.policy == GoldenPolicy::Run {
        let on_golden = run_inputs(&inputs, Some(&g.episodes)).map_err(named)?;
        compare(&g.episodes, &on_golden.episodes, pt, at)
    } else {
        compare(&g.episodes, &fresh.episodes, pt, at)
    };
    let mut causes = Vec::new();
    let model_name = g.model_path.as_deref().unwrap_or("built-in model");
    // `None` for a golden recorded before the compiled digest existed.
    let compiles_the_same = g
        .model_compiled_sha256
        .as_ref()
        .zip(fresh.model_compiled_sha256.as_ref())
        .map(|(then, now)| then == now);
    if fresh.model_sha256 != g.model_sha256 {
        causes.push(format!(
            "the model changed: sha256 {} in the golden, {} now ({model_name})",
            short_hash(&g.model_sha256),
            short_hash(&fresh.model_sha256),
        ));
    } else if compiles_the_same == Some(false) {
        causes.push(format!(
            "the model compiles differently: its text is the golden's, but the compiled \
             model's sha256 is {} in the golden, {} now (a mesh file, gruppo's URDF converter \
             or MuJoCo changed; {model_name})",
            short_hash(g.model_compiled_sha256.as_deref().unwrap_or_default()),
            short_hash(fresh.model_compiled_sha256.as_deref().unwrap_or_default()),
        ));
    }
    if fresh.checkpoint_sha256 != g.checkpoint_sha256 {
        causes.push(format!(
            "the checkpoint changed: weights sha256 {} in the golden, {} now ({})",
            g.checkpoint_sha256
                .as_deref()
                .map_or("-".into(), short_hash),
            fresh
                .checkpoint_sha256
                .as_deref()
                .map_or("-".into(), short_hash),
            fresh.checkpoint.as_deref().unwrap_or("-")
        ));
    }
    // A new physics engine or trainer can change trajectories with the same inputs.
    for (what, then, now) in [
        ("MuJoCo", &g.mujoco_version, &fresh.mujoco_version),
        ("gruppo", &g.gruppo_version, &fresh.gruppo_version),
    ] {
        if then != now {
            causes.push(format!("{what} changed: {then} in the golden, {now} now"));
        }
    }
    if let (Some(then), Some(now)) = (&g.gruppo_commit, &fresh.gruppo_commit) {
        if then != now {
            let changed = if compiles_the_same == Some(true) {
                "the model compiles as it did, so its envs or policy code may have changed"
            } else {
                "its converter, envs or policy code may have changed"
            };
            causes.push(format!(
                "gruppo was built from another commit: {} in the golden, {} now ({changed})",
                short_hash(then),
                short_hash(now)
            ));
        }
    }
    Ok(CheckReport {
        comparison,
        causes,
        fresh,
    })
}
