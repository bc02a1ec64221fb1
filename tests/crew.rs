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
