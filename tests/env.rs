//! Environment semantics and determinism.
use gruppo::env::{self, Env};
use gruppo::sim::Model;
use gruppo::vec_env::VecEnv;

fn make_env(task: &str) -> Env {
    let t = env::task(task).unwrap();
    let m = env::default_model(t.as_ref()).unwrap();
    Env::new(t, &m).unwrap()
}

/// A fixed, state-dependent action sequence so that trajectories are non-trivial.
fn action(obs: &[f32], k: usize, act_dim: usize) -> Vec<f32> {
    (0..act_dim)
        .map(|j| ((k + 3 * j) as f32 * 0.37).sin() * 0.5 - 0.1 * obs[1])
        .collect()
}

fn trajectory(task: &str, seed: u64, steps: usize) -> Vec<(Vec<f32>, f64, bool, bool)> {
    let mut e = make_env(task);
    let mut obs = e.reset(Some(seed));
    let act_dim = e.spec().act_dim;
    let discrete = e.spec().num_discrete() > 0;
    let mut out = vec![];
    for k in 0..steps {
        let a = if discrete {
            vec![(obs[2] > 0.0) as u8 as f32]
        } else {
            action(&obs, k, act_dim)
        };
        let t = e.step(&a).unwrap();
        out.push((t.obs.clone(), t.reward, t.terminated, t.truncated));
        obs = if t.terminated || t.truncated {
            e.reset(None)
        } else {
            t.obs
        };
    }
    out
}

#[test]
fn same_seed_same_trajectory_bitwise() {
    for task in env::task_names() {
        let a = trajectory(task, 7, 300);
        let b = trajectory(task, 7, 300);
        let bits = |v: &[(Vec<f32>, f64, bool, bool)]| -> Vec<u32> {
            v.iter()
                .flat_map(|s| s.0.iter().map(|x| x.to_bits()))
                .collect()
        };
        assert_eq!(bits(&a), bits(&b), "{task}");
        assert_eq!(a, b);
        let c = trajectory(task, 8, 300);
        assert_ne!(bits(&a), bits(&c), "{task}: a different seed must differ");
    }
}

#[test]
fn reset_noise_is_within_bounds_and_seeded() {
    let mut e = make_env("cartpole");
    let o1 = e.reset(Some(3));
    let o2 = e.reset(Some(3));
    assert_eq!(o1, o2);
    assert!(o1.iter().all(|x| x.abs() <= 0.01 + 1e-7), "{o1:?}");
    assert!(o1.iter().any(|x| *x != 0.0));
}

#[test]
fn cartpole_terminates_on_pole_angle_and_truncates_at_1000() {
    let mut e = make_env("cartpole");
    e.reset(Some(0));
    // Full push: the pole falls past 0.2 rad within a few dozen steps.
    let mut steps = 0;
    loop {
        let t = e.step(&[3.0]).unwrap();
        steps += 1;
        if t.terminated {
            assert!(t.obs[1].abs() > 0.2);
            assert_eq!(t.reward, 0.0, "the terminating step earns nothing (v5)");
            break;
        }
        assert_eq!(t.reward, 1.0);
        assert!(steps < 200);
    }
    // The positions-only variant has the same dynamics with 2 observations.
    let mut p = make_env("cartpole-pomdp");
    assert_eq!(p.reset(Some(0)).len(), 2);
    // Swing-up never terminates on angle and truncates at 1000 steps.
    let mut s = make_env("cartpole-swingup");
    let o = s.reset(Some(0));
    assert!(o[1] < -0.99, "pole starts hanging down (cos θ ≈ −1): {o:?}");
    for k in 1..=1000 {
        let t = s.step(&[0.0]).unwrap();
        assert!(!t.terminated);
        assert!((0.0..=1.0).contains(&t.reward));
        assert_eq!(t.truncated, k == 1000);
    }
}

#[test]
fn actions_are_clipped_and_non_finite_actions_rejected() {
    let mut a = make_env("cartpole");
    let mut b = make_env("cartpole");
    a.reset(Some(1));
    b.reset(Some(1));
    let ta = a.step(&[100.0]).unwrap();
    let tb = b.step(&[3.0]).unwrap();
    assert_eq!(ta.obs, tb.obs, "ctrlrange is [-3, 3]");
    assert!(a.step(&[f32::NAN]).is_err());
    assert!(a.step(&[1.0, 2.0]).is_err());
}

#[test]
fn snapshot_restore_continues_bitwise() {
    let mut e = make_env("cartpole");
    let mut obs = e.reset(Some(5));
    for k in 0..10 {
        obs = e.step(&action(&obs, k, 1)).unwrap().obs;
    }
    let snap = e.snapshot();
    let cont: Vec<_> = (0..20)
        .map(|k| e.step(&[k as f32 * 0.1]).unwrap().obs)
        .collect();
    let mut f = make_env("cartpole");
    let mut o = vec![0.0; 4];
    f.restore(&snap, &mut o).unwrap();
    assert_eq!(o, obs);
    let again: Vec<_> = (0..20)
        .map(|k| f.step(&[k as f32 * 0.1]).unwrap().obs)
        .collect();
    assert_eq!(cont, again);
}

