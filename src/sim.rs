//! The only module that talks to MuJoCo: model loading, one `MjData` per simulation, stepping,
//! state snapshots, and the log hook that keeps MuJoCo's messages on our stderr.
use std::cell::RefCell;
use std::path::Path;
use std::sync::{Arc, Once};

use anyhow::Result;
use mujoco_rs::prelude::*;

use crate::error::{input_error, InputError};

/// The version of the MuJoCo library this process runs on, as the library reports it.
pub fn mujoco_version() -> &'static str {
    mujoco_rs::mujoco_version()
}

static LOG_HOOK: Once = Once::new();

thread_local! {
    /// MuJoCo's warnings while a model loads on this thread, held until the load's outcome.
    static LOAD_WARNINGS: RefCell<Option<Vec<String>>> = const { RefCell::new(None) };
}

/// Runs a model load with MuJoCo's warnings held: printed as usual when it succeeds, and
/// folded into the error's one line when it fails (a literal `NaN` made two lines).
fn holding_warnings<T>(load: impl FnOnce() -> Result<T>) -> Result<T> {
    if LOAD_WARNINGS.with_borrow(Option::is_some) {
        // A load inside a load (a URDF's converted MJCF): the outer one reports.
        return load();
    }
    LOAD_WARNINGS.set(Some(Vec::new()));
    let result = load();
    let mut warnings = LOAD_WARNINGS.take().unwrap_or_default();
    // A failed load runs twice (see `load_error`), and warns twice.
    let mut seen = std::collections::HashSet::new();
    warnings.retain(|w| seen.insert(w.clone()));
    if let Some(InputError(msg)) = result.as_ref().err().and_then(|e| e.downcast_ref()) {
        if !warnings.is_empty() {
            let msg = format!("{msg} (MuJoCo warned: {})", warnings.join("; "));
            return Err(input_error(msg));
        }
    }
    for w in &warnings {
        eprintln!("warning: MuJoCo: {w}");
    }
    result
}

fn mujoco_log(msg: &MjLogMessage) {
    let level = msg.level();
    if level == MjtLogLevel::mjLOG_ERROR {
        // MuJoCo cannot continue after an error, and mujoco-rs would exit(1) once this
        // returns. Say why in one line and exit 2 (bad input) instead: checkpoints are
        // written atomically, so the latest one on disk is complete.
        eprintln!("error: MuJoCo: {}", one_line(msg.subject()));
        std::process::exit(2);
    } else if level == MjtLogLevel::mjLOG_WARNING {
        let text = msg.subject().trim().to_string();
        let held = LOAD_WARNINGS.with_borrow_mut(|w| w.as_mut().map(|w| w.push(text.clone())));
        if held.is_none() {
            eprintln!("warning: MuJoCo: {text}");
        }
    }
}

/// Routes MuJoCo's warnings and errors through our own one-line stderr format.
pub fn install_log_hook() {
    LOG_HOOK.call_once(|| {
        // SAFETY: `call_once` runs before any model is loaded by this module, and every MuJoCo
        // entry point in gruppo goes through `Model::load*`, which calls this first.
        unsafe { set_log_handler(mujoco_log) };
    });
}

/// One array of a compiled model for [`Model::check_finite`]: the kind of object its rows
/// belong to (`None` for the model's own values), the field, and the values as rows of a
/// width.
type FieldCheck<'a> = (Option<MjtObjBase>, &'a str, (&'a [f64], usize));

/// A model array of fixed-width rows as one slice and the width.
fn rows<const N: usize>(a: &[[f64; N]]) -> (&[f64], usize) {
    (a.as_flattened(), N)
}

/// A compiled model shared by many simulations.
#[derive(Clone)]
pub struct Model {
    inner: Arc<MjModel>,
    /// Where the model came from, for error messages and metadata.
    pub source: String,
    /// sha256 (hex) of the model text it was compiled from (the URDF for converted robots).
    pub sha256: String,
}

/// Hex sha256 of some bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Kind of object in a model, for name lookups.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjKind {
    /// A rigid body.
    Body,
    /// A joint.
    Joint,
    /// An actuator.
    Actuator,
    /// A sensor.
    Sensor,
    /// A keyframe.
    Key,
}

impl ObjKind {
    fn mj(self) -> MjtObjBase {
        match self {
            ObjKind::Body => MjtObjBase::mjOBJ_BODY,
            ObjKind::Joint => MjtObjBase::mjOBJ_JOINT,
            ObjKind::Actuator => MjtObjBase::mjOBJ_ACTUATOR,
            ObjKind::Sensor => MjtObjBase::mjOBJ_SENSOR,
            ObjKind::Key => MjtObjBase::mjOBJ_KEY,
        }
    }
}

/// Whether `path` is loaded as a URDF: named `.urdf`, or any file whose root element is
/// `<robot>` (`robot.xacro`, `robot.xml`), which MuJoCo's loader would import bare.
pub fn is_urdf_file(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("urdf"))
        || std::fs::read_to_string(path).is_ok_and(|text| crate::urdf::is_urdf(&text))
}

impl Model {
    /// Loads an MJCF file, or a URDF file (`.urdf`) through [`crate::urdf`] with default
    /// options; a bad file is an input error that names the file and carries the reason.
    pub fn load(path: &Path) -> Result<Self> {
        Self::load_with(path, &crate::urdf::UrdfOptions::default())
    }

    /// [`Model::load`] with URDF conversion options.
    pub fn load_with(path: &Path, urdf: &crate::urdf::UrdfOptions) -> Result<Self> {
        install_log_hook();
        holding_warnings(|| Self::load_file(path, urdf))
    }

    fn load_file(path: &Path, urdf: &crate::urdf::UrdfOptions) -> Result<Self> {
        if !path.is_file() {
            let why = match std::fs::metadata(path) {
                Err(_) => "model file not found",
                Ok(m) if m.is_dir() => "is a folder, expected a model file (.xml or .urdf)",
                Ok(_) => "not a regular file, expected a model file (.xml or .urdf)",
            };
            return Err(input_error(format!("{}: {why}", path.display())));
        }
        if is_urdf_file(path) {
            let conv = crate::urdf::convert_file(path, urdf)?;
            let mut m = Self::from_conversion(&path.display().to_string(), &conv, urdf)?;
            m.sha256 = sha256_hex(&std::fs::read(path).unwrap_or_default());
            return Ok(m);
        }
        let inner = MjModel::from_xml(path).map_err(|e| {
            let why = load_error(&path.to_string_lossy(), None, &e);
            input_error(format!("{}: {why}", path.display()))
        })?;
        let m = Self {
            inner: Arc::new(inner),
            source: path.display().to_string(),
            sha256: sha256_hex(&std::fs::read(path).unwrap_or_default()),
        };
        m.check_finite()?;
        Ok(m)
    }

    /// Compiles an MJCF string; `name` labels it in error messages.
    pub fn from_xml_str(name: &str, xml: &str) -> Result<Self> {
        Self::compile(name, xml, &[])
    }

