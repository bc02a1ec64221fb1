//! Rerun recordings (`.rrd` files): training curves, and 3D replays of episodes. Rerun has no
//! MJCF loader, so the robot is drawn from the compiled model's own geoms and articulated from
//! each step's body poses. Episode data is buffered and sent as columns when the episode ends,
//! which keeps the per-step cost to a few copies.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, Result};
use rerun::{
    AnyValues, AsComponents, Boxes3D, Capsules3D, Color, Cylinders3D, Ellipsoids3D, FillMode,
    Mesh3D, Quaternion, RecordingStream, RecordingStreamBuilder, Scalars, TextLog, TimeColumn,
    Transform3D,
};
use serde::Serialize;

use crate::env::{Env, Step};
use crate::error::input_error;
use crate::eval::{EpisodeEnd, EpisodeObserver};
use crate::sim::{Geom, GeomShape, Model, ObjKind, Sim};

mod layout;
use layout::{send_replay_layout, send_training_layout, Episode0Series};

/// Application id of every recording gruppo writes.
pub const APP_ID: &str = "gruppo";

/// Longest arrow a contact force is drawn with, metres (twice the robot's weight).
const MAX_FORCE_ARROW: f32 = 1.0;

/// Half-extent used to draw an infinite plane, metres.
const INFINITE_PLANE_HALF: f32 = 10.0;

/// What a recording is of, stored as its recording properties.
#[derive(Debug, Clone, Default)]
pub struct Provenance {
    /// Task name.
    pub task: String,
    /// Model file (or built-in model name).
    pub model: String,
    /// Seed (run seed for training logs, episode-0 seed for replays).
    pub seed: u64,
    /// Checkpoint that acted, if any.
    pub checkpoint: Option<String>,
}

/// The git commit gruppo was built from (`unknown` outside a checkout).
pub fn git_commit() -> &'static str {
    option_env!("GRUPPO_GIT_COMMIT").unwrap_or("unknown")
}

/// Prints rerun's own warnings and errors as `warning: rerun: ...` lines on stderr. Its file
/// sink reports a failed write (a full disk during training, say) only as a `tracing`
/// event, so without this the recording would end short with no word until `finish`.
pub fn report_rerun_problems() {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::Layer;
    let rerun_warnings = tracing_subscriber::filter::filter_fn(|m| {
        m.target().starts_with("re_") && *m.level() <= tracing::Level::WARN
    });
    let layer = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .event_format(RerunLine)
        .with_filter(rerun_warnings);
    // Already set (a second call, or an embedding program's own): keep that one.
    let _ = tracing::subscriber::set_global_default(tracing_subscriber::registry().with(layer));
}

/// One `warning: rerun: MESSAGE` line per event.
struct RerunLine;

impl<S, N> tracing_subscriber::fmt::FormatEvent<S, N> for RerunLine
where
    S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
    N: for<'a> tracing_subscriber::fmt::FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &tracing_subscriber::fmt::FmtContext<'_, S, N>,
        mut w: tracing_subscriber::fmt::format::Writer<'_>,
        event: &tracing::Event<'_>,
    ) -> std::fmt::Result {
        write!(w, "warning: rerun: ")?;
        tracing_subscriber::fmt::FormatFields::format_fields(ctx, w.by_ref(), event)?;
        writeln!(w)
    }
}

/// An `.rrd` file being written.
pub struct Recording {
    stream: RecordingStream,
    path: PathBuf,
    /// For a file written whole: the partial file that [`Recording::finish`] renames to
    /// `path`, so that a run that fails midway leaves any file already there untouched.
    /// Declared after `stream`, so that an unfinished one goes after the stream closes it.
    partial: Mutex<Option<crate::output::Partial>>,
}

/// Opens an `.rrd` file for writing and stores `what` as the recording's properties. The
/// file appears at `path` only when [`Recording::finish`] succeeds.
pub fn create(path: &Path, name: &str, what: &Provenance) -> Result<Recording> {
    crate::error::check_output_folder(path)?;
    let partial = crate::output::Partial::new(path);
    let mut rec = create_builder(
        partial.path(),
        RecordingStreamBuilder::new(APP_ID),
        name,
        what,
    )?;
    rec.path = path.to_path_buf();
    rec.partial = Mutex::new(Some(partial));
    Ok(rec)
}

/// [`create`] with a fixed recording id: files with the same id open as one recording.
pub fn create_with_id(path: &Path, name: &str, id: &str, what: &Provenance) -> Result<Recording> {
    let builder = RecordingStreamBuilder::new(APP_ID).recording_id(id);
    create_builder(path, builder, name, what)
}

