//! Evaluation: K episodes, episode k seeded with S + k (the seed report's pre-selected initial
//! observations), acting with the mean action unless asked to sample, or with a baseline actor.
use std::sync::Arc;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;
use tch::{Kind, Tensor};

use crate::env::{Env, Step, Task};
use crate::normalizer::ObsNormalizer;
use crate::policy::{starts_tensor, ActorCritic};
use crate::sim::Model;
use crate::vec_env::VecEnv;

/// A baseline actor that needs no training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Baseline {
    /// All-zero actions.
    Zero,
    /// Uniform actions within each actuator's ctrlrange (standard normal where unlimited).
    Random,
}

/// How a critic's output reads as a return: it learned the returns of the rewards times
/// `reward_scale`, discounted by `gamma`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValueUnits {
    /// The discount of the returns the critic learned.
    pub gamma: f64,
    /// The factor training multiplied the rewards by.
    pub reward_scale: f64,
}

impl ValueUnits {
    /// The units of a run trained with `cfg`.
    pub fn of(cfg: &crate::config::Config) -> Self {
        Self {
            gamma: cfg.gamma,
            reward_scale: cfg.reward_scale,
        }
    }

    /// The critic's output `raw` in the task's reward units.
    pub fn unscale(&self, raw: f64) -> f64 {
        raw / self.reward_scale
    }
}

/// Who picks the actions.
pub enum Actor<'a> {
    /// A trained policy with its observation statistics.
    Policy {
        /// The network.
        policy: &'a ActorCritic,
        /// Its observation normalizer.
        normalizer: &'a ObsNormalizer,
        /// Sample from the Gaussian instead of taking the mean.
        stochastic: bool,
        /// What its critic's values mean.
        units: ValueUnits,
    },
    /// A baseline.
    Baseline(Baseline),
}

/// The result of an evaluation, as printed by `eval --json`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EvalReport {
    /// Task name.
    pub task: String,
    /// Number of episodes.
    pub episodes: usize,
    /// Mean undiscounted return.
    pub mean_return: f64,
    /// Standard deviation of the returns.
    pub std_return: f64,
    /// Lowest return.
    pub min_return: f64,
    /// Highest return.
    pub max_return: f64,
    /// Mean episode length.
    pub mean_length: f64,
    /// Fraction of episodes that ended in a terminal state.
    pub terminated_frac: f64,
    /// Seed of episode 0.
    pub seed: u64,
    /// Returns of each episode, in seed order.
    pub returns: Vec<f64>,
    /// Locomotion tasks: mean over episodes of the per-episode mean forward (x) velocity, m/s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_forward_velocity: Option<f64>,
    /// `quadruped-command`: mean over episodes of the per-episode mean distance between the
    /// commanded and the achieved velocity (heading frame), m/s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_lin_vel_error: Option<f64>,
    /// `quadruped-command`: the same for the yaw rate's absolute error, rad/s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_yaw_rate_error: Option<f64>,
    /// Race-track tasks: fraction of episodes that reached the finish line.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub success_rate: Option<f64>,
}

/// The action index a baseline takes on a discrete task: uniform, or the one whose control
/// is closest to zero.
pub fn baseline_discrete(b: Baseline, table: &[f64], rng: &mut ChaCha8Rng) -> usize {
    match b {
        Baseline::Random => rng.random_range(0..table.len()),
        Baseline::Zero => (0..table.len())
            .min_by(|&i, &j| table[i].abs().total_cmp(&table[j].abs()))
            .unwrap_or(0),
    }
}

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpisodeEnd {
    /// It reached a terminal state.
    Terminated,
    /// It hit the task's time limit (or MuJoCo reset a blown-up state).
    Truncated,
    /// The caller's step limit cut it short.
    StepLimit,
}

impl EpisodeEnd {
    /// Lower-case name, as printed in logs.
    pub fn as_str(self) -> &'static str {
        match self {
            EpisodeEnd::Terminated => "terminated",
            EpisodeEnd::Truncated => "truncated",
            EpisodeEnd::StepLimit => "step limit",
        }
    }
}

/// Watches episodes as they run, seeing each env after every step (a replay recorder, say).
pub trait EpisodeObserver {
    /// Episode `k` starts, reset with `seed`; `obs` is its first observation.
    fn begin(&mut self, k: usize, seed: Option<u64>, env: &Env, obs: &[f32]) -> Result<()>;
    /// Episode `k` took one step with `action`; `env` holds the state after it, `obs` is
    /// the observation the step returned.
    fn step(&mut self, k: usize, env: &Env, action: &[f32], obs: &[f32], step: &Step)
        -> Result<()>;
    /// Episode `k` ended after `length` steps with return `ret`.
    fn end(&mut self, k: usize, ret: f64, length: u32, how: EpisodeEnd) -> Result<()>;
    /// The critic's estimate, in reward units, of the return discounted by `gamma` from the
    /// state in which episode `k` picks its next action; a policy actor gives one before each
    /// step, a baseline none.
    fn value(&mut self, _k: usize, _value: f64, _gamma: f64) -> Result<()> {
        Ok(())
    }
}

