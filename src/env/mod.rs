//! Environments with Gymnasium semantics on top of [`crate::sim`]. No tensors here: observations
//! and actions are plain `f32` slices, so that the vectorized envs can write them straight into
//! the rollout buffers.
mod cartpole;
mod locomotion;
mod quadruped;
mod racetrack;

pub use quadruped::{DEFAULT_COMMAND_EVERY, DEFAULT_COMMAND_RANGES, DEFAULT_TRACKING_SIGMA};
pub use racetrack::Track;

use std::sync::Arc;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::Distribution;
use serde::{Deserialize, Serialize};

use crate::error::input_error;
use crate::sim::{Model, Sim, SimState};

/// Static description of a task: sizes, limits and reward-term names.
#[derive(Debug, Clone)]
pub struct TaskSpec {
    /// Task name as used on the command line.
    pub name: &'static str,
    /// One-line description for `gruppo tasks`.
    pub description: &'static str,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size (one per actuator).
    pub act_dim: usize,
    /// Episode length limit in env steps; reaching it truncates the episode.
    pub max_steps: u32,
    /// Physics steps per env step.
    pub frame_skip: usize,
    /// Names of the reward terms reported in `info`, in order.
    pub reward_terms: &'static [&'static str],
    /// Names of extra per-step diagnostics (e.g. `x_velocity`), written after the terms.
    pub info_terms: &'static [&'static str],
    /// Discrete tasks: the control each action index applies to the single actuator (the
    /// action is then one value, the index). Empty for continuous tasks. For a task that is
    /// not [`Task::actuated`] only the length counts, and the entry closest to zero marks the
    /// action the `zero` baseline takes.
    pub discrete_ctrl: &'static [f64],
}

impl TaskSpec {
    /// Number of discrete actions (0 for a continuous task).
    pub fn num_discrete(&self) -> usize {
        self.discrete_ctrl.len()
    }
}

/// Task options that come from the run's config.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskParams {
    /// Half-width of the uniform reset noise on qpos and qvel (0 = start exactly at qpos0).
    pub reset_noise_scale: f64,
    /// Forward velocity the `quadruped` tasks track, in m/s.
    pub target_velocity: f64,
    /// Width σ² of the `quadruped` tasks' velocity-tracking kernels exp(−err² / σ²).
    pub tracking_sigma: f64,
    /// Track of the `racetrack` tasks.
    pub track: Track,
    /// Seed of the generated `wavy` track.
    pub track_seed: u64,
    /// Standard deviation of Gaussian noise added to every observed value (`quadruped`
    /// tasks; 0 = exact sensors).
    pub sensor_noise: f64,
    /// Ranges `[lo, hi]` the `quadruped-command` task draws its commands from: forward and
    /// lateral velocity in the base's heading frame (m/s), and yaw rate (rad/s).
    pub command_ranges: [[f64; 2]; 3],
    /// Env steps between two command draws within an episode.
    pub command_every: u32,
    /// Physics drawn per episode and pushes within it (`quadruped` tasks).
    pub randomisation: Randomisation,
}

impl Default for TaskParams {
    /// What a task built without a config uses ([`task`]).
    fn default() -> Self {
        Self {
            reset_noise_scale: 0.01,
            target_velocity: 1.0,
            tracking_sigma: DEFAULT_TRACKING_SIGMA,
            track: Track::default(),
            track_seed: 0,
            sensor_noise: 0.0,
            command_ranges: DEFAULT_COMMAND_RANGES,
            command_every: DEFAULT_COMMAND_EVERY,
            randomisation: Randomisation::NONE,
        }
    }
}

/// Domain randomisation as legged_gym trains with it: friction, a base mass and a motor
/// strength drawn at each reset, and pushes that set the base's horizontal velocity during
/// the episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Randomisation {
    /// `[lo, hi]` of the factor on every contact's sliding friction.
    pub friction_scale: [f64; 2],
    /// `[lo, hi]` of the mass added to the floating base, in kg (its inertia kept).
    pub added_mass: [f64; 2],
    /// `[lo, hi]` of the factor on every actuator's force.
    pub motor_strength: [f64; 2],
    /// Env steps between two pushes (0 = no pushes).
    pub push_every: u32,
    /// A push sets each horizontal component of the base's velocity to U(±this), m/s.
    pub push_velocity: f64,
}

