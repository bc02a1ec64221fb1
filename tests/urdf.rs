//! The URDF converter on small inline robots.
use gruppo::sim::{JointKind, Model, ObjKind};
use gruppo::urdf::{convert_str, UrdfOptions};

fn robot(joints: &str, extra_links: &str) -> String {
    format!(
        r#"<robot name="r">
  <link name="base">
    <inertial><origin xyz="0 0 0.1" rpy="0 0 1.5707963267948966"/><mass value="2"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.3"/></inertial>
    <collision><geometry><box size="0.4 0.2 0.1"/></geometry></collision>
  </link>
  <link name="a"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <collision><geometry><cylinder radius="0.02" length="0.2"/></geometry></collision></link>
  <link name="b"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual></link>
  <link name="sensor_frame"/>
  {extra_links}
  {joints}
  <gazebo reference="a"><material>Gazebo/Red</material></gazebo>
</robot>"#
    )
}

const JOINTS: &str = r#"
  <joint name="j_rev" type="revolute"><parent link="base"/><child link="a"/><origin xyz="0.1 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-0.5" upper="1.0" effort="7" velocity="3"/><dynamics damping="0.3" friction="0.05"/></joint>
  <joint name="j_slide" type="prismatic"><parent link="a"/><child link="b"/><origin xyz="0 0 -0.2"/>
    <axis xyz="0 0 1"/><limit lower="-0.1" upper="0.1" effort="20" velocity="1"/></joint>
  <joint name="j_fixed" type="fixed"><parent link="base"/><child link="sensor_frame"/><origin xyz="0 0 0.05"/></joint>"#;

fn convert(text: &str) -> anyhow::Result<gruppo::urdf::Conversion> {
    convert_str(
        text,
        std::path::Path::new("."),
        "inline.urdf",
        &UrdfOptions::default(),
    )
}

fn compile(text: &str) -> Model {
    let c = convert(text).unwrap();
    Model::from_xml_str("converted", &c.mjcf).unwrap_or_else(|e| panic!("{e:#}\n{}", c.mjcf))
}

#[test]
fn joints_limits_actuators_and_fixed_links_survive() {
    let m = compile(&robot(JOINTS, ""));
    // root free joint + 2 moving joints; the fixed link is fused into its parent.
    assert_eq!(m.names(ObjKind::Joint), ["root", "j_rev", "j_slide"]);
    assert_eq!(m.joint_kind(0), JointKind::Free);
    assert_eq!(m.joint_kind(1), JointKind::Hinge);
    assert_eq!(m.joint_kind(2), JointKind::Slide);
    assert_eq!(m.names(ObjKind::Body), ["world", "base", "a", "b"]);
    assert_eq!(m.names(ObjKind::Actuator), ["j_rev", "j_slide"]);
    assert_eq!(m.ctrl_range(), vec![[-1.0, 1.0], [-1.0, 1.0]]);
    assert_eq!(m.nsensor(), 3);
    assert_eq!(m.sensor("imu_quat").unwrap().1, 4);
    assert_eq!(m.nq(), 7 + 2);
}

