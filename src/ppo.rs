//! The PPO update: K epochs over minibatches of whole sequence chunks, with the clipped
//! surrogate, a clipped value loss, an entropy bonus, per-minibatch advantage normalization,
//! gradient-norm clipping and an adaptive or scheduled learning rate. It sees a rollout and a
//! policy, never an env.
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use crate::adam::Adam;
use crate::config::{Config, LrSchedule};
use crate::policy::ActorCritic;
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
}

/// PPO loss from new log-probs and values against the collected ones. Advantages are
/// normalized here, per minibatch.
pub fn ppo_loss(x: &LossInputs, c: LossCoefs) -> LossTerms {
    let LossInputs {
        new_log_prob,
        old_log_prob,
        advantages,
        new_values,
        old_values,
        returns,
        entropy,
    } = *x;
    let adv = (advantages - advantages.mean(Kind::Float)) / (advantages.std(true) + 1e-8);
    let log_ratio = new_log_prob - old_log_prob;
    let ratio = log_ratio.exp();
    let pg1 = -&adv * &ratio;
    let pg2 = -&adv * ratio.clamp(1.0 - c.clip_eps, 1.0 + c.clip_eps);
    let policy_loss = pg1.maximum(&pg2).mean(Kind::Float);
    let v_err = (new_values - returns).square();
    let value_loss = if c.clip_value > 0.0 {
        let clipped = old_values + (new_values - old_values).clamp(-c.clip_value, c.clip_value);
        0.5 * v_err
            .maximum(&(clipped - returns).square())
            .mean(Kind::Float)
    } else {
        0.5 * v_err.mean(Kind::Float)
    };
    let loss = &policy_loss + c.vf_coef * &value_loss - c.ent_coef * entropy;
    let (approx_kl, clip_frac) = tch::no_grad(|| {
        (
            ((&ratio - 1.0) - &log_ratio).mean(Kind::Float),
            (&ratio - 1.0)
                .abs()
                .gt(c.clip_eps)
                .to_kind(Kind::Float)
                .mean(Kind::Float),
        )
    });
    LossTerms {
        loss,
        policy_loss,
        value_loss,
        entropy: entropy.shallow_clone(),
        approx_kl,
        clip_frac,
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
}

/// Skipped minibatch updates in a row after which training stops.
pub const MAX_CONSECUTIVE_SKIPS: u32 = 3;

/// The rollout rearranged into `[L, C, ...]` chunks, C = (T / L) · B; chunk `c·B + b` holds
/// steps `c·L .. (c+1)·L` of env `b`.
struct Chunks {
    obs: Tensor,
    actions: Tensor,
    log_probs: Tensor,
    values: Tensor,
    advantages: Tensor,
    returns: Tensor,
    starts: Tensor,
    /// `[1, C, S]` state entering each chunk.
    init_state: Tensor,
    /// Chunk has an episode start at some `t > 0`.
    inner_reset: Vec<bool>,
}

fn chunked(data: &[f32], t: usize, b: usize, width: usize, l: usize) -> Tensor {
    let nc = (t / l) as i64;
    let (l, b, w) = (l as i64, b as i64, width as i64);
    Tensor::from_slice(data)
        .view([nc, l, b, w])
        .permute([1, 0, 2, 3])
        .reshape([l, nc * b, w])
}

impl Chunks {
    fn new(r: &Rollout, l: usize) -> Self {
        let (t, b) = (r.steps, r.envs);
        let scalar = |v: &[f32]| chunked(v, t, b, 1, l).squeeze_dim(-1);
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
            .reshape([1, (nc * b) as i64, s]);
        Self {
            obs: chunked(&r.obs, t, b, r.obs_dim, l),
            actions: chunked(&r.actions, t, b, r.act_dim, l),
            log_probs: scalar(&r.log_probs),
            values: scalar(&r.values),
            advantages: scalar(&r.advantages),
            returns: scalar(&r.returns),
            starts: scalar(&starts_f),
            init_state,
            inner_reset,
        }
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
        }
    }

    /// Runs the update on a rollout whose returns are computed; `progress` ∈ [0, 1] is the
    /// fraction of training done (for the linear schedule). A minibatch whose loss or
    /// gradients are not finite is skipped with a warning; three in a row is an error.
    pub fn update(
        &mut self,
        policy: &ActorCritic,
        rollout: &Rollout,
        cfg: &Config,
        progress: f64,
        rng: &mut ChaCha8Rng,
    ) -> anyhow::Result<UpdateStats> {
        if cfg.lr_schedule == LrSchedule::Linear {
            self.lr = cfg.lr * (1.0 - progress).max(0.0);
        }
        let chunks = Chunks::new(rollout, cfg.seq_len);
        let n_chunks = chunks.inner_reset.len();
        let per_mb = n_chunks / cfg.minibatches;
        let coefs = LossCoefs {
            clip_eps: cfg.clip_eps,
            clip_value: cfg.clip_value,
            vf_coef: cfg.vf_coef,
            ent_coef: cfg.ent_coef,
        };
        let mut order: Vec<usize> = (0..n_chunks).collect();
        let mut sums = [0.0f64; 5];
        let mut count = 0u64;
        let mut nan_skips = 0u64;
        // Parameters can still overflow with finite gradients; keep the state to go back to.
        let saved = self.adam.snapshot();
        let saved_t = self.adam.t;
        'epochs: for _ in 0..cfg.epochs {
            order.shuffle(rng);
            for mb in order.chunks(per_mb) {
                let inner_reset = mb.iter().any(|&j| chunks.inner_reset[j]);
                let idx = Tensor::from_slice(&mb.iter().map(|&j| j as i64).collect::<Vec<_>>());
                let pick = |x: &Tensor| x.index_select(1, &idx);
                let out = policy.forward(
                    &pick(&chunks.obs),
                    &pick(&chunks.init_state),
                    &pick(&chunks.starts),
                    inner_reset,
                );
                let new_log_prob = policy.log_prob(&out.mean, &pick(&chunks.actions));
                let terms = ppo_loss(
                    &LossInputs {
                        new_log_prob: &new_log_prob,
                        old_log_prob: &pick(&chunks.log_probs),
                        advantages: &pick(&chunks.advantages),
                        new_values: &out.value,
                        old_values: &pick(&chunks.values),
                        returns: &pick(&chunks.returns),
                        entropy: &policy.entropy(&out.mean),
                    },
                    coefs,
                );
                let loss = terms.loss.double_value(&[]);
                self.adam.zero_grad();
                let finite = loss.is_finite() && {
                    terms.loss.backward();
                    self.adam.clip_grad_norm(cfg.max_grad_norm).is_finite()
                };
                if !finite {
                    self.adam.zero_grad();
                    nan_skips += 1;
                    self.consecutive_skips += 1;
                    eprintln!("warning: skipped a minibatch update: non-finite loss or gradients");
                    anyhow::ensure!(
                        self.consecutive_skips < MAX_CONSECUTIVE_SKIPS,
                        "{MAX_CONSECUTIVE_SKIPS} minibatch updates in a row had non-finite loss or \
                         gradients; stopping (the latest checkpoint is intact)"
                    );
                    continue;
                }
                self.consecutive_skips = 0;
                self.adam.step(self.lr);
                let kl = terms.approx_kl.double_value(&[]);
                for (s, v) in sums.iter_mut().zip([
                    terms.policy_loss.double_value(&[]),
                    terms.value_loss.double_value(&[]),
                    terms.entropy.double_value(&[]),
                    kl,
                    terms.clip_frac.double_value(&[]),
                ]) {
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
        if !self.adam.params_finite() {
            self.adam.restore(&saved, saved_t);
            nan_skips += 1;
            self.consecutive_skips += 1;
            eprintln!("warning: the update made parameters non-finite; reverted it");
            anyhow::ensure!(
                self.consecutive_skips < MAX_CONSECUTIVE_SKIPS,
                "{MAX_CONSECUTIVE_SKIPS} updates in a row were skipped for non-finite values; \
                 stopping (the latest checkpoint is intact)"
            );
        }
        let n = count.max(1) as f64;
        Ok(UpdateStats {
            policy_loss: sums[0] / n,
            value_loss: sums[1] / n,
            entropy: sums[2] / n,
            approx_kl: sums[3] / n,
            clip_frac: sums[4] / n,
            explained_variance: explained_variance(&rollout.values, &rollout.returns),
            lr: self.lr,
            action_std_mean: policy.log_std().exp().mean(Kind::Float).double_value(&[]),
            nan_skips,
        })
    }
}
