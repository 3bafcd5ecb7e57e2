//! A fork-join team for the fused LSTM: a few threads that run the same closure, each on
//! its own share of the hidden units, meeting at a spin barrier once per time step. The
//! calling thread is one member; the others are helper threads it keeps for its
//! lifetime, which spin briefly between ops and then sleep.
//!
//! Why not candle's or faer's thread pool: one training step has 2 x 190 sequential time
//! steps of a few microseconds each; a pool's per-call dispatch (or a futex wake-up per
//! barrier) would cost as much as the work. The split is by hidden units and every
//! output element is computed by one member with the same arithmetic as with one
//! thread, so the numbers do not depend on the thread count.
//!
//! Boundary: the standard library only; it knows nothing of LSTMs. It holds the
//! workspace's thread hand-off `unsafe` code (docs/ARCHITECTURE.md, "Unsafe code"), which
//! `.ci/run` tests under Miri.

use std::any::Any;
use std::cell::RefCell;
use std::marker::PhantomData;
use std::ops::Range;
use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// A share of the cores for the fused ops run by the threads that [`enter`](Self::enter)
/// it. A program that trains several models at once gives each training its own budget
/// and changes them as trainings start and end (the team spins while it waits, so more
/// threads than cores costs dearly); every op reads its thread's budget when it starts.
/// Results do not depend on it. A budget belongs to the threads that entered it: no
/// process-wide setting changes, so two libraries in one program cannot overrule each other.
#[derive(Clone, Debug)]
pub struct ThreadBudget(Arc<AtomicUsize>);

impl ThreadBudget {
    /// A budget of `threads` (at least one).
    pub fn new(threads: usize) -> Self {
        ThreadBudget(Arc::new(AtomicUsize::new(threads.max(1))))
    }

    /// Changes the budget of every thread that entered it, from the next op on.
    pub fn set(&self, threads: usize) {
        self.0.store(threads.max(1), Ordering::Relaxed);
    }

    pub fn get(&self) -> usize {
        self.0.load(Ordering::Relaxed)
    }

    /// Whether `other` is this budget (a clone of it), not merely one of the same size.
    pub fn same(&self, other: &ThreadBudget) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }

    /// Runs `f` with this budget for the fused ops it runs on the calling thread; the
    /// thread's previous budget is back afterwards, also when `f` panics.
    pub fn enter<R>(&self, f: impl FnOnce() -> R) -> R {
        struct Restore(Option<Arc<AtomicUsize>>);
        impl Drop for Restore {
            fn drop(&mut self) {
                BUDGET.with(|b| *b.borrow_mut() = self.0.take());
            }
        }
        let _restore = Restore(BUDGET.with(|b| b.replace(Some(self.0.clone()))));
        f()
    }
}

thread_local! {
    /// The budget this thread entered, if any.
    static BUDGET: RefCell<Option<Arc<AtomicUsize>>> = const { RefCell::new(None) };
}

/// The threads the fused ops of the calling thread may use: its [`ThreadBudget`], or
/// else `TVSYN_THREADS`, or else every core this process may use.
pub fn threads() -> usize {
    // Looked up once: available_parallelism reads the cgroup quota, and every op asks.
    static DEFAULT: OnceLock<usize> = OnceLock::new();
    BUDGET.with(|b| b.borrow().as_ref().map(|n| n.load(Ordering::Relaxed))).unwrap_or_else(|| {
        *DEFAULT.get_or_init(|| {
            std::env::var("TVSYN_THREADS")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
                .max(1)
        })
    })
}

/// How many members to use for an op of `work` multiply-adds: starting a thread costs
/// about as much as a million of them, so small ops (a single policy stepped in a
/// control loop) run on the calling thread alone.
pub fn members_for(work: usize, parts: usize) -> usize {
    const MIN_WORK_PER_MEMBER: usize = 1 << 20;
    threads().min(work / MIN_WORK_PER_MEMBER).clamp(1, parts.max(1))
}

/// The `index`-th of `count` near-equal contiguous parts of `0..n`.
pub fn share(n: usize, count: usize, index: usize) -> Range<usize> {
    n * index / count..n * (index + 1) / count
}

/// One member's view of the team.
pub struct Member<'a> {
    pub index: usize,
    pub count: usize,
    barrier: &'a SpinBarrier,
}