#[test]
fn mjcf_keeps_axes_ranges_gears_and_rotated_inertia() {
    let c = convert(&robot(JOINTS, "")).unwrap();
    let x = &c.mjcf;
    assert!(x.contains(r#"name="j_rev" type="hinge" axis="0 1 0" range="-0.5 1" damping="0.3" frictionloss="0.05""#), "{x}");
    assert!(
        x.contains(r#"name="j_slide" type="slide" axis="0 0 1" range="-0.1 0.1""#),
        "{x}"
    );
    assert!(x.contains(r#"gear="7""#) && x.contains(r#"gear="20""#));
    // The inertial frame is yawed by 90°: ixx and iyy swap in the body frame.
    assert!(x.contains(r#"mass="2" fullinertia="0.2"#), "{x}");
    assert!(
        c.notes.iter().any(|n| n.contains("ignored 1 <gazebo>")),
        "{:?}",
        c.notes
    );
    // The base starts with its lowest collision point just above the floor.
    assert!(x.contains(r#"<body name="base" pos="0 0 "#));
    // MuJoCo's own URDF import reads compiler hints from `<mujoco>`; this conversion sets
    // its own, and says so.
    let hinted = robot(
        JOINTS,
        r#"<mujoco><compiler meshdir="../meshes"/></mujoco>"#,
    );
    let c = convert(&hinted).unwrap();
    assert!(
        c.notes
            .contains(&"inline.urdf: ignored 1 <gazebo>, 1 <mujoco>".to_string()),
        "{:?}",
        c.notes
    );
}

#[test]
fn bad_robots_name_the_joint_or_link() {
    let err = |text: String| format!("{:#}", convert(&text).err().unwrap());
    let e = err(robot(&JOINTS.replace("prismatic", "screw"), ""));
    assert!(
        e.contains("joint 'j_slide'") && e.contains("unknown joint type 'screw'"),
        "{e}"
    );
    let e = err(robot(
        &JOINTS.replace(r#"<axis xyz="0 1 0"/>"#, r#"<axis xyz="0 0 0"/>"#),
        "",
    ));
    assert!(e.contains("joint 'j_rev': axis has zero length"), "{e}");
    let e = err(robot(
        &JOINTS.replace(r#"<parent link="a"/>"#, r#"<parent link="ghost"/>"#),
        "",
    ));
    assert!(
        e.contains("joint 'j_slide'") && e.contains("'ghost'"),
        "{e}"
    );
    for (from, to, want) in [
        (
            r#"lower="-0.5" upper="1.0""#,
            r#"lower="1.0" upper="-0.5""#,
            "joint 'j_rev': limit lower = 1 is above upper = -0.5",
        ),
        (
            r#"effort="7""#,
            r#"effort="-7""#,
            "joint 'j_rev': limit effort = -7, expected >= 0",
        ),
        (
            r#"damping="0.3""#,
            r#"damping="-0.3""#,
            "joint 'j_rev': dynamics damping = -0.3",
        ),
        (
            r#"<mass value="1"/>"#,
            r#"<mass value="-1"/>"#,
            "link 'a': mass -1, expected",
        ),
        (
            r#"<axis xyz="0 1 0"/>"#,
            r#"<axis xyz="0 NaN 0"/>"#,
            r#"<axis xyz="0 NaN 0">: NaN is not a finite number"#,
        ),
        (
            r#"<box size="0.4 0.2 0.1"/>"#,
            r#"<box size="0.4 inf 0.1"/>"#,
            "inf is not a finite number",
        ),
    ] {
        let e = err(robot(&JOINTS.replace(from, to), "").replacen(from, to, 1));
        assert!(e.contains(want), "{from} -> {to}: {e}");
    }
    // urdf-rs's messages name no element: the element it cannot read alone is named
    // (faults as pybullet_data's own robots have them).
    for (from, to, want) in [
        (
            r#"<origin xyz="0.1 0 0"/>"#,
            r#"<origin xyz="0.1 0 0" rpy="-3.14159 1.57079 0 0"/>"#,
            "invalid URDF: joint 'j_rev': Wrong vector element count, expected 3 found 4 for \
             [-3.14159 1.57079 0 0]",
        ),
        (
            r#"lower="-0.5""#,
            r#"lower="-0.5.""#,
            "invalid URDF: joint 'j_rev': invalid float literal",
        ),
        (
            r#"<cylinder radius="0.02" length="0.2"/>"#,
            r#"<plane normal="0 0 1"/>"#,
            "invalid URDF: link 'a': unknown variant `plane`, expected one of `box`, \
             `cylinder`, `capsule`, `sphere`, `mesh`",
        ),
        (
            r#"<sphere radius="0.03"/></geometry>"#,
            r#"<sphere radius="0.03"/><material name="grey"/></geometry>"#,
            "invalid URDF: link 'b': Expected token XmlEvent::EndElement { name, .. }, found \
             StartElement(material, [name -> grey])",
        ),
    ] {
        let text = robot(JOINTS, "").replacen(from, to, 1);
        assert_ne!(text, robot(JOINTS, ""), "{from}");
        let e = err(text);
        assert_eq!(e, format!("inline.urdf: {want}"));
    }
    // With a namespace declared (as xacro's output has), the reader's message held its whole
    // namespace table.
    let declared = robot(JOINTS, "")
        .replace(
            r#"<sphere radius="0.03"/></geometry>"#,
            r#"<sphere radius="0.03"/><material name="grey"/></geometry>"#,
        )
        .replace(
            r#"<robot name="r">"#,
            r#"<robot name="r" xmlns:xacro="http://www.ros.org/wiki/xacro">"#,
        );
    assert_eq!(
        err(declared),
        "inline.urdf: invalid URDF: link 'b': Expected token XmlEvent::EndElement { name, .. }, \
         found StartElement(material, [name -> grey])"
    );
    let e = err(r#"<robot name="torus"><deformable name="t"/></robot>"#.to_string());
    assert_eq!(
        e,
        "inline.urdf: the URDF has no <link> (a <deformable> is pybullet's soft body, which is \
         not a robot); expected a robot of links and joints"
    );
    let cycle = format!(
        "{JOINTS}\n  <joint name=\"back\" type=\"fixed\"><parent link=\"b\"/><child link=\"base\"/></joint>"
    );
    let e = err(robot(&cycle, ""));
    assert!(e.contains("cycle"), "{e}");
    assert!(e.starts_with("inline.urdf:"), "{e}");

    // A frame without mass hung on a moving joint: refused by name, and so is one with a
    // massless child welded to it (MuJoCo's message named an element of the converted MJCF,
    // which the user never sees).
    let moving = JOINTS.replace(
        r#"<joint name="j_fixed" type="fixed">"#,
        r#"<joint name="j_fixed" type="continuous"><axis xyz="0 0 1"/>"#,
    );
    let e = err(robot(&moving, ""));
    assert!(
        e.ends_with(
            "link 'sensor_frame': joint 'j_fixed' moves it, but it has no mass (no <inertial> \
             mass and no collision geometry); give it an <inertial>, or make 'j_fixed' fixed"
        ),
        "{e}"
    );
    let welded = r#"<joint name="weld" type="fixed"><parent link="sensor_frame"/><child link="lens"/></joint>"#;
    let e = err(robot(
        &format!("{moving}{welded}"),
        r#"<link name="lens"/>"#,
    ));
    assert!(
        e.ends_with(
            "link 'sensor_frame': joint 'j_fixed' moves it, but it has no mass (no <inertial> \
             mass and no collision geometry, in it or in the links fixed to it); give it an \
             <inertial>, or make 'j_fixed' fixed"
        ),
        "{e}"
    );
    // With a mass in the welded link the piece loads, fused or kept as bodies.
    let heavy = r#"<link name="lens"><inertial><mass value="0.1"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>"#;
    let text = robot(&format!("{moving}{welded}"), heavy);
    Model::from_urdf_str("inline.urdf", &text, &UrdfOptions::default()).unwrap();
    let kept = UrdfOptions {
        keep_fixed_links: true,
        ..UrdfOptions::default()
    };
    Model::from_urdf_str("inline.urdf", &text, &kept).unwrap();

    // A floating base of mass 0 (pybullet's convention for a fixed base) is named, with the
    // way to fix it in place; hung from a root link `world`, the same robot loads.
    let weightless = robot(JOINTS, "")
        .replace(r#"<mass value="2"/>"#, r#"<mass value="0"/>"#)
        .replace(
            r#"<collision><geometry><box size="0.4 0.2 0.1"/></geometry></collision>"#,
            "",
        );
    assert_eq!(
        weightless.matches("<collision>").count(),
        1,
        "only link a's is left"
    );
    let e = err(weightless.clone());
    assert!(
        e.ends_with(
            "link 'base': the robot's base floats free (it gets a free joint), but it has no \
             mass (no <inertial> mass and no collision geometry, in it or in the links fixed to \
             it); give it an <inertial>, or fix \
             it in place as the child of a fixed joint from a root link named 'world' \
             (pybullet fixes a base of mass 0; URDF has no such rule)"
        ),
        "{e}"
    );
    let pinned = weightless.replace(
        "<link name=\"base\">",
        "<link name=\"world\"/><joint name=\"pin\" type=\"fixed\"><parent link=\"world\"/><child link=\"base\"/></joint><link name=\"base\">",
    );
    Model::from_urdf_str("inline.urdf", &pinned, &UrdfOptions::default()).unwrap();
}

#[test]
fn meshes_resolve_package_paths_and_skip_unloadable_visuals() {
    let dir = super::cli::tempdir("urdf-mesh");
    let pkg = dir.join("my_pkg");
    std::fs::create_dir_all(pkg.join("meshes")).unwrap();
    let stl = crate::repo("models/quadruped/meshes/head.stl");
    std::fs::copy(stl, pkg.join("meshes/part.stl")).unwrap();
    std::fs::write(pkg.join("meshes/part.ply"), "ply").unwrap();
    std::fs::write(pkg.join("meshes/broken.dae"), "<COLLADA>").unwrap();
    let links = r#"<link name="m"><inertial><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
      <visual><geometry><mesh filename="package://my_pkg/meshes/part.stl"/></geometry></visual>
      <visual><geometry><mesh filename="package://my_pkg/meshes/part.ply"/></geometry></visual>
      <visual><geometry><mesh filename="package://my_pkg/meshes/broken.dae"/></geometry></visual>
      <visual><geometry><mesh filename="package://my_pkg/meshes/broken.dae" scale="2 2 2"/></geometry></visual></link>"#;
    let joints = format!(
        "{JOINTS}\n  <joint name=\"jm\" type=\"continuous\"><parent link=\"b\"/><child link=\"m\"/><axis xyz=\"1 0 0\"/></joint>"
    );
    let text = robot(&joints, links);
    let elsewhere = std::path::Path::new("/");
    let opts = UrdfOptions {
        package_paths: vec![("my_pkg".into(), pkg.clone())],
        ..Default::default()
    };
    let c = convert_str(&text, elsewhere, "pkg.urdf", &opts).unwrap();
    assert!(c.mjcf.contains("part.stl"), "{}", c.mjcf);
    assert!(
        c.notes.iter().any(|n| n
            == &format!(
                "warning: pkg.urdf: skipped 1 visual mesh (gruppo loads STL, OBJ, MSH and \
                 COLLADA): '{}' (link 'm')",
                pkg.join("meshes/part.ply").display()
            )),
        "{:?}",
        c.notes
    );
    // A COLLADA file that does not parse is skipped with one warning, however often it is
    // used.
    let broken: Vec<&String> = c
        .notes
        .iter()
        .filter(|n| n.contains("broken.dae"))
        .collect();
    assert_eq!(broken.len(), 1, "{:?}", c.notes);
    assert!(
        broken[0].starts_with(&format!(
            "warning: pkg.urdf: link 'm': skipped visual mesh '{}': not valid COLLADA: ",
            pkg.join("meshes/broken.dae").display()
        )),
        "{}",
        broken[0]
    );
    let m = Model::from_xml_str("pkg", &c.mjcf).unwrap();
    assert_eq!(m.nu(), 3);
    // Without the package path the reference cannot resolve, and the error says how to fix it.
    let e = format!(
        "{:#}",
        convert_str(&text, elsewhere, "pkg.urdf", &UrdfOptions::default())
            .err()
            .unwrap()
    );
    assert!(
        e.contains("link 'm'") && e.contains("`gruppo convert --package-path my_pkg=DIR`"),
        "{e}"
    );
    // A package beside the URDF (pybullet's Panda: `package://meshes/...` for the folder
    // `meshes` beside it), or beside a folder above it (a ROS workspace's sibling package),
    // resolves without a package path.
    let sibling = dir.join("robot_description/urdf");
    std::fs::create_dir_all(&sibling).unwrap();
    for urdf_dir in [dir.to_path_buf(), sibling] {
        let c = convert_str(&text, &urdf_dir, "pkg.urdf", &UrdfOptions::default()).unwrap();
        let m = Model::from_xml_str("pkg", &c.mjcf).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(m.nu(), 3, "{}", urdf_dir.display());
    }
    // A package path that lacks the file is named as the place looked in.
    let wrong = UrdfOptions {
        package_paths: vec![("my_pkg".into(), pkg.join("meshes"))],
        ..Default::default()
    };
    let e = format!(
        "{:#}",
        convert_str(&text, elsewhere, "pkg.urdf", &wrong)
            .err()
            .unwrap()
    );
    assert!(
        e.ends_with(&format!(
            "cannot resolve 'package://my_pkg/meshes/part.stl': no file 'meshes/part.stl' under \
             --package-path my_pkg={}",
            pkg.join("meshes").display()
        )),
        "{e}"
    );
    // A missing mesh file is an error naming the file.
    let missing = text.replace("part.stl", "gone.stl");
    let e = format!(
        "{:#}",
        convert_str(&missing, &pkg, "pkg.urdf", &opts)
            .err()
            .unwrap()
    );
    assert!(e.contains("gone.stl"), "{e}");
    // A visual file missing at a path (not a package) is skipped with one warning: the
    // physics is whole without it (ManiSkill's Panda files lack their visual .dae files).
    let gone = text.replace("package://my_pkg/meshes/part.stl", "meshes/gone.dae");
    let c = convert_str(&gone, &pkg, "pkg.urdf", &opts).unwrap_or_else(|e| panic!("{e:#}"));
    assert!(
        c.notes.iter().any(|n| n
            == "warning: pkg.urdf: skipped 1 visual mesh (no such file): 'meshes/gone.dae' \
                (link 'm')"),
        "{:?}",
        c.notes
    );
    Model::from_xml_str("pkg", &c.mjcf).unwrap_or_else(|e| panic!("{e:#}"));
}

/// A tetrahedron in millimetres, its faces wound outwards, in a node that turns it 90° about
/// z and then moves it 100 mm up; its `Y_UP` tag is ignored, as RViz ignores it.
const TETRA_DAE: &str = include_str!("data/tetra_mm.dae");

#[test]
fn textures_are_dropped_even_without_a_file_as_ros_reads_them() {
    // urdf-rs requires a texture's filename; urdfdom, and iCub's and Romeo's files, do not.
    let links = r#"<link name="m"><inertial><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
      <visual><geometry><sphere radius="0.05"/></geometry>
        <material name="painted"><texture /><color rgba="0.1 0.2 0.3 1"/></material></visual>
      <visual><geometry><sphere radius="0.05"/></geometry>
        <material name="skin"><texture filename="skin.png"></texture><color rgba="0.4 0.5 0.6 1"/></material></visual></link>"#;
    let joints = format!(
        "{JOINTS}\n  <joint name=\"jm\" type=\"continuous\"><parent link=\"b\"/><child link=\"m\"/><axis xyz=\"1 0 0\"/></joint>"
    );
    let c = convert(&robot(&joints, links)).unwrap_or_else(|e| panic!("{e:#}"));
    for rgba in ["0.1 0.2 0.3 1", "0.4 0.5 0.6 1"] {
        assert!(c.mjcf.contains(&format!("rgba=\"{rgba}\"")), "{}", c.mjcf);
    }
    assert!(!c.mjcf.contains("texture"), "{}", c.mjcf);
}

#[test]
fn collada_and_ascii_stl_meshes_collide_in_metres_in_their_node_frame() {
    let dir = super::cli::tempdir("urdf-dae");
    std::fs::write(dir.join("tetra.dae"), TETRA_DAE).unwrap();
    let links = r#"<link name="m"><inertial><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
      <visual><geometry><mesh filename="tetra.dae"/></geometry></visual>
      <collision><geometry><mesh filename="tetra.dae" scale="1 1 2"/></geometry></collision></link>"#;
    let joints = format!(
        "{JOINTS}\n  <joint name=\"jm\" type=\"fixed\"><parent link=\"base\"/><child link=\"m\"/><origin xyz=\"0 0 -1\"/></joint>"
    );
    let text = robot(&joints, links);
    let opts = UrdfOptions {
        keep_fixed_links: true,
        ..Default::default()
    };
    let c = convert_str(&text, &dir, "dae.urdf", &opts).unwrap();
    // The MJCF holds the mesh itself, so it compiles with no file beside it.
    assert!(!c.mjcf.contains("file="), "{}", c.mjcf);
    assert!(
        c.notes.iter().all(|n| !n.contains("tetra")),
        "{:?}",
        c.notes
    );
    let m = Model::from_xml_str("dae", &c.mjcf).unwrap_or_else(|e| panic!("{e:#}"));
    let body = m
        .names(ObjKind::Body)
        .iter()
        .position(|b| b == "m")
        .unwrap();
    let meshes: Vec<Vec<[f64; 3]>> = m
        .geoms()
        .into_iter()
        .filter(|g| g.body == body)
        .map(|g| match g.shape {
            gruppo::sim::GeomShape::Mesh { vertices, .. } => {
                let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    g.quat[0], g.quat[1], g.quat[2], g.quat[3],
                ));
                let mut corners: Vec<[f64; 3]> = vertices
                    .iter()
                    .map(|v| {
                        let p = q * nalgebra::Vector3::from(v.map(f64::from))
                            + nalgebra::Vector3::from(g.pos);
                        // To the micrometre, so that rounding residues do not reorder them.
                        p.map(|x| (x * 1e6).round() / 1e6).into()
                    })
                    .collect();
                corners.sort_by(|a, b| a.partial_cmp(b).unwrap());
                corners
            }
            other => panic!("{other:?}"),
        })
        .collect();
    // Turned 90° about z ((x, y) -> (-y, x)), moved 0.1 m up; the collision one is scaled
    // by 2 in z.
    let visual = [
        [-0.1, 0.0, 0.1],
        [0.0, 0.0, 0.1],
        [0.0, 0.0, 0.2],
        [0.0, 0.1, 0.1],
    ];
    let collision = visual.map(|[x, y, z]| [x, y, 2.0 * z]);
    assert_eq!(meshes.len(), 2);
    // The converter writes a link's collision geoms before its visual ones.
    for (got, want) in meshes.iter().zip([collision, visual]) {
        for (g, w) in got.iter().zip(want) {
            assert!(
                g.iter().zip(w).all(|(a, b)| (a - b).abs() < 1e-6),
                "{got:?} != {want:?}"
            );
        }
    }
    // The base is placed so that the robot's lowest point, the collision mesh's lowest
    // corner (0.2 m above its link, which is 1 m below the base), starts 0.01 m above the
    // floor.
    let base_z = m.qpos0()[2];
    assert!((base_z - (1.0 - 0.2 + 0.01)).abs() < 1e-6, "{base_z}");
    // An ASCII STL file, which MuJoCo's STL reader refuses, is read the same way.
    let corners = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
    let at = [
        [0.0, 0.0, 0.1],
        [0.1, 0.0, 0.1],
        [0.0, 0.1, 0.1],
        [0.0, 0.0, 0.2],
    ];
    let mut ascii = String::from("solid tetra\n");
    for t in corners {
        ascii.push_str("facet normal 0 0 0\nouter loop\n");
        for k in t {
            let [x, y, z] = at[k];
            ascii.push_str(&format!("vertex {x} {y} {z}\n"));
        }
        ascii.push_str("endloop\nendfacet\n");
    }
    std::fs::write(dir.join("tetra.stl"), ascii + "endsolid tetra\n").unwrap();
    let stl = text.replace("tetra.dae\" scale", "tetra.stl\" scale");
    let c = convert_str(&stl, &dir, "stl.urdf", &opts).unwrap();
    assert!(
        c.mjcf.contains("<mesh name=\"tetra.stl\" vertex="),
        "{}",
        c.mjcf
    );
    Model::from_xml_str("stl", &c.mjcf).unwrap_or_else(|e| panic!("{e:#}"));
    // A collision mesh that does not parse is an error naming its link and file.
    std::fs::write(
        dir.join("bad.dae"),
        TETRA_DAE.replace("1 2 3</p>", "1 2 7</p>"),
    )
    .unwrap();
    let bad = text.replace(
        "<mesh filename=\"tetra.dae\" scale",
        "<mesh filename=\"bad.dae\" scale",
    );
    let e = format!(
        "{:#}",
        convert_str(&bad, &dir, "dae.urdf", &opts).err().unwrap()
    );
    assert_eq!(
        e,
        format!(
            "dae.urdf: link 'm': collision mesh '{}': <triangles> names vertex 7 of 4",
            dir.join("bad.dae").display()
        )
    );
}

#[test]
fn a_collision_mesh_too_small_for_its_volume_takes_its_surface_inertia() {
    // The tetrahedron at 1e-4 of its size, edges of 10 µm: MuJoCo refuses its volume.
    let dir = super::cli::tempdir("urdf-shell");
    std::fs::write(dir.join("tetra.dae"), TETRA_DAE).unwrap();
    let links = r#"<link name="m"><inertial><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
      <collision><geometry><mesh filename="tetra.dae" scale="1e-4 1e-4 1e-4"/></geometry></collision></link>"#;
    let joints = format!(
        "{JOINTS}\n  <joint name=\"jm\" type=\"continuous\"><parent link=\"b\"/><child link=\"m\"/><axis xyz=\"1 0 0\"/></joint>"
    );
    let text = robot(&joints, links);
    let c = convert_str(&text, &dir, "tiny.urdf", &UrdfOptions::default()).unwrap();
    let e = format!(
        "{:#}",
        Model::compile_conversion("tiny.urdf", &c).err().unwrap()
    );
    assert!(e.contains("mesh volume is too small: tetra.dae"), "{e}");
    let (m, repairs) = Model::compile_conversion_apart("tiny.urdf", &c).unwrap();
    assert_eq!(repairs.shelled, vec!["tetra.dae".to_string()]);
    assert_eq!(
        repairs.notes("tiny.urdf")[0].as_deref(),
        Some(
            "tiny.urdf: collision mesh 'tetra.dae' encloses too small a volume for MuJoCo (is \
             it inside out?), so it takes the inertia of its surface"
        )
    );
    assert_eq!(m.nu(), 3);
    // `convert` writes the repair into its MJCF; other meshes keep their volume's inertia.
    std::fs::write(dir.join("tiny.urdf"), &text).unwrap();
    let (code, _, err) = super::cli::gruppo_in(&dir, &["convert", "tiny.urdf", "-o", "t.xml"]);
    assert_eq!(code, 0, "{err}");
    let written = std::fs::read_to_string(dir.join("t.xml")).unwrap();
    assert!(
        written.contains("scale=\"0.0001 0.0001 0.0001\" inertia=\"shell\"/>"),
        "{written}"
    );
    Model::load(&dir.join("t.xml")).unwrap();
    let whole = convert_str(
        &text.replace("1e-4 1e-4 1e-4", "1 1 1"),
        &dir,
        "t.urdf",
        &UrdfOptions::default(),
    )
    .unwrap();
    let (_, repairs) = Model::compile_conversion_apart("t.urdf", &whole).unwrap();
    assert!(repairs.shelled.is_empty());
}

#[test]
fn embedded_meshes_compile_with_no_file_on_disk() {
    static FILES: &[(&str, &[u8])] = &[(
        "virtual/part.stl",
        include_bytes!("../models/quadruped/meshes/head.stl"),
    )];
    // The same embedded file through package:// and a relative name, at two scales.
    let links = r#"<link name="m"><inertial><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
      <visual><geometry><mesh filename="package://any_pkg/virtual/part.stl"/></geometry></visual>
      <visual><geometry><mesh filename="virtual/part.stl" scale="2 2 2"/></geometry></visual></link>"#;
    let joints = format!(
        "{JOINTS}\n  <joint name=\"jm\" type=\"continuous\"><parent link=\"b\"/><child link=\"m\"/><axis xyz=\"1 0 0\"/></joint>"
    );
    let text = robot(&joints, links);
    let nowhere = std::path::Path::new("/nonexistent");
    let opts = UrdfOptions {
        embedded: FILES,
        ..Default::default()
    };
    let c = convert_str(&text, nowhere, "embedded.urdf", &opts).unwrap();
    assert_eq!(c.files.len(), 1, "{:?}", c.files.iter().map(|f| f.0));
    assert_eq!(
        c.mjcf.matches("file=\"virtual/part.stl\"").count(),
        2,
        "{}",
        c.mjcf
    );
    let m = Model::from_urdf_str("embedded.urdf", &text, &opts).unwrap();
    assert_eq!(m.nu(), 3);
    assert_eq!(m.sha256, gruppo::sim::sha256_hex(text.as_bytes()));
    // Without the embedded file, MuJoCo finds the mesh nowhere.
    let e = format!("{:#}", Model::from_xml_str("bare", &c.mjcf).err().unwrap());
    assert!(e.contains("part.stl"), "{e}");
    // Nor does the converter, without the embedded list.
    assert!(convert_str(&text, nowhere, "embedded.urdf", &UrdfOptions::default()).is_err());
}

#[test]
fn a_chain_too_deep_for_mujoco_is_refused_naming_its_link() {
    // A chain of `n` links, each hanging from the one before.
    let chain = |n: usize| {
        let link = |i| {
            format!("<link name=\"l{i}\"><inertial><mass value=\"1\"/><inertia ixx=\"0.01\" ixy=\"0\" ixz=\"0\" iyy=\"0.01\" iyz=\"0\" izz=\"0.01\"/></inertial><collision><geometry><sphere radius=\"0.01\"/></geometry></collision></link>")
        };
        let joint = |i| {
            format!("<joint name=\"j{i}\" type=\"revolute\"><parent link=\"l{i}\"/><child link=\"l{}\"/><origin xyz=\"0 0 0.02\"/><axis xyz=\"0 1 0\"/><limit lower=\"-1\" upper=\"1\" effort=\"1\" velocity=\"1\"/></joint>", i + 1)
        };
        let links: String = (0..n).map(link).collect();
        let joints: String = (0..n - 1).map(joint).collect();
        format!("<robot name=\"chain\">{links}{joints}</robot>")
    };
    // 100,000 links overflowed the converter's stack and aborted the process.
    let e = format!("{:#}", convert(&chain(5_000)).err().unwrap());
    assert!(
        e.contains("link 'l400' is 401 links deep from the root; at most 400"),
        "{e}"
    );
    // The deepest accepted chain compiles.
    assert_eq!(compile(&chain(400)).nu(), 399);
}

#[test]
fn a_mimic_joint_follows_its_leader_and_has_no_actuator() {
    // A two-finger gripper on the test robot's base: the right finger mirrors the left one.
    let finger = |name: &str, x: f64, mimic: &str| {
        format!(
            r#"<joint name="{name}" type="prismatic"><parent link="base"/><child link="{name}_link"/>
    <origin xyz="{x} 0 0.1"/><axis xyz="1 0 0"/><limit lower="-0.04" upper="0.04" effort="10" velocity="1"/>{mimic}</joint>"#
        )
    };
    let links = |names: &[&str]| {
        names
            .iter()
            .map(|n| format!(r#"<link name="{n}_link"><inertial><mass value="0.1"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>"#))
            .collect::<String>()
    };
    let gripper = |mimic: &str| {
        robot(
            &(JOINTS.to_string() + &finger("left", 0.05, "") + &finger("right", -0.05, mimic)),
            &links(&["left", "right"]),
        )
    };
    let c = convert(&gripper(
        r#"<mimic joint="left" multiplier="-1" offset="0.01"/>"#,
    ))
    .unwrap();
    assert!(
        !c.notes.iter().any(|n| n.contains("mimic")),
        "{:?}",
        c.notes
    );
    let m = Model::from_xml_str("gripper", &c.mjcf).unwrap();
    assert_eq!(m.names(ObjKind::Actuator), ["j_rev", "j_slide", "left"]);

    // Held in the air (no gravity, a fixed base), the follower tracks -left + 0.01 while the
    // motor drives the leader across its range.
    // The follower starts where its offset puts it.
    let key = c.mjcf.split("<key name=\"home\" qpos=\"").nth(1).unwrap();
    assert!(key.starts_with("0 0 "), "{key}");
    assert!(key.contains(" 0 0.01\"/>"), "{key}");
    let mjcf = c.mjcf.split("  <keyframe>").next().unwrap().to_string() + "</mujoco>\n";
    let mjcf = mjcf.replace(r#"<freejoint name="root"/>"#, "").replace(
        r#"<option timestep="0.002""#,
        r#"<option gravity="0 0 0" timestep="0.002""#,
    );
    let m = Model::from_xml_str("gripper", &mjcf).unwrap();
    let (left, right) = (
        m.joint_addr(m.id(ObjKind::Joint, "left").unwrap()).0,
        m.joint_addr(m.id(ObjKind::Joint, "right").unwrap()).0,
    );
    let mut sim = gruppo::sim::Sim::new(&m).unwrap();
    for ctrl in [0.3, -0.3] {
        sim.ctrl_mut()[2] = ctrl;
        sim.step(300);
        let q = sim.qpos();
        assert!(q[left].abs() > 0.02, "the leader moved: {}", q[left]);
        assert!(
            (q[right] - (0.01 - q[left])).abs() < 2e-3,
            "left {} right {}",
            q[left],
            q[right]
        );
    }

    // Bad couplings are refused, naming the joint.
    let err = |mimic: &str| format!("{:#}", convert(&gripper(mimic)).err().unwrap());
    let e = err(r#"<mimic joint="ghost"/>"#);
    assert!(
        e.contains("joint 'right': <mimic> names joint 'ghost', which does not exist"),
        "{e}"
    );
    let e = err(r#"<mimic joint="right"/>"#);
    assert!(
        e.contains("joint 'right': <mimic> names the joint itself"),
        "{e}"
    );
    let e = err(r#"<mimic joint="left" multiplier="nan"/>"#);
    assert!(
        e.contains("joint 'right': <mimic> multiplier is NaN; expected a finite number"),
        "{e}"
    );
    let fixed = robot(
        &(JOINTS.to_string()
            + &finger("left", 0.05, "")
            + r#"<joint name="weld" type="fixed"><parent link="base"/><child link="right_link"/><mimic joint="left"/></joint>"#),
        &links(&["left", "right"]),
    );
    // A reduced model's fixed gripper keeps its <mimic> (Talos): nothing to couple, so it is
    // ignored with a note (it was refused).
    let c = convert(&fixed).unwrap();
    assert!(
        c.notes
            .contains(&"inline.urdf: joint 'weld' is fixed, so its <mimic> is ignored".to_string()),
        "{:?}",
        c.notes
    );
    assert!(!c.mjcf.contains("<equality>"), "{}", c.mjcf);
    let planar = fixed.replace(
        r#"<joint name="weld" type="fixed">"#,
        r#"<joint name="weld" type="planar"><axis xyz="0 0 1"/>"#,
    );
    assert_ne!(planar, fixed);
    let e = format!("{:#}", convert(&planar).err().unwrap());
    assert!(
        e.contains("joint 'weld': <mimic> on a joint that is not revolute"),
        "{e}"
    );
}

#[test]
fn a_joint_whose_range_excludes_zero_starts_at_its_nearest_end_without_a_kick() {
    // A knee that cannot straighten, as on Unitree's legs (calf range [-2.7, -0.9]), on a
    // shin that hangs below it; the slide's range holds 0, so it stays there.
    let shin = r#"<link name="shin"><inertial><origin xyz="0 0 -0.15"/><mass value="0.5"/>
      <inertia ixx="0.004" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.0001"/></inertial>
    <collision><origin xyz="0 0 -0.15"/><geometry><cylinder radius="0.02" length="0.3"/></geometry></collision></link>"#;
    let joints = r#"
  <joint name="knee" type="revolute"><parent link="base"/><child link="shin"/><origin xyz="0.1 0 -0.1"/>
    <axis xyz="0 1 0"/><limit lower="-2.7" upper="-0.9" effort="7" velocity="3"/></joint>
  <joint name="j_slide" type="prismatic"><parent link="base"/><child link="b"/><origin xyz="0 0 0.2"/>
    <axis xyz="0 0 1"/><limit lower="-0.1" upper="0.1" effort="20" velocity="1"/></joint>
  <joint name="a_fixed" type="fixed"><parent link="base"/><child link="a"/></joint>
  <joint name="frame_fixed" type="fixed"><parent link="base"/><child link="sensor_frame"/></joint>"#;
    let c = convert(&robot(joints, shin)).unwrap();
    assert!(
        c.notes.iter().any(|n| n
            == "inline.urdf: 1 joint starts off 0, at keyframe 'home' (0 is outside the range, \
                or the joint followed moves it): knee = -0.9"),
        "{:?}",
        c.notes
    );
    let m = Model::from_xml_str("knee", &c.mjcf).unwrap_or_else(|e| panic!("{e:#}\n{}", c.mjcf));
    assert_eq!(m.names(ObjKind::Key), ["home"]);
    let key = m.key_qpos(0).expect("a keyframe").to_vec();
    let (knee, knee_dof) = m.joint_addr(m.id(ObjKind::Joint, "knee").unwrap());
    let slide = m.joint_addr(m.id(ObjKind::Joint, "j_slide").unwrap()).0;
    assert_eq!(key.len(), m.nq());
    assert_eq!((key[knee], key[slide]), (-0.9, 0.0));
    assert_eq!(key[3..7], [1.0, 0.0, 0.0, 0.0]);
    // The bent shin reaches less far down, so the base starts lower than at the zero pose.
    assert!(key[2] < m.qpos0()[2] - 0.03, "{} {}", key[2], m.qpos0()[2]);

    // From the keyframe the robot falls as one piece; from the zero pose the limit throws
    // the knee back into its range.
    let knee_speed_after_20_ms = |start: &[f64]| {
        let mut sim = gruppo::sim::Sim::new(&m).unwrap();
        sim.qpos_mut().copy_from_slice(start);
        sim.forward();
        sim.step(10);
        sim.qvel()[knee_dof].abs()
    };
    assert!(knee_speed_after_20_ms(&key) < 0.05);
    assert!(knee_speed_after_20_ms(m.qpos0()) > 1.0);

    // A robot whose every range holds 0 gets no keyframe, as before.
    let c = convert(&robot(JOINTS, "")).unwrap();
    assert!(!c.mjcf.contains("<keyframe>"), "{}", c.mjcf);
}

#[test]
fn names_that_mujoco_reserves_or_sees_twice_are_handled() {
    // ROS's fixed frame: a root link named `world` is MuJoCo's world body. Its fixed joint
    // hangs the robot from the world where the joint puts it, with no free joint (MuJoCo
    // refused the converted MJCF: "repeated name 'world' in body").
    let hung = |ty: &str| {
        robot(
            &format!(
                r#"{JOINTS}<joint name="to_world" type="{ty}"><parent link="world"/><child link="base"/><origin xyz="0 0 0.5"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="3" velocity="1"/></joint>"#
            ),
            r#"<link name="world"/>"#,
        )
    };
    let m = compile(&hung("fixed"));
    assert_eq!(m.names(ObjKind::Joint), ["j_rev", "j_slide"]);
    assert_eq!(m.names(ObjKind::Actuator), ["j_rev", "j_slide"]);
    let mut sim = gruppo::sim::Sim::new(&m).unwrap();
    sim.forward();
    let base = m.id(ObjKind::Body, "base").unwrap();
    assert_eq!(sim.xpos()[3 * base + 2], 0.5);
    assert_eq!(m.sensor("imu_quat").unwrap().1, 4);
    // A revolute joint from the world turns the robot about it.
    let m = compile(&hung("revolute"));
    assert_eq!(m.names(ObjKind::Joint), ["to_world", "j_rev", "j_slide"]);
    assert_eq!(m.joint_kind(0), JointKind::Hinge);
    // A floating joint from the world is the usual free base, placed on the floor.
    let floating = convert(&hung("floating")).unwrap().mjcf;
    let plain = convert(&robot(JOINTS, "")).unwrap().mjcf;
    assert_eq!(floating, plain);

    let refused = |text: &str| format!("{:#}", convert(text).expect_err("refused"));
    let world_with_mass = hung("fixed").replace(
        r#"<link name="world"/>"#,
        r#"<link name="world"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>"#,
    );
    assert!(
        refused(&world_with_mass).starts_with(
            "inline.urdf: link 'world': a root link named 'world' is the fixed world frame"
        ),
        "{}",
        refused(&world_with_mass)
    );
    let world_inside = robot(&JOINTS.replace("\"sensor_frame\"", "\"world\""), "")
        .replace(r#"<link name="sensor_frame"/>"#, r#"<link name="world"/>"#);
    assert!(
        refused(&world_inside)
            .starts_with("inline.urdf: link 'world': only the root link may be named 'world'"),
        "{}",
        refused(&world_inside)
    );

    let floating_inside = robot(&JOINTS.replace("\"prismatic\"", "\"floating\""), "");
    assert_eq!(
        refused(&floating_inside),
        "inline.urdf: joint 'j_slide': a floating joint must come from the root link 'world' \
         (MuJoCo gives free joints to top-level bodies only); the root link floats without one"
    );

    // A joint named `root` keeps its name, and the free joint takes another; a collision
    // named `floor` keeps its name, and so does the second of two collisions named alike.
    let named = robot(&JOINTS.replace("\"j_rev\"", "\"root\""), "")
        .replace(
            "<collision><geometry><box",
            r#"<collision name="floor"><geometry><box"#,
        )
        .replace(
            r#"<collision><geometry><cylinder"#,
            r#"<collision name="part"><geometry><sphere radius="0.01"/></geometry></collision><collision name="part"><geometry><cylinder"#,
        );
    let c = convert(&named).unwrap();
    let m = Model::from_xml_str("named", &c.mjcf).unwrap_or_else(|e| panic!("{e:#}\n{}", c.mjcf));
    assert_eq!(m.names(ObjKind::Joint), ["root_1", "root", "j_slide"]);
    assert_eq!(m.names(ObjKind::Actuator), ["root", "j_slide"]);
    for g in ["floor_1", "floor", "part", "part_1"] {
        assert!(
            c.mjcf.contains(&format!("<geom name=\"{g}\"")),
            "{g}: {}",
            c.mjcf
        );
    }

    // Names the URDF itself repeats are named in the error, not by the MJCF's elements.
    let twice = robot(JOINTS, r#"<link name="b"/>"#);
    assert_eq!(refused(&twice), "inline.urdf: link 'b' is defined twice");
    let twice = robot(
        &(JOINTS.to_string()
            + r#"<joint name="j_slide" type="fixed"><parent link="base"/><child link="c"/></joint>"#),
        r#"<link name="c"/>"#,
    );
    assert_eq!(
        refused(&twice),
        "inline.urdf: joint 'j_slide' is defined twice"
    );
}

#[test]
fn position_servos_take_a_damping_gain() {
    // One hinge of a robot fixed in the air, stepped toward the top of its range: the servo's
    // damping (`--kv`) takes out the overshoot that stiffness alone leaves. Contacts are off,
    // since a base fixed to the world collides with its children's geoms.
    let servo = |kv: f64| {
        let opts = UrdfOptions {
            actuator: gruppo::urdf::ActuatorKind::Position { kp: 5.0, kv },
            ..Default::default()
        };
        let c = convert_str(
            &robot(JOINTS, ""),
            std::path::Path::new("."),
            "s.urdf",
            &opts,
        )
        .unwrap();
        let mjcf = c
            .mjcf
            .replace(r#"<freejoint name="root"/>"#, "")
            .replace(
                r#"<option timestep="0.002" integrator="implicitfast"/>"#,
                r#"<option gravity="0 0 0" timestep="0.002" integrator="implicitfast"><flag contact="disable"/></option>"#,
            );
        (
            c.mjcf.contains(&format!(r#"kp="5" kv="{kv}""#)),
            Model::from_xml_str("s", &mjcf).unwrap(),
        )
    };
    let overshoot = |m: &Model| {
        let q = m.joint_addr(m.id(ObjKind::Joint, "j_rev").unwrap()).0;
        let mut sim = gruppo::sim::Sim::new(m).unwrap();
        sim.ctrl_mut()[0] = 0.5;
        (0..1000)
            .map(|_| {
                sim.step(1);
                sim.qpos()[q] - 0.5
            })
            .fold(f64::MIN, f64::max)
    };
    let (written, damped) = servo(0.5);
    assert!(written);
    let (written, undamped) = servo(0.0);
    assert!(!written, "no kv attribute without damping");
    let (with, without) = (overshoot(&damped), overshoot(&undamped));
    assert!(without > 0.1 && with < 0.5 * without, "{with} {without}");
}

#[test]
fn a_urdf_by_another_name_is_converted_and_a_xacro_file_is_refused() {
    let dir = super::cli::tempdir("urdf-names");
    // MuJoCo's loader reads a `<robot>` file itself, bare: no actuators, floor or free base.
    let text = format!(
        "<?xml version=\"1.0\"?>\n<!-- exported -->\n{}",
        robot(JOINTS, "")
    );
    for name in ["robot.xml", "robot.urdf.xacro"] {
        let path = dir.join(name);
        std::fs::write(&path, &text).unwrap();
        let m = gruppo::sim::Model::load(&path).unwrap();
        assert_eq!(
            m.names(ObjKind::Joint),
            ["root", "j_rev", "j_slide"],
            "{name}"
        );
        assert_eq!(m.nu(), 2, "{name}");
    }
    // xacro's output keeps its input's namespace declaration (Unitree's, Franka's and KUKA's
    // published URDFs all have it): plain URDF still, which loads.
    let declared = text.replace(
        "<robot name=\"r\">",
        "<robot name=\"r\" xmlns:xacro=\"http://www.ros.org/wiki/xacro\">",
    );
    assert_ne!(declared, text);
    let expanded = dir.join("expanded.urdf");
    std::fs::write(&expanded, &declared).unwrap();
    assert_eq!(gruppo::sim::Model::load(&expanded).unwrap().nu(), 2);
    // A macro, a property substitution or a `$(find ...)` left in it is refused.
    let with_macro = declared.replace(
        "<link name=\"a\">",
        "<xacro:property name=\"m\" value=\"1\"/><link name=\"a\">",
    );
    let with_property = declared.replace("<mass value=\"1\"/>", "<mass value=\"${m}\"/>");
    let with_find = declared.replace("name=\"a\"", "name=\"$(arg prefix)a\"");
    for (k, xacro_text) in [with_macro, with_property, with_find].iter().enumerate() {
        assert_ne!(xacro_text, &declared, "variant {k}");
        let xacro = dir.join(format!("robot{k}.xacro"));
        std::fs::write(&xacro, xacro_text).unwrap();
        let e = format!("{:#}", gruppo::sim::Model::load(&xacro).err().unwrap());
        assert_eq!(
            e,
            format!(
                "{0}: a xacro file (it uses xacro macros), not plain URDF; expand it first, \
                 e.g. `xacro {0} > robot.urdf`",
                xacro.display()
            ),
            "variant {k}"
        );
    }
    // MJCF still loads as MJCF.
    let m =
        gruppo::sim::Model::load(std::path::Path::new(crate::repo("models/cartpole.xml"))).unwrap();
    assert_eq!(m.nu(), 1);
}

#[test]
fn an_inertia_no_rigid_body_has_is_named_or_balanced() {
    // Principal moments 0.1, 0.1, 0.5: MuJoCo refused it naming a body of the converted
    // MJCF and its own `balanceinertia`, which the user cannot set.
    let unphysical = robot(JOINTS, "").replace(
        r#"<link name="a"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>"#,
        r#"<link name="a"><inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.5"/>"#,
    );
    assert_ne!(unphysical, robot(JOINTS, ""));
    let e = format!("{:#}", convert(&unphysical).expect_err("refused"));
    assert_eq!(
        e,
        "inline.urdf: link 'a': <inertia> has principal moments 0.1, 0.1, 0.5, and no rigid \
         body has one above the sum of the other two; correct it in the URDF, or convert with \
         --balance-inertia (the config key urdf_balance_inertia = true for train, bench, rollout, \
         eval and replay; MuJoCo then gives the link the mean of the three)"
    );
    let opts = UrdfOptions {
        balance_inertia: true,
        ..Default::default()
    };
    let c = convert_str(&unphysical, std::path::Path::new("."), "inline.urdf", &opts).unwrap();
    let m = Model::from_xml_str("balanced", &c.mjcf).unwrap();
    let a = m.id(ObjKind::Body, "a").unwrap();
    for moment in m.body_inertia()[a] {
        assert!(
            (moment - 0.7 / 3.0).abs() < 1e-9,
            "{:?}",
            m.body_inertia()[a]
        );
    }
    // A tensor that is not positive definite cannot be balanced, and a massless link's
    // tensor is not used.
    let negative = unphysical.replace(
        r#"ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.5""#,
        r#"ixx="0.1" ixy="0.3" ixz="0" iyy="0.1" iyz="0" izz="0.5""#,
    );
    let e = format!(
        "{:#}",
        convert_str(&negative, std::path::Path::new("."), "inline.urdf", &opts)
            .expect_err("refused")
    );
    assert!(e.contains("link 'a': <inertia> has principal moments -0.2, 0.4, 0.5; expected all of them positive"), "{e}");
    // A zero moment (pybullet's random objects: `izz="0"`) is refused here too, where MuJoCo
    // said "error 'inertia must have positive eigenvalues' in fullinertia".
    let flat = unphysical.replace(
        r#"ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.5""#,
        r#"ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="0""#,
    );
    assert_ne!(flat, unphysical);
    let e = format!("{:#}", convert(&flat).expect_err("refused"));
    assert!(
        e.ends_with(
            "link 'a': <inertia> has principal moments 0, 1, 1; expected all of them positive"
        ),
        "{e}"
    );
    let massless = negative.replace(
        r#"<link name="a"><inertial><mass value="1"/>"#,
        r#"<link name="a"><inertial><mass value="0"/>"#,
    );
    assert!(convert(&massless).is_ok());
}

#[test]
fn a_singular_inertia_on_a_fixed_frame_goes_into_its_rigid_piece() {
    // Unitree's Go1 and B1, HyQ and ANYmal B hang the robot from a root `base` of 1e-6 kg
    // whose tensor (every entry 1e-6) is singular, with the trunk fixed below it; Baxter
    // and Talos have sensor frames with mass and no inertia. MuJoCo refused each tensor,
    // though the body it fuses the piece into is sound.
    let trunk = r#"<link name="trunk"><inertial><origin xyz="0.02 0 0.01"/><mass value="3"/>
      <inertia ixx="0.05" ixy="0.001" ixz="0" iyy="0.2" iyz="0" izz="0.2"/></inertial></link>
  <joint name="to_trunk" type="fixed"><parent link="base"/><child link="trunk"/><origin xyz="0 0 0.03" rpy="0 0.1 0"/></joint>"#;
    let root = r#"<inertial><origin xyz="0 0 0.1" rpy="0 0 1.5707963267948966"/><mass value="2"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.3"/></inertial>"#;
    assert!(robot(JOINTS, "").contains(root));
    let with_base = |inertial: &str| robot(JOINTS, trunk).replace(root, inertial);
    let singular = with_base(
        r#"<inertial><mass value="1e-6"/><inertia ixx="1e-6" ixy="1e-6" ixz="1e-6" iyy="1e-6" iyz="1e-6" izz="1e-6"/></inertial>"#,
    );
    // The same dummy with a sound tensor of the same size, which MuJoCo fuses itself.
    let sound = with_base(
        r#"<inertial><mass value="1e-6"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>"#,
    );
    convert(&singular).unwrap_or_else(|e| panic!("refused: {e:#}"));
    for keep_fixed_links in [false, true] {
        let opts = UrdfOptions {
            keep_fixed_links,
            ..UrdfOptions::default()
        };
        let lumped = Model::from_urdf_str("inline.urdf", &singular, &opts).unwrap();
        let fused = Model::from_urdf_str("inline.urdf", &sound, &opts).unwrap();
        let base = |m: &Model| m.id(ObjKind::Body, "base").unwrap();
        let (lb, fb) = (base(&lumped), base(&fused));
        let piece = |m: &Model, b: usize| {
            let mut mass = m.body_mass()[b];
            if keep_fixed_links {
                mass += m.body_mass()[m.id(ObjKind::Body, "trunk").unwrap()];
            }
            mass
        };
        assert!(
            (piece(&lumped, lb) - 3.000001).abs() < 1e-9,
            "{}",
            piece(&lumped, lb)
        );
        assert!((piece(&fused, fb) - 3.000001).abs() < 1e-9);
        if !keep_fixed_links {
            // The fused body's principal moments: the same to within the dummy's 1e-6.
            let (a, b) = (lumped.body_inertia()[lb], fused.body_inertia()[fb]);
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-5, "{a:?} {b:?}");
            }
        }
    }
    // A piece whose links add up to no rigid body either is still refused, by the link.
    let flat = r#"<inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="0"/></inertial>"#;
    let alone = robot(JOINTS, "").replace(root, flat);
    let e = format!("{:#}", convert(&alone).expect_err("refused"));
    assert!(
        e.ends_with(
            "link 'base': <inertia> has principal moments 0, 1, 1; expected all of them positive"
        ),
        "{e}"
    );
}

#[test]
fn massless_links_between_two_joints_merge_into_the_body_below() {
    // A 3-DoF hip as URDFs build it (example-robot-data's human model): two massless links
    // with no geometry between three revolute joints. MuJoCo refused the massless bodies.
    let hip = |virtual_inertial: &str| {
        let joint = |name: &str, parent: &str, child: &str, axis: &str, origin: &str| {
            format!(
                r#"<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>{origin}
    <axis xyz="{axis}"/><limit lower="-2" upper="2" effort="5" velocity="3"/></joint>"#
            )
        };
        let links = format!(
            r#"<link name="v1">{virtual_inertial}</link><link name="v2">{virtual_inertial}</link>
  <link name="thigh"><inertial><origin xyz="0 0 -0.2"/><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.002"/></inertial>
    <collision><origin xyz="0 0 -0.2"/><geometry><capsule radius="0.03" length="0.3"/></geometry></collision></link>"#
        );
        let joints = [
            joint(
                "hip_z",
                "base",
                "v1",
                "0 0 1",
                r#"<origin xyz="0.1 -0.05 -0.1" rpy="0.2 0 0"/>"#,
            ),
            joint("hip_x", "v1", "v2", "1 0 0", ""),
            joint("hip_y", "v2", "thigh", "0 1 0", ""),
        ]
        .join("\n");
        robot(&format!("{JOINTS}\n{joints}"), &links)
    };
    let bare = hip("");
    let c = convert(&bare).unwrap();
    assert!(
        c.notes.contains(
            &"inline.urdf: 2 massless links between two joints are merged with the link below, \
              whose body holds both joints (MuJoCo refuses a moving body without mass): 'v1' \
              into 'thigh', 'v2' into 'thigh'"
                .to_string()
        ),
        "{:?}",
        c.notes
    );
    let merged = Model::from_urdf_str("inline.urdf", &bare, &UrdfOptions::default()).unwrap();
    // The same chain with virtual links of 1e-9 kg, which MuJoCo takes as bodies of their own.
    let tiny = r#"<inertial><mass value="1e-9"/><inertia ixx="1e-12" ixy="0" ixz="0" iyy="1e-12" iyz="0" izz="1e-12"/></inertial>"#;
    let chain = Model::from_urdf_str("inline.urdf", &hip(tiny), &UrdfOptions::default()).unwrap();
    assert_eq!(merged.nbody() + 2, chain.nbody());
    assert_eq!(merged.names(ObjKind::Joint), chain.names(ObjKind::Joint));
    assert_eq!(
        merged.names(ObjKind::Actuator),
        chain.names(ObjKind::Actuator)
    );
    // The thigh's pose is the chain's at any hip angles.
    let thigh_pose = |m: &Model| {
        let mut sim = gruppo::sim::Sim::new(m).unwrap();
        let names = m.names(ObjKind::Joint);
        let hip: Vec<usize> = ["hip_z", "hip_x", "hip_y"]
            .iter()
            .map(|n| names.iter().position(|j| j == n).unwrap())
            .collect();
        // qpos: the free joint's 7, then one per hinge or slide, in joint order.
        for (&j, q) in hip.iter().zip([0.7, -0.4, 1.1]) {
            sim.qpos_mut()[7 + j - 1] = q;
        }
        sim.forward();
        let b = m.id(ObjKind::Body, "thigh").unwrap();
        let (p, r) = (
            &sim.xpos()[3 * b..3 * b + 3],
            &sim.xquat()[4 * b..4 * b + 4],
        );
        [p.to_vec(), r.to_vec()].concat()
    };
    let (a, b) = (thigh_pose(&merged), thigh_pose(&chain));
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-9, "{a:?}\n{b:?}");
    }
    // A virtual link whose child joint starts away from its origin is not merged, and is
    // refused as before.
    let offset = bare.replace(
        r#"<child link="v2"/>"#,
        r#"<child link="v2"/><origin xyz="0 0 -0.01"/>"#,
    );
    assert_ne!(offset, bare);
    let e = format!("{:#}", convert(&offset).expect_err("refused"));
    assert!(
        e.contains("link 'v1': joint 'hip_z' moves it, but it has no mass"),
        "{e}"
    );
}

#[test]
fn a_visual_of_size_zero_is_skipped_and_a_collision_of_size_zero_is_named() {
    // pybullet's Laikago gives each toe a visual sphere of radius 0; MuJoCo refused the whole
    // robot with "size 0 must be positive in geom Element name 'toeFR_visual_0'".
    let sphere = r#"<visual><geometry><sphere radius="0.03"/></geometry></visual>"#;
    assert!(robot(JOINTS, "").contains(sphere));
    let with = |geometry: &str| robot(JOINTS, "").replace(sphere, geometry);
    let c = convert(&with(
        r#"<visual><geometry><sphere radius="0.0"/></geometry></visual>"#,
    ))
    .unwrap();
    assert!(
        c.notes.contains(
            &"warning: inline.urdf: skipped 1 visual shape of size 0, which draws nothing: \
              link 'b'"
                .to_string()
        ),
        "{:?}",
        c.notes
    );
    let m = Model::from_xml_str("converted", &c.mjcf).unwrap();
    assert_eq!(m.nu(), 2);
    assert_eq!(
        m.geoms().len(),
        compile(&robot(JOINTS, "")).geoms().len() - 1
    );
    let err = |text: String| format!("{:#}", convert(&text).err().unwrap());
    for (geometry, want) in [
        (r#"<sphere radius="0"/>"#, "collision sphere has radius 0"),
        (r#"<box size="0.1 0 0.1"/>"#, "collision box has size 0"),
        (
            r#"<cylinder radius="0.1" length="-1"/>"#,
            "collision cylinder has length -1",
        ),
    ] {
        let e = err(with(&format!(
            "<collision><geometry>{geometry}</geometry></collision>"
        )));
        assert!(
            e.ends_with(&format!("link 'b': {want}; expected a size above 0")),
            "{geometry}: {e}"
        );
    }
}

#[test]
fn a_flat_visual_mesh_loads_and_mesh_errors_name_the_file() {
    let dir = super::cli::tempdir("urdf-flat-mesh");
    // Two triangles in one plane: a decal, with no volume.
    let decal = [
        [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]],
        [[0.1, 0.0, 0.0], [0.1, 0.1, 0.0], [0.0, 0.1, 0.0]],
    ];
    let stl = binary_stl(&decal);
    std::fs::write(dir.join("decal.stl"), stl).unwrap();
    let with = |geometry: &str| {
        robot(JOINTS, "").replace(
            r#"<visual><geometry><sphere radius="0.03"/></geometry></visual>"#,
            geometry,
        )
    };
    let load = |text: &str| {
        let c = convert_str(text, &dir, "decal.urdf", &UrdfOptions::default())?;
        Model::compile_conversion("decal.urdf", &c)
    };
    // MuJoCo refused the whole robot for the decal's volume ("mesh volume is too small:
    // mesh_0"), though a visual mesh carries no mass.
    let m = load(&with(
        r#"<visual><geometry><mesh filename="decal.stl"/></geometry></visual>"#,
    ))
    .unwrap();
    assert_eq!(m.nu(), 2);
    // As collision geometry it has no convex hull, and the message names the file and no line
    // of the MJCF the user never sees.
    let e = format!(
        "{:#}",
        load(&with(
            r#"<collision><geometry><mesh filename="decal.stl"/></geometry></collision>"#
        ))
        .err()
        .unwrap()
    );
    assert!(
        e.starts_with(
            "decal.urdf: model load failed: Error: mesh 'decal.stl' has coplanar vertices"
        ),
        "{e}"
    );
    assert!(!e.contains("line"), "{e}");
    let e = format!(
        "{:#}",
        load(&with(
            r#"<visual><geometry><mesh filename="decal.stl" scale="1 0 1"/></geometry></visual>"#
        ))
        .err()
        .unwrap()
    );
    assert_eq!(
        e,
        format!(
            "decal.urdf: link 'b': mesh '{}' has scale 1 0 1; expected no factor of 0",
            dir.join("decal.stl").display()
        )
    );
    // MuJoCo's OBJ reader names no file for a face whose normal index is out of bounds
    // (pybullet's table_square.obj): the mesh that fails alone is named.
    std::fs::write(
        dir.join("bad.obj"),
        "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nvn 0 0 1\n\
         f 1//1 3//1 2//1\nf 1//1 2//1 4//1\nf 1//9 4//9 3//9\nf 2//1 3//1 4//1\n",
    )
    .unwrap();
    std::fs::copy(
        crate::repo("models/quadruped/meshes/head.stl"),
        dir.join("good.stl"),
    )
    .unwrap();
    let two = with(
        r#"<visual><geometry><mesh filename="good.stl"/></geometry></visual>
        <visual><geometry><mesh filename="bad.obj"/></geometry></visual>"#,
    );
    let e = format!("{:#}", load(&two).err().unwrap());
    assert_eq!(
        e,
        "decal.urdf: model load failed: Error: mesh 'bad.obj': Invalid model: mesh_facenormal \
         normal index out of bounds."
    );
}

#[test]
fn links_that_touch_in_the_start_pose_do_not_collide_with_each_other() {
    // Link b's collision sphere starts inside the base's box, two joints away (MuJoCo
    // filters only parent and child): CAD meshes that meet at a joint, as in pybullet's
    // Laikago, whose thighs start inside its chassis.
    let b_visual = r#"<visual><geometry><sphere radius="0.03"/></geometry></visual>"#;
    let inside = robot(JOINTS, "").replace(
        b_visual,
        r#"<collision><origin xyz="0 0 0.2"/><geometry><sphere radius="0.05"/></geometry></collision>"#,
    );
    assert_ne!(inside, robot(JOINTS, ""));
    let c = convert(&inside).unwrap();
    let touching = Model::compile_conversion("inline.urdf", &c).unwrap();
    let pair = vec![("base".to_string(), "b".to_string())];
    assert_eq!(touching.start_contacts().unwrap(), pair);
    let (apart, repairs) = Model::compile_conversion_apart("inline.urdf", &c).unwrap();
    let excluded = repairs.excluded;
    assert_eq!(excluded, pair);
    assert!(apart.start_contacts().unwrap().is_empty());
    assert_eq!(
        gruppo::sim::start_contacts_note("inline.urdf", &excluded).unwrap(),
        "inline.urdf: 1 pair of links touches in the start pose, so its collisions are \
         excluded (as if they were one piece): 'base'-'b'"
    );
    // With zero torques, the contact threw the slide joint on the first step; apart, the
    // robot only falls. Loading the URDF excludes the pair as compiling it apart does.
    let first_speed = |m: &Model| {
        let mut sim = gruppo::sim::Sim::new(m).unwrap();
        sim.step(10);
        sim.qvel()[6..].iter().fold(0.0f64, |a, v| a.max(v.abs()))
    };
    let loaded = Model::from_urdf_str("inline.urdf", &inside, &UrdfOptions::default()).unwrap();
    assert!(first_speed(&touching) > 1.0, "{}", first_speed(&touching));
    assert!(first_speed(&loaded) < 1e-6, "{}", first_speed(&loaded));
    // `convert` writes the exclusion into its MJCF, so that the file steps as the URDF does.
    let dir = super::cli::tempdir("urdf-apart");
    std::fs::write(dir.join("r.urdf"), &inside).unwrap();
    let (code, _, err) = super::cli::gruppo_in(&dir, &["convert", "r.urdf", "-o", "r.xml"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("r.urdf: 1 pair of links touches in the start pose"),
        "{err}"
    );
    let written = std::fs::read_to_string(dir.join("r.xml")).unwrap();
    assert!(
        written.contains(r#"<exclude body1="base" body2="b"/>"#),
        "{written}"
    );
    let m = Model::load(&dir.join("r.xml")).unwrap();
    assert!(m.start_contacts().unwrap().is_empty());
    // A robot whose links start apart converts to the same MJCF as before.
    let plain = convert(&robot(JOINTS, "")).unwrap();
    let (_, repairs) = Model::compile_conversion_apart("inline.urdf", &plain).unwrap();
    assert_eq!(repairs, gruppo::sim::Repairs::default());
    let none = repairs.excluded;
    assert_eq!(
        gruppo::urdf::exclude_contacts(&plain.mjcf, &none),
        plain.mjcf
    );
}

#[test]
fn a_robot_on_collision_meshes_starts_just_above_the_floor() {
    // A leg whose collision mesh is a box reaching 0.2 m below the joint. The floor placement
    // took a mesh's lowest point as its origin, so this robot started 0.12 m inside the
    // floor, and the contacts threw it up on the first step.
    let dir = super::cli::tempdir("urdf-mesh-feet");
    let corner = |i: usize| {
        [
            if i & 4 == 0 { -0.05 } else { 0.05 },
            if i & 2 == 0 { -0.05 } else { 0.05 },
            if i & 1 == 0 { -0.2 } else { 0.0 },
        ]
    };
    #[rustfmt::skip]
    let faces = [
        [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
        [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
    ];
    let binary = binary_stl(&faces.map(|f| f.map(corner)));
    let mut obj: String = (0..8)
        .map(|i| format!("v {} {} {}\n", corner(i)[0], corner(i)[1], corner(i)[2]))
        .collect();
    obj += &faces
        .map(|f| format!("f {} {} {}\n", f[0] + 1, f[1] + 1, f[2] + 1))
        .concat();
    std::fs::write(dir.join("binary.stl"), binary).unwrap();
    std::fs::write(dir.join("foot.obj"), obj).unwrap();
    for (file, scale, z) in [
        ("binary.stl", "1 1 1", 0.21),
        ("foot.obj", "1 1 1", 0.21),
        ("binary.stl", "1 1 0.5", 0.11),
    ] {
        let text = format!(
            r#"<robot name="r"><link name="base"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
<collision><geometry><box size="0.1 0.1 0.02"/></geometry></collision></link>
<link name="leg"><inertial><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
<collision><geometry><mesh filename="{file}" scale="{scale}"/></geometry></collision></link>
<joint name="j" type="revolute"><parent link="base"/><child link="leg"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"#
        );
        let c = convert_str(&text, &dir, "feet.urdf", &UrdfOptions::default()).unwrap();
        let m = Model::compile_conversion("feet.urdf", &c).unwrap();
        assert!(
            (m.qpos0()[2] - z).abs() < 1e-4,
            "{file} {scale}: {}",
            m.qpos0()[2]
        );
        // Nothing touches the floor at the start.
        let mut sim = gruppo::sim::Sim::new(&m).unwrap();
        sim.forward();
        sim.step(1);
        assert!(
            sim.qvel()[2] < 0.0,
            "{file}: it falls, not thrown up: {}",
            sim.qvel()[2]
        );
    }
}

/// A binary STL of `triangles` (normals left 0: MuJoCo computes its own).
fn binary_stl(triangles: &[[[f64; 3]; 3]]) -> Vec<u8> {
    let mut stl = vec![0u8; 80];
    stl.extend((triangles.len() as u32).to_le_bytes());
    for t in triangles {
        stl.extend([0u8; 12]);
        stl.extend(t.iter().flatten().flat_map(|x| (*x as f32).to_le_bytes()));
        stl.extend([0u8; 2]);
    }
    stl
}

#[test]
fn a_link_without_inertial_weighs_nothing_where_its_piece_has_mass() {
    // ANYmal D's layout: the base link has collision geometry and no <inertial>; its mass is
    // in a link fixed to it. MuJoCo gave the base its box's mass at 1000 kg/m³ on top (33 kg
    // of the 45 kg here).
    let text = r#"<robot name="r">
  <link name="base"><collision><geometry><box size="0.8 0.16 0.26"/></geometry></collision></link>
  <link name="base_inertia"><inertial><mass value="8.27"/><inertia ixx="0.06" ixy="0" ixz="0" iyy="0.46" iyz="0" izz="0.47"/></inertial></link>
  <joint name="to_inertia" type="fixed"><parent link="base"/><child link="base_inertia"/></joint>
  <link name="leg"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <collision><geometry><cylinder radius="0.03" length="0.2"/></geometry></collision></link>
  <joint name="hip" type="revolute"><parent link="base"/><child link="leg"/><origin xyz="0.3 0 0"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="5" velocity="1"/></joint>
  <link name="wheel"><collision><geometry><sphere radius="0.05"/></geometry></collision></link>
  <joint name="spin" type="continuous"><parent link="leg"/><child link="wheel"/><origin xyz="0 0 -0.1"/><axis xyz="0 1 0"/></joint>
</robot>"#;
    let kept = UrdfOptions {
        keep_fixed_links: true,
        ..Default::default()
    };
    let c = convert_str(text, std::path::Path::new("."), "inline.urdf", &kept).unwrap();
    let m = Model::from_xml_str("anymal", &c.mjcf).unwrap_or_else(|e| panic!("{e:#}\n{}", c.mjcf));
    let mass = |m: &Model, b: &str| m.body_mass()[m.id(ObjKind::Body, b).unwrap()];
    assert_eq!(
        (mass(&m, "base"), mass(&m, "base_inertia"), mass(&m, "leg")),
        (0.0, 8.27, 1.0)
    );
    // Fused (the default), the base carries the mass of the link fixed to it.
    let fused = compile(text);
    assert_eq!((mass(&fused, "base"), mass(&fused, "leg")), (8.27, 1.0));
    // The wheel's joint has no <limit>, so its motor's gear is the default effort.
    assert!(
        c.notes.contains(
            &"inline.urdf: joint 'spin' has no effort limit; its actuator is given 1 (N·m, or N \
              on a slide)"
                .to_string()
        ),
        "{:?}",
        c.notes
    );
    // A moving link with nothing of mass in its piece would be refused by MuJoCo with no
    // mass, so it keeps its geometry's, and the conversion says so.
    let sphere = 1000.0 * 4.0 / 3.0 * std::f64::consts::PI * 0.05f64.powi(3);
    assert!(
        (mass(&m, "wheel") - sphere).abs() < 1e-9,
        "{}",
        mass(&m, "wheel")
    );
    assert!(
        c.notes.contains(
            &"inline.urdf: link 'wheel' has no <inertial>, and no link fixed to it has one; \
              MuJoCo gives it the mass of its collision geometry, at 1000 kg/m³"
                .to_string()
        ),
        "{:?}",
        c.notes
    );
}

#[test]
fn links_fixed_to_their_parents_are_fused_unless_kept_or_fixed_to_the_world() {
    // Three massive fixed frames on each moving link, as CAD exports and ROS packages hang
    // sensor and mounting frames: fused, the robot has the bodies of its moving links only,
    // the same mass, geoms and dynamics.
    let mut frames = String::new();
    let mut joints = String::from(JOINTS);
    for parent in ["base", "a", "b"] {
        for k in 0..3 {
            let name = format!("{parent}_frame{k}");
            frames += &format!(
                r#"<link name="{name}"><inertial><origin xyz="0.01 0 0"/><mass value="0.1"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial><collision><origin xyz="0.02 0 0"/><geometry><sphere radius="0.01"/></geometry></collision></link>"#
            );
            joints += &format!(
                r#"<joint name="{name}_joint" type="fixed"><parent link="{parent}"/><child link="{name}"/><origin xyz="0 0.0{k} 0.01" rpy="0.3 0 0"/></joint>"#
            );
        }
    }
    let text = robot(&joints, &frames);
    let with = |keep_fixed_links: bool| {
        let opts = UrdfOptions {
            keep_fixed_links,
            ..Default::default()
        };
        let c = convert_str(&text, std::path::Path::new("."), "f.urdf", &opts).unwrap();
        // Without contacts: a fall onto the floor amplifies rounding (the fused body lists its
        // contacts in another order), and that tells nothing about the fusion.
        let mjcf = c.mjcf.replace(
            r#"<option timestep="0.002" integrator="implicitfast"/>"#,
            r#"<option timestep="0.002" integrator="implicitfast"><flag contact="disable"/></option>"#,
        );
        Model::from_xml_str("f", &mjcf).unwrap_or_else(|e| panic!("{e:#}\n{mjcf}"))
    };
    let (fused, kept) = (with(false), with(true));
    // The links that vanish from the bodies are named, once.
    let c = convert_str(
        &text,
        std::path::Path::new("."),
        "f.urdf",
        &UrdfOptions::default(),
    );
    let c = c.unwrap();
    let m = Model::compile_conversion("f.urdf", &c).unwrap();
    assert_eq!(
        m.fused_note(&c).as_deref(),
        Some(
            "f.urdf: 10 links fixed to their parents are fused into them: 'b_frame0', \
             'b_frame1', 'b_frame2', 'a_frame0', 'a_frame1', 'a_frame2', 'sensor_frame', \
             'base_frame0', and 2 more (--keep-fixed-links, or urdf_keep_fixed_links = true, \
             keeps them as bodies)"
        )
    );
    assert_eq!(kept.nbody(), 4 + 1 + 9);
    assert_eq!(fused.nbody(), 4);
    assert_eq!(kept.nbody(), 4 + 1 + 9);
    assert!(kept.names(ObjKind::Body).contains(&"a_frame2".to_string()));
    assert_eq!(fused.geoms().len(), kept.geoms().len());
    assert!((fused.total_mass() - kept.total_mass()).abs() < 1e-12);
    // The same motion under the same controls, to rounding.
    let run = |m: &Model| {
        let mut sim = gruppo::sim::Sim::new(m).unwrap();
        sim.ctrl_mut().copy_from_slice(&[0.5, -0.3]);
        sim.step(200);
        sim.qpos().to_vec()
    };
    let (a, b) = (run(&fused), run(&kept));
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-9, "qpos differ by {worst}: {a:?} {b:?}");
    // A base fixed to the world stays a body of its own, not part of the world.
    let hung = robot(
        &format!(
            r#"{joints}<joint name="to_world" type="fixed"><parent link="world"/><child link="base"/><origin xyz="0 0 0.5"/></joint>"#
        ),
        &format!(r#"{frames}<link name="world"/>"#),
    );
    let m = compile(&hung);
    assert!(m.names(ObjKind::Body).contains(&"base".to_string()));
    assert!(m.names(ObjKind::Body).contains(&"a_frame0".to_string()));
    // Names the MJCF escapes are read back as MuJoCo holds them: only the fused one is named.
    let escaped = robot(
        &JOINTS
            .replace("\"b\"", "\"b&amp;c\"")
            .replace("sensor_frame", "cam&amp;lens"),
        "",
    )
    .replace("\"b\"", "\"b&amp;c\"")
    .replace("sensor_frame", "cam&amp;lens");
    let c = convert(&escaped).unwrap();
    let m = Model::compile_conversion("e.urdf", &c).unwrap();
    assert!(m.names(ObjKind::Body).contains(&"b&c".to_string()));
    let note = m.fused_note(&c).unwrap();
    assert!(
        note.starts_with("e.urdf: 1 link fixed to its parent is fused into it: 'cam&lens' ("),
        "{note}"
    );
}

#[test]
fn the_compiled_digest_follows_the_numbers_not_the_text_or_the_place() {
    let dir = super::cli::tempdir("digest");
    let cartpole = std::fs::read_to_string(crate::repo("models/cartpole.xml")).unwrap();
    let load = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        Model::load(&p).unwrap()
    };
    let base = load("a.xml", &cartpole);
    assert_eq!(base.compiled_sha256().len(), 64);
    assert_eq!(
        load("a.xml", &cartpole).compiled_sha256(),
        base.compiled_sha256()
    );
    // A comment changes the text's hash, not the model's.
    let commented = load("b.xml", &format!("<!-- a note -->\n{cartpole}"));
    assert_ne!(commented.sha256, base.sha256);
    assert_eq!(commented.compiled_sha256(), base.compiled_sha256());
    let heavier = cartpole.replace("size=\"0.049 0.3\"", "size=\"0.059 0.3\"");
    assert_ne!(heavier, cartpole);
    assert_ne!(
        load("c.xml", &heavier).compiled_sha256(),
        base.compiled_sha256()
    );
    // A URDF package in two places compiles its meshes from two absolute paths: one digest.
    let copy = |to: &str| {
        let pkg = dir.join(to).join("quadruped");
        std::fs::create_dir_all(pkg.join("meshes")).unwrap();
        for f in ["quadruped.urdf", "meshes/head.stl"] {
            std::fs::copy(crate::repo(&format!("models/quadruped/{f}")), pkg.join(f)).unwrap();
        }
        Model::load(&pkg.join("quadruped.urdf")).unwrap()
    };
    let (here, there) = (copy("x"), copy("y/z"));
    assert_eq!(here.compiled_sha256(), there.compiled_sha256());
    assert_ne!(here.compiled_sha256(), base.compiled_sha256());
}
