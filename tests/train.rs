//! Training: exact resume from a checkpoint, and a smoke run that must beat random actions.
use gruppo::checkpoint;
use gruppo::config::ConfigBuilder;
use gruppo::env;
use gruppo::eval::{evaluate, Actor, Baseline, ValueUnits};
use gruppo::train::{Metrics, Trainer};

/// The `--set` values of a small run: 4 envs, 32 steps each, 2 epochs of 2 minibatches.
pub const SMALL_RUN: [&str; 5] = [
    "num_envs=4",
    "n_steps=32",
    "seq_len=8",
    "minibatches=2",
    "epochs=2",
];

fn small_config(task: &str, extra: &[&str]) -> gruppo::config::Config {
    let mut b = ConfigBuilder::for_task(task).unwrap();
    for s in SMALL_RUN.iter().chain(&["total_steps=1024"]).chain(extra) {
        b = b.set(s).unwrap();
    }
    b.build("test").unwrap()
}

/// Metrics without the timing fields.
fn untimed(m: &Metrics) -> Metrics {
    Metrics {
        wall_s: 0.0,
        sps_collect: 0.0,
        sps_learn: 0.0,
        ..m.clone()
    }
}

#[test]
fn resume_gives_the_same_next_iterations() {
    let dir = super::cli::tempdir("resume");
    // humanoid: its observations and reward read quantities that the last physics substep
    // computed before integrating (contact forces, centre of mass), not the state alone.
    // quadruped: friction, mass and motor strength drawn per episode, and a push every 10
    // steps.
    let randomised: &[&str] = &[
        "friction_scale=[0.5, 1.25]",
        "added_mass=[-1, 1]",
        "motor_strength=[0.9, 1.1]",
        "push_every=10",
    ];
    for (task, arch, extra) in [
        ("cartpole", "gru", &[][..]),
        ("cartpole", "mlp", &[]),
        ("humanoid", "gru", &[]),
        ("quadruped", "gru", randomised),
    ] {
        let arch_key = format!("arch={arch}");
        let sets: Vec<&str> = std::iter::once(arch_key.as_str())
            .chain(extra.iter().copied())
            .collect();
        let cfg = small_config(task, &sets);
        let mut straight = Trainer::new(cfg.clone(), None).unwrap();
        let mut first = Trainer::new(cfg.clone(), None).unwrap();
        for _ in 0..3 {
            straight.iterate().unwrap();
            first.iterate().unwrap();
        }
        let run = dir.join(format!("{task}-{arch}"));
        let ckpt = first.save_checkpoint(&run).unwrap().unwrap();
        assert_eq!(checkpoint::latest(&run).unwrap(), ckpt);
        drop(first);
        let mut resumed = Trainer::resume(cfg.clone(), None, &ckpt).unwrap();
        for _ in 0..2 {
            let a = straight.iterate().unwrap();
            let b = resumed.iterate().unwrap();
            assert_eq!(untimed(&a), untimed(&b), "{task} {arch}");
        }
        // And the weights agree bitwise afterwards.
        for ((n, p), (_, q)) in straight
            .policy
            .named_params()
            .iter()
            .zip(resumed.policy.named_params())
        {
            assert!(p.equal(&q), "{task} {arch}: parameter {n} diverged");
        }
    }
}

