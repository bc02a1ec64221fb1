//! `quadruped`: forward-velocity tracking for a legged robot with a free base,
//! `quadruped-pomdp` (IMU orientation and joint angles only), and `quadruped-command`
//! (a velocity and yaw-rate command drawn per episode, as legged_gym trains steerable gaits).
//! Joint order, the base body, the IMU and the nominal height come from the model, so
//! `--model` works on other legged robots.
use std::sync::{Arc, OnceLock};

use anyhow::Result;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{
    all_finite, uniform, CommandVelocities, Randomisation, StepInput, Task, TaskParams, TaskSpec,
};
use crate::error::input_error;
use crate::sim::{JointKind, Model, Sim};
use crate::urdf::{ActuatorKind, UrdfOptions};

const URDF: &str = include_str!("../../models/quadruped/quadruped.urdf");
/// The files the built-in URDF names, compiled in with it so that the binary needs no
/// source tree.
const URDF_FILES: &[(&str, &[u8])] = &[(
    "meshes/head.stl",
    include_bytes!("../../models/quadruped/meshes/head.stl"),
)];
/// Stiffness of the built-in quadruped's position servos.
const BUILTIN_KP: f64 = 40.0;
/// Physics steps per control step (0.002 s × 10 = 50 Hz control).
const FRAME_SKIP: usize = 10;
/// Width σ² of the velocity-tracking kernels exp(−err² / σ²) by default (`tracking_sigma`).
/// legged_gym's narrower 0.25 kept the commanded robot standing for longer, and had twice
/// the yaw-rate error at 5M steps (docs/BENCHMARKS.md).
pub const DEFAULT_TRACKING_SIGMA: f64 = 1.0;
/// Weight of yaw-rate tracking against linear tracking (legged_gym's 0.5 / 1.0).
const YAW_TRACKING_WEIGHT: f64 = 0.5;
const UPRIGHT_WEIGHT: f64 = 0.5;
const TORQUE_WEIGHT: f64 = 2e-5;
const JOINT_ACC_WEIGHT: f64 = 2.5e-7;
/// A fall: base below this fraction of its starting height above the ground, or tilted past
/// 60°.
const FALL_HEIGHT_FRACTION: f64 = 0.5;
const FALL_UP_Z: f64 = 0.5;

/// Where the task finds things in a bound model.
#[derive(Debug, Clone)]
struct Layout {
    spec: TaskSpec,
    /// qpos address of the free joint (x, y, z, qw, qx, qy, qz).
    base_qpos: usize,
    /// qvel address of the free joint (vx, vy, vz in world; wx, wy, wz in the body frame).
    base_qvel: usize,
    /// (qpos, qvel) address of each actuated 1-DoF joint, in model order.
    joints: Vec<(usize, usize)>,
    /// sensordata ranges of the IMU (quat, gyro, accel), if the model has them.
    imu: Option<[(usize, usize); 3]>,
    /// Base height above the ground at the start.
    nominal_height: f64,
    /// The geoms that count as ground ([`Model::ground_geoms`]).
    ground: Vec<usize>,
}

/// The commands a `quadruped-command` episode draws.
#[derive(Debug, Clone, Copy)]
struct Commands {
    /// `[lo, hi]` of forward velocity, lateral velocity (m/s, heading frame) and yaw rate
    /// (rad/s).
    ranges: [[f64; 2]; 3],
    /// Env steps between draws.
    every: u32,
}

struct Quadruped {
    default_spec: TaskSpec,
    positions_only: bool,
    reset_noise: f64,
    target_velocity: f64,
    tracking_sigma: f64,
    sensor_noise: f64,
    commands: Option<Commands>,
    randomisation: Randomisation,
    layout: OnceLock<Layout>,
}

