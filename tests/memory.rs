//! The memory floor: `/proc/meminfo` parsing, the refusal's wording, and the CLI refusing
//! a run that cannot fit before it touches its run directory.
use std::collections::HashMap;
use std::path::Path;

use gruppo::memory::{cgroup_headroom, ensure_fits, parse_meminfo};

/// The tiny trained cartpole run the goldens pin.
fn golden_run() -> &'static str {
    crate::repo("tests/golden/cartpole-policy")
}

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
                &["replay", "--run", golden_run(), "--episodes", "1000000000"][..],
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

/// `cgroup_headroom` over a fake file system.
fn headroom(mountinfo: &str, cgroup: &str, files: &[(&str, &str)]) -> Option<u64> {
    let files: HashMap<&str, &str> = files.iter().copied().collect();
    cgroup_headroom(mountinfo, cgroup, |p: &Path| {
        files.get(p.to_str()?).map(|s| s.to_string())
    })
}

const V1_MOUNTS: &str = "32 23 0:29 / /sys/fs/cgroup rw,relatime - tmpfs tmpfs rw,mode=755
33 32 0:30 / /sys/fs/cgroup/cpu rw,relatime - cgroup cgroup rw,cpu
36 32 0:33 / /sys/fs/cgroup/memory rw,relatime - cgroup cgroup rw,memory
42 32 0:39 / /sys/fs/cgroup/unified rw,relatime - cgroup2 cgroup2 rw
";
const V1_GROUPS: &str = "4:memory:/jobs/a\n1:cpu:/\n0::/\n";

#[test]
fn a_memory_cgroup_limit_caps_what_is_available() {
    let gib = 1u64 << 30;
    let unlimited = "9223372036854771712";
    // v1: the job's own cgroup sets 4 GiB and uses 1; its parent sets none.
    let v1 = |own_limit: &str, parent_limit: &str, own_stat: &str| {
        let dir = "/sys/fs/cgroup/memory";
        let files = [
            (format!("{dir}/jobs/a/memory.limit_in_bytes"), own_limit),
            (
                format!("{dir}/jobs/a/memory.usage_in_bytes"),
                "1073741824\n",
            ),
            (format!("{dir}/jobs/a/memory.stat"), own_stat),
            (format!("{dir}/jobs/memory.limit_in_bytes"), parent_limit),
            (format!("{dir}/jobs/memory.usage_in_bytes"), "2147483648"),
            (format!("{dir}/memory.limit_in_bytes"), unlimited),
            (format!("{dir}/memory.usage_in_bytes"), "5000000000"),
        ];
        let files: Vec<(&str, &str)> = files.iter().map(|(p, v)| (p.as_str(), *v)).collect();
        headroom(V1_MOUNTS, V1_GROUPS, &files)
    };
    assert_eq!(v1("4294967296\n", unlimited, ""), Some(3 * gib));
    // Page cache in the usage is not used memory: the kernel reclaims it first.
    let stat = "cache 7\ntotal_cache 536870912\n";
    assert_eq!(v1("4294967296", unlimited, stat), Some(3 * gib + gib / 2));
    // An ancestor's tighter limit counts too: 2.5 GiB less its 2 GiB used.
    assert_eq!(v1(unlimited, "2684354560", ""), Some(gib / 2));
    assert_eq!(
        v1(unlimited, unlimited, stat),
        None,
        "no level sets a limit"
    );

    // v2 in a container that sees its own cgroup as the root of the mount.
    let v2_mounts = "30 25 0:26 /ctr /sys/fs/cgroup rw - cgroup2 cgroup2 rw\n";
    let v2 = |max: &str| {
        headroom(
            v2_mounts,
            "0::/ctr\n",
            &[
                ("/sys/fs/cgroup/memory.max", max),
                ("/sys/fs/cgroup/memory.current", "536870912\n"),
            ],
        )
    };
    assert_eq!(v2("1073741824\n"), Some(gib / 2));
    // Page cache in the usage is not used memory: the kernel reclaims it first.
    let with_cache = headroom(
        v2_mounts,
        "0::/ctr\n",
        &[
            ("/sys/fs/cgroup/memory.max", "1073741824"),
            ("/sys/fs/cgroup/memory.current", "536870912"),
            (
                "/sys/fs/cgroup/memory.stat",
                "anon 268435456\nfile 268435456\nkernel 0\n",
            ),
        ],
    );
    assert_eq!(with_cache, Some(3 * gib / 4));
    assert_eq!(v2("max\n"), None);
    // Usage past the limit leaves nothing, not an underflow.
    assert_eq!(v2("1000\n"), Some(0));
    // A mount whose root is not an ancestor of the process's cgroup is not its cgroup.
    assert_eq!(
        headroom(
            "30 25 0:26 /ct /sys/fs/cgroup rw - cgroup2 cgroup2 rw\n",
            "0::/ctr\n",
            &[
                ("/sys/fs/cgroup/r/memory.max", "1"),
                ("/sys/fs/cgroup/memory.max", "1"),
                ("/sys/fs/cgroup/memory.current", "0"),
            ],
        ),
        None
    );
    // No memory controller mounted: nothing to cap.
    assert_eq!(headroom("", V1_GROUPS, &[]), None);
}

#[test]
fn the_floor_counts_what_a_minibatch_keeps_for_its_backward() {
    use gruppo::config::ConfigBuilder;
    let task = gruppo::env::task("humanoid").unwrap();
    let model = gruppo::env::default_model(task.as_ref()).unwrap();
    let floor = |minibatches: i64| {
        let cfg = ConfigBuilder::for_task("humanoid")
            .unwrap()
            .set_value("minibatches", minibatches)
            .set("encoder_layers=[256,128]")
            .unwrap()
            .build("t")
            .unwrap();
        gruppo::train::memory_floor(&cfg, task.spec(), &model)
    };
    // Two trunks of 348 inputs, encoder 256 and 128 (pre-activation and output each) and a
    // GRU of 128 (two 3-gate projections and the new state).
    let per_sample = 2 * (348 + 2 * (256 + 128) + 7 * 128);
    let batch = 16 * 128;
    assert_eq!(floor(1) - floor(4), (batch - batch / 4) * per_sample * 4);
}
