//! The project's own goldens: zero and random actions on every task, and a tiny trained
//! cartpole policy, 200 steps each. Physics fields must match to 1e-9 (the policy's re-run on
//! the golden's own actions), policy actions to 1e-5. Regenerate with `GRUPPO_BLESS=1 make
//! test` after an intended change.
use std::path::PathBuf;

use gruppo::config::ConfigBuilder;
use gruppo::regress::{check_golden, record_golden, write_golden, GoldenInputs, GoldenPolicy};

const STEPS: usize = 200;
const TASKS: [&str; 11] = [
    "cartpole",
    "cartpole-discrete",
    "cartpole-pomdp",
    "cartpole-swingup",
    "humanoid",
    "humanoid-pomdp",
    "walker",
    "quadruped",
    "quadruped-pomdp",
    "racetrack",
    "racetrack-continuous",
];

fn dir() -> PathBuf {
    PathBuf::from(crate::repo("tests/golden"))
}

fn cases() -> Vec<(PathBuf, GoldenInputs, Option<String>)> {
    let mut v = Vec::new();
    for task in TASKS {
        for (name, policy) in [
            ("zero", GoldenPolicy::Zero),
            ("random", GoldenPolicy::Random),
        ] {
            let config = ConfigBuilder::for_task(task).unwrap().build(task).unwrap();
            v.push((
                dir().join(format!("{task}-{name}.json")),
                GoldenInputs {
                    config,
                    model_path: None,
                    seed: 7,
                    steps: STEPS,
                    episodes: 1,
                    policy,
                    run: None,
                    checkpoint: None,
                },
                None,
            ));
        }
    }
    let run = dir().join("cartpole-policy");
    let config = ConfigBuilder::from_file(&run.join("config.toml"))
        .unwrap()
        .build("run")
        .unwrap();
    v.push((
        dir().join("cartpole-policy.json"),
        GoldenInputs {
            config,
            model_path: None,
            seed: 7,
            steps: STEPS,
            episodes: 2,
            policy: GoldenPolicy::Run,
            run: Some(run),
            checkpoint: None,
        },
        Some("cartpole-policy".to_string()),
    ));
    v
}

#[test]
fn goldens_match() {
    let bless = std::env::var("GRUPPO_BLESS").is_ok_and(|v| v == "1");
    let mut failures = Vec::new();
    for (path, inputs, run_label) in cases() {
        if bless || !path.exists() {
            let g = record_golden(&inputs, run_label).unwrap();
            write_golden(&path, &g).unwrap();
            eprintln!("blessed {}", path.display());
            continue;
        }
        let report = check_golden(&path, None).unwrap();
        if let Some(d) = &report.comparison.first {
            failures.push(format!(
                "golden {}: first divergence at {d} ({} of {} steps matched){}",
                path.file_name().unwrap().to_string_lossy(),
                report.comparison.matched,
                report.comparison.total,
                report
                    .causes
                    .iter()
                    .map(|c| format!("; {c}"))
                    .collect::<String>()
            ));
        }
    }
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
}

#[test]
fn a_changed_model_is_named_as_the_cause() {
    // Re-run the cartpole golden's inputs on a cartpole with a heavier pole.
    let path = dir().join("cartpole-random.json");
    let golden = gruppo::regress::read_golden(&path).unwrap();
    let scratch = super::cli::tempdir("golden-model");
    let xml =
        include_str!("../models/cartpole.xml").replace("size=\"0.049 0.3\"", "size=\"0.059 0.3\"");
    let model = scratch.join("cartpole.xml");
    std::fs::write(&model, xml).unwrap();
    let mut g = golden.clone();
    g.model_path = Some(model.display().to_string());
    let moved = scratch.join("g.json");
    write_golden(&moved, &g).unwrap();
    let report = check_golden(&moved, None).unwrap();
    let d = report
        .comparison
        .first
        .expect("a heavier pole changes the trajectory");
    assert_eq!(d.field, "obs", "{d}");
    assert!(
        report
            .causes
            .iter()
            .any(|c| c.contains("the model changed")),
        "{:?}",
        report.causes
    );
}