impl Randomisation {
    /// Nominal physics and no pushes.
    pub const NONE: Self = Self {
        friction_scale: [1.0, 1.0],
        added_mass: [0.0, 0.0],
        motor_strength: [1.0, 1.0],
        push_every: 0,
        push_velocity: 1.0,
    };

    /// Whether episodes draw their friction, mass or motor strength.
    pub fn draws_physics(&self) -> bool {
        self.friction_scale != [1.0, 1.0]
            || self.added_mass != [0.0, 0.0]
            || self.motor_strength != [1.0, 1.0]
    }

    /// Whether anything is randomised.
    pub fn any(&self) -> bool {
        self.draws_physics() || self.push_every > 0
    }
}

/// The physics an episode runs: its draw from [`Randomisation`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodePhysics {
    /// Factor on every contact's sliding friction.
    pub friction_scale: f64,
    /// Mass added to the floating base, kg.
    pub added_mass: f64,
    /// Factor on every actuator's force (1 in checkpoints from before it existed).
    #[serde(default = "nominal_motor_strength")]
    pub motor_strength: f64,
}

fn nominal_motor_strength() -> f64 {
    1.0
}

impl EpisodePhysics {
    /// The model's own physics.
    pub const NOMINAL: Self = Self {
        friction_scale: 1.0,
        added_mass: 0.0,
        motor_strength: 1.0,
    };
}

/// Task logic: how a simulation is reset, observed and rewarded. Stateless, shared by all envs.
pub trait Task: Send + Sync {
    /// Sizes, limits and names.
    fn spec(&self) -> &TaskSpec;
    /// Checks that `model` fits the task and resolves what the task reads from it (joint
    /// order, base body, sensors); called once per env before anything else.
    fn bind(&self, _model: &Model) -> Result<()> {
        Ok(())
    }
    /// Puts the simulation into a fresh initial state, drawing any noise from `rng`.
    fn reset(&self, sim: &mut Sim, rng: &mut ChaCha8Rng);
    /// Writes the observation: all `obs_dim` values but the last [`Task::command_dim`], which
    /// [`Env`] fills with the episode's command.
    fn observe(&self, sim: &Sim, obs: &mut [f32]);
    /// Size of the command an episode follows (a velocity to track, say); 0 for none. The
    /// command is observed as the observation's last values and scored by [`Task::reward`].
    fn command_dim(&self) -> usize {
        0
    }
    /// Draws a command (length [`Task::command_dim`]) at each reset and every
    /// [`Task::command_every`] steps.
    fn draw_command(&self, _rng: &mut ChaCha8Rng, _command: &mut [f64]) {}
    /// Env steps between two command draws within an episode.
    fn command_every(&self) -> u32 {
        u32::MAX
    }
    /// For a task whose command is a velocity of the robot: where to draw it, and the
    /// commanded and the actual velocity, in world coordinates (replays draw them).
    fn command_velocities(&self, _sim: &Sim, _command: &[f64]) -> Option<CommandVelocities> {
        None
    }
    /// Records what the reward needs from the state before the step (e.g. the centre of mass).
    fn pre_step(&self, _sim: &Sim) -> [f64; 3] {
        [0.0; 3]
    }
    /// The model this task builds for itself (from its parameters), if it has one.
    fn own_model(&self) -> Option<Result<Model>> {
        None
    }
    /// Whether actions drive the model's actuators (one control each, or a discrete table
    /// for one actuator). A task that returns false moves the simulation itself in
    /// [`Task::apply_action`] and needs no actuators.
    fn actuated(&self) -> bool {
        true
    }
    /// Standard deviation of the Gaussian noise [`Env`] adds to every observed value.
    fn sensor_noise(&self) -> f64 {
        0.0
    }
    /// The physics [`Env`] draws per episode and the pushes it gives.
    fn randomisation(&self) -> Randomisation {
        Randomisation::NONE
    }
    /// For tasks that are not [`Task::actuated`]: applies a validated action to the state.
    fn apply_action(&self, _sim: &mut Sim, _action: &[f32]) {}
    /// Runs after the physics steps, before scoring and observing (e.g. to update sensors).
    fn after_step(&self, _sim: &mut Sim) {}
    /// Scores the step just taken from `action` (as given, before clipping) under the
    /// command that held during it: writes each reward term, then each info term, and
    /// returns the total reward and whether the episode terminated (a terminal state, not a
    /// time limit).
    fn reward(
        &self,
        sim: &Sim,
        before: &[f64; 3],
        step: StepInput,
        terms: &mut [f64],
    ) -> (f64, bool);
}

