//! URDF → MJCF conversion (with `urdf-rs` and `nalgebra`), for robots MuJoCo's bare URDF
//! import would leave without actuators, floor or free base.
//!
//! What it does:
//! - every link becomes a body with its `<inertial>` (mass, origin, full inertia); on a
//!   robot with a free base MuJoCo's compiler then fuses each link fixed to its parent into
//!   the parent (`fusestatic`: its geoms, sites and inertia move there; a link that another
//!   element names stays), unless [`UrdfOptions::keep_fixed_links`]; a robot fixed to the
//!   world keeps every link as a body;
//!   a link without `<inertial>` weighs nothing (its collision geoms get `mass="0"`), unless
//!   nothing in its rigid piece has mass, where MuJoCo gives it its geometry's (one note); a
//!   link whose tensor is no rigid body's, in a rigid piece whose sum is one (a dummy root
//!   or sensor frame on a fixed joint), has its piece's inertia put on the piece's top link
//!   (`lump_inertials`); a `<mimic>` on a fixed joint is ignored, with one note; a
//!   massless link with no geometry between two 1-DoF joints (a 2- or 3-DoF hip built as a
//!   chain) is merged with the link below into one body holding both joints
//!   (`virtual_link_joint`), one note naming them;
//! - revolute → hinge with range, continuous → unlimited hinge, prismatic → slide, floating
//!   → free joint, planar → two slides and a hinge; axes, limits, `<dynamics>` damping and
//!   friction (as `frictionloss`) are kept;
//! - collision geometry (box, cylinder, sphere, capsule, mesh) collides; visual geometry is
//!   drawn only (no contacts, no mass), and its mesh assets take MuJoCo's shell inertia, so
//!   that a flat or open visual mesh (a decal) loads; mesh assets are named by their file, so
//!   MuJoCo's messages about one name it, and a mesh scale with a 0 is refused;
//! - `package://NAME/...` resolves against `--package-path NAME=DIR`, then any ancestor folder
//!   of the URDF named NAME, then a folder NAME in any of them (a sibling package, or a
//!   folder beside the URDF, as pybullet reads it), then the URDF's folder and its parent; relative paths resolve
//!   against the URDF's folder; the MJCF names each mesh by absolute path, or, with
//!   `mesh_paths_from` (what `gruppo convert` writes), by its path from the output's folder
//!   where the two share a folder below the root;
//! - a floating base (the root link) gets a free joint, placed so the robot starts just above
//!   a floor plane that is added (bounding spheres for primitives, the vertices of binary STL
//!   and OBJ collision meshes);
//! - a root link named `world`, with no mass or geometry, is the fixed world frame (ROS's and
//!   Gazebo's convention): a single floating joint from it makes its child the floating base
//!   as above, and otherwise the robot hangs from the world by the joints from it (a fixed
//!   joint fixes the base where its origin puts it);
//! - the names it adds (the free joint `root`, the geom `floor`) take a suffix where the robot
//!   uses them, and so do collision and visual names that repeat across links;
//! - a joint whose range excludes 0 (a knee that cannot straighten) starts at the end of its
//!   range nearest 0, and a `<mimic>` follower where its coupling puts it: a keyframe `home`
//!   holds that pose, with the base placed so the robot again starts just above the floor,
//!   and the quadruped task resets to it. At the zero pose the limit would throw the joint
//!   back into its range on the first step. A robot whose every range holds 0 gets no
//!   keyframe;
//! - every revolute, continuous and prismatic joint gets an actuator: by default a motor
//!   with `gear` = the URDF effort limit (the default effort, with one note, where it gives
//!   none) and ctrlrange ±1 (so actions are normalized torques), or a position servo (a PD controller: stiffness `kp`, and damping `kv` on the
//!   joint's velocity where it is > 0);
//! - except a `<mimic>` joint, which is coupled to its leader by a MuJoCo `<joint>` equality
//!   (q = multiplier · q_leader + offset) and has no actuator of its own;
//! - an IMU site on the base with `framequat`, `gyro` and `accelerometer` sensors
//!   (`imu_quat`, `imu_gyro`, `imu_accel`).
//!
//! What it refuses, naming the joint or link: a link or joint name given twice, an inertia
//! whose principal moments are not all positive or break A + B >= C (the latter is let
//! through with `balance_inertia`, for MuJoCo to set them to their mean), a link named
//! `world` that is not the root or has mass or geometry, a floating joint from any other
//! link, a mesh scale with a 0, a collision shape with a size of 0 (a visual one is skipped
//! with one warning line), a moving piece or floating base without mass or collision
//! geometry, an inverted joint range, a negative or non-finite effort,
//! damping, friction or mass, a zero axis, a spherical joint, a xacro file; and a NaN or
//! infinity in any pose, inertia, size or scale, naming the element.
//!
//! What it ignores, with one summary line: `<gazebo>`, `<transmission>`,
//! `<safety_controller>`, `<calibration>` and `<mujoco>` (compiler hints for MuJoCo's own
//! URDF import, which this conversion sets itself); joint velocity limits (MuJoCo actuators
//! have none); material textures. COLLADA (`.dae`) meshes, and STL files MuJoCo's reader
//! refuses (ASCII, or more than 200,000 triangles), are read by [`crate::collada`] and
//! [`crate::mesh`] and written into the MJCF as vertex and face lists. Visual meshes in
//! other formats (anything but STL, OBJ, MSH and COLLADA) are skipped, with one warning line
//! naming each file and its links.
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Result;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::error::input_error;

/// What is wrong with a joint's limit or dynamics numbers, if anything: URDF readers take
/// them as given, and MuJoCo would otherwise quietly drop an inverted range.
fn bad_joint_numbers(j: &urdf_rs::Joint) -> Option<String> {
    let l = &j.limit;
    let numbers = [("lower", l.lower), ("upper", l.upper), ("effort", l.effort)];
    if let Some((key, v)) = numbers.iter().find(|(_, v)| !v.is_finite()) {
        return Some(format!("limit {key} = {v}, expected a finite number"));
    }
    let ranged = matches!(
        j.joint_type,
        urdf_rs::JointType::Revolute | urdf_rs::JointType::Prismatic
    );
    if ranged && l.lower > l.upper {
        return Some(format!(
            "limit lower = {} is above upper = {}",
            l.lower, l.upper
        ));
    }
    if l.effort < 0.0 {
        return Some(format!("limit effort = {}, expected >= 0", l.effort));
    }
    let d = j.dynamics.as_ref()?;
    [("damping", d.damping), ("friction", d.friction)]
        .into_iter()
        .find(|&(_, v)| !(v.is_finite() && v >= 0.0))
        .map(|(key, v)| format!("dynamics {key} = {v}, expected a finite value >= 0"))
}

/// Why a link's `<inertia>` describes no rigid body, if it does not: MuJoCo refuses a tensor
/// whose principal moments are not all positive, or one of which exceeds the sum of the other
/// two (unless `balanced`, when it takes their mean). A massless link's tensor is not used.
/// A moment below 1e-15 is not positive for MuJoCo (`mjMINVAL`); sums within 1e-9 of the
/// triangle's boundary are left for MuJoCo's own check.
fn unphysical_inertia(link: &urdf_rs::Link, balanced: bool) -> Option<String> {
    if link.inertial.mass.value <= 0.0 {
        return None;
    }
    unphysical_tensor(&inertia_tensor(&link.inertial.inertia), balanced)
}

/// A URDF `<inertia>` as a symmetric matrix.
fn inertia_tensor(i: &urdf_rs::Inertia) -> nalgebra::Matrix3<f64> {
    nalgebra::Matrix3::new(
        i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
    )
}

/// [`unphysical_inertia`] of a tensor.
fn unphysical_tensor(tensor: &nalgebra::Matrix3<f64>, balanced: bool) -> Option<String> {
    let mut m: Vec<f64> = tensor.symmetric_eigenvalues().iter().copied().collect();
    m.sort_by(f64::total_cmp);
    // Four significant digits, printed as plainly as Rust prints the rounded value.
    let sig4 = |x: f64| format!("{:.3e}", x).parse::<f64>().unwrap_or(x).to_string();
    let moments = format!("{}, {}, {}", sig4(m[0]), sig4(m[1]), sig4(m[2]));
    // A zero moment (pybullet's 1,000 random objects have `izz="0"`) reached MuJoCo, whose
    // message spoke of its own `fullinertia`.
    if m[0] < 1e-15 {
        return Some(format!(
            "<inertia> has principal moments {moments}; expected all of them positive"
        ));
    }
    if !balanced && m[0] + m[1] < m[2] * (1.0 - 1e-9) {
        return Some(format!(
            "<inertia> has principal moments {moments}, and no rigid body has one above the \
             sum of the other two; correct it in the URDF, or convert with --balance-inertia \
             (the config key urdf_balance_inertia = true for train, bench, rollout, eval and \
             replay; MuJoCo then gives the link the mean of the three)"
        ));
    }
    None
}

/// What is wrong with a joint's `<mimic>`, if anything: it must follow another 1-DoF joint,
/// by finite numbers, and be a 1-DoF joint itself.
fn bad_mimic(j: &urdf_rs::Joint, joints: &HashMap<&str, &urdf_rs::Joint>) -> Option<String> {
    use urdf_rs::JointType as T;
    let m = j.mimic.as_ref()?;
    let one_dof = |t: &T| matches!(t, T::Revolute | T::Continuous | T::Prismatic);
    if j.joint_type == T::Fixed {
        // A reduced model's fixed gripper keeps its <mimic> (Talos): nothing to couple.
        return None;
    }
    if !one_dof(&j.joint_type) {
        return Some("on a joint that is not revolute, continuous or prismatic".into());
    }
    if m.joint == j.name {
        return Some("names the joint itself".into());
    }
    let Some(leader) = joints.get(m.joint.as_str()) else {
        return Some(format!("names joint '{}', which does not exist", m.joint));
    };
    if !one_dof(&leader.joint_type) {
        return Some(format!(
            "follows joint '{}', which is not revolute, continuous or prismatic",
            m.joint
        ));
    }
    for (key, v) in [("multiplier", m.multiplier), ("offset", m.offset)] {
        if v.is_some_and(|v| !v.is_finite()) {
            return Some(format!("{key} is {}; expected a finite number", v?));
        }
    }
    None
}