/// A policy golden recorded on another CPU, where MKL's and libtorch's kernels round the
/// policy's products in other last bits: the check judges the actions within 1e-5 and re-runs
/// the physics on the golden's own actions, so the rounding does not grow through the physics.
/// Such a golden is simulated here by recording with every weight scaled by 1 + 1e-6.
#[test]
fn a_policy_golden_from_another_cpu_matches_and_a_changed_policy_does_not() {
    use gruppo::regress::{compare, golden_inputs, run_inputs, Tolerance};
    let path = dir().join("cartpole-policy.json");
    let golden = gruppo::regress::read_golden(&path).unwrap();
    let mut inputs = golden_inputs(&path, &golden).unwrap();
    let here = run_inputs(&inputs, None).unwrap().episodes;
    let scratch = super::cli::tempdir("golden-cpu");
    let mut elsewhere = |scale: f64| {
        let run = scratch.join(format!("run-{scale}"));
        copy_dir(&dir().join("cartpole-policy"), &run);
        let weights = gruppo::checkpoint::latest(&run)
            .unwrap()
            .join("policy.safetensors");
        let scaled: Vec<(String, tch::Tensor)> = tch::Tensor::read_safetensors(&weights)
            .unwrap()
            .into_iter()
            .map(|(name, t)| (name, t * scale))
            .collect();
        tch::Tensor::write_safetensors(&scaled, &weights).unwrap();
        inputs.run = Some(run);
        let mut g = record_golden(&inputs, None).unwrap();
        g.run = Some(dir().join("cartpole-policy").display().to_string());
        let moved = scratch.join(format!("scaled-{scale}.json"));
        write_golden(&moved, &g).unwrap();
        (g, check_golden(&moved, None).unwrap())
    };
    let (g, report) = elsewhere(1.0 + 1e-6);
    assert_eq!(report.comparison.first, None);
    assert_eq!(report.comparison.matched, 2 * STEPS);
    // Closed-loop, this machine's actions would have left the golden's physics.
    let closed = compare(&g.episodes, &here, Tolerance::PHYSICS, Tolerance::POLICY);
    let d = closed.first.expect("the scaled weights change the physics");
    assert_eq!(d.field, "obs", "{d}");
    // A policy that acts otherwise beyond the tolerance is still caught, at its action.
    let (_, report) = elsewhere(1.01);
    let d = report
        .comparison
        .first
        .expect("a 1% change is a divergence");
    assert_eq!(
        (d.episode, d.step, d.field.as_str()),
        (0, 0, "action"),
        "{d}"
    );
}

#[test]
fn a_golden_of_another_format_or_with_a_changed_task_is_refused() {
    let golden = gruppo::regress::read_golden(&dir().join("cartpole-random.json")).unwrap();
    let scratch = super::cli::tempdir("golden-refused");
    let path = scratch.join("g.json");
    let refused = |g: &gruppo::regress::Golden| {
        write_golden(&path, g).unwrap();
        format!("{:#}", check_golden(&path, None).err().expect("refused"))
    };
    let mut g = golden.clone();
    g.format += 1;
    let e = refused(&g);
    assert!(
        e.contains("g.json: golden format 2, this gruppo reads format 1"),
        "{e}"
    );
    let mut g = golden.clone();
    g.task = "walker".into();
    let e = refused(&g);
    assert!(
        e.contains("key 'task' is 'walker'") && e.contains("'cartpole'"),
        "{e}"
    );
    // A golden that holds no steps would pass while pinning nothing.
    let mut g = golden.clone();
    g.episodes.clear();
    assert!(refused(&g).contains("g.json: holds no episodes"));
    let mut g = golden.clone();
    g.episodes[0].clear();
    assert!(refused(&g).contains("g.json: episode 0 holds no steps"));
    // Every episode holds `steps` steps, which is what a check re-runs: one with its last
    // step cut (or a `steps` edited to a billion) is refused before anything runs.
    let mut g = golden;
    let n = g.episodes[0].len();
    g.episodes[0].pop();
    assert!(refused(&g).contains(&format!(
        "g.json: key 'steps' is {n} but episode 0 holds {} steps",
        n - 1
    )));
    // Trajectories of other lengths diverge in length, whichever is the shorter.
    let full = gruppo::regress::read_golden(&dir().join("cartpole-random.json")).unwrap();
    let tol = gruppo::regress::Tolerance::PHYSICS;
    let d = gruppo::regress::compare(&g.episodes, &full.episodes, tol, tol)
        .first
        .expect("diverges");
    assert_eq!((d.field.as_str(), d.step), ("length", n - 1));
    assert_eq!((d.expected, d.got), ((n - 1).to_string(), n.to_string()));
    let c = gruppo::regress::compare(&full.episodes, &g.episodes, tol, tol);
    let d = c.first.expect("diverges");
    assert_eq!(
        (d.field.as_str(), d.step, c.matched),
        ("length", n - 1, n - 1)
    );
    assert_eq!((d.expected, d.got), (n.to_string(), (n - 1).to_string()));
}

