//! The PPO update: K epochs over minibatches of whole sequence chunks, with the clipped
//! surrogate, a clipped value loss, an entropy bonus, per-minibatch advantage normalization,
//! gradient-norm clipping and an adaptive or scheduled learning rate. It sees a rollout and a
//! policy, never an env.
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex};

use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use crate::adam::{self, Adam, SquareSums};
use crate::config::{Config, LrSchedule};
use crate::crew::Offer;
use crate::dist::Comm;
use crate::policy::{ActorCritic, Backprop};
use crate::rollout::Rollout;

/// Loss coefficients and clips of one update.
#[derive(Debug, Clone, Copy)]
pub struct LossCoefs {
    /// Ratio clip ε.
    pub clip_eps: f64,
    /// Value clip (0 = none).
    pub clip_value: f64,
    /// Value-loss weight.
    pub vf_coef: f64,
    /// Entropy-bonus weight.
    pub ent_coef: f64,
}

/// The loss terms of one minibatch, as tensors (scalars).
pub struct LossTerms {
    /// Total loss to minimise.
    pub loss: Tensor,
    /// Clipped surrogate policy loss.
    pub policy_loss: Tensor,
    /// (Clipped) value loss.
    pub value_loss: Tensor,
    /// Mean entropy.
    pub entropy: Tensor,
    /// Approximate KL, `E[(r − 1) − log r]`.
    pub approx_kl: Tensor,
    /// Fraction of samples with `|r − 1| > ε`.
    pub clip_frac: Tensor,
}

/// The tensors of one minibatch that the loss compares; all share one shape except the
/// scalar `entropy`.
pub struct LossInputs<'a> {
    /// Log-probs of the stored actions under the current policy.
    pub new_log_prob: &'a Tensor,
    /// Log-probs at collection.
    pub old_log_prob: &'a Tensor,
    /// GAE advantages (normalized inside the loss).
    pub advantages: &'a Tensor,
    /// Current value estimates.
    pub new_values: &'a Tensor,
    /// Values at collection.
    pub old_values: &'a Tensor,
    /// Value targets.
    pub returns: &'a Tensor,
    /// Policy entropy (scalar).
    pub entropy: &'a Tensor,
    /// Mean and std to normalize the advantages with; `None` uses this minibatch's own
    /// (distributed training passes those of the whole minibatch over all ranks).
    pub advantage_norm: Option<(f64, f64)>,
    /// Importance weights π_old / π_behaviour when the actions came from another policy
    /// than `old_log_prob`'s (the decoupled objective); `None` when they are the same.
    pub behaviour_weights: Option<&'a Tensor>,
}

/// Upper bound on the importance weights of the decoupled objective, so that an action the
/// behaviour policy found unlikely cannot dominate a minibatch.
pub const MAX_BEHAVIOUR_WEIGHT: f64 = 2.0;

/// PPO loss from new log-probs and values against the collected ones. Advantages are
/// normalized per minibatch.
pub fn ppo_loss(x: &LossInputs, c: LossCoefs) -> LossTerms {
    let actor = actor_terms(x, c);
    let value_loss = value_loss(x, c);
    // Written as actor + critic so that each half's gradient is the same as from
    // `actor_terms` and `value_loss` differentiated on their own (see `picked_backward`).
    let loss = &actor.loss + c.vf_coef * &value_loss;
    LossTerms {
        loss,
        policy_loss: actor.policy_loss,
        value_loss,
        entropy: actor.entropy,
        approx_kl: actor.approx_kl,
        clip_frac: actor.clip_frac,
    }
}

/// The terms of the loss that depend on the actor: `loss` is the clipped surrogate minus
/// the entropy bonus.
struct ActorTerms {
    loss: Tensor,
    policy_loss: Tensor,
    entropy: Tensor,
    approx_kl: Tensor,
    clip_frac: Tensor,
}

