//! Rerun recordings, read back with rerun's own decoder: the entity tree, the number of logged
//! steps, body poses against MuJoCo's, and logged rewards against what `eval` reports.
use std::collections::BTreeMap;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::process::Command;

use gruppo::checkpoint::load_run_policy;
use gruppo::env::{self, Env};
use gruppo::eval::{evaluate, evaluate_observed, Actor, ValueUnits};
use gruppo::regress::{record_observed, Actor as Scripted};
use gruppo::rrd::{self, Provenance, ReplayRecorder};
use gruppo::sim::{GeomShape, ObjKind};
use rerun::external::re_log_encoding::DecoderApp;
use rerun::log::{Chunk, LogMsg};
use rerun::{Scalars, Transform3D};

use crate::cli::tempdir;

/// Every chunk of a file, by entity path (without the leading slash).
fn read(path: &Path) -> BTreeMap<String, Vec<Chunk>> {
    let file = std::fs::File::open(path).unwrap();
    let mut out: BTreeMap<String, Vec<Chunk>> = BTreeMap::new();
    for msg in DecoderApp::decode_eager(BufReader::new(file)).unwrap() {
        if let LogMsg::ArrowMsg(_, m) = msg.unwrap() {
            let c = Chunk::from_arrow_msg(&m).unwrap();
            let p = c.entity_path().to_string();
            out.entry(p.trim_start_matches('/').to_string())
                .or_default()
                .push(c);
        }
    }
    out
}

/// `(step, value)` rows of a scalar series.
fn scalars(file: &BTreeMap<String, Vec<Chunk>>, path: &str) -> Vec<(i64, f64)> {
    scalars_on(file, path, "step")
}

/// `(time, value)` rows of a scalar series on `timeline`.
fn scalars_on(
    file: &BTreeMap<String, Vec<Chunk>>,
    path: &str,
    timeline: &'static str,
) -> Vec<(i64, f64)> {
    let comp = Scalars::descriptor_scalars().component;
    rows::<rerun::components::Scalar, _>(file, path, timeline, comp, |s| s.0 .0)
}

/// `(step, translation)` rows of an entity's transform.
/// The arrows of each `step` row of an `Arrows3D` entity, in step order.
fn arrows(file: &BTreeMap<String, Vec<Chunk>>, path: &str) -> Vec<(i64, Vec<[f32; 3]>)> {
    let comp = rerun::Arrows3D::descriptor_vectors().component;
    let mut rows: Vec<(i64, Vec<[f32; 3]>)> = Vec::new();
    for c in &file[path] {
        let times = c
            .iter_component_indices("step".into(), comp)
            .map(|(t, _)| t.as_i64());
        let values = c
            .iter_component::<rerun::components::Vector3D>(comp)
            .map(|v| v.iter().map(|x| x.0 .0).collect::<Vec<_>>());
        rows.extend(times.zip(values));
    }
    rows.sort_by_key(|r| r.0);
    rows
}

fn translations(file: &BTreeMap<String, Vec<Chunk>>, path: &str) -> Vec<(i64, [f32; 3])> {
    let comp = Transform3D::descriptor_translation().component;
    rows::<rerun::components::Translation3D, _>(file, path, "step", comp, |t| t.0 .0)
}

/// `(time, value)` rows of one component of an entity, the first instance of each row.
fn rows<C: rerun::Component, T>(
    file: &BTreeMap<String, Vec<Chunk>>,
    path: &str,
    timeline: &'static str,
    comp: rerun::ComponentIdentifier,
    value: impl Fn(&C) -> T,
) -> Vec<(i64, T)> {
    let chunks = file.get(path).unwrap_or_else(|| panic!("no entity {path}"));
    let mut rows = Vec::new();
    for c in chunks {
        let times = c
            .iter_component_indices(timeline.into(), comp)
            .map(|(t, _)| t.as_i64());
        let values = c.iter_component::<C>(comp).map(|x| value(&x[0]));
        rows.extend(times.zip(values));
    }
    rows.sort_by_key(|r| r.0);
    rows
}

fn provenance(task: &str) -> Provenance {
    Provenance {
        task: task.into(),
        model: "built-in".into(),
        seed: 3,
        checkpoint: None,
    }
}

