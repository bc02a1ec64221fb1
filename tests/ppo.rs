//! The PPO clipped surrogate: no gradient flows from samples outside the trust region; and
//! the critic halves of an update may run on another thread without changing it.
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use gruppo::config::ConfigBuilder;
use gruppo::crew::Offer;
use gruppo::dist::Single;
use gruppo::policy::{ActorCritic, PolicySpec};
use gruppo::ppo::{explained_variance, ppo_loss, LossCoefs, LossInputs, LossTerms, Ppo};
use gruppo::rollout::Rollout;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::Tensor;

const COEFS: LossCoefs = LossCoefs {
    clip_eps: 0.2,
    clip_value: 0.0,
    vf_coef: 0.0,
    ent_coef: 0.0,
};

/// Gradient of the policy loss w.r.t. the new log-probs.
fn grad(new_lp: &[f32], old_lp: &[f32], adv: &[f32]) -> Vec<f64> {
    weighted_grad(new_lp, old_lp, adv, None)
}

/// [`grad`] with importance weights for the decoupled objective.
fn weighted_grad(new_lp: &[f32], old_lp: &[f32], adv: &[f32], w: Option<&[f32]>) -> Vec<f64> {
    let new = Tensor::from_slice(new_lp).set_requires_grad(true);
    let t = policy_terms(&new, old_lp, adv, w, COEFS);
    t.policy_loss.backward();
    let g = new.grad();
    (0..new_lp.len() as i64)
        .map(|i| g.double_value(&[i]))
        .collect()
}

/// The loss terms for new log-probs `new` against `old_lp`, with no entropy part; `values`
/// are the new and old values and the returns (all zero when `None`).
fn policy_terms_with(
    new: &Tensor,
    old_lp: &[f32],
    adv: &[f32],
    values: Option<[&[f32]; 3]>,
    w: Option<&[f32]>,
    coefs: LossCoefs,
) -> LossTerms {
    let w = w.map(Tensor::from_slice);
    let old = Tensor::from_slice(old_lp);
    let a = Tensor::from_slice(adv);
    let zeros = vec![0f32; old_lp.len()];
    let [new_v, old_v, ret] = values
        .unwrap_or([&zeros, &zeros, &zeros])
        .map(Tensor::from_slice);
    let ent = Tensor::from(0f32);
    ppo_loss(
        &LossInputs {
            new_log_prob: new,
            old_log_prob: &old,
            advantages: &a,
            new_values: &new_v,
            old_values: &old_v,
            returns: &ret,
            entropy: &ent,
            advantage_norm: None,
            behaviour_weights: w.as_ref(),
        },
        coefs,
    )
}

/// [`policy_terms_with`] with zero values.
fn policy_terms(
    new: &Tensor,
    old_lp: &[f32],
    adv: &[f32],
    w: Option<&[f32]>,
    coefs: LossCoefs,
) -> LossTerms {
    policy_terms_with(new, old_lp, adv, None, w, coefs)
}

// Six samples: ratios e^{0.5} ≈ 1.65 (above 1 + ε) and e^{-0.5} ≈ 0.61 (below 1 − ε), for
// both signs of advantage, plus two at ratio 1. The advantages have mean 0 and unbiased std
// √(6/5), so they normalize to ±0.913.
const NEW: [f32; 6] = [0.5, 0.5, -0.5, -0.5, 0.0, 0.0];
const OLD: [f32; 6] = [0.0; 6];
const ADV: [f32; 6] = [1.0, -1.0, -1.0, 1.0, 1.0, -1.0];

#[test]
fn clip_zeroes_gradient_outside_the_trust_region() {
    let g = grad(&NEW, &OLD, &ADV);
    // Clipped: ratio > 1+ε with A > 0, and ratio < 1−ε with A < 0 → no gradient.
    assert_eq!(g[0], 0.0);
    assert_eq!(g[2], 0.0);
    // Not clipped (the min picks the unclipped term): gradient −A·r/N is non-zero.
    assert!(g[1] > 0.0);
    assert!(g[3] < 0.0);
    // Inside the region (ratio 1): full gradient −A/N, with A normalized.
    let a4 = 1.0 / (6.0f64 / 5.0).sqrt();
    assert!((g[4] + a4 / 6.0).abs() < 1e-5, "{} vs {}", g[4], -a4 / 6.0);
}

#[test]
fn explained_variance_hand_cases() {
    assert!((explained_variance(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]) - 1.0).abs() < 1e-12);
    // A constant prediction explains nothing.
    assert!(explained_variance(&[2.0, 2.0, 2.0], &[1.0, 2.0, 3.0]).abs() < 1e-12);
}

