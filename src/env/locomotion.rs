//! Legged locomotion tasks with Gymnasium v5 semantics: `humanoid` (Humanoid-v5), `walker`
//! (Walker2d-v5) and their velocity-free `-pomdp` variants.
use std::sync::Arc;

use anyhow::Result;
use rand_chacha::ChaCha8Rng;

use super::{all_finite, expect_sizes, noisy_reset, StepInput, Task, TaskParams, TaskSpec};
use crate::sim::{Model, Sim};

const HUMANOID_XML: &str = include_str!("../../models/humanoid.xml");
const WALKER_XML: &str = include_str!("../../models/walker.xml");

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Robot {
    Humanoid,
    Walker,
}

struct Locomotion {
    spec: TaskSpec,
    robot: Robot,
    /// Drop velocities (and velocity-derived quantities) from the observation.
    positions_only: bool,
    reset_noise: f64,
}

/// Humanoid-v5 constants.
mod humanoid {
    pub const FORWARD_WEIGHT: f64 = 1.25;
    pub const HEALTHY_REWARD: f64 = 5.0;
    pub const CTRL_COST: f64 = 0.1;
    pub const CONTACT_COST: f64 = 5e-7;
    pub const CONTACT_COST_MAX: f64 = 10.0;
    pub const HEALTHY_Z: (f64, f64) = (1.0, 2.0);
    pub const RESET_NOISE: f64 = 1e-2;
}

/// Walker2d-v5 constants.
mod walker {
    pub const FORWARD_WEIGHT: f64 = 1.0;
    pub const HEALTHY_REWARD: f64 = 1.0;
    pub const CTRL_COST: f64 = 1e-3;
    pub const HEALTHY_Z: (f64, f64) = (0.8, 2.0);
    pub const HEALTHY_ANGLE: (f64, f64) = (-1.0, 1.0);
    pub const RESET_NOISE: f64 = 5e-3;
    pub const VEL_CLIP: f64 = 10.0;
}

/// Humanoid sizes: nq 24, nv 23, 14 bodies, 17 actuators.
const HUMANOID_OBS: usize = 22 + 23 + 13 * 10 + 13 * 6 + 17 + 13 * 6;
const HUMANOID_POMDP_OBS: usize = 22 + 13 * 10;

/// Every locomotion task, in listing order.
pub(super) fn all(params: Option<TaskParams>) -> Vec<Arc<dyn Task>> {
    let make = |name,
                description,
                robot,
                positions_only,
                obs_dim,
                act_dim,
                frame_skip,
                noise,
                terms|
     -> Arc<dyn Task> {
        Arc::new(Locomotion {
            spec: TaskSpec {
                name,
                description,
                obs_dim,
                act_dim,
                max_steps: 1000,
                frame_skip,
                reward_terms: terms,
                info_terms: &["x_velocity"],
                discrete_ctrl: &[],
            },
            robot,
            positions_only,
            reset_noise: params.map_or(noise, |p| p.reset_noise_scale),
        })
    };
    const H_TERMS: &[&str] = &["forward", "healthy", "ctrl_cost", "contact_cost"];
    const W_TERMS: &[&str] = &["forward", "healthy", "ctrl_cost"];
    vec![
        make(
            "humanoid",
            "3D humanoid running forward (Gymnasium Humanoid-v5 semantics)",
            Robot::Humanoid,
            false,
            HUMANOID_OBS,
            17,
            5,
            humanoid::RESET_NOISE,
            H_TERMS,
        ),
        make(
            "humanoid-pomdp",
            "humanoid with only joint positions and inertias observed (no velocities or forces)",
            Robot::Humanoid,
            true,
            HUMANOID_POMDP_OBS,
            17,
            5,
            humanoid::RESET_NOISE,
            H_TERMS,
        ),
        make(
            "walker",
            "planar biped walking forward (Gymnasium Walker2d-v5 semantics)",
            Robot::Walker,
            false,
            17,
            6,
            4,
            walker::RESET_NOISE,
            W_TERMS,
        ),
    ]
}

/// The built-in model of a locomotion task.
pub(super) fn default_model(task: &str) -> Result<Model> {
    if task.starts_with("walker") {
        Model::from_xml_str("models/walker.xml", WALKER_XML)
    } else {
        Model::from_xml_str("models/humanoid.xml", HUMANOID_XML)
    }
}

/// Mass-weighted mean of the body centres of mass.
fn mass_center(sim: &Sim) -> [f64; 3] {
    let mass = sim.model().body_mass();
    let xipos = sim.xipos();
    let total: f64 = mass.iter().sum();
    let mut c = [0.0; 3];
    for (m, p) in mass.iter().zip(xipos.chunks(3)) {
        for k in 0..3 {
            c[k] += m * p[k];
        }
    }
    c.map(|x| x / total)
}

