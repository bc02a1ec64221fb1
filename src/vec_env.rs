//! N environments stepped together, optionally on a persistent `Crew` of threads. Observations are
//! written straight into one contiguous `[N, obs_dim]` buffer. Finished episodes auto-reset; the
//! true final observation is kept so that a truncated episode can be bootstrapped.
use std::sync::{Arc, Mutex};

use anyhow::Result;
use serde::{Deserialize, Serialize};

use crate::crew::{Crew, HelperPanicked};
use crate::env::{self, Env, EnvState, Step, Task};
use crate::sim::Model;

/// Return and length of one finished episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// Undiscounted sum of rewards.
    pub ret: f64,
    /// Number of env steps.
    pub length: u32,
    /// Ended in a terminal state (rather than a time limit).
    pub terminated: bool,
}

struct Slot {
    env: Env,
    ep_return: f64,
    ep_len: u32,
    last: Step,
    finished: Option<Episode>,
    /// Without auto-reset: the episode ended and the env is held at its final state.
    held: bool,
    /// How long its last step took, for the order of the next one.
    last_ns: u64,
}

/// Snapshot of one env slot, including the running episode statistics.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SlotState {
    /// The env itself.
    pub env: EnvState,
    /// Return accumulated so far in the current episode.
    pub ep_return: f64,
    /// Steps so far in the current episode.
    pub ep_len: u32,
}

/// A set of environments stepped in lockstep.
pub struct VecEnv {
    slots: Vec<Slot>,
    /// Helper threads when stepping on more than one: each starts every step on its own
    /// share of the envs and then takes what the others have left.
    crew: Option<Crew>,
    /// The order in which the crew takes the envs: each thread's share, dearest last step
    /// first, so that what is left to share out at the end of a step is the cheap envs.
    order: Vec<usize>,
    obs_dim: usize,
    act_dim: usize,
    /// Current observations, `[N, obs_dim]`.
    pub obs: Vec<f32>,
    /// Final observation of each episode that ended on the last step, `[N, obs_dim]`; only
    /// rows where that env finished are meaningful.
    pub final_obs: Vec<f32>,
    auto_reset: bool,
    /// Whether [`VecEnv::run_beside`] has run its jobs once (see there).
    beside_warmed: bool,
}

/// Derives a well-mixed 64-bit seed for stream `index` of a run seed (splitmix64).
pub fn derive_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15u64.wrapping_mul(index.wrapping_add(1)));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn step_slot(
    slot: &mut Slot,
    action: &[f32],
    obs: &mut [f32],
    final_obs: &mut [f32],
    auto_reset: bool,
) -> Result<()> {
    if slot.held {
        slot.finished = None;
        return Ok(());
    }
    let s = slot.env.step_into(action, obs)?;
    slot.ep_return += s.reward;
    slot.ep_len += 1;
    slot.last = s;
    slot.finished = None;
    if s.terminated || s.truncated {
        final_obs.copy_from_slice(obs);
        slot.finished = Some(Episode {
            ret: slot.ep_return,
            length: slot.ep_len,
            terminated: s.terminated,
        });
        slot.ep_return = 0.0;
        slot.ep_len = 0;
        if auto_reset {
            slot.env.reset_into(None, obs);
        } else {
            slot.held = true;
        }
    }
    Ok(())
}

/// Steps a contiguous run of envs; `dims` is (obs_dim, act_dim).
fn step_share(
    slots: &mut [Slot],
    obs: &mut [f32],
    final_obs: &mut [f32],
    actions: &[f32],
    (d, a): (usize, usize),
    auto_reset: bool,
) -> Result<()> {
    slots
        .iter_mut()
        .zip(obs.chunks_mut(d))
        .zip(final_obs.chunks_mut(d))
        .zip(actions.chunks(a))
        .try_for_each(|(((s, o), f), act)| step_slot(s, act, o, f, auto_reset))
}

/// The envs and their observation rows, handed out one env at a time to the crew.
struct Rows {
    slots: *mut Slot,
    obs: *mut f32,
    final_obs: *mut f32,
    dims: (usize, usize),
}