#[test]
fn rollout_replay_has_the_model_tree_and_mujoco_poses() {
    let dir = tempdir("rrd-rollout");
    let path = dir.join("humanoid.rrd");
    let task = env::task("humanoid").unwrap();
    let model = env::default_model(task.as_ref()).unwrap();
    let rec = rrd::create(&path, "test", &provenance("humanoid")).unwrap();
    let mut observer = ReplayRecorder::new(&rec, true);
    let steps = record_observed(
        task.clone(),
        &model,
        &Scripted::Random,
        3,
        60,
        &mut observer,
    )
    .unwrap();
    rec.finish().unwrap();
    drop(rec);
    let file = read(&path);

    // Episode 0 runs to its first end (or the 60-step limit).
    let len = steps
        .iter()
        .position(|s| s.terminated || s.truncated)
        .map_or(steps.len(), |i| i + 1);
    let bodies = model.names(ObjKind::Body);
    for g in model.geoms() {
        if g.shape != GeomShape::Other {
            let p = format!("episode_0/world/{}/{}", bodies[g.body], g.name);
            assert!(file.contains_key(&p), "missing {p}");
        }
    }
    for j in model.names(ObjKind::Joint) {
        if j == "root" {
            for i in 0..7 {
                assert!(file.contains_key(&format!("episode_0/joints/root/qpos/{i}")));
            }
            for i in 0..6 {
                assert!(file.contains_key(&format!("episode_0/joints/root/qvel/{i}")));
            }
        } else {
            assert_eq!(
                scalars(&file, &format!("episode_0/joints/{j}/qpos")).len(),
                len + 1
            );
        }
    }
    for a in model.names(ObjKind::Actuator) {
        assert_eq!(scalars(&file, &format!("episode_0/actions/{a}")).len(), len);
    }
    assert!(file.contains_key("episode_0/obs/0"));
    assert!(file.contains_key("episode_0/events"));
    let total = scalars(&file, "episode_0/reward/total");
    assert_eq!(
        total.iter().map(|r| r.0).collect::<Vec<_>>(),
        (1..=len as i64).collect::<Vec<_>>()
    );
    for term in task.spec().reward_terms {
        assert_eq!(
            scalars(&file, &format!("episode_0/reward/{term}")).len(),
            len
        );
    }
    for (row, s) in total.iter().zip(&steps) {
        assert_eq!(row.1, s.reward);
    }

    // The torso's logged pose at step k is MuJoCo's xpos after k steps of the same actions.
    let torso = bodies.iter().position(|b| b == "torso").unwrap();
    let logged = translations(&file, "episode_0/world/torso");
    assert_eq!(logged.len(), len + 1);
    let mut env = Env::new(task, &model).unwrap();
    env.reset(Some(3));
    for (k, (step, t)) in logged.iter().enumerate() {
        assert_eq!(*step, k as i64);
        if k > 0 {
            env.step(&steps[k - 1].action).unwrap();
        }
        let x = &env.sim().xpos()[3 * torso..3 * torso + 3];
        assert_eq!(*t, [x[0] as f32, x[1] as f32, x[2] as f32], "step {k}");
    }
}

#[test]
fn replay_rewards_sum_to_the_eval_returns() {
    let run = PathBuf::from(crate::repo("tests/golden/cartpole-policy"));
    let loaded = load_run_policy(&run, None, &[], None).unwrap();
    let task = env::task_with(&loaded.config.task, loaded.config.task_params()).unwrap();
    let actor = Actor::Policy {
        policy: &loaded.policy,
        normalizer: &loaded.normalizer,
        stochastic: false,
        units: ValueUnits::of(&loaded.config),
    };
    let report = evaluate(task.clone(), &loaded.model, &actor, 3, 5).unwrap();

    let dir = tempdir("rrd-eval");
    let path = dir.join("replay.rrd");
    let rec = rrd::create(&path, "test", &provenance("cartpole")).unwrap();
    let mut observer = ReplayRecorder::new(&rec, false);
    let replayed =
        evaluate_observed(task, &loaded.model, &actor, 3, 5, None, &mut observer).unwrap();
    rec.finish().unwrap();
    drop(rec);
    assert_eq!(replayed, report);
    let file = read(&path);
    let mut rows = 0;
    for k in 0..3 {
        let rewards = scalars(&file, &format!("episode_{k}/reward/total"));
        rows += rewards.len();
        let sum: f64 = rewards.iter().map(|r| r.1).sum();
        assert_eq!(sum, report.returns[k], "episode {k}");
        assert!(!file.contains_key(&format!("episode_{k}/obs/0")));
    }
    assert_eq!(rows as f64 / 3.0, report.mean_length);
}

