//! Row softmax fused with dropout, forward and backward, for the CDT trainer's attention.
//!
//! Torch's CPU path for attention weights under bf16 autocast is five passes: cast the
//! scores to float32, softmax (slow on rows as short as CDT's 40 keys), dropout, and in
//! backward dropout again, softmax backward and a cast back. Here each direction is one
//! pass over rows of `n` values. The mask is exactly [`crate::masks::dropout`]'s for the
//! same seed (element `i` of the flat array draws from chunk stream `i / CHUNK`), so the
//! fused and unfused paths drop the same weights. The softmax accumulates in float32 and
//! its `exp` is Cephes' polynomial (within 2 ulp of the true value; results below
//! e^-87 flush to zero, which a row sum of at least 1 cannot notice).

use crate::error::Error;
use crate::masks::{factor, Elem, Law, CHUNK};
use crate::rng::Rng;

/// `scores` (rows of `n`) becomes `dropout(softmax(scores))` in place; `probs` gets the
/// softmax itself in float32, which the backward pass needs.
pub fn softmax_dropout<E: Elem>(
    scores: &mut [E],
    probs: &mut [f32],
    n: usize,
    p: f64,
    seed: u64,
) -> Result<(), Error> {
    crate::error::check_rows("n", scores.len(), n)?;
    crate::error::check_len("probs", scores.len(), probs.len())?;
    let law = Law::new(p)?;
    let step = task_len(n);
    let tasks = scores
        .chunks_mut(step)
        .zip(probs.chunks_mut(step))
        .collect();
    crate::team::for_each(tasks, |t, (s, pr): (&mut [E], &mut [f32])| {
        let start = t * step;
        #[cfg(target_arch = "x86_64")]
        if crate::isa::use_avx512() {
            // SAFETY: the CPU has the features the function is compiled for.
            return unsafe { avx512::forward(s, pr, n, start, law, seed) };
        }
        forward_task(s, pr, n, start, law, seed);
    });
    Ok(())
}

/// The gradient of the scores from the gradient of the dropped weights:
/// `out = probs * (g - Σ g·probs)` per row, where `g = grad * mask / (1 - p)`.
pub fn softmax_dropout_backward<G: Elem, O: Elem>(
    grad: &[G],
    probs: &[f32],
    out: &mut [O],
    n: usize,
    p: f64,
    seed: u64,
) -> Result<(), Error> {
    crate::error::check_rows("n", grad.len(), n)?;
    crate::error::check_len("probs", grad.len(), probs.len())?;
    crate::error::check_len("out", grad.len(), out.len())?;
    let law = Law::new(p)?;
    let step = task_len(n);
    let tasks = out
        .chunks_mut(step)
        .zip(grad.chunks(step).zip(probs.chunks(step)))
        .collect();
    crate::team::for_each(tasks, |t, (o, (g, pr)): (&mut [O], (&[G], &[f32]))| {
        let start = t * step;
        #[cfg(target_arch = "x86_64")]
        if crate::isa::use_avx512() {
            // SAFETY: the CPU has the features the function is compiled for.
            return unsafe { avx512::backward(g, pr, o, n, start, law, seed) };
        }
        backward_task(g, pr, o, n, start, law, seed);
    });
    Ok(())
}

/// Elements per parallel task: whole rows, about one mask chunk's worth.
fn task_len(n: usize) -> usize {
    (CHUNK / n).max(1) * n
}

/// The mask lanes of elements `start..start + len` of the flat array, as `dropout` draws
/// them.
#[inline(always)]
fn task_lanes(seed: u64, start: usize, len: usize) -> Vec<u16> {
    let first = start & !3;
    let mut buf = vec![0u16; (start + len - first + 3) & !3];
    let mut e = first;
    let mut rest = &mut buf[..];
    while !rest.is_empty() {
        // Chunk boundaries are multiples of 4, so every segment holds whole words.
        let c = e / CHUNK;
        let seg = ((c + 1) * CHUNK - e).min(rest.len());
        let rng = Rng::stream(seed, c as u64, 0);
        let w0 = ((e % CHUNK) / 4) as u64;
        let (head, tail) = rest.split_at_mut(seg);
        for (w, quad) in head.chunks_exact_mut(4).enumerate() {
            let word = rng.peek(w0 + w as u64);
            for (l, v) in quad.iter_mut().enumerate() {
                *v = (word >> (16 * l)) as u16;
            }
        }
        e += seg;
        rest = tail;
    }
    // Words begin on multiples of 4; drop the lanes before `start`.
    buf.drain(..start - first);
    buf.truncate(len);
    buf
}

