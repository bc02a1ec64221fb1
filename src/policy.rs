//! The Gaussian actor-critic: optional MLP encoder → GRU → actor mean head and critic value
//! head, with a state-independent learned log-std. The recurrent state is a value passed in
//! and returned, never kept inside the module.
//!
//! Shapes are time-major: observations `[L, M, obs_dim]`, episode-start flags `[L, M]`,
//! recurrent state `[1, M, state_size]`.
use std::sync::Mutex;

use tch::nn::{self, Module, RNN};
use tch::{Kind, Tensor};

use crate::config::{Activation, Arch, Config};
pub use crate::gru::Backprop;
use crate::gru::{self, GruWeights, StepGru};

/// Sizes and choices that fix the network's shape.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicySpec {
    /// Observation size.
    pub obs_dim: i64,
    /// Action size.
    pub act_dim: i64,
    /// Network family.
    pub arch: Arch,
    /// Encoder layer sizes.
    pub encoder_layers: Vec<i64>,
    /// GRU hidden size.
    pub hidden_size: i64,
    /// Shared actor/critic trunk.
    pub shared_trunk: bool,
    /// Encoder activation.
    pub activation: Activation,
    /// Initial log-std.
    pub init_log_std: f64,
    /// Log-std clamp range.
    pub log_std_range: (f64, f64),
    /// Number of discrete actions: a Categorical head with this many logits; 0 selects the
    /// Gaussian head.
    pub discrete: i64,
}

impl PolicySpec {
    /// The network spec a config asks for.
    pub fn from_config(cfg: &Config, obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim: obs_dim as i64,
            act_dim: act_dim as i64,
            arch: cfg.arch,
            encoder_layers: cfg.encoder_layers.clone(),
            hidden_size: cfg.hidden_size,
            shared_trunk: cfg.shared_trunk,
            activation: cfg.activation,
            init_log_std: cfg.init_log_std,
            log_std_range: (cfg.log_std_min, cfg.log_std_max),
            discrete: 0,
        }
    }

    /// The spec for a task: a Categorical head for discrete tasks, else Gaussian.
    pub fn for_task(cfg: &Config, task: &crate::env::TaskSpec) -> Self {
        Self {
            discrete: task.num_discrete() as i64,
            ..Self::from_config(cfg, task.obs_dim, task.act_dim)
        }
    }

    /// Width of the actor head: the logits of a discrete policy, else the action mean.
    pub fn head_dim(&self) -> i64 {
        if self.discrete > 0 {
            self.discrete
        } else {
            self.act_dim
        }
    }

    /// How many parameters the network has, saturating at `u64::MAX` for absurd sizes.
    pub fn param_count(&self) -> u64 {
        let linear = |i: u64, o: u64| i.saturating_mul(o).saturating_add(o);
        let mut dim = self.obs_dim as u64;
        let mut trunk = 0u64;
        for &n in &self.encoder_layers {
            trunk = trunk.saturating_add(linear(dim, n as u64));
            dim = n as u64;
        }
        if self.arch == Arch::Gru {
            let h = self.hidden_size as u64;
            let gates = h.saturating_mul(3);
            trunk = trunk
                .saturating_add(linear(dim, gates))
                .saturating_add(linear(h, gates));
            dim = h;
        }
        let trunks = if self.shared_trunk { 1 } else { 2 };
        trunk
            .saturating_mul(trunks)
            .saturating_add(linear(dim, self.head_dim() as u64))
            .saturating_add(linear(dim, 1))
            .saturating_add(self.act_dim as u64)
    }

    /// Floats per sample that a minibatch's forward pass keeps for its backward, counted
    /// low: each trunk's input, each encoder layer's pre-activation and output, and the
    /// GRU's two gate projections and new state (the temporaries and gradients are left out).
    pub fn saved_floats_per_sample(&self) -> u64 {
        let encoder = (self.encoder_layers.iter()).fold(0u64, |sum, &n| {
            sum.saturating_add((n as u64).saturating_mul(2))
        });
        let gru = match self.arch {
            Arch::Gru => (self.hidden_size as u64).saturating_mul(7),
            Arch::Mlp => 0,
        };
        let trunks = if self.shared_trunk { 1 } else { 2 };
        (self.obs_dim as u64)
            .saturating_add(encoder)
            .saturating_add(gru)
            .saturating_mul(trunks)
    }

    /// Width of the recurrent state per env (0 for `mlp`).
    pub fn state_size(&self) -> i64 {
        match (self.arch, self.shared_trunk) {
            (Arch::Mlp, _) => 0,
            (Arch::Gru, true) => self.hidden_size,
            (Arch::Gru, false) => self.hidden_size.saturating_mul(2),
        }
    }
}