fn create_builder(
    path: &Path,
    builder: RecordingStreamBuilder,
    name: &str,
    what: &Provenance,
) -> Result<Recording> {
    crate::error::check_output_folder(path)?;
    let rec = builder
        .save(path)
        .map_err(|e| input_error(format!("{}: cannot write a recording: {e}", path.display())))?;
    rec.send_recording_name(name)?;
    let mut props = AnyValues::default()
        .with_component::<rerun::components::Text>("task", [what.task.as_str()])
        .with_component::<rerun::components::Text>("model", [what.model.as_str()])
        .with_component::<rerun::components::Text>("seed", [what.seed.to_string()])
        .with_component::<rerun::components::Text>("gruppo_version", [env!("CARGO_PKG_VERSION")])
        .with_component::<rerun::components::Text>("git_commit", [git_commit()]);
    if let Some(c) = &what.checkpoint {
        props = props.with_component::<rerun::components::Text>("checkpoint", [c.as_str()]);
    }
    rec.send_property("gruppo", &props)?;
    Ok(Recording {
        stream: rec,
        path: path.to_path_buf(),
        partial: Mutex::new(None),
    })
}

impl Recording {
    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Flushes everything to disk; call before the file is read.
    pub fn finish(&self) -> Result<()> {
        self.stream.flush_blocking().with_context(|| {
            format!(
                "{}: writing the recording{}",
                self.path.display(),
                crate::error::full_disk_note(&self.path)
            )
        })?;
        let partial = self
            .partial
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take();
        match partial {
            Some(p) => p.commit(),
            None => Ok(()),
        }
    }

    /// Sends a training run's viewer layout for the replays logged so far, each an
    /// `(iteration, global_step)`, followed by `eye` (see [`send_training_layout`]).
    pub fn send_training_layout(
        &self,
        replays: &[(u64, u64)],
        eye: Option<&ReplayEye>,
    ) -> Result<()> {
        send_training_layout(&self.stream, replays, eye)
    }

    /// Logs every numeric field of a metrics record as `train/<field>` at `global_step`.
    pub fn log_metrics(&self, global_step: u64, metrics: &impl Serialize) -> Result<()> {
        let rec = &self.stream;
        rec.set_time_sequence("global_step", global_step as i64);
        if let serde_json::Value::Object(fields) = serde_json::to_value(metrics)? {
            for (name, v) in fields {
                if let Some(x) = v.as_f64() {
                    rec.log(format!("train/{name}"), &Scalars::single(x))?;
                }
            }
        }
        Ok(())
    }
}

/// A camera that follows a replay's robot, as MuJoCo's tracking cameras do: it keeps its
/// offset from the robot's root in x and y, its height and its direction, and each episode's
/// 3D view looks through it. (The viewer can follow an entity by itself, but only one with
/// drawn bounds of its own, which a body entity lacks, and it sets the eye at 1.5 times
/// their radius: for a humanoid's torso capsule, about 25 cm away.)
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayEye {
    /// Index of the followed body.
    pub body: usize,
    /// Entity name of the camera under `world/`.
    pub entity: String,
    /// The camera's position minus the body's, after reset: beside the body and a little
    /// above it, at four times its height (1.5–10 m), so that a humanoid and a small
    /// quadruped both fill the view.
    pub offset: [f32; 3],
    /// The camera's height above the world origin, kept as the body rises and falls.
    pub height: f32,
    /// The camera's rotation (x, y, z, w) from its right-down-forward frame to the world.
    pub rotation: [f32; 4],
}

impl ReplayEye {
    /// Vertical field of view of the camera, radians.
    pub const FOV_Y: f32 = 45.0 * std::f32::consts::PI / 180.0;

    /// The eye for a model whose root travels: the body of its first free joint, or else the
    /// first body with two or more slide joints (a planar walker). A fixed or rail-bound
    /// model gets none; the viewer frames its whole scene well by itself.
    pub fn of(model: &Model) -> Result<Option<Self>> {
        use crate::sim::JointKind;
        use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
        let bodies = (0..model.njnt()).map(|j| (model.joint_body(j), model.joint_kind(j)));
        let mut root = bodies
            .clone()
            .find(|(_, kind)| *kind == JointKind::Free)
            .map(|(b, _)| b);
        if root.is_none() {
            let mut slides = vec![0usize; model.nbody()];
            root = bodies
                .filter(|(_, kind)| *kind == JointKind::Slide)
                .find(|&(b, _)| {
                    slides[b] += 1;
                    slides[b] == 2
                })
                .map(|(b, _)| b);
        }
        let Some(body) = root else { return Ok(None) };
        let mut sim = Sim::new(model)?;
        sim.reset();
        sim.forward();
        let height = sim.xpos()[3 * body + 2] as f32;
        // From the side (robots walk along +x) and slightly in front, looking a little down.
        let from = Vector3::new(0.35f32, -0.9, 0.25).normalize();
        let offset = from * (4.0 * height).clamp(1.5, 10.0);
        let forward = -from;
        let right = forward.cross(&Vector3::z()).normalize();
        let down = forward.cross(&right);
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            Matrix3::from_columns(&[right, down, forward]),
        ));
        let names: Vec<String> = model.names(ObjKind::Body).iter().map(|n| part(n)).collect();
        let entity = unused_name("eye", &names);
        Ok(Some(Self {
            body,
            entity,
            offset: offset.into(),
            height: height + offset.z,
            rotation: [rotation.i, rotation.j, rotation.k, rotation.w],
        }))
    }

    /// The camera's position when the followed body is at `body`.
    pub fn position(&self, body: [f32; 3]) -> [f32; 3] {
        [
            body[0] + self.offset[0],
            body[1] + self.offset[1],
            self.height,
        ]
    }
}

