//! The GRU cut at episode starts against the fused call, resets against a fresh state, and
//! the update's taped GRU against autograd.
use gruppo::config::{Activation, Arch, ConfigBuilder};
use gruppo::policy::{gaussian_log_prob, ActorCritic, Backprop, PolicySpec, StepRows};
use tch::{Kind, Tensor};

fn spec(shared: bool) -> PolicySpec {
    PolicySpec {
        obs_dim: 3,
        act_dim: 2,
        arch: Arch::Gru,
        encoder_layers: vec![8],
        hidden_size: 6,
        shared_trunk: shared,
        activation: Activation::Elu,
        init_log_std: -0.5,
        log_std_range: (-5.0, 2.0),
        discrete: 0,
    }
}

fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

#[test]
fn inner_reset_without_starts_equals_the_fused_call() {
    for shared in [true, false] {
        let p = ActorCritic::new(spec(shared), 0);
        let obs = Tensor::randn([7, 4, 3], (Kind::Float, tch::Device::Cpu));
        let h0 = Tensor::randn([1, 4, p.spec.state_size()], (Kind::Float, tch::Device::Cpu));
        let starts = Tensor::zeros([7, 4], (Kind::Float, tch::Device::Cpu));
        let fused = p.forward(&obs, &h0, &starts, false);
        let cut = p.forward(&obs, &h0, &starts, true);
        assert!(max_diff(&fused.mean, &cut.mean) < 1e-6);
        assert!(max_diff(&fused.value, &cut.value) < 1e-6);
        assert!(max_diff(&fused.state, &cut.state) < 1e-6);
    }
}

#[test]
fn reset_inside_a_chunk_equals_a_fresh_state() {
    for shared in [true, false] {
        let p = ActorCritic::new(spec(shared), 0);
        let (l, m, k) = (6, 3, 4); // an episode starts at t = k for env 1
        let obs = Tensor::randn([l, m, 3], (Kind::Float, tch::Device::Cpu));
        let h0 = Tensor::randn([1, m, p.spec.state_size()], (Kind::Float, tch::Device::Cpu));
        let starts = Tensor::zeros([l, m], (Kind::Float, tch::Device::Cpu));
        let _ = starts.get(k).get(1).fill_(1.0);
        let out = p.forward(&obs, &h0, &starts, true);
        // The tail of env 1 from t = k, run alone from a zero state.
        let tail = obs.narrow(0, k, l - k).narrow(1, 1, 1);
        let fresh = p.forward(
            &tail,
            &p.zero_state(1),
            &Tensor::zeros([l - k, 1], (Kind::Float, tch::Device::Cpu)),
            false,
        );
        let got = out.mean.narrow(0, k, l - k).narrow(1, 1, 1);
        assert!(max_diff(&got, &fresh.mean) < 1e-6, "shared={shared}");
        let got_v = out.value.narrow(0, k, l - k).narrow(1, 1, 1);
        assert!(max_diff(&got_v, &fresh.value) < 1e-6);
        // Env 0 had no reset: its outputs match the fused run.
        let fused = p.forward(
            &obs,
            &h0,
            &Tensor::zeros([l, m], (Kind::Float, tch::Device::Cpu)),
            false,
        );
        assert!(max_diff(&out.mean.narrow(1, 0, 1), &fused.mean.narrow(1, 0, 1)) < 1e-6);
        // And the reset really changed env 1 (the test can fail).
        assert!(max_diff(&got, &fused.mean.narrow(0, k, l - k).narrow(1, 1, 1)) > 1e-4);
    }
}

