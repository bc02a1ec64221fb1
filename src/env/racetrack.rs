//! `racetrack` and `racetrack-continuous`: the seed report's car on a 2-unit-wide track whose
//! centre line is y = f(x). The car is a point with a speed and a heading (the report's state);
//! MuJoCo integrates its motion and its rangefinders measure the distances to the track's
//! edge walls, which with the speed and the steering angle are the whole observation.
use std::f64::consts::PI;
use std::fmt::Write as _;
use std::sync::Arc;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{uniform, StepInput, Task, TaskParams, TaskSpec};
use crate::error::input_error;
use crate::sim::{Model, Sim};

/// Centre line of a track.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Track {
    /// y = 0, from x = 0 to 12.
    Straight,
    /// y = x, from x = 0 to 8.5 (12 units along the line).
    Diagonal,
    /// y = sin x, from x = 0 to 4π.
    #[default]
    Sine,
    /// A generated family: a sum of three sines drawn from `track_seed`, from x = 0 to 12.
    Wavy,
}

/// Half-width of the track.
const HALF_WIDTH: f64 = 1.0;
/// Speed change per discrete action step and speed limit.
const DV: f64 = 0.25;
const V_MAX: f64 = 1.0;
/// Heading change per discrete action step and the largest angle to the track direction.
const DTHETA: f64 = 15.0 * PI / 180.0;
const THETA_MAX: f64 = 45.0 * PI / 180.0;
/// Rangefinder fan: rays from −90° to +90° around the heading, and their range.
const RAYS: usize = 7;
const RAY_CUTOFF: f64 = 4.0;
/// Physics: 0.05 s timestep, 5 per env step.
const TIMESTEP: f64 = 0.05;
const FRAME_SKIP: usize = 5;
const MAX_STEPS: u32 = 200;
const FINISH_REWARD: f64 = 100.0;
const OFF_TRACK_REWARD: f64 = -100.0;
const STEP_REWARD: f64 = -1.0;
/// Wall segments are laid every this many units of x; the start wall is this far behind x = 0.
const WALL_DX: f64 = 0.25;
const BACK: f64 = 0.5;
/// Qpos/qvel addresses of the car's planar joints (x, y, yaw) in the generated model.
const X: usize = 0;
const Y: usize = 1;
const YAW: usize = 2;

/// A centre line y = f(x) on [0, x_end].
#[derive(Debug, Clone)]
struct Line {
    track: Track,
    /// Wavy: (amplitude, frequency, phase) of each sine.
    waves: Vec<(f64, f64, f64)>,
}

impl Line {
    fn new(track: Track, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let waves = (1..=3)
            .map(|k| {
                let k = k as f64;
                (
                    rng.random_range(0.3..0.8) / k,
                    rng.random_range(0.3..1.0),
                    rng.random_range(0.0..2.0 * PI),
                )
            })
            .collect();
        Self { track, waves }
    }

    fn x_end(&self) -> f64 {
        match self.track {
            Track::Straight | Track::Wavy => 12.0,
            Track::Diagonal => 8.5,
            Track::Sine => 4.0 * PI,
        }
    }

    /// f(x) and f'(x); the wavy line is shifted so that it starts at y = 0.
    fn eval(&self, x: f64) -> (f64, f64) {
        match self.track {
            Track::Straight => (0.0, 0.0),
            Track::Diagonal => (x, 1.0),
            Track::Sine => (x.sin(), x.cos()),
            Track::Wavy => self.waves.iter().fold((0.0, 0.0), |(f, d), &(a, w, p)| {
                (
                    f + a * ((w * x + p).sin() - p.sin()),
                    d + a * w * (w * x + p).cos(),
                )
            }),
        }
    }

    /// Direction of the centre line at x.
    fn heading(&self, x: f64) -> f64 {
        self.eval(x).1.atan()
    }

    /// Signed distance of (x, y) from the centre line, measured along the local normal.
    fn offset(&self, x: f64, y: f64) -> f64 {
        let (f, d) = self.eval(x);
        (y - f) / (1.0 + d * d).sqrt()
    }

    /// A point of the edge at signed offset `side` from the centre line at x.
    fn edge(&self, x: f64, side: f64) -> (f64, f64) {
        let (f, d) = self.eval(x);
        let n = (1.0 + d * d).sqrt();
        (x - side * d / n, f + side / n)
    }
}