#[inline(always)]
fn forward_task<E: Elem>(
    scores: &mut [E],
    probs: &mut [f32],
    n: usize,
    start: usize,
    law: Law,
    seed: u64,
) {
    let lanes = task_lanes(seed, start, scores.len());
    let rows = scores
        .chunks_exact_mut(n)
        .zip(probs.chunks_exact_mut(n))
        .zip(lanes.chunks_exact(n));
    for ((row, pr), mask) in rows {
        for (q, s) in pr.iter_mut().zip(row.iter()) {
            *q = s.to_f32();
        }
        let max = max_of(pr);
        for q in pr.iter_mut() {
            *q = exp(*q - max);
        }
        let inv = 1.0 / sum_of(pr);
        for ((q, o), &m) in pr.iter_mut().zip(row.iter_mut()).zip(mask) {
            *q *= inv;
            *o = E::from_f32(*q * factor(m, law));
        }
    }
}

#[inline(always)]
fn backward_task<G: Elem, O: Elem>(
    grad: &[G],
    probs: &[f32],
    out: &mut [O],
    n: usize,
    start: usize,
    law: Law,
    seed: u64,
) {
    let lanes = task_lanes(seed, start, grad.len());
    let rows = out
        .chunks_exact_mut(n)
        .zip(grad.chunks_exact(n).zip(probs.chunks_exact(n)))
        .zip(lanes.chunks_exact(n));
    for ((o, (g, pr)), mask) in rows {
        let mut acc = [0f32; LANES];
        let mut it = g.chunks_exact(LANES).zip(pr.chunks_exact(LANES));
        let mut mi = mask.chunks_exact(LANES);
        for ((gc, pc), mc) in (&mut it).zip(&mut mi) {
            for i in 0..LANES {
                acc[i] += gc[i].to_f32() * factor(mc[i], law) * pc[i];
            }
        }
        let done = n - n % LANES;
        for (a, i) in acc.iter_mut().zip(done..n) {
            *a += g[i].to_f32() * factor(mask[i], law) * pr[i];
        }
        let dot = tree(acc, |a, b| a + b);
        for (((o, &gv), &q), &m) in o.iter_mut().zip(g).zip(pr).zip(mask) {
            *o = O::from_f32(q * (gv.to_f32() * factor(m, law) - dot));
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512;

/// Independent accumulators per reduction: one 512-bit register of float32.
const LANES: usize = 16;

#[inline(always)]
fn max_of(v: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; LANES];
    let mut it = v.chunks_exact(LANES);
    for c in &mut it {
        for i in 0..LANES {
            acc[i] = acc[i].max(c[i]);
        }
    }
    for (a, &x) in acc.iter_mut().zip(it.remainder()) {
        *a = a.max(x);
    }
    tree(acc, f32::max)
}

#[inline(always)]
fn sum_of(v: &[f32]) -> f32 {
    let mut acc = [0f32; LANES];
    let mut it = v.chunks_exact(LANES);
    for c in &mut it {
        for i in 0..LANES {
            acc[i] += c[i];
        }
    }
    for (a, &x) in acc.iter_mut().zip(it.remainder()) {
        *a += x;
    }
    tree(acc, |a, b| a + b)
}

/// Folds the accumulators pairwise, halves at a time, which vectorises (a left-to-right
/// fold would be a chain of scalar operations).
#[inline(always)]
fn tree(mut acc: [f32; LANES], f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut width = LANES / 2;
    while width > 0 {
        for i in 0..width {
            acc[i] = f(acc[i], acc[i + width]);
        }
        width /= 2;
    }
    acc[0]
}

/// e^x for x <= 88 (NaN stays NaN), branch-free so that row loops vectorise: Cephes'
/// `expf` with the exponent split off by the 1.5·2^23 rounding trick.
#[inline(always)]
fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const ROUND: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer
    let under = x < -87.0;
    let xc = if x > 88.0 { 88.0 } else { x };
    let xc = if under { -87.0 } else { xc };
    let t = xc * LOG2E + ROUND;
    let k = t - ROUND;
    let r = (xc - k * LN2_HI) - k * LN2_LO;
    let poly =
        (((((1.987_569_2e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
            + 1.666_666_5e-1)
            * r
            + 5e-1)
            * (r * r)
            + r
            + 1.0;
    let pow2 = f32::from_bits(((t.to_bits() as i32 - ROUND.to_bits() as i32 + 127) << 23) as u32);
    if under {
        0.0
    } else {
        poly * pow2
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::masks::{dropout, Bf16};

    /// Slow reference: float64 softmax per row of the float32 differences `x - max` (that
    /// rounding is the float32 softmax's own), mask from `dropout` applied to ones.
    fn reference(scores: &[f32], n: usize, p: f64, seed: u64) -> (Vec<f64>, Vec<f64>) {
        let mut f = vec![0f32; scores.len()];
        dropout(&vec![1f32; scores.len()], &mut f, p, seed).unwrap();
        let mut probs = Vec::new();
        for row in scores.chunks(n) {
            let m = row.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
            let e: Vec<f64> = row.iter().map(|&x| ((x - m) as f64).exp()).collect();
            let s: f64 = e.iter().sum();
            probs.extend(e.iter().map(|v| v / s));
        }
        let dropped = probs.iter().zip(&f).map(|(q, &k)| q * k as f64).collect();
        (probs, dropped)
    }

    fn scores(len: usize, n: usize) -> Vec<f32> {
        let mut rng = Rng::stream(7, 0, 0);
        (0..len)
            .map(|i| {
                // a causal pattern: the upper triangle of each 40-row block is masked
                if i % n > (i / n) % n {
                    f32::NEG_INFINITY
                } else {
                    (rng.uniform() * 16.0 - 8.0) as f32
                }
            })
            .collect()
    }

    #[test]
    fn exp_is_within_two_ulp() {
        let mut x = -87.0f32;
        while x <= 88.0 {
            let want = (x as f64).exp();
            let got = exp(x) as f64;
            let ulp = (want as f32).abs() * f32::EPSILON;
            assert!(
                (got - want).abs() <= 2.0 * ulp as f64,
                "x={x}: {got} vs {want}"
            );
            x += 0.013;
        }
        assert_eq!(exp(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp(-100.0), 0.0);
        assert!(exp(f32::NAN).is_nan());
    }

    fn assert_forward_close(probs: &[f32], w: &[f32], want: &(Vec<f64>, Vec<f64>), what: &str) {
        let close = |got: f32, want: f64| (got as f64 - want).abs() <= 6e-7 * want + 1e-30;
        for i in 0..probs.len() {
            assert!(
                close(probs[i], want.0[i]),
                "{what} probs[{i}]: {} vs {}",
                probs[i],
                want.0[i]
            );
            assert!(
                close(w[i], want.1[i]),
                "{what} weights[{i}]: {} vs {}",
                w[i],
                want.1[i]
            );
        }
    }

    #[test]
    fn forward_matches_reference_across_chunk_boundaries() {
        for &n in &[40usize, 7, 1, 33] {
            let len = n * (3 * CHUNK / n + 5);
            let s = scores(len, n);
            let want = reference(&s, n, 0.1, 11);
            let mut w = s.clone();
            let mut probs = vec![0f32; len];
            softmax_dropout(&mut w, &mut probs, n, 0.1, 11).unwrap();
            assert_forward_close(&probs, &w, &want, &format!("n={n}"));
            // The portable rows (what CPUs without AVX-512 run), as one task.
            let mut w = s.clone();
            softmax_dropout_portable(&mut w, &mut probs, n, 0.1, 11);
            assert_forward_close(&probs, &w, &want, &format!("portable n={n}"));
        }
    }

    fn softmax_dropout_portable(w: &mut [f32], probs: &mut [f32], n: usize, p: f64, seed: u64) {
        forward_task(w, probs, n, 0, Law::new(p).unwrap(), seed);
    }

    #[test]
    fn forward_in_bf16_rounds_the_float32_result() {
        let n = 40;
        let s = scores(n * 1000, n);
        let mut wf = s.clone();
        let mut pf = vec![0f32; s.len()];
        softmax_dropout(&mut wf, &mut pf, n, 0.2, 3).unwrap();
        let mut wb: Vec<Bf16> = s.iter().map(|&v| Bf16::from_f32(v)).collect();
        let sb: Vec<f32> = wb.iter().map(|v| v.to_f32()).collect();
        let mut pb = vec![0f32; s.len()];
        softmax_dropout(&mut wb, &mut pb, n, 0.2, 3).unwrap();
        let mut wref = sb.clone();
        let mut pref = vec![0f32; s.len()];
        softmax_dropout(&mut wref, &mut pref, n, 0.2, 3).unwrap();
        assert_eq!(pb, pref);
        for i in 0..s.len() {
            assert_eq!(wb[i], Bf16::from_f32(wref[i]));
        }
    }

    #[test]
    fn backward_matches_reference() {
        let n = 40;
        let len = n * (CHUNK / n * 2 + 3);
        let s = scores(len, n);
        let (probs, _) = reference(&s, n, 0.3, 5);
        let p32: Vec<f32> = probs.iter().map(|&v| v as f32).collect();
        let mut rng = Rng::stream(9, 0, 0);
        let grad: Vec<f32> = (0..len).map(|_| rng.uniform() as f32 - 0.5).collect();
        let mut f = vec![0f32; len];
        dropout(&vec![1f32; len], &mut f, 0.3, 5).unwrap();
        let mut out = vec![0f32; len];
        let mut portable = vec![0f32; len];
        softmax_dropout_backward(&grad, &p32, &mut out, n, 0.3, 5).unwrap();
        backward_task(&grad, &p32, &mut portable, n, 0, Law::new(0.3).unwrap(), 5);
        for r in 0..len / n {
            let row = r * n..(r + 1) * n;
            let g: Vec<f64> = row.clone().map(|i| grad[i] as f64 * f[i] as f64).collect();
            let dot: f64 = row.clone().zip(&g).map(|(i, gv)| gv * p32[i] as f64).sum();
            for (j, i) in row.enumerate() {
                let want = p32[i] as f64 * (g[j] - dot);
                assert!((out[i] as f64 - want).abs() <= 1e-6, "out[{i}]");
                assert!((portable[i] as f64 - want).abs() <= 1e-6, "portable[{i}]");
            }
        }
    }

    #[test]
    fn same_result_at_any_thread_count_and_bad_shapes_error() {
        let n = 40;
        let s = scores(n * 2000, n);
        let run = |threads: usize| {
            let mut w = s.clone();
            let mut probs = vec![0f32; s.len()];
            crate::pool::install(threads, || {
                softmax_dropout(&mut w, &mut probs, n, 0.1, 2).unwrap()
            });
            (w, probs)
        };
        assert_eq!(run(1), run(3));
        let mut w = vec![0f32; 10];
        let mut probs = vec![0f32; 10];
        assert!(softmax_dropout(&mut w, &mut probs, 3, 0.1, 1).is_err());
        assert!(softmax_dropout(&mut w, &mut probs, 0, 0.1, 1).is_err());
        assert!(softmax_dropout(&mut w, &mut probs[..9], 5, 0.1, 1).is_err());
        assert!(softmax_dropout(&mut w, &mut probs, 5, 1.0, 1).is_err());
        let mut out = vec![0f32; 9];
        assert!(softmax_dropout_backward(&w, &probs, &mut out, 5, 0.1, 1).is_err());
    }
}
