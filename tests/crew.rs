//! The env worker crew: every index once, panics reported, no hang.
use std::sync::atomic::{AtomicUsize, Ordering};

use gruppo::crew::Crew;

#[test]
fn every_index_runs_exactly_once_per_job() {
    for members in [1, 2, 3, 5] {
        let mut crew = Crew::new(members, "test-crew").unwrap();
        assert_eq!(crew.members(), members);
        for n in [0, 1, 2, 3, 7, 16, 101] {
            let counts: Vec<AtomicUsize> = (0..n).map(|_| AtomicUsize::new(0)).collect();
            for _ in 0..20 {
                crew.run(n, &|i| {
                    counts[i].fetch_add(1, Ordering::Relaxed);
                })
                .unwrap();
            }
            assert!(
                counts.iter().all(|c| c.load(Ordering::Relaxed) == 20),
                "{members} members, n {n}"
            );
        }
    }
}

#[test]
fn a_panicking_helper_is_an_error_and_the_crew_goes_on() {
    let mut crew = Crew::new(2, "test-crew").unwrap();
    let main = std::thread::current().id();
    // The caller's calls last until the helper has claimed an index of its own (at most
    // 10 s), so the caller cannot finish its share and take the helper's too. A fixed 2 ms
    // per call let it do that whenever a busy machine kept the helper asleep.
    let helper_ran = std::sync::atomic::AtomicBool::new(false);
    let err = crew
        .run(8, &|_| {
            if std::thread::current().id() != main {
                helper_ran.store(true, Ordering::Release);
                panic!("boom");
            }
            let start = std::time::Instant::now();
            while !helper_ran.load(Ordering::Acquire)
                && start.elapsed() < std::time::Duration::from_secs(10)
            {
                std::thread::yield_now();
            }
        })
        .expect_err("the helper's panic is reported");
    assert!(err.to_string().contains("test-crew"), "{err}");
    let sum = AtomicUsize::new(0);
    crew.run(10, &|i| {
        sum.fetch_add(i, Ordering::Relaxed);
    })
    .unwrap();
    assert_eq!(sum.load(Ordering::Relaxed), 45);
}

#[test]
fn an_offered_job_runs_once_here_or_on_a_volunteer() {
    use gruppo::crew::Offer;
    use std::sync::atomic::AtomicBool;
    let offer = Offer::default();
    // Nobody volunteers: the owner runs both halves itself.
    let other = AtomicUsize::new(0);
    let own = offer
        .split(|| 7, &|| {
            other.fetch_add(1, Ordering::Relaxed);
        })
        .unwrap();
    assert_eq!((own, other.load(Ordering::Relaxed)), (7, 1));
    assert_eq!(offer.volunteered(), 0);
    // A volunteer waits: while the owner works, the volunteer takes the offered half.
    let done = AtomicBool::new(false);
    let main = std::thread::current().id();
    let ran_on = std::sync::Mutex::new(Vec::new());
    // The owner's half lasts until the volunteer has run `n` jobs (at most 10 s). A fixed
    // 5 ms sleep let the owner take its job back whenever a busy machine kept the volunteer
    // off the CPU that long.
    let until_volunteered = |n: u64| {
        let start = std::time::Instant::now();
        while offer.volunteered() < n && start.elapsed() < std::time::Duration::from_secs(10) {
            std::thread::yield_now();
        }
    };
    std::thread::scope(|s| {
        s.spawn(|| offer.volunteer(|| done.load(Ordering::Acquire)));
        for n in 1..=5 {
            offer
                .split(|| until_volunteered(n), &|| {
                    ran_on.lock().unwrap().push(std::thread::current().id())
                })
                .unwrap();
        }
        // A panic on the volunteer comes back to the owner as an error.
        let err = offer
            .split(|| until_volunteered(6), &|| {
                if std::thread::current().id() != main {
                    panic!("boom");
                }
            })
            .expect_err("the volunteer's panic is reported");
        assert!(err.to_string().contains("volunteer"), "{err}");
        done.store(true, Ordering::Release);
    });
    let ran_on = ran_on.into_inner().unwrap();
    assert_eq!(ran_on.len(), 5, "each offered half ran exactly once");
    assert!(ran_on.iter().all(|&t| t != main), "{ran_on:?}");
    assert_eq!(offer.volunteered(), 6);
}