#[test]
fn a_replay_logs_the_critic_value_beside_the_return_to_go() {
    let run = PathBuf::from(crate::repo("tests/golden/cartpole-policy"));
    let loaded = load_run_policy(&run, None, &[], None).unwrap();
    let task = env::task_with(&loaded.config.task, loaded.config.task_params()).unwrap();
    let units = ValueUnits::of(&loaded.config);
    let actor = Actor::Policy {
        policy: &loaded.policy,
        normalizer: &loaded.normalizer,
        stochastic: false,
        units,
    };
    let dir = tempdir("rrd-value");
    let path = dir.join("replay.rrd");
    let rec = rrd::create(&path, "test", &provenance("cartpole")).unwrap();
    let mut observer = ReplayRecorder::new(&rec, false);
    let limit = 300;
    evaluate_observed(
        task.clone(),
        &loaded.model,
        &actor,
        2,
        5,
        Some(limit),
        &mut observer,
    )
    .unwrap();
    rec.finish().unwrap();
    drop(rec);
    let file = read(&path);
    for k in 0..2 {
        let critic = scalars(&file, &format!("episode_{k}/value/critic"));
        let to_go = scalars(&file, &format!("episode_{k}/value/return_to_go"));
        let rewards = scalars(&file, &format!("episode_{k}/reward/total"));
        // One value per action, at the state row the action was picked in.
        let steps: Vec<i64> = (0..limit as i64).collect();
        assert_eq!(critic.iter().map(|r| r.0).collect::<Vec<_>>(), steps);
        assert_eq!(to_go.iter().map(|r| r.0).collect::<Vec<_>>(), steps);
        // The reward of the action picked at state row t is logged at step t + 1.
        let mut g = 0.0;
        for t in (0..limit as usize).rev() {
            assert_eq!(rewards[t].0, t as i64 + 1);
            g = rewards[t].1 + units.gamma * g;
            assert_eq!(to_go[t].1, g, "episode {k}, step {t}");
        }
        // The first value is the network's own for the first observation, in reward units.
        let mut env = Env::new(task.clone(), &loaded.model).unwrap();
        let obs = env.reset(Some(5 + k as u64));
        let mut norm = vec![0f32; obs.len()];
        loaded.normalizer.normalize_into(&obs, &mut norm);
        let o = tch::Tensor::from_slice(&norm).view([1, 1, obs.len() as i64]);
        let _guard = tch::no_grad_guard();
        let out = loaded.policy.forward(
            &o,
            &loaded.policy.zero_state(1),
            &gruppo::policy::starts_tensor(&[true]),
            false,
        );
        let own = out.value.double_value(&[0, 0]) / loaded.config.reward_scale;
        assert!(
            (critic[0].1 - own).abs() <= 1e-5 * own.abs(),
            "{} against {own}",
            critic[0].1
        );
        // The critic learned returns of rewards times reward_scale = 0.1. In reward units its
        // estimate is of the return's size (this short run's critic reads 77 against 95),
        // where the scaled figure would be ten times too small.
        assert!(
            (0.5..2.0).contains(&(critic[0].1 / to_go[0].1)),
            "value {} for a return to go of {}",
            critic[0].1,
            to_go[0].1
        );
    }
}