    /// Converts and compiles URDF text whose meshes are all in `urdf.embedded` (a built-in
    /// robot); `name` labels it, and its sha256 is that of `text`.
    pub fn from_urdf_str(name: &str, text: &str, urdf: &crate::urdf::UrdfOptions) -> Result<Self> {
        let conv = crate::urdf::convert_str(text, Path::new("."), name, urdf)?;
        let mut m = Self::from_conversion(name, &conv, urdf)?;
        m.sha256 = sha256_hex(text.as_bytes());
        Ok(m)
    }

    fn from_conversion(
        name: &str,
        conv: &crate::urdf::Conversion,
        urdf: &crate::urdf::UrdfOptions,
    ) -> Result<Self> {
        for note in conv.notes.iter().filter(|_| urdf.show_notes) {
            eprintln!("{note}");
        }
        let (m, repairs) = Self::compile_conversion_apart(name, conv)?;
        let notes = std::iter::once(m.fused_note(conv)).chain(repairs.notes(name));
        for note in notes.flatten().filter(|_| urdf.show_notes) {
            eprintln!("{note}");
        }
        Ok(m)
    }

    /// [`Model::compile_conversion`], with two repairs, returned so that a written copy of
    /// the MJCF can get them too ([`Repairs::apply`]):
    /// - a collision mesh whose volume MuJoCo finds too small (a mesh wound inside out, as
    ///   Alex's `nub.obj` is, or a tiny one) takes the inertia of its surface instead, as
    ///   MuJoCo's message suggests. Visual meshes have it already. Other meshes are left as
    ///   they were, so that no other robot's geom frames move;
    /// - the collisions are excluded between the links whose collision geometry touches in
    ///   the start pose (keyframe 0, else the zero pose). Such overlaps come from CAD meshes
    ///   that meet at a joint (pybullet's Laikago: its thighs start inside the chassis).
    ///   pybullet and Gazebo do not collide a robot with itself by default, but MuJoCo does,
    ///   and these contacts threw the legs at 27 rad/s on the first step of every episode. A
    ///   link pair that only meets later, a leg against a leg, still collides.
    pub fn compile_conversion_apart(
        name: &str,
        conv: &crate::urdf::Conversion,
    ) -> Result<(Self, Repairs)> {
        let mut conv = conv.clone();
        let mut repairs = Repairs::default();
        let m = loop {
            match Self::compile_conversion(name, &conv) {
                Ok(m) => break m,
                Err(e) => {
                    let shelled = too_small_mesh(&format!("{e:#}"))
                        .filter(|mesh| !repairs.shelled.contains(mesh))
                        .and_then(|mesh| {
                            let mjcf = crate::urdf::shell_inertia(&conv.mjcf, &mesh)?;
                            Some((mesh, mjcf))
                        });
                    let Some((mesh, mjcf)) = shelled else {
                        return Err(e);
                    };
                    conv.mjcf = mjcf;
                    repairs.shelled.push(mesh);
                }
            }
        };
        repairs.excluded = m.start_contacts()?;
        if repairs.excluded.is_empty() {
            return Ok((m, repairs));
        }
        conv.mjcf = crate::urdf::exclude_contacts(&conv.mjcf, &repairs.excluded);
        Ok((Self::compile_conversion(name, &conv)?, repairs))
    }

    /// The pairs of bodies (by name, each pair once) whose geoms touch in the start pose
    /// (keyframe 0, else `qpos0`), the world body's aside.
    pub fn start_contacts(&self) -> Result<Vec<(String, String)>> {
        let mut sim = Sim::new(self)?;
        if self.nkey() > 0 {
            sim.data
                .reset_keyframe(0)
                .map_err(|e| anyhow::anyhow!("MuJoCo could not reset to keyframe 0: {e}"))?;
        }
        sim.forward();
        let body = self.inner.geom_bodyid();
        let names = self.names(ObjKind::Body);
        let mut pairs: Vec<(usize, usize)> = Vec::new();
        for c in sim.data.contact() {
            let [a, b] = c.geom.map(|g| body[g as usize] as usize);
            let pair = (a.min(b), a.max(b));
            if pair.0 != 0 && a != b && !pairs.contains(&pair) {
                pairs.push(pair);
            }
        }
        Ok(pairs
            .into_iter()
            .map(|(a, b)| (names[a].clone(), names[b].clone()))
            .collect())
    }

    /// One line naming the links of a conversion that MuJoCo's compiler fused into their
    /// parents (`fusestatic`), since they no longer appear among the bodies.
    pub fn fused_note(&self, conv: &crate::urdf::Conversion) -> Option<String> {
        let compiled = self.names(ObjKind::Body);
        let fused: Vec<String> = conv
            .mjcf
            .split("<body name=\"")
            .skip(1)
            .filter_map(|rest| {
                rest.split_once('"')
                    .map(|(n, _)| crate::urdf::xml_unescape(n))
            })
            .filter(|n| !compiled.contains(n))
            .collect();
        const SHOWN: usize = 8;
        let (n, more) = (fused.len(), fused.len().saturating_sub(SHOWN));
        (n > 0).then(|| {
            let mut names: Vec<String> =
                fused[..n - more].iter().map(|f| format!("'{f}'")).collect();
            if more > 0 {
                names.push(format!("and {more} more"));
            }
            let [links, parents, are, them, bodies] = if n == 1 {
                ["link", "its parent", "is", "it", "it as a body"]
            } else {
                ["links", "their parents", "are", "them", "them as bodies"]
            };
            format!(
                "{}: {n} {links} fixed to {parents} {are} fused into {them}: {} \
                 (--keep-fixed-links, or urdf_keep_fixed_links = true, keeps {bodies})",
                self.source,
                names.join(", ")
            )
        })
    }

    /// Compiles a converted URDF; `name` (the URDF's) labels MuJoCo's errors, which name no
    /// line, since the user never sees the converted MJCF's.
    pub fn compile_conversion(name: &str, conv: &crate::urdf::Conversion) -> Result<Self> {
        Self::compile(name, &conv.mjcf, &conv.files).map_err(|e| {
            // MuJoCo's "Element name 'L', id N, line K" counts lines of the converted MJCF
            // (which `convert` compiles before writing it): drop the line.
            // Its note on fused bodies is about the spec, which gruppo drops.
            match e.downcast_ref::<InputError>() {
                Some(InputError(msg)) => {
                    let msg = match msg.find(" The static bodies of the spec were fused") {
                        Some(at) => &msg[..at],
                        None => msg,
                    };
                    let msg = match msg.rfind(", line ") {
                        Some(at) if msg[at + 7..].bytes().all(|b| b.is_ascii_digit()) => &msg[..at],
                        _ => msg,
                    };
                    match failing_mesh(conv).filter(|_| !msg.contains("mesh '")) {
                        Some(mesh) => input_error(msg.replacen(
                            "model load failed: Error: ",
                            &format!("model load failed: Error: mesh '{mesh}': "),
                            1,
                        )),
                        None => input_error(msg.to_string()),
                    }
                }
                None => e,
            }
        })
    }

