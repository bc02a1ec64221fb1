//! The training loop: collect a rollout with the current policy, compute GAE, run the PPO
//! update, then log metrics and write checkpoints. It owns the run's state explicitly so that
//! a checkpoint captures all of it and a resume continues the same curve.
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;
use tch::{Kind, Tensor};

use crate::checkpoint::{self, TrainState};
use crate::config::Config;
use crate::crew::Offer;
use crate::dist::{Comm, Single};
use crate::env::{self, Task};
use crate::error::input_error;
use crate::normalizer::ObsNormalizer;
use crate::policy::{
    gaussian_log_prob, log_softmax, ActorCritic, PolicySpec, StepRows, StepWeights,
};
use crate::ppo::{Ppo, UpdateStats};
use crate::precision::{Bf16Products, UpdatePrecision};
use crate::rollout::Rollout;
use crate::sim::Model;
use crate::vec_env::{derive_seed, Episode, VecEnv};

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Metrics {
    /// Iteration number, from 1.
    pub iteration: u64,
    /// Env steps so far.
    pub global_step: u64,
    /// Wall-clock seconds since the run started (timing field).
    pub wall_s: f64,
    /// Env steps per second while collecting (timing field).
    pub sps_collect: f64,
    /// Env steps per second of the update (timing field).
    pub sps_learn: f64,
    /// Mean return of episodes finished this iteration.
    pub episode_return_mean: Option<f64>,
    /// Mean length of episodes finished this iteration.
    pub episode_length_mean: Option<f64>,
    /// Episodes finished this iteration.
    pub episodes: u64,
    /// Clipped surrogate loss.
    pub policy_loss: f64,
    /// Value loss.
    pub value_loss: f64,
    /// Policy entropy.
    pub entropy: f64,
    /// Approximate KL.
    pub approx_kl: f64,
    /// Fraction of clipped ratios.
    pub clip_frac: f64,
    /// Explained variance of the values.
    pub explained_variance: Option<f64>,
    /// Learning rate.
    pub lr: f64,
    /// Mean action std.
    pub action_std_mean: f64,
    /// Minibatch updates skipped for non-finite loss or gradients.
    pub nan_skips: u64,
    /// Envs reset after a simulation blow-up (counted as truncated episodes).
    pub sim_resets: u64,
}

/// A training run in progress.
pub struct Trainer {
    /// The resolved config.
    pub cfg: Config,
    task: Arc<dyn Task>,
    collector: Collector,
    /// The policy being trained.
    pub policy: ActorCritic,
    ppo: Ppo,
    /// Minibatch order; the same on every rank.
    rng: ChaCha8Rng,
    comm: Rc<dyn Comm>,
    rollout: Rollout,
    /// With `overlap`: the report of the rollout now in `rollout` when it was collected
    /// during the last update, with the weights from before it (it waits for its update).
    ahead: Option<Ahead>,
    /// The spare rollout and behaviour weights, when `overlap` is on.
    overlap: Option<Overlap>,
    /// Learn the rollout in flight without collecting another (see [`Trainer::drain`]).
    drain_next: bool,
    /// With 2 or more threads, where the update offers each minibatch's critic half to a
    /// second thread: the collector once its rollout is in (`overlap`), else a helper
    /// started for the update.
    update_helper: Option<Arc<Offer>>,
    /// Env steps so far.
    pub global_step: u64,
    /// Iterations completed.
    pub iteration: u64,
    wall_offset_s: f64,
    started: Instant,
    /// The `--model` file, when the run does not use the task's built-in model.
    model_path: Option<String>,
}

/// What collecting a rollout reads and advances: the envs, their action-noise streams, the
/// recurrent state, the episode-start flags and the observation normalizer.
struct Collector {
    venv: VecEnv,
    normalizer: ObsNormalizer,
    /// Action noise, one stream per env, keyed by the env's index over all ranks.
    env_rngs: Vec<ChaCha8Rng>,
    /// The recurrent state entering the next step, `[B·state_size]`.
    state: Vec<f32>,
    starts: Vec<bool>,
}

/// A rollout collected ahead, with what its collection reported.
struct Ahead {
    episodes: Vec<Episode>,
    sim_resets: u64,
    collect_s: f64,
}