fn gruppo(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_gruppo"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn train_writes_curves_and_replays_and_replay_refuses_to_overwrite() {
    let dir = tempdir("rrd-cli");
    let run = dir.join("run");
    let r = run.to_str().unwrap();
    let (code, err) = gruppo(&[
        "train",
        "--task",
        "cartpole",
        "--steps",
        "1024",
        "--seed",
        "2",
        "-o",
        r,
        "--replay-every",
        "1",
        "--replay-steps",
        "30",
    ]);
    assert_eq!(code, 0, "{err}");
    let file = read(&run.join("train.rrd"));
    let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let iters = metrics.lines().count();
    assert!(iters >= 2);
    let losses = scalars_on(&file, "train/policy_loss", "global_step");
    assert_eq!(losses.len(), iters);
    for (row, line) in losses.iter().zip(metrics.lines()) {
        let m: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(row.0, m["global_step"].as_i64().unwrap());
        assert_eq!(row.1, m["policy_loss"].as_f64().unwrap());
    }
    for i in 1..=iters {
        let poses = translations(&file, &format!("replays/iter_{i}/world/pole"));
        assert!(
            !poses.is_empty() && poses.len() <= 31,
            "iter {i}: {}",
            poses.len()
        );
        // One value per action: the state rows but the last.
        let values = scalars(&file, &format!("replays/iter_{i}/value/critic"));
        assert_eq!(values.len(), poses.len() - 1, "iter {i}");
        // The scene is at the iteration's training step too, for the layout's curves.
        let at = rows::<rerun::components::Translation3D, _>(
            &file,
            &format!("replays/iter_{i}/world/pole"),
            "global_step",
            Transform3D::descriptor_translation().component,
            |t| t.0 .0,
        );
        assert_eq!(at.len(), poses.len());
        assert!(at.iter().all(|r| r.0 == losses[i - 1].0), "iter {i}");
    }
    // The training layout has a 3D view of each replay, beside the curves.
    let class = rerun::external::re_sdk_types::blueprint::archetypes::ViewBlueprint::descriptor_class_identifier().component;
    let origin = rerun::external::re_sdk_types::blueprint::archetypes::ViewBlueprint::descriptor_space_origin().component;
    let text = |path: &str, comp| {
        file[path].iter().find_map(|c| {
            c.iter_component::<rerun::components::Text>(comp)
                .next()
                .map(|t| t[0].as_str().to_string())
        })
    };
    let mut scenes: Vec<String> = file
        .keys()
        .filter(|p| p.starts_with("view/") && p.matches('/').count() == 1)
        .filter(|p| text(p, class).as_deref() == Some("3D"))
        .filter_map(|p| text(p, origin))
        .collect();
    scenes.sort();
    scenes.dedup();
    let expected: Vec<String> = (1..=iters)
        .map(|i| format!("replays/iter_{i}/world"))
        .collect();
    assert_eq!(scenes, expected);

    let out = dir.join("replay.rrd");
    let o = out.to_str().unwrap();
    let (code, err) = gruppo(&[
        "replay",
        "--run",
        r,
        "--episodes",
        "2",
        "--steps",
        "40",
        "-o",
        o,
    ]);
    assert_eq!(code, 0, "{err}");
    let file = read(&out);
    assert_eq!(scalars(&file, "episode_1/reward/total").len(), 40);
    // The layout came too: six views (two scenes, four panels: no ground touches the
    // cart-pole), and, for a cart-pole, no camera to look through.
    let views = file.keys().filter(|p| p.starts_with("view/"));
    assert_eq!(
        views
            .clone()
            .filter(|p| p.matches('/').count() == 1)
            .count(),
        6
    );
    assert!(views.clone().all(|p| !p.ends_with("/EyeControls3D")));
    assert!(!file.contains_key("episode_0/world/eye"));
    // Through the command's progress observer too.
    assert_eq!(scalars(&file, "episode_1/value/critic").len(), 40);
    assert_eq!(scalars(&file, "episode_1/value/return_to_go").len(), 40);
    let before = std::fs::read(&out).unwrap();
    let (code, err) = gruppo(&["replay", "--run", r, "-o", o]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("already exists"), "{err}");
    assert_eq!(std::fs::read(&out).unwrap(), before);
    // `--set` overrides the run's config as eval's does: without reset noise every joint
    // starts at exactly 0, where the run's own noise moved them.
    let starts = |file: &BTreeMap<String, Vec<Chunk>>| -> Vec<f64> {
        file.keys()
            .filter(|p| p.starts_with("episode_0/joints/") && p.ends_with("/qpos"))
            .map(|p| scalars(file, p)[0].1)
            .collect()
    };
    assert!(starts(&file).iter().all(|&q| q != 0.0));
    let exact = dir.join("exact.rrd");
    let set = [
        "replay",
        "--run",
        r,
        "--steps",
        "5",
        "-o",
        exact.to_str().unwrap(),
    ];
    let (code, err) = gruppo(&[&set[..], &["--set", "reset_noise_scale=0"]].concat());
    assert_eq!(code, 0, "{err}");
    let q0 = starts(&read(&exact));
    assert!(q0.len() == 2 && q0.iter().all(|&q| q == 0.0), "{q0:?}");
    let (code, err) = gruppo(&[&set[..], &["--force", "--set", "nope=1"]].concat());
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("unknown key 'nope'"), "{err}");
}

#[test]
fn a_recording_replaces_its_file_only_when_finished() {
    let dir = tempdir("rrd-partial");
    let path = dir.join("out.rrd");
    std::fs::write(&path, b"the previous file").unwrap();
    let rec = rrd::create(&path, "test", &provenance("cartpole")).unwrap();
    rec.log_metrics(1, &serde_json::json!({"x": 1.0})).unwrap();
    drop(rec);
    assert_eq!(std::fs::read(&path).unwrap(), b"the previous file");
    let rec = rrd::create(&path, "test", &provenance("cartpole")).unwrap();
    rec.finish().unwrap();
    drop(rec);
    assert_ne!(std::fs::read(&path).unwrap(), b"the previous file");
    read(&path); // decodes
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["out.rrd"], "no partial file is left");
}