/// Actuator family for the converted joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ActuatorKind {
    /// Torque motor, `gear` = effort limit, ctrlrange ±1.
    Motor,
    /// Position servo (a PD controller) with this stiffness and damping; ctrlrange = the joint
    /// range, force limited to the effort limit.
    Position {
        /// Proportional gain.
        kp: f64,
        /// Derivative gain on the joint's velocity (0: none).
        kv: f64,
    },
}

impl ActuatorKind {
    /// The actuator `kind` names, with these servo gains (unused by motors).
    pub fn new(kind: crate::config::UrdfActuator, kp: f64, kv: f64) -> Self {
        match kind {
            crate::config::UrdfActuator::Motor => Self::Motor,
            crate::config::UrdfActuator::Position => Self::Position { kp, kv },
        }
    }
}

/// Conversion options (all have defaults).
#[derive(Debug, Clone)]
pub struct UrdfOptions {
    /// `NAME=DIR` pairs for `package://NAME/...` paths.
    pub package_paths: Vec<(String, PathBuf)>,
    /// Actuator for every revolute, continuous and prismatic joint.
    pub actuator: ActuatorKind,
    /// Effort limit used when the URDF gives none (or 0).
    pub default_effort: f64,
    /// Print what the conversion ignored when the model loads (off for built-in robots,
    /// whose notes say nothing about the user's files).
    pub show_notes: bool,
    /// Files compiled into the binary, named by their path from the URDF's folder (what a
    /// relative filename or the part of `package://NAME/...` after NAME gives). They are
    /// found before the disk, so a built-in robot does not need the source tree.
    pub embedded: &'static [(&'static str, &'static [u8])],
    /// The folder the MJCF will be written to: mesh files on disk that share a folder below
    /// the root with it are then named by their path from there, so the MJCF and its meshes
    /// can move together (a package in a repository, say). `None` names them by absolute
    /// path, which is what a model compiled in memory needs.
    pub mesh_paths_from: Option<PathBuf>,
    /// Let MuJoCo replace an inertia that no rigid body has (principal moments breaking
    /// A + B >= C, as CAD exports' rounding leaves them) by the mean of its moments.
    pub balance_inertia: bool,
    /// Keep each link fixed to its parent as a body of its own. By default, on a robot with
    /// a free base, MuJoCo's compiler fuses such links into their parents (`fusestatic`), as
    /// its own URDF import does: the same kinematics and dynamics in fewer bodies, which
    /// steps faster. A robot fixed to the world keeps them all.
    pub keep_fixed_links: bool,
}

impl Default for UrdfOptions {
    fn default() -> Self {
        Self {
            package_paths: Vec::new(),
            actuator: ActuatorKind::Motor,
            default_effort: 1.0,
            show_notes: true,
            embedded: &[],
            mesh_paths_from: None,
            balance_inertia: false,
            keep_fixed_links: false,
        }
    }
}

/// A converted model.
#[derive(Debug, Clone)]
pub struct Conversion {
    /// The MJCF text.
    pub mjcf: String,
    /// Warnings (skipped visual meshes) and the summary of ignored elements.
    pub notes: Vec<String>,
    /// The embedded files the MJCF names, by the name it uses for them.
    pub files: Vec<(&'static str, &'static [u8])>,
}

/// `mjcf`, a converted model, with the collisions between each pair of bodies in `pairs`
/// (by name) excluded.
pub fn exclude_contacts(mjcf: &str, pairs: &[(String, String)]) -> String {
    let Some(end) = mjcf.rfind("</mujoco>").filter(|_| !pairs.is_empty()) else {
        return mjcf.to_string();
    };
    let mut x = mjcf[..end].to_string();
    x.push_str("  <contact>\n");
    for (a, b) in pairs {
        let (a, b) = (xml_escape(a), xml_escape(b));
        x.push_str(&format!("    <exclude body1=\"{a}\" body2=\"{b}\"/>\n"));
    }
    x.push_str("  </contact>\n");
    x.push_str(&mjcf[end..]);
    x
}

/// A mesh file's triangles where gruppo reads it (`None` where MuJoCo does), or why it could
/// not be read.
type MeshRead = std::result::Result<Option<std::rc::Rc<crate::mesh::TriangleMesh>>, String>;

/// `mjcf`, a converted model, with mesh asset `mesh` (by name) given the inertia of its
/// surface instead of its volume; `None` if it has no such asset without an `inertia`.
pub fn shell_inertia(mjcf: &str, mesh: &str) -> Option<String> {
    let head = format!("    <mesh name=\"{}\" ", xml_escape(mesh));
    let start = mjcf.find(&head)?;
    let end = start + mjcf[start..].find("/>")?;
    if mjcf[start..end].contains(" inertia=") {
        return None;
    }
    Some(format!(
        "{} inertia=\"shell\"{}",
        &mjcf[..end],
        &mjcf[end..]
    ))
}

/// A mesh file that a URDF names.
enum MeshFile {
    Disk(PathBuf),
    Embedded(&'static str, &'static [u8]),
}

/// Deepest link chain converted (a legged robot has under 10 levels, a long arm under 50):
/// MuJoCo's XML reader stops at 500 levels of nesting, with an error that names no link.
const MAX_DEPTH: usize = 400;

const JOINT_TYPES: [&str; 7] = [
    "revolute",
    "continuous",
    "prismatic",
    "fixed",
    "floating",
    "planar",
    "spherical",
];
const IGNORED: [&str; 5] = [
    "gazebo",
    "transmission",
    "safety_controller",
    "calibration",
    "mujoco",
];

/// Converts a URDF file.
pub fn convert_file(path: &Path, opts: &UrdfOptions) -> Result<Conversion> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| input_error(format!("{}: cannot read: {e}", path.display())))?;
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let dir = if dir.as_os_str().is_empty() {
        PathBuf::from(".")
    } else {
        dir
    };
    convert_str(&text, &dir, &path.display().to_string(), opts)
}

/// Whether XML text is a URDF: its root element is `<robot>` (MuJoCo's loader would import
/// it bare, without actuators, floor or free base).
pub fn is_urdf(text: &str) -> bool {
    let mut rest = strip_comments(text.trim_start_matches('\u{feff}'));
    loop {
        let t = rest.trim_start();
        // The XML declaration and other processing instructions, and a DOCTYPE.
        if t.starts_with("<?") || t.starts_with("<!") {
            match t.find('>') {
                Some(end) => rest = t[end + 1..].to_string(),
                None => return false,
            }
            continue;
        }
        let name = t.strip_prefix('<').unwrap_or("");
        let end = name
            .find(|c: char| c.is_whitespace() || c == '>' || c == '/')
            .unwrap_or(name.len());
        return &name[..end] == "robot";
    }
}

/// Attribute value of `name` inside one XML start tag.
fn attr<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    for quote in ['"', '\''] {
        let pat = format!("{name}={quote}");
        if let Some(i) = tag
            .find(&pat)
            .filter(|&i| i == 0 || tag.as_bytes()[i - 1].is_ascii_whitespace())
        {
            let rest = &tag[i + pat.len()..];
            return rest.find(quote).map(|j| &rest[..j]);
        }
    }
    None
}

/// urdf-rs's message on one line, without serde's `custom: ` and the XML reader's namespace
/// table, which it prints whole with a misplaced element (`StartElement(material, {"": "",
/// "xacro": ...})`).
fn urdf_message(e: &urdf_rs::UrdfError) -> String {
    let msg = e.to_string().replace('\n', " ");
    let mut out = String::with_capacity(msg.len());
    let mut depth = 0usize;
    for c in msg.chars() {
        match c {
            '{' if out.ends_with(", ") => depth += 1,
            '{' if depth > 0 => depth += 1,
            '}' if depth > 0 => depth -= 1,
            _ if depth == 0 => out.push(c),
            _ => {}
        }
    }
    // serde's prefix for a message of urdf-rs's own.
    let out = out.replace(", ,", ",");
    out.strip_prefix("custom: ").unwrap_or(&out).to_string()
}

/// urdf-rs's message for the first `<link>` or `<joint>` that it cannot read on its own,
/// prefixed by the element's name: its messages name no element (`Wrong vector element
/// count, expected 3 found 4 for [-3.14159 1.57079 0 0]`). A `<joint>` without a type is
/// a transmission's and is not tried.
fn invalid_element(text: &str) -> Option<String> {
    for kind in ["link", "joint"] {
        let open = format!("<{kind}");
        let close = format!("</{kind}>");
        let mut rest = text;
        while let Some(i) = rest.find(&open) {
            let from = &rest[i..];
            let head_end = from.find('>')? + 1;
            let head = &from[..head_end];
            let whole = match (head.ends_with("/>"), from.find(&close)) {
                (true, _) => head,
                (false, Some(j)) => &from[..j + close.len()],
                (false, None) => from,
            };
            rest = &from[head_end..];
            if !head[open.len()..].starts_with(|c: char| c.is_whitespace() || c == '>') {
                continue;
            }
            let name = attr(head, "name").unwrap_or("");
            if kind == "joint" && attr(head, "type").is_none() {
                continue;
            }
            let alone = format!("<robot name=\"r\">{whole}</robot>");
            if let Err(e) = urdf_rs::read_from_string(&alone) {
                return Some(format!("{kind} '{name}': {}", urdf_message(&e)));
            }
        }
    }
    None
}

/// Start tags `<name ...>` in document order.
fn start_tags<'a>(text: &'a str, name: &str) -> Vec<&'a str> {
    let open = format!("<{name}");
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find(&open) {
        let after = &rest[i + open.len()..];
        if after.starts_with(|c: char| c.is_whitespace() || c == '>' || c == '/') {
            let end = after.find('>').unwrap_or(after.len());
            out.push(&after[..end]);
        }
        rest = after;
    }
    out
}

/// The first NaN or infinity in a numeric URDF attribute, as a message naming the element
/// and attribute: urdf-rs parses them as numbers, and MuJoCo only warns about a NaN.
fn non_finite_number(text: &str) -> Option<String> {
    const ELEMENTS: [(&str, &[&str]); 10] = [
        ("origin", &["xyz", "rpy"]),
        ("axis", &["xyz"]),
        ("mass", &["value"]),
        ("inertia", &["ixx", "ixy", "ixz", "iyy", "iyz", "izz"]),
        ("box", &["size"]),
        ("cylinder", &["radius", "length"]),
        ("sphere", &["radius"]),
        ("capsule", &["radius", "length"]),
        ("mesh", &["scale"]),
        ("color", &["rgba"]),
    ];
    for (element, attrs) in ELEMENTS {
        for tag in start_tags(text, element) {
            for &a in attrs {
                let Some(v) = attr(tag, a) else { continue };
                let bad = v
                    .split_whitespace()
                    .find(|t| t.parse::<f64>().is_ok_and(|x| !x.is_finite()));
                if let Some(t) = bad {
                    return Some(format!(
                        "<{element} {a}=\"{v}\">: {t} is not a finite number"
                    ));
                }
            }
        }
    }
    None
}