#[test]
fn overlap_is_deterministic_drains_at_checkpoints_and_resumes_exactly() {
    let dir = super::cli::tempdir("overlap");
    let common = ["checkpoint_every=3", "total_steps=100000"];
    let serial_cfg = small_config("cartpole", &common);
    let cfg = small_config(
        "cartpole",
        &[common[0], common[1], "threads=2", "overlap=true"],
    );
    let mut serial = Trainer::new(serial_cfg, None).unwrap();
    let mut straight = Trainer::new(cfg.clone(), None).unwrap();
    let mut first = Trainer::new(cfg.clone(), None).unwrap();
    // Iteration 1 collects before any update, as the serial loop does.
    let (s1, o1) = (serial.iterate().unwrap(), straight.iterate().unwrap());
    assert_eq!(untimed(&s1), untimed(&o1));
    assert!(
        straight.in_flight(),
        "rollout 2 is collected during update 1"
    );
    // Rollout 2 came from the weights before update 1, so iteration 2 learns other data.
    let (s2, o2) = (serial.iterate().unwrap(), straight.iterate().unwrap());
    assert_ne!(s2.policy_loss, o2.policy_loss);
    let o3 = straight.iterate().unwrap();
    assert!(
        !straight.in_flight(),
        "drained before the checkpoint after iteration 3"
    );
    for _ in 0..2 {
        first.iterate().unwrap();
        assert!(
            first.save_checkpoint(&dir.join("early")).is_err(),
            "in flight"
        );
    }
    assert_eq!(
        untimed(&first.iterate().unwrap()),
        untimed(&o3),
        "deterministic"
    );
    let ckpt = first.save_checkpoint(&dir.join("run")).unwrap().unwrap();
    drop(first);
    let mut resumed = Trainer::resume(cfg.clone(), None, &ckpt).unwrap();
    for _ in 0..4 {
        let (a, b) = (straight.iterate().unwrap(), resumed.iterate().unwrap());
        assert_eq!(untimed(&a), untimed(&b));
    }
    assert_eq!(straight.params_hash(), resumed.params_hash());
    // A drain asked for mid-way learns the rollout in flight without collecting another.
    assert!(straight.in_flight());
    straight.drain();
    straight.iterate().unwrap();
    assert!(!straight.in_flight());
    assert!(straight.save_checkpoint(&dir.join("drained")).is_ok());
}

/// The small cartpole config and the checkpoint of its first iteration, saved in `run`.
fn one_iteration_checkpoint(run: &std::path::Path) -> (gruppo::config::Config, std::path::PathBuf) {
    let cfg = small_config("cartpole", &[]);
    let mut t = Trainer::new(cfg.clone(), None).unwrap();
    t.iterate().unwrap();
    let ckpt = t.save_checkpoint(run).unwrap().unwrap();
    (cfg, ckpt)
}

#[test]
fn corrupt_checkpoint_is_an_input_error() {
    let dir = super::cli::tempdir("corrupt");
    let (cfg, ckpt) = one_iteration_checkpoint(&dir);
    let f = ckpt.join("policy.safetensors");
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..bytes.len() / 2]).unwrap();
    let e = Trainer::resume(cfg.clone(), None, &ckpt).err().unwrap();
    assert_eq!(gruppo::error::exit_code(&e), 2, "{e:#}");
    assert!(format!("{e:#}").contains("policy.safetensors"));
    // A checkpoint from a task with other sizes names both sizes.
    let other = small_config("cartpole-pomdp", &[]);
    let mut o = Trainer::new(other, None).unwrap();
    o.iterate().unwrap();
    let ockpt = o.save_checkpoint(&dir.join("pomdp")).unwrap().unwrap();
    let e = Trainer::resume(cfg.clone(), None, &ockpt).err().unwrap();
    assert!(format!("{e:#}").contains("cartpole-pomdp"), "{e:#}");

    // A state that contradicts itself is refused by key; the env list and the normalizer's
    // clip panicked, the negative learning rate trained uphill.
    // A NaN weight is named at load, not met later as NaN actions.
    std::fs::write(&f, &bytes).unwrap();
    let mut named = tch::Tensor::read_safetensors(&f).unwrap();
    let _ = named[0].1.fill_(f64::NAN);
    tch::Tensor::write_safetensors(&named, &f).unwrap();
    let e = Trainer::resume(cfg.clone(), None, &ckpt).err().unwrap();
    assert_eq!(gruppo::error::exit_code(&e), 2, "{e:#}");
    let want = format!("tensor '{}' holds a non-finite value", named[0].0);
    assert!(format!("{e:#}").contains(&want), "{e:#}");
    std::fs::write(&f, &bytes).unwrap();
    let state_file = ckpt.join("state.json");
    let good: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&state_file).unwrap()).unwrap();
    let one_rng = serde_json::json!([good["env_rngs"][0]]);
    let json = |text: &str| serde_json::from_str::<serde_json::Value>(text).unwrap();
    for (path, value, needle) in [
        ("/lr", json("-1"), "lr = -1: expected a finite value >= 0"),
        ("/wall_s", json("-5"), "wall_s = -5"),
        ("/adam_t", json("-3"), "adam_t = -3"),
        (
            "/iteration",
            json("18446744073709551615"),
            "iteration = 18446744073709551615",
        ),
        (
            "/envs",
            json("[]"),
            "envs = 0: expected one per entry of starts",
        ),
        ("/env_rngs", one_rng, "env_rngs = 1: expected one per env"),
        ("/recurrent_state", json("[1]"), "recurrent_state = 1"),
        ("/normalizer/mean", json("[]"), "normalizer = 0 means"),
        (
            "/normalizer/var",
            json("[-1, 1, 1, 1]"),
            "a variance is < 0",
        ),
        ("/normalizer/count", json("-1"), "normalizer.count = -1"),
        ("/normalizer/clip", json("-1"), "normalizer.clip = -1"),
    ] {
        let mut bad = good.clone();
        *bad.pointer_mut(path).unwrap() = value;
        std::fs::write(&state_file, bad.to_string()).unwrap();
        let e = Trainer::resume(cfg.clone(), None, &ckpt).err().unwrap();
        assert_eq!(gruppo::error::exit_code(&e), 2, "{path}: {e:#}");
        let e = format!("{e:#}");
        assert!(
            e.contains("corrupt checkpoint state") && e.contains(needle),
            "{path}: {e}"
        );
    }
    // An env's simulation state of the wrong size names the checkpoint (it was exit 1).
    let mut bad = good.clone();
    *bad.pointer_mut("/envs/0/env/before_last_step").unwrap() = serde_json::json!([1.0]);
    std::fs::write(&state_file, bad.to_string()).unwrap();
    let e = Trainer::resume(cfg.clone(), None, &ckpt).err().unwrap();
    assert_eq!(gruppo::error::exit_code(&e), 2, "{e:#}");
    assert!(
        format!("{e:#}").contains(&format!("{}: ", ckpt.display())),
        "{e:#}"
    );
    // Checkpoints from before the action-noise streams have none: still accepted.
    let mut old = good;
    *old.pointer_mut("/env_rngs").unwrap() = serde_json::json!([]);
    std::fs::write(&state_file, old.to_string()).unwrap();
    assert!(Trainer::resume(cfg, None, &ckpt).is_ok());
}

