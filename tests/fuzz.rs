//! Hostile input: generated URDF, COLLADA, config and MJCF-world texts must give errors,
//! never panics or aborts.
//! 10,000 cases each; the counts are recorded in docs/RELIABILITY.md. Deeper runs need no
//! edit: `GRUPPO_FUZZ_SEED=N GRUPPO_FUZZ_SCALE=K make test` runs every generated-input target
//! (these, the checkpoint states' and the goldens') on another seed with K times the cases.
use proptest::prelude::*;

use gruppo::config::ConfigBuilder;
use gruppo::urdf::{convert_str, UrdfOptions};

const CASES: u32 = 10_000;

/// `default`, or the seed in `GRUPPO_FUZZ_SEED` (mixed with `default`, so that each target
/// still gets its own stream).
pub fn fuzz_seed(default: u64) -> u64 {
    match std::env::var("GRUPPO_FUZZ_SEED") {
        Ok(s) => {
            default
                ^ s.trim()
                    .parse::<u64>()
                    .expect("GRUPPO_FUZZ_SEED: expected a u64")
        }
        Err(_) => default,
    }
}

/// `cases` times `GRUPPO_FUZZ_SCALE` (default 1).
pub fn fuzz_cases(cases: u32) -> u32 {
    match std::env::var("GRUPPO_FUZZ_SCALE") {
        Ok(s) => {
            cases
                * s.trim()
                    .parse::<u32>()
                    .expect("GRUPPO_FUZZ_SCALE: expected a u32")
        }
        Err(_) => cases,
    }
}

/// The JSON pointer of every leaf and array in `v`, for mutating files gruppo reads back
/// (checkpoint states, goldens).
pub fn json_pointers(v: &serde_json::Value) -> Vec<String> {
    fn walk(v: &serde_json::Value, at: String, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, x) in m {
                    walk(x, format!("{at}/{k}"), out)
                }
            }
            serde_json::Value::Array(a) => {
                out.push(at.clone());
                for (i, x) in a.iter().enumerate() {
                    walk(x, format!("{at}/{i}"), out)
                }
            }
            _ => out.push(at),
        }
    }
    let mut out = Vec::new();
    walk(v, String::new(), &mut out);
    out
}

/// Numbers a hand-edited or corrupted JSON file may hold: signs, zero, f64's and the integer
/// types' extremes, a fraction where a count goes.
const NUMBER_EXTREMES: [&str; 10] = [
    "-1",
    "0",
    "1e308",
    "-1e308",
    "1e-308",
    "18446744073709551615",
    "-9223372036854775808",
    "0.5",
    "3",
    "1e20",
];

/// Strings too short for a hash, empty, not ASCII, or a path to nowhere.
const STRING_EXTREMES: [&str; 4] = ["\"\"", "\"x\"", "\"aéééééé\"", "\"../../nonexistent\""];

/// Values of the other kinds: empty and one-element arrays, a flag, `null`, an empty object.
const OTHER_EXTREMES: [&str; 5] = ["[]", "[0]", "true", "null", "{}"];

fn pick(from: &[&str], rng: &mut impl rand::Rng) -> serde_json::Value {
    serde_json::from_str(from[rng.random_range(0..from.len())]).unwrap()
}

/// Replaces the value at pointer `at` in `v` (if it is still there) with any of the extremes
/// above, whatever its kind.
pub fn replace_with_extreme(v: &mut serde_json::Value, at: &str, rng: &mut impl rand::Rng) {
    if let Some(slot) = v.pointer_mut(at) {
        let all = [&NUMBER_EXTREMES[..], &STRING_EXTREMES, &OTHER_EXTREMES].concat();
        *slot = pick(&all, rng);
    }
}