/// Converts URDF text; `dir` resolves relative paths and `source` names it in errors.
pub fn convert_str(text: &str, dir: &Path, source: &str, opts: &UrdfOptions) -> Result<Conversion> {
    let err = |msg: String| input_error(format!("{source}: {msg}"));
    let text = &strip_elements(&strip_comments(text), "texture");
    // xacro's output keeps the `xmlns:xacro` declaration of its input, so only a macro or a
    // substitution left in the text marks a file that still needs expanding.
    if text.contains("<xacro:") || text.contains("${") || text.contains("$(") {
        return Err(err(format!(
            "a xacro file (it uses xacro macros), not plain URDF; expand it first, e.g. \
             `xacro {source} > robot.urdf`"
        )));
    }
    if let Some(why) = non_finite_number(text) {
        return Err(err(why));
    }
    // urdf-rs reports an unknown joint type without the joint's name; check first.
    for tag in start_tags(text, "joint") {
        if let (Some(name), Some(ty)) = (attr(tag, "name"), attr(tag, "type")) {
            if !JOINT_TYPES.contains(&ty) {
                return Err(err(format!(
                    "joint '{name}': unknown joint type '{ty}' (expected one of {})",
                    JOINT_TYPES.join(", ")
                )));
            }
            if ty == "spherical" {
                return Err(err(format!(
                    "joint '{name}': type 'spherical' is not supported"
                )));
            }
        }
    }
    let robot = urdf_rs::read_from_string(text).map_err(|e| {
        let why = invalid_element(text).unwrap_or_else(|| urdf_message(&e));
        err(format!("invalid URDF: {why}"))
    })?;
    let mut notes = Vec::new();
    let ignored: Vec<String> = IGNORED
        .iter()
        .filter_map(|t| {
            let n = start_tags(text, t).len();
            (n > 0).then(|| format!("{n} <{t}>"))
        })
        .collect();
    if !ignored.is_empty() {
        notes.push(format!("{source}: ignored {}", ignored.join(", ")));
    }

    // MuJoCo refuses a repeated name with a message about the converted MJCF's elements.
    for (kind, names) in [
        (
            "link",
            robot.links.iter().map(|l| &l.name).collect::<Vec<_>>(),
        ),
        ("joint", robot.joints.iter().map(|j| &j.name).collect()),
    ] {
        let mut seen = std::collections::HashSet::new();
        if let Some(name) = names.into_iter().find(|n| !seen.insert(*n)) {
            return Err(err(format!("{kind} '{name}' is defined twice")));
        }
    }

    // The link tree: each child has one parent, one root, no cycles.
    let link_ix: HashMap<&str, usize> = robot
        .links
        .iter()
        .enumerate()
        .map(|(i, l)| (l.name.as_str(), i))
        .collect();
    let mut parent_joint: Vec<Option<usize>> = vec![None; robot.links.len()];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
    for (j, joint) in robot.joints.iter().enumerate() {
        let p = *link_ix.get(joint.parent.link.as_str()).ok_or_else(|| {
            err(format!(
                "joint '{}': parent link '{}' does not exist",
                joint.name, joint.parent.link
            ))
        })?;
        let c = *link_ix.get(joint.child.link.as_str()).ok_or_else(|| {
            err(format!(
                "joint '{}': child link '{}' does not exist",
                joint.name, joint.child.link
            ))
        })?;
        if let Some(other) = parent_joint[c] {
            return Err(err(format!(
                "link '{}' is the child of two joints ('{}' and '{}')",
                joint.child.link, robot.joints[other].name, joint.name
            )));
        }
        parent_joint[c] = Some(j);
        children[p].push(j);
        let axis = Vector3::from(joint.axis.xyz.0);
        let moving = !matches!(
            joint.joint_type,
            urdf_rs::JointType::Fixed | urdf_rs::JointType::Floating
        );
        if moving && axis.norm() < 1e-9 {
            return Err(err(format!("joint '{}': axis has zero length", joint.name)));
        }
        if let Some(why) = bad_joint_numbers(joint) {
            return Err(err(format!("joint '{}': {why}", joint.name)));
        }
    }
    let joints_by_name: HashMap<&str, &urdf_rs::Joint> =
        robot.joints.iter().map(|j| (j.name.as_str(), j)).collect();
    for joint in &robot.joints {
        if let Some(why) = bad_mimic(joint, &joints_by_name) {
            return Err(err(format!("joint '{}': <mimic> {why}", joint.name)));
        }
    }
    let fixed_mimics: Vec<String> = robot
        .joints
        .iter()
        .filter(|j| j.mimic.is_some() && j.joint_type == urdf_rs::JointType::Fixed)
        .map(|j| format!("'{}'", j.name))
        .collect();
    if !fixed_mimics.is_empty() {
        let (joints, are, their) = if fixed_mimics.len() == 1 {
            ("joint", "is", "its")
        } else {
            ("joints", "are", "their")
        };
        notes.push(format!(
            "{source}: {joints} {} {are} fixed, so {their} <mimic> is ignored",
            fixed_mimics.join(", ")
        ));
    }
    for link in &robot.links {
        let m = link.inertial.mass.value;
        if !(m.is_finite() && m >= 0.0) {
            return Err(err(format!(
                "link '{}': mass {m}, expected a finite value >= 0",
                link.name
            )));
        }
    }
    let roots: Vec<usize> = (0..robot.links.len())
        .filter(|&i| parent_joint[i].is_none())
        .collect();
    let root = match roots.as_slice() {
        [r] => *r,
        [] if robot.links.is_empty() => {
            let deformable = if start_tags(text, "deformable").is_empty() {
                ""
            } else {
                " (a <deformable> is pybullet's soft body, which is not a robot)"
            };
            return Err(err(format!(
                "the URDF has no <link>{deformable}; expected a robot of links and joints"
            )));
        }
        [] => {
            return Err(err(format!(
                "the link graph has a cycle (every link has a parent, e.g. '{}')",
                robot.links.first().map_or("", |l| l.name.as_str())
            )))
        }
        many => {
            return Err(err(format!(
                "the link graph has {} roots ({}); expected one",
                many.len(),
                many.iter()
                    .map(|&i| robot.links[i].name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )))
        }
    };
    // A cycle elsewhere leaves links unreachable from the root.
    let mut seen = vec![false; robot.links.len()];
    let mut stack = vec![(root, 1usize)];
    while let Some((l, depth)) = stack.pop() {
        seen[l] = true;
        // The emitter and MuJoCo's compiler recurse once per level; a chain of 10^5 links
        // overflowed the stack.
        if depth > MAX_DEPTH {
            return Err(err(format!(
                "link '{}' is {depth} links deep from the root; at most {MAX_DEPTH} are \
                 supported",
                robot.links[l].name
            )));
        }
        for &j in &children[l] {
            let c = link_ix[robot.joints[j].child.link.as_str()];
            if !seen[c] {
                stack.push((c, depth + 1));
            }
        }
    }
    if let Some(i) = seen.iter().position(|s| !s) {
        return Err(err(format!(
            "the link graph has a cycle through link '{}'",
            robot.links[i].name
        )));
    }

    // ROS and Gazebo call the fixed frame `world`: a root link of that name is MuJoCo's world
    // body, which takes the name, so its child joints hang the robot from the world.
    let base = match robot.links.iter().position(|l| l.name == "world") {
        None => Base::Floating(root),
        Some(w) if w != root => {
            return Err(err(
                "link 'world': only the root link may be named 'world' (it is then the fixed \
                 world frame, whose name MuJoCo's world body takes); rename it"
                    .into(),
            ))
        }
        Some(w) => {
            let l = &robot.links[w];
            if l.inertial.mass.value > 0.0 || !l.collision.is_empty() || !l.visual.is_empty() {
                return Err(err(
                    "link 'world': a root link named 'world' is the fixed world frame, so it \
                     may have no mass or geometry; rename it to make it part of the robot"
                        .into(),
                ));
            }
            match children[w].as_slice() {
                [] => return Err(err("the robot has no link but 'world'".into())),
                [j] if robot.joints[*j].joint_type == urdf_rs::JointType::Floating => {
                    Base::Floating(link_ix[robot.joints[*j].child.link.as_str()])
                }
                _ => Base::Fixed(w),
            }
        }
    };
    // MuJoCo's free joints hang from the world body only.
    let floating_inside = robot
        .joints
        .iter()
        .find(|j| j.joint_type == urdf_rs::JointType::Floating && j.parent.link != "world");
    if let Some(j) = floating_inside {
        return Err(err(format!(
            "joint '{}': a floating joint must come from the root link 'world' (MuJoCo gives \
             free joints to top-level bodies only); the root link floats without one",
            j.name
        )));
    }
    // Names the converter adds, made unique against the robot's own.
    let free_joint = unique_name("root", |n| joints_by_name.contains_key(n));
    let geom_names: std::collections::HashSet<&str> = robot
        .links
        .iter()
        .flat_map(|l| {
            let c = l.collision.iter().filter_map(|c| c.name.as_deref());
            c.chain(l.visual.iter().filter_map(|v| v.name.as_deref()))
        })
        .collect();
    let floor = unique_name("floor", |n| geom_names.contains(n));
    if let Some(why) = massless_moving_piece(&robot, &link_ix, &parent_joint, &children, base) {
        return Err(err(why));
    }
    let lumps =
        lump_inertials(&robot, &link_ix, &parent_joint, base, opts.balance_inertia).map_err(err)?;
    let mut massless = massless_links(&robot, &link_ix, &parent_joint, base);
    for (l, lump) in lumps.iter().enumerate() {
        massless[l] |= matches!(lump, Lump::Dropped);
    }
    let inferred: Vec<&str> = (0..robot.links.len())
        .filter(|&l| {
            robot.links[l].inertial.mass.value == 0.0
                && !robot.links[l].collision.is_empty()
                && !massless[l]
        })
        .map(|l| robot.links[l].name.as_str())
        .collect();
    if !inferred.is_empty() {
        let names: Vec<String> = inferred.iter().map(|n| format!("'{n}'")).collect();
        let (links, have, them, their) = if names.len() == 1 {
            ("link", "has", "it", "its")
        } else {
            ("links", "have", "them", "their")
        };
        notes.push(format!(
            "{source}: {links} {} {have} no <inertial>, and no link fixed to {them} has one; \
             MuJoCo gives {them} the mass of {their} collision geometry, at 1000 kg/m³",
            names.join(", ")
        ));
    }

    let materials: HashMap<&str, [f64; 4]> = robot
        .materials
        .iter()
        .filter_map(|m| m.color.as_ref().map(|c| (m.name.as_str(), c.rgba.0)))
        .collect();
    let mut conv = Emitter {
        robot: &robot,
        dir,
        opts,
        source,
        materials,
        link_ix: &link_ix,
        children: &children,
        parent_joint: &parent_joint,
        merged: Vec::new(),
        assets: String::new(),
        mesh_names: HashMap::new(),
        files: Vec::new(),
        notes: &mut notes,
        actuators: Vec::new(),
        couplings: Vec::new(),
        min_z: [f64::INFINITY; 2],
        start: Vec::new(),
        moved: Vec::new(),
        skipped: Vec::new(),
        missing: Vec::new(),
        placeholders: Vec::new(),
        no_effort: Vec::new(),
        massless: &massless,
        lumps: &lumps,
        geom_names: std::iter::once(floor.clone()).collect(),
        mesh_points: HashMap::new(),
        read_meshes: HashMap::new(),
    };
    let mut body = String::new();
    let zero = Isometry3::identity();
    match base {
        Base::Floating(root) => conv.link(root, [zero, zero], None, 2, &mut body)?,
        Base::Fixed(world) => {
            for &j in &children[world] {
                let at = conv.child_world([zero, zero], j);
                let c = link_ix[robot.joints[j].child.link.as_str()];
                conv.link(c, at, Some(j), 2, &mut body)?;
            }
        }
    }
    let [base_z, start_z] = conv
        .min_z
        .map(|z| if z.is_finite() { 0.01 - z } else { 0.0 });
    if !conv.skipped.is_empty() {
        let why = "gruppo loads STL, OBJ, MSH and COLLADA";
        let note = skipped_meshes_note(source, &conv.skipped, why);
        conv.notes.push(note);
    }
    if !conv.missing.is_empty() {
        let note = skipped_meshes_note(source, &conv.missing, "no such file");
        conv.notes.push(note);
    }
    if !conv.merged.is_empty() {
        let n = conv.merged.len();
        let pairs: Vec<String> = conv
            .merged
            .iter()
            .map(|&(v, into)| {
                format!(
                    "'{}' into '{}'",
                    robot.links[v].name, robot.links[into].name
                )
            })
            .collect();
        conv.notes.push(format!(
            "{source}: {n} massless {} between two joints {} merged with the link below, whose \
             body holds both joints (MuJoCo refuses a moving body without mass): {}",
            if n == 1 { "link" } else { "links" },
            if n == 1 { "is" } else { "are" },
            pairs.join(", ")
        ));
    }
    if !conv.placeholders.is_empty() {
        let n = conv.placeholders.len();
        let links: Vec<String> = conv.placeholders.iter().map(|l| format!("'{l}'")).collect();
        conv.notes.push(format!(
            "warning: {source}: skipped {n} visual {} of size 0, which {} nothing: {} {}",
            if n == 1 { "shape" } else { "shapes" },
            if n == 1 { "draws" } else { "draw" },
            if n == 1 { "link" } else { "links" },
            links.join(", ")
        ));
    }
    if !conv.no_effort.is_empty() {
        let names: Vec<String> = conv.no_effort.iter().map(|n| format!("'{n}'")).collect();
        let (joints, have, their) = if names.len() == 1 {
            ("joint", "has", "its actuator is")
        } else {
            ("joints", "have", "their actuators are")
        };
        let note = format!(
            "{source}: {joints} {} {have} no effort limit; {their} given {} (N·m, or N on a \
             slide)",
            names.join(", "),
            opts.default_effort
        );
        conv.notes.push(note);
    }
    let keyframe = (!conv.moved.is_empty()).then(|| {
        let mut qpos = match base {
            Base::Floating(_) => vec![format!("0 0 {start_z:.4} 1 0 0 0")],
            Base::Fixed(_) => Vec::new(),
        };
        qpos.extend(conv.start.iter().map(|q| q.to_string()));
        format!(
            "  <keyframe>\n    <key name=\"home\" qpos=\"{}\"/>\n  </keyframe>",
            qpos.join(" ")
        )
    });
    if !conv.moved.is_empty() {
        let moved: Vec<String> = conv
            .moved
            .iter()
            .map(|(name, q)| format!("{name} = {q}"))
            .collect();
        let joints = if moved.len() == 1 {
            "joint starts"
        } else {
            "joints start"
        };
        conv.notes.push(format!(
            "{source}: {} {joints} off 0, at keyframe 'home' (0 is outside the range, or \
             the joint followed moves it): {}",
            moved.len(),
            moved.join(", ")
        ));
    }
    let actuators = std::mem::take(&mut conv.actuators);
    let couplings = std::mem::take(&mut conv.couplings);
    let assets = std::mem::take(&mut conv.assets);
    let files = std::mem::take(&mut conv.files);

    let mut x = String::new();
    writeln!(x, "<!-- Converted from {source} by gruppo convert. -->")?;
    writeln!(x, "<mujoco model=\"{}\">", xml_escape(&robot.name))?;
    writeln!(
        x,
        "  <compiler angle=\"radian\" autolimits=\"true\" inertiafromgeom=\"auto\"{}{}/>",
        if opts.balance_inertia {
            " balanceinertia=\"true\""
        } else {
            ""
        },
        // A base fixed to the world is static too, and would vanish into it, taking its
        // name and its geoms (which tasks would then read as ground).
        if opts.keep_fixed_links || matches!(base, Base::Fixed(_)) {
            ""
        } else {
            " fusestatic=\"true\""
        }
    )?;
    writeln!(
        x,
        "  <option timestep=\"0.002\" integrator=\"implicitfast\"/>"
    )?;
    writeln!(x, "  <default>\n    <geom condim=\"3\" friction=\"1 0.05 0.01\"/>\n    <joint armature=\"0.01\"/>\n  </default>")?;
    if !assets.is_empty() {
        writeln!(x, "  <asset>\n{assets}  </asset>")?;
    }
    writeln!(x, "  <worldbody>")?;
    writeln!(
        x,
        "    <light name=\"sun\" pos=\"0 0 4\" dir=\"0 0 -1\" directional=\"true\"/>"
    )?;
    writeln!(
        x,
        "    <geom name=\"{}\" type=\"plane\" size=\"0 0 0.05\" rgba=\"0.8 0.9 0.8 1\"/>",
        xml_escape(&floor)
    )?;
    // The base body (the root, or the first body hung from the world) carries the IMU, and a
    // floating one the free joint.
    let (open, rest) = body.split_once('\n').unwrap_or((&body, ""));
    match base {
        Base::Floating(root) => writeln!(
            x,
            "    <body name=\"{}\" pos=\"0 0 {base_z:.4}\">\n      <freejoint name=\"{}\"/>",
            xml_escape(&robot.links[root].name),
            xml_escape(&free_joint)
        )?,
        Base::Fixed(_) => writeln!(x, "{open}")?,
    }
    writeln!(x, "      <site name=\"imu\" size=\"0.01\"/>")?;
    x.push_str(rest);
    writeln!(x, "  </worldbody>")?;
    writeln!(x, "  <actuator>")?;
    for a in &actuators {
        writeln!(x, "    {a}")?;
    }
    writeln!(x, "  </actuator>")?;
    if !couplings.is_empty() {
        writeln!(x, "  <equality>")?;
        for c in &couplings {
            writeln!(x, "    {c}")?;
        }
        writeln!(x, "  </equality>")?;
    }
    writeln!(x, "  <sensor>\n    <framequat name=\"imu_quat\" objtype=\"site\" objname=\"imu\"/>\n    <gyro name=\"imu_gyro\" site=\"imu\"/>\n    <accelerometer name=\"imu_accel\" site=\"imu\"/>\n  </sensor>")?;
    if let Some(k) = keyframe {
        writeln!(x, "{k}")?;
    }
    writeln!(x, "</mujoco>")?;
    Ok(Conversion {
        mjcf: x,
        notes,
        files,
    })
}

struct Emitter<'a> {
    robot: &'a urdf_rs::Robot,
    dir: &'a Path,
    opts: &'a UrdfOptions,
    source: &'a str,
    materials: HashMap<&'a str, [f64; 4]>,
    link_ix: &'a HashMap<&'a str, usize>,
    children: &'a [Vec<usize>],
    /// Each link's joint from its parent.
    parent_joint: &'a [Option<usize>],
    /// (virtual link, the link whose body it was merged into), in the order written.
    merged: Vec<(usize, usize)>,
    assets: String,
    mesh_names: HashMap<String, String>,
    files: Vec<(&'static str, &'static [u8])>,
    notes: &'a mut Vec<String>,
    actuators: Vec<String>,
    /// `<joint>` equality constraints, one per mimic joint.
    couplings: Vec<String>,
    /// Lowest point of the collision geometry (by each geom's [`Bound`]) at the zero pose and
    /// at the start pose.
    min_z: [f64; 2],
    /// The start value of every converted joint's qpos, in the order MuJoCo lays them out.
    start: Vec<f64>,
    /// The joints whose start value is not 0, with it.
    moved: Vec<(String, f64)>,
    /// (file, link) of each visual mesh left out for its format.
    skipped: Vec<(String, String)>,
    /// (file, link) of each visual mesh left out because its file is missing.
    missing: Vec<(String, String)>,
    /// The links of each visual primitive left out for a size of 0.
    placeholders: Vec<String>,
    /// The actuated joints whose URDF gives no effort limit.
    no_effort: Vec<String>,
    /// The links whose collision geometry has no mass ([`massless_links`]).
    massless: &'a [bool],
    /// Where each link's inertia goes ([`lump_inertials`]).
    lumps: &'a [Lump],
    /// The geom names given so far.
    geom_names: std::collections::HashSet<String>,
    /// The scaled vertices of each collision mesh asset (by its `mesh_names` key), where
    /// they could be read.
    mesh_points: HashMap<String, Option<std::rc::Rc<Vec<Vector3<f64>>>>>,
    /// Each COLLADA or STL file read so far, by path: its triangles where gruppo reads it
    /// (`None` where MuJoCo does), or why it could not be read.
    read_meshes: HashMap<PathBuf, MeshRead>,
}