const TERMS: &[&str] = &["tracking", "upright", "torque", "joint_acc"];
const COMMAND_TERMS: &[&str] = &[
    "tracking_lin",
    "tracking_yaw",
    "upright",
    "torque",
    "joint_acc",
];
const COMMAND_INFO: &[&str] = &[
    "forward_velocity",
    "lateral_velocity",
    "yaw_rate",
    "command_forward",
    "command_lateral",
    "command_yaw_rate",
    "lin_vel_error",
    "yaw_rate_error",
];
/// Values of the command: forward velocity, lateral velocity, yaw rate.
const COMMAND_DIM: usize = 3;
/// The built-in command ranges (also `Config`'s defaults).
pub const DEFAULT_COMMAND_RANGES: [[f64; 2]; 3] = [[-0.5, 1.0], [-0.5, 0.5], [-1.0, 1.0]];
/// Env steps between command draws by default: 10 s at the 50 Hz control rate, as in
/// legged_gym.
pub const DEFAULT_COMMAND_EVERY: u32 = 500;

/// The quadruped tasks, in listing order.
pub(super) fn all(params: Option<TaskParams>) -> Vec<Arc<dyn Task>> {
    let commands = Commands {
        ranges: params.map_or(DEFAULT_COMMAND_RANGES, |p| p.command_ranges),
        every: params.map_or(DEFAULT_COMMAND_EVERY, |p| p.command_every),
    };
    let make = |name, description, positions_only, commanded: bool, obs_dim| -> Arc<dyn Task> {
        Arc::new(Quadruped {
            default_spec: TaskSpec {
                name,
                description,
                obs_dim,
                act_dim: 12,
                max_steps: 1000,
                frame_skip: FRAME_SKIP,
                reward_terms: if commanded { COMMAND_TERMS } else { TERMS },
                info_terms: if commanded {
                    COMMAND_INFO
                } else {
                    &["x_velocity"]
                },
                discrete_ctrl: &[],
            },
            positions_only,
            reset_noise: params.map_or(0.01, |p| p.reset_noise_scale),
            target_velocity: params.map_or(1.0, |p| p.target_velocity),
            tracking_sigma: params.map_or(DEFAULT_TRACKING_SIGMA, |p| p.tracking_sigma),
            sensor_noise: params.map_or(0.0, |p| p.sensor_noise),
            commands: commanded.then_some(commands),
            randomisation: params.map_or(Randomisation::NONE, |p| p.randomisation),
            layout: OnceLock::new(),
        })
    };
    vec![
        make(
            "quadruped",
            "legged robot with a free base tracking a forward velocity (URDF quadruped by default)",
            false,
            false,
            10 + 3 * 12,
        ),
        make(
            "quadruped-pomdp",
            "quadruped observing only the IMU orientation and the joint angles",
            true,
            false,
            4 + 12,
        ),
        make(
            "quadruped-command",
            "quadruped tracking a forward, lateral and yaw-rate command drawn per episode",
            false,
            true,
            10 + 3 * 12 + COMMAND_DIM,
        ),
    ]
}

/// The built-in quadruped: `models/quadruped/quadruped.urdf` converted with position servos.
pub(super) fn default_model(task: &str) -> Option<Result<Model>> {
    task.starts_with("quadruped").then(|| {
        let opts = UrdfOptions {
            actuator: ActuatorKind::Position {
                kp: BUILTIN_KP,
                kv: 0.0,
            },
            show_notes: false,
            embedded: URDF_FILES,
            ..Default::default()
        };
        Model::from_urdf_str("models/quadruped/quadruped.urdf", URDF, &opts)
    })
}

impl Quadruped {
    fn layout(&self) -> &Layout {
        self.layout
            .get()
            .expect("Task::bind runs before the task is used (Env::new calls it)")
    }

