//! Dropout keep-masks for the CDT trainer, drawn in parallel from counter-based streams.
//!
//! On CPU, torch's dropout draws one MT19937 Bernoulli per element (about 9 ns); here one
//! SplitMix64 word feeds four elements, each kept when its 16-bit lane is at least
//! `round(p * 2^16)`. The drop probability is therefore `round(p * 2^16) / 2^16`, within
//! 2^-17 of `p`. Chunk `i` draws from stream `(seed, i)`, so the mask depends on the seed
//! alone, never on the thread count.

use rayon::prelude::*;

use crate::error::Error;
use crate::rng::Rng;

/// Elements per parallel chunk (a multiple of 4: one word per four elements).
const CHUNK: usize = 1 << 14;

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

/// Fill `out` with 0 (dropped) or 1 (kept); the caller scales kept values by 1 / (1 - p).
/// One byte per element keeps the mask a quarter the size of a float one.
pub fn keep_mask(out: &mut [u8], p: f64, seed: u64) -> Result<(), Error> {
    let threshold = drop_threshold(p)?;
    out.par_chunks_mut(CHUNK)
        .enumerate()
        .for_each(|(i, chunk)| fill_chunk(chunk, threshold, Rng::stream(seed, i as u64, 0)));
    Ok(())
}

fn fill_chunk(chunk: &mut [u8], threshold: u32, rng: Rng) {
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx512dq") {
        // SAFETY: the CPU has the features the function is compiled for.
        unsafe { fill_avx512(chunk, threshold, &rng) };
        return;
    }
    fill_lanes(chunk, threshold, &rng);
}

/// `fill_lanes` compiled for AVX-512 (64-bit multiplies vectorise there): about 3x faster.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq")]
unsafe fn fill_avx512(chunk: &mut [u8], threshold: u32, rng: &Rng) {
    fill_lanes(chunk, threshold, rng);
}

/// Word `j` of the stream feeds elements `4j..4j+4`, lowest 16 bits first.
#[inline(always)]
fn fill_lanes(chunk: &mut [u8], threshold: u32, rng: &Rng) {
    let done = chunk.len() / 4;
    let mut quads = chunk.chunks_exact_mut(4);
    for (j, quad) in (&mut quads).enumerate() {
        let word = rng.peek(j as u64);
        for (lane, v) in quad.iter_mut().enumerate() {
            let bits = ((word >> (16 * lane)) & 0xffff) as u32;
            *v = u8::from(bits >= threshold);
        }
    }
    let word = rng.peek(done as u64);
    for (lane, v) in quads.into_remainder().iter_mut().enumerate() {
        let bits = ((word >> (16 * lane)) & 0xffff) as u32;
        *v = u8::from(bits >= threshold);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_about_one_minus_p() {
        let mut out = vec![7u8; 1 << 20];
        keep_mask(&mut out, 0.1, 3).unwrap();
        let kept = out.iter().filter(|&&v| v == 1).count() as f64 / out.len() as f64;
        assert!((kept - 0.9).abs() < 0.002, "{kept}");
        assert!(out.iter().all(|&v| v <= 1));
    }

    #[test]
    fn zero_p_keeps_all_and_bad_p_errors() {
        let mut out = vec![0u8; 100];
        keep_mask(&mut out, 0.0, 1).unwrap();
        assert!(out.iter().all(|&v| v == 1));
        assert!(keep_mask(&mut out, 1.0, 1).is_err());
        assert!(keep_mask(&mut out, -0.1, 1).is_err());
        assert!(keep_mask(&mut out, f64::NAN, 1).is_err());
    }

    #[test]
    fn vectorised_path_equals_sequential_draws() {
        // Element 4j + l is lane l of the j-th `next_u64` of chunk i's stream.
        let mut out = vec![0u8; CHUNK + 7];
        keep_mask(&mut out, 0.4, 11).unwrap();
        let t = drop_threshold(0.4).unwrap();
        for (i, chunk) in out.chunks(CHUNK).enumerate() {
            let mut rng = Rng::stream(11, i as u64, 0);
            for (j, quad) in chunk.chunks(4).enumerate() {
                let word = rng.next_u64();
                for (l, &v) in quad.iter().enumerate() {
                    let keep = ((word >> (16 * l)) & 0xffff) as u32 >= t;
                    assert_eq!(v, u8::from(keep), "chunk {i} word {j} lane {l}");
                }
            }
        }
    }

    #[test]
    fn same_seed_same_mask_at_any_thread_count() {
        let run = |threads: usize, seed: u64| {
            let mut out = vec![0u8; 100_003];
            crate::pool::install(threads, || keep_mask(&mut out, 0.3, seed)).unwrap();
            out
        };
        assert_eq!(run(1, 5), run(4, 5));
        assert_ne!(run(1, 5), run(1, 6));
    }
}