fn actor_terms(x: &LossInputs, c: LossCoefs) -> ActorTerms {
    let LossInputs {
        new_log_prob,
        old_log_prob,
        advantages,
        entropy,
        advantage_norm,
        behaviour_weights,
        ..
    } = *x;
    let adv = match advantage_norm {
        Some((mean, std)) => (advantages - mean) / (std + 1e-8),
        None => (advantages - advantages.mean(Kind::Float)) / (advantages.std(true) + 1e-8),
    };
    let log_ratio = new_log_prob - old_log_prob;
    let ratio = log_ratio.exp();
    let pg1 = -&adv * &ratio;
    let pg2 = -&adv * ratio.clamp(in_f32(1.0 - c.clip_eps), in_f32(1.0 + c.clip_eps));
    let surrogate = pg1.maximum(&pg2);
    // Decoupled PPO (Hilton et al. 2021): clip against `old` (the proximal policy) and
    // reweight to the policy that acted; the weights are >= 0, so they commute with max.
    let policy_loss = match behaviour_weights {
        Some(w) => (surrogate * w).mean(Kind::Float),
        None => surrogate.mean(Kind::Float),
    };
    let loss = &policy_loss - c.ent_coef * entropy;
    let (approx_kl, clip_frac) = tch::no_grad(|| {
        (
            ((&ratio - 1.0) - &log_ratio).mean(Kind::Float),
            (&ratio - 1.0)
                .abs()
                .gt(in_f32(c.clip_eps))
                .to_kind(Kind::Float)
                .mean(Kind::Float),
        )
    });
    ActorTerms {
        loss,
        policy_loss,
        entropy: entropy.shallow_clone(),
        approx_kl,
        clip_frac,
    }
}

/// A clip bound as libtorch applies it to f32 tensors: rounded to f32. libtorch refuses a
/// finite bound past f32's range; rounded first, such a bound is infinite and means no
/// clipping, as an infinite clip setting does.
fn in_f32(x: f64) -> f64 {
    x as f32 as f64
}

/// The (clipped) value loss, before its weight `vf_coef`.
fn value_loss(x: &LossInputs, c: LossCoefs) -> Tensor {
    let LossInputs {
        new_values,
        old_values,
        returns,
        ..
    } = *x;
    let v_err = (new_values - returns).square();
    if c.clip_value > 0.0 {
        let clipped = old_values
            + (new_values - old_values).clamp(in_f32(-c.clip_value), in_f32(c.clip_value));
        0.5 * v_err
            .maximum(&(clipped - returns).square())
            .mean(Kind::Float)
    } else {
        0.5 * v_err.mean(Kind::Float)
    }
}

/// What one update did, averaged over the minibatches it ran.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    /// Clipped surrogate loss.
    pub policy_loss: f64,
    /// Value loss.
    pub value_loss: f64,
    /// Policy entropy.
    pub entropy: f64,
    /// Approximate KL between old and new policy.
    pub approx_kl: f64,
    /// Fraction of clipped ratios.
    pub clip_frac: f64,
    /// Explained variance of the collected values w.r.t. the returns.
    pub explained_variance: f64,
    /// Learning rate after the update.
    pub lr: f64,
    /// Mean action std after the update.
    pub action_std_mean: f64,
    /// Minibatch steps skipped because the loss or gradients were not finite.
    pub nan_skips: u64,
}

/// The optimizer state and learning-rate controller of a run.
pub struct Ppo {
    /// Adam over the policy's parameters.
    pub adam: Adam,
    /// Current learning rate.
    pub lr: f64,
    /// Minibatch updates skipped in a row for non-finite loss or gradients.
    consecutive_skips: u32,
    /// One policy replica per extra update thread (`update_threads − 1`).
    replicas: Vec<ActorCritic>,
    /// Where each minibatch's critic half is offered to another thread (see
    /// [`Ppo::set_helper`]).
    helper: Option<Arc<Offer>>,
    /// Whether a minibatch has run yet: the first one runs its critic half on this thread
    /// too, and the update workers' shares one after another, as
    /// [`crate::vec_env::VecEnv::run_beside`] does its first inference, for the same reason.
    warmed: bool,
}

/// Skipped minibatch updates in a row after which training stops.
pub const MAX_CONSECUTIVE_SKIPS: u32 = 3;

/// The likely cause of non-finite losses when it is the returns' size: a squared error of
/// returns beyond √f32::MAX overflows, which `reward_scale` (or the task's reward) sets.
fn overflow_hint(rollout: &Rollout, cfg: &Config) -> String {
    // Non-finite returns can come from the values as well, so they alone blame nothing.
    let largest = rollout
        .returns
        .iter()
        .chain(&rollout.rewards)
        .filter(|r| r.is_finite())
        .fold(0f32, |m, r| m.max(r.abs()));
    if largest > f32::MAX.sqrt() {
        format!(
            "; the rollout's rewards or returns reach {largest:e}, beyond ±{:.1e} where their squared \
             error overflows f32; expected a smaller reward_scale (now {:e})",
            f32::MAX.sqrt(),
            cfg.reward_scale
        )
    } else {
        String::new()
    }
}

