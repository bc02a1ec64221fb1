//! The binary's contract: one-line errors with exit code 2 for bad input, and no panics.
use std::path::Path;
use std::process::Command;

pub fn gruppo(args: &[&str]) -> (i32, String, String) {
    gruppo_in(Path::new("."), args)
}

/// [`gruppo`], run from the folder `dir` (relative paths in `args` resolve there).
pub fn gruppo_in(dir: &Path, args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_gruppo"))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("run gruppo");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn assert_input_error(args: &[&str], needle: &str) {
    let (code, _, err) = gruppo(args);
    assert_eq!(code, 2, "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert!(err.contains(needle), "{args:?}: {err}");
    assert!(!err.contains("panicked"));
}

#[test]
fn bad_inputs_get_one_line_errors_and_exit_2() {
    let dir = tempdir("bad-inputs");
    let out = dir.join("run");
    let o = out.to_str().unwrap();
    assert_input_error(&["train", "--task", "nope", "-o", o], "unknown task 'nope'");
    // clap lists missing arguments on lines of their own; the one line keeps them.
    assert_input_error(
        &["convert"],
        "error: the following required arguments were not provided: --out <OUT>, <URDF> (see \
         --help)",
    );
    assert_input_error(
        &["train", "--task", "cartpole", "--set", "bogus=1", "-o", o],
        "unknown key 'bogus'",
    );
    assert_input_error(
        &["train", "--task", "cartpole", "--set", "lr=-1", "-o", o],
        "'lr'",
    );
    if !tch::Cuda::is_available() {
        assert_input_error(
            &["train", "--task", "cartpole", "--device", "cuda", "-o", o],
            "device = cuda: no CUDA GPU is available",
        );
    }
    // An empty rollout was written with exit 0; a model with one actuator was "1 actuators".
    assert_input_error(
        &[
            "rollout", "--task", "cartpole", "--policy", "zero", "--steps", "0",
        ],
        "--steps must be at least 1",
    );
    let cartpole = crate::repo("models/cartpole.xml");
    assert_input_error(
        &["train", "--task", "walker", "--model", cartpole, "-o", o],
        "cartpole.xml: model has nq 2, nv 2; task 'walker' reads nq 9, nv 9 (Gymnasium's \
         walker2d.xml: root x, z and angle, then 6 hinges)",
    );
    // A model with the right actuators but not the layout a task reads panicked on its
    // first observation (found by `fuzz::mutated_task_models_never_panic_or_abort`).
    let slider = dir.join("slider.xml");
    std::fs::write(
        &slider,
        r#"<mujoco><worldbody><body><joint name="s" type="slide" axis="1 0 0"/><geom size="0.1"/></body></worldbody><actuator><motor joint="s"/></actuator></mujoco>"#,
    )
    .unwrap();
    assert_input_error(
        &[
            "eval",
            "--task",
            "cartpole",
            "--policy",
            "zero",
            "--model",
            slider.to_str().unwrap(),
        ],
        "slider.xml: model has nq 1, nv 1; task 'cartpole' reads nq 2, nv 2 (a slide joint for \
         the cart, then a hinge for the pole)",
    );
    let humanoid_like = crate::repo("models/walker.xml");
    assert_input_error(
        &[
            "eval",
            "--task",
            "humanoid",
            "--policy",
            "zero",
            "--model",
            humanoid_like,
        ],
        "walker.xml: model has nq 9, nv 9, 8 bodies; task 'humanoid' reads nq 24, nv 23, 14 bodies",
    );
    assert_input_error(
        &["inspect", "/no/such/file.xml"],
        "/no/such/file.xml: model file not found",
    );
    assert_input_error(
        &["inspect", dir.to_str().unwrap()],
        "is a folder, expected a model file",
    );
    assert_input_error(
        &[
            "train",
            "--task",
            "cartpole",
            "--steps",
            "18446744073709551615",
            "-o",
            o,
        ],
        "--steps 18446744073709551615: expected at most 9223372036854775807",
    );
    // Non-finite numbers in float flags (`--seconds inf` panicked in `Duration`).
    assert_input_error(
        &["bench", "--task", "cartpole", "--seconds", "inf"],
        "--seconds inf: expected a number of seconds in (0, 604800]",
    );
    // A run folder under a file.
    let file = dir.join("a-file");
    std::fs::write(&file, "").unwrap();
    let under = file.join("run");
    assert_input_error(
        &["train", "--task", "cartpole", "-o", under.to_str().unwrap()],
        "a-file/run: cannot create the run folder: Not a directory",
    );
    assert_input_error(
        &["bench", "--task", "cartpole", "--iters", "0"],
        "invalid value '0' for '--iters <ITERS>'",
    );
    // An MJCF value that MuJoCo compiles without an error (it warns only of a literal NaN).
    let inf = dir.join("inf.xml");
    let cartpole = include_str!("../models/cartpole.xml");
    std::fs::write(
        &inf,
        cartpole.replace(r#"size="0.02 1""#, r#"size="0.02 inf""#),
    )
    .unwrap();
    assert_input_error(
        &[
            "train",
            "--task",
            "cartpole",
            "--model",
            inf.to_str().unwrap(),
            "-o",
            o,
        ],
        "inf.xml: geom 'rail' size compiles to inf; expected finite numbers",
    );
    // A literal NaN: MuJoCo's warning joins the error's one line (it was a line of its own).
    let nan = dir.join("nan.xml");
    let pole = r#"<body name="pole" pos="0 0 0""#;
    std::fs::write(
        &nan,
        cartpole.replace(pole, r#"<body name="pole" pos="0 0 NaN""#),
    )
    .unwrap();
    assert_input_error(
        &["inspect", nan.to_str().unwrap()],
        "nan.xml: body 'pole' pos compiles to NaN; expected finite numbers (MuJoCo warned: XML \
         contains a 'NaN'",
    );
    // A model that loads keeps MuJoCo's warning, on a line of its own.
    let rgba = r#"rgba="0 0.7 0.7 1""#;
    std::fs::write(&nan, cartpole.replacen(rgba, r#"rgba="0 NaN 0.7 1""#, 1)).unwrap();
    let (code, _, err) = gruppo(&["inspect", nan.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(
        err.trim(),
        "warning: MuJoCo: XML contains a 'NaN'. Please check it carefully."
    );
    let urdf = crate::repo("models/quadruped/quadruped.urdf");
    let xml = dir.join("q.xml");
    let convert = ["convert", urdf, "-o", xml.to_str().unwrap()];
    let check = ["regress", "check", "any.json"];
    // A negative number reaches the same check as NaN (clap took it for a flag and suggested
    // `--`), in exponent form too, which clap's negative-number test does not recognise.
    for (args, flag, needle) in [
        (
            &convert[..],
            ["--kp", "nan"],
            "--kp NaN: expected a finite stiffness > 0",
        ),
        (
            &convert,
            ["--kp", "-5"],
            "--kp -5: expected a finite stiffness > 0",
        ),
        (
            &convert,
            ["--kv", "-0.5"],
            "--kv -0.5: expected a finite damping >= 0",
        ),
        (
            &convert,
            ["--kv", "inf"],
            "--kv inf: expected a finite damping >= 0",
        ),
        (
            &check,
            ["--atol", "nan"],
            "--atol NaN: expected a finite tolerance >= 0",
        ),
        (
            &check,
            ["--rtol", "-1"],
            "--rtol -1: expected a finite tolerance >= 0",
        ),
        (
            &check,
            ["--atol", "-1e-3"],
            "--atol -0.001: expected a finite tolerance >= 0",
        ),
        (
            &["bench", "--task", "cartpole"],
            ["--seconds", "-1e1"],
            "--seconds -10: expected",
        ),
    ] {
        assert_input_error(&[args, &flag[..]].concat(), needle);
    }
    // An output that names a folder is refused, --force or not, and the folder is kept.
    let folder = dir.join("a-folder");
    std::fs::create_dir_all(folder.join("inside")).unwrap();
    let f = folder.to_str().unwrap();
    let run = crate::repo("tests/golden/cartpole-policy");
    let zero = ["--task", "cartpole", "--policy", "zero", "--steps", "3"];
    for args in [
        &["convert", urdf][..],
        &["plot", "--run", run],
        &["replay", "--run", run],
        &[&["rollout"][..], &zero].concat(),
        &[&["regress", "record"][..], &zero].concat(),
    ] {
        assert_input_error(
            &[args, &["-o", f, "--force"]].concat(),
            "a-folder: is a folder; expected the name of an output file",
        );
    }
    assert!(folder.join("inside").is_dir());
    // clap's usage errors are one line too, with its tip kept.
    assert_input_error(
        &["trian"],
        "unrecognized subcommand 'trian'; a similar subcommand exists: 'train'",
    );
    assert_input_error(
        &[
            "train",
            "--task",
            "cartpole",
            "--replay-every",
            "0",
            "-o",
            o,
        ],
        "invalid value '0' for '--replay-every <K>'",
    );
    assert_input_error(
        &["train", "--task", "cartpole", "--set", "lr=abc", "-o", o],
        "--set: config key 'lr' = \"abc\": invalid type",
    );
    let bad = dir.join("bad.xml");
    std::fs::write(&bad, "<mujoco><worldbody><geom type='box'/></worldbody>").unwrap();
    assert_input_error(&["inspect", bad.to_str().unwrap()], "bad.xml");
    assert_input_error(
        &[
            "train",
            "--task",
            "cartpole",
            "--model",
            bad.to_str().unwrap(),
            "-o",
            o,
        ],
        "bad.xml",
    );
    let cfg = dir.join("c.toml");
    std::fs::write(&cfg, "lr = 0.1\nwat = 3\n").unwrap();
    assert_input_error(
        &[
            "train",
            "--task",
            "cartpole",
            "--config",
            cfg.to_str().unwrap(),
            "-o",
            o,
        ],
        "unknown key 'wat'",
    );
    assert!(!out.exists(), "nothing written on bad input");
    assert_input_error(
        &["eval", "--run", dir.to_str().unwrap(), "--json"],
        "not a training run",
    );
}

#[test]
fn existing_run_is_not_overwritten_without_force() {
    let dir = tempdir("no-overwrite");
    let run = dir.join("run");
    let r = run.to_str().unwrap();
    let (code, _, err) = gruppo(&["train", "--task", "cartpole", "--steps", "512", "-o", r]);
    assert_eq!(code, 0, "{err}");
    assert!(!err.contains("not a multiple"), "{err}");
    let before = std::fs::read(run.join("metrics.jsonl")).unwrap();
    assert_input_error(
        &["train", "--task", "cartpole", "--steps", "512", "-o", r],
        "already holds a run",
    );
    assert_eq!(std::fs::read(run.join("metrics.jsonl")).unwrap(), before);
    // A length that is not a whole number of iterations (512 steps for cartpole) is
    // rounded up, and said so.
    let (code, _, err) = gruppo(&[
        "train", "--task", "cartpole", "--steps", "600", "-o", r, "--force",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("--steps 600 is not a multiple of the 512 env steps of an iteration; training runs to step 1024"),
        "{err}"
    );
    assert!(run.join("checkpoints/step_1024").is_dir(), "{err}");
    let (code, out, _) = gruppo(&["eval", "--run", r, "--episodes", "2", "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    for key in [
        "task",
        "episodes",
        "mean_return",
        "std_return",
        "min_return",
        "max_return",
        "mean_length",
        "terminated_frac",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {out}");
    }
}

#[test]
fn tasks_and_inspect_json() {
    let (code, out, _) = gruppo(&["tasks", "--json"]);
    assert_eq!(code, 0);
    assert!(out.contains("\"cartpole-pomdp\""));
    // The table's columns line up, however long a task's name.
    let (code, table, _) = gruppo(&["tasks"]);
    assert_eq!(code, 0);
    let at: Vec<_> = table.lines().map(|l| l.find(" obs ")).collect();
    assert!(
        at.len() > 5 && at.iter().all(|&c| c.is_some() && c == at[0]),
        "{table}"
    );
    let model = crate::repo("models/cartpole.xml");
    let (code, out, _) = gruppo(&["inspect", model, "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["nu"], 1);
    assert_eq!(v["nq"], 2);
    assert_eq!(v["joints"], serde_json::json!(["slider", "hinge"]));
    // The cart-pole's rail collides with nothing; a converted URDF stands on its floor.
    assert_eq!(v["ground"], serde_json::json!([]));
    assert_eq!(v["keyframes"], serde_json::json!([]));
    let urdf = crate::repo("models/quadruped/quadruped.urdf");
    let (code, out, _) = gruppo(&["inspect", urdf, "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["ground"], serde_json::json!(["floor"]));
    // The URDF's masses: the trunk's 6 kg and 1.8 kg per leg.
    let mass = v["mass_kg"].as_f64().unwrap();
    assert!((mass - 13.2).abs() < 1e-9, "{mass}");
    let (_, text, _) = gruppo(&["inspect", urdf]);
    assert!(
        text.contains("\nkeyframes: \nground: floor\nmass: 13.200 kg\n"),
        "{text}"
    );
    // It takes `convert`'s conversion options: its fixed `imu_link` kept as a body, servos.
    assert_eq!(v["nbody"], 14);
    let (code, out, err) = gruppo(&["inspect", urdf, "--json", "--keep-fixed-links"]);
    assert_eq!(code, 0, "{err}");
    let kept: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(kept["nbody"], 15);
    assert!(kept["bodies"]
        .as_array()
        .unwrap()
        .contains(&"imu_link".into()));
    assert_input_error(
        &["inspect", urdf, "--actuator", "position", "--kp", "0"],
        "--kp 0: expected a finite stiffness > 0",
    );
}

/// A test's scratch folder under the system temp dir: removed when the test passes, kept
/// when it fails so that its run folder can be inspected.
pub struct Scratch(std::path::PathBuf);

impl std::ops::Deref for Scratch {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::path::Path> for Scratch {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        // Every test run used to leave its folders behind: some 40 of them, ~35 MB a run.
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A fresh scratch folder for the test `name` (no extra crate needed).
pub fn tempdir(name: &str) -> Scratch {
    let d = std::env::temp_dir().join(format!("gruppo-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    Scratch(d)
}

#[test]
fn regress_check_passes_then_names_a_swapped_checkpoint() {
    let dir = tempdir("regress");
    let run = dir.join("run");
    let r = run.to_str().unwrap();
    let golden = dir.join("g.json");
    let g = golden.to_str().unwrap();
    let train = |seed: &str| {
        let (code, _, err) = gruppo(&[
            "train", "--task", "cartpole", "--steps", "1024", "--seed", seed, "-o", r, "--force",
        ]);
        assert_eq!(code, 0, "{err}");
        err
    };
    // Without a terminal, progress is a line per logged iteration, with the time still to go.
    let err = train("1");
    let progress: Vec<&str> = err.lines().filter(|l| l.starts_with("step ")).collect();
    assert_eq!(progress.len(), 2, "{err}");
    assert!(
        progress[0].contains("sps") && progress[0].contains("  eta "),
        "{err}"
    );
    assert!(
        !progress[1].contains("eta"),
        "nothing left at the end: {err}"
    );
    let (code, _, err) = gruppo(&[
        "regress",
        "record",
        "--run",
        r,
        "--steps",
        "30",
        "--episodes",
        "2",
        "-o",
        g,
    ]);
    assert_eq!(code, 0, "{err}");
    let (code, out, _) = gruppo(&["regress", "check", g]);
    assert_eq!(code, 0, "{out}");
    assert!(out.contains("all 60 steps match"), "{out}");
    // Zero force lets the pole fall within 50 steps; the segment resets and goes on.
    let fallen = dir.join("fallen.json");
    let (code, _, err) = gruppo(&[
        "regress",
        "record",
        "--task",
        "cartpole",
        "--policy",
        "zero",
        "--steps",
        "50",
        "-o",
        fallen.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("(1 episode x 50 steps, with 1 reset inside)"),
        "{err}"
    );
    train("2");
    let (code, out, _) = gruppo(&["regress", "check", g]);
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains("first divergence at episode 0, step 0, field action[0]"),
        "{out}"
    );
    assert!(out.contains("the checkpoint changed"), "{out}");
    assert!(out.contains("of 60 steps matched"), "{out}");
    // Several goldens are all checked, whatever one of them gives; the exit code is the worst.
    let zero = crate::repo("tests/golden/cartpole-zero.json");
    let random = crate::repo("tests/golden/cartpole-random.json");
    let (code, out, err) = gruppo(&["regress", "check", zero, g, random]);
    assert_eq!(code, 1, "{out}{err}");
    assert!(
        out.contains("cartpole-zero.json: all 200 steps match"),
        "{out}"
    );
    assert!(out.contains("g.json: first divergence"), "{out}");
    assert!(
        out.contains("cartpole-random.json: all 200 steps match"),
        "{out}"
    );
    assert!(
        out.ends_with("regress: 3 goldens: 2 match, 1 diverge, 0 could not be checked\n"),
        "{out}"
    );
    let missing = dir.join("missing.json");
    let (code, out, err) = gruppo(&["regress", "check", missing.to_str().unwrap(), zero, g]);
    assert_eq!(code, 2, "{out}{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("missing.json: cannot read golden"), "{err}");
    assert!(
        out.ends_with("regress: 3 goldens: 1 match, 1 diverge, 1 could not be checked\n"),
        "{out}"
    );
    // With --json, one line per golden, errors included.
    let (code, out, _) = gruppo(&["regress", "check", zero, g, "--json"]);
    assert_eq!(code, 1, "{out}");
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "{out}");
    assert_eq!(
        (&lines[0]["status"], &lines[0]["total"]),
        (&"match".into(), &200.into())
    );
    assert_eq!(lines[1]["status"], "diverge");
    assert_eq!(lines[1]["first_divergence"]["field"], "action");
    assert!(lines[1]["causes"][0]
        .as_str()
        .unwrap()
        .contains("the checkpoint changed"));
    let (code, out, _) = gruppo(&["regress", "check", missing.to_str().unwrap(), "--json"]);
    assert_eq!(code, 2, "{out}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["status"], "error");
    assert!(
        v["error"].as_str().unwrap().contains("cannot read golden"),
        "{v}"
    );
    let (code, _, err) = gruppo(&["regress", "check", g, "--bless"]);
    assert_eq!(code, 0);
    assert!(err.contains("blessed"), "{err}");
    assert_eq!(gruppo(&["regress", "check", g]).0, 0);
    // A wrong-width or non-finite action file is a one-line input error.
    let actions = dir.join("a.csv");
    let a = actions.to_str().unwrap();
    for (text, want) in [
        ("0.1\n0.2, 0.3\n", "a.csv:2"),
        ("0.1\nNaN\n", "a.csv:2: action value 1 is NaN"),
    ] {
        std::fs::write(&actions, text).unwrap();
        let args = [
            "rollout",
            "--task",
            "cartpole",
            "--actions",
            a,
            "--steps",
            "2",
        ];
        assert_input_error(&args, want);
    }
}

#[test]
fn kill_9_at_seeded_moments_always_leaves_a_loadable_checkpoint() {
    use rand::{Rng, SeedableRng};
    let dir = tempdir("kill9");
    let run = dir.join("run");
    let r = run.to_str().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    let args = |resume: bool| {
        let mut v = vec![
            "train",
            "--task",
            "cartpole",
            "--steps",
            "61440",
            "--set",
            "checkpoint_every=1",
            "-o",
            r,
        ];
        v.push(if resume { "--resume" } else { "--force" });
        v
    };
    let has_ckpt = || run.join("checkpoints/latest").exists();
    let mut kills = 0;
    while kills < 10 {
        let mut child = Command::new(env!("CARGO_BIN_EXE_gruppo"))
            .args(args(has_ckpt()))
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(rng.random_range(100..900)));
        if child.try_wait().unwrap().is_some() {
            break; // finished before the kill: nothing left to interrupt
        }
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        kills += 1;
        if has_ckpt() {
            let ckpt = gruppo::checkpoint::latest(&run).unwrap();
            gruppo::checkpoint::load_state(&ckpt).unwrap();
            gruppo::checkpoint::load_run_policy(&run, None, &[], None).unwrap();
        }
    }
    assert!(
        kills >= 5,
        "the run ended too early to test ({kills} kills)"
    );
    let (code, _, err) = gruppo(&args(has_ckpt()));
    assert_eq!(code, 0, "{err}");
    // The metrics form one curve: every iteration once, in order.
    let steps: Vec<u64> = std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["global_step"]
                .as_u64()
                .unwrap()
        })
        .collect();
    let want: Vec<u64> = (1..=120).map(|i| i * 512).collect();
    assert_eq!(steps, want);
}

#[test]
fn sigint_writes_a_checkpoint_and_exits_130() {
    sigint_run("sigint", &[]);
    // With overlap a rollout is in flight when the signal comes: it is learned first, and
    // the checkpoint resumes.
    let dir = sigint_run(
        "sigint-overlap",
        &["--threads", "2", "--set", "overlap=true"],
    );
    let run = dir.join("run");
    let ckpt = gruppo::checkpoint::latest(&run).unwrap();
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ckpt.join("state.json")).unwrap()).unwrap();
    let step = state["global_step"].as_u64().unwrap();
    let more = (step + 2048).to_string();
    let (code, _, err) = gruppo(&[
        "train",
        "--resume",
        "-o",
        run.to_str().unwrap(),
        "--steps",
        &more,
        "--no-rrd",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains(&format!("to step {more}")), "{err}");
}

/// Interrupts a long training run in `name/run` and returns the scratch folder `name`.
fn sigint_run(name: &str, extra: &[&str]) -> Scratch {
    let dir = tempdir(name);
    let run = dir.join("run");
    let mut child = Command::new(env!("CARGO_BIN_EXE_gruppo"))
        .args([
            "train",
            "--task",
            "cartpole",
            "--steps",
            "10000000",
            "--set",
            "checkpoint_every=1000",
            "-o",
            run.to_str().unwrap(),
        ])
        .args(extra)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the first metrics line so the handler is installed and training runs.
    let metrics = run.join("metrics.jsonl");
    let start = std::time::Instant::now();
    while !std::fs::read_to_string(&metrics).is_ok_and(|t| !t.is_empty()) {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("training ended before its first metrics line: {status}");
        }
        if start.elapsed().as_secs() >= 60 {
            let _ = child.kill();
            panic!("no metrics line in 60 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(25));
    }
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .unwrap()
        .success());
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        gruppo::checkpoint::latest(&run).is_ok(),
        "checkpoint written on SIGINT"
    );
    dir
}

#[test]
fn a_signal_during_a_replay_leaves_the_old_file_and_no_partial_one() {
    let dir = tempdir("signal-replay");
    let run = dir.join("run");
    let r = run.to_str().unwrap();
    let (code, _, err) = gruppo(&[
        "train", "--task", "cartpole", "--steps", "1024", "--no-rrd", "-o", r,
    ]);
    assert_eq!(code, 0, "{err}");
    let out = dir.join("replay.rrd");
    for (signal, exit) in [("-INT", 130), ("-TERM", 143)] {
        std::fs::write(&out, "the previous replay").unwrap();
        let mut child = Command::new(env!("CARGO_BIN_EXE_gruppo"))
            .args(["replay", "--run", r, "--episodes", "100000", "--force"])
            .args(["-o", out.to_str().unwrap()])
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Signal once the replay is being written.
        let partial = dir.join(format!(".partial-{}-replay.rrd", child.id()));
        let start = std::time::Instant::now();
        while !std::fs::metadata(&partial).is_ok_and(|m| m.len() > 0) {
            if let Some(status) = child.try_wait().unwrap() {
                panic!("the replay ended before writing: {status}");
            }
            assert!(start.elapsed().as_secs() < 60, "no partial file in 60 s");
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        let pid = child.id().to_string();
        assert!(Command::new("kill")
            .args([signal, &pid])
            .status()
            .unwrap()
            .success());
        let done = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&done.stderr);
        assert_eq!(done.status.code(), Some(exit), "{signal}: {err}");
        assert_eq!(
            std::fs::read_to_string(&out).unwrap(),
            "the previous replay",
            "{signal}"
        );
        assert!(!partial.exists(), "{signal}: the partial file is left");
    }
}

#[test]
fn a_converted_mjcf_moves_with_its_package() {
    let dir = tempdir("convert-move");
    let pkg = dir.join("a/quadruped");
    std::fs::create_dir_all(pkg.join("meshes")).unwrap();
    std::fs::create_dir_all(pkg.join("mjcf")).unwrap();
    let src = std::path::Path::new(crate::repo("models/quadruped"));
    for f in ["quadruped.urdf", "meshes/head.stl"] {
        std::fs::copy(src.join(f), pkg.join(f)).unwrap();
    }
    let urdf = pkg.join("quadruped.urdf");
    let out = pkg.join("mjcf/q.xml");
    let convert = |urdf: &std::path::Path, out: &std::path::Path, extra: &[&str]| {
        let mut args = vec![
            "convert",
            urdf.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ];
        args.extend(extra);
        let (code, _, err) = gruppo(&args);
        assert_eq!(code, 0, "{err}");
        std::fs::read_to_string(out).unwrap()
    };
    let xml = convert(&urdf, &out, &[]);
    assert!(xml.contains("file=\"../meshes/head.stl\""), "{xml}");
    // The package, MJCF included, moves elsewhere, and the MJCF loads from any folder.
    std::fs::rename(dir.join("a"), dir.join("b")).unwrap();
    let moved = dir.join("b/quadruped/mjcf/q.xml");
    let (code, json, err) = gruppo_in(
        Path::new("/"),
        &["inspect", moved.to_str().unwrap(), "--json"],
    );
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["nu"], 12);
    // --absolute-mesh-paths names the mesh where it is now.
    let urdf = dir.join("b/quadruped/quadruped.urdf");
    let abs = dir.join("abs.xml");
    let xml = convert(&urdf, &abs, &["--absolute-mesh-paths"]);
    let mesh = std::fs::canonicalize(dir.join("b/quadruped/meshes/head.stl")).unwrap();
    assert!(
        xml.contains(&format!("file=\"{}\"", mesh.display())),
        "{xml}"
    );
    // An output folder that does not exist is named, and nothing is written.
    let nowhere = dir.join("missing/q.xml");
    assert_input_error(
        &[
            "convert",
            urdf.to_str().unwrap(),
            "-o",
            nowhere.to_str().unwrap(),
        ],
        "the output folder",
    );
    assert!(!dir.join("missing").exists());
}

#[test]
fn convert_writes_an_mjcf_that_inspect_lists_with_12_actuators_and_the_imu() {
    let dir = tempdir("convert");
    let out = dir.join("quadruped.xml");
    let urdf = crate::repo("models/quadruped/quadruped.urdf");
    let (code, _, err) = gruppo(&["convert", urdf, "-o", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("ignored 1 <gazebo>, 4 <transmission>"),
        "{err}"
    );
    // Loading the URDF itself says so too, but the built-in quadruped, which the user did
    // not write, loads without the note.
    let (code, _, err) = gruppo(&["inspect", urdf]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("ignored 1 <gazebo>"), "{err}");
    let (code, _, err) = gruppo(&["eval", "--task", "quadruped", "--policy", "zero"]);
    assert_eq!(code, 0, "{err}");
    assert!(!err.contains("ignored"), "{err}");
    let (code, json, _) = gruppo(&["inspect", out.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert_eq!(v["nu"], 12);
    assert_eq!(
        v["sensors"],
        serde_json::json!(["imu_quat", "imu_gyro", "imu_accel"])
    );
    // A second convert to the same file is refused without --force, and the input is
    // never the output, even with it.
    assert_input_error(
        &["convert", urdf, "-o", out.to_str().unwrap()],
        "already exists",
    );
    let copy = dir.join("q.urdf");
    std::fs::copy(urdf, &copy).unwrap();
    let c = copy.to_str().unwrap();
    assert_input_error(
        &["convert", c, "-o", c, "--force"],
        "-o names the input URDF",
    );
    assert_eq!(std::fs::read(&copy).unwrap(), std::fs::read(urdf).unwrap());
    // So is a rollout's JSON or CSV output.
    let json = dir.join("r.json");
    let j = json.to_str().unwrap();
    let rollout = [
        "rollout", "--task", "cartpole", "--policy", "zero", "--steps", "3", "-o", j,
    ];
    assert_eq!(gruppo(&rollout).0, 0);
    assert_input_error(&rollout, "r.json: already exists; pass --force");
    assert_eq!(gruppo(&[&rollout[..], &["--force"][..]].concat()).0, 0);
}

/// Runs `script` as `sh -c` inside new user and mount namespaces (`unshare -rm`), where it
/// may mount a tmpfs, with `$1` = a scratch mount point, `$2` = the gruppo binary and `$3` =
/// the small trained cartpole run of the goldens.
/// Returns `None` where the kernel allows no such namespaces.
fn in_mount_namespace(script: &str, dir: &std::path::Path) -> Option<String> {
    let usable = Command::new("unshare")
        .args(["-rm", "true"])
        .status()
        .is_ok_and(|s| s.success());
    if !usable {
        eprintln!("SKIPPED: this test needs `unshare -rm` (user and mount namespaces)");
        return None;
    }
    let out = Command::new("unshare")
        .args(["-rm", "sh", "-c", script, "sh"])
        .arg(dir)
        .arg(env!("CARGO_BIN_EXE_gruppo"))
        .arg(crate::repo("tests/golden/cartpole-policy"))
        .output()
        .expect("run unshare");
    Some(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The lines a fault script prints: the trainer's exit code and last stderr line, the
/// checkpoint `latest` names, and whether `eval` loaded it.
fn fault_report(out: &str) -> (String, String, String, bool) {
    let field = |k: &str| {
        out.lines()
            .find_map(|l| l.strip_prefix(k))
            .unwrap_or_default()
            .to_string()
    };
    let eval_ok = out.lines().any(|l| l.starts_with("{\"task\":\"cartpole\""));
    (field("rc="), field("err="), field("latest="), eval_ok)
}

const FAULT_REPORT: &str = r#"
wait $pid; echo "rc=$?"
echo "err=$(tail -1 "$1/err")"
echo "latest=$(cat "$1/run/checkpoints/latest")"
ls -a "$1/run/checkpoints"
"$2" eval --run "$1/run" --episodes 1 --json
"#;

#[test]
fn full_disk_and_read_only_checkpoints_keep_the_previous_checkpoint() {
    let dir = tempdir("faults");
    // A 1.2 MB tmpfs fills up at the fourth checkpoint.
    let full = format!(
        r#"mount -t tmpfs -o size=1200k tmpfs "$1" || exit 90
"$2" train --task cartpole --steps 20480 --set checkpoint_every=1 -o "$1/run" 2> "$1/err" &
pid=$!
{FAULT_REPORT}"#
    );
    let Some(out) = in_mount_namespace(&full, &dir) else {
        return;
    };
    let (rc, err, latest, eval_ok) = fault_report(&out);
    assert_eq!(rc, "1", "{out}");
    // The OS's words, not the debug form of the writer's error.
    assert!(
        err.contains("No space left on device (os error 28)"),
        "{out}"
    );
    assert!(err.starts_with("error: writing checkpoint step_"), "{out}");
    assert!(latest.starts_with("step_"), "{out}");
    assert!(eval_ok, "the previous checkpoint must load: {out}");
    let leftovers = out.lines().any(|l| l.starts_with(".tmp-"));
    assert!(!leftovers, "the half-written checkpoint is removed: {out}");

    // A replay that fills a 64 kB disk says so (rerun's own error does not) and leaves no
    // partial file.
    let replay = r#"mkdir -p "$1/small" && mount -t tmpfs -o size=64k tmpfs "$1/small" || exit 90
"$2" replay --run "$3" --episodes 20 -o "$1/small/r.rrd" 2> "$1/err"; echo "rc=$?"
echo "err=$(tail -1 "$1/err")"
ls -a "$1/small""#;
    let out = in_mount_namespace(replay, &dir).expect("namespaces were usable above");
    let (rc, err, _, _) = fault_report(&out);
    assert_eq!(rc, "1", "{out}");
    assert!(
        err.contains("r.rrd: writing the recording: the file system holding"),
        "{out}"
    );
    let files: Vec<&str> = out.lines().filter(|l| !l.contains('=')).collect();
    assert_eq!(files, [".", ".."], "{out}");

    // A rollout or a plot that fills the disk while replacing a file (--force) leaves the old
    // one as it was, and no partial file. Both wrote over it in place before session 17.
    let replace = r#"mkdir -p "$1/small" "$1/tiny" "$1/plotrun" || exit 90
mount -t tmpfs -o size=64k tmpfs "$1/small" && mount -t tmpfs -o size=8k tmpfs "$1/tiny" || exit 90
echo old > "$1/small/r.json"; echo old > "$1/tiny/c.png"
"$2" rollout --task humanoid --policy random --steps 2000 -o "$1/small/r.json" --force 2> "$1/err"
echo "rc=$?"; echo "err=$(tail -1 "$1/err")"
for s in 512 1024; do echo "{\"iteration\":1,\"global_step\":$s,\"episode_return_mean\":$s}"; done > "$1/plotrun/metrics.jsonl"
"$2" plot --run "$1/plotrun" -o "$1/tiny/c.png" --force 2> "$1/err"
echo "plot_rc=$?"; echo "plot_err=$(tail -1 "$1/err")"
cat "$1/small/r.json" "$1/tiny/c.png"; ls -a "$1/small"; ls -a "$1/tiny""#;
    let out = in_mount_namespace(replace, &dir).expect("namespaces were usable above");
    let (rc, err, _, _) = fault_report(&out);
    assert_eq!(rc, "1", "{out}");
    assert!(err.contains("r.json: the file system holding"), "{out}");
    assert!(out.contains("plot_rc=1"), "{out}");
    assert!(
        out.contains("plot_err=error: writing ")
            && out.contains("c.png: the file system holding")
            && out.contains("No space left on device (os error 28)"),
        "{out}"
    );
    let files: Vec<&str> = out.lines().filter(|l| !l.contains('=')).collect();
    let want = ["old", "old", ".", "..", "r.json", ".", "..", "c.png"];
    assert_eq!(files, want, "{out}");

    // Training's streamed recording that hits a full disk is reported as rerun sees it.
    let streamed = r#"mkdir -p "$1/small" && mount -t tmpfs -o size=64k tmpfs "$1/small" || exit 90
"$2" train --task humanoid --steps 4096 -o "$1/small/run" 2> "$1/err"
grep '^warning: rerun: ' "$1/err""#;
    let out = in_mount_namespace(streamed, &dir).expect("namespaces were usable above");
    assert!(
        out.contains("train.rrd: Failed to write: No space left on device"),
        "{out}"
    );

    // The checkpoints folder becomes read-only once the first checkpoint is written.
    let read_only = format!(
        r#"mount -t tmpfs tmpfs "$1" || exit 90
"$2" train --task cartpole --steps 400000 --set checkpoint_every=1 -o "$1/run" 2> "$1/err" &
pid=$!
while [ ! -e "$1/run/checkpoints/latest" ]; do sleep 0.02; done
mount --bind "$1/run/checkpoints" "$1/run/checkpoints" || exit 91
until mount -o remount,bind,ro "$1/run/checkpoints" 2>/dev/null; do sleep 0.01; done
{FAULT_REPORT}"#
    );
    let out = in_mount_namespace(&read_only, &dir).expect("namespaces were usable above");
    let (rc, err, latest, eval_ok) = fault_report(&out);
    assert_eq!(rc, "1", "{out}");
    assert!(err.contains("Read-only file system"), "{out}");
    assert!(latest.starts_with("step_"), "{out}");
    assert!(eval_ok, "the previous checkpoint must load: {out}");
}

#[test]
fn plot_draws_a_png_from_a_small_metrics_file() {
    let dir = tempdir("plot");
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    let row = |step: u64, ret: Option<f64>| {
        serde_json::json!({"iteration": step / 512, "global_step": step,
            "episode_return_mean": ret, "episode_length_mean": ret, "policy_loss": -0.01,
            "value_loss": 1.0 / step as f64, "entropy": 1.4, "approx_kl": 0.01, "lr": 1e-3,
            "explained_variance": null})
        .to_string()
    };
    let text = [row(512, None), row(1024, Some(20.0)), row(1536, Some(35.0))].join("\n");
    std::fs::write(run.join("metrics.jsonl"), &text).unwrap();
    let out = dir.join("curves.png");
    let (code, _, err) = gruppo(&[
        "plot",
        "--run",
        run.to_str().unwrap(),
        "--run",
        run.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let png = std::fs::read(&out).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let dim = |at: usize| u32::from_be_bytes(png[at..at + 4].try_into().unwrap());
    assert_eq!(
        (dim(16), dim(20)),
        (1200, 1200),
        "width and height in the IHDR chunk"
    );
    // Not a blank canvas: the curves and labels leave many distinct bytes.
    assert!(png.len() > 20_000, "{} bytes", png.len());

    // A file named with -o is not replaced without --force; the run's own figure is.
    let plot_to = |extra: &[&str]| {
        let mut args = vec!["plot", "--run", run.to_str().unwrap()];
        args.extend(extra);
        gruppo(&args)
    };
    let (r, o) = (run.to_str().unwrap(), out.to_str().unwrap());
    assert_input_error(
        &["plot", "--run", r, "-o", o],
        "curves.png: already exists; pass --force",
    );
    assert_eq!(
        std::fs::read(&out).unwrap(),
        png,
        "the refused file is untouched"
    );
    for _ in 0..2 {
        let (code, _, err) = plot_to(&[]);
        assert_eq!(code, 0, "{err}");
    }
    assert!(run.join("curves.png").exists());

    // A last line cut short, as while a run is writing it, is skipped with a warning.
    std::fs::write(
        run.join("metrics.jsonl"),
        format!("{text}\n{{\"global_step\": 20"),
    )
    .unwrap();
    let (code, _, err) = plot_to(&["-o", out.to_str().unwrap(), "--force"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("metrics.jsonl:4: incomplete last line"),
        "{err}"
    );
    // Curves from -1e308 to 1e308 (an axis of infinite width) kept plotters' tick search
    // looping for good; under `timeout` a return of that makes this fail, not hang.
    let extreme = [row(512, Some(1e308)), row(1024, Some(-1e308))].join("\n");
    std::fs::write(run.join("metrics.jsonl"), extreme).unwrap();
    let bounded = Command::new("timeout")
        .args(["60", env!("CARGO_BIN_EXE_gruppo"), "plot", "--run"])
        .arg(&*run)
        .arg("-o")
        .arg(&out)
        .arg("--force")
        .output()
        .unwrap();
    assert!(bounded.status.success(), "{bounded:?}");
    std::fs::write(
        run.join("metrics.jsonl"),
        "{\"global_step\": 1}\nnot json\n",
    )
    .unwrap();
    assert_input_error(
        &[
            "plot",
            "--run",
            run.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--force",
        ],
        "metrics.jsonl:2: not a JSON object",
    );
    for (line, want) in [
        ("{\"global_step\": \"x\"}", "is \"x\"; expected a number"),
        ("{\"iteration\": 1}", "is missing; expected a number"),
    ] {
        std::fs::write(run.join("metrics.jsonl"), format!("{line}\n")).unwrap();
        let (code, _, err) = plot_to(&["-o", out.to_str().unwrap(), "--force"]);
        assert_eq!(code, 2, "{err}");
        assert!(
            err.contains(&format!("metrics.jsonl:1: key 'global_step' {want}")),
            "{err}"
        );
    }
    assert_input_error(
        &["plot", "--run", dir.join("nope").to_str().unwrap()],
        "cannot read",
    );
}

#[test]
fn a_mujoco_error_prints_one_line_and_exits_2() {
    const CHILD: &str = "GRUPPO_TEST_RAISE_MUJOCO_ERROR";
    if std::env::var_os(CHILD).is_some() {
        gruppo::sim::install_log_hook();
        // SAFETY: a NUL-terminated string without format directives; the hook exits.
        unsafe { mujoco_rs::mujoco_c::mju_error(c"gruppo test: forced error".as_ptr()) };
        unreachable!("MuJoCo returned from an error");
    }
    // Re-run this test alone in a child process, which raises the error.
    let out = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "cli::a_mujoco_error_prints_one_line_and_exits_2"])
        .args(["--nocapture", "--test-threads=1"])
        .env(CHILD, "1")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    let ours: Vec<&str> = err.lines().filter(|l| l.contains("MuJoCo")).collect();
    assert_eq!(ours, ["error: MuJoCo: gruppo test: forced error"], "{err}");
}

#[cfg(not(feature = "mpi"))]
#[test]
fn started_by_mpirun_without_the_mpi_feature_refuses() {
    let dir = tempdir("no-mpi");
    let out = Command::new(env!("CARGO_BIN_EXE_gruppo"))
        .args(["train", "--task", "cartpole", "-o"])
        .arg(dir.join("run"))
        .env("OMPI_COMM_WORLD_SIZE", "2")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("without the `mpi` feature"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(!dir.join("run").exists(), "nothing written");
}

#[test]
fn bench_prints_every_figure_as_json_or_as_a_table() {
    let args = [
        "bench",
        "--task",
        "cartpole",
        "--seconds",
        "0.05",
        "--iters",
        "1",
    ];
    let (code, out, err) = gruppo(&[&args[..], &["--json"]].concat());
    assert_eq!(code, 0, "{err}");
    let r: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON line");
    for key in [
        "physics_steps_per_s",
        "physics_steps_per_s_2t",
        "env_steps_per_s_1t",
        "env_steps_per_s",
        "vec_env_steps_per_s_1t",
        "policy_steps_per_s",
        "collect_steps_per_s",
        "train_steps_per_s",
        "update_s_per_iter",
        "peak_rss_mb",
    ] {
        let v = r[key].as_f64().unwrap_or(f64::NAN);
        assert!(v.is_finite() && v > 0.0, "{key} = {v}");
    }
    assert_eq!(r["task"], "cartpole");
    assert_eq!(r["model"], "built-in");
    assert_eq!(r["update_precision"], "f32");
    // A model of the user's is measured instead, and named.
    let cartpole = crate::repo("models/cartpole.xml");
    let (code, out, err) = gruppo(&[&args[..], &["--json", "--model", cartpole]].concat());
    assert_eq!(code, 0, "{err}");
    let r: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON line");
    assert_eq!(r["model"], cartpole);
    assert_input_error(
        &[&args[..], &["--model", "missing.xml"]].concat(),
        "missing.xml: model file not found",
    );
    // Progress goes to stderr, one line per measurement.
    assert!(err.contains("bench cartpole: training"), "{err}");
    let (code, table, err) = gruppo(&args);
    assert_eq!(code, 0, "{err}");
    assert!(
        table.starts_with("cartpole: 8 envs, 1 thread, frame_skip 2, update products f32\n"),
        "{table}"
    );
    for row in [
        "raw physics, 2 threads",
        "one env, 1 thread",
        "training",
        "peak memory",
    ] {
        assert!(
            table.lines().any(|l| l.trim_start().starts_with(row)),
            "{row}: {table}"
        );
    }
    assert_input_error(
        &["bench", "--task", "cartpole", "--seconds", "0"],
        "--seconds",
    );
}

#[test]
fn a_run_keeps_its_model_from_any_folder_and_on_resume_and_names_it_once_moved() {
    let dir = tempdir("model-path");
    std::fs::copy(crate::repo("models/cartpole.xml"), dir.join("cp.xml")).unwrap();
    // Trained with a relative --model path, from the model's folder.
    let (code, _, err) = gruppo_in(
        &dir,
        &[
            "train", "--task", "cartpole", "--model", "cp.xml", "-o", "run", "--steps", "512",
            "--no-rrd",
        ],
    );
    assert_eq!(code, 0, "{err}");
    let run = dir.join("run");
    let r = run.to_str().unwrap();
    let (code, _, err) = gruppo(&["eval", "--run", r, "--episodes", "1"]);
    assert_eq!(code, 0, "{err}");
    assert_input_error(
        &["eval", "--run", r, "--checkpoint", r],
        "run: not a checkpoint folder (no state.json",
    );
    let gone = run.join("checkpoints/step_9");
    assert_input_error(
        &["eval", "--run", r, "--checkpoint", gone.to_str().unwrap()],
        "step_9: no such checkpoint; expected a checkpoint folder, or the name of one in",
    );
    // A checkpoint's name, as in the run, is enough; a wrong one is told what there is.
    let (code, _, err) = gruppo(&["eval", "--run", r, "--checkpoint", "step_512"]);
    assert_eq!(code, 0, "{err}");
    assert_input_error(
        &["eval", "--run", r, "--checkpoint", "step_9"],
        "run/checkpoints (it has: step_512; latest names the newest)",
    );
    // `latest`, which the run's checkpoint folder lists beside them, names the newest.
    let (code, out, err) = gruppo(&["eval", "--run", r, "--checkpoint", "latest", "--json"]);
    assert_eq!(code, 0, "{err}");
    let (_, newest, _) = gruppo(&["eval", "--run", r, "--checkpoint", "step_512", "--json"]);
    assert_eq!(out, newest);
    // A resumed run keeps training on that model, and records it again.
    let (code, _, err) = gruppo(&["train", "--resume", "-o", r, "--steps", "1024", "--no-rrd"]);
    assert_eq!(code, 0, "{err}");
    let state = std::fs::read_to_string(run.join("checkpoints/step_1024/state.json")).unwrap();
    let want = dir.join("cp.xml").canonicalize().unwrap();
    assert!(
        state.contains(&format!("\"model_path\":\"{}\"", want.display())),
        "{state}"
    );
    let moved = dir.join("moved.xml");
    std::fs::rename(dir.join("cp.xml"), &moved).unwrap();
    assert_input_error(
        &["eval", "--run", r, "--episodes", "1"],
        "cp.xml, which does not load (pass --model PATH if it moved)",
    );
    assert_input_error(
        &["train", "--resume", "-o", r, "--steps", "2048", "--no-rrd"],
        "cp.xml, which does not load (pass --model PATH if it moved)",
    );
    let m = moved.to_str().unwrap();
    let (code, _, err) = gruppo(&["eval", "--run", r, "--episodes", "1", "--model", m]);
    assert_eq!(code, 0, "{err}");
    let rrd = dir.join("r.rrd");
    let (code, _, err) = gruppo(&[
        "replay",
        "--run",
        r,
        "--model",
        m,
        "-o",
        rrd.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn a_run_in_training_is_locked_against_a_second_train_and_a_finished_run_resumes_to_nothing() {
    let dir = tempdir("lock");
    let run = dir.join("run");
    let r = run.to_str().unwrap();
    let base = ["train", "--task", "cartpole", "-o", r, "--no-rrd"];
    /// Kills the training child however the test ends.
    struct Killed(std::process::Child);
    impl Drop for Killed {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let child = Killed(
        Command::new(env!("CARGO_BIN_EXE_gruppo"))
            .args(base)
            .args(["--steps", "100000000"])
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    let lock = run.join("train.lock");
    let pid = child.0.id().to_string();
    let t0 = std::time::Instant::now();
    while std::fs::read_to_string(&lock).unwrap_or_default() != pid {
        assert!(t0.elapsed().as_secs() < 60, "the lock never appeared");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let busy = format!("another gruppo (pid {pid}) is training in this run");
    let mut resume = base.to_vec();
    resume.push("--resume");
    assert_input_error(&resume, &busy);
    let mut force = base.to_vec();
    force.push("--force");
    assert_input_error(&force, &busy);
    assert!(
        run.join("config.toml").exists(),
        "the running run was left alone"
    );
    drop(child);
    // Killed, it holds nothing: the run can be replaced, and a finished run resumes to nothing.
    let done = ["--force", "--steps", "1024"];
    let (code, _, err) = gruppo(&[&base[..], &done[..]].concat());
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = gruppo(&resume);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("nothing to train"), "{err}");
    let mut behind = resume.clone();
    behind.extend(["--steps", "512"]);
    assert_input_error(&behind, "the run is at step 1024 already");
}

/// The `urdf_*` config keys convert a `--model` URDF as `gruppo convert` does, in every
/// command that loads it, the run's later ones too. With the built-in quadruped's own settings
/// (position servos, kp 40), its URDF as `--model` steps as the built-in robot does, byte for
/// byte; with the default torque motors it does not.
#[test]
fn urdf_config_keys_convert_a_model_urdf_in_training_and_after() {
    let urdf = crate::repo("models/quadruped/quadruped.urdf");
    let servo = ["--set", "urdf_actuator=position", "--set", "urdf_kp=40"];
    let with_urdf: Vec<&str> = [&["--model", urdf][..], &servo].concat();
    let rollout = |extra: &[&str]| {
        let base = [
            "rollout",
            "--policy",
            "zero",
            "--steps",
            "20",
            "--no-reset-noise",
        ];
        let (code, out, err) = gruppo(&[&base[..], &["--task", "quadruped"], extra].concat());
        assert_eq!(code, 0, "{err}");
        out
    };
    let built_in = rollout(&[]);
    assert_eq!(rollout(&with_urdf), built_in);
    assert_ne!(
        rollout(&["--model", urdf]),
        built_in,
        "motors act otherwise"
    );
    // A run trained on the URDF with these keys is the built-in's run, and its policy acts on
    // the same robot when a later command reloads the model from the run.
    let dir = tempdir("urdf-keys");
    let train = |name: &str, extra: &[&str]| {
        let run = dir.join(name);
        let mut args = vec!["train", "--task", "quadruped", "--steps", "128", "--no-rrd"];
        args.extend(["-o", run.to_str().unwrap()]);
        for s in super::train::SMALL_RUN {
            args.extend(["--set", s]);
        }
        let (code, _, err) = gruppo(&[&args[..], extra].concat());
        assert_eq!(code, 0, "{err}");
        let r = run.to_str().unwrap().to_string();
        let (code, out, err) = gruppo(&["rollout", "--run", &r, "--steps", "20"]);
        assert_eq!(code, 0, "{err}");
        out
    };
    let on_urdf = train("urdf", &with_urdf);
    let on_built_in = train("built-in", &[]);
    assert_eq!(on_urdf, on_built_in);
    // A key that cannot take effect is named.
    let note = |extra: &[&str]| {
        let run = dir.join("note");
        let r = run.to_str().unwrap();
        let (code, _, err) = gruppo(
            &[
                &[
                    "train",
                    "--task",
                    "quadruped",
                    "--steps",
                    "128",
                    "--no-rrd",
                    "--force",
                ][..],
                &["-o", r, "--set", "num_envs=4", "--set", "n_steps=32"],
                extra,
            ]
            .concat(),
        );
        assert_eq!(code, 0, "{err}");
        err.lines()
            .find(|l| l.contains("ignoring"))
            .unwrap_or_default()
            .to_string()
    };
    assert_eq!(
        note(&["--model", urdf, "--set", "urdf_kp=20"]),
        "note: ignoring urdf_kp: servo gains apply with urdf_actuator = \"position\", and the \
         URDF's joints get torque motors"
    );
    assert_eq!(
        note(&servo),
        "note: ignoring urdf_actuator, urdf_kp: the urdf_* keys apply to a --model URDF, and \
         this run's model is not one"
    );
    assert_eq!(note(&with_urdf), "");
    let out = dir.join("bad");
    assert_input_error(
        &[
            "train",
            "--task",
            "quadruped",
            "-o",
            out.to_str().unwrap(),
            "--set",
            "urdf_kv=-1",
        ],
        "config key 'urdf_kv' = -1: expected a finite damping >= 0",
    );
}

/// `urdf_package_paths` resolves a `--model` URDF's `package://` meshes where no folder of
/// the package's name holds the URDF; the run stores the folder absolute, so its later
/// commands find the meshes from another folder.
#[test]
fn urdf_package_paths_resolve_a_model_urdf_and_stay_with_its_run() {
    let dir = tempdir("urdf-packages");
    std::fs::create_dir_all(dir.join("robot")).unwrap();
    std::fs::create_dir_all(dir.join("assets/meshes")).unwrap();
    let urdf = dir.join("robot/q.urdf");
    std::fs::copy(crate::repo("models/quadruped/quadruped.urdf"), &urdf).unwrap();
    std::fs::copy(
        crate::repo("models/quadruped/meshes/head.stl"),
        dir.join("assets/meshes/head.stl"),
    )
    .unwrap();
    let u = urdf.to_str().unwrap();
    let train = |run: &str, extra: &[&str]| {
        let mut args = vec!["train", "--task", "quadruped", "--steps", "128", "--no-rrd"];
        args.extend([
            "-o",
            run,
            "--model",
            u,
            "--set",
            "num_envs=4",
            "--set",
            "n_steps=32",
        ]);
        gruppo_in(&dir, &[&args[..], extra].concat())
    };
    let (code, _, err) = train("r0", &[]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(
            "cannot resolve 'package://quadruped/meshes/head.stl': no folder named 'quadruped' \
             holds the URDF or sits in a folder that holds it; give the package's folder (`gruppo convert --package-path \
             quadruped=DIR`, or the config key urdf_package_paths = [\"quadruped=DIR\"]"
        ),
        "{err}"
    );
    // Relative to the folder gruppo runs in, then stored absolute.
    let (code, _, err) = train(
        "r1",
        &["--set", r#"urdf_package_paths=["quadruped=assets"]"#],
    );
    assert_eq!(code, 0, "{err}");
    let saved = std::fs::read_to_string(dir.join("r1/config.toml")).unwrap();
    let want = format!("quadruped={}", dir.join("assets").display());
    assert!(saved.contains(&want), "{saved}");
    let run = dir.join("r1");
    let (code, _, err) = gruppo(&["rollout", "--run", run.to_str().unwrap(), "--steps", "5"]);
    assert_eq!(code, 0, "{err}");
    assert_input_error(
        &[
            "train",
            "--task",
            "quadruped",
            "-o",
            "x",
            "--set",
            r#"urdf_package_paths=["assets"]"#,
        ],
        r#"config key 'urdf_package_paths' = [.., "assets", ..]: expected a list of "NAME=DIR" entries"#,
    );
}

#[test]
fn eval_reports_how_closely_a_commanded_quadruped_tracks_a_fixed_command() {
    // The zero policy holds its standing pose, so it misses a 0.5 m/s forward command by
    // about 0.5 m/s and a zero yaw-rate command by almost nothing.
    let (code, out, err) = gruppo(&[
        "eval",
        "--task",
        "quadruped-command",
        "--policy",
        "zero",
        "--episodes",
        "2",
        "--set",
        "command_vx=[0.5, 0.5]",
        "--set",
        "command_vy=[0, 0]",
        "--set",
        "command_yaw_rate=[0, 0]",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let lin = v["mean_lin_vel_error"].as_f64().unwrap();
    let yaw = v["mean_yaw_rate_error"].as_f64().unwrap();
    assert!((lin - 0.5).abs() < 0.05, "{v}");
    assert!(yaw < 0.05, "{v}");
    assert_eq!(v["terminated_frac"], 0.0, "{v}");
    assert!(v.get("mean_forward_velocity").is_none(), "{v}");
    // The forward-velocity task reports its velocity and no command errors.
    let (code, out, err) = gruppo(&[
        "eval",
        "--task",
        "quadruped",
        "--policy",
        "zero",
        "--episodes",
        "1",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert!(v["mean_forward_velocity"].is_f64(), "{v}");
    assert!(v.get("mean_lin_vel_error").is_none(), "{v}");
}
