//! Thread pools sized by the caller. Results never depend on the pool size: every
//! parallel loop writes disjoint outputs and draws from per-item random streams.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use rayon::{ThreadPool, ThreadPoolBuilder};

fn pools() -> &'static Mutex<HashMap<usize, Arc<ThreadPool>>> {
    static POOLS: OnceLock<Mutex<HashMap<usize, Arc<ThreadPool>>>> = OnceLock::new();
    POOLS.get_or_init(|| Mutex::new(HashMap::new()))
}

/// The largest pool built: four workers per core (at least 8). Results never depend on
/// the pool size, so a larger request (2^40 threads, say) is served by this many instead
/// of exhausting the process.
pub fn max_threads() -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    (4 * cores).max(8)
}

/// Run `f` inside a pool of `num_threads` workers (0 = rayon's global pool), at most
/// `max_threads()`. Pools are created once per size and reused.
pub fn install<R: Send>(num_threads: usize, f: impl FnOnce() -> R + Send) -> R {
    if num_threads == 0 {
        return f();
    }
    let num_threads = num_threads.min(max_threads());
    let pool = {
        let mut map = pools().lock().unwrap_or_else(|p| p.into_inner());
        map.entry(num_threads)
            .or_insert_with(|| {
                Arc::new(
                    ThreadPoolBuilder::new()
                        .num_threads(num_threads)
                        .thread_name(|i| format!("cqdt-{i}"))
                        .build()
                        .unwrap_or_else(|_| {
                            ThreadPoolBuilder::new()
                                .num_threads(1)
                                .build()
                                .expect("a one-thread pool can always be built")
                        }),
                )
            })
            .clone()
    };
    pool.install(f)
}
