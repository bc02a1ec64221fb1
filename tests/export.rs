//! `gruppo export`: the TorchScript module acts exactly as the policy it came from, and the
//! ONNX graph, read as the ONNX operators specify, within the tolerance of its sums.
use std::path::Path;

use gruppo::checkpoint::load_run_policy;
use gruppo::env;
use gruppo::export::{ExportMeta, Format, OnnxRunner, ONNX_TOLERANCE};
use gruppo::policy::starts_tensor;
use gruppo::vec_env::VecEnv;
use tch::{CModule, Kind, Tensor};

use super::cli::{gruppo, tempdir};

/// Trains `task` for one small iteration into `dir/name` and exports its policy to
/// `dir/name.pt` and `dir/name.onnx`; returns the run and the two paths.
fn exported(dir: &Path, name: &str, task: &str, extra: &[&str]) -> (String, String, String) {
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
    let exact = "checked against the policy over 200 steps (largest action difference 0.0e0)";
    assert!(err.contains(exact), "{err}");
    let onnx = format!("{run}.onnx");
    let (code, _, err) = gruppo(&["export", "--run", &run, "--format", "onnx", "-o", &onnx]);
    assert_eq!(code, 0, "{err}");
    (run, pt, onnx)
}

/// Steps 3 envs for `steps` steps on the policy's actions, taken as `eval` takes them (the
/// mean, or the likeliest index), and checks the export's batched output (`act`: raw
/// observations and state in, actions and next state out) against them within `tolerance`;
/// the export's state is zeroed where an episode starts, as a caller does.
fn export_matches_policy(
    run: &str,
    steps: usize,
    tolerance: f64,
    mut act: impl FnMut(&Tensor, &Tensor) -> (Vec<f64>, Tensor),
) {
    let _guard = tch::no_grad_guard();
    let loaded = load_run_policy(Path::new(run), None, &[], None).unwrap();
    let task = env::task_with(&loaded.config.task, loaded.config.task_params()).unwrap();
    let spec = task.spec().clone();
    let ranges = env::action_ranges(task.as_ref(), &loaded.model);
    let (b, d, a) = (3usize, spec.obs_dim, spec.act_dim);
    let policy = &loaded.policy;
    let mut venv = VecEnv::new(task, &loaded.model, b, 1).unwrap();
    venv.reset_with(|k| 10 + k as u64);
    let mut state = policy.zero_state(b as i64);
    let h = policy.actor_state_size();
    let mut export_state = Tensor::zeros([b as i64, h], (Kind::Float, tch::Device::Cpu));
    let mut starts = vec![true; b];
    let mut norm = vec![0f32; b * d];
    let width = policy.spec.head_dim() as usize;
    let mut head = vec![0f32; b * width];
    let mut resets = 0;
    for step in 0..steps {
        loaded.normalizer.normalize_into(&venv.obs, &mut norm);
        let x = Tensor::from_slice(&norm).view([1, b as i64, d as i64]);
        let out = policy.forward(&x, &state, &starts_tensor(&starts), false);
        let mean = out.mean.contiguous().view([-1]);
        mean.copy_data(&mut head, b * width);
        let raw = Tensor::from_slice(&venv.obs).view([b as i64, d as i64]);
        let (got, next) = act(&raw, &export_state);
        assert_eq!(next.size(), [b as i64, h]);
        let mut actions = vec![0f32; b * a];
        for e in 0..b {
            let row = &head[e * width..(e + 1) * width];
            let want: Vec<f64> = if spec.discrete_ctrl.is_empty() {
                actions[e * a..(e + 1) * a].copy_from_slice(row);
                let clamp = |(&m, r): (&f32, &[f64; 2])| (m as f64).clamp(r[0], r[1]);
                row.iter().zip(&ranges).map(clamp).collect()
            } else {
                actions[e] = gruppo::policy::argmax(row) as f32;
                vec![actions[e] as f64]
            };
            let got = &got[e * a..(e + 1) * a];
            let close = if spec.discrete_ctrl.is_empty() {
                got.iter()
                    .zip(&want)
                    .all(|(g, w)| (g - w).abs() <= tolerance)
            } else {
                let tie = tolerance > 0.0 && gruppo::export::near_tie(row, got[0], want[0]);
                got == &want[..] || tie
            };
            assert!(
                close,
                "{run}: env {e}, step {step}: {got:?} against {want:?}"
            );
        }
        venv.step(&actions).unwrap();
        state = out.state;
        export_state = next.to_kind(Kind::Float);
        for (e, s) in starts.iter_mut().enumerate() {
            let st = venv.last_step(e);
            *s = st.terminated || st.truncated;
            if *s {
                resets += 1;
                let _ = export_state.get(e as i64).zero_();
            }
        }
    }
    assert!(resets > 0, "{run}: no episode ended in {steps} steps");
}