/// What bounds a collision geometry from below, for the floor placement.
enum Bound {
    /// A sphere of this radius about the geom's origin.
    Sphere(f64),
    /// A mesh's vertices, in the geom's frame (its convex hull is what collides).
    Points(std::rc::Rc<Vec<Vector3<f64>>>),
}

impl Bound {
    /// The lowest world z of the geometry with its frame at `at`.
    fn lowest(&self, at: &Isometry3<f64>) -> f64 {
        match self {
            Bound::Sphere(r) => at.translation.vector.z - r,
            Bound::Points(points) => points
                .iter()
                .map(|p| (at * nalgebra::Point3::from(*p)).z)
                .fold(f64::INFINITY, f64::min),
        }
    }
}

/// The vertices of an STL or an OBJ mesh; `None` for another format or bytes that do not
/// parse, whose lowest point is then taken as its origin.
fn mesh_points(bytes: &[u8], ext: &str) -> Option<Vec<Vector3<f64>>> {
    let floats = |words: &mut dyn Iterator<Item = &str>| -> Option<Vector3<f64>> {
        let mut v = [0.0; 3];
        for x in &mut v {
            *x = words.next()?.parse().ok()?;
        }
        Some(Vector3::from(v))
    };
    let obj_points = || -> Option<Vec<Vector3<f64>>> {
        let text = std::str::from_utf8(bytes).ok()?;
        let points: Option<Vec<_>> = text
            .lines()
            .filter_map(|l| {
                let mut words = l.split_whitespace();
                (words.next() == Some("v")).then(|| floats(&mut words))
            })
            .collect();
        points.filter(|p| !p.is_empty())
    };
    match ext {
        "stl" => crate::mesh::read_stl(bytes).ok().map(|m| {
            m.vertices
                .iter()
                .map(|v| Vector3::from(v.map(f64::from)))
                .collect()
        }),
        "obj" => obj_points(),
        _ => None,
    }
}