    fn resolve(&self, model: &Model) -> Result<Layout> {
        let bad = |what: &str| {
            input_error(format!(
                "{}: task '{}' needs {what}",
                model.source, self.default_spec.name
            ))
        };
        let free = (0..model.njnt())
            .find(|&j| model.joint_kind(j) == JointKind::Free)
            .ok_or_else(|| bad("a free-floating base (a free joint)"))?;
        let (base_qpos, base_qvel) = model.joint_addr(free);
        let joints: Vec<(usize, usize)> = (0..model.njnt())
            .filter(|&j| matches!(model.joint_kind(j), JointKind::Hinge | JointKind::Slide))
            .map(|j| model.joint_addr(j))
            .collect();
        if joints.len() != model.nu() {
            return Err(bad(&format!(
                "one actuator per 1-DoF joint (the model has {} such joints and {} actuators)",
                joints.len(),
                model.nu()
            )));
        }
        let imu = match (
            model.sensor("imu_quat"),
            model.sensor("imu_gyro"),
            model.sensor("imu_accel"),
        ) {
            (Some(q), Some(g), Some(a)) if q.1 == 4 && g.1 == 3 && a.1 == 3 => Some([q, g, a]),
            _ => None,
        };
        let ground = model.ground_geoms();
        let start = model.key_qpos(0).unwrap_or(model.qpos0());
        let mut sim = Sim::new(model)?;
        sim.qpos_mut().copy_from_slice(start);
        sim.forward();
        let nominal_height = height_above_ground(&sim, &ground, &start[base_qpos..]);
        if nominal_height <= 0.0 {
            return Err(bad(
                "a base that starts above the ground (or above z = 0 where no ground is under it)",
            ));
        }
        let n = joints.len();
        let mut spec = self.default_spec.clone();
        spec.act_dim = n;
        spec.obs_dim = if self.positions_only {
            4 + n
        } else {
            10 + 3 * n
        } + self.command_dim();
        Ok(Layout {
            spec,
            base_qpos,
            base_qvel,
            joints,
            imu,
            nominal_height,
            ground,
        })
    }

    /// Base orientation, body angular velocity and linear acceleration (zeros without an IMU).
    fn imu(&self, sim: &Sim) -> [f64; 10] {
        let l = self.layout();
        let mut out = [0.0; 10];
        match l.imu {
            Some(ranges) => {
                let d = sim.sensordata();
                let mut k = 0;
                for (adr, dim) in ranges {
                    out[k..k + dim].copy_from_slice(&d[adr..adr + dim]);
                    k += dim;
                }
            }
            None => {
                out[..4].copy_from_slice(&sim.qpos()[l.base_qpos + 3..l.base_qpos + 7]);
                out[4..7].copy_from_slice(&sim.qvel()[l.base_qvel + 3..l.base_qvel + 6]);
            }
        }
        out
    }
}

/// World z of the body's z axis for a unit quaternion (w, x, y, z): 1 upright, 0 on its side.
fn up_z(q: &[f64]) -> f64 {
    1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])
}

/// Heading of a unit quaternion (w, x, y, z): the yaw of its z-y-x Euler angles, in (−π, π].
fn yaw(q: &[f64]) -> f64 {
    (2.0 * (q[0] * q[3] + q[1] * q[2])).atan2(1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3]))
}