// SAFETY: `Rows` is only used inside `Crew::run`, which hands each env index to exactly one
// thread, so no two threads touch the same slot or row; `Slot` is `Send` (checked below).
unsafe impl Sync for Rows {}

const _: () = {
    const fn assert_send<T: Send>() {}
    assert_send::<Slot>();
};

impl Rows {
    /// Steps env `i` with `actions`' row `i`.
    ///
    /// # Safety
    /// No other reference to env `i` or its rows may be live, and `i` must be in range.
    unsafe fn step(&self, i: usize, actions: &[f32], auto_reset: bool) -> Result<()> {
        let (d, a) = self.dims;
        let (slot, obs, final_obs) = unsafe {
            (
                &mut *self.slots.add(i),
                std::slice::from_raw_parts_mut(self.obs.add(i * d), d),
                std::slice::from_raw_parts_mut(self.final_obs.add(i * d), d),
            )
        };
        let start = std::time::Instant::now();
        let r = step_slot(
            slot,
            &actions[i * a..(i + 1) * a],
            obs,
            final_obs,
            auto_reset,
        );
        slot.last_ns = start.elapsed().as_nanos() as u64;
        r
    }
}

/// Refuses, in one line, `n` envs of `model` whose `MjData` buffers alone need more memory
/// than the machine has left (see [`crate::memory`]).
pub fn ensure_envs_fit(n: usize, model: &Model) -> Result<()> {
    crate::memory::ensure_fits(
        &format!("{n} envs of {}", model.source),
        (n as u64).saturating_mul(model.data_bytes()),
        crate::memory::available_bytes(),
        "lower num_envs, or --episodes for eval and replay (they run every episode at once)",
    )
}