/// Sets its flag when dropped.
struct StopOnDrop<'a>(&'a std::sync::atomic::AtomicBool);

impl Drop for StopOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, std::sync::atomic::Ordering::Release);
    }
}

/// The second rollout buffer and the behaviour policy of the overlapped pipeline.
struct Overlap {
    spare: Rollout,
    behaviour: ActorCritic,
}

impl Collector {
    /// Collects one rollout; returns the episodes that finished during it and the number of
    /// simulation blow-ups.
    fn collect(
        &mut self,
        policy: &ActorCritic,
        rollout: &mut Rollout,
        cfg: &Config,
        comm: &dyn Comm,
    ) -> Result<(Vec<Episode>, u64)> {
        let _guard = tch::no_grad_guard();
        let (b, d, a) = (cfg.num_envs, rollout.obs_dim, rollout.act_dim);
        let s = rollout.state_size;
        let log_std = to_vec(&policy.log_std());
        let std: Vec<f32> = log_std.iter().map(|l| l.exp()).collect();
        let mut episodes = Vec::new();
        let mut sim_resets = 0u64;
        // Scratch reused by every step (only inference makes a few small buffers per step).
        let mut actions = vec![0f32; b * a];
        let mut final_norm = vec![0f32; b * d];
        let h = policy.spec.head_dim() as usize;
        let discrete = policy.spec.discrete > 0;
        let mut mean = vec![0f32; b * h];
        let mut value = vec![0f32; b];
        let mut final_value = vec![0f32; b];
        let mut next_state = vec![0f32; self.state.len()];
        let (mut scratch_mean, mut scratch_state) = (mean.clone(), next_state.clone());
        let no_starts = vec![false; b];
        // The weights are fixed while the rollout is collected.
        let steps = policy.step_weights();
        let steps = steps.as_ref();
        for t in 0..cfg.n_steps {
            let i0 = t * b;
            self.normalizer.update_across(&self.venv.obs, comm);
            let obs_row = &mut rollout.obs[i0 * d..(i0 + b) * d];
            self.normalizer.normalize_into(&self.venv.obs, obs_row);
            rollout.starts[i0..i0 + b].copy_from_slice(&self.starts);
            rollout.states[i0 * s..(i0 + b) * s].copy_from_slice(&self.state);
            let out = StepRows {
                mean: &mut mean,
                value: &mut value,
                state: &mut next_state,
            };
            infer(
                &mut self.venv,
                policy,
                steps,
                obs_row,
                &self.starts,
                &self.state,
                out,
            )?;
            for e in 0..b {
                if discrete {
                    let lsm = log_softmax(&mean[e * h..(e + 1) * h]);
                    let i = sample_categorical(&lsm, &mut self.env_rngs[e]);
                    actions[e] = i as f32;
                    rollout.log_probs[i0 + e] = lsm[i];
                    rollout.actions[i0 + e] = i as f32;
                    rollout.values[i0 + e] = value[e];
                    continue;
                }
                let row = e * a..(e + 1) * a;
                for k in 0..a {
                    let eps: f32 = StandardNormal.sample(&mut self.env_rngs[e]);
                    actions[e * a + k] = mean[e * a + k] + std[k] * eps;
                }
                rollout.log_probs[i0 + e] =
                    gaussian_log_prob(&mean[row.clone()], &log_std, &actions[row.clone()]);
                rollout.actions[(i0 + e) * a..(i0 + e + 1) * a].copy_from_slice(&actions[row]);
                rollout.values[i0 + e] = value[e];
            }
            self.venv.step(&actions)?;
            let mut any_truncated = false;
            for e in 0..b {
                let st = self.venv.last_step(e);
                let reward = (st.reward * cfg.reward_scale) as f32;
                if !reward.is_finite() && st.reward.is_finite() {
                    crate::bail_input!(
                        "config key 'reward_scale' = {:e} puts a reward of {} beyond \
                         f32's range; expected a scale that keeps rewards within ±{:.1e}",
                        cfg.reward_scale,
                        st.reward,
                        f32::MAX
                    );
                }
                rollout.rewards[i0 + e] = reward;
                rollout.terminated[i0 + e] = st.terminated;
                rollout.truncated[i0 + e] = st.truncated;
                rollout.final_values[i0 + e] = 0.0;
                any_truncated |= st.truncated;
                sim_resets += st.sim_reset as u64;
                self.starts[e] = st.terminated || st.truncated;
                if let Some(ep) = self.venv.finished(e) {
                    episodes.push(ep);
                }
            }
            if any_truncated {
                // Bootstrap a time-limit end from the value of the true final observation,
                // seen with the memory the episode built up.
                self.normalizer
                    .normalize_into(&self.venv.final_obs, &mut final_norm);
                let out = StepRows {
                    mean: &mut scratch_mean,
                    value: &mut final_value,
                    state: &mut scratch_state,
                };
                infer(
                    &mut self.venv,
                    policy,
                    steps,
                    &final_norm,
                    &no_starts,
                    &next_state,
                    out,
                )?;
                for (e, &ve) in final_value.iter().enumerate() {
                    if rollout.truncated[i0 + e] {
                        rollout.final_values[i0 + e] = ve;
                    }
                }
            }
            std::mem::swap(&mut self.state, &mut next_state);
        }
        let mut last_norm = vec![0f32; b * d];
        self.normalizer
            .normalize_into(&self.venv.obs, &mut last_norm);
        let mut last_values = vec![0f32; b];
        let out = StepRows {
            mean: &mut scratch_mean,
            value: &mut last_values,
            state: &mut scratch_state,
        };
        infer(
            &mut self.venv,
            policy,
            steps,
            &last_norm,
            &self.starts,
            &self.state,
            out,
        )?;
        rollout.last_values = last_values;
        Ok((episodes, sim_resets))
    }
}

