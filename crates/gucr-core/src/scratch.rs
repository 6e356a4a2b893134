//! Per-thread reuse of the pose engine's large working vectors.
//!
//! An estimate on 20,000 correspondences allocates about 4 MB of working
//! vectors (the shuffled structure-of-arrays data, the inlier lists, the
//! refinement's blocks) and frees them all on return. glibc then often gives
//! the top of its heap back to the kernel, and the next estimate faults every
//! page in again: 330-590 page faults per estimate, 30-90% of a one-thread
//! estimate's time on the development machine, and whether it happened
//! depended on the rest of the program's allocations (the same code faulted
//! in one benchmark binary and not in another). [`Scratch`] keeps such
//! vectors, emptied, in a small pool of the thread that drops them, for the
//! next estimate on that thread to take.
//!
//! A pool keeps at most [`POOL_LEN`] vectors per element type, none larger
//! than [`MAX_RETAINED_BYTES`], and a thread's pools together at most
//! [`MAX_THREAD_BYTES`]: a thread holds a few megabytes for the sizes the
//! engine meets every day (about 4 MB for 20,000 correspondences) and no
//! more than that bound after a huge problem.

use std::cell::RefCell;
use std::ops::{Deref, DerefMut};
use std::thread::LocalKey;

/// Vectors kept per element type and thread.
pub(crate) const POOL_LEN: usize = 8;

/// The largest vector (capacity in bytes) a pool keeps.
pub(crate) const MAX_RETAINED_BYTES: usize = 16 << 20;

/// The most bytes (capacity) a thread's pools keep together.
pub(crate) const MAX_THREAD_BYTES: usize = 32 << 20;

thread_local! {
    /// Bytes (capacity) in this thread's pools, all element types together.
    static POOLED_BYTES: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

fn bytes<T>(v: &Vec<T>) -> usize {
    v.capacity() * size_of::<T>()
}

/// An element type with a per-thread pool of vectors.
pub(crate) trait Pooled: Sized + 'static {
    /// This thread's pool of emptied vectors.
    fn pool() -> &'static LocalKey<RefCell<Vec<Vec<Self>>>>;
}

/// `impl Pooled` for each type, with its thread-local pool.
macro_rules! pooled {
    ($($ty:ty => $pool:ident),* $(,)?) => {
        $(
            thread_local! {
                static $pool: ::std::cell::RefCell<Vec<Vec<$ty>>> =
                    const { ::std::cell::RefCell::new(Vec::new()) };
            }
            impl $crate::scratch::Pooled for $ty {
                fn pool() -> &'static ::std::thread::LocalKey<::std::cell::RefCell<Vec<Vec<Self>>>> {
                    &$pool
                }
            }
        )*
    };
}
pub(crate) use pooled;

pooled!(
    f64 => F64_POOL,
    usize => USIZE_POOL,
    nalgebra::Vector3<f64> => VECTOR3_POOL,
);

/// An empty vector with room for `capacity` elements, from this thread's
/// pool when it has one; it goes back to the pool of the thread that drops it.
pub(crate) fn take<T: Pooled>(capacity: usize) -> Scratch<T> {
    let pooled = T::pool()
        .try_with(|pool| {
            let mut pool = pool.try_borrow_mut().ok()?;
            // The smallest that is large enough, else the largest.
            let fits = |v: &Vec<T>| v.capacity() >= capacity;
            let k = (0..pool.len())
                .filter(|&k| fits(&pool[k]))
                .min_by_key(|&k| pool[k].capacity())
                .or_else(|| (0..pool.len()).max_by_key(|&k| pool[k].capacity()))?;
            let vec = pool.swap_remove(k);
            let _ = POOLED_BYTES.try_with(|b| b.set(b.get().saturating_sub(bytes(&vec))));
            Some(vec)
        })
        .ok()
        .flatten();
    let mut vec = pooled.unwrap_or_default();
    vec.reserve(capacity);
    Scratch(vec)
}