/// An observer that ignores everything.
pub struct NoObserver;

impl EpisodeObserver for NoObserver {
    fn begin(&mut self, _: usize, _: Option<u64>, _: &Env, _: &[f32]) -> Result<()> {
        Ok(())
    }
    fn step(&mut self, _: usize, _: &Env, _: &[f32], _: &[f32], _: &Step) -> Result<()> {
        Ok(())
    }
    fn end(&mut self, _: usize, _: f64, _: u32, _: EpisodeEnd) -> Result<()> {
        Ok(())
    }
}

/// The info terms whose per-episode means eval reports (as `mean_forward_velocity`,
/// `mean_lin_vel_error` and `mean_yaw_rate_error`), for the tasks that have them.
const EPISODE_MEANS: [&str; 3] = ["x_velocity", "lin_vel_error", "yaw_rate_error"];

/// Per-episode bookkeeping of one evaluation.
struct Tally {
    results: Vec<Option<(f64, u32, bool)>>,
    starts: Vec<bool>,
    /// Per episode, the sum of each of [`EPISODE_MEANS`] the task reports.
    sums: [Option<Vec<f64>>; 3],
    has_success: bool,
    successes: usize,
}

impl Tally {
    /// Notes each env's finished episode and the start flags after a step.
    fn record_step(
        &mut self,
        venv: &VecEnv,
        actions: &[f32],
        observer: &mut dyn EpisodeObserver,
    ) -> Result<()> {
        let a = actions.len() / venv.len();
        let d = venv.obs.len() / venv.len();
        for (e, r) in self.results.iter_mut().enumerate() {
            if r.is_some() {
                continue;
            }
            let st = venv.last_step(e);
            self.starts[e] = st.terminated || st.truncated;
            for (name, sums) in EPISODE_MEANS.iter().zip(&mut self.sums) {
                if let Some(s) = sums {
                    s[e] += venv.env(e).info(name).unwrap_or(0.0);
                }
            }
            let obs = &venv.obs[e * d..(e + 1) * d];
            observer.step(e, venv.env(e), &actions[e * a..(e + 1) * a], obs, &st)?;
            if let Some(ep) = venv.finished(e) {
                *r = Some((ep.ret, ep.length, ep.terminated));
                if self.has_success && venv.env(e).info("finished") == Some(1.0) {
                    self.successes += 1;
                }
                let how = if ep.terminated {
                    EpisodeEnd::Terminated
                } else {
                    EpisodeEnd::Truncated
                };
                observer.end(e, ep.ret, ep.length, how)?;
            }
        }
        Ok(())
    }
}

/// Runs `episodes` episodes in parallel envs, episode k reset with seed `seed + k`.
pub fn evaluate(
    task: Arc<dyn Task>,
    model: &Model,
    actor: &Actor,
    episodes: usize,
    seed: u64,
) -> Result<EvalReport> {
    evaluate_observed(task, model, actor, episodes, seed, None, &mut NoObserver)
}