/// The policy's inference for one step of every env, with the critic's half on an env
/// worker when there is one, since the workers have nothing else to do meanwhile. On a GPU
/// both halves are queued from this thread: there the kernels run asynchronously anyway.
fn infer(
    venv: &mut VecEnv,
    policy: &ActorCritic,
    steps: Option<&StepWeights>,
    obs: &[f32],
    starts: &[bool],
    state: &[f32],
    out: StepRows,
) -> Result<()> {
    if policy.device() != tch::Device::Cpu {
        return Ok(policy.infer_rows(steps, obs, starts, state, out, |a, b| {
            a();
            b();
            Ok::<(), crate::crew::HelperPanicked>(())
        })?);
    }
    Ok(policy.infer_rows(steps, obs, starts, state, out, |a, b| venv.run_beside(a, b))?)
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    let t = t
        .to_device(tch::Device::Cpu)
        .to_kind(Kind::Float)
        .contiguous()
        .view([-1]);
    let n = t.numel();
    let mut v = vec![0f32; n];
    t.copy_data(&mut v, n);
    v
}

/// Refuses a config whose training certainly needs more memory than the machine has left
/// (see [`crate::memory`]). It counts only what is surely allocated: the rollout and the
/// update's copy of it (one more with `overlap`), what a minibatch's forward keeps for its
/// backward, every parameter with its gradient and two Adam moments (and the update
/// workers' and `overlap`'s copies), and each env's `MjData`; times the `ranks_here` that
/// share this machine's memory.
pub fn check_memory(
    cfg: &Config,
    spec: &env::TaskSpec,
    model: &Model,
    ranks_here: usize,
) -> Result<()> {
    let policy = PolicySpec::for_task(cfg, spec);
    let steps = (cfg.num_envs as u128) * cfg.n_steps as u128;
    let ranks = match ranks_here {
        1 => String::new(),
        n => format!(", for each of the {n} ranks on this machine"),
    };
    crate::memory::ensure_fits(
        &format!(
            "this run (a rollout of num_envs x n_steps = {steps} steps in minibatches of {}, \
             a network of {} parameters, {} envs{ranks})",
            steps.div_ceil(cfg.minibatches as u128),
            policy.param_count(),
            cfg.num_envs
        ),
        memory_floor(cfg, spec, model).saturating_mul(ranks_here as u64),
        crate::memory::available_bytes(),
        "lower num_envs, n_steps, encoder_layers or hidden_size, or raise minibatches",
    )
}