#[test]
fn short_training_beats_the_random_baseline() {
    // 20k steps of the default cartpole config: far from solved, but clearly learning.
    let mut b = ConfigBuilder::for_task("cartpole").unwrap();
    b = b.set("total_steps=20480").unwrap();
    let cfg = b.build("smoke").unwrap();
    let mut t = Trainer::new(cfg, None).unwrap();
    while !t.done() {
        t.iterate().unwrap();
    }
    let task = env::task("cartpole").unwrap();
    let model = env::default_model(task.as_ref()).unwrap();
    let trained = evaluate(
        task.clone(),
        &model,
        &Actor::Policy {
            policy: &t.policy,
            normalizer: t.normalizer(),
            stochastic: false,
            units: ValueUnits::of(&t.cfg),
        },
        10,
        1000,
    )
    .unwrap();
    let random = evaluate(task, &model, &Actor::Baseline(Baseline::Random), 10, 1000).unwrap();
    assert!(
        trained.mean_return > 10.0 * random.mean_return.max(5.0),
        "trained {} vs random {}",
        trained.mean_return,
        random.mean_return
    );
}

#[test]
fn a_checkpoint_write_that_fails_says_why_as_the_os_does() {
    // /dev/full fails every write with ENOSPC, as a full disk does.
    let t = tch::Tensor::zeros([4], (tch::Kind::Float, tch::Device::Cpu));
    let e = checkpoint::write_safetensors(&[("w".into(), t)], std::path::Path::new("/dev/full"))
        .unwrap_err();
    assert_eq!(
        format!("{e:#}"),
        "/dev/full: No space left on device (os error 28)"
    );
}

#[test]
fn same_seed_same_metrics_bitwise() {
    let cfg = small_config("cartpole-swingup", &[]);
    let run = || {
        let mut t = Trainer::new(cfg.clone(), None).unwrap();
        (0..3)
            .map(|_| untimed(&t.iterate().unwrap()))
            .collect::<Vec<_>>()
    };
    let (a, b) = (run(), run());
    assert_eq!(a, b);
    let other = small_config("cartpole-swingup", &["seed=2"]);
    let mut t = Trainer::new(other, None).unwrap();
    assert_ne!(
        untimed(&t.iterate().unwrap()),
        a[0],
        "a different seed must differ"
    );
}

