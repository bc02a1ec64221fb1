//! The PPO clipped surrogate: no gradient flows from samples outside the trust region.
use gruppo::ppo::{explained_variance, ppo_loss, LossCoefs, LossInputs};
use tch::{Kind, Tensor};

const COEFS: LossCoefs = LossCoefs {
    clip_eps: 0.2,
    clip_value: 0.0,
    vf_coef: 0.0,
    ent_coef: 0.0,
};

/// Gradient of the policy loss w.r.t. the new log-probs.
fn grad(new_lp: &[f32], old_lp: &[f32], adv: &[f32]) -> Vec<f64> {
    let new = Tensor::from_slice(new_lp).set_requires_grad(true);
    let old = Tensor::from_slice(old_lp);
    let a = Tensor::from_slice(adv);
    let z = Tensor::zeros([new_lp.len() as i64], (Kind::Float, tch::Device::Cpu));
    let ent = Tensor::from(0f32);
    let t = ppo_loss(
        &LossInputs {
            new_log_prob: &new,
            old_log_prob: &old,
            advantages: &a,
            new_values: &z,
            old_values: &z,
            returns: &z,
            entropy: &ent,
            advantage_norm: None,
        },
        COEFS,
    );
    t.policy_loss.backward();
    let g = new.grad();
    (0..new_lp.len() as i64)
        .map(|i| g.double_value(&[i]))
        .collect()
}

#[test]
fn clip_zeroes_gradient_outside_the_trust_region() {
    // Ratios e^{0.5} ≈ 1.65 (above 1 + ε) and e^{-0.5} ≈ 0.61 (below 1 − ε), for both signs of
    // advantage, plus two samples at ratio 1. The advantages have mean 0 and unbiased std
    // √(6/5), so they normalize to ±0.913.
    let new = [0.5f32, 0.5, -0.5, -0.5, 0.0, 0.0];
    let old = [0.0f32; 6];
    let adv = [1.0f32, -1.0, -1.0, 1.0, 1.0, -1.0];
    let g = grad(&new, &old, &adv);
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