/// Bytes that a run surely allocates (see [`check_memory`]), saturating.
pub fn memory_floor(cfg: &Config, spec: &env::TaskSpec, model: &Model) -> u64 {
    let policy = PolicySpec::for_task(cfg, spec);
    let steps = (cfg.num_envs as u64).saturating_mul(cfg.n_steps as u64);
    // Observation, action, recurrent state, and six scalars (log-prob, value, reward,
    // advantage, return, start) per step, in f32.
    let per_step =
        ((spec.obs_dim + spec.act_dim + 6) as u64).saturating_add(policy.state_size() as u64);
    let copies = if cfg.overlap { 3 } else { 2 };
    let rollout = steps.saturating_mul(per_step).saturating_mul(4 * copies);
    let minibatch = steps.div_ceil(cfg.minibatches as u64);
    let activations = minibatch
        .saturating_mul(policy.saved_floats_per_sample())
        .saturating_mul(4);
    let copies_of_params = (cfg.update_threads as u64 - 1) * 2 + cfg.overlap as u64;
    let network = policy
        .param_count()
        .saturating_mul(4 * (4 + copies_of_params));
    let envs = (cfg.num_envs as u64).saturating_mul(model.data_bytes());
    rollout
        .saturating_add(activations)
        .saturating_add(network)
        .saturating_add(envs)
}

impl Trainer {
    /// A fresh run: envs reset with seeds derived from `cfg.seed`, weights from torch's RNG
    /// seeded with it.
    pub fn new(cfg: Config, model: Option<Model>) -> Result<Self> {
        Self::with_comm(cfg, model, Rc::new(Single))
    }

    /// A fresh run as one rank of `comm`: this rank's envs are `rank·B .. (rank+1)·B` of all
    /// ranks' envs, seeded by that global index, and rank 0's initial weights are broadcast.
    pub fn with_comm(cfg: Config, model: Option<Model>, comm: Rc<dyn Comm>) -> Result<Self> {
        tch::set_num_threads(1);
        let first_env = (comm.rank() * cfg.num_envs) as u64;
        let task = env::task_with(&cfg.task, cfg.task_params())?;
        // Absolute, so that eval and replay find it from any folder.
        let model_path = model.as_ref().map(|m| {
            std::fs::canonicalize(&m.source)
                .map_or_else(|_| m.source.clone(), |p| p.display().to_string())
        });
        let model = match model {
            Some(m) => m,
            None => env::default_model(task.as_ref())?,
        };
        env::check_model(task.as_ref(), &model)?;
        let spec = task.spec().clone();
        anyhow::ensure!(
            !(cfg.overlap && comm.size() > 1),
            "overlap = true runs in one process; under MPI pass --threads 1 --set overlap=false"
        );
        check_memory(
            &cfg,
            &spec,
            &model,
            crate::dist::ranks_on_this_machine(&*comm),
        )?;
        let mut venv = VecEnv::new(task.clone(), &model, cfg.num_envs, cfg.env_threads())?;
        venv.reset_with(|i| derive_seed(cfg.seed, first_env + i as u64));
        let policy = ActorCritic::new(PolicySpec::for_task(&cfg, &spec), cfg.seed as i64)
            .on(cfg.device.torch());
        let mut ppo = Ppo::new(&policy, &cfg);
        if comm.size() > 1 {
            let mut params = ppo.adam.flat_params();
            comm.broadcast(&mut params);
            ppo.adam.set_flat_params(&params);
        }
        let noise_seed = derive_seed(cfg.seed, u64::MAX - 1);
        let env_rngs = (0..cfg.num_envs as u64)
            .map(|i| ChaCha8Rng::seed_from_u64(derive_seed(noise_seed, first_env + i)))
            .collect();
        let state = vec![0f32; cfg.num_envs * policy.spec.state_size() as usize];
        let new_rollout = || {
            Rollout::new(
                cfg.n_steps,
                cfg.num_envs,
                spec.obs_dim,
                spec.act_dim,
                policy.spec.state_size() as usize,
            )
        };
        let rollout = new_rollout();
        let overlap = cfg.overlap.then(|| Overlap {
            spare: new_rollout(),
            behaviour: ActorCritic::new(policy.spec.clone(), 0).on(policy.device()),
        });
        // Only without update workers: their threads already fill the cores.
        let update_helper =
            (cfg.threads >= 2 && cfg.update_threads == 1 && policy.critic_is_separate())
                .then(|| Arc::new(Offer::default()));
        if let Some(offer) = &update_helper {
            ppo.set_helper(offer.clone());
        }
        Ok(Self {
            collector: Collector {
                venv,
                normalizer: ObsNormalizer::new(spec.obs_dim, cfg.obs_clip, cfg.obs_norm),
                env_rngs,
                state,
                starts: vec![true; cfg.num_envs],
            },
            rng: ChaCha8Rng::seed_from_u64(derive_seed(cfg.seed, u64::MAX)),
            comm,
            task,
            policy,
            ppo,
            rollout,
            ahead: None,
            overlap,
            update_helper,
            drain_next: false,
            global_step: 0,
            iteration: 0,
            wall_offset_s: 0.0,
            started: Instant::now(),
            model_path,
            cfg,
        })
    }

