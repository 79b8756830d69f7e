//! Parallel loops on the host process's OpenMP thread team, when one is registered.
//!
//! Why: torch runs its CPU ops on an OpenMP team whose workers spin for several
//! milliseconds after each op. A rayon pool called between two torch ops then shares the
//! cores with those spinning workers, and on a 2-core machine the training step's Rust
//! kernels ran about 2x slower than alone (measured). Run on the same team instead, they
//! find its workers awake. The host registers libgomp's `GOMP_parallel` entry point
//! ([`use_openmp`]); without one, or inside a rayon pool (an explicit thread count),
//! loops run on rayon as before. Results never depend on which runs them.

use std::any::Any;
use std::ffi::c_void;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, RwLock};

use rayon::prelude::*;

/// libgomp's `void GOMP_parallel(void (*fn)(void *), void *data, unsigned num_threads,
/// unsigned flags)`; `num_threads = 0` uses the calling thread's OpenMP setting.
type GompParallel = unsafe extern "C" fn(extern "C" fn(*mut c_void), *mut c_void, u32, u32);

static TEAM: RwLock<Option<GompParallel>> = RwLock::new(None);

/// Run later parallel loops on the OpenMP team reached through `gomp_parallel`, the
/// address of libgomp's `GOMP_parallel`; 0 goes back to rayon.
///
/// # Safety
/// A non-zero `gomp_parallel` must be the address of `GOMP_parallel` in an OpenMP runtime
/// loaded for the rest of the process's life.
pub unsafe fn use_openmp(gomp_parallel: usize) {
    let f = (gomp_parallel != 0).then(|| {
        // SAFETY: the caller guarantees the address is GOMP_parallel.
        unsafe { std::mem::transmute::<usize, GompParallel>(gomp_parallel) }
    });
    *TEAM.write().unwrap_or_else(|p| p.into_inner()) = f;
}

/// Whether `addr` is exactly the entry of a function named `GOMP_parallel` in a library
/// loaded now (libgomp, or libiomp5/libomp's compatibility export). `dladdr` only looks
/// the address up in the loaded objects' symbol tables; nothing is called or read.
pub fn is_gomp_parallel(addr: usize) -> bool {
    if addr == 0 {
        return false;
    }
    let mut info = std::mem::MaybeUninit::<libc::Dl_info>::zeroed();
    // SAFETY: dladdr accepts any address and writes only `info`.
    let found = unsafe { libc::dladdr(addr as *const c_void, info.as_mut_ptr()) };
    if found == 0 {
        return false;
    }
    // SAFETY: dladdr succeeded, so `info` is initialised; dli_sname is null or a C string.
    let info = unsafe { info.assume_init() };
    if info.dli_sname.is_null() || info.dli_saddr as usize != addr {
        return false;
    }
    // SAFETY: non-null, NUL-terminated, owned by the loaded object.
    let name = unsafe { std::ffi::CStr::from_ptr(info.dli_sname) };
    name.to_bytes() == b"GOMP_parallel"
}

/// Whether loops run on a registered OpenMP team (outside rayon pools).
pub fn uses_openmp() -> bool {
    TEAM.read().map(|t| t.is_some()).unwrap_or(false)
}

/// `body(i, item)` for every item, in parallel: on the registered OpenMP team when the
/// caller is not inside a rayon pool, else on rayon. Items are taken in order from a
/// shared counter; a panic in `body` is re-raised on the calling thread.
pub fn for_each<T: Send, F: Fn(usize, T) + Sync>(items: Vec<T>, body: F) {
    let team = *TEAM.read().unwrap_or_else(|p| p.into_inner());
    match team {
        Some(parallel) if rayon::current_thread_index().is_none() && items.len() > 1 => {
            on_team(parallel, items, &body)
        }
        _ => items
            .into_par_iter()
            .enumerate()
            .for_each(|(i, t)| body(i, t)),
    }
}

struct Shared<'a, T> {
    items: Vec<Mutex<Option<T>>>,
    next: AtomicUsize,
    body: &'a (dyn Fn(usize, T) + Sync),
    panic: Mutex<Option<Box<dyn Any + Send>>>,
}

fn on_team<T: Send>(parallel: GompParallel, items: Vec<T>, body: &(dyn Fn(usize, T) + Sync)) {
    let shared = Shared {
        items: items.into_iter().map(|t| Mutex::new(Some(t))).collect(),
        next: AtomicUsize::new(0),
        body,
        panic: Mutex::new(None),
    };
    // SAFETY: GOMP_parallel runs `worker::<T>` on every team thread with this pointer and
    // returns only when all of them are done, so `shared` outlives every use.
    unsafe {
        parallel(
            worker::<T>,
            &shared as *const Shared<'_, T> as *mut c_void,
            0,
            0,
        )
    };
    let payload = shared
        .panic
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .take();
    if let Some(payload) = payload {
        std::panic::resume_unwind(payload);
    }
}

extern "C" fn worker<T: Send>(data: *mut c_void) {
    // SAFETY: `data` is the `Shared` that `on_team` keeps alive for the whole region.
    let shared = unsafe { &*(data as *const Shared<'_, T>) };
    let n = shared.items.len();
    loop {
        let i = shared.next.fetch_add(1, Ordering::Relaxed);
        if i >= n {
            return;
        }
        let item = shared.items[i]
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .take();
        let Some(item) = item else { continue };
        // A panic must not unwind into C: keep the first, stop handing out items.
        if let Err(p) = catch_unwind(AssertUnwindSafe(|| (shared.body)(i, item))) {
            shared.next.store(n, Ordering::Relaxed);
            let mut slot = shared.panic.lock().unwrap_or_else(|p| p.into_inner());
            slot.get_or_insert(p);
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stand-in for GOMP_parallel: a team of 3 scoped threads.
    unsafe extern "C" fn fake_parallel(
        f: extern "C" fn(*mut c_void),
        data: *mut c_void,
        _: u32,
        _: u32,
    ) {
        let data = data as usize;
        std::thread::scope(|s| {
            for _ in 0..3 {
                s.spawn(move || f(data as *mut c_void));
            }
        });
    }

    // One test touches the global registration, so tests cannot race on it.
    #[test]
    fn runs_every_item_once_on_a_team_and_on_rayon_and_reraises_panics() {
        let run = || {
            let mut out = vec![0usize; 1000];
            let items: Vec<(usize, &mut [usize])> = out.chunks_mut(7).enumerate().collect();
            for_each(items, |i, (j, chunk)| {
                assert_eq!(i, j);
                chunk.iter_mut().for_each(|v| *v += i + 1);
            });
            out
        };
        let want: Vec<usize> = (0..1000).map(|k| k / 7 + 1).collect();
        assert_eq!(run(), want);
        unsafe { use_openmp(fake_parallel as *const () as usize) };
        assert!(uses_openmp());
        assert_eq!(run(), want);
        // inside a rayon pool (an explicit thread count) loops stay on rayon
        assert_eq!(crate::pool::install(2, run), want);
        let caught = catch_unwind(|| {
            for_each((0..50).collect(), |i, _: i32| {
                if i == 17 {
                    panic!("item 17");
                }
            })
        });
        let msg = caught.unwrap_err();
        assert_eq!(msg.downcast_ref::<&str>(), Some(&"item 17"));
        unsafe { use_openmp(0) };
        assert!(!uses_openmp());
    }
}
