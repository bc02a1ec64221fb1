//! Data-parallel training over MPI (built with `--features mpi`; `make test` turns it on once
//! `make deps MPI=1` has installed OpenMPI). Each test launches `mpirun -np 2`.
use std::path::Path;
use std::process::Command;

use crate::cli::tempdir;

/// Runs `gruppo ARGS` on `ranks` MPI ranks (or directly when `ranks` is 1); returns the exit
/// code and stderr.
fn gruppo_on(ranks: usize, args: &[String]) -> (i32, String) {
    let bin = env!("CARGO_BIN_EXE_gruppo");
    let mut cmd = if ranks == 1 {
        Command::new(bin)
    } else {
        let mut c = Command::new("mpirun");
        c.args(["-np", &ranks.to_string(), "--oversubscribe"]);
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } == 0 {
            c.arg("--allow-run-as-root");
        }
        // Containers often forbid the cross-memory attach that shared-memory transport uses.
        c.args(["--mca", "btl_vader_single_copy_mechanism", "none", bin]);
        c
    };
    let out = cmd.args(args).output().expect("run mpirun / gruppo");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn final_hashes(stderr: &str) -> Vec<String> {
    stderr
        .lines()
        .filter_map(|l| l.split("final parameter hash ").nth(1))
        .map(|h| h.trim().to_string())
        .collect()
}

/// Every tensor of a checkpoint's `policy.safetensors`, by name.
fn weights(ckpt: &Path) -> Vec<(String, tch::Tensor)> {
    let mut w = tch::Tensor::read_safetensors(ckpt.join("policy.safetensors")).unwrap();
    w.sort_by(|a, b| a.0.cmp(&b.0));
    w
}

fn latest(run: &Path) -> std::path::PathBuf {
    gruppo::checkpoint::latest(run).unwrap()
}

fn metrics(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// `train --task cartpole` into `run` with `envs` envs per rank for `steps` env steps in
/// all, without a train.rrd, plus `extra` flags.
fn cartpole(run: &Path, envs: usize, steps: u64, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = ["train", "--task", "cartpole", "--no-rrd", "-o"]
        .map(String::from)
        .into();
    a.push(run.to_str().unwrap().into());
    a.extend([
        "--envs".into(),
        envs.to_string(),
        "--steps".into(),
        steps.to_string(),
    ]);
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

/// Trains on `ranks` ranks, asserting success; returns each rank's final parameter hash.
fn train_ok(ranks: usize, args: &[String]) -> Vec<String> {
    let (code, err) = gruppo_on(ranks, args);
    assert_eq!(code, 0, "{err}");
    final_hashes(&err)
}

#[test]
fn two_ranks_keep_identical_parameters_and_only_rank_0_writes() {
    let dir = tempdir("mpi-hash");
    let run = dir.join("run");
    // 2 ranks × 4 envs × 64 steps = 512 env steps per iteration: 6 iterations, a hash check
    // after each.
    let hashes = train_ok(
        2,
        &cartpole(&run, 4, 3072, &["--set", "param_check_every=1"]),
    );
    assert_eq!(hashes.len(), 2, "one hash per rank");
    assert_eq!(hashes[0], hashes[1]);
    let m = metrics(&run);
    assert_eq!(m.len(), 6, "rank 0 alone writes metrics");
    assert_eq!(m[5]["global_step"], 3072);
    // The checkpoint holds both ranks' envs, like one process with 8.
    let st = gruppo::checkpoint::load_state(&latest(&run)).unwrap();
    assert_eq!(st.envs.len(), 8);
    assert_eq!(st.env_rngs.len(), 8);
}

#[test]
fn one_iteration_on_two_ranks_equals_one_process_with_all_envs() {
    let dir = tempdir("mpi-equiv");
    let (two, one) = (dir.join("two"), dir.join("one"));
    // One iteration: 2 ranks × 4 envs × 64 steps, and 1 process × 8 envs × 64 steps.
    train_ok(2, &cartpole(&two, 4, 512, &[]));
    train_ok(1, &cartpole(&one, 8, 512, &[]));
    let (a, b) = (weights(&latest(&two)), weights(&latest(&one)));
    assert_eq!(a.len(), b.len());
    let mut worst = 0f64;
    for ((na, ta), (nb, tb)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        worst = worst.max((ta - tb).abs().max().double_value(&[]));
    }
    eprintln!("one iteration, 2 ranks × 4 envs vs 1 × 8: largest parameter difference {worst:e}");
    assert!(worst < 1e-5, "largest parameter difference {worst}");
    let (sa, sb) = (
        gruppo::checkpoint::load_state(&latest(&two)).unwrap(),
        gruppo::checkpoint::load_state(&latest(&one)).unwrap(),
    );
    for (x, y) in sa.normalizer.mean.iter().zip(&sb.normalizer.mean) {
        assert!((x - y).abs() < 1e-9, "normalizer mean {x} vs {y}");
    }
    assert_eq!(sa.normalizer.count, sb.normalizer.count);
    let (ma, mb) = (&metrics(&two)[0], &metrics(&one)[0]);
    for key in ["policy_loss", "value_loss", "approx_kl", "lr"] {
        let (x, y) = (ma[key].as_f64().unwrap(), mb[key].as_f64().unwrap());
        assert!((x - y).abs() < 1e-5, "{key}: {x} vs {y}");
    }
    assert_eq!(ma["episode_return_mean"], mb["episode_return_mean"]);
}

#[test]
fn a_two_rank_resume_continues_the_same_run() {
    let dir = tempdir("mpi-resume");
    let (cut, whole) = (dir.join("cut"), dir.join("whole"));
    let every = ["--set", "checkpoint_every=2"];
    train_ok(2, &cartpole(&cut, 4, 1024, &every));
    let resumed = train_ok(
        2,
        &cartpole(&cut, 4, 2048, &[&every[..], &["--resume"]].concat()),
    );
    let straight = train_ok(2, &cartpole(&whole, 4, 2048, &every));
    assert_eq!(resumed.len(), 2);
    assert_eq!(resumed, straight, "resume continues exactly");
}

#[test]
fn overlap_under_mpi_is_refused_before_the_run_folder_exists() {
    let set = [
        "--task",
        "humanoid",
        "--steps",
        "4096",
        "--set",
        "overlap=true",
    ];
    let err = refused_on_two_ranks("mpi-overlap", &set);
    assert!(err.contains("--set overlap=false"), "{err}");
}

#[test]
fn the_memory_floor_counts_every_rank_on_this_machine() {
    let set = ["--task", "cartpole", "--set", "num_envs=100000000"];
    let err = refused_on_two_ranks("mpi-memory", &set);
    assert!(
        err.contains("envs, for each of the 2 ranks on this machine) needs at least"),
        "{err}"
    );
}

/// `gruppo train ARGS -o RUN` on 2 ranks, RUN in a fresh scratch folder `name`: asserts
/// that it fails with RUN never made, and returns stderr.
fn refused_on_two_ranks(name: &str, args: &[&str]) -> String {
    let dir = tempdir(name);
    let run = dir.join("run");
    let args: Vec<String> = ["train"]
        .iter()
        .chain(args)
        .chain(&["-o"])
        .map(|s| s.to_string())
        .chain([run.display().to_string()])
        .collect();
    let (code, err) = gruppo_on(2, &args);
    assert_ne!(code, 0, "{err}");
    assert!(!run.exists(), "nothing written");
    err
}
