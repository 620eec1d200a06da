//! The crate's thread pool: sized by `DEXMAN_NUM_THREADS`, rebuilt after `fork`, and bypassed
//! for small batches.
//!
//! The calling thread takes part: a parallel call hands its work out in runs, from a shared
//! counter, to the caller and to `threads - 1` pool workers, each worker started by a job the
//! caller injects, and it ends when every run is done, without waiting for a worker that has
//! not woken up yet. (Through rayon's parallel iterators the caller would only wait, while a
//! woken worker split the work and woke the next; on a two-core virtual machine whose workers
//! sleep between calls, a wake-up is often milliseconds late.) Each run is processed by one
//! thread from start to end, so results do not depend on the number of threads.
//!
//! Rayon's global pool cannot be resized and its worker threads do not exist in a child
//! process after `fork` (Python's multiprocessing does exactly that), so a child that used it
//! would hang. We keep our own pool tagged with the process id that built it and build a new
//! one when the id changes.

use rayon::{ThreadPool, ThreadPoolBuilder};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

struct PoolState {
    pid: u32,
    threads: usize,
    pool: Arc<ThreadPool>,
}

static POOL: Mutex<Option<PoolState>> = Mutex::new(None);
static REQUESTED: Mutex<Option<usize>> = Mutex::new(None);

thread_local! {
    /// Set while this thread works on a parallel call's runs: a call nested in one of them
    /// runs sequentially (its caller's siblings already keep the threads busy).
    static INSIDE: Cell<bool> = const { Cell::new(false) };
}

/// Number of worker threads the kernels use: `set_num_threads` if called, else the
/// `DEXMAN_NUM_THREADS` environment variable, else the number of available cores.
pub fn num_threads() -> usize {
    if let Some(n) = *REQUESTED.lock().unwrap_or_else(|e| e.into_inner()) {
        return n;
    }
    std::env::var("DEXMAN_NUM_THREADS")
        .ok()
        .and_then(|s| s.trim().parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
}

/// Sets the number of worker threads (`n >= 1`); `None` returns to the environment default.
pub fn set_num_threads(n: Option<usize>) {
    *REQUESTED.lock().unwrap_or_else(|e| e.into_inner()) = n.map(|n| n.max(1));
}

/// The pool of `threads - 1` workers (`threads >= 2`); the caller is the last thread.
fn pool(threads: usize) -> Arc<ThreadPool> {
    let pid = std::process::id();
    let mut guard = POOL.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(state) = guard.as_ref() {
        if state.pid == pid && state.threads == threads {
            return state.pool.clone();
        }
    }
    if let Some(stale) = guard.take() {
        if stale.pid != pid {
            // The workers of a pool built before fork do not exist here; dropping the pool
            // would signal threads that are gone, so leak it instead.
            std::mem::forget(stale);
        }
    }
    let pool = Arc::new(
        ThreadPoolBuilder::new()
            .num_threads(threads - 1)
            .thread_name(|i| format!("dexman-{i}"))
            .build()
            .expect("building a rayon thread pool"),
    );
    *guard = Some(PoolState {
        pid,
        threads,
        pool: pool.clone(),
    });
    pool
}

/// Resets [`INSIDE`] when a run ends, panicking or not.
struct InsideGuard(bool);

impl Drop for InsideGuard {
    fn drop(&mut self) {
        INSIDE.with(|c| c.set(self.0));
    }
}

/// One parallel call's runs, shared with the pool's workers.
struct Runs {
    next: AtomicUsize,
    runs: usize,
    /// Runs processed to their end (or their panic).
    finished: AtomicUsize,
    /// The call's task. Only dereferenced by a thread that drew a `k < runs` from `next`,
    /// and the caller does not return before every such run has finished, so it is alive
    /// whenever it is used; a worker that starts after the last run was drawn never reads it.
    task: *const (dyn Fn(usize) + Sync),
    panic: Mutex<Option<Box<dyn std::any::Any + Send>>>,
}

// SAFETY: `task` is `Sync` and only called while the caller keeps it alive (see the field).
unsafe impl Send for Runs {}
unsafe impl Sync for Runs {}

impl Runs {
    /// Draws and processes runs until none is left; a panicking run is recorded, not unwound.
    fn work(&self) {
        let _guard = InsideGuard(INSIDE.with(|c| c.replace(true)));
        loop {
            let k = self.next.fetch_add(1, Ordering::AcqRel);
            if k >= self.runs {
                break;
            }
            // SAFETY: `k < runs` was drawn, so the caller waits for this run (see `task`).
            let task = unsafe { &*self.task };
            let done = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| task(k)));
            if let Err(payload) = done {
                let mut first = self.panic.lock().unwrap_or_else(|e| e.into_inner());
                first.get_or_insert(payload);
            }
            self.finished.fetch_add(1, Ordering::AcqRel);
        }
    }
}