/// The rollout rearranged into `[L, C, ...]` chunks, C = (T / L) · B; chunk `c·B + b` holds
/// steps `c·L .. (c+1)·L` of env `b`.
struct Chunks {
    /// Every chunk's tensors (`init_state` is `[1, C, S]`, the state entering each chunk).
    all: Picked,
    /// Chunk has an episode start at some `t > 0`.
    inner_reset: Vec<bool>,
}

fn chunked(
    data: &[f32],
    t: usize,
    b: usize,
    width: usize,
    l: usize,
    device: tch::Device,
) -> Tensor {
    let nc = (t / l) as i64;
    let (l, b, w) = (l as i64, b as i64, width as i64);
    Tensor::from_slice(data)
        .view([nc, l, b, w])
        .permute([1, 0, 2, 3])
        .reshape([l, nc * b, w])
        .to_device(device)
}

impl Chunks {
    fn new(r: &Rollout, l: usize, device: tch::Device) -> Self {
        let (t, b) = (r.steps, r.envs);
        let scalar = |v: &[f32]| chunked(v, t, b, 1, l, device).squeeze_dim(-1);
        let starts_f: Vec<f32> = r.starts.iter().map(|&s| s as u8 as f32).collect();
        let nc = t / l;
        let mut inner_reset = vec![false; nc * b];
        for c in 0..nc {
            for e in 0..b {
                inner_reset[c * b + e] = (1..l).any(|k| r.starts[(c * l + k) * b + e]);
            }
        }
        let s = r.state_size as i64;
        let init_state = Tensor::from_slice(&r.states)
            .view([nc as i64, l as i64, b as i64, s])
            .select(1, 0)
            .reshape([1, (nc * b) as i64, s])
            .to_device(device);
        Self {
            all: Picked {
                obs: chunked(&r.obs, t, b, r.obs_dim, l, device),
                actions: chunked(&r.actions, t, b, r.act_dim, l, device),
                log_probs: scalar(&r.log_probs),
                values: scalar(&r.values),
                advantages: scalar(&r.advantages),
                returns: scalar(&r.returns),
                starts: scalar(&starts_f),
                init_state,
                weights: None,
                inner_reset: inner_reset.iter().any(|&x| x),
            },
            inner_reset,
        }
    }

    /// For a rollout collected by an older policy (`overlap`): makes `policy`, as it is at
    /// the start of the update, the proximal policy the ratios are clipped against, and
    /// keeps π_proximal / π_behaviour as importance weights (at most
    /// [`MAX_BEHAVIOUR_WEIGHT`]), so that the update is as on-policy as a serial one.
    fn make_proximal(&mut self, policy: &ActorCritic) {
        let _guard = tch::no_grad_guard();
        let a = &self.all;
        let out = policy.forward(&a.obs, &a.init_state, &a.starts, a.inner_reset);
        let proximal = policy.log_prob(&out.mean, &a.actions);
        let weights = (&proximal - &a.log_probs)
            .exp()
            .clamp_max(MAX_BEHAVIOUR_WEIGHT);
        self.all.log_probs = proximal;
        self.all.weights = Some(weights);
    }
}

/// Some chunks of a minibatch, picked out of [`Chunks`] (owned, so that they can move to an
/// update worker thread).
struct Picked {
    obs: Tensor,
    init_state: Tensor,
    starts: Tensor,
    actions: Tensor,
    log_probs: Tensor,
    values: Tensor,
    advantages: Tensor,
    returns: Tensor,
    /// Importance weights of the decoupled objective (see [`Chunks::make_proximal`]).
    weights: Option<Tensor>,
    inner_reset: bool,
}

impl Chunks {
    /// Chunks `idx`, copied out.
    fn pick(&self, idx: &[i64]) -> Picked {
        let t = Tensor::from_slice(idx).to_device(self.all.obs.device());
        self.all.map(|x| x.index_select(1, &t), self.any_reset(idx))
    }

    fn any_reset(&self, idx: &[i64]) -> bool {
        idx.iter().any(|&j| self.inner_reset[j as usize])
    }
}

impl Picked {
    /// Chunks `ids`, which sit at `start..` of these picked chunks (views, not copies).
    fn part(&self, start: usize, ids: &[i64], chunks: &Chunks) -> Picked {
        let (s, n) = (start as i64, ids.len() as i64);
        self.map(|x| x.narrow(1, s, n), chunks.any_reset(ids))
    }