#[test]
fn a_height_field_is_drawn_where_mujoco_puts_it() {
    // MuJoCo stores the `elevation` rows bottom-up: the last row written here is row 0, at
    // y = -size_y. A ray cast with MuJoCo 3.17 (`mj_ray` straight down) meets this field at
    // height 0.975 near (3, -2) and at 0 near the other three corners.
    let xml = std::fs::read_to_string(crate::repo("models/cartpole.xml"))
        .unwrap()
        .replace(
            "<worldbody>",
            r#"<asset><hfield name="bumps" nrow="3" ncol="4" size="3 2 1 0.1"
                 elevation="0 0 0 0  0 0 0 0  0 0 0 1"/></asset>
               <worldbody><geom name="terrain" type="hfield" hfield="bumps" pos="0 0 -1"/>"#,
        );
    let model = gruppo::sim::Model::from_xml_str("terrain.xml", &xml).unwrap();
    let terrain = model
        .geoms()
        .into_iter()
        .find(|g| g.name == "terrain")
        .unwrap();
    let GeomShape::Mesh {
        vertices,
        triangles,
    } = &terrain.shape
    else {
        panic!("the height field is not drawn: {:?}", terrain.shape);
    };
    assert_eq!(vertices.len(), 12);
    assert_eq!(triangles.len(), 2 * 2 * 3, "two triangles per grid cell");
    assert_eq!(vertices[0], [-3.0, -2.0, 0.0]);
    assert_eq!(
        vertices[3],
        [3.0, -2.0, 1.0],
        "row 0 runs along y = -size_y"
    );
    assert_eq!(vertices[11], [3.0, 2.0, 0.0]);
    for t in triangles {
        // Counter-clockwise seen from above, so the surface faces up.
        let [a, b, c] = t.map(|i| vertices[i as usize]);
        let cross_z = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        assert!(cross_z > 0.0, "{t:?}");
    }

    let dir = tempdir("rrd-hfield");
    let path = dir.join("terrain.rrd");
    let task = env::task("cartpole").unwrap();
    let rec = rrd::create(&path, "test", &provenance("cartpole")).unwrap();
    let mut observer = ReplayRecorder::new(&rec, false);
    record_observed(task, &model, &Scripted::Zero, 1, 5, &mut observer).unwrap();
    rec.finish().unwrap();
    drop(rec);
    let file = read(&path);
    let comp = rerun::Mesh3D::descriptor_vertex_positions().component;
    let logged: Vec<_> = file["episode_0/world/world/terrain"]
        .iter()
        .flat_map(|c| c.iter_component::<rerun::components::Position3D>(comp))
        .flat_map(|row| row.iter().map(|p| p.0 .0).collect::<Vec<_>>())
        .collect();
    assert_eq!(&logged, vertices);
}

#[test]
fn replays_draw_a_large_mesh_coarser_and_a_small_one_whole() {
    // A UV sphere of radius 1 with 200 × 100 vertices.
    let (rings, segments) = (100u32, 200u32);
    let mut vertices = Vec::new();
    for r in 0..rings {
        let theta = std::f32::consts::PI * (r as f32 + 0.5) / rings as f32;
        for k in 0..segments {
            let phi = 2.0 * std::f32::consts::PI * k as f32 / segments as f32;
            vertices.push([
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            ]);
        }
    }
    let at = |r: u32, k: u32| r * segments + k % segments;
    let mut triangles = Vec::new();
    for r in 0..rings - 1 {
        for k in 0..segments {
            triangles.push([at(r, k), at(r + 1, k), at(r + 1, k + 1)]);
            triangles.push([at(r, k), at(r + 1, k + 1), at(r, k + 1)]);
        }
    }
    let (v, t) = gruppo::rrd::coarsened(&vertices, &triangles, 1000);
    assert!(v.len() <= 1000 && v.len() > 250, "{}", v.len());
    assert!(t.len() > v.len(), "{} triangles", t.len());
    assert!(t.iter().flatten().all(|&i| (i as usize) < v.len()));
    assert!(t.iter().all(|[a, b, c]| a != b && b != c && a != c));
    // Each merged vertex is the mean of neighbours on the sphere, so it stays near it.
    for p in &v {
        let r = p.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((0.9..=1.0 + 1e-6).contains(&r), "{p:?} at radius {r}");
    }
    let (same, same_t) = gruppo::rrd::coarsened(&vertices[..900], &triangles[..10], 1000);
    assert_eq!(
        (same.as_slice(), same_t.as_slice()),
        (&vertices[..900], &triangles[..10])
    );
}