#[test]
fn non_finite_updates_are_skipped_then_stop_training() {
    let cfg = small_config("cartpole", &["epochs=4"]);
    let mut t = Trainer::new(cfg, None).unwrap();
    {
        let _g = tch::no_grad_guard();
        for (name, p) in t.policy.named_params() {
            if name.starts_with("value_head") {
                let _ = p.shallow_clone().fill_(f64::NAN);
            }
        }
    }
    let e = t
        .iterate()
        .expect_err("NaN values poison every minibatch loss");
    assert!(
        format!("{e:#}").contains("3 minibatch updates in a row")
            && !format!("{e:#}").contains("reward_scale"),
        "{e:#}"
    );
}

#[test]
fn a_reward_scale_beyond_f32_is_named_where_it_breaks_training() {
    // The reward itself overflows f32 when it is stored.
    let mut t = Trainer::new(small_config("cartpole", &["reward_scale=1e300"]), None).unwrap();
    let e = format!(
        "{:#}",
        t.iterate().expect_err("rewards of 1e300 are not f32")
    );
    assert!(
        e.starts_with("config key 'reward_scale' = 1e300 puts a reward of 1 beyond f32's range"),
        "{e}"
    );
    // The rewards fit, but the returns' squared error in the value loss does not.
    let mut t = Trainer::new(small_config("cartpole", &["reward_scale=1e30"]), None).unwrap();
    let e = format!(
        "{:#}",
        t.iterate().expect_err("a value loss of 1e60 is not f32")
    );
    assert!(
        e.contains("3 minibatch updates in a row")
            && e.contains("expected a smaller reward_scale (now 1e30)"),
        "{e}"
    );
}

#[test]
fn eval_with_the_same_seed_gives_the_same_returns() {
    let task = env::task("cartpole-swingup").unwrap();
    let model = env::default_model(task.as_ref()).unwrap();
    let run = |seed| {
        evaluate(
            task.clone(),
            &model,
            &Actor::Baseline(Baseline::Random),
            3,
            seed,
        )
        .unwrap()
        .returns
    };
    assert_eq!(run(4), run(4));
    assert_ne!(run(4), run(5));
}

#[test]
fn an_update_that_overflows_the_parameters_is_reverted() {
    // lr = 1e39 is a valid config value but overflows the f32 weights in one Adam step.
    let cfg = small_config(
        "cartpole",
        &[
            "lr=1e39",
            "lr_max=1e39",
            "lr_schedule=\"constant\"",
            "epochs=1",
            "minibatches=1",
        ],
    );
    let mut t = Trainer::new(cfg, None).unwrap();
    let before: Vec<_> = t
        .policy
        .named_params()
        .into_iter()
        .map(|(_, p)| p.copy())
        .collect();
    let m = t.iterate().unwrap();
    assert_eq!(m.nan_skips, 1);
    for ((n, p), b) in t.policy.named_params().iter().zip(&before) {
        assert!(p.equal(b), "{n} was not restored");
    }
}

#[test]
fn only_the_newest_checkpoints_are_kept() {
    let dir = super::cli::tempdir("prune");
    let cfg = small_config("cartpole", &["keep_checkpoints=2"]);
    let mut t = Trainer::new(cfg, None).unwrap();
    for _ in 0..4 {
        t.iterate().unwrap();
        t.save_checkpoint(&dir).unwrap().unwrap();
    }
    let mut names: Vec<String> = std::fs::read_dir(dir.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("step_"))
        .collect();
    names.sort();
    assert_eq!(names, ["step_384", "step_512"]);
    assert!(checkpoint::latest(&dir).unwrap().ends_with("step_512"));
}

/// Two serial iterations of a small humanoid run with `setting`, and the trainer after them.
fn two_humanoid_iterations(setting: &str) -> (Vec<Metrics>, Trainer) {
    let cfg = small_config("humanoid", &["overlap=false", setting]);
    let mut t = Trainer::new(cfg, None).unwrap();
    let m = (0..2).map(|_| untimed(&t.iterate().unwrap())).collect();
    (m, t)
}

#[test]
fn update_threads_split_minibatches_without_changing_the_update() {
    // humanoid: the GRU policy with separate critic, 2 iterations; 3 update threads
    // (2 workers) against 1. Only the order of the gradient sums differs.
    let run = |threads: &str| {
        let (m, t) = two_humanoid_iterations(&format!("update_threads={threads}"));
        let params: Vec<f32> = t
            .policy
            .named_params()
            .iter()
            .flat_map(|(_, p)| {
                let (p, n) = (p.contiguous().view([-1]), p.numel());
                let mut v = vec![0f32; n];
                p.copy_data(&mut v, n);
                v
            })
            .collect();
        (m, params)
    };
    let (m1, p1) = run("1");
    let (m3, p3) = run("3");
    let worst = p1
        .iter()
        .zip(&p3)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(worst < 1e-5, "largest parameter difference {worst}");
    assert_ne!(worst, 0.0, "the split must actually run on the workers");
    for (a, b) in m1.iter().zip(&m3) {
        assert!((a.policy_loss - b.policy_loss).abs() < 1e-5);
        assert!((a.approx_kl - b.approx_kl).abs() < 1e-6);
        assert_eq!(a.episodes, b.episodes);
    }
}