/// A commanded velocity beside the one achieved, in world coordinates (m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandVelocities {
    /// The point the two start from (above the robot's base).
    pub origin: [f64; 3],
    /// The velocity the command asks for.
    pub commanded: [f64; 3],
    /// The velocity the robot has.
    pub actual: [f64; 3],
}

/// What the agent asked for in the step being scored.
#[derive(Debug, Clone, Copy)]
pub struct StepInput<'a> {
    /// The action as given, before clipping.
    pub action: &'a [f32],
    /// The episode's command during the step (empty for tasks without one).
    pub command: &'a [f64],
}

/// Outcome of one env step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Reward for this step.
    pub reward: f64,
    /// The episode reached a terminal state; do not bootstrap.
    pub terminated: bool,
    /// The episode hit its time limit; bootstrap from the final observation.
    pub truncated: bool,
    /// The simulation blew up (MuJoCo reset it after a non-finite or huge state); the episode is
    /// cut here and counts as truncated.
    pub sim_reset: bool,
}

/// Gymnasium-style step result with an owned observation and named reward terms.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// Observation after the step.
    pub obs: Vec<f32>,
    /// Reward for this step.
    pub reward: f64,
    /// Terminal state reached.
    pub terminated: bool,
    /// Time limit reached.
    pub truncated: bool,
    /// Named reward terms, in the order of [`TaskSpec::reward_terms`].
    pub info: Vec<(&'static str, f64)>,
}

/// Everything needed to continue an env exactly where it was.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EnvState {
    /// MuJoCo integration state.
    pub sim: SimState,
    /// Steps taken in the current episode.
    pub elapsed: u32,
    /// Reset-noise generator.
    pub rng: ChaCha8Rng,
    /// Key of this episode's sensor-noise sequence.
    #[serde(default)]
    pub noise_key: u64,
    /// The integration state before the last physics timestep, when the env has stepped
    /// since its last reset: a restore replays that timestep (see [`Sim::before_last_step`]).
    #[serde(default)]
    pub before_last_step: Option<SimState>,
    /// The command the episode follows (empty for tasks without one).
    #[serde(default)]
    pub command: Vec<f64>,
    /// The episode's drawn physics, for a task that randomises it.
    #[serde(default)]
    pub physics: Option<EpisodePhysics>,
}

/// The names of all tasks, in the order `gruppo tasks` lists them.
pub fn task_names() -> Vec<&'static str> {
    all_tasks().iter().map(|t| t.spec().name).collect()
}

/// Every task with its default parameters, in listing order.
pub fn all_tasks() -> Vec<Arc<dyn Task>> {
    all_with(None)
}

fn all_with(params: Option<TaskParams>) -> Vec<Arc<dyn Task>> {
    let mut v = cartpole::all(params);
    v.extend(locomotion::all(params));
    v.extend(quadruped::all(params));
    v.extend(racetrack::all(params));
    v
}

/// Looks a task up by name with its default parameters; an unknown name is an input error
/// that lists the valid ones.
pub fn task(name: &str) -> Result<Arc<dyn Task>> {
    find(name, None)
}

/// Looks a task up by name with parameters from a config.
pub fn task_with(name: &str, params: TaskParams) -> Result<Arc<dyn Task>> {
    find(name, Some(params))
}

fn find(name: &str, params: Option<TaskParams>) -> Result<Arc<dyn Task>> {
    all_with(params)
        .into_iter()
        .find(|t| t.spec().name == name)
        .ok_or_else(|| {
            input_error(format!(
                "unknown task '{name}'; valid tasks: {}",
                task_names().join(", ")
            ))
        })
}

/// The model a task runs by default.
pub fn default_model(task: &dyn Task) -> Result<Model> {
    if let Some(m) = task.own_model() {
        return m;
    }
    let name = task.spec().name;
    if let Some(m) = cartpole::default_model(name) {
        return m;
    }
    if let Some(m) = quadruped::default_model(name) {
        return m;
    }
    locomotion::default_model(name)
}

