//! Config layering and validation.
use gruppo::config::{known_keys, ConfigBuilder};
use gruppo::env;

#[test]
fn every_task_has_a_complete_builtin_config() {
    for task in env::task_names() {
        let cfg = ConfigBuilder::for_task(task).unwrap().build(task).unwrap();
        assert_eq!(cfg.task, task);
        // The file sets every key: the typed config round-trips to the same key set.
        let table: toml::Table = toml::from_str(&cfg.to_toml()).unwrap();
        assert_eq!(table.len(), known_keys().len());
    }
}

#[test]
fn set_overrides_and_rejects_bad_values() {
    let b = || ConfigBuilder::for_task("cartpole").unwrap();
    let cfg = b()
        .set("lr=0.01")
        .unwrap()
        .set("arch=mlp")
        .unwrap()
        .build("t")
        .unwrap();
    assert_eq!(cfg.lr, 0.01);
    assert_eq!(cfg.arch, gruppo::config::Arch::Mlp);
    let err = |r: anyhow::Result<gruppo::config::Config>| format!("{:#}", r.err().unwrap());
    let e = format!("{:#}", b().set("nope=1").err().unwrap());
    assert!(
        e.contains("unknown key 'nope'") && e.contains("gae_lambda"),
        "{e}"
    );
    assert!(err(b().set("lr=0").unwrap().build("t")).contains("'lr'"));
    assert!(err(b().set("num_envs=0").unwrap().build("t")).contains("'num_envs'"));
    assert!(err(b().set("gamma=1.5").unwrap().build("t")).contains("'gamma'"));
    assert!(err(b().set("seq_len=7").unwrap().build("t")).contains("'seq_len'"));
    // Such noise made every observation non-finite and failed later on a NaN action.
    // TOML cannot hold it, and it was read as a string: "expected u64" of a u64.
    let e = format!(
        "{:#}",
        b().set("track_seed=18446744073709551615").err().unwrap()
    );
    assert_eq!(
        e,
        "--set: config key 'track_seed' = 18446744073709551615: expected an integer at most \
         9223372036854775807"
    );
    let e = err(b().set("log_std_min=-1e308").unwrap().build("t"));
    assert!(
        e.contains("'log_std_min' = -1e308: expected a value in [-20, 20]"),
        "{e}"
    );
    let e = err(b().set("target_velocity=1e308").unwrap().build("t"));
    assert!(
        e.contains("'target_velocity' = 1e308: expected a forward speed in [-10, 10] m/s"),
        "{e}"
    );
    assert!(b().set("target_velocity=-10").unwrap().build("t").is_ok());
    for bad in ["0", "-1", "1000"] {
        let e = err(b()
            .set(&format!("tracking_sigma={bad}"))
            .unwrap()
            .build("t"));
        assert!(
            e.contains(&format!(
                "'tracking_sigma' = {bad}: expected a kernel width in (0, 100]"
            )),
            "{e}"
        );
    }
    // A command range is [lo, hi] within the same bounds; a swapped one is a typo.
    let e = err(b().set("command_vx=[1.0, 0.5]").unwrap().build("t"));
    assert!(
        e.contains("'command_vx' = [1, 0.5]: expected [lo, hi] with -10 <= lo <= hi <= 10 (m/s)"),
        "{e}"
    );
    let e = err(b().set("command_yaw_rate=[-20, 0]").unwrap().build("t"));
    assert!(e.contains("'command_yaw_rate' = [-20, 0]"), "{e}");
    let e = err(b().set("command_vy=[0]").unwrap().build("t"));
    assert!(e.contains("command_vy"), "{e}");
    let e = err(b().set("command_every=0").unwrap().build("t"));
    assert!(
        e.contains("'command_every' = 0: expected at least 1"),
        "{e}"
    );
    let cfg = b().set("command_vy=[0, 0]").unwrap().build("t").unwrap();
    assert_eq!(cfg.task_params().command_ranges[1], [0.0, 0.0]);
    for key in ["reset_noise_scale", "sensor_noise"] {
        let e = err(b().set(&format!("{key}=1e300")).unwrap().build("t"));
        assert!(
            e.contains(&format!("'{key}' = 1e300: expected a value in [0, 10]")),
            "{e}"
        );
    }
    // Another task would train with this task's hyperparameters.
    let e = err(b().set("task=walker").unwrap().build("t"));
    assert!(
        e.starts_with("--set: config key 'task' = \"walker\" differs from --task cartpole"),
        "{e}"
    );
    // A value of the wrong type names its key and where it came from.
    let e = err(b().set("lr=abc").unwrap().build("t"));
    assert!(e.starts_with("--set: config key 'lr' = \"abc\""), "{e}");
    let e = err(b().set("encoder_layers=[64, \"x\"]").unwrap().build("t"));
    assert!(e.contains("'encoder_layers'"), "{e}");
    let e = err(b().set_value("epochs", "five").build("t"));
    assert!(
        e.starts_with("the command line: config key 'epochs'"),
        "{e}"
    );
    // overlap takes a thread for the update, and the update then runs on one.
    let e = err(b().set("overlap=true").unwrap().build("t"));
    assert!(e.contains("'threads'") && e.contains("overlap"), "{e}");
    let e = err(b()
        .set("overlap=true")
        .unwrap()
        .set("threads=2")
        .unwrap()
        .set("update_threads=2")
        .unwrap()
        .build("t"));
    assert!(e.contains("'update_threads'"), "{e}");
    // bf16 products are a process-wide switch, which collection beside the update would see.
    let e = err(b()
        .set("overlap=true")
        .unwrap()
        .set("threads=2")
        .unwrap()
        .set("update_precision=bf16")
        .unwrap()
        .build("t"));
    assert!(
        e.contains("'update_precision'") && e.contains("overlap"),
        "{e}"
    );
    let e = err(b().set("update_precision=f16").unwrap().build("t"));
    assert!(e.contains("f16") && !e.contains('\n'), "{e}");
    let e = err(b().set("lr=\"fast\"").unwrap().build("t"));
    assert!(e.contains("lr") || e.contains("invalid type"), "{e}");
    assert!(!e.contains('\n'));
}