/// Calls `task(k)` once for every `k < runs`, on the calling thread and the pool's workers,
/// each taking the next `k` from a shared counter until none is left. The caller waits only
/// for runs a worker has taken, never for a worker to wake up: when the caller alone gets
/// through the runs first, the call ends there. Sequential for fewer than two runs, one
/// thread, or a call nested in another's runs. A panic in a run is raised again here once
/// every run has finished.
fn for_each_run(runs: usize, task: &(dyn Fn(usize) + Sync)) {
    let threads = num_threads();
    if runs < 2 || threads <= 1 || INSIDE.with(|c| c.get()) {
        (0..runs).for_each(task);
        return;
    }
    // SAFETY: only the lifetime is erased; see `Runs::task` for why it is never outlived.
    let task: *const (dyn Fn(usize) + Sync + 'static) = unsafe { std::mem::transmute(task) };
    let shared = Arc::new(Runs {
        next: AtomicUsize::new(0),
        runs,
        finished: AtomicUsize::new(0),
        task,
        panic: Mutex::new(None),
    });
    let pool = pool(threads);
    for _ in 0..(threads - 1).min(runs - 1) {
        let shared = shared.clone();
        pool.spawn(move || shared.work());
    }
    shared.work();
    while shared.finished.load(Ordering::Acquire) < runs {
        std::hint::spin_loop();
        std::thread::yield_now();
    }
    let panic = shared
        .panic
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .take();
    if let Some(payload) = panic {
        std::panic::resume_unwind(payload);
    }
}

/// Length of the runs [`map_range`] hands out for `n` items: at least `min_len`, and short
/// enough for 64 runs per thread, so that uneven items still balance.
fn run_len(n: usize, min_len: usize) -> usize {
    min_len.max(n / (64 * num_threads()).max(1))
}

/// `(0..n).map(f).collect()`, in parallel when there is enough work: items are handed out in
/// runs of at least `min_len`, and fewer than two runs (or one thread) means sequential.
pub fn map_range<T: Send>(
    n: usize,
    min_len: usize,
    f: impl Fn(usize) -> T + Sync + Send,
) -> Vec<T> {
    let min_len = min_len.max(1);
    if n < 2 * min_len || num_threads() <= 1 {
        return (0..n).map(f).collect();
    }
    let len = run_len(n, min_len);
    let mut out: Vec<Option<T>> = (0..n).map(|_| None).collect();
    for_each_chunk_mut(&mut out, len, |c, chunk| {
        for (k, slot) in chunk.iter_mut().enumerate() {
            *slot = Some(f(c * len + k));
        }
    });
    out.into_iter()
        .map(|x| x.expect("every run fills its items"))
        .collect()
}

/// Calls `f(index, chunk)` for each `chunk_len`-long chunk of `data` (the last may be shorter),
/// in parallel when there are at least two chunks and more than one thread; each chunk is
/// handed out whole to one thread.
pub fn for_each_chunk_mut<T: Send>(
    data: &mut [T],
    chunk_len: usize,
    f: impl Fn(usize, &mut [T]) + Sync + Send,
) {
    let chunk_len = chunk_len.max(1);
    if data.len() <= chunk_len || num_threads() <= 1 {
        data.chunks_mut(chunk_len)
            .enumerate()
            .for_each(|(i, c)| f(i, c));
        return;
    }
    // Each chunk is taken once, by whichever thread draws its index: the locks never wait.
    let chunks: Vec<Mutex<Option<&mut [T]>>> = data
        .chunks_mut(chunk_len)
        .map(|c| Mutex::new(Some(c)))
        .collect();
    for_each_run(chunks.len(), &|k| {
        let chunk = chunks[k]
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take()
            .expect("each chunk is drawn once");
        f(k, chunk);
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_item_once_in_order_nested_and_after_a_panic() {
        set_num_threads(Some(3));
        let squares = map_range(1000, 1, |i| i * i);
        assert_eq!(squares, (0..1000).map(|i| i * i).collect::<Vec<_>>());
        let nested = map_range(10, 1, |i| {
            map_range(50, 1, move |j| i * j).iter().sum::<usize>()
        });
        assert_eq!(nested, (0..10).map(|i| i * 1225).collect::<Vec<_>>());
        let mut v = vec![0usize; 103];
        for_each_chunk_mut(&mut v, 10, |c, chunk| {
            for (k, x) in chunk.iter_mut().enumerate() {
                *x += c * 10 + k;
            }
        });
        assert_eq!(v, (0..103).collect::<Vec<_>>());
        let r = std::panic::catch_unwind(|| map_range(100, 1, |i| assert!(i != 57)));
        assert!(r.is_err());
        // A panic leaves neither the pool nor the calling thread marked as busy.
        assert_eq!(map_range(100, 1, |i| i).len(), 100);
        assert!(!INSIDE.with(|c| c.get()));
        set_num_threads(None);
    }

    #[test]
    fn callers_on_several_threads_share_the_pool() {
        let sums: Vec<usize> = std::thread::scope(|s| {
            let calls: Vec<_> = (0..4)
                .map(|t| {
                    s.spawn(move || {
                        (0..200)
                            .map(|_| map_range(300, 1, |i| i + t).iter().sum::<usize>())
                            .sum()
                    })
                })
                .collect();
            calls.into_iter().map(|c| c.join().unwrap()).collect()
        });
        for (t, sum) in sums.into_iter().enumerate() {
            assert_eq!(sum, 200 * (300 * 299 / 2 + 300 * t));
        }
    }
}
