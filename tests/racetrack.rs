//! The race-track car on scripted action sequences: reaching the finish, leaving the track and
//! running out of time, with the report's rewards (+100, −100, −1 per step otherwise).
use gruppo::env::{self, Env, Track};

/// Action indices: 3·i + j is Δv = (i − 1)·0.25 and Δθ = (j − 1)·15°.
const KEEP: f32 = 4.0;
const FASTER: f32 = 7.0;
const LEFT: f32 = 5.0;

fn racetrack(task: &str, track: Track) -> Env {
    let params = env::TaskParams {
        reset_noise_scale: 0.0,
        track,
        ..Default::default()
    };
    let t = env::task_with(task, params).unwrap();
    let m = env::default_model(t.as_ref()).unwrap();
    Env::new(t, &m).unwrap()
}

/// Steps until the episode ends; returns the rewards and the last step's outcome.
fn drive(e: &mut Env, mut action: impl FnMut(usize) -> Vec<f32>) -> (Vec<f64>, bool, bool) {
    let mut rewards = Vec::new();
    for k in 0.. {
        let t = e.step(&action(k)).unwrap();
        rewards.push(t.reward);
        if t.terminated || t.truncated {
            return (rewards, t.terminated, t.truncated);
        }
    }
    unreachable!()
}

#[test]
fn full_throttle_on_the_straight_track_reaches_the_finish() {
    let mut e = racetrack("racetrack", Track::Straight);
    let obs = e.reset(Some(0));
    // Centred and heading along the track: the side rays see the walls 1 unit away (less
    // their 0.03 half-thickness), the forward ray nothing within its 4-unit range.
    assert!(
        (obs[0] - 0.97 / 4.0).abs() < 1e-4 && (obs[6] - 0.97 / 4.0).abs() < 1e-4,
        "{obs:?}"
    );
    assert_eq!(obs[3], 1.0);
    assert_eq!(
        (obs[7], obs[8]),
        (0.0, 0.0),
        "speed and steering start at 0"
    );
    let (rewards, terminated, truncated) = drive(&mut e, |_| vec![FASTER]);
    assert!(terminated && !truncated);
    assert_eq!(*rewards.last().unwrap(), 100.0);
    assert!(rewards[..rewards.len() - 1].iter().all(|&r| r == -1.0));
    // 12 units at 0.25 per step once at full speed (0.0625 + 0.125 + 0.1875 on the way).
    assert_eq!(rewards.len(), 50);
    assert_eq!(e.info("finished"), Some(1.0));
    assert!(e.sim().qpos()[0] >= 12.0);
}

#[test]
fn steering_off_the_track_ends_with_minus_100() {
    for track in [Track::Straight, Track::Sine, Track::Diagonal, Track::Wavy] {
        let mut e = racetrack("racetrack", track);
        e.reset(Some(0));
        let (rewards, terminated, _) = drive(&mut e, |k| vec![if k < 4 { FASTER } else { LEFT }]);
        assert!(terminated, "{track:?}");
        assert_eq!(*rewards.last().unwrap(), -100.0, "{track:?}");
        assert_eq!(e.info("finished"), Some(0.0));
        // Steering is capped at 45° from the track direction.
        let obs = e.reset(Some(0));
        assert_eq!(obs[8], 0.0);
        for _ in 0..5 {
            e.step(&[LEFT]).unwrap();
        }
        let t = e.step(&[LEFT]).unwrap();
        assert!((t.obs[8] - 1.0).abs() < 1e-6, "{track:?}: {}", t.obs[8]);
    }
}

#[test]
fn standing_still_times_out_after_200_steps() {
    let mut e = racetrack("racetrack", Track::Sine);
    e.reset(Some(0));
    let (rewards, terminated, truncated) = drive(&mut e, |_| vec![KEEP]);
    assert!(truncated && !terminated);
    assert_eq!(rewards.len(), 200);
    assert_eq!(rewards.iter().sum::<f64>(), -200.0);
    assert!(e.step(&[9.0]).is_err(), "nine actions: 0..=8");
}

#[test]
fn continuous_variant_drives_the_same_car() {
    let mut e = racetrack("racetrack-continuous", Track::Straight);
    e.reset(Some(0));
    // Throttle beyond 1 is clipped to one discrete speed step.
    let (rewards, terminated, _) = drive(&mut e, |_| vec![3.0, 0.0]);
    assert!(terminated);
    assert_eq!(rewards.len(), 50);
    assert_eq!(*rewards.last().unwrap(), 100.0);
}

#[test]
fn eval_reports_success_rate_for_racetrack_only() {
    let t = env::task("racetrack").unwrap();
    let m = env::default_model(t.as_ref()).unwrap();
    let actor = gruppo::eval::Actor::Baseline(gruppo::eval::Baseline::Random);
    let r = gruppo::eval::evaluate(t, &m, &actor, 5, 0).unwrap();
    assert_eq!(r.success_rate, Some(0.0));
    let t = env::task("cartpole").unwrap();
    let m = env::default_model(t.as_ref()).unwrap();
    assert_eq!(
        gruppo::eval::evaluate(t, &m, &actor, 2, 0)
            .unwrap()
            .success_rate,
        None
    );
}