#[test]
fn a_golden_from_other_versions_names_them_as_causes() {
    let path = dir().join("cartpole-random.json");
    let untouched = check_golden(&path, None).unwrap();
    assert!(
        !untouched.causes.iter().any(|c| c.contains("changed:")),
        "{:?}",
        untouched.causes
    );
    assert_eq!(
        untouched.fresh.mujoco_version,
        gruppo::sim::mujoco_version(),
        "the re-run records the MuJoCo it ran on"
    );
    let mut g = gruppo::regress::read_golden(&path).unwrap();
    g.mujoco_version = "3.0.0".into();
    g.gruppo_version = "0.0.1".into();
    // The version stays the same across commits; the commit, where the build knew it, names
    // one that changed the converter, an env or the policy code.
    assert_eq!(
        g.gruppo_commit, None,
        "the committed goldens predate the field"
    );
    g.gruppo_commit = Some("0123456789abcdef0123".into());
    let scratch = super::cli::tempdir("golden-versions");
    let moved = scratch.join("g.json");
    write_golden(&moved, &g).unwrap();
    let causes = check_golden(&moved, None).unwrap().causes;
    let now = gruppo::sim::mujoco_version();
    for want in [
        format!("MuJoCo changed: 3.0.0 in the golden, {now} now"),
        format!(
            "gruppo changed: 0.0.1 in the golden, {} now",
            env!("CARGO_PKG_VERSION")
        ),
    ] {
        assert!(causes.contains(&want), "{want:?} not in {causes:?}");
    }
    let commit_cause = causes.iter().find(|c| c.contains("another commit"));
    match &untouched.fresh.gruppo_commit {
        Some(now) => assert_eq!(
            commit_cause,
            Some(&format!(
                "gruppo was built from another commit: 0123456789ab in the golden, {} now (its \
                 converter, envs or policy code may have changed)",
                &now[..12]
            ))
        ),
        None => assert_eq!(commit_cause, None, "a build outside git knows no commit"),
    }
    // A golden recorded now carries the commit, and its re-run names none.
    let fresh = scratch.join("fresh.json");
    write_golden(&fresh, &untouched.fresh).unwrap();
    let report = check_golden(&fresh, None).unwrap();
    assert!(
        !report.causes.iter().any(|c| c.contains("another commit")),
        "{:?}",
        report.causes
    );
}

/// 1,000 goldens (a random-action one and a trained policy's) with 1–3 values replaced by
/// extremes, wrong types or odd strings, or a line of their stored config changed: a check
/// is a pass, a divergence or a one-line error, never a panic.
#[test]
fn corrupted_goldens_never_panic_on_check() {
    use rand::{Rng, SeedableRng};
    let scratch = super::cli::tempdir("golden-fuzz");
    copy_dir(
        &dir().join("cartpole-policy"),
        &scratch.join("cartpole-policy"),
    );
    let bases: Vec<serde_json::Value> = ["cartpole-random.json", "cartpole-policy.json"]
        .iter()
        .map(|f| serde_json::from_slice(&std::fs::read(dir().join(f)).unwrap()).unwrap())
        .collect();
    // Top-level keys are drawn as often as the thousands of trajectory values together.
    let pointers: Vec<(Vec<String>, Vec<String>)> = bases
        .iter()
        .map(|b| {
            let all = super::fuzz::json_pointers(b);
            let top = all.iter().filter(|p| p.matches('/').count() == 1).cloned();
            (top.collect(), all)
        })
        .collect();
    let config_values = ["0", "-1", "1e300", "nan", "inf", "\"x\"", "[]", "true"];
    let file = scratch.join("g.json");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(super::fuzz::fuzz_seed(2));
    let mut outcomes = [0usize; 3];
    let cases = super::fuzz::fuzz_cases(1000) as usize;
    for case in 0..cases {
        let b = case % 2;
        let mut g = bases[b].clone();
        for _ in 0..rng.random_range(1..4) {
            let (top, all) = &pointers[b];
            if rng.random_bool(0.25) {
                let config = g["config"].as_str().unwrap_or("").to_string();
                let lines: Vec<&str> = config.lines().collect();
                let i = rng.random_range(0..lines.len().max(1));
                let value = config_values[rng.random_range(0..config_values.len())];
                let edited: Vec<String> = lines
                    .iter()
                    .enumerate()
                    .map(|(j, l)| match l.split_once(" = ") {
                        Some((k, _)) if j == i => format!("{k} = {value}"),
                        _ => l.to_string(),
                    })
                    .collect();
                g["config"] = edited.join("\n").into();
            } else {
                let set = if rng.random_bool(0.5) { top } else { all };
                let at = &set[rng.random_range(0..set.len())];
                if rng.random_bool(0.75) {
                    super::fuzz::replace_keeping_kind(&mut g, at, &mut rng);
                } else {
                    super::fuzz::replace_with_extreme(&mut g, at, &mut rng);
                }
            }
        }
        std::fs::write(&file, g.to_string()).unwrap();
        match check_golden(&file, None) {
            Ok(r) => outcomes[usize::from(r.comparison.first.is_some())] += 1,
            Err(e) => {
                let msg = format!("{e:#}");
                assert!(
                    !msg.contains('\n'),
                    "case {case}: a multi-line error: {msg}"
                );
                outcomes[2] += 1;
            }
        }
    }
    // [passes, divergences, errors]: about 1 in 5 re-run (67 passes and 159 divergences at
    // this seed); far fewer would mean the unmutated goldens themselves no longer check.
    assert!((outcomes[0] + outcomes[1]) * 10 >= cases, "{outcomes:?}");
}

fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dest = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dest);
        } else {
            std::fs::copy(e.path(), dest).unwrap();
        }
    }
}

/// The compiled model's digest tells a model that compiles to other numbers from the same text
/// (here a mesh file the URDF names), and, when it is unchanged, narrows what another commit
/// of gruppo may have changed.
#[test]
fn a_golden_names_a_model_that_compiles_differently_from_the_same_text() {
    let scratch = super::cli::tempdir("golden-compiled");
    let pkg = scratch.join("quadruped");
    std::fs::create_dir_all(pkg.join("meshes")).unwrap();
    let mesh = pkg.join("meshes/head.stl");
    for f in ["quadruped.urdf", "meshes/head.stl"] {
        std::fs::copy(crate::repo(&format!("models/quadruped/{f}")), pkg.join(f)).unwrap();
    }
    let inputs = GoldenInputs {
        config: ConfigBuilder::for_task("quadruped")
            .unwrap()
            .build("t")
            .unwrap(),
        model_path: Some(pkg.join("quadruped.urdf")),
        seed: 7,
        steps: 20,
        episodes: 1,
        policy: GoldenPolicy::Zero,
        run: None,
        checkpoint: None,
    };
    let g = record_golden(&inputs, None).unwrap();
    assert_eq!(g.model_compiled_sha256.as_ref().map(String::len), Some(64));
    let path = scratch.join("g.json");
    write_golden(&path, &g).unwrap();
    let compiled_cause = |p: &std::path::Path| {
        let causes = check_golden(p, None).unwrap().causes;
        causes.into_iter().find(|c| c.contains("compiles"))
    };
    assert_eq!(compiled_cause(&path), None);
    // Stretch the binary STL's vertices (50-byte triangles after an 84-byte header; each
    // holds a normal, then three vertices of three f32).
    let original = std::fs::read(&mesh).unwrap();
    let mut stretched = original.clone();
    for tri in stretched[84..].chunks_exact_mut(50) {
        for v in tri[12..48].chunks_exact_mut(4) {
            let x = f32::from_le_bytes(v.try_into().unwrap()) * 1.5;
            v.copy_from_slice(&x.to_le_bytes());
        }
    }
    // MuJoCo caches a mesh file by its path and modification time, in this process.
    let rewrite = |bytes: &[u8], secs: u64| {
        std::fs::write(&mesh, bytes).unwrap();
        let later = std::time::SystemTime::now() + std::time::Duration::from_secs(secs);
        let file = std::fs::File::options().write(true).open(&mesh).unwrap();
        file.set_modified(later).unwrap();
    };
    rewrite(&stretched, 10);
    let cause = compiled_cause(&path).expect("a stretched mesh compiles differently");
    assert!(
        cause.starts_with(
            "the model compiles differently: its text is the golden's, but the \
                           compiled model's sha256 is "
        ),
        "{cause}"
    );
    assert!(cause.ends_with("quadruped.urdf)"), "{cause}");
    // With the mesh back, a golden from another commit names the code, not the model.
    rewrite(&original, 20);
    let mut other = g.clone();
    other.gruppo_commit = Some("0123456789abcdef0123".into());
    write_golden(&path, &other).unwrap();
    match g.gruppo_commit {
        Some(_) => assert!(
            compiled_cause(&path).is_some_and(|c| c.ends_with(
                "(the model compiles as it did, so its envs or policy code may have changed)"
            )),
            "{:?}",
            check_golden(&path, None).unwrap().causes
        ),
        None => assert_eq!(
            compiled_cause(&path),
            None,
            "a build outside git knows no commit"
        ),
    }
}