#[test]
fn vec_env_auto_resets_and_keeps_the_final_observation() {
    let t = env::task("cartpole").unwrap();
    let m = env::default_model(t.as_ref()).unwrap();
    for threads in [1, 2] {
        let mut v = VecEnv::new(t.clone(), &m, 3, threads).unwrap();
        v.reset_with(|i| 100 + i as u64);
        let mut ended = 0;
        for _ in 0..200 {
            v.step(&[3.0, -3.0, 0.0]).unwrap();
            for i in 0..3 {
                if let Some(ep) = v.finished(i) {
                    ended += 1;
                    let fin = &v.final_obs[i * 4..i * 4 + 4];
                    assert!(fin[1].abs() > 0.2, "final obs is the terminal one: {fin:?}");
                    let now = &v.obs[i * 4..i * 4 + 4];
                    assert!(
                        now.iter().all(|x| x.abs() <= 0.01 + 1e-7),
                        "reset obs: {now:?}"
                    );
                    assert!(ep.terminated && ep.length as f64 == ep.ret + 1.0);
                }
            }
        }
        assert!(ended >= 3);
    }
}

#[test]
fn threaded_and_inline_vec_envs_agree() {
    let t = env::task("cartpole-swingup").unwrap();
    let m = env::default_model(t.as_ref()).unwrap();
    // 7 envs: the 2- and 3-thread shares are uneven, so envs also move between threads.
    let run = |threads| {
        let mut v = VecEnv::new(t.clone(), &m, 7, threads).unwrap();
        v.reset_with(|i| i as u64);
        let mut returns = vec![0.0; 7];
        for k in 0..300 {
            let a: Vec<f32> = (0..7).map(|i| ((k * 7 + i) as f32).sin()).collect();
            v.step(&a).unwrap();
            for (i, r) in returns.iter_mut().enumerate() {
                if let Some(ep) = v.finished(i) {
                    *r += ep.ret;
                }
            }
        }
        (v.obs.clone(), v.final_obs.clone(), returns)
    };
    let inline = run(1);
    assert_eq!(inline, run(2));
    assert_eq!(inline, run(3));
}

#[test]
fn bad_model_input_is_an_error_not_a_crash() {
    let e = Model::from_xml_str(
        "inline",
        "<mujoco><worldbody><body><geom type='nonsense'/></body></worldbody></mujoco>",
    );
    let msg = format!("{:#}", e.err().unwrap());
    assert!(msg.starts_with("inline:"), "{msg}");
    let e = Model::load(std::path::Path::new("/no/such/model.xml"))
        .err()
        .unwrap();
    assert!(format!("{e:#}").contains("/no/such/model.xml"));
    // MuJoCo's whole message, with the element and line it names (mujoco-rs cut it at 99
    // characters, inside the line number).
    let dir = crate::cli::tempdir("env-bad-model");
    let file = dir.join("massless.xml");
    let xml = "<mujoco>\n<worldbody>\n<body name='b'>\n<joint type='hinge'/>\n</body>\n</worldbody>\n</mujoco>";
    std::fs::write(&file, xml).unwrap();
    let msg = format!("{:#}", Model::load(&file).err().unwrap());
    assert!(
        msg.ends_with("model load failed: Error: mass and inertia of moving bodies must be larger than mjMINVAL Element name 'b', id 1, line 3"),
        "{msg}"
    );
    // A model without actuators is refused for a control task.
    let m = Model::from_xml_str(
        "noact",
        "<mujoco><worldbody><body><joint/><geom size='.1'/></body></worldbody></mujoco>",
    )
    .unwrap();
    let t = env::task("cartpole").unwrap();
    let msg = format!("{:#}", Env::new(t, &m).err().unwrap());
    assert!(msg.contains("no actuators"), "{msg}");
}

#[test]
fn a_simulation_blow_up_truncates_the_episode_and_is_flagged() {
    // An unlimited motor: an absurd action drives qacc past MuJoCo's limit, which makes
    // MuJoCo warn and reset the state; the env reports that as a truncation.
    let xml = include_str!("../models/cartpole.xml").replace(
        r#"ctrllimited="true" ctrlrange="-3 3""#,
        r#"ctrllimited="false""#,
    );
    let m = Model::from_xml_str("unstable-cartpole", &xml).unwrap();
    let mut e = Env::new(env::task("cartpole").unwrap(), &m).unwrap();
    e.reset(Some(0));
    let ok = e.step(&[0.0]).unwrap();
    assert!(!ok.truncated && !ok.terminated);
    let t = e.step_into(&[1e9], &mut [0.0; 4]).unwrap();
    assert!(t.sim_reset && t.truncated && !t.terminated, "{t:?}");
    let after = e.step(&[0.0]).unwrap();
    assert!(!after.truncated, "the counter is per step, not sticky");
}