/// Checks that a (possibly user-supplied) model fits a task before any env is built.
pub fn check_model(task: &dyn Task, model: &Model) -> Result<()> {
    if !task.actuated() {
        return task.bind(model);
    }
    if model.nu() == 0 {
        return Err(input_error(format!(
            "{}: model has no actuators, but task '{}' needs them",
            model.source,
            task.spec().name
        )));
    }
    task.bind(model)?;
    let spec = task.spec();
    if model.nu() == 0 {
        return Err(input_error(format!(
            "{}: model has no actuators, but task '{}' needs {}",
            model.source, spec.name, spec.act_dim
        )));
    }
    let need_nu = if spec.discrete_ctrl.is_empty() {
        spec.act_dim
    } else {
        1
    };
    if model.nu() != need_nu {
        return Err(input_error(format!(
            "{}: model has {} actuator{}, task '{}' expects {}",
            model.source,
            model.nu(),
            if model.nu() == 1 { "" } else { "s" },
            spec.name,
            need_nu
        )));
    }
    Ok(())
}

/// Refuses a model whose sizes differ from those a task with a fixed observation layout
/// reads (`nbody` where the task reads per-body arrays), naming what the layout is.
pub(super) fn expect_sizes(
    model: &Model,
    task: &str,
    (nq, nv, nbody): (usize, usize, Option<usize>),
    layout: &str,
) -> Result<()> {
    let bodies = |n: usize| nbody.map_or(String::new(), |_| format!(", {n} bodies"));
    if model.nq() != nq || model.nv() != nv || nbody.is_some_and(|n| model.nbody() != n) {
        return Err(input_error(format!(
            "{}: model has nq {}, nv {}{}; task '{task}' reads nq {nq}, nv {nv}{} ({layout})",
            model.source,
            model.nq(),
            model.nv(),
            bodies(model.nbody()),
            bodies(nbody.unwrap_or(0)),
        )));
    }
    Ok(())
}

/// Range of each continuous action value: the actuators' ctrlrange, or [−1, 1] for a task
/// that drives the simulation itself.
pub fn action_ranges(task: &dyn Task, model: &Model) -> Vec<[f64; 2]> {
    if task.actuated() {
        model.ctrl_range()
    } else {
        vec![[-1.0, 1.0]; task.spec().act_dim]
    }
}

/// One environment: a simulation, the task logic and the episode clock.
pub struct Env {
    sim: Sim,
    task: Arc<dyn Task>,
    rng: ChaCha8Rng,
    /// Sensor noise of step k of an episode comes from `derive_seed(noise_key, k)`: a
    /// function of the step, so that re-observing a restored state draws the same noise.
    noise_key: u64,
    elapsed: u32,
    ctrl_range: Vec<[f64; 2]>,
    terms: Vec<f64>,
    command: Vec<f64>,
    randomisation: Randomisation,
    /// The floating base's body and qvel address, if the model has one.
    base: Option<(usize, usize)>,
    physics: EpisodePhysics,
    /// The horizontal base velocity the last step's push set, if it pushed.
    last_push: Option<[f64; 2]>,
}

impl Env {
    /// A new env; call [`Env::reset`] before stepping.
    pub fn new(task: Arc<dyn Task>, model: &Model) -> Result<Self> {
        check_model(task.as_ref(), model)?;
        let nterms = task.spec().reward_terms.len() + task.spec().info_terms.len();
        let command_dim = task.command_dim();
        let randomisation = task.randomisation();
        if randomisation.any() {
            check_randomised_base(model, &randomisation)?;
        }
        let base = model.free_base();
        Ok(Self {
            sim: Sim::new(model)?,
            ctrl_range: model.ctrl_range(),
            task,
            rng: ChaCha8Rng::seed_from_u64(0),
            noise_key: 0,
            elapsed: 0,
            terms: vec![0.0; nterms],
            command: vec![0.0; command_dim],
            randomisation,
            base,
            physics: EpisodePhysics::NOMINAL,
            last_push: None,
        })
    }

    /// The friction and base mass of the current episode.
    pub fn physics(&self) -> EpisodePhysics {
        self.physics
    }

    /// What this env randomises.
    pub fn randomisation(&self) -> &Randomisation {
        &self.randomisation
    }

    /// The base's horizontal world velocity (m/s) that a push set at the start of the last
    /// step, if one did.
    pub fn last_push(&self) -> Option<[f64; 2]> {
        self.last_push
    }