#[test]
fn a_replay_looks_through_a_camera_that_follows_each_episodes_robot() {
    use rerun::external::re_sdk_types::blueprint::archetypes::{
        ContainerBlueprint, EyeControls3D, ViewBlueprint,
    };
    use rerun::external::re_sdk_types::blueprint::components::IncludedContent;
    let model = |t: &str| env::default_model(env::task(t).unwrap().as_ref()).unwrap();
    let followed = |t: &str| {
        let m = model(t);
        rrd::ReplayEye::of(&m)
            .unwrap()
            .map(|e| m.names(ObjKind::Body)[e.body].clone())
    };
    assert_eq!(followed("cartpole"), None);
    assert_eq!(followed("walker").as_deref(), Some("torso"));
    assert_eq!(followed("quadruped").as_deref(), Some("trunk"));
    let humanoid = model("humanoid");
    let eye = rrd::ReplayEye::of(&humanoid).unwrap().unwrap();
    assert_eq!(humanoid.names(ObjKind::Body)[eye.body], "torso");
    assert_eq!(eye.entity, "eye");
    // Four torso heights away (the torso starts at 1.4 m), beside it and above it, and
    // looking straight at it: the camera's forward axis (+z) turned into the world.
    let d = nalgebra::Vector3::from(eye.offset);
    assert!((d.norm() - 5.6).abs() < 0.05, "{eye:?}");
    assert!(d.y < -4.0 && d.z > 0.0, "{eye:?}");
    assert!((eye.height - (1.4 + d.z)).abs() < 0.05, "{eye:?}");
    let [x, y, z, w] = eye.rotation;
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    let forward = q * nalgebra::Vector3::z();
    assert!((forward + d.normalize()).norm() < 1e-5, "{forward:?}");
    assert!(
        (q * nalgebra::Vector3::x()).z.abs() < 1e-5,
        "the camera rolls"
    );

    let dir = tempdir("rrd-layout");
    let path = dir.join("layout.rrd");
    let rec = rrd::create(&path, "test", &provenance("humanoid")).unwrap();
    let mut observer = ReplayRecorder::following(&rec, false);
    record_observed(
        env::task("humanoid").unwrap(),
        &humanoid,
        &Scripted::Random,
        2,
        40,
        &mut observer,
    )
    .unwrap();
    observer.send_layout().unwrap();
    rec.finish().unwrap();
    drop(rec);
    let file = read(&path);
    // The camera keeps its offset from the torso in x and y, and its height.
    for k in 0..2 {
        let torso = translations(&file, &format!("episode_{k}/world/torso"));
        let camera = translations(&file, &format!("episode_{k}/world/eye"));
        assert_eq!(torso.len(), camera.len());
        assert!(!camera.is_empty());
        for ((s, t), (sc, c)) in torso.iter().zip(&camera) {
            assert_eq!(s, sc);
            assert!((c[0] - t[0] - d.x).abs() < 1e-5 && (c[1] - t[1] - d.y).abs() < 1e-5);
            assert_eq!(c[2], eye.height);
        }
        assert!(file[&format!("episode_{k}/world/eye")]
            .iter()
            .any(|c| c.is_static()
                && c.components()
                    .keys()
                    .any(|k| k.as_str().starts_with("Pinhole"))));
    }
    let first = |path: &str, comp: rerun::ComponentIdentifier| -> Option<String> {
        let chunks = file.get(path)?;
        chunks.iter().find_map(|c| {
            c.iter_component::<rerun::components::Text>(comp)
                .next()
                .map(|t| t[0].as_str().to_string())
        })
    };
    // Each episode's 3D view shows that episode and looks through its camera.
    let mut tracked = Vec::new();
    for view in file
        .keys()
        .filter(|p| p.starts_with("view/") && p.matches('/').count() == 1)
    {
        let class = first(view, ViewBlueprint::descriptor_class_identifier().component).unwrap();
        if class != "3D" {
            continue;
        }
        let origin = first(view, ViewBlueprint::descriptor_space_origin().component).unwrap();
        let follows = first(
            &format!("{view}/EyeControls3D"),
            EyeControls3D::descriptor_tracking_entity().component,
        )
        .unwrap_or_else(|| panic!("{view}: no eye"));
        assert_eq!(format!("/{origin}/eye"), follows);
        tracked.push(follows);
    }
    tracked.sort();
    assert_eq!(tracked, ["/episode_0/world/eye", "/episode_1/world/eye"]);
    // Every container holds only views and containers that were written.
    let mut held = 0;
    for (path, chunks) in file.iter().filter(|(p, _)| p.starts_with("container/")) {
        for c in chunks {
            for items in c.iter_component::<IncludedContent>(
                ContainerBlueprint::descriptor_contents().component,
            ) {
                for item in items.iter() {
                    let item = item.0.as_str().trim_start_matches('/');
                    assert!(file.contains_key(item), "{path} holds missing {item}");
                    held += 1;
                }
            }
        }
    }
    // Two scenes and five panels in two containers, which the root holds: the ground
    // touched the humanoid, so its forces are plotted, and so is its info term (the forward
    // velocity); random actions have no critic, so no value is.
    assert!(file
        .keys()
        .any(|p| p.starts_with("episode_0/ground_force/")));
    assert!(!file.keys().any(|p| p.starts_with("episode_0/value/")));
    assert_eq!(
        scalars(&file, "episode_0/info/x_velocity").len(),
        scalars(&file, "episode_0/reward/total").len()
    );
    let origins: Vec<String> = file
        .keys()
        .filter(|p| p.starts_with("view/") && p.matches('/').count() == 1)
        .filter_map(|v| first(v, ViewBlueprint::descriptor_space_origin().component))
        .collect();
    assert!(origins.iter().any(|o| o == "episode_0/info"), "{origins:?}");
    assert_eq!(held, 2 + 5 + 2);
}