    /// `f` applied to every tensor (all are indexed by chunk along dim 1).
    fn map(&self, f: impl Fn(&Tensor) -> Tensor, inner_reset: bool) -> Picked {
        Picked {
            obs: f(&self.obs),
            init_state: f(&self.init_state),
            starts: f(&self.starts),
            actions: f(&self.actions),
            log_probs: f(&self.log_probs),
            values: f(&self.values),
            advantages: f(&self.advantages),
            returns: f(&self.returns),
            weights: self.weights.as_ref().map(&f),
            inner_reset,
        }
    }
}

/// The loss over picked chunks, with advantages normalized by `advantage_norm`.
fn picked_loss(
    policy: &ActorCritic,
    x: &Picked,
    coefs: LossCoefs,
    advantage_norm: (f64, f64),
) -> LocalLoss {
    let mut bp = Backprop::default();
    let out = policy.forward_taped(&x.obs, &x.init_state, &x.starts, x.inner_reset, &mut bp);
    let new_log_prob = policy.log_prob(&out.mean, &x.actions);
    let terms = ppo_loss(
        &x.loss_inputs(
            &new_log_prob,
            &out.value,
            &policy.entropy(&out.mean),
            advantage_norm,
        ),
        coefs,
    );
    let finite = terms.loss.double_value(&[]).is_finite();
    LocalLoss {
        stats: [
            terms.policy_loss.double_value(&[]),
            terms.value_loss.double_value(&[]),
            terms.entropy.double_value(&[]),
            terms.approx_kl.double_value(&[]),
            terms.clip_frac.double_value(&[]),
        ],
        loss: terms.loss,
        bp,
        finite,
    }
}

impl Picked {
    fn loss_inputs<'a>(
        &'a self,
        new_log_prob: &'a Tensor,
        new_values: &'a Tensor,
        entropy: &'a Tensor,
        advantage_norm: (f64, f64),
    ) -> LossInputs<'a> {
        LossInputs {
            new_log_prob,
            old_log_prob: &self.log_probs,
            advantages: &self.advantages,
            new_values,
            old_values: &self.values,
            returns: &self.returns,
            entropy,
            advantage_norm: Some(advantage_norm),
            behaviour_weights: self.weights.as_ref(),
        }
    }
}

/// Accumulates the gradient of `weight` × the loss over picked chunks and returns its
/// statistics and whether it was finite (a non-finite half adds no gradient). With separate
/// actor and critic trunks the two halves of the loss share no parameter, so the critic's
/// forward and backward are offered to `helper` while this thread runs the actor's; the
/// gradients are the same whichever thread runs them.
fn picked_backward(
    policy: &ActorCritic,
    x: &Picked,
    coefs: LossCoefs,
    advantage_norm: (f64, f64),
    weight: f64,
    helper: Option<&Offer>,
    after_critic: Option<&AfterCritic>,
) -> anyhow::Result<([f64; 5], bool)> {
    if !policy.critic_is_separate() {
        let l = picked_loss(policy, x, coefs, advantage_norm);
        if l.finite {
            l.bp.backward(&(l.loss * weight));
        }
        return Ok((l.stats, l.finite));
    }
    let critic = CriticHalf {
        policy,
        x,
        coefs,
        weight,
        result: Mutex::new(None),
    };
    let run_critic = || {
        critic.run();
        if let Some(after) = after_critic {
            after.run();
        }
    };
    let actor = || {
        let mut bp = Backprop::default();
        let mean = policy.actor_forward(&x.obs, &x.init_state, &x.starts, x.inner_reset, &mut bp);
        let new_log_prob = policy.log_prob(&mean, &x.actions);
        let entropy = policy.entropy(&mean);
        // The values are not read by the actor's terms.
        let unused = Tensor::new();
        let t = actor_terms(
            &x.loss_inputs(&new_log_prob, &unused, &entropy, advantage_norm),
            coefs,
        );
        let finite = t.loss.double_value(&[]).is_finite();
        if finite {
            bp.backward(&(t.loss * weight));
        }
        let stats = [
            t.policy_loss.double_value(&[]),
            0.0,
            t.entropy.double_value(&[]),
            t.approx_kl.double_value(&[]),
            t.clip_frac.double_value(&[]),
        ];
        (stats, finite)
    };
    let (mut stats, actor_finite) = match helper {
        Some(offer) => offer.split(actor, &run_critic)?,
        None => {
            let a = actor();
            run_critic();
            a
        }
    };
    let (value_loss, critic_finite) = critic
        .result
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .ok_or_else(|| anyhow::anyhow!("the critic half of a minibatch did not run"))?;
    stats[1] = value_loss;
    Ok((stats, actor_finite && critic_finite))
}