    /// Compiles `xml` in a MuJoCo virtual file system that also holds `files`, the embedded
    /// meshes it names.
    fn compile(name: &str, xml: &str, files: &[(&str, &[u8])]) -> Result<Self> {
        const MJCF_NAME: &str = "model.xml";
        install_log_hook();
        holding_warnings(|| {
            let bad = |e: &dyn std::fmt::Display| {
                input_error(format!("{name}: {}", one_line(&e.to_string())))
            };
            let mut vfs = mujoco_rs::wrappers::MjVfs::new();
            vfs.add_from_buffer(MJCF_NAME, xml.as_bytes())
                .map_err(|e| bad(&e))?;
            for (file, bytes) in files {
                vfs.add_from_buffer(file, bytes)
                    .map_err(|e| bad(&format!("embedded file {file}: {e}")))?;
            }
            let inner = MjModel::from_xml_vfs(MJCF_NAME, &vfs)
                .map_err(|e| bad(&load_error(MJCF_NAME, Some(&vfs), &e)))?;
            let m = Self {
                inner: Arc::new(inner),
                source: name.to_string(),
                sha256: sha256_hex(xml.as_bytes()),
            };
            m.check_finite()?;
            Ok(m)
        })
    }

    /// Refuses a compiled model with a NaN anywhere in its poses, masses, inertias, sizes,
    /// joint, dof and actuator parameters, options or default pose, or an infinity outside
    /// the ranges: MuJoCo compiles them (warning only about a literal `NaN`), and the
    /// simulation then diverges on its first step.
    fn check_finite(&self) -> Result<()> {
        let m = &*self.inner;
        let opt = &m.ffi().opt;
        let options = [opt.timestep, opt.gravity[0], opt.gravity[1], opt.gravity[2]];
        let qpos0 = m.qpos0();
        let (body, joint, dof) = (
            Some(MjtObjBase::mjOBJ_BODY),
            Some(MjtObjBase::mjOBJ_JOINT),
            Some(MjtObjBase::mjOBJ_DOF),
        );
        let (geom, site, act) = (
            Some(MjtObjBase::mjOBJ_GEOM),
            Some(MjtObjBase::mjOBJ_SITE),
            Some(MjtObjBase::mjOBJ_ACTUATOR),
        );
        let fields: [FieldCheck; 26] = [
            (None, "option timestep/gravity", (&options, 4)),
            (None, "qpos0", (qpos0, qpos0.len().max(1))),
            (body, "pos", rows(m.body_pos())),
            (body, "quat", rows(m.body_quat())),
            (body, "ipos", rows(m.body_ipos())),
            (body, "iquat", rows(m.body_iquat())),
            (body, "mass", (m.body_mass(), 1)),
            (body, "inertia", rows(m.body_inertia())),
            (joint, "pos", rows(m.jnt_pos())),
            (joint, "axis", rows(m.jnt_axis())),
            (joint, "range", rows(m.jnt_range())),
            (joint, "stiffness", (m.jnt_stiffness(), 1)),
            (dof, "damping", (m.dof_damping(), 1)),
            (dof, "armature", (m.dof_armature(), 1)),
            (dof, "frictionloss", (m.dof_frictionloss(), 1)),
            (geom, "size", rows(m.geom_size())),
            (geom, "pos", rows(m.geom_pos())),
            (geom, "quat", rows(m.geom_quat())),
            (geom, "friction", rows(m.geom_friction())),
            (site, "pos", rows(m.site_pos())),
            (site, "quat", rows(m.site_quat())),
            (act, "gainprm", rows(m.actuator_gainprm())),
            (act, "biasprm", rows(m.actuator_biasprm())),
            (act, "ctrlrange", rows(m.actuator_ctrlrange())),
            (act, "forcerange", rows(m.actuator_forcerange())),
            (act, "gear", rows(m.actuator_gear())),
        ];
        for (kind, field, (values, width)) in fields {
            // An infinite range is a limit that never binds.
            let inf_ok = field.ends_with("range");
            let Some(k) = values
                .iter()
                .position(|v| v.is_nan() || (!inf_ok && v.is_infinite()))
            else {
                continue;
            };
            let row = k / width;
            let what = match kind {
                None => String::new(),
                Some(MjtObjBase::mjOBJ_DOF) => {
                    let joint = m.dof_jntid()[row] as usize;
                    let name = self.object_name(MjtObjBase::mjOBJ_JOINT, "joint", joint);
                    format!("joint '{name}' ")
                }
                Some(kind) => {
                    let label = match kind {
                        MjtObjBase::mjOBJ_BODY => "body",
                        MjtObjBase::mjOBJ_JOINT => "joint",
                        MjtObjBase::mjOBJ_GEOM => "geom",
                        MjtObjBase::mjOBJ_SITE => "site",
                        _ => "actuator",
                    };
                    // `gear` has a row per force output, not per actuator.
                    let id = match field {
                        "gear" => m
                            .actuator_outadr()
                            .iter()
                            .zip(m.actuator_outnum())
                            .position(|(&a, &n)| (a..a + n).contains(&(row as i32)))
                            .unwrap_or(row),
                        _ => row,
                    };
                    format!("{label} '{}' ", self.object_name(kind, label, id))
                }
            };
            let expected = if inf_ok {
                "numbers (±inf allowed)"
            } else {
                "finite numbers"
            };
            return Err(input_error(format!(
                "{}: {what}{field} compiles to {}; expected {expected}",
                self.source, values[k]
            )));
        }
        Ok(())
    }

    /// An object's name, or `<label>_<id>` if it has none.
    fn object_name(&self, kind: MjtObjBase, label: &str, id: usize) -> String {
        match self.inner.id_to_name(kind, id) {
            Some(s) if !s.is_empty() => s.to_string(),
            _ => format!("{label}_{id}"),
        }
    }