#[test]
fn a_non_finite_state_is_reset_by_mujoco_and_truncates_the_episode() {
    let mut e = make_env("humanoid");
    e.reset(Some(0));
    e.step(&[0.0; 17]).unwrap();
    let mut state = e.snapshot();
    // mjSTATE_INTEGRATION starts with time, then qpos: poison the root's height.
    state.sim.0[3] = f64::NAN;
    let mut obs = vec![0.0; e.spec().obs_dim];
    e.restore(&state, &mut obs).unwrap();
    let t = e.step_into(&[0.0; 17], &mut obs).unwrap();
    assert!(t.sim_reset && t.truncated && !t.terminated, "{t:?}");
    assert!(obs.iter().all(|x| x.is_finite()), "MuJoCo reset the state");
    let after = e.step(&[0.0; 17]).unwrap();
    assert!(!after.truncated && !after.terminated);
}

#[test]
fn cartpole_discrete_has_cartpole_v1_semantics() {
    let mut e = make_env("cartpole-discrete");
    let obs = e.reset(Some(0));
    assert!(
        obs.iter().all(|x| x.abs() <= 0.05 + 1e-7),
        "U(±0.05) reset: {obs:?}"
    );
    assert!(e.step(&[0.5]).is_err(), "an action must be an index");
    assert!(e.step(&[2.0]).is_err(), "two actions: 0 and 1");
    // Pushing right every step: the cart accelerates right (obs[1] is ẋ), +1 per step,
    // including the step that terminates (|x| > 2.4 or |θ| > 12°).
    let t = e.step(&[1.0]).unwrap();
    assert!(t.obs[1] > 0.0);
    let mut k = 1;
    loop {
        let t = e.step(&[1.0]).unwrap();
        k += 1;
        assert_eq!(t.reward, 1.0);
        if t.terminated {
            let (x, th) = (t.obs[0] as f64, t.obs[2] as f64);
            assert!(
                x.abs() > 2.4 || th.abs() > 12f64.to_radians(),
                "{:?}",
                t.obs
            );
            break;
        }
        assert!(k < 500);
    }
}