/// The critic half of a minibatch loss: its forward, `weight · vf_coef · value_loss`'s
/// backward, and the value loss with whether it was finite.
struct CriticHalf<'a> {
    policy: &'a ActorCritic,
    x: &'a Picked,
    coefs: LossCoefs,
    weight: f64,
    result: Mutex<Option<(f64, bool)>>,
}

// SAFETY: a `CriticHalf` runs on one thread at a time (`Offer::split` hands it to one), and
// while it runs, the thread that made it works only on the actor: the two touch disjoint
// parameters and gradients and share only input tensors that both merely read. libtorch
// allows concurrent reads of a tensor and concurrent backward passes over disjoint graphs.
unsafe impl Sync for CriticHalf<'_> {}

impl CriticHalf<'_> {
    fn run(&self) {
        let x = self.x;
        let mut bp = Backprop::default();
        let Some(values) =
            self.policy
                .critic_forward(&x.obs, &x.init_state, &x.starts, x.inner_reset, &mut bp)
        else {
            return;
        };
        let unused = Tensor::new();
        let inputs = x.loss_inputs(&unused, &values, &unused, (0.0, 1.0));
        let value_loss = value_loss(&inputs, self.coefs);
        let v = value_loss.double_value(&[]);
        let finite = v.is_finite();
        if finite {
            bp.backward(&(self.coefs.vf_coef * value_loss * self.weight));
        }
        *self.result.lock().unwrap_or_else(|e| e.into_inner()) = Some((v, finite));
    }
}

/// What the critic's thread does once its half of a minibatch is in, while the actor's half
/// (the longer one) still runs: the Σ g² of the critic's gradients when nothing changes them
/// any more (no update workers or ranks add theirs), and the pick of the next minibatch.
struct AfterCritic<'a> {
    adam: &'a Adam,
    critic_params: &'a [usize],
    take_sums: bool,
    chunks: &'a Chunks,
    next: Option<&'a [i64]>,
    sums: Mutex<Option<SquareSums>>,
    picked: Mutex<Option<Picked>>,
}

// SAFETY: an `AfterCritic` runs on one thread at a time, while the thread that made it runs
// only the actor's half: that writes the actor's gradients and reads its own picked chunks,
// whereas this reads the critic's gradients and `chunks`, and makes new tensors.
unsafe impl Sync for AfterCritic<'_> {}

impl AfterCritic<'_> {
    fn run(&self) {
        if self.take_sums {
            let sums = self.adam.square_sums(self.critic_params);
            *self.sums.lock().unwrap_or_else(|e| e.into_inner()) = Some(sums);
        }
        if let Some(ids) = self.next {
            let picked = self.chunks.pick(ids);
            *self.picked.lock().unwrap_or_else(|e| e.into_inner()) = Some(picked);
        }
    }
}

/// A share of a minibatch for an update worker: the current parameters, the chunks, and the
/// share's weight in the minibatch.
struct Job {
    params: Arc<Vec<f32>>,
    x: Picked,
    weight: f64,
    coefs: LossCoefs,
    advantage_norm: (f64, f64),
}

/// What a worker sends back: its weighted gradients and statistics.
struct JobResult {
    grads: Vec<f64>,
    stats: [f64; 5],
    finite: bool,
}

/// The next result from an update worker.
fn recv_result(results: &Receiver<JobResult>) -> anyhow::Result<JobResult> {
    results
        .recv()
        .map_err(|_| anyhow::anyhow!("an update worker stopped"))
}

/// Runs jobs on a replica of the policy until the job channel closes.
fn update_worker(replica: &mut ActorCritic, jobs: Receiver<Job>, results: Sender<JobResult>) {
    tch::set_num_threads(1);
    let mut params = replica.named_params();
    for job in jobs {
        adam::set_flat_params(&mut params, &job.params);
        adam::zero_grads(&mut params);
        let Ok((stats, finite)) = picked_backward(
            replica,
            &job.x,
            job.coefs,
            job.advantage_norm,
            job.weight,
            None,
            None,
        ) else {
            return;
        };
        let sent = results.send(JobResult {
            grads: adam::flat_grads(&params),
            stats: stats.map(|v| v * job.weight),
            finite,
        });
        if sent.is_err() {
            return;
        }
    }
}

/// One rank's part of a minibatch loss.
struct LocalLoss {
    /// The loss over this rank's chunks, to differentiate with `bp`.
    loss: Tensor,
    bp: Backprop,
    /// Policy loss, value loss, entropy, approximate KL and clip fraction over them.
    stats: [f64; 5],
    /// Whether the loss is finite.
    finite: bool,
}