/// Replaces the value at pointer `at` in `v` (if it is still there) with an extreme of the
/// same JSON kind (a number by a number, a string by a string, `null` by a string), so that
/// the file still parses and what reads it next is reached.
pub fn replace_keeping_kind(v: &mut serde_json::Value, at: &str, rng: &mut impl rand::Rng) {
    use serde_json::Value;
    let Some(slot) = v.pointer_mut(at) else {
        return;
    };
    let choices: &[&str] = match slot {
        Value::Number(_) => &NUMBER_EXTREMES,
        Value::String(_) | Value::Null => &STRING_EXTREMES,
        Value::Bool(true) => &["false"],
        Value::Bool(false) => &["true"],
        Value::Array(_) => &["[]", "[0]"],
        Value::Object(_) => &["{}"],
    };
    *slot = pick(choices, rng);
}

/// A valid robot to mutate. The leg has mass: a massless leg on a moving joint is refused
/// (since session 17), and then no case converted at all.
const SEED_URDF: &str = r#"<robot name="r">
<link name="base"><inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
<collision><geometry><box size="0.2 0.2 0.2"/></geometry></collision></link>
<link name="leg"><inertial><mass value="0.2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial><visual><geometry><cylinder radius="0.02" length="0.3"/></geometry></visual></link>
<joint name="hip" type="revolute"><parent link="base"/><child link="leg"/><origin xyz="0 0 -0.1" rpy="0 0 0"/>
<axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="5" velocity="3"/></joint>
</robot>"#;

/// Fragments that are meaningful to the converter, to splice into the seed.
const FRAGMENTS: &[&str] = &[
    "<joint",
    "</joint>",
    "type=\"",
    "continuous",
    "planar",
    "floating",
    "fixed",
    "spherical",
    "<link name=\"x\"/>",
    "<parent link=\"leg\"/>",
    "<child link=\"base\"/>",
    "xyz=\"0 0 0\"",
    "rpy=\"nan 1e308 -inf\"",
    "<mesh filename=\"package://p/m.dae\"/>",
    "<mesh filename=\"\"/>",
    "<sphere radius=\"-1\"/>",
    "<mass value=\"0\"/>",
    "\"",
    "<",
    ">",
    "/>",
    "&amp;",
    "<!--",
    "-->",
    "<gazebo>",
    "<transmission>",
    "<mimic joint=\"hip\"/>",
    "<mimic joint=\"leg\" multiplier=\"1e308\" offset=\"-inf\"/>",
    "name=\"hip\"",
    "\u{0}",
    "é",
];

/// Fragments that are meaningful to MuJoCo's compiler and to the tasks' model checks.
const MJCF_FRAGMENTS: &[&str] = &[
    "<body>",
    "</body>",
    "<body name=\"b\"><joint type=\"free\"/><geom size=\"0.1\"/></body>",
    "<joint name=\"j\" type=\"ball\"/>",
    "<geom type=\"hfield\" size=\"1 1 1 1\"/>",
    "<geom type=\"mesh\" mesh=\"none\"/>",
    "<include file=\"/nonexistent.xml\"/>",
    " pos=\"nan 0 0\"",
    " size=\"-1\"",
    " size=\"0\"",
    " mass=\"0\"",
    " range=\"1 -1\"",
    " ctrlrange=\"1e308 -1e308\"",
    " gear=\"1e308\"",
    " timestep=\"0\"",
    " timestep=\"1e9\"",
    " damping=\"-5\"",
    " axis=\"0 0 0\"",
    " quat=\"0 0 0 0\"",
    " joint=\"nope\"",
    " type=\"free\"",
    " type=\"slide\"",
    " name=\"pole\"",
    " name=\"\"",
    "<motor joint=\"hinge\"/>",
    "<actuator><motor joint=\"j\"/></actuator>",
    "<keyframe><key qpos=\"1\"/></keyframe>",
    "<sensor><framepos objtype=\"body\" objname=\"pole\"/></sensor>",
    "<equality><weld body1=\"pole\"/></equality>",
    "\"",
    "<",
    ">",
    "/>",
    "<!--",
    "-->",
    "\u{0}",
];

/// A COLLADA tetrahedron in millimetres in a moved and turned node.
const SEED_DAE: &str = include_str!("data/tetra_mm.dae");

