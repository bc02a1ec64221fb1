//! GAE against hand-computed numbers, with a termination and a truncation in one rollout.
use gruppo::rollout::{gae, GaeInput};

fn close(a: &[f32], b: &[f64]) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((*x as f64 - y).abs() < 1e-5, "index {i}: {x} vs {y}");
    }
}

#[test]
fn gae_separates_termination_and_truncation() {
    // One env, T = 4, γ = 0.9, λ = 0.5.
    //   t=0: r=1, V=0.5, continues
    //   t=1: r=2, V=1.0, terminated            → no bootstrap
    //   t=2: r=3, V=2.0, truncated, V(final)=4 → bootstrap from the final observation
    //   t=3: r=1, V=1.5, continues, V(s_4)=2.0 → bootstrap from last_values
    let input = GaeInput {
        steps: 4,
        envs: 1,
        rewards: &[1.0, 2.0, 3.0, 1.0],
        values: &[0.5, 1.0, 2.0, 1.5],
        terminated: &[false, true, false, false],
        truncated: &[false, false, true, false],
        final_values: &[0.0, 0.0, 4.0, 0.0],
        last_values: &[2.0],
        gamma: 0.9,
        lambda: 0.5,
    };
    let (adv, ret) = gae(&input);
    // t=3: δ = 1 + 0.9·2.0 − 1.5 = 1.3;                 A = 1.3
    // t=2: δ = 3 + 0.9·4.0 − 2.0 = 4.6; cut (truncated)  A = 4.6
    // t=1: δ = 2 + 0 − 1.0 = 1.0;       cut (terminated) A = 1.0
    // t=0: δ = 1 + 0.9·1.0 − 0.5 = 1.4; A = 1.4 + 0.45·1.0 = 1.85
    close(&adv, &[1.85, 1.0, 4.6, 1.3]);
    close(&ret, &[2.35, 2.0, 6.6, 2.8]);
}

#[test]
fn gae_is_per_env_with_time_major_layout() {
    // Two envs, T = 2, γ = 1, λ = 1: A_t is the sum of future rewards plus V_T minus V_t.
    let input = GaeInput {
        steps: 2,
        envs: 2,
        // [t0e0, t0e1, t1e0, t1e1]
        rewards: &[1.0, 10.0, 2.0, 20.0],
        values: &[0.0, 0.0, 0.0, 0.0],
        terminated: &[false, false, false, true],
        truncated: &[false; 4],
        final_values: &[0.0; 4],
        last_values: &[5.0, 100.0],
        gamma: 1.0,
        lambda: 1.0,
    };
    let (adv, _) = gae(&input);
    // env 0: A1 = 2 + 5 = 7, A0 = 1 + 7 = 8; env 1 terminates at t=1: A1 = 20, A0 = 30.
    close(&adv, &[8.0, 30.0, 7.0, 20.0]);
}