/// Encoder plus optional GRU.
#[derive(Debug)]
struct Trunk {
    layers: Vec<nn::Linear>,
    gru: Option<nn::GRU>,
    /// The GRU's parameters, for the taped forward of the update (see [`gru`]).
    gru_weights: Option<GruWeights>,
    activation: Activation,
    out_dim: i64,
}

impl Trunk {
    fn new(p: nn::Path, spec: &PolicySpec) -> Self {
        let gain = match spec.activation {
            Activation::Tanh => 5.0 / 3.0,
            Activation::Elu => 2f64.sqrt(),
        };
        let mut layers = Vec::new();
        let mut dim = spec.obs_dim;
        for (i, &n) in spec.encoder_layers.iter().enumerate() {
            layers.push(orthogonal_linear(&p / format!("enc{i}"), dim, n, gain));
            dim = n;
        }
        let gru_path = &p / "gru";
        let gru = (spec.arch == Arch::Gru).then(|| {
            let g = nn::gru(
                &gru_path,
                dim,
                spec.hidden_size,
                nn::RNNConfig {
                    // Time-major `[L, M, D]` everywhere; tch defaults to batch-first.
                    batch_first: false,
                    w_ih_init: nn::Init::Orthogonal { gain: 1.0 },
                    w_hh_init: nn::Init::Orthogonal { gain: 1.0 },
                    b_ih_init: Some(nn::Init::Const(0.0)),
                    b_hh_init: Some(nn::Init::Const(0.0)),
                    ..Default::default()
                },
            );
            dim = spec.hidden_size;
            g
        });
        let gru_weights = gru.as_ref().and_then(|_| GruWeights::from_path(&gru_path));
        Self {
            layers,
            gru,
            gru_weights,
            activation: spec.activation,
            out_dim: dim,
        }
    }

    /// `x`: `[L, M, obs_dim]`; `h0`: `[1, M, H]`; `keep`: `[L, M, 1]` = 1 − episode start.
    /// With `bp`, on the CPU, the GRU is the taped one of [`gru`], which needs no `cuts`.
    fn forward(
        &self,
        x: &Tensor,
        h0: &Tensor,
        keep: &Tensor,
        cuts: &[i64],
        bp: Option<&mut Backprop>,
    ) -> (Tensor, Tensor) {
        let y = self.encode(x);
        let Some(gru) = &self.gru else {
            return (y, h0.shallow_clone());
        };
        if let (Some(bp), Some(w)) = (bp, &self.gru_weights) {
            if w.on_cpu_f32() && y.numel() > 0 {
                let flags = Vec::<f32>::try_from(keep.reshape([-1])).unwrap_or_default();
                return gru::forward(w, &y, h0, flags, bp);
            }
        }
        // The state entering step 0 is zeroed where an episode starts there.
        let h = h0 * keep.get(0).unsqueeze(0);
        if cuts.is_empty() {
            // No episode starts inside the chunks: one fused call over the whole sequence.
            let (out, s) = gru.seq_init(&y, &nn::GRUState(h));
            return (out, s.0);
        }
        // Cut the sequence at every step where some chunk starts an episode, run each piece
        // as one fused call, and zero the state of the chunks that start one at the cut.
        let len = y.size()[0];
        let mut state = h;
        let mut outs = Vec::with_capacity(cuts.len() + 1);
        let bounds: Vec<i64> = std::iter::once(0)
            .chain(cuts.iter().copied())
            .chain(std::iter::once(len))
            .collect();
        for w in bounds.windows(2) {
            let (from, to) = (w[0], w[1]);
            if from > 0 {
                state *= keep.get(from).unsqueeze(0);
            }
            let (out, s) = gru.seq_init(&y.narrow(0, from, to - from), &nn::GRUState(state));
            outs.push(out);
            state = s.0;
        }
        (Tensor::cat(&outs, 0), state)
    }

    /// The encoder's output for `x`.
    fn encode(&self, x: &Tensor) -> Tensor {
        let mut y = x.shallow_clone();
        for l in &self.layers {
            y = self.activate(l.forward(&y));
        }
        y
    }

    /// `y` through the encoder's activation.
    fn activate(&self, y: Tensor) -> Tensor {
        match self.activation {
            Activation::Tanh => y.tanh(),
            Activation::Elu => y.elu(),
        }
    }