    /// Number of generalized coordinates.
    pub fn nq(&self) -> usize {
        self.inner.ffi().nq as usize
    }
    /// Number of degrees of freedom.
    pub fn nv(&self) -> usize {
        self.inner.ffi().nv as usize
    }
    /// Bytes of one `MjData`'s buffer, which every `MjData` fills. Its arena is reserved at
    /// `narena` bytes (about 14 MB by default) but touched only as far as a step needs (about
    /// 0.4 MB for the humanoid), so it is left out of this floor.
    pub fn data_bytes(&self) -> u64 {
        self.inner.ffi().nbuffer as u64
    }
    /// Number of actuators (controls).
    pub fn nu(&self) -> usize {
        self.inner.ffi().nu as usize
    }
    /// Number of bodies, including the world body.
    pub fn nbody(&self) -> usize {
        self.inner.ffi().nbody as usize
    }
    /// Number of joints.
    pub fn njnt(&self) -> usize {
        self.inner.ffi().njnt as usize
    }
    /// Number of sensors.
    pub fn nsensor(&self) -> usize {
        self.inner.ffi().nsensor as usize
    }
    /// Physics timestep in seconds.
    pub fn timestep_s(&self) -> f64 {
        self.inner.ffi().opt.timestep
    }
    /// Mass of each body, world first.
    pub fn body_mass(&self) -> &[f64] {
        self.inner.body_mass()
    }
    /// Each geom's (sliding, torsional, rolling) friction.
    pub fn geom_friction(&self) -> &[[f64; 3]] {
        self.inner.geom_friction()
    }
    /// Principal moments of inertia of each body, world first.
    pub fn body_inertia(&self) -> &[[f64; 3]] {
        self.inner.body_inertia()
    }
    /// Default joint configuration `qpos0`.
    pub fn qpos0(&self) -> &[f64] {
        self.inner.qpos0()
    }
    /// Control range `[lo, hi]` of each actuator; unlimited actuators get ±infinity.
    pub fn ctrl_range(&self) -> Vec<[f64; 2]> {
        let limited = self.inner.actuator_ctrllimited();
        self.inner
            .actuator_ctrlrange()
            .iter()
            .zip(limited)
            .map(|(r, &lim)| {
                if lim {
                    *r
                } else {
                    [f64::NEG_INFINITY, f64::INFINITY]
                }
            })
            .collect()
    }

    /// Names of all objects of a kind; unnamed ones are called `<kind>_<id>`.
    pub fn names(&self, kind: ObjKind) -> Vec<String> {
        let (n, prefix) = match kind {
            ObjKind::Body => (self.nbody(), "body"),
            ObjKind::Joint => (self.njnt(), "joint"),
            ObjKind::Actuator => (self.nu(), "actuator"),
            ObjKind::Sensor => (self.nsensor(), "sensor"),
            ObjKind::Key => (self.nkey(), "key"),
        };
        (0..n)
            .map(|i| self.object_name(kind.mj(), prefix, i))
            .collect()
    }

    /// Index of a named object.
    pub fn id(&self, kind: ObjKind, name: &str) -> Option<usize> {
        self.inner.name_to_id(kind.mj(), name)
    }

    /// Start address of a joint's coordinates in `qpos` and `qvel`.
    pub fn joint_addr(&self, joint: usize) -> (usize, usize) {
        (
            self.inner.jnt_qposadr()[joint] as usize,
            self.inner.jnt_dofadr()[joint] as usize,
        )
    }
}

/// Shape of one geom, in its own frame (MuJoCo's conventions: sizes are half-extents, and
/// capsules and cylinders run along z).
#[derive(Debug, Clone, PartialEq)]
pub enum GeomShape {
    /// A plane with half-extents in x and y (0 means infinite).
    Plane {
        /// Half-extents in x and y.
        half: [f64; 2],
    },
    /// A sphere.
    Sphere {
        /// Radius.
        radius: f64,
    },
    /// A capsule along z.
    Capsule {
        /// Radius of the caps.
        radius: f64,
        /// Half-length of the cylindrical part.
        half_length: f64,
    },
    /// An ellipsoid.
    Ellipsoid {
        /// Semi-axes.
        radii: [f64; 3],
    },
    /// A cylinder along z.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Half of the length.
        half_length: f64,
    },
    /// A box.
    Box {
        /// Half-extents.
        half: [f64; 3],
    },
    /// A triangle mesh: a mesh asset as compiled into the model, or a height field's top
    /// surface.
    Mesh {
        /// Vertex positions in the geom frame.
        vertices: Vec<[f32; 3]>,
        /// Vertex indices of each triangle.
        triangles: Vec<[u32; 3]>,
    },
    /// An SDF, or a height field of fewer than 2 × 2 samples, which gruppo does not draw.
    Other,
}

/// One geom of a model: its body, its pose in that body's frame, shape and colour.
#[derive(Debug, Clone, PartialEq)]
pub struct Geom {
    /// Name, or `geom_<id>` if unnamed.
    pub name: String,
    /// Index of the body it is attached to.
    pub body: usize,
    /// Position in the body frame.
    pub pos: [f64; 3],
    /// Orientation in the body frame, (w, x, y, z).
    pub quat: [f64; 4],
    /// Shape and size.
    pub shape: GeomShape,
    /// Colour: the material's when the geom has one, else the geom's own.
    pub rgba: [f32; 4],
}

impl Model {
    /// Every geom of the model, in id order.
    pub fn geoms(&self) -> Vec<Geom> {
        let m = &self.inner;
        let n = m.ffi().ngeom as usize;
        let (types, sizes, bodies) = (m.geom_type(), m.geom_size(), m.geom_bodyid());
        let (dataid, matid, mat_rgba) = (m.geom_dataid(), m.geom_matid(), m.mat_rgba());
        (0..n)
            .map(|g| {
                let s = sizes[g];
                let shape = match types[g] {
                    MjtGeomBase::mjGEOM_PLANE => GeomShape::Plane { half: [s[0], s[1]] },
                    MjtGeomBase::mjGEOM_SPHERE => GeomShape::Sphere { radius: s[0] },
                    MjtGeomBase::mjGEOM_CAPSULE => GeomShape::Capsule {
                        radius: s[0],
                        half_length: s[1],
                    },
                    MjtGeomBase::mjGEOM_ELLIPSOID => GeomShape::Ellipsoid { radii: s },
                    MjtGeomBase::mjGEOM_CYLINDER => GeomShape::Cylinder {
                        radius: s[0],
                        half_length: s[1],
                    },
                    MjtGeomBase::mjGEOM_BOX => GeomShape::Box { half: s },
                    MjtGeomBase::mjGEOM_MESH if dataid[g] >= 0 => self.mesh(dataid[g] as usize),
                    MjtGeomBase::mjGEOM_HFIELD if dataid[g] >= 0 => {
                        self.height_field(dataid[g] as usize)
                    }
                    _ => GeomShape::Other,
                };
                let rgba = match usize::try_from(matid[g]) {
                    Ok(mat) => mat_rgba[mat],
                    Err(_) => m.geom_rgba()[g],
                };
                let name = match m.id_to_name(MjtObjBase::mjOBJ_GEOM, g) {
                    Some(s) if !s.is_empty() => s.to_string(),
                    _ => format!("geom_{g}"),
                };
                Geom {
                    name,
                    body: bodies[g] as usize,
                    pos: m.geom_pos()[g],
                    quat: m.geom_quat()[g],
                    shape,
                    rgba,
                }
            })
            .collect()
    }