impl Member<'_> {
    /// This member's part of `0..n`.
    pub fn share(&self, n: usize) -> Range<usize> {
        share(n, self.count, self.index)
    }

    /// Waits until every member has called `wait` as often as this one: what each wrote
    /// before is then visible to all.
    pub fn wait(&self) {
        self.barrier.wait();
    }
}

/// Runs `f` on `count` members (the calling thread is member 0, the others are this
/// thread's [`Helpers`]) and returns their results in member order. `f` must not call
/// `run` itself.
pub fn run<R: Send>(count: usize, f: impl Fn(&Member) -> R + Sync) -> Vec<R> {
    let barrier = SpinBarrier::new(count);
    let results: Vec<Mutex<Option<R>>> = (0..count).map(|_| Mutex::new(None)).collect();
    let member = |index: usize| {
        // If a member panics, the others would wait for it forever: poison the barrier.
        let guard = PoisonOnUnwind(&barrier);
        let out = f(&Member { index, count, barrier: &barrier });
        std::mem::forget(guard);
        *results[index].lock().unwrap_or_else(|e| e.into_inner()) = Some(out);
    };
    if count == 1 {
        member(0);
    } else {
        HELPERS.with(|helpers| helpers.borrow_mut().run(count - 1, &member));
    }
    results.into_iter().map(|r| r.into_inner().unwrap_or_else(|e| e.into_inner()).expect("every member ran")).collect()
}

/// A member's work as the helpers see it: run member `index`.
type Job<'a> = &'a (dyn Fn(usize) + Sync);

thread_local! {
    /// Each thread that runs fused ops has its own helpers: two trainings on two threads
    /// never share (or wait for) a team.
    static HELPERS: RefCell<Helpers> = RefCell::new(Helpers::default());
}

/// How long an idle helper spins for the next op before it sleeps. The ops of a
/// training step follow each other within a millisecond or two; a sleeping helper
/// must be woken by the scheduler, which on a virtual machine took from 20 us to 4 ms
/// (measured: a new thread's start, the cost this team had when it spawned its
/// members for every op).
const HELPER_SPIN: Duration = Duration::from_millis(3);

/// The helper threads of one thread, started on first use and kept until it ends.
#[derive(Default)]
struct Helpers {
    workers: Vec<Worker>,
}