    /// This trunk's weights for [`Trunk::step`] (`None` off the CPU or in another dtype).
    fn for_steps(&self) -> Option<StepTrunk> {
        let gru = match (&self.gru_weights, self.gru.is_some()) {
            (Some(w), true) if w.on_cpu_f32() => Some(w.for_steps()),
            (_, true) => return None,
            _ => None,
        };
        Some(StepTrunk {
            layers: self
                .layers
                .iter()
                .map(StepLinear::of)
                .collect::<Option<_>>()?,
            gru,
        })
    }

    /// [`Trunk::forward`] for one step (`x`: `[1, M, obs_dim]`) without gradients, on the
    /// weights `w` made by [`Trunk::for_steps`]; the same ops but for the products' layout.
    fn step(&self, w: &StepTrunk, x: &Tensor, h0: &Tensor, keep: &Tensor) -> (Tensor, Tensor) {
        let m = x.size()[1];
        let mut y = x.reshape([m, -1]);
        for l in &w.layers {
            y = self.activate(l.apply(&y));
        }
        let Some(gru) = &w.gru else {
            return (y.unsqueeze(0), h0.shallow_clone());
        };
        let h = (h0 * keep.get(0).unsqueeze(0)).reshape([m, -1]);
        let h = gru.step(&y, &h).unsqueeze(0);
        (h.shallow_clone(), h)
    }

    /// [`Trunk::step`] of a recurrent trunk on `x` (`[M, obs_dim]`) from `h` (`[M, H]`, the
    /// state entering the step with the episode starts already zeroed); returns `[M, H]`,
    /// which is both the output and the new state.
    fn step_gru(&self, w: &StepTrunk, gru: &StepGru, x: &Tensor, h: &Tensor) -> Tensor {
        let mut y = x.shallow_clone();
        for l in &w.layers {
            y = self.activate(l.apply(&y));
        }
        gru.step(&y, h)
    }
}

/// A linear layer's weight transposed into a contiguous `[in, out]` copy, with its bias:
/// for the narrow batch of one step MKL multiplies that layout without repacking the
/// weight, which `nn::Linear`'s `[out, in]` needs on every call.
#[derive(Debug)]
struct StepLinear {
    wt: Tensor,
    b: Tensor,
}

impl StepLinear {
    fn of(l: &nn::Linear) -> Option<Self> {
        let on_cpu_f32 = l.ws.device() == tch::Device::Cpu && l.ws.kind() == Kind::Float;
        let b = l.bs.as_ref().filter(|_| on_cpu_f32)?;
        Some(Self {
            wt: l.ws.detach().tr().contiguous(),
            b: b.detach().copy(),
        })
    }

    /// `x` (`[M, in]`) through the layer.
    fn apply(&self, x: &Tensor) -> Tensor {
        self.b.addmm(x, &self.wt)
    }
}

/// A trunk's weights as [`Trunk::step`] reads them.
#[derive(Debug)]
struct StepTrunk {
    layers: Vec<StepLinear>,
    gru: Option<StepGru>,
}

/// A copy of an [`ActorCritic`]'s weights laid out for one-step inference on the CPU
/// (see [`ActorCritic::step_weights`]); it does not follow later changes of the weights.
#[derive(Debug)]
pub struct StepWeights {
    actor: StepTrunk,
    critic: Option<StepTrunk>,
}

/// The steps `t > 0` at which some chunk of `starts` (`[L, M]`) starts an episode (none
/// are looked for without `inner_reset`).
fn cuts(starts: &Tensor, inner_reset: bool) -> Vec<i64> {
    let (true, Ok((len, chunks))) = (inner_reset, starts.size2()) else {
        return Vec::new();
    };
    let flags =
        Vec::<f32>::try_from(starts.to_device(tch::Device::Cpu).reshape([-1])).unwrap_or_default();
    (1..len)
        .filter(|&t| {
            flags[(t * chunks) as usize..((t + 1) * chunks) as usize]
                .iter()
                .any(|&f| f != 0.0)
        })
        .collect()
}

/// Episode-start flags as a `[1, B]` float tensor.
pub fn starts_tensor(starts: &[bool]) -> Tensor {
    let v: Vec<f32> = starts.iter().map(|&s| s as u8 as f32).collect();
    Tensor::from_slice(&v).view([1, starts.len() as i64])
}