    /// Runs `physics` from now on; only nominal physics on a model without a floating base
    /// (which [`Env::new`] refuses to randomise).
    fn set_physics(&mut self, physics: EpisodePhysics) -> Result<()> {
        let Some((body, _)) = self.base else {
            if physics != EpisodePhysics::NOMINAL {
                return Err(input_error(format!(
                    "env state has drawn physics (friction ×{}, base mass {:+} kg, motors ×{}), \
                     but the model of task '{}' has no floating base",
                    physics.friction_scale,
                    physics.added_mass,
                    physics.motor_strength,
                    self.spec().name
                )));
            }
            return Ok(());
        };
        self.physics = physics;
        self.sim.set_physics(
            physics.friction_scale,
            (body, physics.added_mass),
            physics.motor_strength,
        );
        Ok(())
    }

    /// The task's static description.
    pub fn spec(&self) -> &TaskSpec {
        self.task.spec()
    }

    /// The underlying simulation, read-only (for logging and inspection).
    pub fn sim(&self) -> &Sim {
        &self.sim
    }

    /// Starts a new episode. `Some(seed)` reseeds the reset noise, as Gymnasium's `reset(seed)`;
    /// `None` continues the current noise stream.
    pub fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        if let Some(s) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(s);
        }
        // Before the task's reset, so that its `forward` sees the episode's masses. Neither
        // call can fail: `Env::new` refuses to randomise a model without a floating base,
        // and nominal physics needs none.
        if self.randomisation.draws_physics() {
            let [f, m] = [
                self.randomisation.friction_scale,
                self.randomisation.added_mass,
            ]
            .map(|[lo, hi]| self.rng.random_range(lo..=hi));
            // Drawn only when asked for, so that runs randomising friction and mass alone
            // keep the noise stream (and the episodes) they had before this key existed.
            let [lo, hi] = self.randomisation.motor_strength;
            let s = if [lo, hi] == Randomisation::NONE.motor_strength {
                1.0
            } else {
                self.rng.random_range(lo..=hi)
            };
            let _ = self.set_physics(EpisodePhysics {
                friction_scale: f,
                added_mass: m,
                motor_strength: s,
            });
        } else if self.physics != EpisodePhysics::NOMINAL {
            // Drawn physics restored from a run that randomised them.
            let _ = self.set_physics(EpisodePhysics::NOMINAL);
        }
        self.task.reset(&mut self.sim, &mut self.rng);
        self.elapsed = 0;
        if self.task.sensor_noise() > 0.0 {
            self.noise_key = self.rng.random();
        }
        if !self.command.is_empty() {
            self.task.draw_command(&mut self.rng, &mut self.command);
        }
        self.observe(obs);
    }

    /// The task's observation, plus sensor noise when the task has any, then the command
    /// (exact: it is given, not sensed).
    fn observe(&self, obs: &mut [f32]) {
        let (sensed, command) = obs.split_at_mut(obs.len() - self.command.len());
        self.task.observe(&self.sim, sensed);
        let sd = self.task.sensor_noise();
        if sd > 0.0 {
            let key = crate::vec_env::derive_seed(self.noise_key, self.elapsed as u64);
            let mut rng = ChaCha8Rng::seed_from_u64(key);
            for x in sensed.iter_mut() {
                let z: f64 = rand_distr::StandardNormal.sample(&mut rng);
                *x += (sd * z) as f32;
            }
        }
        for (o, &c) in command.iter_mut().zip(&self.command) {
            *o = c as f32;
        }
    }

    /// The command the episode follows now (empty for tasks without one).
    pub fn command(&self) -> &[f64] {
        &self.command
    }

    /// The commanded and the actual velocity now, for a task whose command is a velocity.
    pub fn command_velocities(&self) -> Option<CommandVelocities> {
        self.task.command_velocities(&self.sim, &self.command)
    }

    /// [`Env::reset_into`] returning an owned observation.
    pub fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        let mut obs = vec![0.0; self.spec().obs_dim];
        self.reset_into(seed, &mut obs);
        obs
    }

    /// Applies `action` (clipped to each actuator's ctrlrange), advances `frame_skip` physics
    /// steps and writes the new observation. A non-finite action is an error.
    pub fn step_into(&mut self, action: &[f32], obs: &mut [f32]) -> Result<Step> {
        let spec = self.task.spec();
        if action.len() != spec.act_dim {
            anyhow::bail!(
                "action has {} values, task '{}' expects {}",
                action.len(),
                spec.name,
                spec.act_dim
            );
        }
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            anyhow::bail!("action[{i}] is {}; actions must be finite", action[i]);
        }
        let discrete = !spec.discrete_ctrl.is_empty();
        if discrete {
            let n = spec.discrete_ctrl.len();
            let i = action[0];
            if i < 0.0 || i.fract() != 0.0 || i as usize >= n {
                anyhow::bail!("action {i} is not a discrete action index in 0..{n}");
            }
        }
        if !self.task.actuated() {
            self.task.apply_action(&mut self.sim, action);
        } else if !discrete {
            for ((c, &a), r) in self
                .sim
                .ctrl_mut()
                .iter_mut()
                .zip(action)
                .zip(&self.ctrl_range)
            {
                *c = (a as f64).clamp(r[0], r[1]);
            }
        } else {
            self.sim.ctrl_mut()[0] = spec.discrete_ctrl[action[0] as usize];
        }
        // A push starts the step after every `push_every`-th, so that the step records
        // it in the state a restore replays from.
        let every = self.randomisation.push_every;
        self.last_push = None;
        if every > 0 && self.elapsed > 0 && self.elapsed.is_multiple_of(every) {
            let v = self.randomisation.push_velocity;
            if let Some((_, dof)) = self.base {
                let push = [uniform(&mut self.rng, v), uniform(&mut self.rng, v)];
                self.sim.qvel_mut()[dof..dof + 2].copy_from_slice(&push);
                self.last_push = Some(push);
            }
        }
        let before = self.task.pre_step(&self.sim);
        let bad_before = self.sim.bad_state_count();
        self.sim.step_replayable(spec.frame_skip);
        let sim_reset = self.sim.bad_state_count() != bad_before;
        // Gymnasium's MujocoEnv does the same after every step; without it cfrc_ext stays 0.
        self.sim.rne_post_constraint();
        self.task.after_step(&mut self.sim);
        self.elapsed += 1;
        let input = StepInput {
            action,
            command: &self.command,
        };
        let (reward, terminated) = self.task.reward(&self.sim, &before, input, &mut self.terms);
        let truncated = sim_reset || (!terminated && self.elapsed >= spec.max_steps);
        // A new command for the steps ahead, seen in this observation; an episode that ends
        // here draws its next one at the reset instead.
        if !self.command.is_empty()
            && !terminated
            && !truncated
            && self.elapsed.is_multiple_of(self.task.command_every())
        {
            self.task.draw_command(&mut self.rng, &mut self.command);
        }
        self.observe(obs);
        Ok(Step {
            reward,
            terminated: terminated && !sim_reset,
            truncated,
            sim_reset,
        })
    }

    /// Gymnasium's `step(action) -> (obs, reward, terminated, truncated, info)`.
    pub fn step(&mut self, action: &[f32]) -> Result<Transition> {
        let mut obs = vec![0.0; self.spec().obs_dim];
        let s = self.step_into(action, &mut obs)?;
        Ok(Transition {
            obs,
            reward: s.reward,
            terminated: s.terminated,
            truncated: s.truncated,
            info: self.reward_terms(),
        })
    }

    /// The named reward terms of the last step.
    pub fn reward_terms(&self) -> Vec<(&'static str, f64)> {
        self.spec()
            .reward_terms
            .iter()
            .copied()
            .zip(self.terms.iter().copied())
            .collect()
    }

    /// The reward-term values of the last step, in the order of [`TaskSpec::reward_terms`].
    pub fn reward_values(&self) -> &[f64] {
        &self.terms[..self.spec().reward_terms.len()]
    }

    /// The info values of the last step, in the order of [`TaskSpec::info_terms`].
    pub fn info_values(&self) -> &[f64] {
        &self.terms[self.spec().reward_terms.len()..]
    }

    /// The named info values (diagnostics such as `x_velocity`) of the last step.
    pub fn info_terms(&self) -> Vec<(&'static str, f64)> {
        let n = self.spec().reward_terms.len();
        self.spec()
            .info_terms
            .iter()
            .copied()
            .zip(self.terms[n..].iter().copied())
            .collect()
    }

    /// The value of one info term of the last step, if the task has it.
    pub fn info(&self, name: &str) -> Option<f64> {
        let spec = self.spec();
        let i = spec.info_terms.iter().position(|t| *t == name)?;
        Some(self.terms[spec.reward_terms.len() + i])
    }

    /// Steps taken in the current episode.
    pub fn elapsed(&self) -> u32 {
        self.elapsed
    }

    /// Captures the env for an exact resume.
    pub fn snapshot(&self) -> EnvState {
        EnvState {
            sim: self.sim.snapshot(),
            elapsed: self.elapsed,
            rng: self.rng.clone(),
            noise_key: self.noise_key,
            before_last_step: self.sim.before_last_step(),
            command: self.command.clone(),
            physics: (self.physics != EpisodePhysics::NOMINAL).then_some(self.physics),
        }
    }

    /// Restores a snapshot and writes the observation of the restored state.
    pub fn restore(&mut self, state: &EnvState, obs: &mut [f32]) -> Result<()> {
        if state.command.len() != self.command.len() {
            return Err(input_error(format!(
                "env state has a command of {} values; task '{}' follows {}",
                state.command.len(),
                self.spec().name,
                self.command.len()
            )));
        }
        // The episode goes on in the physics it had, whatever this env draws from its next
        // reset on: so a run resumed with other randomisation keys changes at episode ends.
        self.set_physics(state.physics.unwrap_or(EpisodePhysics::NOMINAL))?;
        // The last timestep again, then what `step_into` does after the physics, so that
        // forces, contacts and sensors are as the uninterrupted run left them. If that does
        // not land on the saved state (a snapshot of an older gruppo, or one taken after the
        // state was edited), the saved state is set and its quantities recomputed.
        let replayed = match &state.before_last_step {
            Some(before) => {
                self.sim.replay_last_step(before)?;
                self.sim.rne_post_constraint();
                self.task.after_step(&mut self.sim);
                self.sim.state_equals(&state.sim)
            }
            None => false,
        };
        if !replayed {
            self.sim.restore(&state.sim)?;
        }
        self.command.copy_from_slice(&state.command);
        self.elapsed = state.elapsed;
        self.rng = state.rng.clone();
        self.noise_key = state.noise_key;
        self.observe(obs);
        Ok(())
    }
}