    /// Continues from a checkpoint folder exactly where it was written.
    pub fn resume(cfg: Config, model: Option<Model>, ckpt: &Path) -> Result<Self> {
        Self::resume_with_comm(cfg, model, ckpt, Rc::new(Single))
    }

    /// [`Trainer::resume`] as one rank of `comm`: every rank reads the checkpoint (the run
    /// folder must be visible to all) and takes its own envs' part of it.
    pub fn resume_with_comm(
        cfg: Config,
        model: Option<Model>,
        ckpt: &Path,
        comm: Rc<dyn Comm>,
    ) -> Result<Self> {
        let mut t = Self::with_comm(cfg, model, comm)?;
        let st = checkpoint::load_state(ckpt)?;
        checkpoint::load_policy(ckpt, &st, &t.cfg.task, &t.policy)?;
        checkpoint::load_optimizer(ckpt, &st, &mut t.ppo.adam)?;
        let (b, ranks) = (t.cfg.num_envs, t.comm.size());
        if st.starts.len() != b * ranks {
            return Err(input_error(format!(
                "{}: checkpoint has {} envs, this run has {} (num_envs = {b} on each of \
                 {ranks} rank(s))",
                ckpt.display(),
                st.starts.len(),
                b * ranks
            )));
        }
        let mine = t.comm.rank() * b..(t.comm.rank() + 1) * b;
        t.collector
            .venv
            .restore(&st.envs[mine.clone()])
            .map_err(|e| input_error(format!("{}: {e:#}", ckpt.display())))?;
        t.collector.starts = st.starts[mine.clone()].to_vec();
        let s = t.policy.spec.state_size() as usize;
        if st.recurrent_state.len() != b * ranks * s {
            return Err(input_error(format!(
                "{}: recurrent state size does not match the policy",
                ckpt.display()
            )));
        }
        t.collector.state = st.recurrent_state[mine.start * s..mine.end * s].to_vec();
        if st.env_rngs.len() == b * ranks {
            t.collector.env_rngs = st.env_rngs[mine].to_vec();
        } else {
            eprintln!(
                "warning: {}: no action-noise streams in this checkpoint (written by gruppo {}); \
                 starting fresh ones",
                ckpt.display(),
                st.gruppo_version
            );
        }
        t.collector.normalizer = st.normalizer;
        t.rng = st.rng;
        t.ppo.lr = st.lr;
        t.global_step = st.global_step;
        t.iteration = st.iteration;
        t.wall_offset_s = st.wall_s;
        Ok(t)
    }

    /// This process's rank (0 without MPI); only rank 0 writes files.
    pub fn rank(&self) -> usize {
        self.comm.rank()
    }

    /// Env steps one iteration adds over all ranks.
    pub fn steps_per_iter(&self) -> u64 {
        self.cfg.steps_per_iter() * self.comm.size() as u64
    }

    /// A hash of the parameters, for comparing ranks.
    pub fn params_hash(&self) -> u64 {
        let bytes: Vec<u8> = self
            .ppo
            .adam
            .flat_params()
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let digest = crate::sim::sha256_hex(&bytes);
        u64::from_str_radix(&digest[..16], 16).expect("sha256 hex")
    }

