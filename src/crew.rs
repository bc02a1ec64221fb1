//! A fixed crew of helper threads that, with the calling thread, runs `f(i)` for every index
//! of a job. Member `m` (the caller is member 0) always starts on the same contiguous share
//! of the indices, so each item (for the vectorized envs, an `MjData`) is mostly handled by
//! the same core and stays in its cache; a member that finishes early then takes the
//! leftover indices of the others, so nobody waits for the slowest share. The caller works
//! instead of waiting, and no job is boxed or queued: a job costs a few atomic writes and,
//! for a helper that has gone to sleep, one wake-up.
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

/// How long an idle helper spins before it parks. During collection a helper's next job
/// (the critic's inference, or the next env step) comes 50–150 µs after its last one,
/// while the collector normalizes observations and books rewards; waking a parked thread
/// then took 100 µs or more per step here, so the spin outlasts that gap. It costs the
/// update at most this long once per rollout.
const SPIN: Duration = Duration::from_micros(500);

/// A posted job: `f(i)` for every index below `n`. The lifetime of `f` is erased;
/// `Crew::run` keeps it alive until every helper has finished with it.
#[derive(Clone, Copy)]
struct Posted {
    f: *const (dyn Fn(usize) + Sync),
    n: usize,
}

// SAFETY: the pointee is `Sync`, and `Crew::run` outlives every use of the pointer.
unsafe impl Send for Posted {}

struct Shared {
    /// Bumped once per job; a helper joins each new epoch's job once.
    epoch: AtomicU64,
    /// Helpers that have not finished the current job.
    pending: AtomicUsize,
    job: Mutex<Option<Posted>>,
    /// Next unclaimed index of each member's share.
    next: Vec<AtomicUsize>,
    panicked: AtomicBool,
    stop: AtomicBool,
}

impl Shared {
    fn members(&self) -> usize {
        self.next.len()
    }

    /// Member `m`'s share of `0..n`: contiguous, in order, sizes differing by at most one.
    fn share(&self, m: usize, n: usize) -> std::ops::Range<usize> {
        let k = self.members();
        m * n / k..(m + 1) * n / k
    }

    /// Runs member `m`'s part of a job: its own share first, then what is left of the others.
    fn work(&self, m: usize, job: Posted) {
        // SAFETY: `run` does not return (or unwind) before every member is done, so the job
        // it posted is alive here.
        let f = unsafe { &*job.f };
        let k = self.members();
        for owner in (0..k).map(|j| (m + j) % k) {
            let end = self.share(owner, job.n).end;
            loop {
                let i = self.next[owner].fetch_add(1, Ordering::AcqRel);
                if i >= end {
                    break;
                }
                f(i);
            }
        }
    }
}

/// Helper threads that, with the calling thread, share the indices of each job.
pub struct Crew {
    name: String,
    shared: Arc<Shared>,
    helpers: Vec<JoinHandle<()>>,
}

/// A helper thread panicked inside a job.
#[derive(Debug, thiserror::Error)]
#[error("helper thread {0} panicked")]
pub struct HelperPanicked(String);

fn spin_until(mut done: impl FnMut() -> bool, mut idle: impl FnMut()) {
    let start = Instant::now();
    let mut spins = 0u32;
    while !done() {
        spins = spins.wrapping_add(1);
        // Reading the clock costs about as much as a few spins; check it every 64.
        if spins.is_multiple_of(64) && start.elapsed() > SPIN {
            idle();
        } else {
            std::hint::spin_loop();
        }
    }
}

fn helper(shared: Arc<Shared>, member: usize) {
    let mut seen = 0u64;
    loop {
        // A missed wake-up cannot happen: `run` bumps the epoch before it unparks, and an
        // unpark that comes before the park makes the park return at once.
        spin_until(
            || shared.stop.load(Ordering::Acquire) || shared.epoch.load(Ordering::Acquire) != seen,
            thread::park,
        );
        if shared.stop.load(Ordering::Acquire) {
            return;
        }
        seen = shared.epoch.load(Ordering::Acquire);
        let posted = shared
            .job
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .expect("a job is posted before its epoch");
        if catch_unwind(AssertUnwindSafe(|| shared.work(member, posted))).is_err() {
            shared.panicked.store(true, Ordering::Release);
        }
        shared.pending.fetch_sub(1, Ordering::AcqRel);
    }
}

/// Waits for the helpers on drop, so that `run` never leaves a job in use behind it, even
/// when the caller's own calls panic.
struct AwaitHelpers<'a>(&'a Shared);

impl Drop for AwaitHelpers<'_> {
    fn drop(&mut self) {
        spin_until(
            || self.0.pending.load(Ordering::Acquire) == 0,
            thread::yield_now,
        );
    }
}

