//! Locomotion tasks: observation sizes, reward terms on known states, and termination.
use gruppo::config::ConfigBuilder;
use gruppo::env::{self, Env};

fn env_with(task: &str, noise: f64) -> Env {
    let cfg = ConfigBuilder::for_task(task)
        .unwrap()
        .set(&format!("reset_noise_scale={noise}"))
        .unwrap()
        .build("test")
        .unwrap();
    let t = env::task_with(task, cfg.task_params()).unwrap();
    let m = env::default_model(t.as_ref()).unwrap();
    Env::new(t, &m).unwrap()
}

#[test]
fn observation_sizes_and_term_names() {
    for (task, obs, act, terms) in [
        (
            "humanoid",
            348,
            17,
            vec!["forward", "healthy", "ctrl_cost", "contact_cost"],
        ),
        (
            "humanoid-pomdp",
            152,
            17,
            vec!["forward", "healthy", "ctrl_cost", "contact_cost"],
        ),
        ("walker", 17, 6, vec!["forward", "healthy", "ctrl_cost"]),
        (
            "quadruped",
            46,
            12,
            vec!["tracking", "upright", "torque", "joint_acc"],
        ),
        (
            "quadruped-pomdp",
            16,
            12,
            vec!["tracking", "upright", "torque", "joint_acc"],
        ),
    ] {
        let mut e = env_with(task, 0.01);
        assert_eq!(e.reset(Some(0)).len(), obs, "{task}");
        assert_eq!(e.spec().act_dim, act, "{task}");
        let t = e.step(&vec![0.0; act]).unwrap();
        let names: Vec<_> = t.info.iter().map(|(n, _)| *n).collect();
        assert_eq!(names, terms, "{task}");
        let sum: f64 = t.info.iter().map(|(_, v)| v).sum();
        assert!(
            (sum - t.reward).abs() < 1e-9,
            "{task}: terms sum to the reward"
        );
    }
}

#[test]
fn humanoid_known_state_observation_and_reward() {
    let mut e = env_with("humanoid", 0.0);
    let obs = e.reset(Some(0));
    // No noise: qpos0 without x, y starts with the torso height 1.4 and a unit quaternion.
    assert_eq!(&obs[..5], &[1.4, 1.0, 0.0, 0.0, 0.0]);
    // qvel is zero, and cfrc_ext is zero before the first step.
    assert!(obs[22..45].iter().all(|&v| v == 0.0));
    assert!(obs[348 - 78..].iter().all(|&v| v == 0.0));
    // With action a in every actuator: ctrl cost = 0.1 · 17 · a², from the action as given.
    let t = e.step(&[0.5; 17]).unwrap();
    let ctrl = t.info.iter().find(|(n, _)| *n == "ctrl_cost").unwrap().1;
    assert!((ctrl + 0.1 * 17.0 * 0.25).abs() < 1e-6, "{ctrl}");
    assert_eq!(t.info[1], ("healthy", 5.0));
}

#[test]
fn humanoid_falls_and_terminates_when_the_torso_leaves_the_band() {
    let mut e = env_with("humanoid", 0.0);
    e.reset(Some(0));
    for k in 1..=200 {
        let t = e.step(&[0.0; 17]).unwrap();
        let z = e.sim().qpos()[2];
        let healthy = z > 1.0 && z < 2.0;
        assert_eq!(t.terminated, !healthy, "step {k}: z = {z}");
        if t.terminated {
            assert_eq!(t.info[1], ("healthy", 0.0));
            assert!(k > 10, "falls after some steps, not at once (step {k})");
            return;
        }
    }
    panic!("a humanoid with zero torques must fall within 200 steps");
}

#[test]
fn walker_terminates_on_angle_and_clips_velocities() {
    let mut e = env_with("walker", 0.0);
    let obs = e.reset(Some(0));
    assert_eq!(obs[0], 1.25, "qpos[1] is the torso height");
    let mut fell = false;
    for _ in 0..500 {
        let t = e.step(&[1.0, -1.0, 1.0, -1.0, 1.0, -1.0]).unwrap();
        assert!(t.obs[8..].iter().all(|v| v.abs() <= 10.0));
        if t.terminated {
            let q = e.sim().qpos();
            assert!(!(q[1] > 0.8 && q[1] < 2.0 && q[2].abs() < 1.0), "{q:?}");
            fell = true;
            break;
        }
    }
    assert!(fell);
}