/// Fragments meaningful to the COLLADA reader, to splice into its seed.
const COLLADA_FRAGMENTS: &[&str] = &[
    "<node>",
    "</node>",
    "<node id=\"part\">",
    "<instance_node url=\"#part\"/>",
    "<instance_geometry url=\"#tetra\"/>",
    "<instance_geometry url=\"#nowhere\"/>",
    "<matrix>1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1</matrix>",
    "<matrix>0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0</matrix>",
    "<scale>0 0 0</scale>",
    "<scale>-1 1 1</scale>",
    "<rotate>0 0 0 90</rotate>",
    "<translate>1e308 0 0</translate>",
    "<translate>nan 0 0</translate>",
    "<unit meter=\"1e-300\"/>",
    "<unit meter=\"0\"/>",
    "<lookat>0 0 0 1 1 1 0 0 1</lookat>",
    "<polylist count=\"1\"><input semantic=\"VERTEX\" source=\"#tetra-vtx\" offset=\"0\"/><vcount>4 9</vcount><p>0 1 2 3</p></polylist>",
    "<tristrips count=\"1\"><input semantic=\"VERTEX\" source=\"#tetra-vtx\" offset=\"0\"/><p>0 1 2 3</p></tristrips>",
    "<polygons count=\"1\"><input semantic=\"VERTEX\" source=\"#tetra-vtx\" offset=\"0\"/><ph><p>0 1 2 3</p><h>1 2 3</h></ph></polygons>",
    "<input semantic=\"NORMAL\" source=\"#tetra-pos\" offset=\"18446744073709551615\"/>",
    "<input semantic=\"VERTEX\" source=\"#tetra-pos\" offset=\"1\"/>",
    "<p>",
    "</p>",
    " 4294967296 ",
    " -1 ",
    " stride=\"18446744073709551615\"",
    " offset=\"18446744073709551614\"",
    " count=\"99999999999999\"",
    "1e39",
    "\"",
    "<",
    ">",
    "/>",
    "<!DOCTYPE x [<!ENTITY a \"aaaaaaaaaa\">]>",
    "&a;",
    "\u{0}",
];

/// Reads `model`'s geometry as a replay draws it, binds `task` to it and, if that succeeds,
/// steps it `steps` times with a constant action or until a step fails: errors are fine,
/// panics and aborts are not.
fn bind_and_step(task: &str, model: &gruppo::sim::Model, steps: usize) {
    let _ = model.geoms();
    if let Ok(mut e) = gruppo::env::Env::new(gruppo::env::task(task).unwrap(), model) {
        let act = vec![0.5f32; e.spec().act_dim];
        e.reset(Some(0));
        for _ in 0..steps {
            if e.step(&act).is_err() {
                break;
            }
        }
        // What a replay reads of it: the ground's contacts, and the camera's start.
        let mut contacts = Vec::new();
        e.sim()
            .ground_contacts(&model.ground_geoms(), &mut contacts);
        let _ = gruppo::rrd::ReplayEye::of(model);
    }
}

#[test]
fn the_fuzzed_robot_converts_and_binds_unmutated() {
    let c = convert_str(
        SEED_URDF,
        std::path::Path::new("/nonexistent"),
        "seed.urdf",
        &UrdfOptions::default(),
    )
    .unwrap();
    let m = gruppo::sim::Model::from_xml_str("seed.xml", &c.mjcf).unwrap();
    gruppo::env::Env::new(gruppo::env::task("quadruped").unwrap(), &m).unwrap();
}

fn mutate(seed: &str, ops: &[(usize, usize, bool)]) -> String {
    mutate_with(seed, FRAGMENTS, ops)
}

fn mutate_with(seed: &str, fragments: &[&str], ops: &[(usize, usize, bool)]) -> String {
    let mut s: Vec<char> = seed.chars().collect();
    for &(pos, frag, delete) in ops {
        let at = pos % (s.len() + 1);
        if delete && at < s.len() {
            let end = (at + 1 + frag % 7).min(s.len());
            s.drain(at..end);
        } else {
            let f: Vec<char> = fragments[frag % fragments.len()].chars().collect();
            s.splice(at..at, f);
        }
    }
    s.into_iter().collect()
}