/// Which links' collision geometry gets no mass: a link without `<inertial>` is massless in
/// URDF, but MuJoCo gives a body without one the mass of its geoms (at 1000 kg/m³: 33 kg on
/// ANYmal D's base box, whose mass is in a link fixed to it). The exception is a link in a
/// rigid piece (a moving link and the links fixed below it) without any `<inertial>` mass,
/// which MuJoCo would refuse: there the geometry keeps its mass. A piece fixed to the world
/// does not move, so it needs none.
fn massless_links(
    robot: &urdf_rs::Robot,
    link_ix: &HashMap<&str, usize>,
    parent_joint: &[Option<usize>],
    base: Base,
) -> Vec<bool> {
    let piece = |l| piece_top(robot, link_ix, parent_joint, l);
    let piece_mass = piece_masses(robot, link_ix, parent_joint);
    (0..robot.links.len())
        .map(|l| {
            let top = piece(l);
            let static_piece = matches!(base, Base::Fixed(w) if w == top);
            robot.links[l].inertial.mass.value == 0.0 && (static_piece || piece_mass[top] > 0.0)
        })
        .collect()
}

/// The top link of link `l`'s rigid piece: `l`, or the first link above it joined to its
/// parent by a moving joint (or the root).
fn piece_top(
    robot: &urdf_rs::Robot,
    link_ix: &HashMap<&str, usize>,
    parent_joint: &[Option<usize>],
    mut l: usize,
) -> usize {
    while let Some(j) = parent_joint[l] {
        let joint = &robot.joints[j];
        if joint.joint_type != urdf_rs::JointType::Fixed {
            break;
        }
        l = link_ix[joint.parent.link.as_str()];
    }
    l
}

/// The `<inertial>` mass of each rigid piece, by its top link (0 for other links).
fn piece_masses(
    robot: &urdf_rs::Robot,
    link_ix: &HashMap<&str, usize>,
    parent_joint: &[Option<usize>],
) -> Vec<f64> {
    let mut mass = vec![0.0; robot.links.len()];
    for (l, link) in robot.links.iter().enumerate() {
        mass[piece_top(robot, link_ix, parent_joint, l)] += link.inertial.mass.value;
    }
    mass
}

/// Why the robot cannot load, if a rigid piece that moves (the floating base, or a link on a
/// moving joint, each with the links fixed below it) has neither `<inertial>` mass nor
/// collision geometry, which would give it mass. MuJoCo refuses such a body with a message
/// naming an element of the converted MJCF, which the user never sees; URDFs have them as
/// frames hung on a revolute joint, and as pybullet's massless base, which pybullet fixes
/// in place.
fn massless_moving_piece(
    robot: &urdf_rs::Robot,
    link_ix: &HashMap<&str, usize>,
    parent_joint: &[Option<usize>],
    children: &[Vec<usize>],
    base: Base,
) -> Option<String> {
    let piece_mass = piece_masses(robot, link_ix, parent_joint);
    let mut has_geometry = vec![false; robot.links.len()];
    for (l, link) in robot.links.iter().enumerate() {
        has_geometry[piece_top(robot, link_ix, parent_joint, l)] |= !link.collision.is_empty();
    }
    let weightless = |t: usize| piece_mass[t] <= 0.0 && !has_geometry[t];
    let fixed_below = |t: usize| {
        robot.joints.iter().any(|j| {
            j.joint_type == urdf_rs::JointType::Fixed && j.parent.link == robot.links[t].name
        })
    };
    let no_mass = |t: usize| {
        let below = if fixed_below(t) {
            ", in it or in the links fixed to it"
        } else {
            ""
        };
        format!("no mass (no <inertial> mass and no collision geometry{below})")
    };
    if let Base::Floating(root) = base {
        if weightless(root) {
            return Some(format!(
                "link '{}': the robot's base floats free (it gets a free joint), but it has {}; \
                 give it an <inertial>, or fix it in place as the child of a fixed joint from \
                 a root link named 'world' (pybullet fixes a base of mass 0; URDF has no such \
                 rule)",
                robot.links[root].name,
                no_mass(root)
            ));
        }
    }
    robot.joints.iter().find_map(|j| {
        let child = link_ix[j.child.link.as_str()];
        let merged = virtual_link_joint(robot, children, parent_joint, child).is_some();
        (j.joint_type != urdf_rs::JointType::Fixed && weightless(child) && !merged).then(|| {
            format!(
                "link '{}': joint '{}' moves it, but it has {}; give it an <inertial>, or make \
                 '{}' fixed",
                j.child.link,
                j.name,
                no_mass(child),
                j.name
            )
        })
    })
}

/// The one joint below link `l` when `l` is a virtual link between two 1-DoF joints: no
/// mass, no geometry, on a moving joint, with one child joint, which is 1-DoF and starts at
/// its origin. URDFs build 2- and 3-DoF hips and shoulders so (example-robot-data's human
/// model), and MuJoCo refuses the massless body; the converter puts the child's joint and
/// contents in `l`'s body instead, where MuJoCo's joints of one body compose as the chain's.
fn virtual_link_joint(
    robot: &urdf_rs::Robot,
    children: &[Vec<usize>],
    parent_joint: &[Option<usize>],
    l: usize,
) -> Option<usize> {
    use urdf_rs::JointType as T;
    let one_dof = |t: &T| matches!(t, T::Revolute | T::Continuous | T::Prismatic);
    let link = &robot.links[l];
    let bare =
        link.inertial.mass.value == 0.0 && link.collision.is_empty() && link.visual.is_empty();
    let on_moving = parent_joint[l].is_some_and(|j| one_dof(&robot.joints[j].joint_type));
    let [j] = children[l].as_slice() else {
        return None;
    };
    let o = &robot.joints[*j].origin;
    let at_origin = o.xyz.0.iter().chain(&o.rpy.0).all(|v| v.abs() < 1e-12);
    (bare && on_moving && one_dof(&robot.joints[*j].joint_type) && at_origin).then_some(*j)
}

/// A body's mass, centre of mass and inertia tensor about it, in its frame.
#[derive(Debug, Clone)]
struct Inertial {
    mass: f64,
    com: Vector3<f64>,
    tensor: nalgebra::Matrix3<f64>,
}

/// Where a link's `<inertial>` goes in the MJCF.
#[derive(Debug, Clone)]
enum Lump {
    /// On its own body, as the URDF gives it.
    Own,
    /// On its body, as the whole of its rigid piece's: it is the piece's top link.
    Piece(Inertial),
    /// Nowhere: it is in its piece's top link's, or its piece is fixed to the world.
    Dropped,
}

/// Where each link's inertia goes. A link's own tensor may describe no rigid body where its
/// rigid piece's does: robots hang dummy frames of 1e-6 kg with a singular tensor (Unitree's
/// Go1 and B1, HyQ, ANYmal B: `ixx = ixy = ... = 1e-6`), or sensor frames with mass and no
/// inertia (Baxter's grippers, Talos's optical frames), on fixed joints. MuJoCo refuses
/// each such tensor, although the body it fuses them into would be sound. For those pieces
/// the whole piece's inertia goes on its top link (the body MuJoCo fuses the others into)
/// and none on the others; a piece fixed to the world needs none. Every other piece is
/// written as before. A piece whose sum is not sound either is refused, naming its link.
fn lump_inertials(
    robot: &urdf_rs::Robot,
    link_ix: &HashMap<&str, usize>,
    parent_joint: &[Option<usize>],
    base: Base,
    balanced: bool,
) -> std::result::Result<Vec<Lump>, String> {
    let n = robot.links.len();
    let top: Vec<usize> = (0..n)
        .map(|l| piece_top(robot, link_ix, parent_joint, l))
        .collect();
    let mut lumps = vec![Lump::Own; n];
    for (l, link) in robot.links.iter().enumerate() {
        let Some(why) = unphysical_inertia(link, balanced) else {
            continue;
        };
        let t = top[l];
        if !matches!(lumps[t], Lump::Own) {
            continue;
        }
        let members: Vec<usize> = (0..n).filter(|&k| top[k] == t).collect();
        if matches!(base, Base::Fixed(w) if w == t) {
            for &k in &members {
                lumps[k] = Lump::Dropped;
            }
            continue;
        }
        let whole = (members.len() > 1)
            .then(|| piece_inertial(robot, link_ix, parent_joint, t, &members))
            .filter(|p| p.mass > 0.0 && unphysical_tensor(&p.tensor, balanced).is_none());
        let Some(whole) = whole else {
            return Err(format!("link '{}': {why}", link.name));
        };
        for &k in &members {
            lumps[k] = Lump::Dropped;
        }
        lumps[t] = Lump::Piece(whole);
    }
    Ok(lumps)
}

