//! The same passes written with AVX-512 intrinsics: masked loads cover a row's tail and
//! the reductions stay in registers (the portable loops vectorise, but LLVM spills their
//! accumulators to the stack and reduces them in scalar code: 2x slower).

use std::arch::x86_64::*;

use super::{task_lanes, Elem, Law};
use crate::simd::{load, steps, store};

#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl")]
pub(super) unsafe fn forward<E: Elem>(
    scores: &mut [E],
    probs: &mut [f32],
    n: usize,
    start: usize,
    law: Law,
    seed: u64,
) {
    let lanes = task_lanes(seed, start, scores.len());
    let rows = scores.len() / n;
    // Three passes over the task's rows, each short enough per row that the CPU
    // overlaps several rows' reduction chains (one pass per row was latency-bound).
    let mut scale = vec![0f32; rows];
    // SAFETY: every row holds n elements of each slice; masks stop at the row end.
    unsafe {
        let s = scores.as_mut_ptr();
        let q = probs.as_mut_ptr();
        for (r, m) in scale.iter_mut().enumerate() {
            let mut vmax = _mm512_set1_ps(f32::NEG_INFINITY);
            for (j, k) in steps(r, n) {
                vmax = _mm512_mask_max_ps(vmax, k, vmax, load(s.add(j), k));
            }
            *m = _mm512_reduce_max_ps(vmax);
        }
        for (r, m) in scale.iter_mut().enumerate() {
            let max = _mm512_set1_ps(*m);
            let mut vsum = _mm512_setzero_ps();
            for (j, k) in steps(r, n) {
                let e = exp(_mm512_sub_ps(load(s.add(j), k), max));
                _mm512_mask_storeu_ps(q.add(j), k, e);
                vsum = _mm512_mask_add_ps(vsum, k, vsum, e);
            }
            *m = 1.0 / _mm512_reduce_add_ps(vsum);
        }
        let l = lanes.as_ptr();
        for (r, m) in scale.iter().enumerate() {
            let inv = _mm512_set1_ps(*m);
            for (j, k) in steps(r, n) {
                let p = _mm512_mul_ps(_mm512_maskz_loadu_ps(k, q.add(j)), inv);
                _mm512_mask_storeu_ps(q.add(j), k, p);
                store(s.add(j), k, _mm512_mul_ps(p, factors(l.add(j), k, law)));
            }
        }
    }
}

#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl")]
pub(super) unsafe fn backward<G: Elem, O: Elem>(
    grad: &[G],
    probs: &[f32],
    out: &mut [O],
    n: usize,
    start: usize,
    law: Law,
    seed: u64,
) {
    let lanes = task_lanes(seed, start, grad.len());
    let rows = grad.len() / n;
    // Two passes, as in `forward`.
    let mut dots = vec![0f32; rows];
    // SAFETY: as in `forward`.
    unsafe {
        let (g, q, o, l) = (
            grad.as_ptr(),
            probs.as_ptr(),
            out.as_mut_ptr(),
            lanes.as_ptr(),
        );
        for (r, d) in dots.iter_mut().enumerate() {
            let mut vdot = _mm512_setzero_ps();
            for (j, k) in steps(r, n) {
                let gd = _mm512_mul_ps(load(g.add(j), k), factors(l.add(j), k, law));
                vdot = _mm512_fmadd_ps(gd, _mm512_maskz_loadu_ps(k, q.add(j)), vdot);
            }
            *d = _mm512_reduce_add_ps(vdot);
        }
        for (r, d) in dots.iter().enumerate() {
            let dot = _mm512_set1_ps(*d);
            for (j, k) in steps(r, n) {
                let gd = _mm512_mul_ps(load(g.add(j), k), factors(l.add(j), k, law));
                let p = _mm512_maskz_loadu_ps(k, q.add(j));
                store(o.add(j), k, _mm512_mul_ps(p, _mm512_sub_ps(gd, dot)));
            }
        }
    }
}

/// The dropout factors (0 or 1 / (1 - p)) of 16 mask lanes.
#[inline]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl")]
unsafe fn factors(l: *const u16, k: __mmask16, law: Law) -> __m512 {
    // SAFETY: as in `load`.
    unsafe {
        let bits = _mm512_cvtepu16_epi32(_mm256_maskz_loadu_epi16(k, l.cast()));
        let keep = _mm512_cmpge_epu32_mask(bits, _mm512_set1_epi32(law.threshold as i32));
        _mm512_maskz_mov_ps(keep, _mm512_set1_ps(law.scale))
    }
}

/// `super::exp` on 16 lanes (a safe function only where the features are enabled: the
/// functions above).
#[inline]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl")]
fn exp(x: __m512) -> __m512 {
    let under = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(x, _mm512_set1_ps(-87.0));
    let over = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(x, _mm512_set1_ps(88.0));
    let xc = _mm512_mask_mov_ps(x, over, _mm512_set1_ps(88.0));
    let xc = _mm512_mask_mov_ps(xc, under, _mm512_set1_ps(-87.0));
    let round = _mm512_set1_ps(12_582_912.0);
    let t = _mm512_add_ps(
        _mm512_mul_ps(xc, _mm512_set1_ps(std::f32::consts::LOG2_E)),
        round,
    );
    let k = _mm512_sub_ps(t, round);
    let r = _mm512_sub_ps(xc, _mm512_mul_ps(k, _mm512_set1_ps(0.693_359_4)));
    let r = _mm512_sub_ps(r, _mm512_mul_ps(k, _mm512_set1_ps(-2.121_944_4e-4)));
    let mut poly = _mm512_set1_ps(1.987_569_2e-4);
    for c in [
        1.398_199_9e-3,
        8.333_452e-3,
        4.166_579_6e-2,
        1.666_666_5e-1,
        5e-1,
    ] {
        poly = _mm512_add_ps(_mm512_mul_ps(poly, r), _mm512_set1_ps(c));
    }
    let y = _mm512_add_ps(
        _mm512_add_ps(_mm512_mul_ps(poly, _mm512_mul_ps(r, r)), r),
        _mm512_set1_ps(1.0),
    );
    let e = _mm512_sub_epi32(_mm512_castps_si512(t), _mm512_castps_si512(round));
    let pow2 = _mm512_slli_epi32::<23>(_mm512_add_epi32(e, _mm512_set1_epi32(127)));
    _mm512_maskz_mov_ps(!under, _mm512_mul_ps(y, _mm512_castsi512_ps(pow2)))
}