    /// Errors out when some rank's parameters differ from rank 0's.
    pub fn check_params_in_sync(&self) -> Result<()> {
        let hashes = self.comm.allgather_u64(self.params_hash());
        let off: Vec<usize> = (1..hashes.len())
            .filter(|&r| hashes[r] != hashes[0])
            .collect();
        anyhow::ensure!(
            off.is_empty(),
            "iteration {}: the parameters of rank(s) {off:?} differ from rank 0's \
             (hashes {hashes:016x?}); the ranks no longer train one policy",
            self.iteration
        );
        Ok(())
    }

    /// Runs one deterministic episode of the current policy (seed 0, as `eval` episode 0),
    /// at most `step_limit` steps, showing it to `observer`. Training state is untouched.
    pub fn replay(
        &self,
        step_limit: Option<u32>,
        observer: &mut dyn crate::eval::EpisodeObserver,
    ) -> Result<crate::eval::EvalReport> {
        let actor = crate::eval::Actor::Policy {
            policy: &self.policy,
            normalizer: &self.collector.normalizer,
            stochastic: false,
            units: crate::eval::ValueUnits::of(&self.cfg),
        };
        let model = self.collector.venv.env(0).sim().model().clone();
        crate::eval::evaluate_observed(
            self.task.clone(),
            &model,
            &actor,
            1,
            0,
            step_limit,
            observer,
        )
    }

    /// True once `total_steps` have been taken.
    pub fn done(&self) -> bool {
        self.global_step >= self.cfg.total_steps
    }

    fn wall_s(&self) -> f64 {
        self.wall_offset_s + self.started.elapsed().as_secs_f64()
    }

    /// Runs one collect + update iteration and returns its metrics.
    pub fn iterate(&mut self) -> Result<Metrics> {
        let Ahead {
            episodes,
            sim_resets,
            collect_s,
        } = match self.ahead.take() {
            Some(ahead) => ahead,
            None => {
                let t0 = Instant::now();
                let (episodes, sim_resets) = self.collector.collect(
                    &self.policy,
                    &mut self.rollout,
                    &self.cfg,
                    self.comm.as_ref(),
                )?;
                self.rollout.off_policy = false;
                Ahead {
                    episodes,
                    sim_resets,
                    collect_s: t0.elapsed().as_secs_f64(),
                }
            }
        };
        self.rollout
            .compute_returns(self.cfg.gamma, self.cfg.gae_lambda);
        let progress = self.global_step as f64 / self.cfg.total_steps as f64;
        let (stats, learn_s): (UpdateStats, f64) = if self.collects_ahead() {
            self.update_and_collect_ahead(progress)?
        } else {
            let t1 = Instant::now();
            let stats = self.update_with_helper(progress)?;
            (stats, t1.elapsed().as_secs_f64())
        };
        self.drain_next = false;
        let steps = self.steps_per_iter();
        self.global_step += steps;
        self.iteration += 1;
        if self.comm.size() > 1
            && self
                .iteration
                .is_multiple_of(self.cfg.param_check_every as u64)
        {
            self.check_params_in_sync()?;
        }
        // Episode statistics over all ranks: [count, Σ return, Σ length, sim resets].
        let mut ep = [
            episodes.len() as f64,
            episodes.iter().map(|e| e.ret).sum(),
            episodes.iter().map(|e| e.length as f64).sum(),
            sim_resets as f64,
        ];
        self.comm.allreduce_sum(&mut ep);
        let mean = |sum: f64| (ep[0] > 0.0).then(|| sum / ep[0]);
        Ok(Metrics {
            iteration: self.iteration,
            global_step: self.global_step,
            wall_s: self.wall_s(),
            sps_collect: steps as f64 / collect_s.max(1e-9),
            sps_learn: steps as f64 / learn_s.max(1e-9),
            episode_return_mean: mean(ep[1]),
            episode_length_mean: mean(ep[2]),
            episodes: ep[0] as u64,
            policy_loss: stats.policy_loss,
            value_loss: stats.value_loss,
            entropy: stats.entropy,
            approx_kl: stats.approx_kl,
            clip_frac: stats.clip_frac,
            explained_variance: stats
                .explained_variance
                .is_finite()
                .then_some(stats.explained_variance),
            lr: stats.lr,
            action_std_mean: stats.action_std_mean,
            nan_skips: stats.nan_skips,
            sim_resets: ep[3] as u64,
        })
    }