/// [`explained_variance`] over the values and returns of all ranks.
pub fn explained_variance_across(values: &[f32], returns: &[f32], comm: &dyn Comm) -> f64 {
    if comm.size() == 1 {
        return explained_variance(values, returns);
    }
    // Raw sums in f64: [n, Σr, Σr², Σd, Σd²] with d = r − v.
    let mut m = [0f64; 5];
    for (&r, &v) in returns.iter().zip(values) {
        let (r, d) = (r as f64, (r - v) as f64);
        m[0] += 1.0;
        m[1] += r;
        m[2] += r * r;
        m[3] += d;
        m[4] += d * d;
    }
    comm.allreduce_sum(&mut m);
    let var_r = m[2] / m[0] - (m[1] / m[0]).powi(2);
    let var_d = m[4] / m[0] - (m[3] / m[0]).powi(2);
    if var_r == 0.0 {
        f64::NAN
    } else {
        1.0 - var_d / var_r
    }
}

/// Fraction of the variance of `returns` that `values` explain: 1 − Var(ret − v) / Var(ret).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let n = returns.len() as f64;
    let mean = |x: &mut dyn Iterator<Item = f64>| x.sum::<f64>() / n;
    let mr = mean(&mut returns.iter().map(|&r| r as f64));
    let var_r = mean(&mut returns.iter().map(|&r| (r as f64 - mr).powi(2)));
    let diffs: Vec<f64> = returns
        .iter()
        .zip(values)
        .map(|(&r, &v)| (r - v) as f64)
        .collect();
    let md = mean(&mut diffs.iter().copied());
    let var_d = mean(&mut diffs.iter().map(|d| (d - md).powi(2)));
    if var_r == 0.0 {
        f64::NAN
    } else {
        1.0 - var_d / var_r
    }
}

impl Ppo {
    /// A fresh optimizer for `policy`, starting at the config's learning rate.
    pub fn new(policy: &ActorCritic, cfg: &Config) -> Self {
        Self {
            adam: Adam::new(policy.named_params()),
            lr: cfg.lr,
            consecutive_skips: 0,
            replicas: (1..cfg.update_threads)
                .map(|_| ActorCritic::new(policy.spec.clone(), 0).on(policy.device()))
                .collect(),
            helper: None,
            warmed: false,
        }
    }

    /// From now on, each minibatch's critic half (with separate trunks) is offered on
    /// `offer`, so that a thread with nothing else to do can run it beside the actor half.
    pub fn set_helper(&mut self, offer: Arc<Offer>) {
        self.helper = Some(offer);
    }