/// A two-rank group in one process whose other rank always reports different parameters.
struct DivergedPeer;

impl gruppo::dist::Comm for DivergedPeer {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        2
    }
    fn allreduce_sum(&self, _buf: &mut [f64]) {}
    fn allreduce_max(&self, _buf: &mut [f64]) {}
    fn broadcast(&self, _buf: &mut [f32]) {}
    fn gather_bytes(&self, bytes: &[u8]) -> Vec<Vec<u8>> {
        vec![bytes.to_vec(), bytes.to_vec()]
    }
    fn allgather_u64(&self, x: u64) -> Vec<u64> {
        vec![x, x ^ 1]
    }
    fn abort(&self, code: i32) -> ! {
        panic!("abort({code})")
    }
}

#[test]
fn a_rank_that_reports_another_machine_does_not_count_as_on_this_one() {
    // DivergedPeer's other rank answers every allgather with a different value.
    assert_eq!(gruppo::dist::ranks_on_this_machine(&DivergedPeer), 1);
    assert_eq!(
        gruppo::dist::ranks_on_this_machine(&gruppo::dist::Single),
        1
    );
}

#[test]
fn a_rank_whose_parameters_diverge_stops_training() {
    let cfg = small_config("cartpole", &["param_check_every=1"]);
    let comm: std::rc::Rc<dyn gruppo::dist::Comm> = std::rc::Rc::new(DivergedPeer);
    let mut t = Trainer::with_comm(cfg, None, comm).unwrap();
    let err = t.iterate().unwrap_err().to_string();
    assert!(err.contains("rank(s) [1] differ from rank 0"), "{err}");
    // The overlapped pipeline is single-process: refused with more than one rank.
    let cfg = small_config("cartpole", &["threads=2", "overlap=true"]);
    let comm: std::rc::Rc<dyn gruppo::dist::Comm> = std::rc::Rc::new(DivergedPeer);
    let err = Trainer::with_comm(cfg, None, comm)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("overlap=false"), "{err}");
}

#[test]
fn a_second_thread_changes_only_the_speed() {
    // humanoid has separate trunks: with 2 threads the envs step on a crew and a helper
    // runs the critic halves of the update; the result must be bitwise the same.
    let run = |threads: &str| {
        let (m, t) = two_humanoid_iterations(&format!("threads={threads}"));
        (m, t.params_hash())
    };
    assert_eq!(run("1"), run("2"));
}

/// 1,000 checkpoint states with 1–3 values (numbers, arrays, flags, the rng's words) replaced
/// by extremes, wrong types or empty arrays: resuming one is an error or a run, never a panic.
#[test]
fn corrupted_checkpoint_states_never_panic_on_resume() {
    use rand::{Rng, SeedableRng};
    let dir = super::cli::tempdir("state-fuzz");
    let (cfg, ckpt) = one_iteration_checkpoint(&dir);
    let state_file = ckpt.join("state.json");
    let good: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&state_file).unwrap()).unwrap();
    let paths = super::fuzz::json_pointers(&good);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(super::fuzz::fuzz_seed(1));
    let mut resumed = 0;
    let cases = super::fuzz::fuzz_cases(1000);
    for _ in 0..cases {
        let mut bad = good.clone();
        for _ in 0..rng.random_range(1..4) {
            let at = &paths[rng.random_range(0..paths.len())];
            super::fuzz::replace_with_extreme(&mut bad, at, &mut rng);
        }
        std::fs::write(&state_file, bad.to_string()).unwrap();
        if let Ok(mut r) = Trainer::resume(cfg.clone(), None, &ckpt) {
            resumed += 1;
            let _ = r.iterate();
        }
    }
    // About 1 in 5 resume (a replaced recurrent state or observation, say); far fewer would
    // mean the unmutated checkpoint itself no longer resumes.
    assert!(resumed * 10 >= cases, "only {resumed} of {cases} resumed");
}
