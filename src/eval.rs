//! Evaluation: K episodes, episode k seeded with S + k (the seed report's pre-selected initial
//! observations), acting with the mean action unless asked to sample, or with a baseline actor.
use std::sync::Arc;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;
use tch::{Kind, Tensor};

use crate::env::Task;
use crate::normalizer::ObsNormalizer;
use crate::policy::ActorCritic;
use crate::sim::Model;
use crate::train::starts_tensor;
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

/// Notes each env's first finished episode and the start flags after a step.
fn record_step(
    venv: &VecEnv,
    results: &mut [Option<(f64, u32, bool)>],
    starts: &mut [bool],
    has_velocity: bool,
    vel_sum: &mut [f64],
) {
    for (e, r) in results.iter_mut().enumerate() {
        let st = venv.last_step(e);
        starts[e] = st.terminated || st.truncated;
        if r.is_none() && has_velocity {
            vel_sum[e] += venv.env(e).info("x_velocity").unwrap_or(0.0);
        }
        if r.is_none() {
            if let Some(ep) = venv.finished(e) {
                *r = Some((ep.ret, ep.length, ep.terminated));
            }
        }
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
    tch::set_num_threads(1);
    let _guard = tch::no_grad_guard();
    crate::env::check_model(task.as_ref(), model)?;
    let spec = task.spec().clone();
    let (b, d, a) = (episodes, spec.obs_dim, spec.act_dim);
    let mut venv = VecEnv::new(task, model, b, 1)?;
    venv.reset_with(|k| seed + k as u64);
    let ctrl = model.ctrl_range();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut results: Vec<Option<(f64, u32, bool)>> = vec![None; b];
    let mut actions = vec![0f32; b * a];
    let mut norm = vec![0f32; b * d];
    let mut starts = vec![true; b];
    let has_velocity = spec.info_terms.contains(&"x_velocity");
    let mut vel_sum = vec![0.0f64; b];
    let mut state = match actor {
        Actor::Policy { policy, .. } => policy.zero_state(b as i64),
        Actor::Baseline(_) => Tensor::zeros([1, b as i64, 0], (Kind::Float, tch::Device::Cpu)),
    };
    while results.iter().any(Option::is_none) {
        match actor {
            Actor::Policy {
                policy,
                normalizer,
                stochastic,
            } => {
                normalizer.normalize_into(&venv.obs, &mut norm);
                let obs = Tensor::from_slice(&norm).view([1, b as i64, d as i64]);
                let out = policy.forward(&obs, &state, &starts_tensor(&starts), false);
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
                    record_step(&venv, &mut results, &mut starts, has_velocity, &mut vel_sum);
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
        record_step(&venv, &mut results, &mut starts, has_velocity, &mut vel_sum);
    }
    let done: Vec<(f64, u32, bool)> = results.into_iter().flatten().collect();
    let returns: Vec<f64> = done.iter().map(|r| r.0).collect();
    let n = b as f64;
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
        mean_forward_velocity: has_velocity.then(|| {
            done.iter()
                .zip(&vel_sum)
                .map(|(r, v)| v / r.1 as f64)
                .sum::<f64>()
                / n
        }),
        returns,
    })
}