    /// The update on this thread, with a helper thread for the critic halves when there is
    /// a second thread to spare.
    fn update_with_helper(&mut self, progress: f64) -> Result<UpdateStats> {
        // Collection is over, so nothing else multiplies while the switch is on; eval,
        // regress and the next rollout see f32 products again.
        let _bf16 = (self.cfg.update_precision == UpdatePrecision::Bf16
            && self.policy.device() == tch::Device::Cpu)
            .then(Bf16Products::on);
        let (ppo, policy, rollout, cfg, rng) = (
            &mut self.ppo,
            &self.policy,
            &self.rollout,
            &self.cfg,
            &mut self.rng,
        );
        let comm = self.comm.as_ref();
        let Some(offer) = &self.update_helper else {
            return ppo.update(policy, rollout, cfg, progress, rng, comm);
        };
        let done = std::sync::atomic::AtomicBool::new(false);
        std::thread::scope(|scope| {
            std::thread::Builder::new()
                .name("update-helper".into())
                .spawn_scoped(scope, || {
                    tch::set_num_threads(1);
                    offer.volunteer(|| done.load(std::sync::atomic::Ordering::Acquire));
                })
                .map_err(|e| anyhow::anyhow!("starting the update helper thread: {e}"))?;
            // Stops the helper however the update ends, a panic included.
            let _stop = StopOnDrop(&done);
            ppo.update(policy, rollout, cfg, progress, rng, comm)
        })
    }

    /// Whether this iteration's update runs beside the collection of the next rollout: with
    /// `overlap`, unless a checkpoint or the end of the run follows it (so that every
    /// checkpoint holds no rollout in flight and a resume continues the same curve) or a
    /// drain was asked for.
    fn collects_ahead(&self) -> bool {
        let next = self.iteration + 1;
        self.overlap.is_some()
            && !self.drain_next
            && !next.is_multiple_of(self.cfg.checkpoint_every as u64)
            && self.global_step + self.steps_per_iter() < self.cfg.total_steps
    }

    /// The PPO update on a worker thread while this thread collects the next rollout with a
    /// copy of the weights from before the update (a policy lag of one iteration: the next
    /// update's probability ratios start off-policy by one update, which the clipping bounds).
    /// Returns the update's statistics and its seconds.
    fn update_and_collect_ahead(&mut self, progress: f64) -> Result<(UpdateStats, f64)> {
        let ov = self
            .overlap
            .as_mut()
            .expect("collects_ahead checks overlap");
        ov.behaviour
            .vs
            .copy(&self.policy.vs)
            .map_err(|e| anyhow::anyhow!("copying the weights for collection: {e}"))?;
        let (ppo, policy, rollout, cfg, rng) = (
            &mut self.ppo,
            &mut self.policy,
            &self.rollout,
            &self.cfg,
            &mut self.rng,
        );
        let (collector, comm) = (&mut self.collector, self.comm.as_ref());
        let helper = self.update_helper.as_deref();
        let (update, collected) = std::thread::scope(|scope| {
            let learner = std::thread::Builder::new()
                .name("update".into())
                .spawn_scoped(scope, move || {
                    tch::set_num_threads(1);
                    let t = Instant::now();
                    // Overlap is refused under MPI, so the update needs no communicator.
                    let r = ppo.update(policy, rollout, cfg, progress, rng, &Single);
                    (r, t.elapsed().as_secs_f64())
                })
                .map_err(|e| anyhow::anyhow!("starting the update thread: {e}"));
            let t = Instant::now();
            let collected = collector.collect(&ov.behaviour, &mut ov.spare, cfg, comm);
            let collect_s = t.elapsed().as_secs_f64();
            // The rollout is in: help the update with its critic halves until it is done.
            if let (Ok(h), Some(offer)) = (&learner, helper) {
                offer.volunteer(|| h.is_finished());
            }
            let update = learner.and_then(|h| {
                h.join()
                    .map_err(|_| anyhow::anyhow!("the update thread panicked"))
            });
            (update, collected.map(|c| (c, collect_s)))
        });
        let (stats, update_s) = update?;
        let stats = stats?;
        let ((episodes, sim_resets), collect_s) = collected?;
        std::mem::swap(&mut self.rollout, &mut ov.spare);
        self.rollout.off_policy = true;
        self.ahead = Some(Ahead {
            episodes,
            sim_resets,
            collect_s,
        });
        Ok((stats, update_s))
    }