/// Where [`ActorCritic::infer_rows`] writes, each row-major over the envs.
pub struct StepRows<'a> {
    /// Action means (or logits), `[M·head_dim]`.
    pub mean: &'a mut [f32],
    /// Values, `[M]`.
    pub value: &'a mut [f32],
    /// The recurrent state after the step, `[M·state_size]`.
    pub state: &'a mut [f32],
}

/// The two halves of [`ActorCritic::infer_rows`], each writing its own outputs.
struct RowJobs<A, C> {
    actor: A,
    critic: C,
}

// SAFETY: as for `InferenceJobs`: the two jobs read shared inputs (plain slices and the
// weights of disjoint trunks) and write disjoint outputs, each behind its own lock.
unsafe impl<A, C> Sync for RowJobs<A, C> {}

impl<A: Fn(), C: Fn()> RowJobs<A, C> {
    fn run(&self, job: usize) {
        let _guard = tch::no_grad_guard();
        one_intra_op_thread();
        if job == 0 {
            (self.actor)()
        } else {
            (self.critic)()
        }
    }
}

/// The two halves of [`ActorCritic::infer_split`], each an output and a recurrent state.
struct InferenceJobs<A, C> {
    actor: A,
    critic: C,
    results: [Mutex<Option<(Tensor, Tensor)>>; 2],
}

// SAFETY: `run_both` runs each job once, possibly both at the same time on two threads.
// They read shared input tensors and write disjoint results, and the actor's and critic's
// parameters are disjoint; libtorch allows concurrent reads of a tensor.
unsafe impl<A, C> Sync for InferenceJobs<A, C> {}

impl<A, C> InferenceJobs<A, C>
where
    A: Fn() -> (Tensor, Tensor),
    C: Fn() -> (Tensor, Tensor),
{
    fn run(&self, job: usize) {
        // Grad mode and the intra-op thread count are per thread; this may be a helper's.
        let _guard = tch::no_grad_guard();
        one_intra_op_thread();
        let r = if job == 0 {
            (self.actor)()
        } else {
            (self.critic)()
        };
        *self.results[job].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
    }
}

/// Limits this thread's libtorch ops to one intra-op thread (a per-thread setting), once.
pub fn one_intra_op_thread() {
    thread_local! {
        static DONE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    }
    DONE.with(|d| {
        if !d.replace(true) {
            tch::set_num_threads(1);
        }
    });
}

/// `[L, M, 1]`: 1 − episode start.
fn keep_mask(starts: &Tensor) -> Tensor {
    (starts.ones_like() - starts).unsqueeze(-1)
}

fn orthogonal_linear(p: nn::Path, i: i64, o: i64, gain: f64) -> nn::Linear {
    nn::linear(
        p,
        i,
        o,
        nn::LinearConfig {
            ws_init: nn::Init::Orthogonal { gain },
            bs_init: Some(nn::Init::Const(0.0)),
            bias: true,
        },
    )
}

/// Result of a forward pass.
#[derive(Debug)]
pub struct PolicyOut {
    /// Action mean `[L, M, act_dim]` (Gaussian), or logits `[L, M, n]` (Categorical).
    pub mean: Tensor,
    /// State value, `[L, M]`.
    pub value: Tensor,
    /// Recurrent state after the last step, `[1, M, state_size]`.
    pub state: Tensor,
}

/// Path prefixes of the critic's parameters (its trunk and value head).
const CRITIC: &str = "critic";
const VALUE_HEAD: &str = "value_head";

/// The actor-critic network and its parameters.
pub struct ActorCritic {
    /// All parameters (saved with checkpoints).
    pub vs: nn::VarStore,
    /// The shape it was built with.
    pub spec: PolicySpec,
    actor: Trunk,
    critic: Option<Trunk>,
    mean_head: nn::Linear,
    value_head: nn::Linear,
    log_std: Tensor,
}