#[test]
fn a_replay_draws_the_grounds_forces_and_plots_them_per_body() {
    let task = env::task("quadruped").unwrap();
    let model = env::default_model(task.as_ref()).unwrap();
    let dir = tempdir("rrd-forces");
    let path = dir.join("q.rrd");
    let rec = rrd::create(&path, "test", &provenance("quadruped")).unwrap();
    let mut observer = ReplayRecorder::following(&rec, false);
    let steps = 100;
    record_observed(task, &model, &Scripted::Zero, 0, steps, &mut observer).unwrap();
    observer.send_layout().unwrap();
    rec.finish().unwrap();
    drop(rec);
    let file = read(&path);

    let rows = arrows(&file, "episode_0/world/ground_forces");
    assert_eq!(rows.len(), steps + 1);
    // Standing on its servos, the robot ends at rest: the ground holds up its weight, and
    // the arrows (0.5 m for the whole weight) sum to 0.5 m up.
    let (_, last) = rows.last().unwrap();
    assert!(last.len() >= 4, "{last:?}");
    let up: f32 = last.iter().map(|v| v[2]).sum();
    assert!((up - 0.5).abs() < 0.01, "{up}");
    // Each foot's series is its own share of that force, row by row.
    let weight = model.total_mass() * 9.81;
    let feet: Vec<String> = file
        .keys()
        .filter_map(|p| p.strip_prefix("episode_0/ground_force/"))
        .map(str::to_string)
        .collect();
    assert_eq!(feet.len(), 4, "{feet:?}");
    let per_foot: Vec<Vec<(i64, f64)>> = feet
        .iter()
        .map(|f| scalars(&file, &format!("episode_0/ground_force/{f}")))
        .collect();
    let length = |v: &[f32; 3]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
    let mut compared = 0;
    for (k, (step, arrows)) in rows.iter().enumerate() {
        let plotted: f64 = per_foot.iter().map(|s| s[k].1).sum();
        assert_eq!(per_foot[0][k].0, *step);
        assert!(arrows.iter().all(|v| length(v) <= 1.0 + 1e-6), "{arrows:?}");
        if arrows.iter().any(|v| length(v) > 0.999) {
            continue; // cut to the longest arrow drawn
        }
        compared += 1;
        let drawn: f64 = arrows.iter().map(|v| v[2] as f64).sum::<f64>() * 2.0 * weight;
        assert!(
            (plotted - drawn).abs() < 1e-3 * weight,
            "step {step}: {plotted} {drawn}"
        );
    }
    assert!(compared > steps / 2, "{compared}");
    assert!(per_foot.iter().all(|s| s.last().unwrap().1 > 0.1 * weight));
}