/// Keeps entity path parts to characters that need no escaping.
fn part(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn color(rgba: [f32; 4]) -> Color {
    let c = rgba.map(|x| (x.clamp(0.0, 1.0) * 255.0).round() as u8);
    Color::from_unmultiplied_rgba(c[0], c[1], c[2], c[3])
}

fn xyzw(wxyz: [f64; 4]) -> Quaternion {
    Quaternion::from_wxyz(wxyz.map(|x| x as f32))
}

/// The shape archetype for one geom, or `None` for shapes gruppo does not draw.
fn shape(g: &Geom) -> Option<Box<dyn AsComponents>> {
    let c = color(g.rgba);
    let f = |x: f64| x as f32;
    Some(match &g.shape {
        GeomShape::Plane { half } => {
            let h = half.map(|x| {
                if x > 0.0 {
                    x as f32
                } else {
                    INFINITE_PLANE_HALF
                }
            });
            Box::new(
                Boxes3D::from_half_sizes([(h[0], h[1], 0.0005)])
                    .with_colors([c])
                    .with_fill_mode(FillMode::Solid),
            )
        }
        GeomShape::Sphere { radius } => Box::new(
            Ellipsoids3D::from_half_sizes([(f(*radius), f(*radius), f(*radius))])
                .with_colors([c])
                .with_fill_mode(FillMode::Solid),
        ),
        GeomShape::Ellipsoid { radii } => Box::new(
            Ellipsoids3D::from_half_sizes([(f(radii[0]), f(radii[1]), f(radii[2]))])
                .with_colors([c])
                .with_fill_mode(FillMode::Solid),
        ),
        // Rerun's capsule starts at the origin and runs up +z; MuJoCo's is centred.
        GeomShape::Capsule {
            radius,
            half_length,
        } => Box::new(
            Capsules3D::from_lengths_and_radii([f(2.0 * half_length)], [f(*radius)])
                .with_translations([(0.0, 0.0, -f(*half_length))])
                .with_colors([c])
                .with_fill_mode(FillMode::Solid),
        ),
        GeomShape::Cylinder {
            radius,
            half_length,
        } => Box::new(
            Cylinders3D::from_lengths_and_radii([f(2.0 * half_length)], [f(*radius)])
                .with_colors([c])
                .with_fill_mode(FillMode::Solid),
        ),
        GeomShape::Box { half } => Box::new(
            Boxes3D::from_half_sizes([(f(half[0]), f(half[1]), f(half[2]))])
                .with_colors([c])
                .with_fill_mode(FillMode::Solid),
        ),
        GeomShape::Mesh {
            vertices,
            triangles,
        } => Box::new(
            Mesh3D::new(vertices.iter().copied())
                .with_triangle_indices(triangles.iter().copied())
                .with_albedo_factor(c.0),
        ),
        GeomShape::Other => return None,
    })
}

/// Most vertices a replay draws one mesh with. Every episode logs its own copy of the robot,
/// and meshes made for rendering are large (Unitree Go1's COLLADA trunk has 174,688
/// vertices): at full detail one Go1 episode took 9.5 MB. A larger mesh is drawn coarser
/// ([`coarsened`]); the simulated model keeps every vertex.
pub const REPLAY_MESH_VERTICES: usize = 4096;

/// A mesh with its vertices merged in the cells of the finest grid that leaves at most
/// `cap` of them (vertex clustering): each cell's vertices become their mean, and triangles
/// that collapse are dropped. A mesh of `cap` vertices or fewer is returned as it is.
pub fn coarsened(
    vertices: &[[f32; 3]],
    triangles: &[[u32; 3]],
    cap: usize,
) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    if vertices.len() <= cap {
        return (vertices.to_vec(), triangles.to_vec());
    }
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for v in vertices {
        for k in 0..3 {
            lo[k] = lo[k].min(v[k]);
            hi[k] = hi[k].max(v[k]);
        }
    }
    let diagonal = (0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f32>().sqrt();
    // A surface of the box's size holds about (diagonal / cell)² cells.
    let mut cell = diagonal / (cap as f32).sqrt();
    loop {
        let mut ids: std::collections::HashMap<[i64; 3], u32> = std::collections::HashMap::new();
        let mut sums: Vec<([f64; 3], u32)> = Vec::new();
        let members: Vec<u32> = vertices
            .iter()
            .map(|v| {
                let key = [0, 1, 2].map(|k| ((v[k] - lo[k]) / cell).floor() as i64);
                let id = *ids.entry(key).or_insert_with(|| {
                    sums.push(([0.0; 3], 0));
                    sums.len() as u32 - 1
                });
                let (sum, n) = &mut sums[id as usize];
                for k in 0..3 {
                    sum[k] += f64::from(v[k]);
                }
                *n += 1;
                id
            })
            .collect();
        if sums.len() > cap && cell.is_finite() && cell > 0.0 {
            cell *= 1.25;
            continue;
        }
        let merged = sums
            .iter()
            .map(|(sum, n)| sum.map(|x| (x / f64::from(*n)) as f32))
            .collect();
        let kept = triangles
            .iter()
            .filter_map(|t| {
                let [a, b, c] = t.map(|i| members.get(i as usize).copied());
                let (a, b, c) = (a?, b?, c?);
                (a != b && b != c && a != c).then_some([a, b, c])
            })
            .collect();
        return (merged, kept);
    }
}

/// Names of a model's scalar series, fixed once per model.
struct Layout {
    /// Entity path part of each body.
    bodies: Vec<String>,
    /// Geoms with their entity paths (relative to the episode prefix).
    geoms: Vec<(String, Geom)>,
    /// `joints/<joint>/qpos[/<i>]`, one per qpos coordinate.
    qpos: Vec<String>,
    /// `joints/<joint>/qvel[/<i>]`, one per dof.
    qvel: Vec<String>,
    /// `actions/<actuator>`.
    actions: Vec<String>,
    /// The geoms that count as ground ([`Model::ground_geoms`]).
    ground: Vec<usize>,
    /// Entity name, under `world/`, of the ground's contact forces.
    ground_forces: String,
    /// Entity name, under `world/`, of a commanded velocity and the actual one.
    command: String,
    /// Arrow length per newton: 0.5 m for the model's whole weight.
    force_scale: f32,
}

/// `base`, or `base` with underscores added until no body has the name.
fn unused_name(base: &str, bodies: &[String]) -> String {
    let mut name = base.to_string();
    while bodies.contains(&name) {
        name.push('_');
    }
    name
}

impl Layout {
    fn new(model: &Model) -> Self {
        let bodies: Vec<String> = model.names(ObjKind::Body).iter().map(|n| part(n)).collect();
        let geoms = model
            .geoms()
            .into_iter()
            .map(|mut g| {
                if let GeomShape::Mesh {
                    vertices,
                    triangles,
                } = &g.shape
                {
                    if vertices.len() > REPLAY_MESH_VERTICES {
                        let (vertices, triangles) =
                            coarsened(vertices, triangles, REPLAY_MESH_VERTICES);
                        g.shape = GeomShape::Mesh {
                            vertices,
                            triangles,
                        };
                    }
                }
                (format!("world/{}/{}", bodies[g.body], part(&g.name)), g)
            })
            .collect();
        let (mut qpos, mut qvel) = (Vec::new(), Vec::new());
        for (j, name) in model.names(ObjKind::Joint).iter().enumerate() {
            let (nq, nv) = match model.joint_kind(j) {
                crate::sim::JointKind::Free => (7, 6),
                crate::sim::JointKind::Ball => (4, 3),
                _ => (1, 1),
            };
            let series = |what: &str, n: usize| -> Vec<String> {
                let base = format!("joints/{}/{what}", part(name));
                if n == 1 {
                    vec![base]
                } else {
                    (0..n).map(|i| format!("{base}/{i}")).collect()
                }
            };
            qpos.extend(series("qpos", nq));
            qvel.extend(series("qvel", nv));
        }
        let actions = model
            .names(ObjKind::Actuator)
            .iter()
            .map(|n| format!("actions/{}", part(n)))
            .collect();
        Self {
            ground: model.ground_geoms(),
            ground_forces: unused_name("ground_forces", &bodies),
            command: unused_name("command", &bodies),
            force_scale: (0.5 / (model.total_mass().max(1e-6) * 9.81)) as f32,
            bodies,
            geoms,
            qpos,
            qvel,
            actions,
        }
    }
}

/// One episode's data, one row per logged step.
#[derive(Default)]
struct EpisodeBuffer {
    /// `step` and `sim_time` of each state row (step 0 is the reset state).
    steps: Vec<i64>,
    times: Vec<f64>,
    /// Per body: world translations and rotations of each state row.
    pos: Vec<Vec<[f32; 3]>>,
    quat: Vec<Vec<Quaternion>>,
    qpos: Vec<Vec<f64>>,
    qvel: Vec<Vec<f64>>,
    /// Series that exist from step 1 on: actions, rewards and (optionally) observations.
    actions: Vec<Vec<f64>>,
    /// `total`, then each reward term of the task.
    rewards: Vec<(&'static str, Vec<f64>)>,
    /// The task's info terms (velocities, a command and its errors, ...).
    info: Vec<(&'static str, Vec<f64>)>,
    obs: Vec<Vec<f64>>,
    /// The critic's value of each state an action was picked in (state rows 0, 1, ...), in
    /// reward units, and the discount it is of; empty for a baseline actor.
    values: Vec<f64>,
    gamma: f64,
    /// Text events: (row index, level, text).
    events: Vec<(usize, &'static str, String)>,
    /// The ground's contacts of each state row: how many, then each one's point, its force
    /// as an arrow, the body pushed and the force's vertical part (N), flat across rows.
    contact_counts: Vec<usize>,
    contact_pos: Vec<[f32; 3]>,
    contact_arrow: Vec<[f32; 3]>,
    contact_body: Vec<usize>,
    contact_up: Vec<f64>,
    /// Reused by each row's contact query.
    contacts: Vec<crate::sim::GroundContact>,
    /// Per state row, for a task whose command is a velocity: where its arrows start, and
    /// the commanded then the actual velocity (two per row).
    command_origin: Vec<[f32; 3]>,
    command_arrows: Vec<[f32; 3]>,
}

impl EpisodeBuffer {
    fn new(layout: &Layout, spec: &crate::env::TaskSpec) -> Self {
        let n = layout.bodies.len();
        Self {
            rewards: std::iter::once("total")
                .chain(spec.reward_terms.iter().copied())
                .map(|t| (t, Vec::new()))
                .collect(),
            info: spec.info_terms.iter().map(|&t| (t, Vec::new())).collect(),
            pos: vec![Vec::new(); n],
            quat: vec![Vec::new(); n],
            qpos: vec![Vec::new(); layout.qpos.len()],
            qvel: vec![Vec::new(); layout.qvel.len()],
            actions: vec![Vec::new(); layout.actions.len()],
            ..Default::default()
        }
    }

    fn push_command(&mut self, env: &Env) {
        if let Some(c) = env.command_velocities() {
            self.command_origin.push(c.origin.map(|x| x as f32));
            self.command_arrows.push(c.commanded.map(|x| x as f32));
            self.command_arrows.push(c.actual.map(|x| x as f32));
        }
    }

    fn push_state(&mut self, step: i64, sim: &Sim, layout: &Layout) {
        self.contacts.clear();
        sim.ground_contacts(&layout.ground, &mut self.contacts);
        self.contact_counts.push(self.contacts.len());
        for c in &self.contacts {
            self.contact_pos.push(c.pos.map(|x| x as f32));
            let arrow = c.force.map(|f| f as f32 * layout.force_scale);
            // A landing can push with several times the weight for a step; longer arrows
            // would fill the view.
            let len = arrow.iter().map(|x| x * x).sum::<f32>().sqrt();
            let fit = if len > MAX_FORCE_ARROW {
                MAX_FORCE_ARROW / len
            } else {
                1.0
            };
            self.contact_arrow.push(arrow.map(|x| x * fit));
            self.contact_body.push(c.body);
            self.contact_up.push(c.force[2]);
        }
        self.steps.push(step);
        self.times.push(sim.time_s());
        let (xpos, xquat) = (sim.xpos(), sim.xquat());
        for (b, (p, q)) in self.pos.iter_mut().zip(self.quat.iter_mut()).enumerate() {
            p.push([
                xpos[3 * b] as f32,
                xpos[3 * b + 1] as f32,
                xpos[3 * b + 2] as f32,
            ]);
            q.push(xyzw([
                xquat[4 * b],
                xquat[4 * b + 1],
                xquat[4 * b + 2],
                xquat[4 * b + 3],
            ]));
        }
        for (s, &x) in self.qpos.iter_mut().zip(sim.qpos()) {
            s.push(x);
        }
        for (s, &x) in self.qvel.iter_mut().zip(sim.qvel()) {
            s.push(x);
        }
    }
}

/// Records episodes into a recording as [`EpisodeObserver`]: each episode under
/// `<prefix>episode_<k>/`, or, with a fixed prefix, every episode under that prefix.
pub struct ReplayRecorder<'r> {
    rec: &'r RecordingStream,
    prefix: String,
    numbered: bool,
    log_obs: bool,
    layout: Option<Layout>,
    episodes: BTreeMap<usize, EpisodeBuffer>,
    /// The camera that follows the robot in each episode, if any.
    eye: Option<ReplayEye>,
    /// One more than the highest episode number begun.
    episodes_begun: usize,
    /// The optional series episode 0 has, which the layout plots.
    episode0: Episode0Series,
    /// Whether episodes get a following camera ([`ReplayEye`]), found at the first.
    follow: bool,
    /// A training replay's `global_step`, which its 3D scene is logged at too.
    global_step: Option<i64>,
}

impl<'r> ReplayRecorder<'r> {
    /// Episodes go under `episode_<k>/`; with `log_obs`, observations too.
    pub fn new(rec: &'r Recording, log_obs: bool) -> Self {
        Self {
            rec: &rec.stream,
            prefix: String::new(),
            numbered: true,
            log_obs,
            layout: None,
            episodes: BTreeMap::new(),
            eye: None,
            episodes_begun: 0,
            episode0: Episode0Series::default(),
            follow: false,
            global_step: None,
        }
    }

    /// Episodes under `episode_<k>/` as [`Self::new`], each followed by a camera when the
    /// model's root travels; [`Self::send_layout`] then makes each episode's view look
    /// through it.
    pub fn following(rec: &'r Recording, log_obs: bool) -> Self {
        Self {
            follow: true,
            ..Self::new(rec, log_obs)
        }
    }

    /// A training replay: its episode under `prefix` (`replays/iter_<n>`), with the
    /// following camera, and its 3D scene at `global_step` too, so that the training
    /// layout ([`Recording::send_training_layout`]) shows it beside the curves.
    pub fn training(rec: &'r Recording, prefix: &str, global_step: u64) -> Self {
        Self {
            follow: true,
            global_step: Some(global_step as i64),
            ..Self::at(rec, prefix)
        }
    }

    /// The camera this recorder's episodes are followed by, once the first has begun.
    pub fn eye(&self) -> Option<&ReplayEye> {
        self.eye.as_ref()
    }

    /// Sends the viewer layout for the episodes begun so far (see
    /// [`send_replay_layout`]); call it once, after the last.
    pub fn send_layout(&self) -> Result<()> {
        let episodes = self.episodes_begun.max(1);
        send_replay_layout(self.rec, episodes, self.eye.as_ref(), self.episode0)
    }

    /// Every episode goes under `prefix` (a training replay's `replays/iter_<n>`).
    pub fn at(rec: &'r Recording, prefix: &str) -> Self {
        Self {
            prefix: format!("{prefix}/"),
            numbered: false,
            ..Self::new(rec, false)
        }
    }

    fn root(&self, k: usize) -> String {
        if self.numbered {
            format!("{}episode_{k}/", self.prefix)
        } else {
            self.prefix.clone()
        }
    }

    /// Logs what does not move in an episode: static in a replay; in a training replay at
    /// its first row instead (step 0 and its `global_step`), so that on the `global_step`
    /// timeline nothing of a replay shows before it was made.
    fn log_fixed(&self, path: &str, parts: &dyn AsComponents) -> Result<()> {
        let Some(g) = self.global_step else {
            self.rec.log_static(path, parts)?;
            return Ok(());
        };
        let columns = parts
            .as_serialized_batches()
            .into_iter()
            .map(|b| {
                let n = b.array.len();
                b.partitioned([n])
            })
            .collect::<Result<Vec<_>, _>>()?;
        self.rec.send_columns(
            path,
            [
                TimeColumn::new_sequence("step", [0]),
                TimeColumn::new_sequence("global_step", [g]),
            ],
            columns,
        )?;
        Ok(())
    }

    fn log_scene(&self, root: &str, layout: &Layout) -> Result<()> {
        // MuJoCo is z-up.
        self.log_fixed(
            &format!("{root}world"),
            &rerun::ViewCoordinates::RIGHT_HAND_Z_UP(),
        )?;
        for (path, g) in &layout.geoms {
            let Some(shape) = shape(g) else { continue };
            let at = format!("{root}{path}");
            let local =
                Transform3D::from_translation_rotation(g.pos.map(|x| x as f32), xyzw(g.quat));
            let parts: [&dyn AsComponents; 2] = [&local, shape.as_ref()];
            self.log_fixed(&at, &parts)?;
        }
        if !layout.ground.is_empty() {
            self.log_fixed(
                &format!("{root}world/{}", layout.ground_forces),
                &rerun::Arrows3D::update_fields().with_colors([Color::from_rgb(230, 90, 40)]),
            )?;
        }
        if let Some(eye) = &self.eye {
            // Its frustum sits inside the viewer's near plane, so it never shows.
            self.log_fixed(
                &format!("{root}world/{}", eye.entity),
                &rerun::Pinhole::from_fov_and_aspect_ratio(ReplayEye::FOV_Y, 16.0 / 9.0)
                    .with_image_plane_distance(0.001),
            )?;
        }
        Ok(())
    }

    fn send(&self, root: &str, ep: EpisodeBuffer, layout: &Layout) -> Result<()> {
        let state_times = || {
            [
                TimeColumn::new_sequence("step", ep.steps.iter().copied()),
                TimeColumn::new_duration_secs("sim_time", ep.times.iter().copied()),
            ]
        };
        let action_times = || {
            [
                TimeColumn::new_sequence("step", ep.steps[1..].iter().copied()),
                TimeColumn::new_duration_secs("sim_time", ep.times[1..].iter().copied()),
            ]
        };
        // The 3D scene's rows, and for a training replay each at its training step as well:
        // on that timeline the scene holds the episode's last pose.
        let scene_times = || {
            let mut t = state_times().to_vec();
            if let Some(g) = self.global_step {
                t.push(TimeColumn::new_sequence(
                    "global_step",
                    std::iter::repeat_n(g, ep.steps.len()),
                ));
            }
            t
        };
        for (b, name) in layout.bodies.iter().enumerate() {
            let t = Transform3D::default()
                .with_many_translation(ep.pos[b].iter().copied())
                .with_many_quaternion(ep.quat[b].iter().copied());
            self.rec.send_columns(
                format!("{root}world/{name}"),
                scene_times(),
                t.columns_of_unit_batches()?,
            )?;
        }
        if let Some(eye) = &self.eye {
            let rotation = Quaternion::from_xyzw(eye.rotation);
            let t = Transform3D::default()
                .with_many_translation(ep.pos[eye.body].iter().map(|&p| eye.position(p)))
                .with_many_quaternion(ep.pos[eye.body].iter().map(|_| rotation));
            self.rec.send_columns(
                format!("{root}world/{}", eye.entity),
                scene_times(),
                t.columns_of_unit_batches()?,
            )?;
        }
        if ep.contact_counts.iter().any(|&n| n > 0) {
            self.rec.send_columns(
                format!("{root}world/{}", layout.ground_forces),
                scene_times(),
                rerun::Arrows3D::update_fields()
                    .with_vectors(ep.contact_arrow.iter().copied())
                    .with_origins(ep.contact_pos.iter().copied())
                    .columns(ep.contact_counts.iter().copied())?,
            )?;
        }
        if !ep.command_origin.is_empty() && ep.command_origin.len() == ep.steps.len() {
            // Green for the command, blue for the motion, as a user reads a steering replay.
            let colors = [[40, 200, 60, 255], [50, 120, 255, 255]];
            let origins = ep.command_origin.iter().flat_map(|&o| [o, o]);
            self.rec.send_columns(
                format!("{root}world/{}", layout.command),
                scene_times(),
                rerun::Arrows3D::update_fields()
                    .with_vectors(ep.command_arrows.iter().copied())
                    .with_origins(origins)
                    .with_colors(ep.command_origin.iter().flat_map(|_| colors))
                    .columns(std::iter::repeat_n(2, ep.command_origin.len()))?,
            )?;
        }
        let scalars = |path: &str, values: &[f64], state: bool| -> Result<()> {
            let cols = Scalars::new(values.iter().copied()).columns_of_unit_batches()?;
            if state {
                self.rec
                    .send_columns(format!("{root}{path}"), state_times(), cols)?;
            } else {
                self.rec
                    .send_columns(format!("{root}{path}"), action_times(), cols)?;
            }
            Ok(())
        };
        for (path, s) in layout.qpos.iter().zip(&ep.qpos) {
            scalars(path, s, true)?;
        }
        for (path, s) in layout.qvel.iter().zip(&ep.qvel) {
            scalars(path, s, true)?;
        }
        // The vertical force the ground puts on each body it touched, row by row: the
        // feet's series side by side are the gait's footfall pattern.
        let mut touched: Vec<usize> = ep.contact_body.clone();
        touched.sort_unstable();
        touched.dedup();
        for &b in &touched {
            let mut up = Vec::with_capacity(ep.contact_counts.len());
            let mut at = 0;
            for &n in &ep.contact_counts {
                let row = at..at + n;
                up.push(
                    ep.contact_body[row.clone()]
                        .iter()
                        .zip(&ep.contact_up[row])
                        .filter(|(&cb, _)| cb == b)
                        .map(|(_, &f)| f)
                        .sum(),
                );
                at += n;
            }
            scalars(&format!("ground_force/{}", layout.bodies[b]), &up, true)?;
        }
        if ep.steps.len() > 1 {
            for (path, s) in layout.actions.iter().zip(&ep.actions) {
                scalars(path, s, false)?;
            }
            for (term, s) in &ep.rewards {
                scalars(&format!("reward/{term}"), s, false)?;
            }
            for (term, s) in &ep.info {
                scalars(&format!("info/{term}"), s, false)?;
            }
            for (i, s) in ep.obs.iter().enumerate() {
                scalars(&format!("obs/{i}"), s, false)?;
            }
        }
        if !ep.values.is_empty() {
            // What the critic predicted beside what the episode then earned, from each state
            // on: the gap is the value error that PPO's advantages inherit. An episode cut by
            // a time or step limit earns more after its end than the sum shows.
            // Each value pairs with the action picked in its state, and so with its reward.
            let n = ep.values.len().min(ep.rewards[0].1.len());
            let mut to_go = vec![0.0; n];
            let mut g = 0.0;
            for (slot, &r) in to_go.iter_mut().zip(&ep.rewards[0].1[..n]).rev() {
                g = r + ep.gamma * g;
                *slot = g;
            }
            let times = || {
                [
                    TimeColumn::new_sequence("step", ep.steps[..n].iter().copied()),
                    TimeColumn::new_duration_secs("sim_time", ep.times[..n].iter().copied()),
                ]
            };
            for (path, s) in [
                ("value/critic", &ep.values[..n]),
                ("value/return_to_go", &to_go),
            ] {
                let cols = Scalars::new(s.iter().copied()).columns_of_unit_batches()?;
                self.rec
                    .send_columns(format!("{root}{path}"), times(), cols)?;
            }
        }
        for (row, level, text) in &ep.events {
            self.rec.send_columns(
                format!("{root}events"),
                [
                    TimeColumn::new_sequence("step", [ep.steps[*row]]),
                    TimeColumn::new_duration_secs("sim_time", [ep.times[*row]]),
                ],
                TextLog::new(text.as_str())
                    .with_level(*level)
                    .columns_of_unit_batches()?,
            )?;
        }
        Ok(())
    }
}

impl EpisodeObserver for ReplayRecorder<'_> {
    fn begin(&mut self, k: usize, seed: Option<u64>, env: &Env, _obs: &[f32]) -> Result<()> {
        let layout = self
            .layout
            .take()
            .unwrap_or_else(|| Layout::new(env.sim().model()));
        if self.follow && self.eye.is_none() {
            self.eye = ReplayEye::of(env.sim().model())?;
        }
        let root = self.root(k);
        self.log_scene(&root, &layout)?;
        self.episodes_begun = self.episodes_begun.max(k + 1);
        let mut ep = EpisodeBuffer::new(&layout, env.spec());
        ep.push_state(0, env.sim(), &layout);
        ep.push_command(env);
        let seed = seed.map_or("continuing the previous stream".into(), |s| {
            format!("seed {s}")
        });
        let physics = if env.randomisation().draws_physics() {
            let p = env.physics();
            format!(
                "; friction ×{:.3}, base mass {:+.3} kg, motors ×{:.3}",
                p.friction_scale, p.added_mass, p.motor_strength
            )
        } else {
            String::new()
        };
        ep.events
            .push((0, "INFO", format!("episode {k} starts ({seed}{physics})")));
        self.episodes.insert(k, ep);
        self.layout = Some(layout);
        Ok(())
    }

    fn step(
        &mut self,
        k: usize,
        env: &Env,
        _action: &[f32],
        obs: &[f32],
        step: &Step,
    ) -> Result<()> {
        let log_obs = self.log_obs;
        let layout = self.layout.as_ref().context("replay: no model layout")?;
        let ep = self
            .episodes
            .get_mut(&k)
            .context("replay: a step came before its episode began")?;
        let n = ep.steps.len() as i64;
        ep.push_state(n, env.sim(), layout);
        ep.push_command(env);
        if let Some([vx, vy]) = env.last_push() {
            ep.events.push((
                n as usize,
                "WARN",
                format!("push: base velocity set to ({vx:.3}, {vy:.3}) m/s (world x, y)"),
            ));
        }
        // The control each actuator received, after clipping (and after the discrete
        // action table), so that the series is in actuator units for every task.
        for (s, &u) in ep.actions.iter_mut().zip(env.sim().ctrl()) {
            s.push(u);
        }
        ep.rewards[0].1.push(step.reward);
        for ((_, s), &v) in ep.rewards[1..].iter_mut().zip(env.reward_values()) {
            s.push(v);
        }
        for ((_, s), &v) in ep.info.iter_mut().zip(env.info_values()) {
            s.push(v);
        }
        if log_obs {
            ep.obs.resize(obs.len(), Vec::new());
            for (s, &x) in ep.obs.iter_mut().zip(obs) {
                s.push(x as f64);
            }
        }
        Ok(())
    }

    fn value(&mut self, k: usize, value: f64, gamma: f64) -> Result<()> {
        let ep = self
            .episodes
            .get_mut(&k)
            .context("replay: a value came before its episode began")?;
        ep.values.push(value);
        ep.gamma = gamma;
        Ok(())
    }

    fn end(&mut self, k: usize, ret: f64, length: u32, how: EpisodeEnd) -> Result<()> {
        let Some(mut ep) = self.episodes.remove(&k) else {
            return Ok(());
        };
        let last = ep.steps.len() - 1;
        ep.events.push((
            last,
            if how == EpisodeEnd::Terminated {
                "WARN"
            } else {
                "INFO"
            },
            format!(
                "episode {k} ends: {} after {length} steps, return {ret:.3}",
                how.as_str()
            ),
        ));
        let layout = self.layout.take().context("replay: no model layout")?;
        let root = self.root(k);
        if k == 0 {
            self.episode0 = Episode0Series {
                value: !ep.values.is_empty(),
                info: !ep.info.is_empty(),
                ground_force: ep.contact_counts.iter().any(|&n| n > 0),
            };
        }
        let sent = self.send(&root, ep, &layout);
        self.layout = Some(layout);
        sent
    }
}