/// Gymnasium's Humanoid-v5 and Walker2d-v5 (benches/gymnasium_humanoid.py) and gruppo's
/// `humanoid` and `walker` on the built-in models, without reset noise, under the same
/// actions: the same observations bit for bit (as f32), the same rewards, and the same
/// termination step. The `-wide` references take actions beyond the ctrlrange, which MuJoCo
/// clamps: Humanoid-v5 prices the clamped control, Walker2d-v5 the action as given.
#[test]
fn humanoid_and_walker_match_gymnasium_step_for_step() {
    for (task, text) in [
        (
            "humanoid",
            include_str!("golden/gymnasium-humanoid-v5.json"),
        ),
        (
            "humanoid",
            include_str!("golden/gymnasium-humanoid-v5-wide.json"),
        ),
        ("walker", include_str!("golden/gymnasium-walker2d-v5.json")),
        (
            "walker",
            include_str!("golden/gymnasium-walker2d-v5-wide.json"),
        ),
    ] {
        let reference: serde_json::Value = serde_json::from_str(text).unwrap();
        let source = reference["source"].as_str().unwrap();
        let steps = reference["steps"].as_array().unwrap();
        assert!(steps.len() > 10, "{source}");
        let mut e = env_with(task, 0.0);
        e.reset(Some(0));
        let floats = |v: &serde_json::Value| -> Vec<f32> {
            let xs = v.as_array().unwrap().iter();
            xs.map(|x| x.as_f64().unwrap() as f32).collect()
        };
        for (k, s) in steps.iter().enumerate() {
            let t = e.step(&floats(&s["action"])).unwrap();
            let want = floats(&s["obs"]);
            if let Some(i) = (0..want.len()).find(|&i| want[i].to_bits() != t.obs[i].to_bits()) {
                panic!(
                    "{source}: step {k}: obs[{i}] is {}, Gymnasium gives {}",
                    t.obs[i], want[i]
                );
            }
            let r = s["reward"].as_f64().unwrap();
            assert!(
                (t.reward - r).abs() < 1e-12,
                "{source}: step {k}: reward {} vs {r}",
                t.reward
            );
            let terminated = s["terminated"].as_bool().unwrap();
            assert_eq!(t.terminated, terminated, "{source}: step {k}");
        }
    }
}

#[test]
fn quadruped_task_binds_to_another_legged_robot() {
    // A two-legged URDF robot with 4 joints: the task takes its joint order, base and IMU.
    let leg = |name: &str, y: f64| {
        format!(
            r#"<link name="{name}_thigh"><inertial><origin xyz="0 0 -0.1"/><mass value="0.5"/><inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.0002"/></inertial>
  <collision><origin xyz="0 0 -0.1"/><geometry><box size="0.03 0.03 0.2"/></geometry></collision></link>
<link name="{name}_shin"><inertial><origin xyz="0 0 -0.1"/><mass value="0.3"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.0001"/></inertial>
  <collision><origin xyz="0 0 -0.2"/><geometry><sphere radius="0.02"/></geometry></collision></link>
<joint name="{name}_hip" type="revolute"><parent link="base"/><child link="{name}_thigh"/><origin xyz="0 {y} -0.05"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="10" velocity="10"/></joint>
<joint name="{name}_knee" type="revolute"><parent link="{name}_thigh"/><child link="{name}_shin"/><origin xyz="0 0 -0.2"/><axis xyz="0 1 0"/><limit lower="-2" upper="0" effort="10" velocity="10"/></joint>"#
        )
    };
    let urdf = format!(
        r#"<robot name="biped"><link name="base"><inertial><mass value="2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  <collision><geometry><box size="0.2 0.2 0.1"/></geometry></collision></link>{}{}</robot>"#,
        leg("l", 0.08),
        leg("r", -0.08)
    );
    let dir = super::cli::tempdir("biped");
    let path = dir.join("biped.urdf");
    std::fs::write(&path, urdf).unwrap();
    let model = gruppo::sim::Model::load(&path).unwrap();
    let task = env::task("quadruped").unwrap();
    let mut e = Env::new(task, &model).unwrap();
    assert_eq!(e.spec().act_dim, 4);
    assert_eq!(e.reset(Some(0)).len(), 10 + 3 * 4);
    let t = e.step(&[0.0; 4]).unwrap();
    assert_eq!(t.obs.len(), 22);
    // A model without a free base is refused with a one-line reason.
    let fixed = env::default_model(env::task("walker").unwrap().as_ref()).unwrap();
    let err = Env::new(env::task("quadruped").unwrap(), &fixed)
        .err()
        .unwrap();
    assert!(format!("{err:#}").contains("free-floating base"), "{err:#}");
}