#[test]
fn a_resume_refuses_settings_it_would_not_honour_and_notes_the_others() {
    let saved = ConfigBuilder::for_task("cartpole")
        .unwrap()
        .build("t")
        .unwrap();
    let resumed = |sets: &[&str]| {
        let mut b = ConfigBuilder::for_task("cartpole").unwrap();
        for s in sets {
            b = b.set(s).unwrap();
        }
        b.build("t")
            .unwrap()
            .check_resume_of(&saved, "run/config.toml")
    };
    assert!(
        resumed(&["total_steps=9999", "threads=2", "checkpoint_every=3"])
            .unwrap()
            .is_empty()
    );
    let notes = resumed(&["gamma=0.9", "epochs=2"]).unwrap();
    assert_eq!(notes, ["epochs: 5 -> 2", "gamma: 0.99 -> 0.9"]);
    for (set, why) in [
        ("seed=9", "restores it from the checkpoint"),
        ("obs_norm=false", "restores it from the checkpoint"),
        ("lr=0.01", "only lr_schedule = \"linear\" recomputes it"),
        ("activation=tanh", "network was built with the run's value"),
    ] {
        let e = format!("{:#}", resumed(&[set]).err().unwrap());
        let key = set.split('=').next().unwrap();
        assert!(
            e.starts_with(&format!("--resume: config key '{key}'")) && e.contains(why),
            "{e}"
        );
        assert!(e.contains("(run/config.toml)"), "{e}");
    }
    // The linear schedule recomputes the rate from lr, so there a new lr takes effect.
    let notes = resumed(&["lr_schedule=\"linear\"", "lr=0.01"]).unwrap();
    assert_eq!(notes.len(), 2, "{notes:?}");
}