    fn mesh(&self, id: usize) -> GeomShape {
        let m = &self.inner;
        let (v0, nv) = (m.mesh_vertadr()[id] as usize, m.mesh_vertnum()[id] as usize);
        let (f0, nf) = (m.mesh_faceadr()[id] as usize, m.mesh_facenum()[id] as usize);
        GeomShape::Mesh {
            vertices: m.mesh_vert()[v0..v0 + nv].to_vec(),
            // Face indices are relative to the mesh's first vertex and never negative.
            triangles: m.mesh_face()[f0..f0 + nf]
                .iter()
                .map(|f| f.map(|i| i as u32))
                .collect(),
        }
    }

    /// A height field's top surface as a triangle mesh (its base is not drawn). MuJoCo
    /// puts sample (row r, column c) at x = (2c/(ncol−1) − 1)·size_x, y = (2r/(nrow−1) − 1)
    /// ·size_y, z = elevation·size_z, with elevations normalized to [0, 1] at compile time.
    fn height_field(&self, id: usize) -> GeomShape {
        let m = &self.inner;
        let (rows, cols) = (m.hfield_nrow()[id] as usize, m.hfield_ncol()[id] as usize);
        if rows < 2 || cols < 2 || u32::try_from(rows * cols).is_err() {
            return GeomShape::Other;
        }
        let (adr, size) = (m.hfield_adr()[id] as usize, m.hfield_size()[id]);
        let heights = &m.hfield_data()[adr..adr + rows * cols];
        let at =
            |i: usize, n: usize, half: f64| (half * (2.0 * i as f64 / (n - 1) as f64 - 1.0)) as f32;
        let vertices = (0..rows)
            .flat_map(|r| {
                (0..cols).map(move |c| {
                    let z = f64::from(heights[r * cols + c]) * size[2];
                    [at(c, cols, size[0]), at(r, rows, size[1]), z as f32]
                })
            })
            .collect();
        let cols32 = cols as u32;
        // Two triangles per grid cell, counter-clockwise seen from above.
        let triangles = (0..rows as u32 - 1)
            .flat_map(|r| (0..cols32 - 1).map(move |c| r * cols32 + c))
            .flat_map(|i| [[i, i + 1, i + cols32 + 1], [i, i + cols32 + 1, i + cols32]])
            .collect();
        GeomShape::Mesh {
            vertices,
            triangles,
        }
    }
}

/// Kind of joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// 6-DoF free joint (7 qpos: position and quaternion).
    Free,
    /// 3-DoF ball joint (4 qpos: quaternion).
    Ball,
    /// 1-DoF translation.
    Slide,
    /// 1-DoF rotation.
    Hinge,
}

impl Model {
    /// Kind of joint `j`.
    pub fn joint_kind(&self, j: usize) -> JointKind {
        match self.inner.jnt_type()[j] {
            MjtJoint::mjJNT_FREE => JointKind::Free,
            MjtJoint::mjJNT_BALL => JointKind::Ball,
            MjtJoint::mjJNT_SLIDE => JointKind::Slide,
            MjtJoint::mjJNT_HINGE => JointKind::Hinge,
        }
    }

    /// Body that joint `j` moves.
    pub fn joint_body(&self, j: usize) -> usize {
        self.inner.jnt_bodyid()[j] as usize
    }

    /// The floating base: the body of the first free joint and that joint's qvel address
    /// (its world-frame linear velocity, then its angular one), if the model has one.
    pub fn free_base(&self) -> Option<(usize, usize)> {
        let j = (0..self.njnt()).find(|&j| self.joint_kind(j) == JointKind::Free)?;
        Some((self.joint_body(j), self.joint_addr(j).1))
    }

    /// Name of body `b` (`body_<b>` when it has none).
    pub fn body_name(&self, b: usize) -> String {
        self.object_name(ObjKind::Body.mj(), "body", b)
    }

    /// The first actuator whose force is not affine in its control, length and velocity
    /// (a muscle or a user-defined gain or bias), which [`Sim::set_physics`] cannot scale.
    pub fn first_unscalable_actuator(&self) -> Option<String> {
        let gains = self.inner.actuator_gaintype();
        let biases = self.inner.actuator_biastype();
        let affine = |g: MjtGain, b: MjtBias| {
            matches!(g, MjtGain::mjGAIN_FIXED | MjtGain::mjGAIN_AFFINE)
                && matches!(b, MjtBias::mjBIAS_NONE | MjtBias::mjBIAS_AFFINE)
        };
        let a = (0..self.nu()).find(|&a| !affine(gains[a], biases[a]))?;
        Some(self.object_name(ObjKind::Actuator.mj(), "actuator", a))
    }

    /// Address and width of a named sensor in `sensordata`.
    pub fn sensor(&self, name: &str) -> Option<(usize, usize)> {
        let id = self.id(ObjKind::Sensor, name)?;
        Some((
            self.inner.sensor_adr()[id] as usize,
            self.inner.sensor_dim()[id] as usize,
        ))
    }

    /// Number of keyframes.
    pub fn nkey(&self) -> usize {
        self.inner.ffi().nkey as usize
    }

    /// Total mass of the bodies, in kg.
    pub fn total_mass(&self) -> f64 {
        self.body_mass().iter().sum()
    }

    /// sha256 (hex) of the compiled model: every number, name and mesh vertex MuJoCo
    /// simulates, as its binary MJB form holds them, less the asset file paths. So a model
    /// moved with its meshes keeps its digest, and one that compiles to other numbers (a
    /// changed mesh, converter or MuJoCo) gets another, whatever its source text.
    pub fn compiled_sha256(&self) -> String {
        let mut copy = (*self.inner).clone();
        // SAFETY: the copy is this function's own. Its path buffer is dropped from what MJB
        // writes (npaths 0) and the assets' offsets into it are cleared; MuJoCo frees a model
        // by its one allocation, which these fields do not describe.
        unsafe {
            let m = copy.ffi_mut();
            for (adr, n) in [
                (m.mesh_pathadr, m.nmesh),
                (m.skin_pathadr, m.nskin),
                (m.hfield_pathadr, m.nhfield),
                (m.tex_pathadr, m.ntex),
            ] {
                if !adr.is_null() && n > 0 {
                    std::slice::from_raw_parts_mut(adr, n as usize).fill(-1);
                }
            }
            m.npaths = 0;
        }
        let mut buffer = vec![0u8; copy.size()];
        match copy.save_to_buffer(&mut buffer) {
            Ok(()) => sha256_hex(&buffer),
            // The buffer is sized by MuJoCo itself, so this cannot happen; no digest then.
            Err(_) => String::new(),
        }
    }

    /// `qpos` of keyframe `k`, if the model has it.
    pub fn key_qpos(&self, k: usize) -> Option<&[f64]> {
        let nq = self.nq();
        self.inner.key_qpos().get(k * nq..(k + 1) * nq)
    }

