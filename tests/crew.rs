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
    // Each call takes 2 ms, so the helper wakes and claims its own share (4..8) long before
    // the caller could finish its share and take those indices itself.
    let err = crew
        .run(8, &|_| {
            std::thread::sleep(std::time::Duration::from_millis(2));
            if std::thread::current().id() != main {
                panic!("boom");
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
    // A volunteer waits: while the owner sleeps, the volunteer takes the offered half.
    let done = AtomicBool::new(false);
    let main = std::thread::current().id();
    let ran_on = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|s| {
        s.spawn(|| offer.volunteer(|| done.load(Ordering::Acquire)));
        for _ in 0..5 {
            offer
                .split(
                    || std::thread::sleep(std::time::Duration::from_millis(5)),
                    &|| ran_on.lock().unwrap().push(std::thread::current().id()),
                )
                .unwrap();
        }
        // A panic on the volunteer comes back to the owner as an error.
        let err = offer
            .split(
                || std::thread::sleep(std::time::Duration::from_millis(5)),
                &|| {
                    if std::thread::current().id() != main {
                        panic!("boom");
                    }
                },
            )
            .expect_err("the volunteer's panic is reported");
        assert!(err.to_string().contains("volunteer"), "{err}");
        done.store(true, Ordering::Release);
    });
    let ran_on = ran_on.into_inner().unwrap();
    assert_eq!(ran_on.len(), 5, "each offered half ran exactly once");
    assert!(ran_on.iter().all(|&t| t != main), "{ran_on:?}");
    assert_eq!(offer.volunteered(), 6);
}
