//! The memory floor: `/proc/meminfo` parsing, the refusal's wording, and the CLI refusing
//! a run that cannot fit before it touches its run directory.
use gruppo::memory::{ensure_fits, parse_meminfo};

/// The tiny trained cartpole run the goldens pin.
const RUN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/cartpole-policy");

#[test]
fn meminfo_gives_available_memory_plus_free_swap() {
    let text = "MemTotal:       24683520 kB\nMemFree:        20000000 kB\n\
                MemAvailable:   23000000 kB\nSwapTotal:        1000 kB\nSwapFree:          512 kB\n";
    assert_eq!(parse_meminfo(text), Some((23_000_000 + 512) * 1024));
    assert_eq!(
        parse_meminfo("MemAvailable: 4 kB\n"),
        Some(4096),
        "no swap line"
    );
    assert_eq!(parse_meminfo("MemTotal: 4 kB\n"), None, "no MemAvailable");
    assert_eq!(parse_meminfo("MemAvailable: lots\n"), None);
}

#[test]
fn a_need_beyond_what_is_available_is_bad_input_naming_it() {
    let gib = 1u64 << 30;
    let e = ensure_fits("12 widgets", 3 * gib, Some(2 * gib), "use fewer widgets").unwrap_err();
    assert_eq!(gruppo::error::exit_code(&e), 2);
    assert_eq!(
        e.to_string(),
        "12 widgets needs at least 3.0 GiB of memory, more than the 2.0 GiB available; use \
         fewer widgets"
    );
    assert!(ensure_fits("12 widgets", 2 * gib, Some(2 * gib), "").is_ok());
    assert!(
        ensure_fits("12 widgets", u64::MAX, None, "").is_ok(),
        "unknown: not refused"
    );
    let e = ensure_fits("w", u64::MAX, Some(gib), "f").unwrap_err();
    assert!(
        e.to_string().contains("needs at least 1 EiB of memory"),
        "{e}"
    );
}

#[test]
fn runs_that_cannot_fit_are_refused_in_one_line_before_their_run_folder_exists() {
    let dir = super::cli::tempdir("memory-refusal");
    let run = dir.join("run");
    let o = run.to_str().unwrap();
    // 10^8 cartpoles at 64 steps need terabytes; a GRU of 10^8 needs exabytes. Neither may
    // reach the allocator: Rust aborts there, libtorch panics, and the kernel OOM-kills.
    for (set, needle) in [
        ("num_envs=100000000", "6400000000 steps"),
        (
            "hidden_size=100000000",
            "a network of 30000020000000323 parameters",
        ),
    ] {
        let args = ["train", "--task", "cartpole", "--set", set, "-o", o];
        let (code, _, err) = super::cli::gruppo(&args);
        assert_eq!(code, 2, "{set}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
        assert!(err.contains(needle) && err.contains("of memory"), "{err}");
        assert!(err.contains("lower num_envs, n_steps"), "{err}");
        assert!(!run.exists(), "{set}: the run folder was created");
    }
    // With --force into a run that exists, the refusal comes before the old run is removed.
    let old = dir.join("old");
    std::fs::create_dir(&old).unwrap();
    std::fs::write(old.join("config.toml"), "").unwrap();
    std::fs::write(old.join("metrics.jsonl"), "{}\n").unwrap();
    let (code, _, err) = super::cli::gruppo(&[
        "train",
        "--task",
        "cartpole",
        "--set",
        "num_envs=100000000",
        "-o",
        old.to_str().unwrap(),
        "--force",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        old.join("metrics.jsonl").exists(),
        "--force removed the run it refused"
    );
    // Recordings hold every step, and eval runs every episode at once: 10^11 steps or 10^9
    // episodes aborted in the allocator.
    let big = dir.join("big.json");
    let b = big.to_str().unwrap();
    let zero = ["--task", "humanoid", "--policy", "zero"];
    for (args, needle) in [
        (
            [
                &["rollout"][..],
                &zero,
                &["--steps", "100000000000", "-o", b],
            ]
            .concat(),
            "a recording of 100000000000 steps needs",
        ),
        (
            [
                &["regress", "record"][..],
                &zero,
                &["--episodes", "1000000000", "--steps", "1000", "-o", b],
            ]
            .concat(),
            "a recording of 1000000000000 steps needs",
        ),
        (
            [&["eval"][..], &zero, &["--episodes", "100000000", "--json"]].concat(),
            "100000000 envs of models/humanoid.xml needs",
        ),
        (
            [
                &["replay", "--run", RUN, "--episodes", "1000000000"][..],
                &["-o", b],
            ]
            .concat(),
            "1000000000 envs of models/cartpole.xml needs",
        ),
    ] {
        let (code, _, err) = super::cli::gruppo(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
        assert!(err.contains(needle) && err.contains("of memory"), "{err}");
        assert!(!big.exists(), "{args:?} wrote its output");
    }
}