#[test]
fn resets_at_several_steps_equal_each_piece_run_alone() {
    // Chunk 0 starts an episode at t = 2, chunk 2 at t = 2 and t = 4, chunk 1 never: the
    // sequence is cut at 2 and 4, and every chunk's piece must equal a fresh run of it.
    let (l, m) = (7i64, 3i64);
    let p = ActorCritic::new(spec(false), 4);
    let obs = Tensor::randn([l, m, 3], (Kind::Float, tch::Device::Cpu));
    let h0 = Tensor::randn([1, m, p.spec.state_size()], (Kind::Float, tch::Device::Cpu));
    let starts = Tensor::zeros([l, m], (Kind::Float, tch::Device::Cpu));
    for (t, c) in [(2, 0), (2, 2), (4, 2)] {
        let _ = starts.get(t).get(c).fill_(1.0);
    }
    let out = p.forward(&obs, &h0, &starts, true);
    let pieces = [
        (0, 0, 2),
        (0, 2, 7),
        (1, 0, 7),
        (2, 0, 2),
        (2, 2, 4),
        (2, 4, 7),
    ];
    for (c, from, to) in pieces {
        let state = if from == 0 {
            h0.narrow(1, c, 1)
        } else {
            p.zero_state(1)
        };
        let alone = p.forward(
            &obs.narrow(0, from, to - from).narrow(1, c, 1),
            &state,
            &Tensor::zeros([to - from, 1], (Kind::Float, tch::Device::Cpu)),
            false,
        );
        let got = out.mean.narrow(0, from, to - from).narrow(1, c, 1);
        assert!(max_diff(&got, &alone.mean) < 1e-6, "chunk {c} {from}..{to}");
        let got_v = out.value.narrow(0, from, to - from).narrow(1, c, 1);
        assert!(
            max_diff(&got_v, &alone.value) < 1e-6,
            "chunk {c} {from}..{to}"
        );
        if to == l {
            assert!(max_diff(&out.state.narrow(1, c, 1), &alone.state) < 1e-6);
        }
    }
}

#[test]
fn start_flag_at_step_zero_ignores_the_incoming_state() {
    let p = ActorCritic::new(spec(true), 2);
    let obs = Tensor::randn([3, 2, 3], (Kind::Float, tch::Device::Cpu));
    let h0 = Tensor::randn([1, 2, 6], (Kind::Float, tch::Device::Cpu));
    let mut starts = Tensor::zeros([3, 2], (Kind::Float, tch::Device::Cpu));
    let _ = starts.get(0).fill_(1.0);
    let a = p.forward(&obs, &h0, &starts, false);
    let b = p.forward(&obs, &p.zero_state(2), &starts, false);
    assert!(max_diff(&a.mean, &b.mean) < 1e-7);
    starts = starts.zeros_like();
    let c = p.forward(&obs, &h0, &starts, false);
    assert!(max_diff(&a.mean, &c.mean) > 1e-5);
}

#[test]
fn rust_log_prob_matches_tensor_log_prob() {
    let p = ActorCritic::new(spec(true), 2);
    let mean = Tensor::from_slice(&[0.3f32, -1.0]).view([1, 2]);
    let act = Tensor::from_slice(&[0.1f32, 0.5]).view([1, 2]);
    let want = p.log_prob(&mean, &act).double_value(&[0]);
    let ls = vec![-0.5f32, -0.5];
    let got = gaussian_log_prob(&[0.3, -1.0], &ls, &[0.1, 0.5]);
    // By hand: Σ −½((a−μ)/σ)² − log σ − ½ log 2π with σ = e^−0.5.
    let s = (-0.5f64).exp();
    let by_hand: f64 = [(0.1 - 0.3f64), (0.5 + 1.0)]
        .iter()
        .map(|d| -0.5 * (d / s).powi(2) + 0.5 - 0.5 * (2.0 * std::f64::consts::PI).ln())
        .sum();
    assert!((want - by_hand).abs() < 1e-5, "{want} vs {by_hand}");
    assert!((got as f64 - by_hand).abs() < 1e-5);
}