#[test]
fn behaviour_weights_scale_each_sample_after_the_clip() {
    // Weight 2 doubles a sample's gradient, weight 0 removes it, and the clipped samples
    // stay at 0 whatever their weight.
    let plain = grad(&NEW, &OLD, &ADV);
    let w = [3.0f32, 2.0, 3.0, 0.0, 2.0, 1.0];
    let g = weighted_grad(&NEW, &OLD, &ADV, Some(&w));
    assert_eq!((g[0], g[2], g[3]), (0.0, 0.0, 0.0));
    for i in [1, 4, 5] {
        let want = plain[i] * w[i] as f64;
        assert!((g[i] - want).abs() < 1e-7, "sample {i}: {} vs {want}", g[i]);
    }
    // Unit weights are the plain objective, bitwise.
    assert_eq!(weighted_grad(&NEW, &OLD, &ADV, Some(&[1.0; 6])), plain);
}

/// A rollout of random numbers for `policy`, with episode starts inside some chunks.
fn random_rollout(policy: &ActorCritic, steps: usize, envs: usize) -> Rollout {
    let s = &policy.spec;
    let mut r = Rollout::new(
        steps,
        envs,
        s.obs_dim as usize,
        s.act_dim as usize,
        s.state_size() as usize,
    );
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut fill = |v: &mut Vec<f32>| v.iter_mut().for_each(|x| *x = rng.random_range(-1.0..1.0));
    fill(&mut r.obs);
    fill(&mut r.actions);
    fill(&mut r.advantages);
    fill(&mut r.returns);
    fill(&mut r.values);
    r.log_probs.iter_mut().for_each(|x| *x = -20.0);
    for (i, s) in r.starts.iter_mut().enumerate() {
        *s = i % 13 == 0;
    }
    r
}

#[test]
fn a_volunteer_running_critic_halves_leaves_the_update_unchanged() {
    let cfg = ConfigBuilder::for_task("humanoid")
        .unwrap()
        .set("num_envs=4")
        .unwrap()
        .set("n_steps=32")
        .unwrap()
        .set("seq_len=8")
        .unwrap()
        .set("minibatches=2")
        .unwrap()
        .set("epochs=2")
        .unwrap()
        .build("test")
        .unwrap();
    let task = gruppo::env::task("humanoid").unwrap();
    let spec = PolicySpec::for_task(&cfg, task.spec());
    let run = |volunteer: bool| {
        let policy = ActorCritic::new(spec.clone(), 5);
        assert!(policy.critic_is_separate());
        let rollout = random_rollout(&policy, cfg.n_steps, cfg.num_envs);
        let mut ppo = Ppo::new(&policy, &cfg);
        let offer = Arc::new(Offer::default());
        ppo.set_helper(offer.clone());
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let done = AtomicBool::new(false);
        let stats = std::thread::scope(|s| {
            if volunteer {
                s.spawn(|| offer.volunteer(|| done.load(Ordering::Acquire)));
            }
            let stats = ppo
                .update(&policy, &rollout, &cfg, 0.0, &mut rng, &Single)
                .unwrap();
            done.store(true, Ordering::Release);
            stats
        });
        (stats, policy, offer.volunteered())
    };
    let (alone, p, none) = run(false);
    assert_eq!(none, 0);
    // The volunteer may not get a core in time on a busy machine; try until it has helped.
    let mut helped_runs = 0;
    for _ in 0..20 {
        let (helped, q, jobs) = run(true);
        assert_eq!(alone, helped);
        for ((n, a), (_, b)) in p.named_params().iter().zip(q.named_params()) {
            assert!(
                a.equal(&b),
                "parameter {n} differs after {jobs} volunteered halves"
            );
        }
        if jobs > 0 {
            helped_runs += 1;
            break;
        }
    }
    assert_eq!(helped_runs, 1, "the volunteer never took a critic half");
}

#[test]
fn a_clip_range_past_f32_means_no_clipping_as_infinity_does() {
    // libtorch refused a finite clamp bound it cannot hold in f32, and tch panicked.
    let loss = |clip_eps: f64| {
        let t = policy_terms(
            &Tensor::from_slice(&NEW),
            &OLD,
            &ADV,
            None,
            LossCoefs { clip_eps, ..COEFS },
        );
        (
            t.policy_loss.double_value(&[]),
            t.clip_frac.double_value(&[]),
        )
    };
    let unclipped = loss(f64::INFINITY);
    assert_eq!(loss(1e308), unclipped);
    assert_eq!(unclipped.1, 0.0);
    assert_ne!(
        loss(COEFS.clip_eps).0,
        unclipped.0,
        "the default clips these ratios"
    );
    // The value clip the same way: new values ±0.5 from old ones of 0, returns at 1.
    let value_loss = |clip_value: f64| {
        let values = [&[0.5f32, -0.5][..], &[0.0, 0.0], &[1.0, 1.0]];
        let lp = Tensor::from_slice(&[0f32, 0.0]);
        let coefs = LossCoefs {
            clip_value,
            ..COEFS
        };
        let t = policy_terms_with(&lp, &[0.0, 0.0], &[1.0, -1.0], Some(values), None, coefs);
        t.value_loss.double_value(&[])
    };
    // Unclipped: 0.5 · mean(0.25, 2.25) = 0.625.
    assert_eq!(value_loss(1e308), 0.625);
    assert_eq!(value_loss(f64::INFINITY), 0.625);
    assert!(
        value_loss(0.1) > 0.625,
        "a tight clip keeps the larger error"
    );
}
