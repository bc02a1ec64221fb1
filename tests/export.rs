//! `gruppo export`: the TorchScript module acts exactly as the policy it came from.
use std::path::Path;

use gruppo::checkpoint::load_run_policy;
use gruppo::env;
use gruppo::export::ExportMeta;
use gruppo::policy::starts_tensor;
use gruppo::vec_env::VecEnv;
use tch::{CModule, Kind, Tensor};

use super::cli::{gruppo, tempdir};

/// Trains `task` for one small iteration into `dir/name` and exports its policy to
/// `dir/name.pt`; returns the run and the module's path.
fn exported(dir: &Path, name: &str, task: &str, extra: &[&str]) -> (String, String) {
    let run = dir.join(name).to_str().unwrap().to_string();
    let mut args = vec![
        "train", "--task", task, "--steps", "128", "--no-rrd", "-o", &run,
    ];
    for s in super::train::SMALL_RUN.iter().chain(extra) {
        args.extend(["--set", s]);
    }
    let (code, _, err) = gruppo(&args);
    assert_eq!(code, 0, "{err}");
    let pt = format!("{run}.pt");
    let (code, _, err) = gruppo(&["export", "--run", &run, "-o", &pt]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("checked against the policy over 200 steps"),
        "{err}"
    );
    (run, pt)
}

/// Steps 3 envs for `steps` steps on the policy's actions, taken as `eval` takes them (the
/// mean, or the likeliest index), and checks the module's batched output against them
/// exactly; the module's state is zeroed where an episode starts, as a caller does.
fn module_matches_policy(run: &str, pt: &str, steps: usize) {
    let _guard = tch::no_grad_guard();
    let loaded = load_run_policy(Path::new(run), None, &[], None).unwrap();
    let task = env::task_with(&loaded.config.task, loaded.config.task_params()).unwrap();
    let spec = task.spec().clone();
    let ranges = env::action_ranges(task.as_ref(), &loaded.model);
    let module = CModule::load(pt).unwrap();
    let (b, d, a) = (3usize, spec.obs_dim, spec.act_dim);
    let policy = &loaded.policy;
    let mut venv = VecEnv::new(task, &loaded.model, b, 1).unwrap();
    venv.reset_with(|k| 10 + k as u64);
    let mut state = policy.zero_state(b as i64);
    let h = policy.actor_state_size();
    let mut mstate = Tensor::zeros([b as i64, h], (Kind::Double, tch::Device::Cpu));
    let mut starts = vec![true; b];
    let mut norm = vec![0f32; b * d];
    let width = policy.spec.head_dim() as usize;
    let mut head = vec![0f32; b * width];
    let mut resets = 0;
    for step in 0..steps {
        loaded.normalizer.normalize_into(&venv.obs, &mut norm);
        let x = Tensor::from_slice(&norm).view([1, b as i64, d as i64]);
        let out = policy.forward(&x, &state, &starts_tensor(&starts), false);
        out.mean
            .contiguous()
            .view([-1])
            .copy_data(&mut head, b * width);
        let raw = Tensor::from_slice(&venv.obs).view([b as i64, d as i64]);
        let (got, next) = gruppo::export::run(&module, a, &raw, &mstate).unwrap();
        assert_eq!(next.size(), [b as i64, h]);
        let mut actions = vec![0f32; b * a];
        for e in 0..b {
            let row = &head[e * width..(e + 1) * width];
            let want: Vec<f64> = if spec.discrete_ctrl.is_empty() {
                actions[e * a..(e + 1) * a].copy_from_slice(row);
                row.iter()
                    .zip(&ranges)
                    .map(|(&m, r)| (m as f64).clamp(r[0], r[1]))
                    .collect()
            } else {
                actions[e] = gruppo::policy::argmax(row) as f32;
                vec![actions[e] as f64]
            };
            assert_eq!(
                &got[e * a..(e + 1) * a],
                &want[..],
                "{run}: env {e}, step {step}"
            );
        }
        venv.step(&actions).unwrap();
        state = out.state;
        mstate = next;
        for (e, s) in starts.iter_mut().enumerate() {
            let st = venv.last_step(e);
            *s = st.terminated || st.truncated;
            if *s {
                resets += 1;
                let _ = mstate.get(e as i64).zero_();
            }
        }
    }
    assert!(resets > 0, "{run}: no episode ended in {steps} steps");
}