/// The end of an MJCF `<worldbody>`: a level box with a free base at height `z` on four
/// sliding legs that give way under zero action, and the closing tags with its motors.
pub fn sinking_robot(z: f64) -> String {
    let leg = |i: usize, x: f64, y: f64| {
        format!(
            r#"<body name="leg{i}" pos="{x} {y} 0"><joint name="slide{i}" type="slide" axis="0 0 1" range="0 0.35" limited="true"/>
  <geom name="leg{i}" type="capsule" fromto="0 0 0 0 0 -0.45" size="0.02" mass="0.1"/></body>"#
        )
    };
    let legs: String = [(0.15, 0.08), (0.15, -0.08), (-0.15, 0.08), (-0.15, -0.08)]
        .iter()
        .enumerate()
        .map(|(i, &(x, y))| leg(i, x, y))
        .collect();
    let motors: String = (0..4)
        .map(|i| format!(r#"<motor joint="slide{i}" ctrlrange="-1 1"/>"#))
        .collect();
    format!(
        r#"<body name="base" pos="0 0 {z}"><freejoint/><geom type="box" size="0.2 0.1 0.05" mass="2"/>{legs}</body>
</worldbody><actuator>{motors}</actuator></mujoco>"#
    )
}

#[test]
fn the_quadruped_falls_by_its_height_above_the_ground_under_it() {
    // The base sinks from 0.5 above the ground to about 0.12, below half its starting height,
    // and stays level, so only the height check can end the episode.
    // The ground at z = 0, a plane, a box and a height field with their tops at z = 2, and at
    // z = 0 a floor with a visual-only slab at z = 0.3 above it, which is not ground.
    let grounds = [
        ("plane at 0", r#"<geom type="plane" size="5 5 0.1"/>"#, 0.0),
        (
            "plane at 2",
            r#"<geom type="plane" size="5 5 0.1" pos="0 0 2"/>"#,
            2.0,
        ),
        (
            "box off its centre, top at 2",
            r#"<geom type="box" size="1 1 1" pos="0.9 0 1"/>"#,
            2.0,
        ),
        (
            "height field at 2",
            r#"<geom type="hfield" hfield="hf"/>"#,
            2.0,
        ),
        (
            "plane at 2 touched through contact pairs only",
            r#"<geom name="g" type="plane" size="5 5 0.1" pos="0 0 2" contype="0" conaffinity="0"/></worldbody><contact><pair geom1="g" geom2="leg0"/><pair geom1="g" geom2="leg1"/><pair geom1="g" geom2="leg2"/><pair geom1="g" geom2="leg3"/></contact><worldbody>"#,
            2.0,
        ),
        (
            "floor under a visual slab",
            r#"<geom type="plane" size="5 5 0.1"/><geom type="box" size="1 1 0.01" pos="0 0 0.3" contype="0" conaffinity="0"/>"#,
            0.0,
        ),
    ];
    let mut ends = Vec::new();
    for (what, ground, z) in grounds {
        let xml = format!(
            r#"<mujoco><asset><hfield name="hf" nrow="3" ncol="3" size="5 5 2 0.5" elevation="1 1 1 1 1 1 1 1 0"/></asset>
<worldbody>{ground}{}"#,
            sinking_robot(z + 0.5)
        );
        let model = gruppo::sim::Model::from_xml_str(what, &xml).unwrap();
        let mut e = Env::new(env::task("quadruped").unwrap(), &model).unwrap();
        e.reset(Some(0));
        let end = (1..=300u32).find(|_| {
            let t = e.step(&[0.0; 4]).unwrap();
            assert!(!t.truncated, "{what}");
            t.terminated
        });
        ends.push((
            what,
            end.unwrap_or_else(|| panic!("{what}: no fall in 300 steps")),
        ));
    }
    // One task bound to a model with two ground geoms refuses one with a single geom: its
    // rays would index the second model with the first one's geom ids.
    let two = format!(
        r#"<mujoco><worldbody><geom type="plane" size="5 5 0.1"/><geom type="box" size="1 1 1" pos="20 0 0"/>{}"#,
        sinking_robot(0.5)
    );
    let one = format!(
        r#"<mujoco><worldbody><geom type="plane" size="5 5 0.1"/>{}"#,
        sinking_robot(0.5)
    );
    let task = env::task("quadruped").unwrap();
    let two = gruppo::sim::Model::from_xml_str("two.xml", &two).unwrap();
    let one = gruppo::sim::Model::from_xml_str("one.xml", &one).unwrap();
    Env::new(task.clone(), &two).unwrap();
    let e = Env::new(task, &one).err().expect("another ground");
    assert!(
        format!("{e:#}").contains("already bound to a different model"),
        "{e:#}"
    );
    let first = ends[0].1;
    for &(what, end) in &ends {
        assert!(
            end.abs_diff(first) <= 2,
            "{what} fell at step {end}, the floor at 0 at {first}"
        );
    }
}

#[test]
fn the_terrain_script_puts_the_built_in_quadruped_on_bumps_it_stands_on() {
    let dir = super::cli::tempdir("terrain");
    let out = dir.join("bumps.xml");
    let status = std::process::Command::new(crate::repo("benches/terrain.sh"))
        .arg(&out)
        .env("BIN", env!("CARGO_BIN_EXE_gruppo"))
        .status()
        .unwrap();
    assert!(status.success());
    let model = gruppo::sim::Model::load(&out).unwrap();
    assert!(model
        .geoms()
        .iter()
        .any(|g| matches!(g.shape, gruppo::sim::GeomShape::Mesh { .. }) && g.body == 0));
    // Holding its starting pose, it stands on the bumps for a whole episode.
    let mut e = Env::new(env::task("quadruped").unwrap(), &model).unwrap();
    e.reset(Some(0));
    for k in 0..1000 {
        let t = e.step(&[0.0; 12]).unwrap();
        assert!(!t.terminated, "fell at step {k}");
    }
}