/// The inertia of the links `members` of the rigid piece under link `top`, in top's frame.
fn piece_inertial(
    robot: &urdf_rs::Robot,
    link_ix: &HashMap<&str, usize>,
    parent_joint: &[Option<usize>],
    top: usize,
    members: &[usize],
) -> Inertial {
    // Each member's frame in the top's: the fixed joints' origins down from it.
    let in_top = |mut l: usize| {
        let mut at = Isometry3::identity();
        while l != top {
            let j = &robot.joints[parent_joint[l].expect("a member below the top")];
            at = pose(&j.origin) * at;
            l = link_ix[j.parent.link.as_str()];
        }
        at
    };
    let parts: Vec<(f64, Vector3<f64>, nalgebra::Matrix3<f64>)> = members
        .iter()
        .map(|&l| &robot.links[l])
        .zip(members.iter().map(|&l| in_top(l)))
        .filter(|(link, _)| link.inertial.mass.value > 0.0)
        .map(|(link, frame)| {
            let at = frame * pose(&link.inertial.origin);
            let r = at.rotation.to_rotation_matrix();
            let tensor =
                r.matrix() * inertia_tensor(&link.inertial.inertia) * r.matrix().transpose();
            (link.inertial.mass.value, at.translation.vector, tensor)
        })
        .collect();
    let mass: f64 = parts.iter().map(|p| p.0).sum();
    let com =
        parts.iter().map(|(m, c, _)| c * *m).sum::<Vector3<f64>>() / mass.max(f64::MIN_POSITIVE);
    let tensor = parts
        .iter()
        .map(|(m, c, t)| {
            let d = c - com;
            t + (nalgebra::Matrix3::identity() * d.norm_squared() - d * d.transpose()) * *m
        })
        .sum();
    Inertial { mass, com, tensor }
}

/// How the robot meets the world.
#[derive(Clone, Copy)]
enum Base {
    /// A free joint on this link.
    Floating(usize),
    /// This link is the world frame (a root link named `world`), and the robot hangs from it
    /// by its child joints.
    Fixed(usize),
}

/// `name`, or the first of `name_1`, `name_2`, ... that `taken` does not hold.
fn unique_name(name: &str, taken: impl Fn(&str) -> bool) -> String {
    (0..)
        .map(|k| {
            if k == 0 {
                name.to_string()
            } else {
                format!("{name}_{k}")
            }
        })
        .find(|n| !taken(n))
        .expect("an unbounded range")
}

/// One line for the visual meshes skipped for one reason (`why`), each file named once with
/// its links: a robot's skipped visuals would otherwise print a warning per link.
fn skipped_meshes_note(source: &str, skipped: &[(String, String)], why: &str) -> String {
    let mut files: Vec<(&str, Vec<String>)> = Vec::new();
    for (file, link) in skipped {
        let link = format!("'{link}'");
        match files.iter_mut().find(|(f, _)| f == file) {
            Some((_, links)) => links.push(link),
            None => files.push((file, vec![link])),
        }
    }
    let listed: Vec<String> = files
        .iter()
        .map(|(file, links)| {
            let of = if links.len() == 1 { "link" } else { "links" };
            format!("'{file}' ({of} {})", links.join(", "))
        })
        .collect();
    let n = skipped.len();
    format!(
        "warning: {source}: skipped {n} visual {} ({why}): {}",
        if n == 1 { "mesh" } else { "meshes" },
        listed.join(", ")
    )
}

/// The text without its `<name>` elements. For `<texture>`: urdf-rs requires a texture's
/// `filename`, which ROS's own parser (urdfdom) does not and exporters leave out (iCub's and
/// Romeo's `<texture />`), and no texture is drawn here.
fn strip_elements(text: &str, name: &str) -> String {
    let (open, close) = (format!("<{name}"), format!("</{name}>"));
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(i) = rest.find(&open) {
        let after = &rest[i + open.len()..];
        // `<textures>` is another element.
        if !after.starts_with(|c: char| c.is_whitespace() || c == '/' || c == '>') {
            out.push_str(&rest[..i + open.len()]);
            rest = after;
            continue;
        }
        // An unterminated tag is left for the URDF reader to report.
        let Some(head_end) = after.find('>') else {
            break;
        };
        out.push_str(&rest[..i]);
        rest = match after[..head_end].ends_with('/') {
            true => &after[head_end + 1..],
            false => after
                .find(&close)
                .map_or(&after[head_end + 1..], |j| &after[j + close.len()..]),
        };
    }
    out.push_str(rest);
    out
}

/// The text with every `<!-- ... -->` comment removed.
fn strip_comments(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(i) = rest.find("<!--") {
        out.push_str(&rest[..i]);
        rest = rest[i..].find("-->").map_or("", |j| &rest[i + j + 3..]);
    }
    out.push_str(rest);
    out
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('"', "&quot;")
        .replace('<', "&lt;")
}

/// The inverse of the converter's escaping of attribute values (names in its MJCF).
pub(crate) fn xml_unescape(s: &str) -> String {
    s.replace("&lt;", "<")
        .replace("&quot;", "\"")
        .replace("&amp;", "&")
}

fn pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.xyz.0;
    let [r, pi, yaw] = p.rpy.0;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pi, yaw),
    )
}

/// The motion of joint `j` at value `q`, in its child's frame.
fn motion(j: &urdf_rs::Joint, q: f64) -> Isometry3<f64> {
    use urdf_rs::JointType as T;
    let axis = nalgebra::Unit::new_normalize(Vector3::from(j.axis.xyz.0));
    match j.joint_type {
        T::Revolute | T::Continuous => Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&axis, q),
        ),
        T::Prismatic => Isometry3::from_parts(
            Translation3::from(axis.into_inner() * q),
            UnitQuaternion::identity(),
        ),
        _ => Isometry3::identity(),
    }
}

fn pos_quat(iso: &Isometry3<f64>) -> String {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    format!(
        "pos=\"{} {} {}\" quat=\"{} {} {} {}\"",
        t.x, t.y, t.z, q.w, q.i, q.j, q.k
    )
}

/// `path` from `dir` (both absolute), if they share a folder below the root: across the root
/// (`/tmp/robot.xml` naming `/home/u/pkg/meshes/a.stl`), the absolute path survives moving
/// the MJCF alone, and `../home/u/...` would not.
fn relative_below_root(path: &Path, dir: &Path) -> Option<PathBuf> {
    let shared = path
        .components()
        .zip(dir.components())
        .take_while(|(a, b)| a == b)
        .filter(|(a, _)| matches!(a, std::path::Component::Normal(_)))
        .count();
    (shared > 0)
        .then(|| pathdiff::diff_paths(path, dir))
        .flatten()
}

