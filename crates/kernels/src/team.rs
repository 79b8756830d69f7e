//! Parallel loops on the host process's OpenMP thread team, when one is registered.
//!
//! Why: torch runs its CPU ops on an OpenMP team whose workers spin for several
//! milliseconds after each op. A rayon pool called between two torch ops then shares the
//! cores with those spinning workers, and on a 2-core machine the training step's Rust
//! kernels ran about 2x slower than alone (measured). Run on the same team instead, they
//! find its workers awake. [`use_openmp_team`] finds that team's `GOMP_parallel` through
//! a library the host loaded; without one, or inside a rayon pool (an explicit thread
//! count), loops run on rayon. Results never depend on which runs them.

use std::any::Any;
use std::ffi::{c_void, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, RwLock};

use rayon::prelude::*;

/// libgomp's `void GOMP_parallel(void (*fn)(void *), void *data, unsigned num_threads,
/// unsigned flags)`; `num_threads = 0` uses the calling thread's OpenMP setting.
type GompParallel = unsafe extern "C" fn(extern "C" fn(*mut c_void), *mut c_void, u32, u32);

static TEAM: RwLock<Option<GompParallel>> = RwLock::new(None);

/// File-name prefixes of the OpenMP runtimes that export `GOMP_parallel`: GNU's libgomp,
/// and Intel's libiomp5 and LLVM's libomp through their libgomp compatibility layer.
pub const RUNTIMES: [&str; 3] = ["libgomp", "libiomp5", "libomp"];

/// Run later parallel loops on the team of the OpenMP runtime that `host` (a shared
/// library already loaded in this process, e.g. torch's `_C` module) is linked with.
/// Returns the runtime's path. Nothing is loaded and no address comes from the caller:
/// `GOMP_parallel` is looked up through `host`'s own handle (`RTLD_NOLOAD`) and checked
/// with `dladdr`.
///
/// Refuses, leaving the loops on rayon, when `host` is not loaded, links no OpenMP
/// runtime, or when more than one runtime is loaded in the process: then the one found
/// through `host` need not be the one its code is bound to, and a wrong team would only
/// cost speed, so no guess is made.
pub fn use_openmp_team(host: &CStr) -> Result<String, String> {
    let found = gomp_parallel_of(host)?;
    let loaded = loaded_runtimes();
    if loaded.len() > 1 {
        return Err(format!(
            "several OpenMP runtimes are loaded ({}); the kernels keep rayon",
            loaded.join(", ")
        ));
    }
    // SAFETY: `found.entry` is GOMP_parallel (dladdr named it) of a runtime that `host`
    // links, which stays loaded as long as `host` does, i.e. for the process's life here.
    let entry = unsafe { std::mem::transmute::<*mut c_void, GompParallel>(found.entry) };
    register(Some(entry));
    Ok(found.runtime)
}

/// Run later parallel loops on rayon again.
pub fn use_rayon() {
    register(None);
}

fn register(team: Option<GompParallel>) {
    *TEAM.write().unwrap_or_else(|p| p.into_inner()) = team;
}

/// `GOMP_parallel` as `host`'s dependency tree resolves it, and the file it lives in.
struct Found {
    entry: *mut c_void,
    runtime: String,
}

#[cfg(target_os = "linux")]
fn gomp_parallel_of(host: &CStr) -> Result<Found, String> {
    let shown = host.to_string_lossy();
    // SAFETY: `host` is a C string; RTLD_NOLOAD only looks for an object already mapped
    // (no constructor runs) and returns a counted handle, closed below.
    let handle = unsafe { libc::dlopen(host.as_ptr(), libc::RTLD_LAZY | libc::RTLD_NOLOAD) };
    if handle.is_null() {
        return Err(format!("{shown} is not loaded in this process"));
    }
    // SAFETY: a live handle and a C string; dlsym only searches symbol tables.
    let entry = unsafe { libc::dlsym(handle, c"GOMP_parallel".as_ptr()) };
    // SAFETY: the handle came from dlopen above; the object stays mapped (it was loaded
    // before, so this only drops the count NOLOAD added).
    unsafe { libc::dlclose(handle) };
    if entry.is_null() {
        return Err(format!(
            "{shown} links no OpenMP runtime with GOMP_parallel"
        ));
    }
    let mut info = std::mem::MaybeUninit::<libc::Dl_info>::zeroed();
    // SAFETY: dladdr accepts any address and writes only `info`.
    if unsafe { libc::dladdr(entry, info.as_mut_ptr()) } == 0 {
        return Err("dladdr does not know GOMP_parallel's address".into());
    }
    // SAFETY: dladdr succeeded, so `info` is initialised.
    let info = unsafe { info.assume_init() };
    if info.dli_sname.is_null() || info.dli_fname.is_null() || info.dli_saddr != entry {
        return Err("GOMP_parallel's address is not the start of a named symbol".into());
    }
    // SAFETY: non-null, NUL-terminated, owned by the loaded object.
    let (name, file) = unsafe {
        (
            CStr::from_ptr(info.dli_sname),
            CStr::from_ptr(info.dli_fname),
        )
    };
    let runtime = file.to_string_lossy().into_owned();
    if name.to_bytes() != b"GOMP_parallel" || runtime_kind(&runtime).is_none() {
        return Err(format!(
            "GOMP_parallel resolves into {runtime}, not an OpenMP runtime"
        ));
    }
    Ok(Found { entry, runtime })
}