proptest! {
    // A fixed seed keeps the suite deterministic: the same 10,000 cases every run.
    #![proptest_config(ProptestConfig {
        cases: fuzz_cases(CASES),
        failure_persistence: None,
        rng_seed: proptest::test_runner::RngSeed::Fixed(fuzz_seed(0x6772_7570)),
        ..ProptestConfig::default()
    })]

    #[test]
    fn urdf_converter_never_panics(ops in prop::collection::vec((0usize..2000, 0usize..64, any::<bool>()), 0..6)) {
        let text = mutate(SEED_URDF, &ops);
        if let Ok(c) = convert_str(&text, std::path::Path::new("/nonexistent"), "fuzz.urdf", &UrdfOptions::default()) {
            if let Ok(m) = gruppo::sim::Model::from_xml_str("fuzz.xml", &c.mjcf) {
                // What converts also binds to the quadruped task and steps.
                bind_and_step("quadruped", &m, 20);
            }
        }
    }

    #[test]
    fn config_overrides_never_panic(key in prop::sample::select(gruppo::config::known_keys()), value in "[ -~]{0,24}") {
        let b = ConfigBuilder::for_task("cartpole").unwrap();
        if let Ok(b) = b.set(&format!("{key}={value}")) {
            if let Err(e) = b.build("fuzz") {
                // One line, naming a key: every error here comes from one overridden value.
                let msg = format!("{e:#}");
                prop_assert!(!msg.contains('\n') && msg.contains("config key '"), "{}", msg);
            }
        }
    }

    #[test]
    fn quadruped_ground_rays_never_panic_or_abort(
        geoms in prop::collection::vec((0usize..8, 0usize..6, 0usize..6, -3i32..4, 0u8..4, any::<bool>()), 0..5),
        z in prop::sample::select(vec![0.05, 0.5, 3.0, 1e3]),
        elevation in prop::collection::vec(0u8..10, 9),
    ) {
        // World geoms of every type the ray handles and one it skips (the height field's
        // samples and the shapes' sizes from tiny to huge), around and under the robot.
        let sizes = ["1e-6 1e-6 1e-6", "0.1 0.2 0.3", "5 5 0.1", "1e3 1e3 1e3", "0 0 0.05", "2 0.01 4"];
        let types = ["plane", "sphere", "capsule", "ellipsoid", "cylinder", "box", "hfield", "mesh"];
        let mut world = String::new();
        for (k, &(t, size, euler, x, zi, collides)) in geoms.iter().enumerate() {
            let shape = if types[t] == "hfield" {
                r#"type="hfield" hfield="hf""#.to_string()
            } else if types[t] == "mesh" {
                r#"type="mesh" mesh="m""#.to_string()
            } else {
                format!(r#"type="{}" size="{}""#, types[t], sizes[size])
            };
            world += &format!(
                r#"<geom name="g{k}" {shape} pos="{} 0 {}" euler="{} 0 0" contype="{}" conaffinity="{}"/>"#,
                x as f64 * 0.7,
                zi as f64 - 1.0,
                euler * 30,
                u8::from(collides),
                u8::from(collides)
            );
        }
        let samples: Vec<String> = elevation.iter().map(|e| e.to_string()).collect();
        let xml = format!(
            r#"<mujoco><asset><hfield name="hf" nrow="3" ncol="3" size="2 2 0.5 0.1" elevation="{}"/><mesh name="m" vertex="0 0 0 2 0 0 0 2 0 0 0 2"/></asset>
<worldbody>{world}{}"#,
            samples.join(" "),
            super::tasks::sinking_robot(z)
        );
        if let Ok(model) = gruppo::sim::Model::from_xml_str("fuzz.xml", &xml) {
            bind_and_step("quadruped", &model, 10);
        }
    }

    #[test]
    fn mutated_task_models_never_panic_or_abort(
        model in 0usize..6,
        // Positions wrap at the text's length, so a wide range spreads over any file.
        ops in prop::collection::vec((0usize..100_000, 0usize..64, any::<bool>()), 1..5),
    ) {
        let (task, text) = [
            ("cartpole", include_str!("../models/cartpole.xml")),
            ("cartpole-swingup", include_str!("../models/cartpole_swingup.xml")),
            ("walker", include_str!("../models/walker.xml")),
            ("cartpole-discrete", include_str!("../models/cartpole_v1.xml")),
            ("cartpole-pomdp", include_str!("../models/cartpole_pomdp.xml")),
            ("humanoid", include_str!("../models/humanoid.xml")),
        ][model];
        let xml = mutate_with(text, MJCF_FRAGMENTS, &ops);
        if let Ok(m) = gruppo::sim::Model::from_xml_str("fuzz.xml", &xml) {
            bind_and_step(task, &m, 20);
        }
    }

    #[test]
    fn collada_meshes_never_panic_or_abort(ops in prop::collection::vec((0usize..2000, 0usize..64, any::<bool>()), 0..6)) {
        let text = mutate_with(SEED_DAE, COLLADA_FRAGMENTS, &ops);
        if let Ok(mesh) = gruppo::collada::read(text.as_bytes()) {
            // What reads also compiles in MuJoCo, or fails with an error, and falls on a floor.
            let xml = format!(
                "<mujoco><asset><mesh name=\"m\" {}/></asset><worldbody>\
                 <geom type=\"plane\" size=\"5 5 1\"/><body pos=\"0 0 1\"><freejoint/>\
                 <geom type=\"mesh\" mesh=\"m\"/></body></worldbody></mujoco>",
                mesh.mjcf_attributes()
            );
            if let Ok(m) = gruppo::sim::Model::from_xml_str("fuzz.dae", &xml) {
                let _ = m.geoms();
                if let Ok(mut sim) = gruppo::sim::Sim::new(&m) {
                    sim.step(20);
                }
            }
        }
    }

    #[test]
    fn config_files_never_panic(text in "[a-z_]{1,12} = [ -~]{0,16}(\n[a-z_]{1,12} = [ -~]{0,16}){0,3}") {
        let dir = crate::cli::tempdir("fuzz-config");
        let f = dir.join("c.toml");
        std::fs::write(&f, &text).unwrap();
        if let Ok(b) = ConfigBuilder::for_task("cartpole").unwrap().merge_file(&f) {
            let _ = b.build("fuzz");
        }
    }
}