fn push(obs: &mut [f32], at: &mut usize, xs: &[f64]) {
    for (o, &x) in obs[*at..*at + xs.len()].iter_mut().zip(xs) {
        *o = x as f32;
    }
    *at += xs.len();
}

impl Task for Locomotion {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn bind(&self, model: &Model) -> Result<()> {
        match self.robot {
            Robot::Humanoid => expect_sizes(
                model,
                self.spec.name,
                (24, 23, Some(14)),
                "Gymnasium's humanoid.xml: a free root and 17 hinges on 13 bodies",
            ),
            Robot::Walker => expect_sizes(
                model,
                self.spec.name,
                (9, 9, None),
                "Gymnasium's walker2d.xml: root x, z and angle, then 6 hinges",
            ),
        }
    }

    fn reset(&self, sim: &mut Sim, rng: &mut ChaCha8Rng) {
        noisy_reset(sim, rng, self.reset_noise);
        sim.forward();
    }

    fn observe(&self, sim: &Sim, obs: &mut [f32]) {
        let mut at = 0;
        match self.robot {
            Robot::Humanoid => {
                // qpos without root x, y; qvel; cinert, cvel, qfrc_actuator (without the root's
                // 6 DoF) and cfrc_ext, all without the world body.
                push(obs, &mut at, &sim.qpos()[2..]);
                if !self.positions_only {
                    push(obs, &mut at, sim.qvel());
                }
                push(obs, &mut at, &sim.cinert()[10..]);
                if !self.positions_only {
                    push(obs, &mut at, &sim.cvel()[6..]);
                    push(obs, &mut at, &sim.qfrc_actuator()[6..]);
                    push(obs, &mut at, &sim.cfrc_ext()[6..]);
                }
            }
            Robot::Walker => {
                push(obs, &mut at, &sim.qpos()[1..]);
                for &v in sim.qvel() {
                    obs[at] = v.clamp(-walker::VEL_CLIP, walker::VEL_CLIP) as f32;
                    at += 1;
                }
            }
        }
        debug_assert_eq!(at, obs.len());
    }

    fn pre_step(&self, sim: &Sim) -> [f64; 3] {
        match self.robot {
            Robot::Humanoid => mass_center(sim),
            Robot::Walker => [sim.qpos()[0], 0.0, 0.0],
        }
    }

    fn reward(
        &self,
        sim: &Sim,
        before: &[f64; 3],
        step: StepInput,
        terms: &mut [f64],
    ) -> (f64, bool) {
        let action = step.action;
        let dt = sim.model().timestep_s() * self.spec.frame_skip as f64;
        let ctrl_sq: f64 = action.iter().map(|&a| (a as f64) * (a as f64)).sum();
        let (q, v) = (sim.qpos(), sim.qvel());
        let finite = all_finite(q) && all_finite(v);
        match self.robot {
            Robot::Humanoid => {
                let x_velocity = (mass_center(sim)[0] - before[0]) / dt;
                let z = q[2];
                let healthy = finite && z > humanoid::HEALTHY_Z.0 && z < humanoid::HEALTHY_Z.1;
                let forward = humanoid::FORWARD_WEIGHT * x_velocity;
                let healthy_r = if healthy {
                    humanoid::HEALTHY_REWARD
                } else {
                    0.0
                };
                let ctrl_cost = humanoid::CTRL_COST * ctrl_sq;
                let contact_sq: f64 = sim.cfrc_ext().iter().map(|f| f * f).sum();
                let contact_cost =
                    (humanoid::CONTACT_COST * contact_sq).min(humanoid::CONTACT_COST_MAX);
                terms.copy_from_slice(&[forward, healthy_r, -ctrl_cost, -contact_cost, x_velocity]);
                let r = forward + healthy_r - ctrl_cost - contact_cost;
                (if r.is_finite() { r } else { 0.0 }, !healthy)
            }
            Robot::Walker => {
                let x_velocity = (q[0] - before[0]) / dt;
                let (z, angle) = (q[1], q[2]);
                let healthy = finite
                    && z > walker::HEALTHY_Z.0
                    && z < walker::HEALTHY_Z.1
                    && angle > walker::HEALTHY_ANGLE.0
                    && angle < walker::HEALTHY_ANGLE.1;
                let forward = walker::FORWARD_WEIGHT * x_velocity;
                let healthy_r = if healthy { walker::HEALTHY_REWARD } else { 0.0 };
                let ctrl_cost = walker::CTRL_COST * ctrl_sq;
                terms.copy_from_slice(&[forward, healthy_r, -ctrl_cost, x_velocity]);
                let r = forward + healthy_r - ctrl_cost;
                (if r.is_finite() { r } else { 0.0 }, !healthy)
            }
        }
    }
}