    /// The geoms a robot can stand on: fixed to the world (welded to it, not mocap) and
    /// colliding, by their contact bits or an explicit `<pair>`, in id order.
    pub fn ground_geoms(&self) -> Vec<usize> {
        let m = &self.inner;
        let (bodies, weld) = (m.geom_bodyid(), m.body_weldid());
        let (contype, conaffinity) = (m.geom_contype(), m.geom_conaffinity());
        let paired: std::collections::HashSet<i32> = m
            .pair_geom1()
            .iter()
            .chain(m.pair_geom2())
            .copied()
            .collect();
        (0..m.ffi().ngeom as usize)
            .filter(|&g| {
                weld[bodies[g] as usize] == 0
                    && ((contype[g] | conaffinity[g]) != 0 || paired.contains(&(g as i32)))
            })
            .collect()
    }
}

/// The `mjtState` components that determine the future of a simulation exactly.
const STATE_SPEC: u32 = MjtState::mjSTATE_INTEGRATION as u32;

/// One simulation: an `MjData` bound to a shared model.
pub struct Sim {
    data: MjData<Arc<MjModel>>,
    model: Model,
    /// The integration state before the last substep of the last [`Sim::step_replayable`],
    /// while nothing else has changed the state since (else empty).
    before_last: Vec<f64>,
    /// Values in one integration state of this model (`mj_stateSize`), asked once.
    state_len: usize,
    /// Whether `data` runs a copy of the model with changed physics ([`Sim::set_physics`])
    /// rather than the shared one.
    own_physics: bool,
}

/// A contact of the ground with a body, as [`Sim::ground_contacts`] finds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundContact {
    /// The body the ground pushes.
    pub body: usize,
    /// Contact point, world frame (midway between the two surfaces).
    pub pos: [f64; 3],
    /// Force of the ground on the body, world frame, N.
    pub force: [f64; 3],
}

/// The full integration state of a simulation and its sensor readings, for exact snapshot
/// and restore.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SimState(pub Vec<f64>);

impl Sim {
    /// A new simulation at the model's initial state.
    pub fn new(model: &Model) -> Result<Self> {
        let data = MjData::try_new(model.inner.clone())
            .map_err(|e| anyhow::anyhow!("MuJoCo could not allocate data: {e}"))?;
        Ok(Self {
            data,
            model: model.clone(),
            before_last: Vec::new(),
            state_len: model.inner.state_size(STATE_SPEC),
            own_physics: false,
        })
    }

    /// Runs the model with every contact's sliding friction times `friction_scale`,
    /// `added_mass` kg on `body` (its inertia kept) and every actuator's force times
    /// `motor_strength` (its gain and bias parameters scaled; the force range is kept), from
    /// the nominal values each time, so that an env can draw new physics per episode.
    /// Nominal values go back to the shared model; other values use this simulation's own
    /// copy, made once. [`Sim::model`] stays the nominal model.
    pub fn set_physics(
        &mut self,
        friction_scale: f64,
        (body, added_mass): (usize, f64),
        motor_strength: f64,
    ) {
        let nominal = friction_scale == 1.0 && added_mass == 0.0 && motor_strength == 1.0;
        if nominal && !self.own_physics {
            return;
        }
        let base = &self.model.inner;
        // SAFETY (both swaps): the models are the shared one and copies of it with only
        // friction and mass values changed, so every size and index table is equal.
        let mut own = unsafe { self.data.swap_model_unchecked(base.clone()) };
        self.own_physics = !nominal;
        if nominal {
            return;
        }
        // The copy `data` held is shared with nothing, so this edits it in place.
        let m = Arc::make_mut(&mut own);
        for (f, b) in m.geom_friction_mut().iter_mut().zip(base.geom_friction()) {
            f[0] = b[0] * friction_scale;
        }
        for (f, b) in m.pair_friction_mut().iter_mut().zip(base.pair_friction()) {
            f[0] = b[0] * friction_scale;
            f[1] = b[1] * friction_scale;
        }
        m.body_mass_mut().copy_from_slice(base.body_mass());
        m.body_mass_mut()[body] += added_mass;
        // force = gain · ctrl + bias(length, velocity): scaling the parameters of both
        // scales a motor's torque and a servo's whole PD force alike, as legged robots'
        // motor-strength randomisation does. Affine gains and biases use the first three.
        // SAFETY: only values change; the gain types stay (Env checks they are affine).
        let gains = unsafe { m.actuator_gainprm_mut() };
        for (g, b) in gains.iter_mut().zip(base.actuator_gainprm()) {
            for i in 0..3 {
                g[i] = b[i] * motor_strength;
            }
        }
        for (g, b) in m
            .actuator_biasprm_mut()
            .iter_mut()
            .zip(base.actuator_biasprm())
        {
            for i in 0..3 {
                g[i] = b[i] * motor_strength;
            }
        }
        // The constants the compiler derived from the masses (subtree masses, the inverse
        // weights the constraint solver scales its softness by) follow the new mass.
        if let Ok(mut scratch) = MjData::try_new(&mut *m) {
            scratch.set_const();
        }
        unsafe { self.data.swap_model_unchecked(own) };
    }

    /// The mass of each body as this simulation runs it (see [`Sim::set_physics`]).
    pub fn body_mass(&self) -> &[f64] {
        self.data.model().body_mass()
    }

    /// Each geom's (sliding, torsional, rolling) friction as this simulation runs it.
    pub fn geom_friction(&self) -> &[[f64; 3]] {
        self.data.model().geom_friction()
    }

    /// The model this simulation runs.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Resets to `qpos0`, zero velocity and zero time.
    pub fn reset(&mut self) {
        self.before_last.clear();
        self.data.reset();
    }

    /// Recomputes derived quantities (positions, sensors) after writing the state.
    pub fn forward(&mut self) {
        self.before_last.clear();
        self.data.forward();
    }

    /// Advances the physics by `n` timesteps with the current controls.
    pub fn step(&mut self, n: usize) {
        self.before_last.clear();
        for _ in 0..n {
            self.data.step();
        }
    }

    /// [`Sim::step`], keeping the state before the last timestep for
    /// [`Sim::before_last_step`].
    pub fn step_replayable(&mut self, n: usize) {
        for i in 0..n {
            if i + 1 == n {
                self.before_last.resize(self.state_len, 0.0);
                self.data.read_state_into(STATE_SPEC, &mut self.before_last);
            }
            self.data.step();
        }
    }

    /// The state before the last timestep of the last [`Sim::step_replayable`], if nothing
    /// has reset, stepped or recomputed the simulation since.
    ///
    /// After `mj_step` only the state is of the new time: forces, contacts, centres of mass
    /// and sensors are those computed before its integration. Replaying that timestep is
    /// the only way to get them back exactly, since recomputing them from the state
    /// (`mj_forward`) gives those of the new time.
    pub fn before_last_step(&self) -> Option<SimState> {
        (!self.before_last.is_empty()).then(|| SimState(self.before_last.clone()))
    }

    /// Sets a state taken by [`Sim::before_last_step`] and runs that timestep again.
    pub fn replay_last_step(&mut self, before: &SimState) -> Result<()> {
        self.set_integration_state(&before.0)?;
        self.step_replayable(1);
        Ok(())
    }