#[test]
fn categorical_head_log_prob_and_entropy() {
    let mut s = spec(true);
    s.discrete = 3;
    let p = ActorCritic::new(s, 0);
    assert_eq!(p.spec.head_dim(), 3);
    // logits [0, ln 2, ln 5]: probabilities 1/8, 2/8, 5/8.
    let logits = Tensor::from_slice(&[0.0f32, 2f32.ln(), 5f32.ln()]).view([1, 3]);
    let act = Tensor::from_slice(&[2.0f32]).view([1, 1]);
    let lp = p.log_prob(&logits, &act).double_value(&[0]);
    assert!((lp - (5.0f64 / 8.0).ln()).abs() < 1e-6, "{lp}");
    let rust = gruppo::policy::log_softmax(&[0.0, 2f32.ln(), 5f32.ln()]);
    assert!((rust[2] as f64 - lp).abs() < 1e-6);
    // Uniform logits have the largest entropy, ln 3.
    let h = p
        .entropy(&Tensor::zeros([4, 3], (Kind::Float, tch::Device::Cpu)))
        .double_value(&[]);
    assert!((h - 3f64.ln()).abs() < 1e-6, "{h}");
    assert_eq!(gruppo::policy::argmax(&[0.1, 0.7, 0.2]), 1);
}

/// A `run_both` for `infer_split` that runs both halves on this thread.
fn both_here(a: &(dyn Fn() + Sync), b: &(dyn Fn() + Sync)) -> Result<(), ()> {
    a();
    b();
    Ok(())
}

#[test]
fn split_inference_on_two_threads_equals_one_thread_to_the_bit() {
    let _guard = tch::no_grad_guard();
    for shared in [true, false] {
        let p = ActorCritic::new(spec(shared), 3);
        let obs = Tensor::randn([1, 5, 3], (Kind::Float, tch::Device::Cpu));
        let h0 = Tensor::randn([1, 5, p.spec.state_size()], (Kind::Float, tch::Device::Cpu));
        let starts = Tensor::from_slice(&[0f32, 1.0, 0.0, 0.0, 1.0]).view([1, 5]);
        let steps = p.step_weights();
        assert!(steps.is_some(), "a CPU f32 policy has step weights");
        for w in [None, steps.as_ref()] {
            // Without step weights, this is `forward` itself.
            let whole = match w {
                None => p.forward(&obs, &h0, &starts, false),
                Some(_) => p
                    .infer_split(w, &obs, &h0, &starts, both_here)
                    .expect("run_both"),
            };
            let mut ran_on = Vec::new();
            let split = p
                .infer_split(w, &obs, &h0, &starts, |a, b| {
                    std::thread::scope(|s| {
                        let other = s.spawn(|| {
                            b();
                            std::thread::current().id()
                        });
                        a();
                        ran_on.push(other.join().expect("job b"));
                    });
                    Ok::<(), ()>(())
                })
                .expect("run_both");
            // Only the separate critic is split off to another thread.
            assert_eq!(ran_on.len(), usize::from(!shared));
            for (x, y) in [
                (&whole.mean, &split.mean),
                (&whole.value, &split.value),
                (&whole.state, &split.state),
            ] {
                assert_eq!(x.size(), y.size());
                assert!(x.equal(y), "shared = {shared}: {x:?} vs {y:?}");
            }
        }
    }
}

#[test]
fn inference_on_rows_equals_the_tensor_path_to_the_bit() {
    let _guard = tch::no_grad_guard();
    let bits = |t: &Tensor| {
        Vec::<f32>::try_from(t.reshape([-1]))
            .expect("f32")
            .iter()
            .map(|x| x.to_bits())
            .collect::<Vec<_>>()
    };
    let bits_of = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for shared in [true, false] {
        let p = ActorCritic::new(spec(shared), 5);
        let m = 5;
        let obs = Tensor::randn([1, m, 3], (Kind::Float, tch::Device::Cpu));
        let h0 = Tensor::randn([1, m, p.spec.state_size()], (Kind::Float, tch::Device::Cpu)) * 3.0;
        let starts = [false, true, false, false, true];
        let starts_t = Tensor::from_slice(&starts.map(|s| s as u8 as f32)).view([1, m]);
        let steps = p.step_weights();
        for w in [None, steps.as_ref()] {
            let want = p
                .infer_split(w, &obs, &h0, &starts_t, both_here)
                .expect("run_both");
            let (obs_rows, state_rows) = (
                Vec::<f32>::try_from(obs.reshape([-1])).unwrap(),
                Vec::<f32>::try_from(h0.reshape([-1])).unwrap(),
            );
            let (mut mean, mut value) = (vec![0f32; m as usize * 2], vec![0f32; m as usize]);
            let mut state = vec![0f32; state_rows.len()];
            let out = StepRows {
                mean: &mut mean,
                value: &mut value,
                state: &mut state,
            };
            p.infer_rows(w, &obs_rows, &starts, &state_rows, out, |a, b| {
                std::thread::scope(|s| {
                    s.spawn(b);
                    a();
                });
                Ok::<(), ()>(())
            })
            .expect("run_both");
            let case = format!("shared = {shared}, step weights = {}", w.is_some());
            assert_eq!(bits(&want.mean), bits_of(&mean), "{case}: means");
            assert_eq!(bits(&want.value), bits_of(&value), "{case}: values");
            assert_eq!(bits(&want.state), bits_of(&state), "{case}: states");
        }
    }
}