/// [`evaluate`], showing every step to `observer`; with `step_limit`, episodes still running
/// after that many steps end there (and count with their partial return).
pub fn evaluate_observed(
    task: Arc<dyn Task>,
    model: &Model,
    actor: &Actor,
    episodes: usize,
    seed: u64,
    step_limit: Option<u32>,
    observer: &mut dyn EpisodeObserver,
) -> Result<EvalReport> {
    tch::set_num_threads(1);
    let _guard = tch::no_grad_guard();
    crate::env::check_model(task.as_ref(), model)?;
    let spec = task.spec().clone();
    let (b, d, a) = (episodes, spec.obs_dim, spec.act_dim);
    let ctrl = crate::env::action_ranges(task.as_ref(), model);
    let mut venv = VecEnv::new(task, model, b, 1)?;
    venv.hold_finished();
    venv.reset_with(|k| seed.wrapping_add(k as u64));
    for k in 0..b {
        observer.begin(
            k,
            Some(seed.wrapping_add(k as u64)),
            venv.env(k),
            &venv.obs[k * d..(k + 1) * d],
        )?;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut tally = Tally {
        results: vec![None; b],
        starts: vec![true; b],
        sums: EPISODE_MEANS.map(|t| spec.info_terms.contains(&t).then(|| vec![0.0f64; b])),
        has_success: spec.info_terms.contains(&"finished"),
        successes: 0,
    };
    let mut actions = vec![0f32; b * a];
    let mut norm = vec![0f32; b * d];
    let mut values = vec![0f32; b];
    let mut steps = 0u32;
    let mut state = match actor {
        Actor::Policy { policy, .. } => policy.zero_state(b as i64),
        Actor::Baseline(_) => Tensor::zeros([1, b as i64, 0], (Kind::Float, tch::Device::Cpu)),
    };
    while tally.results.iter().any(Option::is_none) {
        if step_limit.is_some_and(|n| steps >= n) {
            for (e, r) in tally.results.iter_mut().enumerate() {
                if r.is_none() {
                    let (ret, len) = venv.running(e);
                    *r = Some((ret, len, false));
                    observer.end(e, ret, len, EpisodeEnd::StepLimit)?;
                }
            }
            break;
        }
        steps += 1;
        match actor {
            Actor::Policy {
                policy,
                normalizer,
                stochastic,
                units,
            } => {
                normalizer.normalize_into(&venv.obs, &mut norm);
                let obs = Tensor::from_slice(&norm).view([1, b as i64, d as i64]);
                let out = policy.forward(&obs, &state, &starts_tensor(&tally.starts), false);
                out.value.contiguous().view([-1]).copy_data(&mut values, b);
                for (e, v) in values.iter().enumerate() {
                    if tally.results[e].is_none() {
                        observer.value(e, units.unscale(f64::from(*v)), units.gamma)?;
                    }
                }
                if policy.spec.discrete > 0 {
                    let n = policy.spec.discrete as usize;
                    let mut logits = vec![0f32; b * n];
                    out.mean
                        .contiguous()
                        .view([-1])
                        .copy_data(&mut logits, b * n);
                    for (x, row) in actions.iter_mut().zip(logits.chunks(n)) {
                        *x = if *stochastic {
                            crate::train::sample_categorical(
                                &crate::policy::log_softmax(row),
                                &mut rng,
                            )
                        } else {
                            crate::policy::argmax(row)
                        } as f32;
                    }
                    state = out.state;
                    venv.step(&actions)?;
                    tally.record_step(&venv, &actions, observer)?;
                    continue;
                }
                let mean = out.mean.contiguous().view([-1]);
                mean.copy_data(&mut actions, b * a);
                if *stochastic {
                    let std = policy.log_std().exp();
                    for (i, x) in actions.iter_mut().enumerate() {
                        let eps: f32 = StandardNormal.sample(&mut rng);
                        *x += std.double_value(&[(i % a) as i64]) as f32 * eps;
                    }
                }
                state = out.state;
            }
            Actor::Baseline(p) if !spec.discrete_ctrl.is_empty() => {
                for x in actions.iter_mut() {
                    *x = baseline_discrete(*p, spec.discrete_ctrl, &mut rng) as f32;
                }
            }
            Actor::Baseline(Baseline::Zero) => actions.iter_mut().for_each(|x| *x = 0.0),
            Actor::Baseline(Baseline::Random) => {
                for (i, x) in actions.iter_mut().enumerate() {
                    let [lo, hi] = ctrl[i % a];
                    *x = if lo.is_finite() && hi.is_finite() {
                        rng.random_range(lo..=hi) as f32
                    } else {
                        StandardNormal.sample(&mut rng)
                    };
                }
            }
        }
        venv.step(&actions)?;
        tally.record_step(&venv, &actions, observer)?;
    }
    let success_rate = tally.has_success.then(|| tally.successes as f64 / b as f64);
    let done: Vec<(f64, u32, bool)> = tally.results.iter().flatten().copied().collect();
    let returns: Vec<f64> = done.iter().map(|r| r.0).collect();
    let n = b as f64;
    let per_episode_mean = |sums: &Option<Vec<f64>>| {
        sums.as_ref()
            .map(|s| done.iter().zip(s).map(|(r, v)| v / r.1 as f64).sum::<f64>() / n)
    };
    let mean = returns.iter().sum::<f64>() / n;
    let var = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n;
    Ok(EvalReport {
        task: spec.name.to_string(),
        episodes: b,
        mean_return: mean,
        std_return: var.sqrt(),
        min_return: returns.iter().copied().fold(f64::INFINITY, f64::min),
        max_return: returns.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        mean_length: done.iter().map(|r| r.1 as f64).sum::<f64>() / n,
        terminated_frac: done.iter().filter(|r| r.2).count() as f64 / n,
        seed,
        mean_forward_velocity: per_episode_mean(&tally.sums[0]),
        mean_lin_vel_error: per_episode_mean(&tally.sums[1]),
        mean_yaw_rate_error: per_episode_mean(&tally.sums[2]),
        success_rate,
        returns,
    })
}