#[test]
fn sensor_noise_is_gaussian_and_a_restore_observes_the_same_noise() {
    let task = |sd| {
        let p = env::TaskParams {
            reset_noise_scale: 0.01,
            sensor_noise: sd,
            ..Default::default()
        };
        env::task_with("quadruped-pomdp", p).unwrap()
    };
    let m = env::default_model(task(0.0).as_ref()).unwrap();
    let mut clean = Env::new(task(0.0), &m).unwrap();
    let mut noisy = Env::new(task(0.1), &m).unwrap();
    let mut diffs = Vec::new();
    let mut push =
        |a: &[f32], b: &[f32]| diffs.extend(a.iter().zip(b).map(|(x, y)| (y - x) as f64));
    push(&clean.reset(Some(3)), &noisy.reset(Some(3)));
    let action = [0.1f32; 12];
    let mut last = Vec::new();
    for _ in 0..30 {
        // The noise is on the observation only: the physics stay the same.
        last = noisy.step(&action).unwrap().obs;
        push(&clean.step(&action).unwrap().obs, &last);
    }
    let n = diffs.len() as f64;
    let mean = diffs.iter().sum::<f64>() / n;
    let sd = (diffs.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    assert!(
        mean.abs() < 0.02 && (sd - 0.1).abs() < 0.015,
        "mean {mean}, sd {sd} over {n}"
    );
    // A restored env re-observes its state with the noise it had, and goes on the same way.
    let snap = noisy.snapshot();
    let next = noisy.step(&action).unwrap().obs;
    let mut obs = vec![0.0; 16];
    noisy.restore(&snap, &mut obs).unwrap();
    assert_eq!(obs, last);
    let mut again = Env::new(task(0.1), &m).unwrap();
    let mut obs2 = vec![0.0; 16];
    again.restore(&snap, &mut obs2).unwrap();
    assert_eq!(obs, obs2);
    assert_eq!(noisy.step(&action).unwrap().obs, next);
}

#[test]
fn a_non_finite_number_in_a_model_is_refused_naming_the_element() {
    let base = include_str!("../models/cartpole.xml");
    let load = |from: &str, to: &str| {
        assert!(base.contains(from), "{from}");
        Model::from_xml_str("poisoned.xml", &base.replacen(from, to, 1)).map(|_| ())
    };
    for (from, to, named) in [
        (
            r#"<body name="pole" pos="0 0 0">"#,
            r#"<body name="pole" pos="0 nan 0">"#,
            "body 'pole' pos compiles to NaN",
        ),
        (
            r#"axis="0 1 0""#,
            // MuJoCo normalizes the axis: inf / inf.
            r#"axis="0 inf 0""#,
            "joint 'hinge' axis compiles to NaN",
        ),
        (
            r#"<joint damping="1""#,
            r#"<joint damping="nan""#,
            "joint 'slider' damping compiles to NaN",
        ),
        (
            r#"size="0.02 1""#,
            r#"size="0.02 inf""#,
            "geom 'rail' size compiles to inf",
        ),
        (
            r#"gear="100""#,
            r#"gear="nan""#,
            "actuator 'slide' gear compiles to NaN",
        ),
        (
            r#"timestep="0.02""#,
            r#"timestep="nan""#,
            "option timestep/gravity compiles to NaN",
        ),
    ] {
        let msg = format!("{:#}", load(from, to).expect_err(to));
        assert!(
            msg.starts_with("poisoned.xml: ") && msg.contains(named) && !msg.contains('\n'),
            "{to}: {msg}"
        );
    }
    // An infinite range is no error: it is a limit that never binds.
    load(r#"ctrlrange="-3 3""#, r#"ctrlrange="-inf inf""#).unwrap();
}

#[test]
fn the_built_in_quadruped_is_compiled_in_with_the_sha_of_its_urdf() {
    // It must not be read from the source tree, which a moved or installed binary lacks.
    let t = env::task("quadruped").unwrap();
    let m = env::default_model(t.as_ref()).unwrap();
    assert_eq!(m.source, "models/quadruped/quadruped.urdf");
    let on_disk = std::fs::read(crate::repo("models/quadruped/quadruped.urdf")).unwrap();
    assert_eq!(m.sha256, gruppo::sim::sha256_hex(&on_disk));
    assert_eq!(m.nu(), 12);
}

#[test]
fn ground_contacts_carry_the_weight_of_a_resting_box_and_push_it_up() {
    use gruppo::sim::{GroundContact, Sim};
    // A 2 kg box at rest on the floor, and a ball resting on the box: the ground holds up
    // both (3 kg), through the box alone; the ball's contact with the box is not the ground's.
    let m = Model::from_xml_str(
        "box",
        "<mujoco><worldbody><geom name='floor' type='plane' size='5 5 .1'/>\
         <body name='box' pos='0.3 -0.2 0.1'><freejoint/>\
         <geom type='box' size='.2 .1 .1' mass='2'/></body>\
         <body name='ball' pos='0.3 -0.2 0.25'><freejoint/>\
         <geom type='sphere' size='.05' mass='1'/></body>\
         </worldbody></mujoco>",
    )
    .unwrap();
    let mut sim = Sim::new(&m).unwrap();
    sim.reset();
    sim.step(1000);
    let ground = m.ground_geoms();
    let mut contacts: Vec<GroundContact> = Vec::new();
    sim.ground_contacts(&ground, &mut contacts);
    assert!(contacts.len() >= 4, "{contacts:?}");
    let box_body = m.id(gruppo::sim::ObjKind::Body, "box").unwrap();
    assert!(contacts.iter().all(|c| c.body == box_body), "{contacts:?}");
    let total: [f64; 3] = std::array::from_fn(|k| contacts.iter().map(|c| c.force[k]).sum::<f64>());
    let weight = 3.0 * 9.81;
    assert!((total[2] - weight).abs() < 1e-3 * weight, "{total:?}");
    assert!(total[0].abs() < 1e-6 && total[1].abs() < 1e-6, "{total:?}");
    // At the box's bottom face, within its footprint.
    for c in &contacts {
        assert!(c.pos[2].abs() < 1e-3, "{c:?}");
        assert!((c.pos[0] - 0.3).abs() <= 0.2 + 1e-6 && (c.pos[1] + 0.2).abs() <= 0.1 + 1e-6);
    }
}

#[test]
fn ground_contacts_skip_a_flex_touching_the_floor() {
    use gruppo::sim::{GroundContact, Sim};
    // A cloth (a flex, whose contacts name no geom) lying on the floor beside a box.
    let m = Model::from_xml_str(
        "cloth",
        "<mujoco><worldbody><geom name='floor' type='plane' size='5 5 .1'/>\
         <flexcomp name='cloth' type='grid' count='4 4 1' spacing='.05 .05 .05' \
         pos='0 0 .05' radius='.01' dim='2' mass='.1'><edge equality='true'/></flexcomp>\
         <body name='box' pos='1 0 .1'><freejoint/><geom type='box' size='.1 .1 .1'/></body>\
         </worldbody></mujoco>",
    )
    .unwrap();
    let mut sim = Sim::new(&m).unwrap();
    sim.reset();
    sim.step(300);
    let mut contacts: Vec<GroundContact> = Vec::new();
    sim.ground_contacts(&m.ground_geoms(), &mut contacts);
    let box_body = m.id(gruppo::sim::ObjKind::Body, "box").unwrap();
    assert!(!contacts.is_empty());
    assert!(contacts.iter().all(|c| c.body == box_body), "{contacts:?}");
}

fn commanded(ranges: [[f64; 2]; 3], every: u32) -> Env {
    let p = env::TaskParams {
        reset_noise_scale: 0.01,
        command_ranges: ranges,
        command_every: every,
        ..Default::default()
    };
    let t = env::task_with("quadruped-command", p).unwrap();
    let m = env::default_model(t.as_ref()).unwrap();
    Env::new(t, &m).unwrap()
}

fn tail_as_f64(obs: &[f32]) -> Vec<f64> {
    obs[obs.len() - 3..].iter().map(|&x| x as f64).collect()
}

#[test]
fn a_commanded_quadruped_draws_its_command_in_range_and_redraws_it_on_schedule() {
    let ranges = [[-0.5, 1.0], [-0.5, 0.5], [-1.0, 1.0]];
    let mut e = commanded(ranges, 7);
    assert_eq!(e.spec().obs_dim, 46 + 3);
    // Drawn per reset, over the whole of each range.
    let draws: Vec<Vec<f64>> = (0..40)
        .map(|seed| {
            e.reset(Some(seed));
            e.command().to_vec()
        })
        .collect();
    for (i, [lo, hi]) in ranges.into_iter().enumerate() {
        let xs: Vec<f64> = draws.iter().map(|c| c[i]).collect();
        let (min, max) = xs
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        assert!(lo <= min && max <= hi, "{i}: {min} {max}");
        assert!(max - min > 0.7 * (hi - lo), "{i}: {min} {max}");
    }
    // Observed as the last three values (f32), redrawn every 7 steps and only then; a step
    // is scored under the command that held during it.
    let obs = e.reset(Some(3));
    let mut cmd = e.command().to_vec();
    assert_eq!(
        tail_as_f64(&obs),
        cmd.iter().map(|&c| c as f32 as f64).collect::<Vec<_>>()
    );
    for k in 1..=21u32 {
        let t = e.step(&[0.0; 12]).unwrap();
        assert!(!t.terminated && !t.truncated);
        let scored: Vec<f64> = ["command_forward", "command_lateral", "command_yaw_rate"]
            .iter()
            .map(|n| e.info(n).unwrap())
            .collect();
        assert_eq!(scored, cmd, "step {k}");
        if k % 7 == 0 {
            assert_ne!(e.command(), &cmd[..], "step {k}");
            cmd = e.command().to_vec();
        } else {
            assert_eq!(e.command(), &cmd[..], "step {k}");
        }
        let tail = tail_as_f64(&t.obs);
        assert_eq!(
            tail,
            cmd.iter().map(|&c| c as f32 as f64).collect::<Vec<_>>()
        );
        // The tracking terms are kernels (σ² = 1) of the reported errors.
        let info = |n: &str| e.info(n).unwrap();
        let lin = ((info("forward_velocity") - scored[0]).powi(2)
            + (info("lateral_velocity") - scored[1]).powi(2))
        .sqrt();
        assert!((info("lin_vel_error") - lin).abs() < 1e-12);
        let terms: std::collections::BTreeMap<_, _> = t.info.into_iter().collect();
        let yaw_err = info("yaw_rate_error");
        assert!((yaw_err - (info("yaw_rate") - scored[2]).abs()).abs() < 1e-12);
        assert!((terms["tracking_lin"] - (-lin * lin).exp()).abs() < 1e-12);
        assert!((terms["tracking_yaw"] - 0.5 * (-yaw_err * yaw_err).exp()).abs() < 1e-12);
    }
    // A range of one value is that command exactly.
    let mut fixed = commanded([[0.3, 0.3], [0.0, 0.0], [-0.2, -0.2]], 5);
    fixed.reset(Some(1));
    for _ in 0..6 {
        fixed.step(&[0.0; 12]).unwrap();
    }
    assert_eq!(fixed.command(), &[0.3, 0.0, -0.2]);
}

#[test]
fn a_restored_commanded_env_keeps_its_command_and_redraws_the_same_next() {
    let ranges = env::DEFAULT_COMMAND_RANGES;
    let mut e = commanded(ranges, 4);
    let mut obs = e.reset(Some(11));
    for k in 0..6 {
        obs = e.step(&action(&obs, k, 12)).unwrap().obs;
    }
    let snap = e.snapshot();
    let run = |env: &mut Env, first: Vec<f32>| {
        let mut o = first;
        let mut out = Vec::new();
        for k in 0..10 {
            o = env.step(&action(&o, k, 12)).unwrap().obs;
            out.push((o.clone(), env.command().to_vec()));
        }
        out
    };
    let cont = run(&mut e, obs.clone());
    let mut f = commanded(ranges, 4);
    let mut o = vec![0.0; 49];
    f.restore(&snap, &mut o).unwrap();
    assert_eq!(o, obs);
    assert_eq!(run(&mut f, o.clone()), cont);
    // Three redraws happened in those ten steps (at episode steps 8, 12 and 16).
    let commands: std::collections::BTreeSet<String> =
        cont.iter().map(|(_, c)| format!("{c:?}")).collect();
    assert_eq!(commands.len(), 4, "{commands:?}");
    // A snapshot of a task without a command does not restore into one with a command.
    let plain = make_env("quadruped").snapshot();
    let e2 = format!("{:#}", f.restore(&plain, &mut o).unwrap_err());
    assert!(
        e2.contains("command of 0 values") && e2.contains("follows 3"),
        "{e2}"
    );
}

fn randomised(task: &str, r: env::Randomisation) -> Env {
    let p = env::TaskParams {
        reset_noise_scale: 0.0,
        randomisation: r,
        ..Default::default()
    };
    let t = env::task_with(task, p).unwrap();
    let m = env::default_model(t.as_ref()).unwrap();
    Env::new(t, &m).unwrap()
}

/// Summed vertical force of the ground on the robot, N.
fn ground_load(e: &Env) -> f64 {
    let mut contacts = Vec::new();
    e.sim()
        .ground_contacts(&e.sim().model().ground_geoms(), &mut contacts);
    contacts.iter().map(|c| c.force[2]).sum()
}

#[test]
fn an_episode_draws_its_friction_and_base_mass_and_the_ground_carries_that_mass() {
    let r = env::Randomisation {
        friction_scale: [0.5, 1.5],
        added_mass: [-1.0, 2.0],
        ..env::Randomisation::NONE
    };
    let mut e = randomised("quadruped", r);
    let nominal = e.sim().model().clone();
    let (base, _) = nominal.free_base().unwrap();
    let (mut fs, mut ms) = (Vec::new(), Vec::new());
    for seed in 0..40 {
        e.reset(Some(seed));
        let p = e.physics();
        fs.push(p.friction_scale);
        ms.push(p.added_mass);
        // Every geom's sliding friction scaled, the others kept; the mass on the base alone.
        let now = e.sim().geom_friction();
        for (g, f) in nominal.geom_friction().iter().enumerate() {
            assert_eq!(now[g], [f[0] * p.friction_scale, f[1], f[2]], "geom {g}");
        }
        for (b, &m) in nominal.body_mass().iter().enumerate() {
            let want = if b == base { m + p.added_mass } else { m };
            assert_eq!(e.sim().body_mass()[b], want, "body {b}");
        }
    }
    for (xs, [lo, hi]) in [(&fs, r.friction_scale), (&ms, r.added_mass)] {
        let min = xs.iter().cloned().fold(f64::MAX, f64::min);
        let max = xs.iter().cloned().fold(f64::MIN, f64::max);
        assert!(
            lo <= min && max <= hi && max - min > 0.7 * (hi - lo),
            "{min} {max}"
        );
    }
    // The same seed draws the same physics; the nominal model is untouched.
    e.reset(Some(7));
    let p7 = e.physics();
    e.reset(Some(8));
    e.reset(Some(7));
    assert_eq!(e.physics(), p7);
    assert_eq!(e.sim().model().body_mass(), nominal.body_mass());
    // Standing still on its servos, the robot weighs 3 kg more with 3 kg on its base.
    let heavy = env::Randomisation {
        added_mass: [3.0, 3.0],
        ..env::Randomisation::NONE
    };
    let load = |mut e: Env| {
        e.reset(Some(0));
        for _ in 0..150 {
            e.step(&[0.0; 12]).unwrap();
        }
        ground_load(&e)
    };
    let light = load(make_env("quadruped"));
    let weight = nominal.total_mass() * 9.81;
    assert!((light - weight).abs() < 0.02 * weight, "{light} {weight}");
    let extra = load(randomised("quadruped", heavy)) - light;
    assert!((extra - 3.0 * 9.81).abs() < 0.02 * weight, "{extra}");
}

#[test]
fn a_box_slides_as_far_as_its_scaled_friction_lets_it_and_nominal_physics_comes_back() {
    use gruppo::sim::Sim;
    let m = Model::from_xml_str(
        "slide",
        "<mujoco><option timestep='0.002'/><worldbody>\
         <geom type='plane' size='5 5 .1'/>\
         <body name='box' pos='0 0 0.1'><freejoint/>\
         <geom type='box' size='.1 .1 .1' mass='2'/></body>\
         </worldbody></mujoco>",
    )
    .unwrap();
    let (body, dof) = m.free_base().unwrap();
    // The speed a box launched at 2 m/s keeps after 0.1 s: 2 − μ g t for friction μ.
    let speed = |friction: f64, mass: f64| {
        let mut sim = Sim::new(&m).unwrap();
        sim.set_physics(friction, (body, mass), 1.0);
        sim.reset();
        sim.step(100);
        sim.qvel_mut()[dof] = 2.0;
        sim.step(50);
        sim.qvel()[dof]
    };
    for (mu, mass) in [(1.0, 0.0), (0.5, 0.0), (0.25, 3.0)] {
        let v = speed(mu, mass);
        let want = 2.0 - mu * 9.81 * 0.1;
        assert!(
            (v - want).abs() < 0.05,
            "μ {mu}, +{mass} kg: {v} against {want}"
        );
    }
    // Back to nominal values is the shared model again, bit for bit.
    let mut sim = Sim::new(&m).unwrap();
    sim.set_physics(0.3, (body, 1.0), 1.0);
    sim.set_physics(1.0, (body, 0.0), 1.0);
    assert_eq!(sim.body_mass(), m.body_mass());
    sim.reset();
    sim.step(100);
    sim.qvel_mut()[dof] = 2.0;
    sim.step(50);
    assert_eq!(sim.qvel()[dof].to_bits(), speed(1.0, 0.0).to_bits());
}

#[test]
fn motor_strength_scales_a_motors_and_a_servos_force_and_nominal_comes_back() {
    use gruppo::sim::Sim;
    let m = Model::from_xml_str(
        "arm",
        "<mujoco><option gravity='0 0 -9.81'/><worldbody>\
         <body name='base' pos='0 0 1'><freejoint/><geom type='box' size='.1 .1 .1' mass='5'/>\
         <body name='arm'><joint name='a' type='hinge' axis='0 1 0'/>\
         <geom type='capsule' fromto='0 0 0 .3 0 0' size='.02' mass='1'/>\
         <body name='arm2' pos='.3 0 0'><joint name='b' type='hinge' axis='0 1 0'/>\
         <geom type='capsule' fromto='0 0 0 .3 0 0' size='.02' mass='1'/></body></body></body>\
         </worldbody><actuator><motor joint='a' gear='20' ctrlrange='-1 1'/>\
         <position joint='b' kp='30' kv='2' ctrlrange='-1 1'/></actuator></mujoco>",
    )
    .unwrap();
    let (base, _) = m.free_base().unwrap();
    // Each actuator's joint torque for the same control in the same state, after the
    // strengths `s` were set one after another.
    let torques = |s: &[f64]| {
        let mut sim = Sim::new(&m).unwrap();
        for &s in s {
            sim.set_physics(1.0, (base, 0.0), s);
        }
        sim.reset();
        sim.qpos_mut()[7] = 0.2;
        sim.qpos_mut()[8] = -0.3;
        sim.qvel_mut()[6] = 0.5;
        sim.qvel_mut()[7] = 1.5;
        sim.ctrl_mut().copy_from_slice(&[0.7, 0.4]);
        sim.forward();
        [sim.qfrc_actuator()[6], sim.qfrc_actuator()[7]]
    };
    let nominal = torques(&[1.0]);
    // The motor's 20 · 0.7 and the servo's 30 (0.4 + 0.3) − 2 · 1.5, both times the strength.
    assert!((nominal[0] - 14.0).abs() < 1e-9, "{nominal:?}");
    assert!((nominal[1] - 18.0).abs() < 1e-9, "{nominal:?}");
    for s in [0.5, 0.8, 1.3] {
        let t = torques(&[s]);
        for j in 0..2 {
            assert!(
                (t[j] - s * nominal[j]).abs() < 1e-9,
                "×{s}, actuator {j}: {t:?}"
            );
        }
    }
    // Back to nominal is the shared model again, bit for bit.
    let back = torques(&[0.6, 1.0]);
    assert_eq!(back.map(f64::to_bits), nominal.map(f64::to_bits));
}

#[test]
fn an_episode_draws_its_motor_strength_and_a_muscle_is_refused_naming_it() {
    let r = env::Randomisation {
        motor_strength: [0.7, 1.1],
        ..env::Randomisation::NONE
    };
    let mut e = randomised("quadruped", r);
    let mut drawn = Vec::new();
    for seed in 0..30 {
        e.reset(Some(seed));
        let p = e.physics();
        assert_eq!((p.friction_scale, p.added_mass), (1.0, 0.0));
        drawn.push(p.motor_strength);
    }
    let min = drawn.iter().cloned().fold(f64::MAX, f64::min);
    let max = drawn.iter().cloned().fold(f64::MIN, f64::max);
    assert!(
        0.7 <= min && max <= 1.1 && max - min > 0.7 * 0.4,
        "{min} {max}"
    );
    // Only the drawn motor strength separates two envs on the same seed.
    let mut nominal = make_env("quadruped");
    let o = nominal.reset(Some(3));
    e.reset(Some(3));
    let a = action(&o, 0, 12);
    let (x, y) = (nominal.step(&a).unwrap().obs, e.step(&a).unwrap().obs);
    assert_ne!(x, y);
    // A snapshot keeps the drawn strength: a fresh env restored from it steps the same.
    let snap = e.snapshot();
    let mut f = randomised("quadruped", r);
    let mut o = vec![0.0; 46];
    f.restore(&snap, &mut o).unwrap();
    assert_eq!((f.physics(), &o), (e.physics(), &y));
    let b = action(&o, 1, 12);
    assert_eq!(f.step(&b).unwrap().obs, e.step(&b).unwrap().obs);
    let muscle = Model::from_xml_str(
        "limb",
        "<mujoco><worldbody><body name='torso' pos='0 0 1'><freejoint/>\
         <geom type='box' size='.1 .1 .1'/><body><joint name='knee' type='hinge'/>\
         <geom type='capsule' fromto='0 0 0 0 0 -.3' size='.02'/></body></body></worldbody>\
         <actuator><muscle name='quad' joint='knee' lengthrange='-1 1'/></actuator></mujoco>",
    )
    .unwrap();
    let params = env::TaskParams {
        randomisation: r,
        ..Default::default()
    };
    let task = env::task_with("quadruped", params).unwrap();
    let err = Env::new(task, &muscle).err().map(|e| e.to_string());
    assert!(
        err.as_deref().is_some_and(|e| e.contains(
            "config key 'motor_strength' = [0.7, 1.1]: actuator 'quad' of limb is a muscle"
        )),
        "{err:?}"
    );
}

#[test]
fn pushes_come_on_schedule_and_a_restore_repeats_them_and_the_drawn_physics() {
    let pushy = env::Randomisation {
        friction_scale: [0.6, 1.2],
        added_mass: [-0.5, 0.5],
        motor_strength: [1.0, 1.0],
        push_every: 25,
        push_velocity: 1.0,
    };
    let drawn_only = env::Randomisation {
        push_every: 0,
        ..pushy
    };
    // Each step's observation and base velocity.
    let run = |env: &mut Env, first: Vec<f32>, from: usize, n: usize| {
        let mut o = first;
        (from..from + n)
            .map(|k| {
                o = env.step(&action(&o, k, 12)).unwrap().obs;
                (o.clone(), env.sim().qvel()[..6].to_vec())
            })
            .collect::<Vec<_>>()
    };
    // The same episode with and without pushes: equal through step 25, apart from step 26
    // (by then the robot stands, so the push moves its feet over the ground).
    let mut a = randomised("quadruped", pushy);
    let mut b = randomised("quadruped", drawn_only);
    let (oa, ob) = (a.reset(Some(4)), b.reset(Some(4)));
    assert_eq!(oa, ob);
    assert_eq!(a.physics(), b.physics());
    let (ta, tb) = (run(&mut a, oa, 0, 26), run(&mut b, ob, 0, 26));
    assert_eq!(ta[..25], tb[..25]);
    assert_ne!(ta[25].0, tb[25].0);
    // The push is a change of the base's horizontal velocity (world x, y) of up to 1 m/s
    // each way, far beyond what one step of standing changes.
    let (va, vb) = (&ta[25].1, &tb[25].1);
    let dv = ((va[0] - vb[0]).powi(2) + (va[1] - vb[1]).powi(2)).sqrt();
    assert!(dv > 0.05 && dv < 1.5, "{va:?} {vb:?}");
    // A snapshot just before a push (after step 50: one starts step 51) and one between
    // pushes (after step 82): a fresh env restored from either continues bitwise, pushes
    // and drawn physics included.
    let mut obs = run(&mut a, ta[25].0.clone(), 26, 24).pop().unwrap().0;
    let mut k = 50;
    for extra in [0, 2] {
        if extra > 0 {
            obs = run(&mut a, obs, k, extra).pop().unwrap().0;
            k += extra;
        }
        let snap = a.snapshot();
        assert_eq!(snap.physics, Some(a.physics()));
        let mut f = randomised("quadruped", pushy);
        let mut o = vec![0.0; 46];
        f.restore(&snap, &mut o).unwrap();
        assert_eq!(o, obs);
        assert_eq!(f.physics(), a.physics());
        let cont = run(&mut a, obs, k, 30);
        assert_eq!(run(&mut f, o, k, 30), cont);
        obs = cont.last().unwrap().0.clone();
        k += 30;
    }
    // Across a change of keys (a resume with other ones), an episode goes on in the
    // physics it had, and the next reset follows the env's own keys.
    let mut plain = make_env("quadruped");
    let mut o = vec![0.0; 46];
    let drawn = a.physics();
    plain.restore(&a.snapshot(), &mut o).unwrap();
    assert_eq!(plain.physics(), drawn);
    assert_eq!(plain.sim().body_mass(), a.sim().body_mass());
    plain.reset(Some(1));
    assert_eq!(plain.physics(), env::EpisodePhysics::NOMINAL);
    assert_eq!(plain.sim().body_mass(), plain.sim().model().body_mass());
    let nominal = make_env("quadruped").snapshot();
    assert_eq!(nominal.physics, None);
    a.restore(&nominal, &mut o).unwrap();
    assert_eq!(a.physics(), env::EpisodePhysics::NOMINAL);
    a.reset(Some(4));
    assert_eq!(a.physics(), drawn);
}

#[test]
fn an_added_mass_that_leaves_the_base_weightless_is_refused_naming_the_key() {
    let r = env::Randomisation {
        added_mass: [-1000.0, 0.0],
        ..env::Randomisation::NONE
    };
    let p = env::TaskParams {
        randomisation: r,
        ..Default::default()
    };
    let t = env::task_with("quadruped", p).unwrap();
    let m = env::default_model(t.as_ref()).unwrap();
    let e = format!("{:#}", Env::new(t, &m).err().unwrap());
    assert!(
        e.starts_with("config key 'added_mass' = [-1000, 0]: the base body 'trunk'")
            && e.contains("so the lower end must be above"),
        "{e}"
    );
}

#[test]
fn the_tracking_kernels_take_the_configured_width() {
    // The same steps scored with σ² = 1 and σ² = 0.25: each kernel exp(−e / σ²) is then
    // the fourth power of the other (tracking_yaw carries a weight of 0.5).
    for (task, kernels) in [
        ("quadruped", &[("tracking", 1.0)][..]),
        (
            "quadruped-command",
            &[("tracking_lin", 1.0), ("tracking_yaw", 0.5)],
        ),
    ] {
        let terms = |sigma: f64| {
            let p = env::TaskParams {
                tracking_sigma: sigma,
                ..Default::default()
            };
            let t = env::task_with(task, p).unwrap();
            let m = env::default_model(t.as_ref()).unwrap();
            let mut e = Env::new(t, &m).unwrap();
            let mut obs = e.reset(Some(2));
            let mut out = Vec::new();
            for k in 0..30 {
                let t = e.step(&action(&obs, k, 12)).unwrap();
                obs = t.obs;
                let info: std::collections::BTreeMap<_, _> = t.info.into_iter().collect();
                for &(name, weight) in kernels {
                    out.push((info[name] / weight, weight));
                }
            }
            out
        };
        let (wide, narrow) = (terms(1.0), terms(0.25));
        assert!(wide.iter().any(|&(w, _)| w < 0.9), "{task}: {wide:?}");
        for ((w, _), (n, _)) in wide.iter().zip(&narrow) {
            assert!((n - w.powi(4)).abs() < 1e-9, "{task}: {n} against {w}⁴");
        }
    }
}