#[test]
fn an_exported_policy_acts_as_the_policy_for_any_batch_and_across_resets() {
    let dir = tempdir("export");
    // A GRU with a one-layer encoder; a deeper encoder with separate actor and critic GRUs
    // (the module keeps the actor's half of the state); an MLP; a Categorical head.
    // Each runs until some episode has ended (cartpole-discrete's balance for longer).
    for (name, task, extra, steps) in [
        ("cartpole", "cartpole", &[][..], 120),
        ("humanoid", "humanoid", &[][..], 120),
        ("mlp", "cartpole", &["arch=mlp"][..], 120),
        ("discrete", "cartpole-discrete", &[][..], 600),
    ] {
        let (run, pt) = exported(&dir, name, task, extra);
        module_matches_policy(&run, &pt, steps);
        let meta: ExportMeta =
            serde_json::from_str(&std::fs::read_to_string(format!("{run}.json")).unwrap()).unwrap();
        assert_eq!(meta.task, task);
        assert_eq!(meta.checked_steps, 200);
        assert_eq!(meta.global_step, 128);
        match name {
            "cartpole" => {
                assert_eq!((meta.obs_dim, meta.act_dim, meta.state_size), (4, 1, 64));
                assert_eq!(meta.action_ranges, vec![[-3.0, 3.0]]);
                assert_eq!(meta.actuators, vec!["slide".to_string()]);
                assert!((meta.control_dt_s - 0.04).abs() < 1e-12);
            }
            "humanoid" => {
                assert_eq!(
                    (meta.obs_dim, meta.act_dim, meta.state_size),
                    (348, 17, 128)
                );
                assert_eq!(meta.action_ranges, vec![[-0.4, 0.4]; 17]);
            }
            "mlp" => assert_eq!(meta.state_size, 0),
            _ => {
                assert_eq!(meta.discrete_ctrl, vec![-10.0, 10.0]);
                assert!(meta.action_ranges.is_empty());
            }
        }
    }
}

#[test]
fn export_keeps_existing_files_and_names_what_is_wrong() {
    let dir = tempdir("export-errors");
    let (run, pt) = exported(&dir, "run", "cartpole", &[]);
    let before = std::fs::read(&pt).unwrap();
    let one_line = |args: &[&str], needle: &str| {
        let (code, _, err) = gruppo(args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    };
    one_line(
        &["export", "--run", &run, "-o", &pt],
        "already exists; pass --force to replace it",
    );
    // The metadata beside a new module name is protected too.
    let json = format!("{run}.json");
    let other = format!("{run}.ts");
    one_line(&["export", "--run", &run, "-o", &other], "already exists");
    assert!(!Path::new(&other).exists());
    one_line(
        &["export", "--run", &run, "-o", &json],
        "needs an extension other than .json",
    );
    let nowhere = dir.join("nowhere");
    one_line(
        &["export", "--run", nowhere.to_str().unwrap()],
        "not a training run (no config.toml)",
    );
    one_line(
        &["export", "--run", &run, "--checkpoint", "step_999"],
        "step_999",
    );
    assert_eq!(std::fs::read(&pt).unwrap(), before);
    let (code, _, err) = gruppo(&["export", "--run", &run, "-o", &pt, "--force"]);
    assert_eq!(code, 0, "{err}");
    // The default name is the checkpoint's, in the run.
    let (code, _, err) = gruppo(&["export", "--run", &run]);
    assert_eq!(code, 0, "{err}");
    assert!(Path::new(&run).join("policy-step_128.pt").is_file());
    assert!(Path::new(&run).join("policy-step_128.json").is_file());
}