impl Emitter<'_> {
    fn err(&self, msg: String) -> anyhow::Error {
        input_error(format!("{}: {msg}", self.source))
    }

    fn resolve(&self, link: &str, filename: &str) -> Result<MeshFile> {
        let from_dir = match filename.strip_prefix("package://") {
            Some(rest) => rest.split_once('/').map_or("", |(_, sub)| sub),
            None => filename.strip_prefix("file://").unwrap_or(filename),
        };
        if let Some(&(name, bytes)) = self.opts.embedded.iter().find(|(n, _)| *n == from_dir) {
            return Ok(MeshFile::Embedded(name, bytes));
        }
        self.resolve_on_disk(link, filename).map(MeshFile::Disk)
    }

    fn resolve_on_disk(&self, link: &str, filename: &str) -> Result<PathBuf> {
        if let Some(rest) = filename.strip_prefix("package://") {
            let (pkg, sub) = rest.split_once('/').unwrap_or((rest, ""));
            let mut candidates: Vec<PathBuf> = self
                .opts
                .package_paths
                .iter()
                .filter(|(n, _)| n == pkg)
                .map(|(_, d)| d.join(sub))
                .collect();
            let abs = std::fs::canonicalize(self.dir).unwrap_or_else(|_| self.dir.to_path_buf());
            candidates.extend(
                abs.ancestors()
                    .filter(|a| a.file_name().is_some_and(|n| n == pkg))
                    .map(|a| a.join(sub)),
            );
            // A package beside the URDF or beside a folder above it: a ROS workspace's
            // sibling packages, and pybullet's robots (Franka's Panda names its meshes
            // `package://meshes/...`, the folder beside it).
            candidates.extend(abs.ancestors().map(|a| a.join(pkg).join(sub)));
            candidates.push(self.dir.join(sub));
            candidates.push(self.dir.join("..").join(sub));
            let given: Vec<String> = self
                .opts
                .package_paths
                .iter()
                .filter(|(n, _)| n == pkg)
                .map(|(_, d)| d.display().to_string())
                .collect();
            return candidates.into_iter().find(|c| c.is_file()).ok_or_else(|| {
                let why = if given.is_empty() {
                    format!(
                        "no folder named '{pkg}' holds the URDF or sits in a folder that \
                         holds it; give the package's folder \
                         (`gruppo convert --package-path {pkg}=DIR`, or the config key \
                         urdf_package_paths = [\"{pkg}=DIR\"] for train, bench, rollout, eval \
                         and replay)"
                    )
                } else {
                    format!(
                        "no file '{sub}' under --package-path {pkg}={}",
                        given.join(", ")
                    )
                };
                self.err(format!("link '{link}': cannot resolve '{filename}': {why}"))
            });
        }
        let p = Path::new(filename.strip_prefix("file://").unwrap_or(filename));
        let p = if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.dir.join(p)
        };
        if p.is_file() {
            Ok(p)
        } else {
            Err(self.err(format!(
                "link '{link}': mesh file '{}' not found",
                p.display()
            )))
        }
    }

    /// The `type=... size=...` attributes of a geometry, or `None` for a skipped visual (a
    /// mesh MuJoCo cannot load, or a shape of size 0).
    fn geometry(
        &mut self,
        link: &str,
        g: &urdf_rs::Geometry,
        visual: bool,
    ) -> Result<Option<(String, Bound)>> {
        use urdf_rs::Geometry as G;
        let sizes: &[(&str, f64)] = match g {
            G::Box { size } => &[
                ("size", size.0[0]),
                ("size", size.0[1]),
                ("size", size.0[2]),
            ],
            G::Cylinder { radius, length } | G::Capsule { radius, length } => {
                &[("radius", *radius), ("length", *length)]
            }
            G::Sphere { radius } => &[("radius", *radius)],
            G::Mesh { .. } => &[],
        };
        // MuJoCo refuses a size that is not positive, naming an element of the converted
        // MJCF. A visual of size 0 is a placeholder (pybullet's Laikago has one per toe),
        // which draws nothing.
        if let Some((key, value)) = sizes.iter().find(|(_, v)| *v <= 0.0) {
            let kind = match g {
                G::Box { .. } => "box",
                G::Cylinder { .. } => "cylinder",
                G::Capsule { .. } => "capsule",
                _ => "sphere",
            };
            if visual {
                self.placeholders.push(link.to_string());
                return Ok(None);
            }
            return Err(self.err(format!(
                "link '{link}': collision {kind} has {key} {value}; expected a size above 0"
            )));
        }
        let (attrs, radius) = match g {
            G::Box { size } => {
                let [a, b, c] = size.0;
                (
                    format!("type=\"box\" size=\"{} {} {}\"", a / 2.0, b / 2.0, c / 2.0),
                    (a * a + b * b + c * c).sqrt() / 2.0,
                )
            }
            G::Cylinder { radius, length } => (
                format!("type=\"cylinder\" size=\"{radius} {}\"", length / 2.0),
                (radius * radius + length * length / 4.0).sqrt(),
            ),
            G::Capsule { radius, length } => (
                format!("type=\"capsule\" size=\"{radius} {}\"", length / 2.0),
                radius + length / 2.0,
            ),
            G::Sphere { radius } => (format!("type=\"sphere\" size=\"{radius}\""), *radius),
            G::Mesh { filename, scale } => return self.mesh(link, filename, scale, visual),
        };
        Ok(Some((attrs, Bound::Sphere(radius))))
    }

    /// [`Self::geometry`] for a mesh: `None` for a visual one that cannot be loaded.
    fn mesh(
        &mut self,
        link: &str,
        filename: &str,
        scale: &Option<urdf_rs::Vec3>,
        visual: bool,
    ) -> Result<Option<(String, Bound)>> {
        let file = match self.resolve(link, filename) {
            Ok(f) => f,
            // A visual file missing where its path points leaves the physics whole. An
            // unresolved `package://` still stops the conversion: it usually means a missing
            // --package-path, and then every mesh would go.
            Err(_) if visual && !filename.starts_with("package://") => {
                self.missing.push((filename.to_string(), link.to_string()));
                return Ok(None);
            }
            Err(e) => return Err(e),
        };
        let path = match &file {
            MeshFile::Disk(p) => p.clone(),
            MeshFile::Embedded(name, _) => PathBuf::from(name),
        };
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .unwrap_or_default();
        if !["stl", "obj", "msh", "dae"].contains(&ext.as_str()) {
            if visual {
                self.skipped
                    .push((path.display().to_string(), link.to_string()));
                return Ok(None);
            }
            return Err(self.err(format!(
                "link '{link}': collision mesh '{}' is not STL, OBJ, MSH or COLLADA",
                path.display()
            )));
        }
        let decoded = match self.read_mesh(&file, &path, &ext) {
            Ok(m) => m,
            Err((why, first)) if visual => {
                if first {
                    let note = format!(
                        "warning: {}: link '{link}': skipped visual mesh '{}': {why}",
                        self.source,
                        path.display()
                    );
                    self.notes.push(note);
                }
                return Ok(None);
            }
            Err((why, _)) => {
                return Err(self.err(format!(
                    "link '{link}': collision mesh '{}': {why}",
                    path.display()
                )))
            }
        };
        let s = scale.as_ref().map_or([1.0; 3], |s| s.0);
        if s.contains(&0.0) {
            return Err(self.err(format!(
                "link '{link}': mesh '{}' has scale {} {} {}; expected no factor of 0",
                path.display(),
                s[0],
                s[1],
                s[2]
            )));
        }
        let file_name = path
            .file_name()
            .map_or_else(|| "mesh".to_string(), |f| f.to_string_lossy().into_owned());
        let asset_file = match file {
            MeshFile::Disk(_) => {
                let abs = std::fs::canonicalize(&path).unwrap_or(path);
                match &self.opts.mesh_paths_from {
                    Some(dir) => relative_below_root(&abs, dir).unwrap_or(abs),
                    None => abs,
                }
            }
            MeshFile::Embedded(name, bytes) => {
                if decoded.is_none() && !self.files.iter().any(|(n, _)| *n == name) {
                    self.files.push((name, bytes));
                }
                path
            }
        };
        // One asset per (file, scale, use): MuJoCo scales meshes per asset, and
        // computes each asset's inertia. A visual mesh carries no mass, so its asset
        // takes the shell inertia, which open and flat meshes (a decal, a one-sided
        // surface) also have; their volume refused the whole robot.
        let key = format!(
            "{} {} {} {} {visual}",
            asset_file.display(),
            s[0],
            s[1],
            s[2]
        );
        let name = match self.mesh_names.get(&key) {
            Some(n) => n.clone(),
            None => {
                // Named by its file, so that MuJoCo's messages about it say which.
                let n = unique_name(&file_name, |n| {
                    self.mesh_names.values().any(|taken| taken == n)
                });
                // A mesh gruppo read goes into the MJCF itself, since MuJoCo cannot read the file.
                let data = match &decoded {
                    Some(m) => m.mjcf_attributes(),
                    None => format!("file=\"{}\"", xml_escape(&asset_file.display().to_string())),
                };
                let _ = writeln!(
                    self.assets,
                    "    <mesh name=\"{}\" {data} scale=\"{} {} {}\"{}/>",
                    xml_escape(&n),
                    s[0],
                    s[1],
                    s[2],
                    if visual { " inertia=\"shell\"" } else { "" }
                );
                self.mesh_names.insert(key.clone(), n.clone());
                n
            }
        };
        let bound = if visual {
            Bound::Sphere(0.0)
        } else {
            let points = self.mesh_points.entry(key).or_insert_with(|| {
                let points = match &decoded {
                    Some(m) => m
                        .vertices
                        .iter()
                        .map(|v| Vector3::from(v.map(f64::from)))
                        .collect(),
                    None => {
                        let bytes = match &file {
                            MeshFile::Disk(p) => std::borrow::Cow::Owned(std::fs::read(p).ok()?),
                            MeshFile::Embedded(_, b) => std::borrow::Cow::Borrowed(*b),
                        };
                        mesh_points(&bytes, &ext)?
                    }
                };
                let scaled = points
                    .into_iter()
                    .map(|p| p.component_mul(&Vector3::from(s)))
                    .collect();
                Some(std::rc::Rc::new(scaled))
            });
            points.clone().map_or(Bound::Sphere(0.0), Bound::Points)
        };
        Ok(Some((
            format!("type=\"mesh\" mesh=\"{}\"", xml_escape(&name)),
            bound,
        )))
    }

    /// The triangles of a mesh file that MuJoCo cannot read (COLLADA, and STL beyond its
    /// reader: [`crate::mesh`]), each file read once; `None` for one MuJoCo reads itself. The
    /// error says why the file could not be read, and whether this is the first time it is
    /// asked for.
    fn read_mesh(
        &mut self,
        file: &MeshFile,
        path: &Path,
        ext: &str,
    ) -> std::result::Result<Option<std::rc::Rc<crate::mesh::TriangleMesh>>, (String, bool)> {
        if ext != "dae" && ext != "stl" {
            return Ok(None);
        }
        if let Some(read) = self.read_meshes.get(path) {
            return read.clone().map_err(|why| (why, false));
        }
        let bytes = match file {
            MeshFile::Disk(p) => std::fs::read(p)
                .map(std::borrow::Cow::Owned)
                .map_err(|e| format!("cannot read: {e}")),
            MeshFile::Embedded(_, b) => Ok(std::borrow::Cow::Borrowed(*b)),
        };
        let read = bytes.and_then(|bytes| match ext {
            "dae" => crate::collada::read(&bytes).map(|m| Some(std::rc::Rc::new(m))),
            _ if crate::mesh::stl_beyond_mujoco(&bytes) => {
                crate::mesh::read_stl(&bytes).map(|m| Some(std::rc::Rc::new(m)))
            }
            _ => Ok(None),
        });
        self.read_meshes.insert(path.to_path_buf(), read.clone());
        read.map_err(|why| (why, true))
    }

    /// A name for geom `k` of its kind in `link`: the URDF's, or one made from the link's, and
    /// made unique, since URDF names collision and visual elements per link.
    fn geom_name(&mut self, given: Option<&str>, link: &str, kind: &str, k: usize) -> String {
        let name = given.map_or_else(|| format!("{link}_{kind}_{k}"), str::to_string);
        let name = unique_name(&name, |n| self.geom_names.contains(n));
        self.geom_names.insert(name.clone());
        name
    }

    /// Where joint `j` starts: 0 where its range holds 0, else the end of its range nearest 0,
    /// since a joint outside its range is thrown back by the limit on the first step; a
    /// `<mimic>` follower starts where its coupling puts it.
    fn start_value(&self, j: &urdf_rs::Joint) -> f64 {
        fn own(j: &urdf_rs::Joint) -> f64 {
            use urdf_rs::JointType as T;
            let (lo, hi) = (j.limit.lower, j.limit.upper);
            match j.joint_type {
                T::Revolute | T::Prismatic if hi > lo => 0.0_f64.clamp(lo, hi),
                _ => 0.0,
            }
        }
        let Some(m) = &j.mimic else {
            return own(j);
        };
        let leader = self.robot.joints.iter().find(|l| l.name == m.joint);
        m.offset.unwrap_or(0.0) + m.multiplier.unwrap_or(1.0) * leader.map_or(0.0, own)
    }

    /// Appends joint `j`'s start qpos values, in the layout of the elements
    /// [`Self::joint_elements`] wrote for it; `child` is its body's start pose.
    fn push_start(&mut self, j: &urdf_rs::Joint, child: Isometry3<f64>) {
        use urdf_rs::JointType as T;
        match j.joint_type {
            T::Fixed | T::Spherical => {}
            T::Floating => {
                let (t, q) = (child.translation.vector, child.rotation.quaternion());
                self.start.extend([t.x, t.y, t.z, q.w, q.i, q.j, q.k]);
            }
            T::Planar => self.start.extend([0.0; 3]),
            T::Revolute | T::Continuous | T::Prismatic => {
                let q = self.start_value(j);
                if q != 0.0 {
                    self.moved.push((j.name.clone(), q));
                }
                self.start.push(q);
            }
        }
    }

    fn joint_elements(&mut self, j: &urdf_rs::Joint, indent: &str, out: &mut String) -> Result<()> {
        use urdf_rs::JointType as T;
        let name = xml_escape(&j.name);
        let [ax, ay, az] = j.axis.xyz.0;
        let dynamics = j.dynamics.as_ref().map_or(String::new(), |d| {
            format!(" damping=\"{}\" frictionloss=\"{}\"", d.damping, d.friction)
        });
        let (lo, hi) = (j.limit.lower, j.limit.upper);
        let range = if hi > lo {
            format!(" range=\"{lo} {hi}\"")
        } else {
            String::new()
        };
        match j.joint_type {
            T::Fixed => return Ok(()),
            T::Floating => {
                writeln!(out, "{indent}<freejoint name=\"{name}\"/>")?;
                return Ok(());
            }
            T::Revolute => writeln!(out, "{indent}<joint name=\"{name}\" type=\"hinge\" axis=\"{ax} {ay} {az}\"{range}{dynamics}/>")?,
            T::Continuous => writeln!(out, "{indent}<joint name=\"{name}\" type=\"hinge\" axis=\"{ax} {ay} {az}\" limited=\"false\"{dynamics}/>")?,
            T::Prismatic => writeln!(out, "{indent}<joint name=\"{name}\" type=\"slide\" axis=\"{ax} {ay} {az}\"{range}{dynamics}/>")?,
            T::Planar => {
                // Two slides spanning the plane normal to the axis, and a hinge about it.
                let n = Vector3::new(ax, ay, az).normalize();
                let u = n.cross(&if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() }).normalize();
                let v = n.cross(&u);
                for (suffix, a) in [("x", u), ("y", v)] {
                    writeln!(out, "{indent}<joint name=\"{name}_{suffix}\" type=\"slide\" axis=\"{} {} {}\"{dynamics}/>", a.x, a.y, a.z)?;
                }
                writeln!(out, "{indent}<joint name=\"{name}\" type=\"hinge\" axis=\"{ax} {ay} {az}\" limited=\"false\"{dynamics}/>")?;
                return Ok(());
            }
            T::Spherical => return Err(self.err(format!("joint '{}': type 'spherical' is not supported", j.name))),
        }
        if let Some(m) = &j.mimic {
            // URDF's q = multiplier · q_leader + offset, as MuJoCo's joint coupling
            // q − q0 = a0 + a1 (q_leader − q0_leader); q0 is 0 for every converted joint. The
            // follower is driven through the coupling, so it gets no actuator.
            let (a1, a0) = (m.multiplier.unwrap_or(1.0), m.offset.unwrap_or(0.0));
            self.couplings.push(format!(
                "<joint name=\"mimic_{name}\" joint1=\"{name}\" joint2=\"{}\" polycoef=\"{a0} {a1} 0 0 0\"/>",
                xml_escape(&m.joint)
            ));
            return Ok(());
        }
        let effort = if j.limit.effort > 0.0 {
            j.limit.effort
        } else {
            self.no_effort.push(j.name.clone());
            self.opts.default_effort
        };
        self.actuators.push(match self.opts.actuator {
            ActuatorKind::Motor => format!(
                "<motor name=\"{name}\" joint=\"{name}\" gear=\"{effort}\" ctrlrange=\"-1 1\"/>"
            ),
            ActuatorKind::Position { kp, kv } => {
                let ctrl = if hi > lo { format!("{lo} {hi}") } else { "-3.1416 3.1416".into() };
                let kv = if kv > 0.0 { format!(" kv=\"{kv}\"") } else { String::new() };
                format!(
                    "<position name=\"{name}\" joint=\"{name}\" kp=\"{kp}\"{kv} ctrlrange=\"{ctrl}\" forcerange=\"-{effort} {effort}\"/>"
                )
            }
        });
        Ok(())
    }

    /// Emits link `l` as a body at the origin of `joint` (its pose in the parent body),
    /// recursing into its children; `world` is its pose at the zero configuration and at the
    /// start one.
    fn link(
        &mut self,
        l: usize,
        world: [Isometry3<f64>; 2],
        joint: Option<usize>,
        depth: usize,
        out: &mut String,
    ) -> Result<()> {
        let robot = self.robot;
        // Virtual links down from `l`, each with the joint below it, merged into one body
        // named for the link at the end of the chain.
        let mut chain = vec![(l, joint, world)];
        let (mut last, mut last_world) = (l, world);
        while let Some(j) = virtual_link_joint(robot, self.children, self.parent_joint, last) {
            last = self.link_ix[robot.joints[j].child.link.as_str()];
            last_world = self.child_world(last_world, j);
            chain.push((last, Some(j), last_world));
        }
        for (k, &(link, j, w)) in chain.iter().enumerate() {
            let tag = (k == 0).then_some(last);
            self.body(link, tag, w, j, depth, out)?;
        }
        if chain.len() > 1 {
            self.merged
                .extend(chain[..chain.len() - 1].iter().map(|c| (c.0, last)));
        }
        for &j in &self.children[last] {
            let c = self.link_ix[robot.joints[j].child.link.as_str()];
            self.link(c, self.child_world(last_world, j), Some(j), depth + 1, out)?;
        }
        writeln!(out, "{}</body>", "  ".repeat(depth))?;
        Ok(())
    }

    /// The zero-configuration and start poses of joint `j`'s child, from its parent's.
    fn child_world(&self, parent: [Isometry3<f64>; 2], j: usize) -> [Isometry3<f64>; 2] {
        let joint = &self.robot.joints[j];
        let origin = pose(&joint.origin);
        [
            parent[0] * origin,
            parent[1] * origin * motion(joint, self.start_value(joint)),
        ]
    }

    /// Emits link `l`'s body up to its children: the opening tag, its joint, inertial and
    /// geoms. Kept out of [`Self::link`]'s recursion, whose frames a 400-link chain stacks
    /// (a debug build overflowed a test thread's 2 MB with these locals in it).
    #[inline(never)]
    fn body(
        &mut self,
        l: usize,
        tag: Option<usize>,
        world: [Isometry3<f64>; 2],
        joint: Option<usize>,
        depth: usize,
        out: &mut String,
    ) -> Result<()> {
        let robot = self.robot;
        let link = &robot.links[l];
        let ind = "  ".repeat(depth);
        let inner = "  ".repeat(depth + 1);
        let local = joint.map_or(Isometry3::identity(), |j| pose(&robot.joints[j].origin));
        // `tag`: the link the opened body is named for; none for a link merged into the
        // body a virtual link above it opened.
        let name = tag.map(|t| xml_escape(&robot.links[t].name));
        match (name, joint) {
            (None, _) => {}
            (Some(name), None) => writeln!(out, "{ind}<body name=\"{name}\" pos=\"0 0 0\">")?,
            (Some(name), Some(_)) => {
                writeln!(out, "{ind}<body name=\"{name}\" {}>", pos_quat(&local))?
            }
        }
        if let Some(j) = joint {
            let j = &robot.joints[j];
            self.joint_elements(j, &inner, out)?;
            self.push_start(j, world[1]);
        }
        let inertial = &link.inertial;
        let body_inertial = match &self.lumps[l] {
            Lump::Own if inertial.mass.value > 0.0 => {
                // MJCF takes `fullinertia` only in the body frame: rotate the tensor,
                // I' = R I Rᵀ.
                let at = pose(&inertial.origin);
                let r = at.rotation.to_rotation_matrix();
                let tensor = inertia_tensor(&inertial.inertia);
                Some(Inertial {
                    mass: inertial.mass.value,
                    com: at.translation.vector,
                    tensor: r.matrix() * tensor * r.matrix().transpose(),
                })
            }
            Lump::Piece(piece) => Some(piece.clone()),
            Lump::Own | Lump::Dropped => None,
        };
        if let Some(Inertial {
            mass,
            com: p,
            tensor: t,
        }) = body_inertial
        {
            writeln!(
                out,
                "{inner}<inertial pos=\"{} {} {}\" mass=\"{}\" fullinertia=\"{} {} {} {} {} {}\"/>",
                p.x,
                p.y,
                p.z,
                mass,
                t[(0, 0)],
                t[(1, 1)],
                t[(2, 2)],
                t[(0, 1)],
                t[(0, 2)],
                t[(1, 2)]
            )?;
        }
        for (k, c) in link.collision.iter().enumerate() {
            if let Some((g, bound)) = self.geometry(&link.name, &c.geometry, false)? {
                let at = pose(&c.origin);
                for (low, w) in self.min_z.iter_mut().zip(world) {
                    *low = low.min(bound.lowest(&(w * at)));
                }
                let name = self.geom_name(c.name.as_deref(), &link.name, "collision", k);
                writeln!(
                    out,
                    "{inner}<geom name=\"{}\" {g} {}{} group=\"3\" rgba=\"0.5 0.5 0.5 0.4\"/>",
                    xml_escape(&name),
                    pos_quat(&at),
                    if self.massless[l] { " mass=\"0\"" } else { "" }
                )?;
            }
        }
        for (k, v) in link.visual.iter().enumerate() {
            if let Some((g, _)) = self.geometry(&link.name, &v.geometry, true)? {
                let rgba = v
                    .material
                    .as_ref()
                    .and_then(|m| {
                        m.color
                            .as_ref()
                            .map(|c| c.rgba.0)
                            .or_else(|| self.materials.get(m.name.as_str()).copied())
                    })
                    .unwrap_or([0.7, 0.7, 0.7, 1.0]);
                let name = self.geom_name(v.name.as_deref(), &link.name, "visual", k);
                writeln!(
                    out,
                    "{inner}<geom name=\"{}\" {g} {} contype=\"0\" conaffinity=\"0\" density=\"0\" group=\"1\" rgba=\"{} {} {} {}\"/>",
                    xml_escape(&name),
                    pos_quat(&pose(&v.origin)),
                    rgba[0],
                    rgba[1],
                    rgba[2],
                    rgba[3]
                )?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mesh_paths_are_relative_only_below_a_shared_folder() {
        let rel = |p: &str, d: &str| relative_below_root(Path::new(p), Path::new(d));
        assert_eq!(
            rel("/w/pkg/meshes/a.stl", "/w/pkg/mjcf"),
            Some(PathBuf::from("../meshes/a.stl"))
        );
        assert_eq!(
            rel("/w/pkg/meshes/a.stl", "/w/pkg"),
            Some(PathBuf::from("meshes/a.stl"))
        );
        assert_eq!(rel("/w/pkg/meshes/a.stl", "/tmp"), None);
        assert_eq!(rel("/a.stl", "/"), None);
    }
}
