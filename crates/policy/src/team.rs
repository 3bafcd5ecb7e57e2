//! A fork-join team for the fused LSTM: a few threads that run the same closure, each on
//! its own share of the hidden units, meeting at a spin barrier once per time step.
//!
//! Why not candle's or faer's thread pool: one training step has 2 x 190 sequential time
//! steps of a few microseconds each; a pool's per-call dispatch (or a futex wake-up per
//! barrier) would cost as much as the work. The split is by hidden units and every
//! output element is computed by one member with the same arithmetic as with one
//! thread, so the numbers do not depend on the thread count.

use std::marker::PhantomData;
use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::OnceLock;

/// 0: not set, use the default.
static THREADS: AtomicUsize = AtomicUsize::new(0);

/// Sets how many threads each fused LSTM op may use; 0 goes back to the default of
/// [`threads`]. Results do not depend on it. A program that trains several models at
/// once should divide the cores among them: the team spins while it waits, so more
/// threads than cores costs dearly.
pub fn set_threads(threads: usize) {
    THREADS.store(threads, Ordering::Relaxed);
}

/// The thread count of [`set_threads`], or else `TVSYN_THREADS`, or else every core
/// this process may use.
pub fn threads() -> usize {
    // Looked up once: available_parallelism reads the cgroup quota, and every op asks.
    static DEFAULT: OnceLock<usize> = OnceLock::new();
    match THREADS.load(Ordering::Relaxed) {
        0 => *DEFAULT.get_or_init(|| {
            std::env::var("TVSYN_THREADS")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
                .max(1)
        }),
        n => n,
    }
}

/// How many members to use for an op of `work` multiply-adds: starting a thread costs
/// about as much as a million of them, so small ops (a single policy stepped in a
/// control loop) run on the calling thread alone.
pub(crate) fn members_for(work: usize, parts: usize) -> usize {
    const MIN_WORK_PER_MEMBER: usize = 1 << 20;
    threads().min(work / MIN_WORK_PER_MEMBER).clamp(1, parts.max(1))
}

/// The `index`-th of `count` near-equal contiguous parts of `0..n`.
pub(crate) fn share(n: usize, count: usize, index: usize) -> Range<usize> {
    n * index / count..n * (index + 1) / count
}

/// One member's view of the team.
pub(crate) struct Member<'a> {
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

/// Runs `f` on `count` members (the calling thread is member 0) and returns their
/// results in member order.
pub(crate) fn run<R: Send>(count: usize, f: impl Fn(&Member) -> R + Sync) -> Vec<R> {
    let barrier = SpinBarrier::new(count);
    let member = |index: usize| {
        // If a member panics, the others would wait for it forever: poison the barrier.
        let guard = PoisonOnUnwind(&barrier);
        let out = f(&Member { index, count, barrier: &barrier });
        std::mem::forget(guard);
        out
    };
    if count == 1 {
        return vec![member(0)];
    }
    std::thread::scope(|scope| {
        let others: Vec<_> = (1..count).map(|index| scope.spawn(move || member(index))).collect();
        let mut out = vec![member(0)];
        out.extend(others.into_iter().map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))));
        out
    })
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
                panic!("another member of the LSTM team panicked");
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

impl Drop for PoisonOnUnwind<'_> {
    fn drop(&mut self) {
        self.0.poisoned.store(true, Ordering::Relaxed);
    }
}

/// A buffer that the members read and write in parts. The protocol that makes this
/// sound is the caller's: between two barriers, a part one member writes is neither
/// written nor read by another.
pub(crate) struct Shared<'a, T> {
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