/// The MJCF text of a track: a floor, edge walls (boxes the rangefinders hit), a finish line
/// drawn under the floor's surface, and the car with its fan of rangefinders.
fn track_xml(line: &Line, name: &str) -> String {
    let mut walls = String::new();
    let x_end = line.x_end();
    let mut segment = |a: (f64, f64), b: (f64, f64), name: &str| {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let half = (dx * dx + dy * dy).sqrt() / 2.0 + 0.02;
        let yaw = dy.atan2(dx);
        let _ = writeln!(
            walls,
            r#"    <geom name="{name}" type="box" size="{half:.4} 0.03 0.2" pos="{:.4} {:.4} 0.2" quat="{:.6} 0 0 {:.6}" rgba="0.85 0.85 0.85 1"/>"#,
            (a.0 + b.0) / 2.0,
            (a.1 + b.1) / 2.0,
            (yaw / 2.0).cos(),
            (yaw / 2.0).sin()
        );
    };
    let n = ((x_end + 2.0 * BACK) / WALL_DX).ceil() as usize;
    for (side, label) in [(HALF_WIDTH, "left"), (-HALF_WIDTH, "right")] {
        for i in 0..n {
            let x0 = -BACK + i as f64 * WALL_DX;
            let x1 = (x0 + WALL_DX).min(x_end + BACK);
            segment(
                line.edge(x0, side),
                line.edge(x1, side),
                &format!("{label}_{i}"),
            );
        }
    }
    segment(
        line.edge(-BACK, HALF_WIDTH),
        line.edge(-BACK, -HALF_WIDTH),
        "start_wall",
    );
    let (fx, fy) = (x_end, line.eval(x_end).0);
    let finish_yaw = line.heading(x_end) + PI / 2.0;
    let mut sites = String::new();
    let mut sensors = String::new();
    for k in 0..RAYS {
        let a = -PI / 2.0 + PI * k as f64 / (RAYS - 1) as f64;
        let _ = writeln!(
            sites,
            r#"      <site name="ray_{k}" zaxis="{:.6} {:.6} 0" size="0.02"/>"#,
            a.cos(),
            a.sin()
        );
        let _ = writeln!(
            sensors,
            r#"    <rangefinder name="ray_{k}" site="ray_{k}" cutoff="{RAY_CUTOFF}"/>"#
        );
    }
    format!(
        r#"<mujoco model="{name}">
  <option timestep="{TIMESTEP}" gravity="0 0 0" integrator="Euler"/>
  <default><geom contype="0" conaffinity="0"/><joint damping="0" armature="0"/></default>
  <worldbody>
    <light pos="0 0 10" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="{:.1} {:.1} 0.1" pos="{:.2} {:.2} 0" rgba="0.3 0.4 0.3 1"/>
    <geom name="finish" type="box" size="0.05 {HALF_WIDTH} 0.001" pos="{fx:.4} {fy:.4} -0.002" quat="{:.6} 0 0 {:.6}" rgba="0.9 0.1 0.1 1"/>
{walls}    <body name="car" pos="0 0 0.1">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <geom name="chassis" type="box" size="0.2 0.1 0.05" mass="1" rgba="0.1 0.3 0.9 1"/>
{sites}    </body>
  </worldbody>
  <sensor>
{sensors}  </sensor>
</mujoco>
"#,
        x_end / 2.0 + 2.0,
        x_end / 2.0 + 2.0,
        x_end / 2.0,
        line.eval(x_end).0 / 2.0,
        ((finish_yaw - PI / 2.0) / 2.0).cos(),
        ((finish_yaw - PI / 2.0) / 2.0).sin(),
    )
}

struct RaceTrack {
    spec: TaskSpec,
    line: Line,
    track_seed: u64,
    reset_noise: f64,
}

/// The reward terms (each step, exactly one is non-zero) and the success flag.
const TERMS: &[&str] = &["step", "finish", "off_track"];
const INFO: &[&str] = &["finished"];
/// The nine discrete actions: index 3·i + j is Δv = (i − 1)·0.25 and Δθ = (j − 1)·15°. The
/// table's values are only used to pick the "zero" baseline (index 4: no change).
const ACTION_TABLE: &[f64] = &[-4.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0, 4.0];

/// The race-track tasks, in listing order.
pub(super) fn all(params: Option<TaskParams>) -> Vec<Arc<dyn Task>> {
    let (track, seed, noise) = params.map_or((Track::Sine, 0, 0.3), |p| {
        (p.track, p.track_seed, p.reset_noise_scale)
    });
    let make = |name, description, act_dim, discrete_ctrl| -> Arc<dyn Task> {
        Arc::new(RaceTrack {
            spec: TaskSpec {
                name,
                description,
                obs_dim: RAYS + 2,
                act_dim,
                max_steps: MAX_STEPS,
                frame_skip: FRAME_SKIP,
                reward_terms: TERMS,
                info_terms: INFO,
                discrete_ctrl,
            },
            line: Line::new(track, seed),
            track_seed: seed,
            reset_noise: noise,
        })
    };
    vec![
        make(
            "racetrack",
            "drive a car along a 2-unit track (config `track`) to the finish: 9 discrete speed/steer actions, rangefinder observations",
            1,
            ACTION_TABLE,
        ),
        make(
            "racetrack-continuous",
            "racetrack with continuous throttle and steering in [-1, 1]",
            2,
            &[],
        ),
    ]
}

impl RaceTrack {
    /// Speed along the heading and heading of the car.
    fn car(sim: &Sim) -> (f64, f64) {
        let (q, v) = (sim.qpos(), sim.qvel());
        let th = q[YAW];
        (v[X] * th.cos() + v[Y] * th.sin(), th)
    }
}