impl Crew {
    /// A crew of `members` threads: the caller and `members - 1` helpers named `{name}-{i}`.
    pub fn new(members: usize, name: &str) -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            epoch: AtomicU64::new(0),
            pending: AtomicUsize::new(0),
            job: Mutex::new(None),
            next: (0..members.max(1)).map(|_| AtomicUsize::new(0)).collect(),
            panicked: AtomicBool::new(false),
            stop: AtomicBool::new(false),
        });
        let helpers = (1..members.max(1))
            .map(|member| {
                let shared = shared.clone();
                thread::Builder::new()
                    .name(format!("{name}-{member}"))
                    .spawn(move || helper(shared, member))
            })
            .collect::<std::io::Result<Vec<_>>>()?;
        Ok(Self {
            name: name.to_string(),
            shared,
            helpers,
        })
    }

    /// Number of threads working on a job (the helpers and the caller).
    pub fn members(&self) -> usize {
        self.helpers.len() + 1
    }

    /// The indices of a job of `n` that member `m` (0: the caller) starts on.
    pub fn share(&self, m: usize, n: usize) -> std::ops::Range<usize> {
        self.shared.share(m, n)
    }

    /// Calls `f(i)` exactly once for every `i` in `0..n`, spread over the crew, and returns
    /// when all calls are done.
    pub fn run(&mut self, n: usize, f: &(dyn Fn(usize) + Sync)) -> Result<(), HelperPanicked> {
        // SAFETY: only the lifetime is erased; `AwaitHelpers` below keeps `f` alive until
        // every helper has finished with it.
        let f: &'static (dyn Fn(usize) + Sync) = unsafe { std::mem::transmute(f) };
        let job = Posted { f, n };
        for (m, next) in self.shared.next.iter().enumerate() {
            next.store(self.shared.share(m, n).start, Ordering::Relaxed);
        }
        *self.shared.job.lock().unwrap_or_else(|e| e.into_inner()) = Some(job);
        self.shared
            .pending
            .store(self.helpers.len(), Ordering::Release);
        // Release: a helper that sees the new epoch also sees the job and the counters.
        self.shared.epoch.fetch_add(1, Ordering::AcqRel);
        for h in &self.helpers {
            h.thread().unpark();
        }
        {
            let _wait = AwaitHelpers(&self.shared);
            self.shared.work(0, job);
        }
        if self.shared.panicked.swap(false, Ordering::AcqRel) {
            return Err(HelperPanicked(format!("{}-*", self.name)));
        }
        Ok(())
    }
}

impl Drop for Crew {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        for h in self.helpers.drain(..) {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

const IDLE: u8 = 0;
const OFFERED: u8 = 1;
const TAKEN: u8 = 2;
const DONE: u8 = 3;

/// One job at a time that its owner offers to another thread while it works on something
/// else, and runs itself if nobody has taken it by then. The owner never waits for a
/// volunteer that is not there; a thread with nothing else to do (the collector, once its
/// rollout is in) calls [`Offer::volunteer`] to take jobs as they come.
#[derive(Default)]
pub struct Offer {
    state: std::sync::atomic::AtomicU8,
    job: Mutex<Option<OfferedJob>>,
    panicked: AtomicBool,
    volunteered: AtomicU64,
}

/// An offered job with its lifetime erased; [`Offer::split`] keeps it alive until it is done.
#[derive(Clone, Copy)]
struct OfferedJob(*const (dyn Fn() + Sync));

// SAFETY: the pointee is `Sync`, and `Offer::split` outlives every use of the pointer.
unsafe impl Send for OfferedJob {}

/// Withdraws the offer, or waits until the volunteer who took it is done, on every exit
/// from [`Offer::split`], so that no job outlives its call.
struct Withdraw<'a>(&'a Offer);

impl Withdraw<'_> {
    /// True when the offer was still open (the caller must then run the job itself).
    fn withdraw(&self) -> bool {
        let offer = self.0;
        let open = offer
            .state
            .compare_exchange(OFFERED, IDLE, Ordering::AcqRel, Ordering::Acquire)
            .is_ok();
        if !open {
            spin_until(
                || offer.state.load(Ordering::Acquire) != TAKEN,
                thread::yield_now,
            );
            offer.state.store(IDLE, Ordering::Release);
        }
        *offer.job.lock().unwrap_or_else(|e| e.into_inner()) = None;
        open
    }
}

impl Drop for Withdraw<'_> {
    fn drop(&mut self) {
        if self.0.state.load(Ordering::Acquire) != IDLE {
            self.withdraw();
        }
    }
}

impl Offer {
    /// Runs `own` on this thread while `other` is on offer, then `other` here too unless a
    /// volunteer took it, and returns when both are done.
    pub fn split<R>(
        &self,
        own: impl FnOnce() -> R,
        other: &(dyn Fn() + Sync),
    ) -> Result<R, HelperPanicked> {
        // SAFETY: only the lifetime is erased; `Withdraw` keeps `other` alive until the
        // volunteer, if any, is done with it.
        let job: &'static (dyn Fn() + Sync) = unsafe { std::mem::transmute(other) };
        *self.job.lock().unwrap_or_else(|e| e.into_inner()) = Some(OfferedJob(job));
        self.state.store(OFFERED, Ordering::Release);
        let guard = Withdraw(self);
        let r = own();
        if guard.withdraw() {
            other();
        }
        if self.panicked.swap(false, Ordering::AcqRel) {
            return Err(HelperPanicked("offer volunteer".into()));
        }
        Ok(r)
    }

    /// How many offered jobs volunteers have run so far.
    pub fn volunteered(&self) -> u64 {
        self.volunteered.load(Ordering::Relaxed)
    }

    /// Takes and runs offered jobs until `stop()` is true.
    pub fn volunteer(&self, stop: impl Fn() -> bool) {
        while !stop() {
            if self
                .state
                .compare_exchange(OFFERED, TAKEN, Ordering::AcqRel, Ordering::Acquire)
                .is_err()
            {
                std::hint::spin_loop();
                continue;
            }
            let job = self
                .job
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .expect("a job is set before it is offered");
            // SAFETY: the owner waits in `Withdraw` until the state leaves TAKEN.
            let f = unsafe { &*job.0 };
            if catch_unwind(AssertUnwindSafe(f)).is_err() {
                self.panicked.store(true, Ordering::Release);
            }
            self.volunteered.fetch_add(1, Ordering::Relaxed);
            self.state.store(DONE, Ordering::Release);
        }
    }
}