    /// Whether the integration state equals the one in `state` (sensors aside), bit for bit.
    pub fn state_equals(&self, state: &SimState) -> bool {
        let mut now = vec![0.0; self.state_len];
        self.data.read_state_into(STATE_SPEC, &mut now);
        state.0.len() >= now.len()
            && now
                .iter()
                .zip(&state.0)
                .all(|(a, b)| a.to_bits() == b.to_bits())
    }

    fn set_integration_state(&mut self, values: &[f64]) -> Result<()> {
        self.before_last.clear();
        self.data
            .set_state(values, STATE_SPEC)
            .map_err(|e| anyhow::anyhow!("restoring the simulation state failed: {e}"))
    }

    /// Generalized positions.
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }
    /// Generalized velocities.
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }
    /// Mutable generalized positions.
    pub fn qpos_mut(&mut self) -> &mut [f64] {
        self.data.qpos_mut()
    }
    /// Mutable generalized velocities.
    pub fn qvel_mut(&mut self) -> &mut [f64] {
        self.data.qvel_mut()
    }
    /// Actuator controls.
    pub fn ctrl(&self) -> &[f64] {
        self.data.ctrl()
    }
    /// Mutable actuator controls.
    pub fn ctrl_mut(&mut self) -> &mut [f64] {
        self.data.ctrl_mut()
    }
    /// Simulation time in seconds.
    pub fn time_s(&self) -> f64 {
        self.data.time()
    }

    /// How far straight down from `point` the first of `geoms` is, if one lies below it.
    /// Geom positions are those of the last forward pass or step.
    pub fn distance_down(&self, geoms: &[usize], point: [f64; 3]) -> Option<f64> {
        use mujoco_rs::mujoco_c::{mj_rayHfield, mj_rayMesh, mju_rayGeom};
        let (m, d) = (&self.model.inner, &self.data);
        let (types, sizes) = (m.geom_type(), m.geom_size());
        let (xpos, xmat) = (d.geom_xpos(), d.geom_xmat());
        let down = [0.0, 0.0, -1.0];
        let none = std::ptr::null_mut();
        let rbound = m.geom_rbound();
        geoms
            .iter()
            // A vertical ray misses a bounding sphere its x, y lie outside (planes have 0).
            .filter(|&&g| {
                let (dx, dy) = (point[0] - xpos[g][0], point[1] - xpos[g][1]);
                rbound[g] <= 0.0 || dx * dx + dy * dy <= rbound[g] * rbound[g]
            })
            .map(|&g| {
                let id = g as i32;
                // SAFETY: the model and data are alive and of one model, `g` is one of its
                // geoms, and these read them and the three points only.
                unsafe {
                    match types[g] {
                        MjtGeomBase::mjGEOM_HFIELD => {
                            mj_rayHfield(m.ffi(), d.ffi(), id, &point, &down, none)
                        }
                        MjtGeomBase::mjGEOM_MESH => {
                            mj_rayMesh(m.ffi(), d.ffi(), id, &point, &down, none)
                        }
                        t @ (MjtGeomBase::mjGEOM_PLANE
                        | MjtGeomBase::mjGEOM_SPHERE
                        | MjtGeomBase::mjGEOM_CAPSULE
                        | MjtGeomBase::mjGEOM_ELLIPSOID
                        | MjtGeomBase::mjGEOM_CYLINDER
                        | MjtGeomBase::mjGEOM_BOX) => mju_rayGeom(
                            &xpos[g], &xmat[g], &sizes[g], &point, &down, t as i32, none,
                        ),
                        // mju_rayGeom raises an error, which ends the process, on others (SDF).
                        _ => -1.0,
                    }
                }
            })
            .filter(|&x| x >= 0.0)
            .min_by(f64::total_cmp)
    }

    /// How many times MuJoCo has found a bad state (a non-finite or huge position, velocity
    /// or acceleration: its `mjWARN_BADQPOS`, `BADQVEL` and `BADQACC` counters) and reset the
    /// simulation itself.
    pub fn bad_state_count(&self) -> i32 {
        let w = self.data.warning();
        [
            MjtWarning::mjWARN_BADQPOS,
            MjtWarning::mjWARN_BADQVEL,
            MjtWarning::mjWARN_BADQACC,
        ]
        .iter()
        .map(|&k| w[k as usize].number)
        .sum()
    }
    /// Generalized accelerations of the last step, `[nv]`.
    pub fn qacc(&self) -> &[f64] {
        self.data.qacc()
    }
    /// Body centre-of-mass positions, `[nbody, 3]` flattened.
    pub fn xipos(&self) -> &[f64] {
        self.data.xipos().as_flattened()
    }
    /// Body frame positions, `[nbody, 3]` flattened.
    pub fn xpos(&self) -> &[f64] {
        self.data.xpos().as_flattened()
    }
    /// Body orientations as quaternions (w, x, y, z), `[nbody, 4]` flattened.
    pub fn xquat(&self) -> &[f64] {
        self.data.xquat().as_flattened()
    }
    /// Com-based body inertia and mass, `[nbody, 10]` flattened.
    pub fn cinert(&self) -> &[f64] {
        self.data.cinert().as_flattened()
    }
    /// Com-based body velocity (rot:lin), `[nbody, 6]` flattened.
    pub fn cvel(&self) -> &[f64] {
        self.data.cvel().as_flattened()
    }
    /// Actuator force in joint space, `[nv]`.
    pub fn qfrc_actuator(&self) -> &[f64] {
        self.data.qfrc_actuator()
    }
    /// Com-based external force on each body, `[nbody, 6]` flattened; valid after
    /// [`Sim::rne_post_constraint`].
    pub fn cfrc_ext(&self) -> &[f64] {
        self.data.cfrc_ext().as_flattened()
    }
    /// Appends to `out` each contact between one of the `ground` geoms and a geom of another
    /// body that carries force. `mj_step` finds contacts and solves their forces before it
    /// integrates, so after a step these are one timestep older than the state.
    pub fn ground_contacts(&self, ground: &[usize], out: &mut Vec<GroundContact>) {
        let body = self.model.inner.geom_bodyid();
        for (i, c) in self.data.contact().iter().enumerate() {
            // A flex's contacts name no geom (-1).
            if c.geom.iter().any(|&g| g < 0) {
                continue;
            }
            let [g0, g1] = c.geom.map(|g| g as usize);
            let on_second = match (ground.contains(&g0), ground.contains(&g1)) {
                (true, false) => true,
                (false, true) => false,
                _ => continue,
            };
            if c.efc_address < 0 {
                continue;
            }
            let Ok(f) = self.data.try_contact_force(i) else {
                continue;
            };
            // The contact frame's rows are the normal (from geom 0 to geom 1) and two
            // tangents; the force is the one geom 0 exerts on geom 1.
            let fr = &c.frame;
            let mut force: [f64; 3] =
                std::array::from_fn(|k| f[0] * fr[k] + f[1] * fr[3 + k] + f[2] * fr[6 + k]);
            let pushed = if on_second { g1 } else { g0 };
            if !on_second {
                force = force.map(|x| -x);
            }
            out.push(GroundContact {
                body: body[pushed] as usize,
                pos: c.pos,
                force,
            });
        }
    }

    /// Sensor readings, `[nsensordata]`.
    pub fn sensordata(&self) -> &[f64] {
        self.data.sensordata()
    }
    /// Computes `cacc`, `cfrc_int` and `cfrc_ext` (contact forces per body), as Gymnasium does
    /// after every step.
    pub fn rne_post_constraint(&mut self) {
        self.data.rne_post_constraint();
    }

    /// Copies out the full integration state.
    pub fn snapshot(&self) -> SimState {
        let mut buf = vec![0.0; self.state_len];
        self.data.read_state_into(STATE_SPEC, &mut buf);
        // The sensors as the last step left them: `mj_step` evaluates them before its final
        // integration, so recomputing them from the restored state would read one substep
        // ahead, and a resumed run would see other IMU values than an uninterrupted one.
        buf.extend_from_slice(self.data.sensordata());
        SimState(buf)
    }

    /// Restores a state taken by [`Sim::snapshot`] on the same model.
    pub fn restore(&mut self, state: &SimState) -> Result<()> {
        let need = self.state_len;
        let sensors = self.data.sensordata().len();
        // Snapshots written before the sensors were kept hold the integration state alone.
        if state.0.len() != need && state.0.len() != need + sensors {
            return Err(input_error(format!(
                "simulation state has {} values, the model needs {} ({need} without sensors)",
                state.0.len(),
                need + sensors
            )));
        }
        self.set_integration_state(&state.0[..need])?;
        self.data.forward();
        if state.0.len() == need + sensors {
            self.data.sensordata_mut().copy_from_slice(&state.0[need..]);
        }
        Ok(())
    }
}

