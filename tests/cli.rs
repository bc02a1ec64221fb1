//! The binary's contract: one-line errors with exit code 2 for bad input, and no panics.
use std::process::Command;

fn gruppo(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_gruppo"))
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
    assert_input_error(
        &["train", "--task", "cartpole", "--set", "bogus=1", "-o", o],
        "unknown key 'bogus'",
    );
    assert_input_error(
        &["train", "--task", "cartpole", "--set", "lr=-1", "-o", o],
        "'lr'",
    );
    assert_input_error(&["inspect", "/no/such/file.xml"], "/no/such/file.xml");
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
    let before = std::fs::read(run.join("metrics.jsonl")).unwrap();
    assert_input_error(
        &["train", "--task", "cartpole", "--steps", "512", "-o", r],
        "already holds a run",
    );
    assert_eq!(std::fs::read(run.join("metrics.jsonl")).unwrap(), before);
    let (code, _, err) = gruppo(&[
        "train", "--task", "cartpole", "--steps", "512", "-o", r, "--force",
    ]);
    assert_eq!(code, 0, "{err}");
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
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/cartpole.xml");
    let (code, out, _) = gruppo(&["inspect", model, "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["nu"], 1);
    assert_eq!(v["nq"], 2);
    assert_eq!(v["joints"], serde_json::json!(["slider", "hinge"]));
}

/// A fresh scratch folder under the target dir (no extra crate needed).
pub fn tempdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("gruppo-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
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
    };
    train("1");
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
    train("2");
    let (code, out, _) = gruppo(&["regress", "check", g]);
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains("first divergence at episode 0, step 0, field action[0]"),
        "{out}"
    );
    assert!(out.contains("the checkpoint changed"), "{out}");
    assert!(out.contains("of 60 steps matched"), "{out}");
    let (code, _, err) = gruppo(&["regress", "check", g, "--bless"]);
    assert_eq!(code, 0);
    assert!(err.contains("blessed"), "{err}");
    assert_eq!(gruppo(&["regress", "check", g]).0, 0);
    // A wrong-width action file is a one-line input error.
    let actions = dir.join("a.csv");
    std::fs::write(&actions, "0.1\n0.2, 0.3\n").unwrap();
    assert_input_error(
        &[
            "rollout",
            "--task",
            "cartpole",
            "--actions",
            actions.to_str().unwrap(),
            "--steps",
            "2",
        ],
        "a.csv:2",
    );
}