/// A vector that returns, emptied, to its thread's pool when dropped (see
/// the module docs). Derefs to `Vec<T>`.
#[derive(Debug, Default, PartialEq)]
pub(crate) struct Scratch<T: Pooled>(Vec<T>);

impl<T: Pooled> Deref for Scratch<T> {
    type Target = Vec<T>;
    fn deref(&self) -> &Vec<T> {
        &self.0
    }
}

impl<T: Pooled> DerefMut for Scratch<T> {
    fn deref_mut(&mut self) -> &mut Vec<T> {
        &mut self.0
    }
}

impl<T: Pooled + Clone> Clone for Scratch<T> {
    fn clone(&self) -> Self {
        let mut copy = take(self.len());
        copy.extend_from_slice(self);
        copy
    }
}

impl<T: Pooled> Drop for Scratch<T> {
    fn drop(&mut self) {
        let mut vec = std::mem::take(&mut self.0);
        let size = bytes(&vec);
        if size == 0 || size > MAX_RETAINED_BYTES {
            return;
        }
        vec.clear();
        // During the thread's teardown the pools may be gone: then the
        // vector is simply freed.
        let _ = POOLED_BYTES.try_with(|pooled| {
            if pooled.get() + size > MAX_THREAD_BYTES {
                return;
            }
            let _ = T::pool().try_with(|pool| {
                if let Ok(mut pool) = pool.try_borrow_mut()
                    && pool.len() < POOL_LEN
                {
                    pool.push(vec);
                    pooled.set(pooled.get() + size);
                }
            });
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pooled_capacities() -> Vec<usize> {
        f64::pool().with(|p| p.borrow().iter().map(Vec::capacity).collect())
    }

    #[test]
    fn a_dropped_vector_is_taken_again_empty() {
        let mut a = take::<f64>(1000);
        a.extend((0..1000).map(f64::from));
        let address = a.as_ptr();
        drop(a);
        assert!(pooled_capacities().contains(&1000));
        let b = take::<f64>(800);
        assert!(b.is_empty() && b.capacity() >= 800);
        assert_eq!(b.as_ptr(), address, "the pooled allocation is reused");
        // Larger than anything pooled: the largest grows.
        drop(b);
        let c = take::<f64>(5000);
        assert!(c.is_empty() && c.capacity() >= 5000);
    }

    #[test]
    fn pools_are_bounded_in_count_and_size() {
        let many: Vec<_> = (0..2 * POOL_LEN).map(|_| take::<f64>(16)).collect();
        drop(many);
        assert!(pooled_capacities().len() <= POOL_LEN);
        let huge = take::<f64>(MAX_RETAINED_BYTES / size_of::<f64>() + 1);
        let capacity = huge.capacity();
        drop(huge);
        assert!(!pooled_capacities().contains(&capacity));
        // All types together: three vectors of 12 MB, the third not kept.
        let n = (12 << 20) / size_of::<usize>();
        let big: Vec<_> = (0..3).map(|_| take::<usize>(n)).collect();
        drop(big);
        let kept: usize = usize::pool().with(|p| p.borrow().iter().map(bytes).sum());
        let all = POOLED_BYTES.with(std::cell::Cell::get);
        assert!(
            kept == 2 * n * size_of::<usize>() && all <= MAX_THREAD_BYTES,
            "{kept} {all}"
        );
        // Taking them back gives the bytes back to the budget.
        let again: Vec<_> = (0..2).map(|_| take::<usize>(n)).collect();
        assert!(POOLED_BYTES.with(std::cell::Cell::get) <= all - kept);
        drop(again);
    }

    #[test]
    fn vectors_dropped_on_another_thread_go_to_its_pool() {
        let v = take::<usize>(300);
        std::thread::spawn(move || {
            drop(v);
            assert!(usize::pool().with(|p| p.borrow().iter().any(|v| v.capacity() >= 300)));
        })
        .join()
        .unwrap();
    }
}