/// MuJoCo's whole message, on one line, for a load of `path` that failed with `e`. mujoco-rs
/// keeps only the first 99 characters, which cut off the element and line the message names
/// (`Element name 'tip', id 3, lin`), so a failed load is run again with room for 1,000.
fn load_error(path: &str, vfs: Option<&mujoco_rs::wrappers::MjVfs>, e: &MjModelError) -> String {
    let short = one_line(&e.to_string());
    let MjModelError::LoadFailed(first) = e else {
        return short;
    };
    let Ok(c_path) = std::ffi::CString::new(path) else {
        return short;
    };
    let mut buf: Vec<std::ffi::c_char> = vec![0; 1000];
    let vfs = vfs.map_or(std::ptr::null(), |v| v.ffi() as *const _);
    // SAFETY: a NUL-terminated path, a VFS that outlives the call (or none), and a zeroed
    // buffer whose length is passed; MuJoCo NUL-terminates what it writes there.
    let model = unsafe {
        mujoco_rs::mujoco_c::mj_loadXML(c_path.as_ptr(), vfs, buf.as_mut_ptr(), buf.len() as i32)
    };
    if !model.is_null() {
        // SAFETY: a model MuJoCo just allocated and nothing else holds.
        unsafe { mujoco_rs::mujoco_c::mj_deleteModel(model) };
        return short;
    }
    // SAFETY: as above, the buffer holds a NUL-terminated string.
    let full = unsafe { std::ffi::CStr::from_ptr(buf.as_ptr()) }.to_string_lossy();
    if full.len() > first.len() {
        short.replacen(&one_line(first), &one_line(&full), 1)
    } else {
        short
    }
}

/// The name of the first mesh asset of a conversion that does not compile on its own (in a
/// model of one static geom), for a failed load whose message names no mesh: MuJoCo's OBJ
/// reader says `mesh_facenormal normal index out of bounds` and not of which file.
fn failing_mesh(conv: &crate::urdf::Conversion) -> Option<String> {
    conv.mjcf
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("<mesh name=\""))
        .find_map(|asset| {
            let name = asset["<mesh name=\"".len()..].split('"').next()?;
            let alone = format!(
                "<mujoco><asset>{asset}</asset><worldbody><geom type=\"mesh\" mesh=\"{name}\"/>\
                 </worldbody></mujoco>"
            );
            Model::compile("mesh", &alone, &conv.files)
                .is_err()
                .then(|| crate::urdf::xml_unescape(name))
        })
}

/// What compiling a converted URDF changed in its MJCF ([`Model::compile_conversion_apart`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Repairs {
    /// Collision mesh assets given the inertia of their surface, their volume being too small.
    pub shelled: Vec<String>,
    /// Pairs of bodies touching in the start pose, whose collisions are excluded.
    pub excluded: Vec<(String, String)>,
}

impl Repairs {
    /// `mjcf` (the same conversion, with other mesh paths, say) with these repairs made.
    pub fn apply(&self, mjcf: &str) -> String {
        let shelled = self.shelled.iter().fold(mjcf.to_string(), |x, mesh| {
            crate::urdf::shell_inertia(&x, mesh).unwrap_or(x)
        });
        crate::urdf::exclude_contacts(&shelled, &self.excluded)
    }

    /// One line for each kind of repair made.
    pub fn notes(&self, source: &str) -> [Option<String>; 2] {
        let listed: Vec<String> = self.shelled.iter().map(|m| format!("'{m}'")).collect();
        let shelled = match listed.len() {
            0 => None,
            1 => Some(format!(
                "{source}: collision mesh {} encloses too small a volume for MuJoCo (is it \
                 inside out?), so it takes the inertia of its surface",
                listed[0]
            )),
            n => Some(format!(
                "{source}: {n} collision meshes enclose too small a volume for MuJoCo (are \
                 they inside out?), so they take the inertia of their surface: {}",
                listed.join(", ")
            )),
        };
        [shelled, start_contacts_note(source, &self.excluded)]
    }
}

/// The mesh MuJoCo's error names as enclosing too small a volume, if that is the error.
fn too_small_mesh(message: &str) -> Option<String> {
    let (_, rest) = message.split_once("mesh volume is too small: ")?;
    let (name, _) = rest.split_once(" . Try setting inertia to shell")?;
    Some(name.to_string())
}

/// One line naming the pairs of links whose collisions a conversion excludes, as
/// [`Model::compile_conversion_apart`] found them (`None` for none).
pub fn start_contacts_note(source: &str, pairs: &[(String, String)]) -> Option<String> {
    let listed: Vec<String> = pairs.iter().map(|(a, b)| format!("'{a}'-'{b}'")).collect();
    let (n, them) = match pairs.len() {
        0 => return None,
        1 => ("1 pair of links touches".to_string(), "its"),
        n => (format!("{n} pairs of links touch"), "their"),
    };
    Some(format!(
        "{source}: {n} in the start pose, so {them} collisions are excluded (as if \
         they were one piece): {}",
        listed.join(", ")
    ))
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}