#[cfg(not(target_os = "linux"))]
fn gomp_parallel_of(_host: &CStr) -> Result<Found, String> {
    Err("sharing the OpenMP team is implemented on Linux only".into())
}

/// Which of [`RUNTIMES`] the file at `path` is, by its file name.
pub fn runtime_kind(path: &str) -> Option<&'static str> {
    let file = path.rsplit('/').next().unwrap_or(path);
    RUNTIMES.into_iter().find(|prefix| {
        file.strip_prefix(prefix)
            .is_some_and(|rest| rest.starts_with('.') || rest.starts_with('-'))
    })
}

/// The OpenMP runtimes mapped in this process now, by path.
#[cfg(target_os = "linux")]
pub fn loaded_runtimes() -> Vec<String> {
    unsafe extern "C" fn visit(
        info: *mut libc::dl_phdr_info,
        _size: libc::size_t,
        data: *mut c_void,
    ) -> libc::c_int {
        // SAFETY: dl_iterate_phdr passes a valid info and our `data`, the Vec below.
        let (info, out) = unsafe { (&*info, &mut *(data as *mut Vec<String>)) };
        if !info.dlpi_name.is_null() {
            // SAFETY: non-null, NUL-terminated, owned by the loader.
            let name = unsafe { CStr::from_ptr(info.dlpi_name) }.to_string_lossy();
            if runtime_kind(&name).is_some() && !out.iter().any(|n| *n == name) {
                out.push(name.into_owned());
            }
        }
        0
    }
    let mut out: Vec<String> = Vec::new();
    // SAFETY: `visit` only reads the loader's entries and pushes into `out`, which
    // outlives the call.
    unsafe { libc::dl_iterate_phdr(Some(visit), &mut out as *mut Vec<String> as *mut c_void) };
    out
}

#[cfg(not(target_os = "linux"))]
pub fn loaded_runtimes() -> Vec<String> {
    Vec::new()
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
        register(Some(fake_parallel));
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
        use_rayon();
        assert!(!uses_openmp());

        // The lookup refuses what is not loaded, or links no OpenMP runtime ...
        let err = use_openmp_team(c"libcqdt-not-a-library.so").unwrap_err();
        assert!(err.contains("not loaded"), "{err}");
        let err = use_openmp_team(c"libc.so.6").unwrap_err();
        assert!(err.contains("links no OpenMP runtime"), "{err}");
        assert!(!uses_openmp());
        // ... and finds the real libgomp's team, where the system has one.
        // SAFETY: loading libgomp runs only its own constructors.
        let gomp = unsafe { libc::dlopen(c"libgomp.so.1".as_ptr(), libc::RTLD_NOW) };
        if gomp.is_null() {
            eprintln!("libgomp.so.1 is not installed: the real-team part is skipped");
            return;
        }
        let runtime = use_openmp_team(c"libgomp.so.1").expect("libgomp's own team");
        assert_eq!(runtime_kind(&runtime), Some("libgomp"), "{runtime}");
        assert_eq!(loaded_runtimes().len(), 1);
        assert!(uses_openmp());
        assert_eq!(run(), want);
        use_rayon();
    }

    #[test]
    fn runtimes_are_known_by_file_name() {
        assert_eq!(runtime_kind("/usr/lib/libgomp.so.1"), Some("libgomp"));
        assert_eq!(
            runtime_kind("torch/lib/libgomp-a34b3233.so.1"),
            Some("libgomp")
        );
        assert_eq!(runtime_kind("libiomp5.so"), Some("libiomp5"));
        assert_eq!(runtime_kind("/opt/llvm/lib/libomp.so.5"), Some("libomp"));
        assert_eq!(runtime_kind("/usr/lib/libompitgt.so"), None);
        assert_eq!(runtime_kind("/usr/lib/libgompx.so"), None);
        assert_eq!(runtime_kind("libc.so.6"), None);
    }
}