struct Worker {
    slot: Arc<Slot>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// One helper's mailbox.
#[derive(Default)]
struct Slot {
    /// The job of the last post and the member index to run.
    job: Mutex<Option<(Job<'static>, usize)>>,
    posted: AtomicUsize,
    finished: AtomicUsize,
    panic: Mutex<Option<Box<dyn Any + Send>>>,
    shutdown: AtomicBool,
}

impl Helpers {
    /// Runs members 1..=helpers of `job` on helpers and member 0 here; returns when all
    /// have finished, re-raising the first panic.
    fn run(&mut self, helpers: usize, job: Job) {
        while self.workers.len() < helpers {
            let slot = Arc::new(Slot::default());
            let thread = std::thread::Builder::new()
                .name("tvsyn-lstm-helper".to_string())
                .spawn({
                    let slot = slot.clone();
                    move || helper_loop(&slot)
                })
                .expect("starting an LSTM helper thread");
            self.workers.push(Worker { slot, thread: Some(thread) });
        }
        // SAFETY: the job is only called until every helper has marked it finished, and
        // this function does not return (nor unwind) before that: the borrow outlives
        // every use.
        let job_static: Job<'static> = unsafe { std::mem::transmute::<Job, Job<'static>>(job) };
        let workers = &self.workers[..helpers];
        for (i, w) in workers.iter().enumerate() {
            *w.slot.job.lock().unwrap_or_else(|e| e.into_inner()) = Some((job_static, i + 1));
            w.slot.posted.fetch_add(1, Ordering::Release);
            if let Some(t) = &w.thread {
                t.thread().unpark();
            }
        }
        let own = std::panic::catch_unwind(AssertUnwindSafe(|| job(0)));
        let mut spins = 0u32;
        for w in workers {
            while w.slot.finished.load(Ordering::Acquire) != w.slot.posted.load(Ordering::Relaxed) {
                spins += 1;
                if spins < 20_000 {
                    std::hint::spin_loop();
                } else {
                    std::thread::yield_now();
                }
            }
        }
        // Re-raise the panic that started it, not a member's "another one panicked".
        let mut payloads: Vec<Box<dyn Any + Send>> = own.err().into_iter().collect();
        payloads.extend(workers.iter().filter_map(|w| w.slot.panic.lock().unwrap_or_else(|e| e.into_inner()).take()));
        if let Some(i) = payloads.iter().position(|p| !p.is::<Poisoned>()).or((!payloads.is_empty()).then_some(0)) {
            std::panic::resume_unwind(payloads.swap_remove(i));
        }
    }
}

fn helper_loop(slot: &Slot) {
    let mut seen = 0;
    loop {
        let idle = Instant::now();
        let mut spins = 0u32;
        while slot.posted.load(Ordering::Acquire) == seen {
            if slot.shutdown.load(Ordering::Acquire) {
                return;
            }
            spins = spins.wrapping_add(1);
            if !spins.is_multiple_of(256) || idle.elapsed() < HELPER_SPIN {
                std::hint::spin_loop();
            } else {
                // Woken by the next post (or the shutdown); a timeout guards nothing but
                // costs nothing either.
                std::thread::park_timeout(Duration::from_millis(100));
            }
        }
        seen += 1;
        let job = slot.job.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some((job, index)) = job {
            if let Err(payload) = std::panic::catch_unwind(AssertUnwindSafe(|| job(index))) {
                *slot.panic.lock().unwrap_or_else(|e| e.into_inner()) = Some(payload);
            }
        }
        slot.finished.store(seen, Ordering::Release);
    }
}

impl Drop for Helpers {
    fn drop(&mut self) {
        for w in &mut self.workers {
            w.slot.shutdown.store(true, Ordering::Release);
            if let Some(t) = w.thread.take() {
                t.thread().unpark();
                let _ = t.join();
            }
        }
    }
}

struct SpinBarrier {
    count: usize,
    arrived: AtomicUsize,
    generation: AtomicUsize,
    poisoned: AtomicBool,
}

impl SpinBarrier {
    fn new(count: usize) -> Self {
        SpinBarrier { count, arrived: AtomicUsize::new(0), generation: AtomicUsize::new(0), poisoned: false.into() }
    }

    fn wait(&self) {
        if self.count == 1 {
            return;
        }
        let generation = self.generation.load(Ordering::Acquire);
        if self.arrived.fetch_add(1, Ordering::AcqRel) + 1 == self.count {
            self.arrived.store(0, Ordering::Relaxed);
            self.generation.fetch_add(1, Ordering::Release);
            return;
        }
        let mut spins = 0u32;
        while self.generation.load(Ordering::Acquire) == generation {
            if self.poisoned.load(Ordering::Relaxed) {
                std::panic::panic_any(Poisoned);
            }
            // Spin for a while (the others are a few microseconds behind), then yield
            // in case the cores are oversubscribed.
            spins += 1;
            if spins < 20_000 {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    }
}

struct PoisonOnUnwind<'a>(&'a SpinBarrier);

/// The panic of a member that found another member had panicked.
#[derive(Debug)]
struct Poisoned;

impl Drop for PoisonOnUnwind<'_> {
    fn drop(&mut self) {
        self.0.poisoned.store(true, Ordering::Relaxed);
    }
}

/// A buffer that the members read and write in parts. The protocol that makes this
/// sound is the caller's: between two barriers, a part one member writes is neither
/// written nor read by another.
pub struct Shared<'a, T> {
    ptr: *mut T,
    len: usize,
    _buffer: PhantomData<&'a mut [T]>,
}

// SAFETY: access goes through the unsafe methods below, whose callers uphold the
// protocol above; T itself may be sent between threads.
unsafe impl<T: Send> Sync for Shared<'_, T> {}

impl<'a, T> Shared<'a, T> {
    pub fn new(buffer: &'a mut [T]) -> Self {
        Shared { ptr: buffer.as_mut_ptr(), len: buffer.len(), _buffer: PhantomData }
    }

