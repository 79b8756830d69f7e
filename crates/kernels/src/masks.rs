//! Fused inverted dropout for the CDT trainer, with masks drawn from counter-based streams.
//!
//! On CPU, torch's dropout draws one MT19937 Bernoulli per element (about 9 ns) and
//! materialises the mask; autocast adds casts between float32 and bf16 around it. Here
//! element `i` is kept when its 16-bit lane of a SplitMix64 word is at least
//! `round(p * 2^16)` (so the drop probability is `round(p * 2^16) / 2^16`, within 2^-17 of
//! `p`), the mask is never stored (backward regenerates it from the same seed), and the
//! scale, the cast and an optional residual add happen in the same pass. Chunk `c` of
//! `CHUNK` elements draws from stream `(seed, c)`; word `j` of a chunk feeds its elements
//! `4j..4j+4`, lowest 16 bits first. Results depend on the seed alone, never on threads.

use crate::error::Error;
use crate::rng::Rng;

/// Elements per parallel chunk (a multiple of 4: one word per four elements).
pub const CHUNK: usize = 1 << 14;
const _: () = assert!(CHUNK.is_multiple_of(BLOCK));

/// A bf16 value as its bit pattern (the upper half of an IEEE float32).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(transparent)]
pub struct Bf16(pub u16);

/// A storage type the kernels read and write: float32, or bf16 rounded to nearest even.
pub trait Elem: Copy + Send + Sync {
    /// Whether the storage is bf16 (else float32), for kernels that load it as vectors.
    const BF16: bool;
    fn to_f32(self) -> f32;
    fn from_f32(v: f32) -> Self;
}

impl Elem for f32 {
    const BF16: bool = false;
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self
    }
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        v
    }
}

impl Elem for Bf16 {
    const BF16: bool = true;
    #[inline(always)]
    fn to_f32(self) -> f32 {
        f32::from_bits(u32::from(self.0) << 16)
    }
    /// Round to nearest even, NaN to the canonical 0x7FC0: PyTorch's `c10::BFloat16`.
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        let bits = v.to_bits();
        if v.is_nan() {
            return Bf16(0x7fc0);
        }
        let bias = 0x7fff + ((bits >> 16) & 1);
        Bf16((bits.wrapping_add(bias) >> 16) as u16)
    }
}

/// The 16-bit threshold for drop probability `p`; errors unless 0 <= p < 1.
pub fn drop_threshold(p: f64) -> Result<u32, Error> {
    if !(0.0..1.0).contains(&p) {
        return Err(Error::InvalidOption {
            name: "p",
            reason: format!("dropout probability must be in [0, 1), got {p}"),
        });
    }
    Ok((p * 65536.0).round() as u32)
}

#[derive(Clone, Copy)]
pub(crate) struct Law {
    pub(crate) threshold: u32,
    pub(crate) scale: f32,
}

impl Law {
    pub(crate) fn new(p: f64) -> Result<Self, Error> {
        Ok(Law {
            threshold: drop_threshold(p)?,
            scale: (1.0 / (1.0 - p)) as f32,
        })
    }
}

/// `out[i] = input[i] * keep_i / (1 - p)`, converted to `O`: dropout's forward, and its
/// backward (the same mask applied to the gradient).
pub fn dropout<I: Elem, O: Elem>(
    input: &[I],
    out: &mut [O],
    p: f64,
    seed: u64,
) -> Result<(), Error> {
    check_same(input.len(), out.len(), "out")?;
    let law = Law::new(p)?;
    let chunks = out.chunks_mut(CHUNK).zip(input.chunks(CHUNK)).collect();
    crate::team::for_each(chunks, |c, (o, i): (&mut [O], &[I])| {
        let rng = Rng::stream(seed, c as u64, 0);
        #[cfg(target_arch = "x86_64")]
        if crate::isa::use_avx512() {
            // SAFETY: the CPU has the features the function is compiled for.
            return unsafe { scale_avx512(o, i, law, &rng) };
        }
        scale_chunk(o, i, law, &rng);
    });
    Ok(())
}