#[test]
fn an_exported_policy_acts_as_the_policy_for_any_batch_and_across_resets() {
    let dir = tempdir("export");
    // A GRU with a one-layer encoder; a deeper encoder with separate actor and critic GRUs
    // (the export keeps the actor's half of the state); an MLP; a Categorical head.
    // Each runs until some episode has ended (cartpole-discrete's balance for longer).
    for (name, task, extra, steps) in [
        ("cartpole", "cartpole", &[][..], 120),
        (
            "humanoid",
            "humanoid",
            &["encoder_layers=[256,128]"][..],
            120,
        ),
        ("mlp", "cartpole", &["arch=mlp"][..], 120),
        ("discrete", "cartpole-discrete", &[][..], 600),
    ] {
        let (run, pt, onnx) = exported(&dir, name, task, extra);
        let a = env::task(task).unwrap().spec().act_dim;
        let module = CModule::load(&pt).unwrap();
        export_matches_policy(&run, steps, 0.0, |obs, state| {
            gruppo::export::run(&module, a, obs, state).unwrap()
        });
        let runner = OnnxRunner::new(&std::fs::read(&onnx).unwrap(), a).unwrap();
        // The discrete policy's index must be the same but at a near-tie of two logits.
        export_matches_policy(&run, steps, ONNX_TOLERANCE, |obs, state| {
            runner.run(obs, state).unwrap()
        });
        let ops = runner.ops();
        let (inputs, outputs) = runner.interface();
        let read = |p: String| std::fs::read_to_string(p).unwrap();
        let meta: ExportMeta = serde_json::from_str(&read(format!("{pt}.json"))).unwrap();
        let onnx_meta: ExportMeta = serde_json::from_str(&read(format!("{onnx}.json"))).unwrap();
        let formats = (meta.file_format, onnx_meta.file_format);
        assert_eq!(formats, (Format::Torchscript, Format::Onnx));
        assert_eq!(meta.max_action_difference, 0.0);
        assert!(onnx_meta.max_action_difference <= ONNX_TOLERANCE);
        assert_eq!(meta.task, task);
        assert_eq!(meta.checked_steps, 200);
        assert_eq!(meta.global_step, 128);
        match name {
            "cartpole" => {
                assert_eq!(inputs, ["obs", "state"]);
                assert_eq!(outputs, ["action", "next_state"]);
                assert_eq!((meta.obs_dim, meta.act_dim, meta.state_size), (4, 1, 64));
                assert_eq!(meta.action_ranges, vec![[-3.0, 3.0]]);
                assert_eq!(meta.actuators, vec!["slide".to_string()]);
                assert!((meta.control_dt_s - 0.04).abs() < 1e-12);
            }
            "humanoid" => {
                let sizes = (meta.obs_dim, meta.act_dim, meta.state_size);
                assert_eq!(sizes, (348, 17, 128));
                assert_eq!(meta.action_ranges, vec![[-0.4, 0.4]; 17]);
                let norm = ["Cast", "Sub", "Div", "Clip", "Cast"];
                let encoder = ["Gemm", "Elu", "Gemm", "Elu"];
                let gru = ["Unsqueeze", "Unsqueeze", "GRU", "Squeeze"];
                let head = ["Gemm", "Cast", "Max", "Min"];
                assert_eq!(ops, [&norm[..], &encoder, &gru, &head].concat());
            }
            "mlp" => {
                assert_eq!(meta.state_size, 0);
                assert!(!ops.contains(&"GRU"));
                assert_eq!((inputs, outputs), (vec!["obs"], vec!["action"]));
            }
            _ => {
                assert_eq!(ops[ops.len() - 2..], ["ArgMax", "Cast"]);
                assert_eq!(meta.discrete_ctrl, vec![-10.0, 10.0]);
                assert!(meta.action_ranges.is_empty());
            }
        }
    }
}

#[test]
fn export_keeps_existing_files_and_names_what_is_wrong() {
    let dir = tempdir("export-errors");
    let (run, pt, _) = exported(&dir, "run", "cartpole", &[]);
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
    // The metadata beside a new module's name is protected too.
    let other = format!("{run}.ts");
    std::fs::write(format!("{other}.json"), "{}").unwrap();
    one_line(&["export", "--run", &run, "-o", &other], "already exists");
    assert!(!Path::new(&other).exists());
    one_line(
        &["export", "--run", &run, "--format", "tflite"],
        "invalid value 'tflite' for '--format <FORMAT>'",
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
    // The default names are the checkpoint's, in the run, one per format.
    for format in ["torchscript", "onnx"] {
        let (code, _, err) = gruppo(&["export", "--run", &run, "--format", format]);
        assert_eq!(code, 0, "{err}");
    }
    for f in ["pt", "pt.json", "onnx", "onnx.json"] {
        let path = Path::new(&run).join(format!("policy-step_128.{f}"));
        assert!(path.is_file(), "{}", path.display());
    }
}