impl VecEnv {
    /// `n` envs of `task` on `model`, stepped on `threads` worker threads (1 = inline).
    pub fn new(task: Arc<dyn Task>, model: &Model, n: usize, threads: usize) -> Result<Self> {
        ensure_envs_fit(n, model)?;
        let slots = (0..n)
            .map(|_| {
                Ok(Slot {
                    env: Env::new(task.clone(), model)?,
                    ep_return: 0.0,
                    ep_len: 0,
                    last: Step {
                        reward: 0.0,
                        terminated: false,
                        truncated: false,
                        sim_reset: false,
                    },
                    finished: None,
                    held: false,
                    last_ns: 0,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        // Read after the envs exist: building one binds the task to the model.
        env::check_model(task.as_ref(), model)?;
        let spec = task.spec().clone();
        let crew = if threads > 1 && n > 1 {
            Some(Crew::new(threads.min(n), "env-worker")?)
        } else {
            None
        };
        Ok(Self {
            order: (0..slots.len()).collect(),
            slots,
            crew,
            beside_warmed: false,
            obs_dim: spec.obs_dim,
            act_dim: spec.act_dim,
            obs: vec![0.0; n * spec.obs_dim],
            final_obs: vec![0.0; n * spec.obs_dim],
            auto_reset: true,
        })
    }

    /// Stops resetting finished envs: each one holds its final state (and observation) and
    /// ignores later actions until the next [`VecEnv::reset_with`]. Evaluation uses this so
    /// that the simulation state at an episode's last step stays readable.
    pub fn hold_finished(&mut self) {
        self.auto_reset = false;
    }

    /// Return and length of the episode running in env `i` so far.
    pub fn running(&self, i: usize) -> (f64, u32) {
        (self.slots[i].ep_return, self.slots[i].ep_len)
    }

    /// Number of envs.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// True when there are no envs.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Resets env `i` with seed `seeds(i)` and clears the episode statistics.
    pub fn reset_with(&mut self, seeds: impl Fn(usize) -> u64) {
        let d = self.obs_dim;
        for (i, (slot, obs)) in self
            .slots
            .iter_mut()
            .zip(self.obs.chunks_mut(d))
            .enumerate()
        {
            slot.env.reset_into(Some(seeds(i)), obs);
            slot.ep_return = 0.0;
            slot.ep_len = 0;
            slot.finished = None;
            slot.held = false;
        }
    }

    /// Runs `a` on this thread and `b` on an env worker if one is free to take it, else here
    /// after `a`; returns when both are done. For work between steps, such as the two
    /// halves of the policy's inference, so that the workers do not sit idle through it.
    ///
    /// The first call runs both here, one after the other. Two threads making their first
    /// libtorch products of one shape at the same moment (the actor's and the critic's halves
    /// have the same shapes) now and then got other floats than one thread does: about 1
    /// training run in 250 came out different, with nothing else changed.
    pub fn run_beside(
        &mut self,
        a: &(dyn Fn() + Sync),
        b: &(dyn Fn() + Sync),
    ) -> Result<(), HelperPanicked> {
        let warmed = std::mem::replace(&mut self.beside_warmed, true);
        match &mut self.crew {
            Some(crew) if warmed => crew.run(2, &|i| if i == 0 { a() } else { b() }),
            _ => {
                a();
                b();
                Ok(())
            }
        }
    }

    /// Steps every env with its row of `actions` (`[N, act_dim]`).
    pub fn step(&mut self, actions: &[f32]) -> Result<()> {
        let (d, a, auto_reset) = (self.obs_dim, self.act_dim, self.auto_reset);
        anyhow::ensure!(
            actions.len() == self.slots.len() * a,
            "expected {} action values, got {}",
            self.slots.len() * a,
            actions.len()
        );
        match &mut self.crew {
            None => step_share(
                &mut self.slots,
                &mut self.obs,
                &mut self.final_obs,
                actions,
                (d, a),
                auto_reset,
            ),
            Some(crew) => {
                let n = self.slots.len();
                for m in 0..crew.members() {
                    let slots = &self.slots;
                    self.order[crew.share(m, n)]
                        .sort_by_key(|&i| std::cmp::Reverse(slots[i].last_ns));
                }
                let rows = Rows {
                    slots: self.slots.as_mut_ptr(),
                    obs: self.obs.as_mut_ptr(),
                    final_obs: self.final_obs.as_mut_ptr(),
                    dims: (d, a),
                };
                let order = &self.order;
                let error = Mutex::new(None);
                crew.run(n, &|k| {
                    // SAFETY: the crew calls each index below `slots.len()` once, `order` is a
                    // permutation of them, and `self` stays mutably borrowed for the whole run.
                    if let Err(e) = unsafe { rows.step(order[k], actions, auto_reset) } {
                        error
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .get_or_insert(e);
                    }
                })?;
                error
                    .into_inner()
                    .unwrap_or_else(|p| p.into_inner())
                    .map_or(Ok(()), Err)
            }
        }
    }

    /// Outcome of the last step of env `i`.
    pub fn last_step(&self, i: usize) -> Step {
        self.slots[i].last
    }

    /// The episode env `i` finished on the last step, if any.
    pub fn finished(&self, i: usize) -> Option<Episode> {
        self.slots[i].finished
    }

    /// Env `i`, read-only.
    pub fn env(&self, i: usize) -> &Env {
        &self.slots[i].env
    }

    /// Snapshots every env for an exact resume.
    pub fn snapshot(&self) -> Vec<SlotState> {
        self.slots
            .iter()
            .map(|s| SlotState {
                env: s.env.snapshot(),
                ep_return: s.ep_return,
                ep_len: s.ep_len,
            })
            .collect()
    }

    /// Restores a snapshot taken by [`VecEnv::snapshot`] with the same number of envs.
    pub fn restore(&mut self, states: &[SlotState]) -> Result<()> {
        anyhow::ensure!(
            states.len() == self.slots.len(),
            "checkpoint holds {} envs, this run has {}",
            states.len(),
            self.slots.len()
        );
        let d = self.obs_dim;
        for ((slot, st), obs) in self
            .slots
            .iter_mut()
            .zip(states)
            .zip(self.obs.chunks_mut(d))
        {
            slot.env.restore(&st.env, obs)?;
            slot.ep_return = st.ep_return;
            slot.ep_len = st.ep_len;
            slot.finished = None;
            slot.held = false;
        }
        Ok(())
    }
}