#[test]
fn step_weights_compute_the_forward_step() {
    let _guard = tch::no_grad_guard();
    let cpu = (Kind::Float, tch::Device::Cpu);
    let sizes = [(3, vec![8], 6, 2), (348, vec![256, 128], 128, 17)];
    for (arch, act, shared) in [
        (Arch::Gru, Activation::Elu, false),
        (Arch::Gru, Activation::Tanh, true),
        (Arch::Mlp, Activation::Elu, false),
    ] {
        for (obs_dim, layers, hidden, act_dim) in &sizes {
            let p = ActorCritic::new(
                PolicySpec {
                    obs_dim: *obs_dim,
                    act_dim: *act_dim,
                    arch,
                    encoder_layers: layers.clone(),
                    hidden_size: *hidden,
                    shared_trunk: shared,
                    activation: act,
                    ..spec(shared)
                },
                5,
            );
            let w = p.step_weights().expect("CPU f32 weights");
            for m in [1i64, 5, 16] {
                let obs = Tensor::randn([1, m, *obs_dim], cpu);
                let h0 = Tensor::randn([1, m, p.spec.state_size()], cpu);
                let starts = Tensor::zeros([1, m], cpu);
                let _ = starts.get(0).get(m - 1).fill_(1.0);
                let want = p.forward(&obs, &h0, &starts, false);
                let got = p
                    .infer_split(Some(&w), &obs, &h0, &starts, both_here)
                    .expect("run_both");
                for (x, y) in [
                    (&want.mean, &got.mean),
                    (&want.value, &got.value),
                    (&want.state, &got.state),
                ] {
                    assert_eq!(x.size(), y.size(), "{arch:?} {obs_dim} m={m}");
                    if x.numel() == 0 {
                        continue;
                    }
                    let d = max_diff(x, y);
                    assert!(d < 1e-5, "{arch:?} {act:?} obs {obs_dim} m={m}: {d}");
                }
            }
            // A copy of the weights as they were: it does not follow a change.
            let _ = p.named_params()[0].1.detach().g_add_scalar_(1.0);
            let obs = Tensor::randn([1, 16, *obs_dim], cpu);
            let h0 = Tensor::randn([1, 16, p.spec.state_size()], cpu);
            let starts = Tensor::zeros([1, 16], cpu);
            let now = p.forward(&obs, &h0, &starts, false);
            let stale = p
                .infer_split(Some(&w), &obs, &h0, &starts, both_here)
                .expect("run_both");
            let fresh = p.step_weights().expect("CPU f32 weights");
            let again = p
                .infer_split(Some(&fresh), &obs, &h0, &starts, both_here)
                .expect("run_both");
            let moved = max_diff(&now.mean, &stale.mean) + max_diff(&now.value, &stale.value);
            assert!(moved > 1e-4, "{arch:?}: the stale copy moved by {moved}");
            assert!(max_diff(&now.mean, &again.mean) < 1e-5);
            assert!(max_diff(&now.value, &again.value) < 1e-5);
        }
    }
}

