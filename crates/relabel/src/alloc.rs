//! Large output buffers backed by transparent huge pages where the kernel allows it.
//!
//! A fresh `vec![0.0; n]` is lazily zeroed memory, so the first write to every 4 KiB page
//! faults; at 10M steps that is ~10k faults per label array and dominates the relabel pass.
//! Advising the kernel before the first touch lets it fault 2 MiB pages instead.

use std::mem::MaybeUninit;

const HUGE_THRESHOLD: usize = 2 << 20;

/// A zero-filled `Vec<f32>` of length `n`, huge-page advised when large.
pub fn zeroed_f32(n: usize) -> Vec<f32> {
    let v = vec![0.0f32; n];
    advise_huge_pages(&v);
    v
}

/// An uninitialised `Vec` of length `n` for a pass that writes every element: unlike
/// [`zeroed_f32`] it never zero-fills, so memory the allocator reuses costs no extra pass.
/// Convert with [`assume_init`] once every element is written.
pub fn uninit_f32(n: usize) -> Vec<MaybeUninit<f32>> {
    let mut v = Vec::with_capacity(n);
    // SAFETY: MaybeUninit<f32> needs no initialisation; capacity is n.
    unsafe { v.set_len(n) };
    advise_huge_pages(&v);
    v
}

/// The `Vec<f32>` of a fully written [`uninit_f32`] buffer.
///
/// # Safety
/// Every element of `v` must have been written.
pub unsafe fn assume_init(v: Vec<MaybeUninit<f32>>) -> Vec<f32> {
    let mut v = std::mem::ManuallyDrop::new(v);
    // SAFETY: MaybeUninit<f32> has f32's layout; the caller guarantees initialisation;
    // pointer, length and capacity come from a live Vec that is not dropped.
    unsafe { Vec::from_raw_parts(v.as_mut_ptr().cast::<f32>(), v.len(), v.capacity()) }
}

#[cfg(target_os = "linux")]
fn advise_huge_pages<T>(v: &[T]) {
    let bytes = std::mem::size_of_val(v);
    if bytes < HUGE_THRESHOLD {
        return;
    }
    const PAGE: usize = 4096;
    let start = v.as_ptr() as usize;
    let aligned = (start + PAGE - 1) & !(PAGE - 1);
    let len = (start + bytes).saturating_sub(aligned) & !(PAGE - 1);
    if len > 0 {
        // SAFETY: the range lies inside `v`'s live allocation; MADV_HUGEPAGE only changes
        // how future faults are served, never the contents. Failure is harmless and ignored.
        unsafe {
            libc::madvise(aligned as *mut libc::c_void, len, libc::MADV_HUGEPAGE);
        }
    }
}

#[cfg(not(target_os = "linux"))]
fn advise_huge_pages<T>(_v: &[T]) {}

#[cfg(test)]
mod tests {
    #[test]
    fn zeroed_buffers_are_zero_and_sized() {
        for n in [0, 7, (8 << 20) / 4 + 3] {
            let v = super::zeroed_f32(n);
            assert_eq!(v.len(), n);
            assert!(v.iter().all(|&x| x == 0.0));
        }
    }
}