#[test]
fn no_float_key_takes_nan_and_only_limits_take_infinity() {
    // The float keys, by their type in a complete config.
    let all = ConfigBuilder::for_task("cartpole")
        .unwrap()
        .build("t")
        .unwrap();
    let table: toml::Table = toml::from_str(&all.to_toml()).unwrap();
    let floats: Vec<&String> = table
        .iter()
        .filter(|(_, v)| v.is_float())
        .map(|(k, _)| k)
        .collect();
    assert!(floats.len() >= 19, "{floats:?}");
    // An infinite limit means no limit there.
    let no_limit = ["target_kl", "clip_eps", "max_grad_norm", "obs_clip"];
    let build = |set: String| {
        ConfigBuilder::for_task("cartpole")
            .unwrap()
            .set(&set)
            .unwrap()
            .build("t")
    };
    for key in floats {
        let e = format!("{:#}", build(format!("{key}=nan")).expect_err(key));
        assert!(e.contains(&format!("config key '{key}' = NaN")), "{e}");
        for v in ["inf", "-inf"] {
            let ok = build(format!("{key}={v}")).is_ok();
            assert_eq!(
                ok,
                no_limit.contains(&key.as_str()) && v == "inf",
                "{key} = {v}"
            );
        }
    }
}

#[test]
fn randomisation_keys_are_ranges_and_only_the_quadruped_tasks_take_them() {
    let b = |task: &str| ConfigBuilder::for_task(task).unwrap();
    let err = |r: anyhow::Result<gruppo::config::Config>| format!("{:#}", r.err().unwrap());
    let q = || b("quadruped");
    let e = err(q().set("friction_scale=[0, 1]").unwrap().build("t"));
    assert!(
        e.contains("'friction_scale' = [0, 1]: expected [lo, hi] with 0 < lo <= hi <= 10"),
        "{e}"
    );
    let e = err(q().set("friction_scale=[1.2, 0.8]").unwrap().build("t"));
    assert!(e.contains("'friction_scale' = [1.2, 0.8]"), "{e}");
    let e = err(q().set("added_mass=[2, 1]").unwrap().build("t"));
    assert!(
        e.contains("'added_mass' = [2, 1]: expected [lo, hi] with -1000 <= lo <= hi <= 1000 (kg)"),
        "{e}"
    );
    let e = err(q().set("motor_strength=[0, 1.1]").unwrap().build("t"));
    assert!(
        e.contains("'motor_strength' = [0, 1.1]: expected [lo, hi] with 0 < lo <= hi <= 10"),
        "{e}"
    );
    let e = err(q().set("push_velocity=-1").unwrap().build("t"));
    assert!(
        e.contains("'push_velocity' = -1: expected a speed in [0, 10] m/s"),
        "{e}"
    );
    let cfg = q()
        .set("friction_scale=[0.5, 1.25]")
        .unwrap()
        .set("added_mass=[-1, 1]")
        .unwrap()
        .set("motor_strength=[0.9, 1.1]")
        .unwrap()
        .set("push_every=750")
        .unwrap()
        .build("t")
        .unwrap();
    let r = cfg.task_params().randomisation;
    assert_eq!(
        (
            r.friction_scale,
            r.added_mass,
            r.motor_strength,
            r.push_every,
            r.push_velocity
        ),
        ([0.5, 1.25], [-1.0, 1.0], [0.9, 1.1], 750, 1.0)
    );
    // A task that would ignore them refuses them, rather than train without a word.
    let e = err(b("humanoid").set("push_every=100").unwrap().build("t"));
    assert!(
        e.contains("'push_every' = 100: task 'humanoid' does not randomise its physics"),
        "{e}"
    );
    let e = err(b("cartpole").set("added_mass=[0, 1]").unwrap().build("t"));
    assert!(e.contains("'added_mass' = [0, 1]: task 'cartpole'"), "{e}");
    let e = err(b("walker")
        .set("motor_strength=[0.8, 1]")
        .unwrap()
        .build("t"));
    assert!(
        e.contains("'motor_strength' = [0.8, 1]: task 'walker'"),
        "{e}"
    );
}
