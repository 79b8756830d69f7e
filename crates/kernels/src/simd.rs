//! AVX-512 pieces the row kernels share: 16-lane steps over a row with a mask for its
//! tail, and loads/stores of float32 or bf16 storage as float32 vectors. The loads and
//! stores are compiled with exactly the features of their callers (`isa::AVX512_FEATURES`),
//! so they inline into them and can run nowhere else.

use std::arch::x86_64::*;

use crate::masks::Elem;

/// The 16-lane steps over row `r` of `n` values: (first element, mask of the lanes in
/// the row).
#[inline(always)]
pub(crate) fn steps(r: usize, n: usize) -> impl Iterator<Item = (usize, __mmask16)> {
    let end = (r + 1) * n;
    (r * n..end).step_by(16).map(move |j| (j, tail(end - j)))
}

/// The lanes `0..min(left, 16)`.
#[inline(always)]
pub(crate) fn tail(left: usize) -> __mmask16 {
    if left >= 16 {
        0xffff
    } else {
        ((1u32 << left) - 1) as __mmask16
    }
}

/// 16 values (masked lanes 0) as float32.
#[inline]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl")]
pub(crate) unsafe fn load<E: Elem>(p: *const E, k: __mmask16) -> __m512 {
    // SAFETY: the caller's mask covers only elements inside the slice.
    unsafe {
        if E::BF16 {
            let bits = _mm512_cvtepu16_epi32(_mm256_maskz_loadu_epi16(k, p.cast()));
            _mm512_castsi512_ps(_mm512_slli_epi32::<16>(bits))
        } else {
            _mm512_maskz_loadu_ps(k, p.cast())
        }
    }
}

/// Stores the masked lanes, bf16 rounded to nearest even (NaN to 0x7FC0) like `Bf16`.
#[inline]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl")]
pub(crate) unsafe fn store<E: Elem>(p: *mut E, k: __mmask16, v: __m512) {
    // SAFETY: as in `load`.
    unsafe {
        if E::BF16 {
            let bits = _mm512_castps_si512(v);
            let odd = _mm512_and_si512(_mm512_srli_epi32::<16>(bits), _mm512_set1_epi32(1));
            let bias = _mm512_add_epi32(odd, _mm512_set1_epi32(0x7fff));
            let rounded = _mm512_srli_epi32::<16>(_mm512_add_epi32(bits, bias));
            let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(v, v);
            let rounded = _mm512_mask_mov_epi32(rounded, nan, _mm512_set1_epi32(0x7fc0));
            _mm256_mask_storeu_epi16(p.cast(), k, _mm512_cvtepi32_epi16(rounded));
        } else {
            _mm512_mask_storeu_ps(p.cast(), k, v);
        }
    }
}