/// The floating base a randomising task pushes and adds mass to, checked against the
/// lightest mass the randomisation can leave it.
fn check_randomised_base(model: &Model, r: &Randomisation) -> Result<()> {
    let (body, _) = model.free_base().ok_or_else(|| {
        input_error(format!(
            "{}: randomised friction, mass or pushes need a floating base (a free joint)",
            model.source
        ))
    })?;
    let mass = model.body_mass()[body];
    if mass + r.added_mass[0] <= 0.0 {
        return Err(input_error(format!(
            "config key 'added_mass' = [{}, {}]: the base body '{}' of {} weighs {mass:.3} kg, \
             so the lower end must be above {:.3}",
            r.added_mass[0],
            r.added_mass[1],
            model.body_name(body),
            model.source,
            -mass
        )));
    }
    if r.motor_strength != Randomisation::NONE.motor_strength {
        if let Some(a) = model.first_unscalable_actuator() {
            return Err(input_error(format!(
                "config key 'motor_strength' = [{}, {}]: actuator '{a}' of {} is a muscle or \
                 has a user-defined gain or bias; motor strength scales affine actuators only \
                 (motors, position and velocity servos)",
                r.motor_strength[0], r.motor_strength[1], model.source
            )));
        }
    }
    Ok(())
}

/// Uniform noise in `[-scale, scale]`.
pub(crate) fn uniform(rng: &mut ChaCha8Rng, scale: f64) -> f64 {
    use rand::Rng;
    rng.random_range(-scale..=scale)
}

/// Resets to `qpos0` plus U(±scale) on every qpos, and U(±scale) velocities (Gymnasium's
/// MuJoCo reset); the caller runs `forward` after any further edits.
pub(crate) fn noisy_reset(sim: &mut Sim, rng: &mut ChaCha8Rng, scale: f64) {
    sim.reset();
    for q in sim.qpos_mut() {
        *q += uniform(rng, scale);
    }
    for v in sim.qvel_mut() {
        *v = uniform(rng, scale);
    }
}

/// True when every value is finite.
pub(crate) fn all_finite(xs: &[f64]) -> bool {
    xs.iter().all(|x| x.is_finite())
}