    /// True while a rollout collected ahead waits for its update (only with `overlap`).
    pub fn in_flight(&self) -> bool {
        self.ahead.is_some()
    }

    /// Makes the next [`Trainer::iterate`] learn the rollout in flight without collecting
    /// another, so that a checkpoint can follow it (for a stop between planned checkpoints).
    pub fn drain(&mut self) {
        self.drain_next = true;
    }

    /// Writes a checkpoint of the current state into `run`. Under MPI every rank must call
    /// it: rank 0 gathers the others' envs and writes one checkpoint holding all of them, in
    /// global env order, like a single process with every env; the others return `None`.
    pub fn save_checkpoint(&self, run: &Path) -> Result<Option<PathBuf>> {
        anyhow::ensure!(
            self.ahead.is_none(),
            "internal: a checkpoint with a rollout in flight would not resume exactly; drain first"
        );
        let mut part = RankPart {
            envs: self.collector.venv.snapshot(),
            starts: self.collector.starts.clone(),
            recurrent_state: self.collector.state.clone(),
            env_rngs: self.collector.env_rngs.clone(),
        };
        if self.comm.size() > 1 {
            let gathered = self.comm.gather_bytes(&serde_json::to_vec(&part)?);
            if self.comm.rank() != 0 {
                return Ok(None);
            }
            part = RankPart::default();
            for bytes in gathered {
                let p: RankPart = serde_json::from_slice(&bytes)?;
                part.envs.extend(p.envs);
                part.starts.extend(p.starts);
                part.recurrent_state.extend(p.recurrent_state);
                part.env_rngs.extend(p.env_rngs);
            }
        }
        let spec = self.task.spec();
        let state = TrainState {
            gruppo_version: env!("CARGO_PKG_VERSION").to_string(),
            task: self.cfg.task.clone(),
            obs_dim: spec.obs_dim,
            act_dim: spec.act_dim,
            global_step: self.global_step,
            iteration: self.iteration,
            wall_s: self.wall_s(),
            lr: self.ppo.lr,
            adam_t: self.ppo.adam.t,
            rng: self.rng.clone(),
            env_rngs: part.env_rngs,
            normalizer: self.collector.normalizer.clone(),
            envs: part.envs,
            starts: part.starts,
            recurrent_state: part.recurrent_state,
            model_path: self.model_path.clone(),
        };
        let saved = checkpoint::save(
            run,
            &state,
            &self.policy,
            &self.ppo.adam,
            &self.cfg.to_toml(),
        )?;
        checkpoint::prune(run, self.cfg.keep_checkpoints)?;
        Ok(Some(saved))
    }

    /// The observation normalizer (for evaluation after training).
    pub fn normalizer(&self) -> &ObsNormalizer {
        &self.collector.normalizer
    }
}

/// One rank's envs in a checkpoint.
#[derive(Default, Serialize, serde::Deserialize)]
struct RankPart {
    envs: Vec<crate::vec_env::SlotState>,
    starts: Vec<bool>,
    recurrent_state: Vec<f32>,
    env_rngs: Vec<ChaCha8Rng>,
}

/// Draws an index from log-probabilities with one uniform draw (inverse CDF).
pub fn sample_categorical(log_probs: &[f32], rng: &mut ChaCha8Rng) -> usize {
    use rand::Rng;
    let u: f32 = rng.random();
    let mut acc = 0.0;
    for (i, lp) in log_probs.iter().enumerate() {
        acc += lp.exp();
        if u < acc {
            return i;
        }
    }
    log_probs.len() - 1
}
