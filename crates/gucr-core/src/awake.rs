//! Keeping rayon's idle threads awake through a burst of short parallel passes.
//!
//! RANSAC on many correspondences is a chain of short parallel passes (a
//! wave of hypotheses, a full score, a local optimisation) with serial
//! moments between them: merging a wave, EPnP on the inliers. A rayon thread
//! that finds no work yields a few dozen times and then sleeps on a condition
//! variable, and the next pass must wake it: on a virtual machine, whose idle
//! virtual CPU has halted, that wake-up takes tens of microseconds, a
//! noticeable part of a 128-hypothesis wave (~0.3 ms on two threads of the
//! 2-core development machine; keeping the threads awake and the blocks of
//! `BLOCK_LEN` together took a 20,000-point estimate from 5.4 to 5.0 ms there,
//! alternating per estimate in one process).
//!
//! [`with_pool_awake`] runs a closure while one helper job per other thread of
//! the current pool loops on [`rayon::yield_now`], stealing and running the
//! closure's parallel work as soon as it is pushed. The work and how it is
//! split do not change, so neither do results: only which thread runs a piece.
//!
//! A helper must never block the thread it runs on for long, because rayon
//! may have started it on top of a job that something else waits for (a
//! thread waiting in a `join` runs whatever it can steal, and a helper is
//! such a job). So a helper gives up after [`IDLE_LIMIT`] without finding
//! work, as well as when the closure returns. On a pool of two threads this
//! cannot bite: the helper is the oldest job in the owner's queue, so the
//! other thread steals it before any piece of the closure's work. With three
//! or more, a thread may steal a piece of the work and, waiting inside it,
//! the helper: the piece then waits until the helper runs out of work,
//! 1 ms after the pool has nothing else to run. The pool keeps working
//! meanwhile (throughput is kept); that estimate's latency grows. Never a
//! hang: `nested_and_concurrent_uses_finish` runs 24 estimates with nested
//! work on three threads.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How long a helper waits for work before giving its thread back to rayon:
/// longer than the serial moments between passes of an estimate (EPnP on
/// 1,024 inliers, a wave's merge: tens to hundreds of microseconds), short
/// enough that a helper started where it should not have been only delays.
pub(crate) const IDLE_LIMIT: Duration = Duration::from_millis(1);

/// Runs `f` on the current thread while the other threads of the current
/// rayon pool stay awake to steal its parallel work (see the module docs).
///
/// Called from outside a pool, or in a pool of one thread, it only runs `f`.
pub(crate) fn with_pool_awake<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    let Some(owner) = rayon::current_thread_index() else {
        return f();
    };
    let helpers = rayon::current_num_threads().saturating_sub(1);
    if helpers == 0 {
        return f();
    }
    let done = AtomicBool::new(false);
    rayon::scope(|scope| {
        for _ in 0..helpers {
            scope.spawn(|_| help(owner, &done));
        }
        let result = f();
        done.store(true, Ordering::Release);
        result
    })
}

/// A helper's loop: run whatever work the pool has until `done` or idle for
/// [`IDLE_LIMIT`]. On the owner's own thread (a helper popped back by the
/// owner, which then has nothing to help) it returns at once.
fn help(owner: usize, done: &AtomicBool) {
    if rayon::current_thread_index() == Some(owner) {
        return;
    }
    // The clock is read once per 32 idle rounds (a read is about as long as
    // a round that finds nothing).
    let mut idle_since = Instant::now();
    let mut idle_rounds = 0u32;
    while !done.load(Ordering::Acquire) {
        match rayon::yield_now() {
            Some(rayon::Yield::Executed) => idle_rounds = 0,
            Some(rayon::Yield::Idle) => {
                if idle_rounds.is_multiple_of(32) {
                    if idle_rounds == 0 {
                        idle_since = Instant::now();
                    } else if idle_since.elapsed() > IDLE_LIMIT {
                        return;
                    }
                }
                idle_rounds = idle_rounds.wrapping_add(1);
                std::hint::spin_loop();
            }
            None => return,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[test]
    fn runs_the_closure_inside_and_outside_a_pool() {
        assert_eq!(with_pool_awake(|| 7), 7);
        for threads in [1, 2, 4] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let sum: u64 = pool.install(|| {
                with_pool_awake(|| (0..100_000u64).into_par_iter().map(|x| x * x).sum())
            });
            assert_eq!(sum, (0..100_000u64).map(|x| x * x).sum::<u64>());
        }
    }

    #[test]
    fn nested_and_concurrent_uses_finish() {
        // Estimates running side by side on one pool (as `gucr localise`
        // does), each keeping the pool awake and each with nested parallel
        // work: every one must finish, with the right answer.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let sums: Vec<u64> = pool.install(|| {
            (0..24u64)
                .into_par_iter()
                .map(|k| {
                    with_pool_awake(|| {
                        (0..2_000u64)
                            .into_par_iter()
                            .map(|x| with_pool_awake(|| x + k))
                            .sum()
                    })
                })
                .collect()
        });
        for (k, sum) in sums.into_iter().enumerate() {
            let k = k as u64;
            assert_eq!(sum, (0..2_000u64).map(|x| x + k).sum::<u64>());
        }
    }
}