#[test]
fn a_commanded_replay_plots_the_command_that_held_at_each_step() {
    let params = gruppo::config::ConfigBuilder::for_task("quadruped-command")
        .unwrap()
        .set("command_every=5")
        .unwrap()
        .build("t")
        .unwrap()
        .task_params();
    let task = env::task_with("quadruped-command", params).unwrap();
    let model = env::default_model(task.as_ref()).unwrap();
    let dir = tempdir("rrd-command");
    let path = dir.join("c.rrd");
    let rec = rrd::create(&path, "test", &provenance("quadruped-command")).unwrap();
    let mut observer = ReplayRecorder::following(&rec, false);
    let steps =
        record_observed(task.clone(), &model, &Scripted::Zero, 4, 12, &mut observer).unwrap();
    observer.send_layout().unwrap();
    rec.finish().unwrap();
    drop(rec);
    let file = read(&path);
    // The commands an env with the same seed follows: one per five steps; and the arrows
    // drawn at each state row, the command's then the motion's.
    let mut e = Env::new(task, &model).unwrap();
    e.reset(Some(4));
    let mut held = Vec::new();
    let mut drawn = vec![(e.command().to_vec(), e.command_velocities().unwrap())];
    for _ in 0..steps.len() {
        held.push(e.command()[0]);
        e.step(&[0.0; 12]).unwrap();
        let d = e.command_velocities().unwrap();
        // The motion arrow is the base's horizontal velocity (its free joint's first dofs).
        assert_eq!(d.actual, [e.sim().qvel()[0], e.sim().qvel()[1], 0.0]);
        drawn.push((e.command().to_vec(), d));
    }
    let rows = arrows(&file, "episode_0/world/command");
    assert_eq!(rows.len(), steps.len() + 1);
    for ((_, row), (_, d)) in rows.iter().zip(&drawn) {
        assert_eq!(row, &[d.commanded, d.actual].map(|v| v.map(|x| x as f32)));
    }
    // The base starts facing +x, so the first command arrow is the command itself; at every
    // row it is as long as the commanded planar speed, whatever the heading.
    let (c0, d0) = &drawn[0];
    assert!((d0.commanded[0] - c0[0]).abs() < 1e-9 && (d0.commanded[1] - c0[1]).abs() < 1e-9);
    for (c, d) in &drawn {
        let speed = d.commanded[0].hypot(d.commanded[1]);
        assert!((speed - c[0].hypot(c[1])).abs() < 1e-9 && d.commanded[2] == 0.0);
    }

    let plotted: Vec<f64> = scalars(&file, "episode_0/info/command_forward")
        .into_iter()
        .map(|(_, v)| v)
        .collect();
    assert_eq!(plotted, held);
    assert_eq!(plotted[0], plotted[4]);
    assert_ne!(plotted[4], plotted[5]);
    for term in ["forward_velocity", "yaw_rate", "lin_vel_error"] {
        assert_eq!(
            scalars(&file, &format!("episode_0/info/{term}")).len(),
            12,
            "{term}"
        );
    }
}

#[test]
fn a_randomised_replay_names_the_episode_physics_and_each_push() {
    let params = gruppo::config::ConfigBuilder::for_task("quadruped")
        .unwrap()
        .set("friction_scale=[0.5, 1.25]")
        .unwrap()
        .set("push_every=5")
        .unwrap()
        .build("t")
        .unwrap()
        .task_params();
    let task = env::task_with("quadruped", params).unwrap();
    let model = env::default_model(task.as_ref()).unwrap();
    let dir = tempdir("rrd-pushes");
    let path = dir.join("p.rrd");
    let rec = rrd::create(&path, "test", &provenance("quadruped")).unwrap();
    let mut observer = ReplayRecorder::following(&rec, false);
    record_observed(task.clone(), &model, &Scripted::Zero, 4, 12, &mut observer).unwrap();
    rec.finish().unwrap();
    drop(rec);
    let file = read(&path);
    let events = rows::<rerun::components::Text, _>(
        &file,
        "episode_0/events",
        "step",
        rerun::TextLog::descriptor_text().component,
        |t| t.as_str().to_string(),
    );
    // The pushes an env with the same seed gives: at the start of steps 6 and 11.
    let mut e = Env::new(task, &model).unwrap();
    e.reset(Some(4));
    let start = format!(
        "episode 0 starts (seed 4; friction ×{:.3}, base mass +0.000 kg, motors ×1.000)",
        e.physics().friction_scale
    );
    assert_eq!(events[0], (0, start));
    let mut pushes = Vec::new();
    for k in 1..=12 {
        e.step(&[0.0; 12]).unwrap();
        if let Some([x, y]) = e.last_push() {
            pushes.push((
                k,
                format!("push: base velocity set to ({x:.3}, {y:.3}) m/s (world x, y)"),
            ));
        }
    }
    assert_eq!(pushes.iter().map(|p| p.0).collect::<Vec<_>>(), [6, 11]);
    let logged: Vec<(i64, String)> = events
        .into_iter()
        .filter(|(_, t)| t.starts_with("push"))
        .collect();
    assert_eq!(logged, pushes);
}