    /// Runs the update on a rollout whose returns are computed; `progress` ∈ [0, 1] is the
    /// fraction of training done (for the linear schedule). A minibatch whose loss or
    /// gradients are not finite is skipped with a warning; three in a row is an error.
    ///
    /// Under `comm` with K ranks, this rank's rollout holds envs `rank·B .. (rank+1)·B` of
    /// K·B. Minibatches are drawn from all K·B envs' chunks with the shared `rng`, each rank
    /// runs its own chunks of each, and the summed gradients and statistics are those of one
    /// process holding every env; only the order of float sums differs.
    pub fn update(
        &mut self,
        policy: &ActorCritic,
        rollout: &Rollout,
        cfg: &Config,
        progress: f64,
        rng: &mut ChaCha8Rng,
        comm: &dyn Comm,
    ) -> anyhow::Result<UpdateStats> {
        if cfg.lr_schedule == LrSchedule::Linear {
            self.lr = cfg.lr * (1.0 - progress).max(0.0);
        }
        let mut chunks = Chunks::new(rollout, cfg.seq_len, policy.device());
        if rollout.off_policy {
            chunks.make_proximal(policy);
        }
        let b = rollout.envs;
        let (first_env, all_envs) = (comm.rank() * b, comm.size() * b);
        let n_chunks = (rollout.steps / cfg.seq_len) * all_envs;
        let per_mb = n_chunks / cfg.minibatches;
        let coefs = LossCoefs {
            clip_eps: cfg.clip_eps,
            clip_value: cfg.clip_value,
            vf_coef: cfg.vf_coef,
            ent_coef: cfg.ent_coef,
        };
        let mut order: Vec<usize> = (0..n_chunks).collect();
        // With a helper, the critic's parameters are clipped and stepped on its thread.
        let critic_params = self.adam.indices(|n| policy.is_critic_param(n));
        let mut sums = [0.0f64; 5];
        let mut count = 0u64;
        let mut nan_skips = 0u64;
        // Parameters can still overflow with finite gradients; keep the state to go back to.
        let saved = self.adam.snapshot();
        let saved_t = self.adam.t;
        // Update workers, each with a replica of the policy, take shares of every minibatch;
        // their gradients are summed here in a fixed order, so the result is deterministic.
        let mut replicas = std::mem::take(&mut self.replicas);
        let result = std::thread::scope(|scope| -> anyhow::Result<()> {
            let lanes: Vec<(Sender<Job>, Receiver<JobResult>)> = replicas
                .iter_mut()
                .map(|replica| {
                    let (job_tx, job_rx) = channel();
                    let (res_tx, res_rx) = channel();
                    scope.spawn(move || update_worker(replica, job_rx, res_tx));
                    (job_tx, res_rx)
                })
                .collect();
            'epochs: for _ in 0..cfg.epochs {
                order.shuffle(rng);
                // Global chunk c·(K·B) + g is local chunk c·B + (g − first_env) on the rank
                // that owns env g.
                let minibatches: Vec<(usize, Vec<i64>)> = order
                    .chunks(per_mb)
                    .map(|mb| {
                        let mine = mb
                            .iter()
                            .filter_map(|&j| {
                                let (c, g) = (j / all_envs, j % all_envs);
                                (first_env..first_env + b)
                                    .contains(&g)
                                    // Lazily: for another rank's env the subtraction can wrap.
                                    .then(|| (c * b + g - first_env) as i64)
                            })
                            .collect();
                        (mb.len(), mine)
                    })
                    .collect();
                let mut prefetched: Option<Picked> = None;
                for (k, (mb_len, mine)) in minibatches.iter().enumerate() {
                    let (mb_len, mine) = (*mb_len, &mine[..]);
                    let picked = prefetched.take().unwrap_or_else(|| chunks.pick(mine));
                    let norm = Self::advantage_norm(&picked, comm, mb_len * cfg.seq_len);
                    self.adam.clear_grads()?;
                    // This thread's share first, then one per worker (fewer for tiny shares).
                    let parts = (lanes.len() + 1).min(mine.len().max(1));
                    let share = mine.len().div_ceil(parts).max(1);
                    let mut shares = mine.chunks(share);
                    let own = shares.next().unwrap_or(&[]);
                    let params = Arc::new(if parts > 1 {
                        self.adam.flat_params()
                    } else {
                        Vec::new()
                    });
                    // The first minibatch of a run makes its products one share at a time,
                    // as `warmed` does for the halves (see there).
                    let warm_up = !self.warmed;
                    let mut early = Vec::new();
                    let mut sent = 0;
                    for (lane, (part, (job_tx, res_rx))) in shares.zip(&lanes).enumerate() {
                        job_tx
                            .send(Job {
                                params: params.clone(),
                                x: picked.part((lane + 1) * share, part, &chunks),
                                weight: part.len() as f64 / mb_len as f64,
                                coefs,
                                advantage_norm: norm,
                            })
                            .map_err(|_| anyhow::anyhow!("an update worker stopped"))?;
                        sent += 1;
                        if warm_up {
                            early.push(recv_result(res_rx)?);
                        }
                    }
                    // Statistics weighted by each share of the minibatch, then summed over
                    // shares and ranks, with a count of shares whose loss was not finite.
                    let mut reduced = [0f64; 6];
                    let mut critic_sums = None;
                    if !own.is_empty() {
                        let x = if parts > 1 {
                            picked.part(0, own, &chunks)
                        } else {
                            picked
                        };
                        let w = own.len() as f64 / mb_len as f64;
                        let after = AfterCritic {
                            adam: &self.adam,
                            critic_params: &critic_params,
                            take_sums: sent == 0 && comm.size() == 1,
                            chunks: &chunks,
                            next: minibatches.get(k + 1).map(|(_, ids)| &ids[..]),
                            sums: Mutex::new(None),
                            picked: Mutex::new(None),
                        };
                        let warmed = std::mem::replace(&mut self.warmed, true);
                        let helper = self.helper.as_deref().filter(|_| warmed);
                        let after_critic =
                            (helper.is_some() && policy.critic_is_separate()).then_some(&after);
                        let (stats, finite) =
                            picked_backward(policy, &x, coefs, norm, w, helper, after_critic)?;
                        prefetched = after.picked.into_inner().unwrap_or_else(|e| e.into_inner());
                        critic_sums = after.sums.into_inner().unwrap_or_else(|e| e.into_inner());
                        for (r, v) in reduced.iter_mut().zip(stats) {
                            *r += v * w;
                        }
                        reduced[5] += if finite { 0.0 } else { 1.0 };
                    }
                    if sent > 0 || comm.size() > 1 {
                        let mut flat = self.adam.flat_grads();
                        if early.is_empty() {
                            for (_, res_rx) in &lanes[..sent] {
                                early.push(recv_result(res_rx)?);
                            }
                        }
                        for r in early {
                            for (f, g) in flat.iter_mut().zip(&r.grads) {
                                *f += g;
                            }
                            for (x, v) in reduced.iter_mut().zip(r.stats) {
                                *x += v;
                            }
                            reduced[5] += if r.finite { 0.0 } else { 1.0 };
                        }
                        let ng = flat.len();
                        flat.extend_from_slice(&reduced);
                        comm.allreduce_sum(&mut flat);
                        reduced.copy_from_slice(&flat[ng..]);
                        self.adam.set_flat_grads(&flat[..ng]);
                    }
                    let split = self.helper.as_deref().map(|o| (o, &critic_params[..]));
                    let norm = if reduced[5] == 0.0 {
                        match critic_sums.take() {
                            Some(done) => self.adam.grad_norm_given(done),
                            None => self.adam.grad_norm_with(split)?,
                        }
                    } else {
                        f64::NAN
                    };
                    if !norm.is_finite() {
                        self.adam.zero_grad();
                        nan_skips += 1;
                        self.consecutive_skips += 1;
                        eprintln!(
                            "warning: skipped a minibatch update: non-finite loss or gradients"
                        );
                        anyhow::ensure!(
                            self.consecutive_skips < MAX_CONSECUTIVE_SKIPS,
                            "{MAX_CONSECUTIVE_SKIPS} minibatch updates in a row had non-finite \
                             loss or gradients; stopping (the latest checkpoint is intact){}",
                            overflow_hint(rollout, cfg)
                        );
                        continue;
                    }
                    self.consecutive_skips = 0;
                    let scale = adam::clip_scale(norm, cfg.max_grad_norm);
                    self.adam.step_with(self.lr, scale, split)?;
                    let kl = reduced[3];
                    for (s, v) in sums.iter_mut().zip(reduced) {
                        *s += v;
                    }
                    count += 1;
                    if cfg.lr_schedule == LrSchedule::Adaptive {
                        if kl > 2.0 * cfg.target_kl {
                            self.lr = (self.lr / 1.5).max(cfg.lr_min);
                        } else if kl < cfg.target_kl / 2.0 {
                            self.lr = (self.lr * 1.5).min(cfg.lr_max);
                        }
                    }
                    if cfg.kl_early_stop && kl > 1.5 * cfg.target_kl {
                        break 'epochs;
                    }
                }
            }
            Ok(())
        });
        self.replicas = replicas;
        result?;
        if !self.adam.params_finite() {
            self.adam.restore(&saved, saved_t);
            nan_skips += 1;
            self.consecutive_skips += 1;
            eprintln!("warning: the update made parameters non-finite; reverted it");
            anyhow::ensure!(
                self.consecutive_skips < MAX_CONSECUTIVE_SKIPS,
                "{MAX_CONSECUTIVE_SKIPS} updates in a row were skipped for non-finite values; \
                 stopping (the latest checkpoint is intact){}",
                overflow_hint(rollout, cfg)
            );
        }
        let n = count.max(1) as f64;
        Ok(UpdateStats {
            policy_loss: sums[0] / n,
            value_loss: sums[1] / n,
            entropy: sums[2] / n,
            approx_kl: sums[3] / n,
            clip_frac: sums[4] / n,
            explained_variance: explained_variance_across(&rollout.values, &rollout.returns, comm),
            lr: self.lr,
            action_std_mean: policy.log_std().exp().mean(Kind::Float).double_value(&[]),
            nan_skips,
        })
    }

    /// Mean and std of the advantages of a whole minibatch of `samples` steps over all
    /// ranks, of which `mine` are this rank's: two passes in f64.
    fn advantage_norm(mine: &Picked, comm: &dyn Comm, samples: usize) -> (f64, f64) {
        let n = samples as f64;
        let mut s1 = [mine.advantages.sum(Kind::Double).double_value(&[])];
        comm.allreduce_sum(&mut s1);
        let mean = s1[0] / n;
        let mut s2 = [(&mine.advantages - mean)
            .square()
            .sum(Kind::Double)
            .double_value(&[])];
        comm.allreduce_sum(&mut s2);
        (mean, (s2[0] / (n - 1.0).max(1.0)).sqrt())
    }
}