    /// # Safety
    /// No other member reads or writes `range` while the slice lives.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn part_mut(&self, range: Range<usize>) -> &mut [T] {
        assert!(range.start <= range.end && range.end <= self.len, "part {range:?} of {}", self.len);
        // SAFETY: in bounds (asserted); exclusive by the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(range.start), range.len()) }
    }

    /// # Safety
    /// No member writes `range` while the slice lives.
    pub unsafe fn part(&self, range: Range<usize>) -> &[T] {
        assert!(range.start <= range.end && range.end <= self.len, "part {range:?} of {}", self.len);
        // SAFETY: in bounds (asserted); not written by the caller's contract.
        unsafe { std::slice::from_raw_parts(self.ptr.add(range.start), range.len()) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_budget_holds_for_the_threads_that_enter_it_and_ends_with_them() {
        let outside = threads();
        let (two, three) = (ThreadBudget::new(2), ThreadBudget::new(3));
        two.enter(|| {
            assert_eq!(threads(), 2);
            three.enter(|| assert_eq!(threads(), 3));
            assert_eq!(threads(), 2, "the inner budget's end restores the outer one");
            two.set(5);
            assert_eq!(threads(), 5, "a change reaches the thread that entered it");
            // Another thread does not see this thread's budget.
            std::thread::scope(|s| s.spawn(|| assert_eq!(threads(), outside)).join().unwrap());
        });
        assert_eq!(threads(), outside);
        let panicked = std::panic::catch_unwind(|| three.enter(|| panic!("in the budget")));
        assert!(panicked.is_err());
        assert_eq!(threads(), outside, "a panic inside still restores the budget");
        assert_eq!(ThreadBudget::new(0).get(), 1, "at least one thread");
        assert!(two.same(&two.clone()) && !two.same(&ThreadBudget::new(5)));
    }

    #[test]
    fn shares_cover_the_range_in_order() {
        for (n, count) in [(256, 2), (5, 2), (5, 3), (7, 7), (3, 1)] {
            let parts: Vec<_> = (0..count).map(|i| share(n, count, i)).collect();
            assert_eq!(parts[0].start, 0);
            assert_eq!(parts[count - 1].end, n);
            assert!(parts.windows(2).all(|w| w[0].end == w[1].start));
            assert!(parts.iter().all(|p| p.len() + 1 >= n / count && p.len() <= n.div_ceil(count)));
        }
    }

    #[test]
    fn members_see_each_others_writes_after_the_barrier() {
        // Each round, every member writes its slot, waits, and sums all slots: a missing
        // barrier or a stale read gives a wrong sum.
        let count = 3;
        let mut slots = vec![0usize; count];
        let shared = Shared::new(&mut slots);
        let sums = run(count, |m| {
            let mut total = 0;
            for round in 1..=200 {
                // SAFETY: each member writes only its own slot before the barrier.
                unsafe { shared.part_mut(m.index..m.index + 1)[0] = round * (m.index + 1) };
                m.wait();
                // SAFETY: nobody writes until the next barrier.
                let seen: usize = unsafe { shared.part(0..count) }.iter().sum();
                assert_eq!(seen, round * (1..=count).sum::<usize>());
                total += seen;
                m.wait();
            }
            total
        });
        assert_eq!(sums.len(), count);
        assert!(sums.windows(2).all(|w| w[0] == w[1]));
    }

    #[test]
    fn helpers_are_kept_between_runs_and_each_thread_has_its_own() {
        let ids = || run(3, |_| std::thread::current().id());
        let (first, second) = (ids(), ids());
        assert_eq!(first, second, "the same helpers serve every run");
        assert_eq!(first[0], std::thread::current().id(), "the caller is member 0");
        assert!(first[1] != first[2] && first[1] != first[0]);
        let elsewhere = std::thread::spawn(ids).join().unwrap();
        assert!(elsewhere.iter().all(|id| !first.contains(id)), "another thread gets other helpers");
    }

    #[test]
    fn a_panicking_helper_reaches_the_caller_and_the_team_still_works() {
        let result = std::panic::catch_unwind(|| {
            run(2, |m| {
                if m.index == 1 {
                    panic!("member 1 fails");
                }
                m.wait();
            })
        });
        let message = result.unwrap_err();
        assert_eq!(message.downcast_ref::<&str>(), Some(&"member 1 fails"));
        assert_eq!(run(2, |m| m.index), vec![0, 1]);
    }

    #[test]
    fn a_panicking_member_does_not_hang_the_others() {
        let result = std::panic::catch_unwind(|| {
            run(2, |m| {
                if m.index == 1 {
                    panic!("member 1 fails");
                }
                m.wait();
            })
        });
        assert!(result.is_err());
    }
}
