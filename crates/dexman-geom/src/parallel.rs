//! The crate's thread pool: sized by `DEXMAN_NUM_THREADS`, rebuilt after `fork`, and bypassed
//! for small batches.
//!
//! Rayon's global pool cannot be resized and its worker threads do not exist in a child
//! process after `fork` (Python's multiprocessing does exactly that), so a child that used it
//! would hang. We keep our own pool tagged with the process id that built it and build a new
//! one when the id changes.

use rayon::prelude::*;
use rayon::{ThreadPool, ThreadPoolBuilder};
use std::sync::{Arc, Mutex};

struct PoolState {
    pid: u32,
    threads: usize,
    pool: Arc<ThreadPool>,
}

static POOL: Mutex<Option<PoolState>> = Mutex::new(None);
static REQUESTED: Mutex<Option<usize>> = Mutex::new(None);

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

fn pool() -> Arc<ThreadPool> {
    let pid = std::process::id();
    let threads = num_threads();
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
            .num_threads(threads)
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

/// Runs `f` inside the crate's pool, so that rayon calls in it use that pool.
pub fn install<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if num_threads() <= 1 {
        return f();
    }
    pool().install(f)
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
    install(|| {
        (0..n)
            .into_par_iter()
            .with_min_len(min_len)
            .map(f)
            .collect()
    })
}

/// Calls `f(index, chunk)` for each `chunk_len`-long chunk of `data`, in parallel when there
/// are at least two chunks and more than one thread.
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
    install(|| {
        data.par_chunks_mut(chunk_len)
            .enumerate()
            .for_each(|(i, c)| f(i, c))
    });
}
