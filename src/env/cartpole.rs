//! Cart-pole tasks: balance (InvertedPendulum-v5 semantics), balance from positions only
//! (a POMDP), and swing-up.
use std::sync::Arc;

use anyhow::Result;
use rand_chacha::ChaCha8Rng;

use super::{all_finite, expect_sizes, noisy_reset, StepInput, Task, TaskSpec};
use crate::sim::{Model, Sim};

const CARTPOLE_XML: &str = include_str!("../../models/cartpole.xml");
const SWINGUP_XML: &str = include_str!("../../models/cartpole_swingup.xml");
const CARTPOLE_V1_XML: &str = include_str!("../../models/cartpole_v1.xml");
const CARTPOLE_POMDP_XML: &str = include_str!("../../models/cartpole_pomdp.xml");

/// CartPole-v1 limits: |x| ≤ 2.4 m and |θ| ≤ 12°.
const V1_MAX_X: f64 = 2.4;
const V1_MAX_ANGLE_RAD: f64 = 12.0 * std::f64::consts::PI / 180.0;

/// Pole angle beyond which the balance tasks terminate, in radians.
const MAX_POLE_ANGLE_RAD: f64 = 0.2;
/// Reset noise on qpos and qvel, as Gymnasium's InvertedPendulum-v5.
const RESET_NOISE: f64 = 0.01;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Variant {
    Balance,
    BalancePositionsOnly,
    Swingup,
    /// CartPole-v1: two actions (±10 N), +1 every step, obs `[x, ẋ, θ, θ̇]`.
    Classic,
}

struct CartPole {
    spec: TaskSpec,
    variant: Variant,
    reset_noise: f64,
}

/// Every cart-pole task, in listing order.
pub(super) fn all(params: Option<super::TaskParams>) -> Vec<Arc<dyn Task>> {
    let reset_noise = params.map_or(RESET_NOISE, |p| p.reset_noise_scale);
    let balance = |name, description, obs_dim, variant| -> Arc<dyn Task> {
        Arc::new(CartPole {
            spec: TaskSpec {
                name,
                description,
                obs_dim,
                act_dim: 1,
                max_steps: 1000,
                frame_skip: 2,
                reward_terms: &["alive"],
                info_terms: &[],
                discrete_ctrl: &[],
            },
            variant,
            reset_noise,
        })
    };
    vec![
        balance(
            "cartpole",
            "balance a pole on a cart (InvertedPendulum-v5 semantics); max return 1000",
            4,
            Variant::Balance,
        ),
        balance(
            "cartpole-pomdp",
            "cartpole without velocities or joint damping: positions only; needs memory",
            2,
            Variant::BalancePositionsOnly,
        ),
        Arc::new(CartPole {
            spec: TaskSpec {
                name: "cartpole-swingup",
                description:
                    "swing a hanging pole up and balance it; smooth reward in [0, 1] per step",
                obs_dim: 5,
                act_dim: 1,
                max_steps: 1000,
                frame_skip: 1,
                reward_terms: &["upright", "centered", "small_control", "small_velocity"],
                info_terms: &[],
                discrete_ctrl: &[],
            },
            variant: Variant::Swingup,
            reset_noise,
        }),
        Arc::new(CartPole {
            spec: TaskSpec {
                name: "cartpole-discrete",
                description: "CartPole-v1 semantics: push left or right (10 N), +1 per step, 500 steps; solved at 475",
                obs_dim: 4,
                act_dim: 1,
                max_steps: 500,
                frame_skip: 2,
                reward_terms: &["alive"],
                info_terms: &[],
                discrete_ctrl: &[-10.0, 10.0],
            },
            variant: Variant::Classic,
            reset_noise: params.map_or(0.05, |p| p.reset_noise_scale),
        }),
    ]
}

