//! Rollout storage for N envs × T steps, and GAE as a pure function over it.
//!
//! Every buffer is time-major: element `(t, b)` of a `[T, B]` buffer sits at `t * B + b`.

/// One iteration's experience, as collected.
#[derive(Debug, Clone)]
pub struct Rollout {
    /// Steps per env (T).
    pub steps: usize,
    /// Envs (B).
    pub envs: usize,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Recurrent state width.
    pub state_size: usize,
    /// Normalized observations fed to the policy, `[T, B, obs_dim]`.
    pub obs: Vec<f32>,
    /// Sampled (unclipped) actions, `[T, B, act_dim]`.
    pub actions: Vec<f32>,
    /// Log-probabilities of the actions at collection, `[T, B]`.
    pub log_probs: Vec<f32>,
    /// Value estimates at collection, `[T, B]`.
    pub values: Vec<f32>,
    /// Scaled rewards, `[T, B]`.
    pub rewards: Vec<f32>,
    /// Step ended in a terminal state, `[T, B]`.
    pub terminated: Vec<bool>,
    /// Step hit the time limit, `[T, B]`.
    pub truncated: Vec<bool>,
    /// Value of the true final observation where `truncated`, else 0, `[T, B]`.
    pub final_values: Vec<f32>,
    /// Observation `t` is the first of an episode, `[T, B]`.
    pub starts: Vec<bool>,
    /// Recurrent state entering step `t`, before the start mask, `[T, B, state_size]`.
    pub states: Vec<f32>,
    /// Value of the observation after the last step, for bootstrapping, `[B]`.
    pub last_values: Vec<f32>,
    /// GAE advantages, `[T, B]`.
    pub advantages: Vec<f32>,
    /// Value targets (advantages + values), `[T, B]`.
    pub returns: Vec<f32>,
    /// Collected by the weights from before the latest update (with `overlap`), so the
    /// update treats it as off-policy by one update.
    pub off_policy: bool,
}

impl Rollout {
    /// Zeroed storage.
    pub fn new(
        steps: usize,
        envs: usize,
        obs_dim: usize,
        act_dim: usize,
        state_size: usize,
    ) -> Self {
        let tb = steps * envs;
        Self {
            steps,
            envs,
            obs_dim,
            act_dim,
            state_size,
            obs: vec![0.0; tb * obs_dim],
            actions: vec![0.0; tb * act_dim],
            log_probs: vec![0.0; tb],
            values: vec![0.0; tb],
            rewards: vec![0.0; tb],
            terminated: vec![false; tb],
            truncated: vec![false; tb],
            final_values: vec![0.0; tb],
            starts: vec![false; tb],
            states: vec![0.0; tb * state_size],
            last_values: vec![0.0; envs],
            advantages: vec![0.0; tb],
            returns: vec![0.0; tb],
            off_policy: false,
        }
    }

    /// Computes `advantages` and `returns` in place with [`gae`].
    pub fn compute_returns(&mut self, gamma: f64, lambda: f64) {
        let (adv, ret) = gae(&GaeInput {
            steps: self.steps,
            envs: self.envs,
            rewards: &self.rewards,
            values: &self.values,
            terminated: &self.terminated,
            truncated: &self.truncated,
            final_values: &self.final_values,
            last_values: &self.last_values,
            gamma,
            lambda,
        });
        self.advantages = adv;
        self.returns = ret;
    }
}

/// Inputs of [`gae`]; all `[T, B]` except `last_values` (`[B]`).
pub struct GaeInput<'a> {
    /// T.
    pub steps: usize,
    /// B.
    pub envs: usize,
    /// Rewards.
    pub rewards: &'a [f32],
    /// V(s_t).
    pub values: &'a [f32],
    /// Terminal step: no bootstrap.
    pub terminated: &'a [bool],
    /// Time-limit step: bootstrap from `final_values`.
    pub truncated: &'a [bool],
    /// V(true final observation) at truncated steps.
    pub final_values: &'a [f32],
    /// V(s_T) after the last step.
    pub last_values: &'a [f32],
    /// Discount γ.
    pub gamma: f64,
    /// GAE λ.
    pub lambda: f64,
}

/// Generalized advantage estimation with termination and truncation kept apart.
///
/// For each step: `δ_t = r_t + γ·V_next − V(s_t)`, where `V_next` is 0 after a termination,
/// the value of the true final observation after a truncation, and `V(s_{t+1})` otherwise.
/// `A_t = δ_t + γλ·A_{t+1}`, with the recursion cut at every episode end. Returns
/// `(advantages, returns = advantages + values)`.
pub fn gae(x: &GaeInput) -> (Vec<f32>, Vec<f32>) {
    let (t_len, b) = (x.steps, x.envs);
    let mut adv = vec![0.0f32; t_len * b];
    let mut ret = vec![0.0f32; t_len * b];
    for e in 0..b {
        let mut next_adv = 0.0f64;
        for t in (0..t_len).rev() {
            let i = t * b + e;
            let (next_value, cont) = if x.terminated[i] {
                (0.0, 0.0)
            } else if x.truncated[i] {
                (x.final_values[i] as f64, 0.0)
            } else if t + 1 == t_len {
                (x.last_values[e] as f64, 1.0)
            } else {
                (x.values[i + b] as f64, 1.0)
            };
            let delta = x.rewards[i] as f64 + x.gamma * next_value - x.values[i] as f64;
            next_adv = delta + x.gamma * x.lambda * cont * next_adv;
            adv[i] = next_adv as f32;
            ret[i] = (next_adv + x.values[i] as f64) as f32;
        }
    }
    (adv, ret)
}