impl ActorCritic {
    /// A freshly initialised network (CPU, f32) whose initial weights depend only on `seed`.
    pub fn new(spec: PolicySpec, seed: i64) -> Self {
        crate::precision::resolve_unary_kernels();
        // Torch's init RNG is process-global: hold a lock from seeding to the last draw so
        // that networks built on other threads cannot interleave their draws with ours.
        static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());
        let _lock = INIT.lock().unwrap_or_else(|e| e.into_inner());
        tch::manual_seed(seed);
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let root = vs.root();
        let actor = Trunk::new(&root / "actor", &spec);
        let critic = (!spec.shared_trunk).then(|| Trunk::new(&root / CRITIC, &spec));
        let critic_dim = critic.as_ref().map_or(actor.out_dim, |c| c.out_dim);
        // CleanRL's init: a small actor head keeps initial actions near zero.
        let mean_head =
            orthogonal_linear(&root / "mean_head", actor.out_dim, spec.head_dim(), 0.01);
        let value_head = orthogonal_linear(&root / VALUE_HEAD, critic_dim, 1, 1.0);
        let log_std = root.var(
            "log_std",
            &[spec.act_dim],
            nn::Init::Const(spec.init_log_std),
        );
        Self {
            vs,
            spec,
            actor,
            critic,
            mean_head,
            value_head,
            log_std,
        }
    }

    /// The same network with its parameters moved to `device`; they are initialised on the
    /// CPU, so a seed gives the same weights on every device.
    pub fn on(self, device: tch::Device) -> Self {
        let mut me = self;
        me.vs.set_device(device);
        me
    }

    /// Where the parameters live.
    pub fn device(&self) -> tch::Device {
        self.vs.device()
    }

    /// Zero recurrent state for `m` envs, `[1, m, state_size]`.
    pub fn zero_state(&self, m: i64) -> Tensor {
        Tensor::zeros([1, m, self.spec.state_size()], (Kind::Float, self.device()))
    }

    /// Runs a sequence. `starts` (`[L, M]`, 1.0 where an episode starts) resets the state at
    /// those steps; `inner_reset` must be true when any start lies at `t > 0`: the sequence
    /// is then cut at those steps into pieces, each one fused call. Without it the whole
    /// sequence is one fused call.
    pub fn forward(
        &self,
        obs: &Tensor,
        state: &Tensor,
        starts: &Tensor,
        inner_reset: bool,
    ) -> PolicyOut {
        self.forward_with(obs, state, starts, inner_reset, None)
    }

    /// [`ActorCritic::forward`] for the update: differentiate the loss with
    /// `bp.backward(&loss)`. On the CPU the GRU is [`gru::forward`], which resets the state
    /// step by step (so `inner_reset` is not needed there) and whose backward is written
    /// by hand; elsewhere it is `forward` and autograd.
    pub fn forward_taped(
        &self,
        obs: &Tensor,
        state: &Tensor,
        starts: &Tensor,
        inner_reset: bool,
        bp: &mut Backprop,
    ) -> PolicyOut {
        self.forward_with(obs, state, starts, inner_reset, Some(bp))
    }

    fn forward_with(
        &self,
        obs: &Tensor,
        state: &Tensor,
        starts: &Tensor,
        inner_reset: bool,
        mut bp: Option<&mut Backprop>,
    ) -> PolicyOut {
        let (keep, cuts) = (keep_mask(starts), cuts(starts, inner_reset));
        let (a_out, a_state) = self.actor_trunk(obs, state, &keep, &cuts, bp.as_deref_mut());
        let (c_out, new_state) = match &self.critic {
            Some(c) => {
                let (c_out, c_state) = c.forward(obs, &self.critic_state(state), &keep, &cuts, bp);
                let st = if self.spec.arch == Arch::Gru {
                    Tensor::cat(&[&a_state, &c_state], 2)
                } else {
                    a_state
                };
                (c_out, st)
            }
            None => (a_out.shallow_clone(), a_state),
        };
        PolicyOut {
            mean: self.mean_head.forward(&a_out),
            value: self.value_head.forward(&c_out).squeeze_dim(-1),
            state: new_state,
        }
    }

    /// The actor alone for one step (`obs`: `[1, M, obs_dim]`) from its own state `h`
    /// (`[1, M, actor_state_size]`), with no episode start: the head output `[1, M,
    /// head_dim]` and the actor's next state. The same ops as [`ActorCritic::forward`]'s
    /// actor, so the same numbers; `export` traces it.
    pub fn actor_step(&self, obs: &Tensor, h: &Tensor) -> (Tensor, Tensor) {
        let y = self.actor.encode(obs);
        let (out, next) = match &self.actor.gru {
            Some(gru) => {
                let (out, s) = gru.seq_init(&y, &nn::GRUState(h.shallow_clone()));
                (out, s.0)
            }
            None => (y, h.shallow_clone()),
        };
        (self.mean_head.forward(&out), next)
    }

    /// Width of the actor's part of the recurrent state (0 for `mlp`).
    pub fn actor_state_size(&self) -> i64 {
        match self.spec.arch {
            Arch::Gru => self.spec.hidden_size,
            Arch::Mlp => 0,
        }
    }

    /// Whether the parameter `name` (as in [`ActorCritic::named_params`]) belongs to the
    /// critic: its trunk or the value head.
    pub fn is_critic_param(&self, name: &str) -> bool {
        self.critic.is_some() && matches!(name.split('.').next(), Some(CRITIC | VALUE_HEAD))
    }

    /// With separate trunks, the actor and the critic are two networks: a loss that adds
    /// their terms can run each one's forward and backward on its own thread.
    pub fn critic_is_separate(&self) -> bool {
        self.critic.is_some()
    }

    /// The actor's head output alone (`mean` of [`ActorCritic::forward_taped`]); the
    /// arguments are those of `forward_taped`.
    pub fn actor_forward(
        &self,
        obs: &Tensor,
        state: &Tensor,
        starts: &Tensor,
        inner_reset: bool,
        bp: &mut Backprop,
    ) -> Tensor {
        let cuts = cuts(starts, inner_reset);
        let (a_out, _) = self.actor_trunk(obs, state, &keep_mask(starts), &cuts, Some(bp));
        self.mean_head.forward(&a_out)
    }

    /// The weights as they are now, laid out for [`ActorCritic::infer_split`]: on the CPU
    /// that layout makes a step's products 1.6–1.9× faster. `None` off the CPU. Make it
    /// again after the weights change; collection makes one per rollout.
    pub fn step_weights(&self) -> Option<StepWeights> {
        let _guard = tch::no_grad_guard();
        Some(StepWeights {
            actor: self.actor.for_steps()?,
            critic: match &self.critic {
                Some(c) => Some(c.for_steps()?),
                None => None,
            },
        })
    }

    /// [`ActorCritic::forward`] for one step (`obs`: `[1, M, obs_dim]`) without gradients,
    /// as two jobs (the actor's trunk and head, and the critic's) that `run_both` runs, on
    /// two threads if it can: the critic's is separate, so the two share no parameter and
    /// the outputs are the same to the bit as when one thread runs both. With a shared
    /// trunk there is one job, run here.
    ///
    /// With `steps` (made by [`ActorCritic::step_weights`] from these weights) the trunks'
    /// products read its layout: the same function, within float rounding of `forward`.
    /// MKL rounds some narrow products differently by layout (1 or 5 rows); on the tasks'
    /// default configs, 8 or 16 envs, training is bitwise what it is without. Without
    /// `steps`, this is `forward`.
    pub fn infer_split<E>(
        &self,
        steps: Option<&StepWeights>,
        obs: &Tensor,
        state: &Tensor,
        starts: &Tensor,
        run_both: impl FnOnce(&(dyn Fn() + Sync), &(dyn Fn() + Sync)) -> Result<(), E>,
    ) -> Result<PolicyOut, E> {
        let _guard = tch::no_grad_guard();
        let keep = keep_mask(starts);
        let Some(critic) = &self.critic else {
            let Some(w) = steps else {
                return Ok(self.forward(obs, state, starts, false));
            };
            let (out, state) = self.actor.step(&w.actor, obs, state, &keep);
            return Ok(PolicyOut {
                mean: self.mean_head.forward(&out),
                value: self.value_head.forward(&out).squeeze_dim(-1),
                state,
            });
        };
        let critic_state = self.critic_state(state);
        let actor_state = self.actor_state(state);
        let jobs = InferenceJobs {
            actor: || match steps {
                Some(w) => {
                    let (out, st) = self.actor.step(&w.actor, obs, &actor_state, &keep);
                    (self.mean_head.forward(&out), st)
                }
                None => {
                    let (out, st) = self.actor_trunk(obs, state, &keep, &[], None);
                    (self.mean_head.forward(&out), st)
                }
            },
            critic: || match steps.and_then(|w| w.critic.as_ref()) {
                Some(c) => {
                    let (out, st) = critic.step(c, obs, &critic_state, &keep);
                    (self.value_head.forward(&out).squeeze_dim(-1), st)
                }
                None => {
                    let (out, st) = critic.forward(obs, &critic_state, &keep, &[], None);
                    (self.value_head.forward(&out).squeeze_dim(-1), st)
                }
            },
            results: [Mutex::new(None), Mutex::new(None)],
        };
        run_both(&|| jobs.run(0), &|| jobs.run(1))?;
        let [(mean, a_state), (value, c_state)] = jobs.results.map(|r| {
            r.into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .expect("run_both runs both jobs")
        });
        let state = if self.spec.arch == Arch::Gru {
            Tensor::cat(&[&a_state, &c_state], 2)
        } else {
            a_state
        };
        Ok(PolicyOut { mean, value, state })
    }

    /// [`ActorCritic::infer_split`] for collection, on plain rows: `obs` (`[M·obs_dim]`,
    /// normalized), `starts` (`[M]`) and `state` (`[M·state_size]`, entering the step) in,
    /// `out` written. With a recurrent critic of its own on the CPU, each half makes its
    /// inputs and copies its outputs out itself, so that around the two halves this thread
    /// runs no tensor op (the keep mask, the state's views and their join took about 40 µs
    /// per humanoid step). The results are `infer_split`'s to the bit; for other policies
    /// it is `infer_split` with copies.
    pub fn infer_rows<E>(
        &self,
        steps: Option<&StepWeights>,
        obs: &[f32],
        starts: &[bool],
        state: &[f32],
        out: StepRows,
        run_both: impl FnOnce(&(dyn Fn() + Sync), &(dyn Fn() + Sync)) -> Result<(), E>,
    ) -> Result<(), E> {
        let m = starts.len();
        let rows = |t: &Tensor, dst: &mut [f32]| {
            let n = dst.len();
            t.to_device(tch::Device::Cpu)
                .to_kind(Kind::Float)
                .contiguous()
                .view([-1])
                .copy_data(dst, n);
        };
        let fast = match (steps, &self.critic) {
            (Some(w), Some(critic)) if self.spec.arch == Arch::Gru && m > 0 => {
                match (&w.actor.gru, w.critic.as_ref()) {
                    (Some(a_gru), Some(c)) => {
                        c.gru.as_ref().map(|c_gru| (w, critic, a_gru, c, c_gru))
                    }
                    _ => None,
                }
            }
            _ => None,
        };
        let Some((w, critic, a_gru, c, c_gru)) = fast else {
            let _guard = tch::no_grad_guard();
            let dev = self.device();
            let obs_t = Tensor::from_slice(obs)
                .view([1, m as i64, -1])
                .to_device(dev);
            let starts_t = starts_tensor(starts).to_device(dev);
            let state_t = Tensor::from_slice(state)
                .view([1, m as i64, (state.len() / m.max(1)) as i64])
                .to_device(dev);
            let o = self.infer_split(steps, &obs_t, &state_t, &starts_t, run_both)?;
            rows(&o.mean, out.mean);
            rows(&o.value, out.value);
            rows(&o.state, out.state);
            return Ok(());
        };
        let h = self.spec.hidden_size as usize;
        let s = 2 * h;
        let (mean, value) = (Mutex::new(out.mean), Mutex::new(out.value));
        let next = Mutex::new(out.state);
        // Half `part`'s new state `y` (`[M, H]`) into its columns of every row of `next`.
        let put_state = |part: usize, y: &Tensor| {
            let y = y.contiguous();
            // SAFETY: a contiguous f32 CPU tensor (step weights exist only for those) that
            // only this job holds.
            let y = unsafe { crate::slices::slice(&y) };
            let mut next = next.lock().unwrap_or_else(|e| e.into_inner());
            for (dst, src) in next.chunks_exact_mut(s).zip(y.chunks_exact(h)) {
                dst[part * h..(part + 1) * h].copy_from_slice(src);
            }
        };
        // Half `part` (0: actor, 1: critic) of the state entering the step, zeroed where an
        // episode starts: the product the tensor path takes, so the same to the bit.
        let entering = |part: usize| {
            let mut hs = vec![0f32; m * h];
            for ((dst, src), &start) in hs
                .chunks_exact_mut(h)
                .zip(state.chunks_exact(s))
                .zip(starts)
            {
                let keep = if start { 0.0 } else { 1.0 };
                for (d, &x) in dst.iter_mut().zip(&src[part * h..(part + 1) * h]) {
                    *d = x * keep;
                }
            }
            Tensor::from_slice(&hs).view([m as i64, h as i64])
        };
        let x = || Tensor::from_slice(obs).view([m as i64, -1]);
        let jobs = RowJobs {
            actor: || {
                let y = self.actor.step_gru(&w.actor, a_gru, &x(), &entering(0));
                rows(
                    &self.mean_head.forward(&y),
                    &mut mean.lock().unwrap_or_else(|e| e.into_inner()),
                );
                put_state(0, &y);
            },
            critic: || {
                let y = critic.step_gru(c, c_gru, &x(), &entering(1));
                rows(
                    &self.value_head.forward(&y),
                    &mut value.lock().unwrap_or_else(|e| e.into_inner()),
                );
                put_state(1, &y);
            },
        };
        run_both(&|| jobs.run(0), &|| jobs.run(1))?;
        Ok(())
    }

    /// The critic's values alone (`value` of [`ActorCritic::forward_taped`]), for a policy
    /// whose critic is separate; `None` otherwise.
    pub fn critic_forward(
        &self,
        obs: &Tensor,
        state: &Tensor,
        starts: &Tensor,
        inner_reset: bool,
        bp: &mut Backprop,
    ) -> Option<Tensor> {
        let c = self.critic.as_ref()?;
        let cuts = cuts(starts, inner_reset);
        let keep = keep_mask(starts);
        let (c_out, _) = c.forward(obs, &self.critic_state(state), &keep, &cuts, Some(bp));
        Some(self.value_head.forward(&c_out).squeeze_dim(-1))
    }

    fn actor_trunk(
        &self,
        obs: &Tensor,
        state: &Tensor,
        keep: &Tensor,
        cuts: &[i64],
        bp: Option<&mut Backprop>,
    ) -> (Tensor, Tensor) {
        self.actor
            .forward(obs, &self.actor_state(state), keep, cuts, bp)
    }

    /// The actor's part of a recurrent state (the whole state without a separate GRU).
    fn actor_state(&self, state: &Tensor) -> Tensor {
        match (&self.critic, self.spec.arch) {
            (Some(_), Arch::Gru) => state.narrow(2, 0, self.spec.hidden_size),
            _ => state.shallow_clone(),
        }
    }

    /// The critic's part of a recurrent state (the whole state without a separate GRU).
    fn critic_state(&self, state: &Tensor) -> Tensor {
        let h = self.spec.hidden_size;
        match (&self.critic, self.spec.arch) {
            (Some(_), Arch::Gru) => state.narrow(2, h, h),
            _ => state.shallow_clone(),
        }
    }

    /// The clamped log-std, `[act_dim]`.
    pub fn log_std(&self) -> Tensor {
        self.log_std
            .clamp(self.spec.log_std_range.0, self.spec.log_std_range.1)
    }

    /// Log-probability of `actions` (`[..., act_dim]`; for a Categorical head `[..., 1]`
    /// holding indices) under the head output `mean`: `[...]`.
    pub fn log_prob(&self, mean: &Tensor, actions: &Tensor) -> Tensor {
        if self.spec.discrete > 0 {
            return mean
                .log_softmax(-1, Kind::Float)
                .gather(-1, &actions.to_kind(Kind::Int64), false)
                .squeeze_dim(-1);
        }
        let log_std = self.log_std();
        let z = (actions - mean) * (-&log_std).exp();
        (z.square() * -0.5 - &log_std - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(
            -1,
            false,
            Kind::Float,
        )
    }

    /// Mean entropy of the action distribution over the head outputs `mean`, a scalar (for
    /// the Gaussian it is the same in every state).
    pub fn entropy(&self, mean: &Tensor) -> Tensor {
        if self.spec.discrete > 0 {
            let logp = mean.log_softmax(-1, Kind::Float);
            return -(logp.exp() * &logp)
                .sum_dim_intlist(-1, false, Kind::Float)
                .mean(Kind::Float);
        }
        (self.log_std() + 0.5 * (1.0 + (2.0 * std::f64::consts::PI).ln())).sum(Kind::Float)
    }

    /// Parameters in a fixed (name-sorted) order, for the optimizer and for checkpoints.
    pub fn named_params(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<_> = self.vs.variables().into_iter().collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }
}

/// Gaussian log-density in plain Rust for one action row, matching [`ActorCritic::log_prob`].
pub fn gaussian_log_prob(mean: &[f32], log_std: &[f32], action: &[f32]) -> f32 {
    let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
    mean.iter()
        .zip(log_std)
        .zip(action)
        .map(|((&m, &ls), &a)| {
            let z = (a - m) * (-ls).exp();
            -0.5 * z * z - ls - half_log_2pi
        })
        .sum()
}

/// Log-softmax of one logit row, in plain Rust (matches `log_softmax` in [`ActorCritic`]).
pub fn log_softmax(logits: &[f32]) -> Vec<f32> {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let lse = m + logits.iter().map(|&l| (l - m).exp()).sum::<f32>().ln();
    logits.iter().map(|&l| l - lse).collect()
}

/// Index of the largest logit (the deterministic discrete action).
pub fn argmax(xs: &[f32]) -> usize {
    xs.iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |best, (i, &x)| {
            if x > best.1 {
                (i, x)
            } else {
                best
            }
        })
        .0
}