/// The built-in model of a cart-pole task (`None` for other tasks).
pub(super) fn default_model(task: &str) -> Option<Result<Model>> {
    match task {
        "cartpole-swingup" => Some(Model::from_xml_str(
            "models/cartpole_swingup.xml",
            SWINGUP_XML,
        )),
        "cartpole" => Some(Model::from_xml_str("models/cartpole.xml", CARTPOLE_XML)),
        "cartpole-pomdp" => Some(Model::from_xml_str(
            "models/cartpole_pomdp.xml",
            CARTPOLE_POMDP_XML,
        )),
        "cartpole-discrete" => Some(Model::from_xml_str(
            "models/cartpole_v1.xml",
            CARTPOLE_V1_XML,
        )),
        _ => None,
    }
}

impl Task for CartPole {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn bind(&self, model: &Model) -> Result<()> {
        expect_sizes(
            model,
            self.spec.name,
            (2, 2, None),
            "a slide joint for the cart, then a hinge for the pole",
        )
    }

    fn reset(&self, sim: &mut Sim, rng: &mut ChaCha8Rng) {
        noisy_reset(sim, rng, self.reset_noise);
        if self.variant == Variant::Swingup {
            sim.qpos_mut()[1] += std::f64::consts::PI;
        }
        sim.forward();
    }

    fn observe(&self, sim: &Sim, obs: &mut [f32]) {
        let (q, v) = (sim.qpos(), sim.qvel());
        match self.variant {
            Variant::Balance => {
                obs[0] = q[0] as f32;
                obs[1] = q[1] as f32;
                obs[2] = v[0] as f32;
                obs[3] = v[1] as f32;
            }
            Variant::BalancePositionsOnly => {
                obs[0] = q[0] as f32;
                obs[1] = q[1] as f32;
            }
            Variant::Classic => {
                obs[0] = q[0] as f32;
                obs[1] = v[0] as f32;
                obs[2] = q[1] as f32;
                obs[3] = v[1] as f32;
            }
            Variant::Swingup => {
                obs[0] = q[0] as f32;
                obs[1] = q[1].cos() as f32;
                obs[2] = q[1].sin() as f32;
                obs[3] = v[0] as f32;
                obs[4] = v[1] as f32;
            }
        }
    }

    fn reward(
        &self,
        sim: &Sim,
        _before: &[f64; 3],
        _step: StepInput,
        terms: &mut [f64],
    ) -> (f64, bool) {
        let (q, v) = (sim.qpos(), sim.qvel());
        let finite = all_finite(q) && all_finite(v);
        match self.variant {
            Variant::Balance | Variant::BalancePositionsOnly => {
                // v5 semantics: the step that ends the episode earns nothing.
                let terminated = !finite || q[1].abs() > MAX_POLE_ANGLE_RAD;
                let alive = if terminated { 0.0 } else { 1.0 };
                terms[0] = alive;
                (alive, terminated)
            }
            Variant::Classic => {
                // v1 semantics: the terminating step still earns +1.
                let terminated = !finite || q[0].abs() > V1_MAX_X || q[1].abs() > V1_MAX_ANGLE_RAD;
                terms[0] = 1.0;
                (1.0, terminated)
            }
            Variant::Swingup => {
                if !finite {
                    terms.iter_mut().for_each(|t| *t = 0.0);
                    return (0.0, true);
                }
                // Each factor is in [0, 1] (the last three in [0.5, 1] or [0.8, 1]), so their
                // product is a smooth reward in [0, 1] that is 1 only upright, centred and still.
                let u = sim.ctrl()[0];
                let upright = (q[1].cos() + 1.0) / 2.0;
                let centered = (1.0 + (-q[0] * q[0]).exp()) / 2.0;
                let small_control = (4.0 + (1.0 - u * u).max(0.0)) / 5.0;
                let small_velocity = (1.0 + (-0.5 * (0.43 * v[1]).powi(2)).exp()) / 2.0;
                terms.copy_from_slice(&[upright, centered, small_control, small_velocity]);
                (upright * centered * small_control * small_velocity, false)
            }
        }
    }
}