impl Task for RaceTrack {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn own_model(&self) -> Option<Result<Model>> {
        let name = match self.line.track {
            Track::Wavy => format!("racetrack-wavy-{}", self.track_seed),
            t => format!("racetrack-{}", serde_json::to_value(t).ok()?.as_str()?),
        };
        Some(Model::from_xml_str(&name, &track_xml(&self.line, &name)))
    }

    fn actuated(&self) -> bool {
        false
    }

    fn bind(&self, model: &Model) -> Result<()> {
        let ok = model.nq() == 3
            && model.nv() == 3
            && (0..RAYS).all(|k| model.sensor(&format!("ray_{k}")).is_some());
        if ok {
            Ok(())
        } else {
            Err(input_error(format!(
                "{}: task '{}' needs its own generated track model (x, y, yaw joints and \
                 rangefinders ray_0..ray_{}); choose the track with --set track=...",
                model.source,
                self.spec.name,
                RAYS - 1
            )))
        }
    }

    fn reset(&self, sim: &mut Sim, rng: &mut ChaCha8Rng) {
        sim.reset();
        let y = uniform(rng, self.reset_noise);
        let th = self.line.heading(0.0) + uniform(rng, self.reset_noise);
        let q = sim.qpos_mut();
        q[X] = 0.0;
        q[Y] = self.line.eval(0.0).0 + y;
        q[YAW] = th;
        sim.forward();
    }

    fn apply_action(&self, sim: &mut Sim, action: &[f32]) {
        let (dv, dth) = if self.spec.discrete_ctrl.is_empty() {
            let a = |i: usize| (action[i] as f64).clamp(-1.0, 1.0);
            (DV * a(0), DTHETA * a(1))
        } else {
            let i = action[0] as usize;
            (DV * ((i / 3) as f64 - 1.0), DTHETA * ((i % 3) as f64 - 1.0))
        };
        let (v, th) = Self::car(sim);
        let v = (v + dv).clamp(-V_MAX, V_MAX);
        let track_dir = self.line.heading(sim.qpos()[X]);
        let rel = (th - track_dir + dth).clamp(-THETA_MAX, THETA_MAX);
        let th = track_dir + rel;
        sim.qpos_mut()[YAW] = th;
        let qv = sim.qvel_mut();
        qv[X] = v * th.cos();
        qv[Y] = v * th.sin();
        qv[YAW] = 0.0;
    }

    fn after_step(&self, sim: &mut Sim) {
        // mj_step computes sensors before integrating; read the rays at the new position.
        sim.forward();
    }

    fn observe(&self, sim: &Sim, obs: &mut [f32]) {
        let data = sim.sensordata();
        for (o, &d) in obs.iter_mut().zip(&data[..RAYS]) {
            // A ray that hits nothing within the cutoff reads −1.
            let d = if d < 0.0 {
                RAY_CUTOFF
            } else {
                d.min(RAY_CUTOFF)
            };
            *o = (d / RAY_CUTOFF) as f32;
        }
        let (v, th) = Self::car(sim);
        obs[RAYS] = (v / V_MAX) as f32;
        obs[RAYS + 1] = ((th - self.line.heading(sim.qpos()[X])) / THETA_MAX) as f32;
    }

    fn reward(&self, sim: &Sim, _: &[f64; 3], _: StepInput, terms: &mut [f64]) -> (f64, bool) {
        let q = sim.qpos();
        let finished = q[X] >= self.line.x_end()
            && self.line.offset(self.line.x_end(), q[Y]).abs() <= HALF_WIDTH;
        let off = !finished
            && (q[X] < -BACK
                || !q[X].is_finite()
                || self.line.offset(q[X], q[Y]).abs() > HALF_WIDTH);
        terms.iter_mut().for_each(|t| *t = 0.0);
        let (r, term) = if finished {
            terms[1] = FINISH_REWARD;
            terms[3] = 1.0;
            (FINISH_REWARD, true)
        } else if off {
            terms[2] = OFF_TRACK_REWARD;
            (OFF_TRACK_REWARD, true)
        } else {
            terms[0] = STEP_REWARD;
            (STEP_REWARD, false)
        };
        (r, term)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edges_are_one_unit_from_the_centre_line() {
        for track in [Track::Straight, Track::Diagonal, Track::Sine, Track::Wavy] {
            let line = Line::new(track, 3);
            for i in 0..50 {
                let x = i as f64 * 0.2;
                let (ex, ey) = line.edge(x, HALF_WIDTH);
                let (f, d) = line.eval(x);
                let along = ((ex - x) + (ey - f) * d).abs();
                let dist = ((ex - x).powi(2) + (ey - f).powi(2)).sqrt();
                assert!(
                    (dist - 1.0).abs() < 1e-12 && along < 1e-12,
                    "{track:?} at {x}"
                );
            }
        }
    }
}