/// Every key at float extremes that validation lets through trains a small iteration
/// without a panic: an error is fine. `clip_eps = 1e308` and `clip_value = 1e308` panicked in
/// libtorch's clamp, and `reset_noise_scale = 1e308` in the noise draw.
#[test]
fn extreme_float_settings_that_validate_never_panic_in_training() {
    // Every key: the values do not parse as integers, booleans or names but for "0".
    let keys = gruppo::config::known_keys();
    let values = [
        "1e308", "-1e308", "1e-308", "3.5e38", "-3.5e38", "1e-45", "inf", "0",
    ];
    let mut trained = 0;
    for task in ["cartpole", "quadruped-pomdp"] {
        for &key in &keys {
            for v in values {
                let mut b = ConfigBuilder::for_task(task).unwrap();
                for s in super::train::SMALL_RUN.iter().chain(&["total_steps=128"]) {
                    b = b.set(s).unwrap();
                }
                let Ok(cfg) = b.set(&format!("{key}={v}")).and_then(|b| b.build("fuzz")) else {
                    continue;
                };
                if let Ok(mut t) = gruppo::train::Trainer::new(cfg, None) {
                    let _ = t.iterate();
                    trained += 1;
                }
            }
        }
    }
    // 145 of the 720 validate here; far fewer would mean the small run itself fails.
    assert!(
        trained >= 100,
        "only {trained} settings validated and built"
    );
}