/// Every parameter's gradient, cloned, in `named_params` order; then zeroed.
fn take_grads(p: &ActorCritic) -> Vec<(String, Tensor)> {
    p.named_params()
        .into_iter()
        .map(|(name, t)| {
            let mut g = t.grad();
            if !g.defined() {
                return (name, t.zeros_like());
            }
            let copy = g.copy();
            let _ = g.zero_();
            (name, copy)
        })
        .collect()
}

#[test]
fn taped_gru_matches_autograd_in_outputs_and_every_gradient() {
    let cpu = (Kind::Float, tch::Device::Cpu);
    // The last case has the cartpole config's sizes and sequence length.
    for (shared, hidden, l) in [(true, 6, 9), (false, 6, 9), (false, 32, 9), (true, 64, 32)] {
        let mut s = spec(shared);
        s.hidden_size = hidden;
        let p = ActorCritic::new(s, 5);
        let m = 5i64;
        tch::manual_seed(11);
        let obs = Tensor::randn([l, m, 3], cpu);
        let h0 = Tensor::randn([1, m, p.spec.state_size()], cpu);
        let starts = Tensor::zeros([l, m], cpu);
        // Starts at t = 0 and inside chunks, two in one chunk, one chunk with none.
        for (t, c) in [(0, 1), (3, 0), (3, 2), (5, 2), (8, 4), (1, 3)] {
            let _ = starts.get(t).get(c).fill_(1.0);
        }
        let w_mean = Tensor::randn([l, m, 2], cpu);
        let w_value = Tensor::randn([l, m], cpu);
        let loss = |out: &gruppo::policy::PolicyOut| {
            (&out.mean * &w_mean).sum(Kind::Float)
                + (&out.value * &w_value).sum(Kind::Float)
                + p.log_std().sum(Kind::Float)
        };
        let _ = take_grads(&p);
        let reference = p.forward(&obs, &h0, &starts, true);
        loss(&reference).backward();
        let want = take_grads(&p);
        let mut bp = Backprop::default();
        let taped = p.forward_taped(&obs, &h0, &starts, true, &mut bp);
        bp.backward(&loss(&taped));
        let got = take_grads(&p);
        for (a, b) in [
            (&reference.mean, &taped.mean),
            (&reference.value, &taped.value),
            (&reference.state, &taped.state),
        ] {
            assert!(max_diff(a, b) < 1e-6, "shared {shared} hidden {hidden}");
        }
        let mut gru_grads = 0;
        for ((name, w), (_, g)) in want.iter().zip(&got) {
            let scale = w.abs().max().double_value(&[]).max(1e-3);
            let err = max_diff(w, g) / scale;
            assert!(err < 1e-5, "{name}: relative error {err} (shared {shared})");
            gru_grads += usize::from(name.contains(".gru.") && scale > 1e-3);
        }
        // The GRU's own weights got gradients (with separate trunks, both GRUs).
        assert_eq!(gru_grads, if shared { 4 } else { 8 }, "hidden {hidden}");
    }
}

#[test]
fn param_count_is_the_networks_own() {
    let count = |s: &PolicySpec| -> u64 {
        let net = ActorCritic::new(s.clone(), 0);
        net.named_params()
            .iter()
            .map(|(_, t)| t.numel() as u64)
            .sum()
    };
    let humanoid = ConfigBuilder::for_task("humanoid")
        .unwrap()
        .build("t")
        .unwrap();
    let mut specs = vec![
        spec(false),
        spec(true),
        PolicySpec::from_config(&humanoid, 348, 17),
    ];
    let mut mlp = spec(false);
    mlp.arch = Arch::Mlp;
    mlp.encoder_layers = vec![16, 4];
    specs.push(mlp);
    let mut discrete = spec(true);
    discrete.discrete = 9;
    discrete.encoder_layers = vec![];
    specs.push(discrete);
    for s in &specs {
        assert_eq!(s.param_count(), count(s), "{s:?}");
    }
    let mut huge = spec(false);
    huge.hidden_size = i64::MAX;
    assert_eq!(huge.param_count(), u64::MAX, "saturates");
    assert_eq!(huge.saved_floats_per_sample(), u64::MAX, "saturates");
    assert_eq!(huge.state_size(), i64::MAX, "saturates");
}