/// `out[i] = x[i] + h[i] * keep_i / (1 - p)`: a residual branch with dropout, one pass.
pub fn dropout_add<I: Elem>(
    x: &[f32],
    h: &[I],
    out: &mut [f32],
    p: f64,
    seed: u64,
) -> Result<(), Error> {
    check_same(x.len(), h.len(), "h")?;
    check_same(x.len(), out.len(), "out")?;
    let law = Law::new(p)?;
    let chunks = out
        .chunks_mut(CHUNK)
        .zip(x.chunks(CHUNK).zip(h.chunks(CHUNK)))
        .collect();
    crate::team::for_each(chunks, |c, (o, (xs, hs)): (&mut [f32], (&[f32], &[I]))| {
        let rng = Rng::stream(seed, c as u64, 0);
        #[cfg(target_arch = "x86_64")]
        if crate::isa::use_avx512() {
            // SAFETY: the CPU has the features the function is compiled for.
            return unsafe { add_avx512(o, xs, hs, law, &rng) };
        }
        add_chunk(o, xs, hs, law, &rng);
    });
    Ok(())
}

fn check_same(expected: usize, got: usize, field: &'static str) -> Result<(), Error> {
    crate::error::check_len(field, expected, got)
}

/// AVX-512 lets the 64-bit multiplies of the generator and the bf16 rounding vectorise
/// (about 3x faster than the baseline x86-64 build); the same loop, the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl")]
unsafe fn scale_avx512<I: Elem, O: Elem>(out: &mut [O], input: &[I], law: Law, rng: &Rng) {
    scale_chunk(out, input, law, rng);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl")]
unsafe fn add_avx512<I: Elem>(out: &mut [f32], x: &[f32], h: &[I], law: Law, rng: &Rng) {
    add_chunk(out, x, h, law, rng);
}

/// Elements per block: the 16-bit lanes of `BLOCK / 4` words are drawn into a stack buffer
/// first, then applied in a plain loop; both loops vectorise.
pub(crate) const BLOCK: usize = 256;

/// The 16-bit lanes for elements `start..start + BLOCK` of a chunk (word `j` feeds elements
/// `4j..4j+4`, lowest 16 bits first).
#[inline(always)]
pub(crate) fn lanes(rng: &Rng, start: usize) -> [u16; BLOCK] {
    let mut lanes = [0u16; BLOCK];
    for (w, quad) in lanes.chunks_exact_mut(4).enumerate() {
        let word = rng.peek((start / 4 + w) as u64);
        for (l, v) in quad.iter_mut().enumerate() {
            *v = (word >> (16 * l)) as u16;
        }
    }
    lanes
}

#[inline(always)]
pub(crate) fn factor(bits: u16, law: Law) -> f32 {
    if u32::from(bits) >= law.threshold {
        law.scale
    } else {
        0.0
    }
}

#[inline(always)]
fn scale_chunk<I: Elem, O: Elem>(out: &mut [O], input: &[I], law: Law, rng: &Rng) {
    for (b, (ob, ib)) in out.chunks_mut(BLOCK).zip(input.chunks(BLOCK)).enumerate() {
        let bits = lanes(rng, b * BLOCK);
        for ((o, &i), &m) in ob.iter_mut().zip(ib).zip(&bits) {
            *o = O::from_f32(i.to_f32() * factor(m, law));
        }
    }
}

#[inline(always)]
fn add_chunk<I: Elem>(out: &mut [f32], x: &[f32], h: &[I], law: Law, rng: &Rng) {
    let blocks = out
        .chunks_mut(BLOCK)
        .zip(x.chunks(BLOCK))
        .zip(h.chunks(BLOCK));
    for (b, ((ob, xb), hb)) in blocks.enumerate() {
        let bits = lanes(rng, b * BLOCK);
        for (((o, &xv), &hv), &m) in ob.iter_mut().zip(xb).zip(hb).zip(&bits) {
            *o = xv + hv.to_f32() * factor(m, law);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Slow reference: element by element, words drawn with `next_u64`.
    fn reference_factors(n: usize, p: f64, seed: u64) -> Vec<f32> {
        let law = Law::new(p).unwrap();
        let mut out = Vec::with_capacity(n);
        for c in 0..n.div_ceil(CHUNK) {
            let mut rng = Rng::stream(seed, c as u64, 0);
            let len = CHUNK.min(n - c * CHUNK);
            let mut word = 0;
            for k in 0..len {
                if k % 4 == 0 {
                    word = rng.next_u64();
                }
                let bits = ((word >> (16 * (k % 4))) & 0xffff) as u32;
                out.push(if bits >= law.threshold {
                    law.scale
                } else {
                    0.0
                });
            }
        }
        out
    }

    #[test]
    fn dropout_matches_reference_and_keeps_one_minus_p() {
        let n = 3 * CHUNK + 7;
        let input: Vec<f32> = (0..n).map(|i| (i % 13) as f32 - 6.0).collect();
        let mut out = vec![0f32; n];
        dropout(&input, &mut out, 0.1, 3).unwrap();
        let f = reference_factors(n, 0.1, 3);
        for i in 0..n {
            assert_eq!(out[i], input[i] * f[i], "element {i}");
        }
        let kept = f.iter().filter(|&&v| v != 0.0).count() as f64 / n as f64;
        assert!((kept - 0.9).abs() < 0.005, "{kept}");
    }

    #[test]
    fn dropout_add_and_bf16_round_trip() {
        let n = CHUNK + 5;
        let x: Vec<f32> = (0..n).map(|i| i as f32 * 0.5).collect();
        let h: Vec<Bf16> = (0..n)
            .map(|i| Bf16::from_f32(1.0 + i as f32 * 1e-3))
            .collect();
        let mut out = vec![0f32; n];
        dropout_add(&x, &h, &mut out, 0.3, 9).unwrap();
        let f = reference_factors(n, 0.3, 9);
        for i in 0..n {
            assert_eq!(out[i], x[i] + h[i].to_f32() * f[i], "element {i}");
        }
        let mut back = vec![Bf16::default(); n];
        dropout(&out, &mut back, 0.0, 1).unwrap();
        for i in 0..n {
            assert_eq!(back[i], Bf16::from_f32(out[i]));
        }
    }

    #[test]
    fn bf16_rounds_to_nearest_even_like_torch() {
        assert_eq!(Bf16::from_f32(1.0).0, 0x3f80);
        assert_eq!(Bf16::from_f32(f32::from_bits(0x3f80_8000)).0, 0x3f80); // tie -> even
        assert_eq!(Bf16::from_f32(f32::from_bits(0x3f81_8000)).0, 0x3f82); // tie -> even
        assert_eq!(Bf16::from_f32(f32::from_bits(0x3f80_8001)).0, 0x3f81);
        assert_eq!(Bf16::from_f32(f32::NAN).0, 0x7fc0);
        assert_eq!(Bf16(0xbf80).to_f32(), -1.0);
    }

    #[test]
    fn bad_p_and_lengths_error() {
        let mut out = vec![0f32; 4];
        assert!(dropout(&[1f32; 4], &mut out, 1.0, 1).is_err());
        assert!(dropout(&[1f32; 4], &mut out, -0.1, 1).is_err());
        assert!(dropout(&[1f32; 4], &mut out, f64::NAN, 1).is_err());
        assert!(dropout(&[1f32; 3], &mut out, 0.1, 1).is_err());
        assert!(dropout_add(&[1f32; 4], &[1f32; 3], &mut out, 0.1, 1).is_err());
    }

    #[test]
    fn same_seed_same_result_at_any_thread_count() {
        let input = vec![1f32; 100_003];
        let run = |threads: usize, seed: u64| {
            let mut out = vec![0f32; input.len()];
            crate::pool::install(threads, || dropout(&input, &mut out, 0.3, seed)).unwrap();
            out
        };
        assert_eq!(run(1, 5), run(4, 5));
        assert_ne!(run(1, 5), run(1, 6));
    }
}