/// The base's motion over one step of `dt` seconds: forward and lateral velocity in its
/// heading frame (at the step's middle heading) and yaw rate, from the base's x, y and yaw
/// before and after.
fn heading_motion(before: &[f64; 3], after: [f64; 3], dt: f64) -> [f64; 3] {
    let turn = (after[2] - before[2] + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
        - std::f64::consts::PI;
    let (s, c) = (before[2] + 0.5 * turn).sin_cos();
    let (vx, vy) = ((after[0] - before[0]) / dt, (after[1] - before[1]) / dt);
    [c * vx + s * vy, -s * vx + c * vy, turn / dt]
}

impl Task for Quadruped {
    fn spec(&self) -> &TaskSpec {
        self.layout.get().map_or(&self.default_spec, |l| &l.spec)
    }

    fn bind(&self, model: &Model) -> Result<()> {
        let layout = self.resolve(model)?;
        if let Some(old) = self.layout.get() {
            anyhow::ensure!(
                // The ground too: its geom ids index the model on every step.
                old.joints == layout.joints
                    && old.base_qpos == layout.base_qpos
                    && old.ground == layout.ground
                    && old.nominal_height == layout.nominal_height,
                "task '{}' is already bound to a different model",
                self.default_spec.name
            );
            return Ok(());
        }
        let _ = self.layout.set(layout);
        Ok(())
    }

    fn reset(&self, sim: &mut Sim, rng: &mut ChaCha8Rng) {
        sim.reset();
        let l = self.layout();
        let qpos0 = sim
            .model()
            .key_qpos(0)
            .unwrap_or(sim.model().qpos0())
            .to_vec();
        sim.qpos_mut().copy_from_slice(&qpos0);
        // Noise on the joints only, so the base starts level at its nominal height.
        for &(qa, va) in &l.joints {
            sim.qpos_mut()[qa] += uniform(rng, self.reset_noise);
            sim.qvel_mut()[va] = uniform(rng, self.reset_noise);
        }
        sim.forward();
    }

    fn sensor_noise(&self) -> f64 {
        self.sensor_noise
    }

    fn randomisation(&self) -> Randomisation {
        self.randomisation
    }

    fn command_dim(&self) -> usize {
        if self.commands.is_some() {
            COMMAND_DIM
        } else {
            0
        }
    }

    fn draw_command(&self, rng: &mut ChaCha8Rng, command: &mut [f64]) {
        if let Some(c) = &self.commands {
            for (x, [lo, hi]) in command.iter_mut().zip(c.ranges) {
                *x = lo + (hi - lo) * rng.random::<f64>();
            }
        }
    }

    fn command_every(&self) -> u32 {
        self.commands.map_or(u32::MAX, |c| c.every)
    }

    /// Both in the ground plane: the command's heading-frame velocity turned by the base's
    /// heading, and the base's horizontal velocity; drawn from half the base's nominal height
    /// above it, so that they clear the body.
    fn command_velocities(&self, sim: &Sim, command: &[f64]) -> Option<CommandVelocities> {
        let &[fwd, side, _] = command else {
            return None;
        };
        let l = self.layout();
        let (q, v) = (sim.qpos(), sim.qvel());
        let b = l.base_qpos;
        let (s, c) = yaw(&q[b + 3..b + 7]).sin_cos();
        Some(CommandVelocities {
            origin: [q[b], q[b + 1], q[b + 2] + 0.5 * l.nominal_height],
            commanded: [c * fwd - s * side, s * fwd + c * side, 0.0],
            actual: [v[l.base_qvel], v[l.base_qvel + 1], 0.0],
        })
    }

    fn observe(&self, sim: &Sim, obs: &mut [f32]) {
        let l = self.layout();
        let imu = self.imu(sim);
        let (q, v) = (sim.qpos(), sim.qvel());
        let mut at = 0;
        let mut put = |x: f64| {
            obs[at] = x as f32;
            at += 1;
        };
        if self.positions_only {
            imu[..4].iter().for_each(|&x| put(x));
            l.joints.iter().for_each(|&(qa, _)| put(q[qa]));
            return;
        }
        imu.iter().for_each(|&x| put(x));
        l.joints.iter().for_each(|&(qa, _)| put(q[qa]));
        l.joints.iter().for_each(|&(_, va)| put(v[va]));
        // The previous action is what the actuators hold (ctrl, after clipping).
        sim.ctrl().iter().for_each(|&x| put(x));
    }

    /// The base's x, y and heading.
    fn pre_step(&self, sim: &Sim) -> [f64; 3] {
        let b = self.layout().base_qpos;
        let q = sim.qpos();
        [q[b], q[b + 1], yaw(&q[b + 3..b + 7])]
    }

    fn reward(
        &self,
        sim: &Sim,
        before: &[f64; 3],
        step: StepInput,
        terms: &mut [f64],
    ) -> (f64, bool) {
        let l = self.layout();
        let dt = sim.model().timestep_s() * FRAME_SKIP as f64;
        let (q, v) = (sim.qpos(), sim.qvel());
        let b = l.base_qpos;
        let vx = (q[b] - before[0]) / dt;
        let vy = (q[b + 1] - before[1]) / dt;
        // The forward task's two terms, or the commanded task's linear and yaw tracking
        // (which also report the motion in the heading frame and its errors).
        let (track, info): ([f64; 2], [f64; 8]) = match step.command {
            &[fwd, side, turn] => {
                let m = heading_motion(before, [q[b], q[b + 1], yaw(&q[b + 3..b + 7])], dt);
                let lin_sq = (m[0] - fwd).powi(2) + (m[1] - side).powi(2);
                let yaw_sq = (m[2] - turn).powi(2);
                (
                    [
                        (-lin_sq / self.tracking_sigma).exp(),
                        YAW_TRACKING_WEIGHT * (-yaw_sq / self.tracking_sigma).exp(),
                    ],
                    [
                        m[0],
                        m[1],
                        m[2],
                        fwd,
                        side,
                        turn,
                        lin_sq.sqrt(),
                        yaw_sq.sqrt(),
                    ],
                )
            }
            _ => {
                let err_sq = (vx - self.target_velocity).powi(2) + vy * vy;
                (
                    [(-err_sq / self.tracking_sigma).exp(), 0.0],
                    [vx, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                )
            }
        };
        let up = up_z(&q[b + 3..b + 7]);
        let upright = UPRIGHT_WEIGHT * up.max(0.0);
        let fq = sim.qfrc_actuator();
        let torque = -TORQUE_WEIGHT * l.joints.iter().map(|&(_, va)| fq[va] * fq[va]).sum::<f64>();
        let acc = sim.qacc();
        let joint_acc = -JOINT_ACC_WEIGHT
            * l.joints
                .iter()
                .map(|&(_, va)| acc[va] * acc[va])
                .sum::<f64>();
        let finite = all_finite(q) && all_finite(v);
        let height = height_above_ground(sim, &l.ground, &q[b..]);
        let fallen = !finite || height < FALL_HEIGHT_FRACTION * l.nominal_height || up < FALL_UP_Z;
        let r = track[0] + track[1] + upright + torque + joint_acc;
        if self.commands.is_some() {
            terms[..5].copy_from_slice(&[track[0], track[1], upright, torque, joint_acc]);
            terms[5..].copy_from_slice(&info);
        } else {
            terms.copy_from_slice(&[track[0], upright, torque, joint_acc, info[0]]);
        }
        (if r.is_finite() { r } else { 0.0 }, fallen)
    }
}

/// The height of the point `xyz[..3]` above the ground straight below it; where no ground
/// is below (the robot sank through it or left it), its height above z = 0.
fn height_above_ground(sim: &Sim, ground: &[usize], xyz: &[f64]) -> f64 {
    sim.distance_down(ground, [xyz[0], xyz[1], xyz[2]])
        .unwrap_or(xyz[2])
}

#[cfg(test)]
mod tests {
    use super::{heading_motion, yaw};
    use std::f64::consts::{FRAC_PI_2, PI};

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9)
    }

    #[test]
    fn motion_is_measured_in_the_heading_frame_across_the_yaw_wrap() {
        // Facing +y, moving +y is forward; moving −x is to the left.
        let m = heading_motion(&[0.0, 0.0, FRAC_PI_2], [0.0, 0.1, FRAC_PI_2], 0.1);
        assert!(close(m, [1.0, 0.0, 0.0]), "{m:?}");
        let m = heading_motion(&[1.0, 2.0, FRAC_PI_2], [0.95, 2.0, FRAC_PI_2], 0.1);
        assert!(close(m, [0.0, 0.5, 0.0]), "{m:?}");
        // Turning left through ±π is a small positive yaw rate, not a full turn back.
        let m = heading_motion(&[0.0, 0.0, PI - 0.01], [0.0, 0.0, -PI + 0.01], 0.1);
        assert!(close(m, [0.0, 0.0, 0.2]), "{m:?}");
        // A quaternion turned 90° about z has that heading.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((yaw(&[h, 0.0, 0.0, h]) - FRAC_PI_2).abs() < 1e-12);
        assert!(yaw(&[1.0, 0.0, 0.0, 0.0]).abs() < 1e-12);
    }
}
