//! LayerNorm over rows of float32, forward and backward, for the CDT trainer.
//!
//! Under bf16 autocast torch runs LayerNorm in float32, writes a float32 output and casts
//! it to bf16 for the next matmul; in backward it casts the bf16 gradient back and reduces
//! the weight gradients in a pass of its own. Here the forward writes the matmul's bf16
//! input directly, and the backward reads the bf16 gradient and sums the weight gradients
//! per task as it goes (tasks are summed in order, so results do not depend on threads).

use crate::error::Error;
use crate::masks::Elem;

/// Rows per parallel task.
const TASK_ROWS: usize = 64;

/// Row statistics saved by the forward pass for the backward one.
pub struct Moments<'a> {
    pub mean: &'a [f32],
    pub rstd: &'a [f32],
}

/// `out = (x - mean) / sqrt(var + eps) * gamma + beta` per row of `d`; writes each row's
/// mean and 1 / sqrt(var + eps) (biased variance, as torch).
pub fn layer_norm<O: Elem>(
    x: &[f32],
    d: usize,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    out: &mut [O],
    mean: &mut [f32],
    rstd: &mut [f32],
) -> Result<(), Error> {
    let rows = crate::error::check_rows("d", x.len(), d)?;
    crate::error::check_len("gamma", d, gamma.len())?;
    crate::error::check_len("beta", d, beta.len())?;
    crate::error::check_len("out", x.len(), out.len())?;
    crate::error::check_len("mean", rows, mean.len())?;
    crate::error::check_len("rstd", rows, rstd.len())?;
    let step = TASK_ROWS * d;
    let tasks = x
        .chunks(step)
        .zip(out.chunks_mut(step))
        .zip(mean.chunks_mut(TASK_ROWS).zip(rstd.chunks_mut(TASK_ROWS)))
        .collect();
    type Task<'a, O> = ((&'a [f32], &'a mut [O]), (&'a mut [f32], &'a mut [f32]));
    crate::team::for_each(tasks, |_, ((xs, os), (ms, rs)): Task<'_, O>| {
        #[cfg(target_arch = "x86_64")]
        if crate::isa::use_avx512() {
            // SAFETY: the CPU has the features the function is compiled for.
            return unsafe { avx512::forward(xs, d, gamma, beta, eps, os, ms, rs) };
        }
        forward_rows(xs, d, gamma, beta, eps, os, ms, rs);
    });
    Ok(())
}

/// Gradients of `layer_norm`: `dx` (float32, like x), and `dgamma`, `dbeta` (overwritten).
pub fn layer_norm_backward<G: Elem>(
    dy: &[G],
    x: &[f32],
    d: usize,
    gamma: &[f32],
    moments: Moments<'_>,
    dx: &mut [f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) -> Result<(), Error> {
    let rows = crate::error::check_rows("d", x.len(), d)?;
    crate::error::check_len("gamma", d, gamma.len())?;
    crate::error::check_len("dgamma", d, dgamma.len())?;
    crate::error::check_len("dy", x.len(), dy.len())?;
    crate::error::check_len("dx", x.len(), dx.len())?;
    crate::error::check_len("dbeta", d, dbeta.len())?;
    crate::error::check_len("mean", rows, moments.mean.len())?;
    crate::error::check_len("rstd", rows, moments.rstd.len())?;
    let step = TASK_ROWS * d;
    let n_tasks = rows.div_ceil(TASK_ROWS);
    // Per task: d partial sums of dy·x̂, then d of dy.
    let mut partial = vec![0f32; n_tasks * 2 * d];
    let tasks = dy
        .chunks(step)
        .zip(x.chunks(step))
        .zip(dx.chunks_mut(step))
        .zip(
            moments
                .mean
                .chunks(TASK_ROWS)
                .zip(moments.rstd.chunks(TASK_ROWS)),
        )
        .zip(partial.chunks_mut(2 * d))
        .collect();
    type Task<'a, G> = (
        (
            ((&'a [G], &'a [f32]), &'a mut [f32]),
            (&'a [f32], &'a [f32]),
        ),
        &'a mut [f32],
    );
    crate::team::for_each(
        tasks,
        |_, ((((g, xs), dxs), (ms, rs)), part): Task<'_, G>| {
            #[cfg(target_arch = "x86_64")]
            if crate::isa::use_avx512() {
                // SAFETY: the CPU has the features the function is compiled for.
                return unsafe { avx512::backward(g, xs, d, gamma, ms, rs, dxs, part) };
            }
            backward_rows(g, xs, d, gamma, ms, rs, dxs, part);
        },
    );
    dgamma.fill(0.0);
    dbeta.fill(0.0);
    for part in partial.chunks(2 * d) {
        for (s, &p) in dgamma.iter_mut().zip(&part[..d]) {
            *s += p;
        }
        for (s, &p) in dbeta.iter_mut().zip(&part[d..]) {
            *s += p;
        }
    }
    Ok(())
}

/// The portable rows of `layer_norm` (CPUs without AVX-512).
fn forward_rows<O: Elem>(
    xs: &[f32],
    d: usize,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    os: &mut [O],
    ms: &mut [f32],
    rs: &mut [f32],
) {
    for (((xr, or), m), r) in xs.chunks(d).zip(os.chunks_mut(d)).zip(ms).zip(rs) {
        let mu = xr.iter().sum::<f32>() / d as f32;
        let var = xr.iter().map(|&v| (v - mu) * (v - mu)).sum::<f32>() / d as f32;
        let inv = 1.0 / (var + eps).sqrt();
        for (((o, &v), &g), &b) in or.iter_mut().zip(xr).zip(gamma).zip(beta) {
            *o = O::from_f32((v - mu) * inv * g + b);
        }
        (*m, *r) = (mu, inv);
    }
}

/// The portable rows of `layer_norm_backward`; `part` gets this task's d sums of dy·x̂,
/// then d of dy.
fn backward_rows<G: Elem>(
    g: &[G],
    xs: &[f32],
    d: usize,
    gamma: &[f32],
    ms: &[f32],
    rs: &[f32],
    dxs: &mut [f32],
    part: &mut [f32],
) {
    let (pg, pb) = part.split_at_mut(d);
    let rows = g.chunks(d).zip(xs.chunks(d)).zip(dxs.chunks_mut(d));
    for (((gr, xr), dxr), (&mu, &inv)) in rows.zip(ms.iter().zip(rs)) {
        // c1 = mean(dy·γ·x̂), c2 = mean(dy·γ)
        let (mut c1, mut c2) = (0f32, 0f32);
        let sums = pg.iter_mut().zip(pb.iter_mut());
        for (((&gv, &v), &w), (sg, sb)) in gr.iter().zip(xr).zip(gamma).zip(sums) {
            let (gv, xhat) = (gv.to_f32(), (v - mu) * inv);
            c1 += gv * w * xhat;
            c2 += gv * w;
            *sg += gv * xhat;
            *sb += gv;
        }
        let (c1, c2) = (c1 / d as f32, c2 / d as f32);
        for (((o, &gv), &v), &w) in dxr.iter_mut().zip(gr).zip(xr).zip(gamma) {
            let xhat = (v - mu) * inv;
            *o = inv * (gv.to_f32() * w - c2 - xhat * c1);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    //! The rows with AVX-512 intrinsics: the row sums stay in registers.

    use std::arch::x86_64::*;

    use crate::masks::Elem;
    use crate::simd::{load, steps, store};

    #[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl")]
    pub(super) unsafe fn forward<O: Elem>(
        xs: &[f32],
        d: usize,
        gamma: &[f32],
        beta: &[f32],
        eps: f32,
        os: &mut [O],
        ms: &mut [f32],
        rs: &mut [f32],
    ) {
        let scale = _mm512_set1_ps(1.0 / d as f32);
        // SAFETY: every row holds d elements of xs and os; masks stop at the row end.
        unsafe {
            let (x, o) = (xs.as_ptr(), os.as_mut_ptr());
            let (w, b) = (gamma.as_ptr(), beta.as_ptr());
            for (r, (m, inv)) in ms.iter_mut().zip(rs.iter_mut()).enumerate() {
                let mut vsum = _mm512_setzero_ps();
                for (j, k) in steps(r, d) {
                    vsum = _mm512_add_ps(vsum, _mm512_maskz_loadu_ps(k, x.add(j)));
                }
                let mu = _mm512_set1_ps(_mm512_reduce_add_ps(_mm512_mul_ps(vsum, scale)));
                let mut vvar = _mm512_setzero_ps();
                for (j, k) in steps(r, d) {
                    let dev = _mm512_maskz_sub_ps(k, _mm512_maskz_loadu_ps(k, x.add(j)), mu);
                    vvar = _mm512_fmadd_ps(dev, dev, vvar);
                }
                let var = _mm512_reduce_add_ps(_mm512_mul_ps(vvar, scale));
                let rstd = 1.0 / (var + eps).sqrt();
                let vr = _mm512_set1_ps(rstd);
                for (j, k) in steps(r, d) {
                    let c = j - r * d;
                    let xhat =
                        _mm512_mul_ps(_mm512_sub_ps(_mm512_maskz_loadu_ps(k, x.add(j)), mu), vr);
                    let y = _mm512_fmadd_ps(
                        xhat,
                        _mm512_maskz_loadu_ps(k, w.add(c)),
                        _mm512_maskz_loadu_ps(k, b.add(c)),
                    );
                    store(o.add(j), k, y);
                }
                (*m, *inv) = (_mm512_cvtss_f32(mu), rstd);
            }
        }
    }

    #[target_feature(enable = "avx512f,avx512dq,avx512bw,avx512vl")]
    pub(super) unsafe fn backward<G: Elem>(
        g: &[G],
        xs: &[f32],
        d: usize,
        gamma: &[f32],
        ms: &[f32],
        rs: &[f32],
        dxs: &mut [f32],
        part: &mut [f32],
    ) {
        let scale = _mm512_set1_ps(1.0 / d as f32);
        // SAFETY: as in `forward`; `part` holds 2d sums.
        unsafe {
            let (gp, x, dx, w) = (g.as_ptr(), xs.as_ptr(), dxs.as_mut_ptr(), gamma.as_ptr());
            let (pg, pb) = (part.as_mut_ptr(), part.as_mut_ptr().add(d));
            for (r, (&mu, &inv)) in ms.iter().zip(rs).enumerate() {
                let (mu, inv) = (_mm512_set1_ps(mu), _mm512_set1_ps(inv));
                let (mut c1, mut c2) = (_mm512_setzero_ps(), _mm512_setzero_ps());
                for (j, k) in steps(r, d) {
                    let c = j - r * d;
                    let gv = load(gp.add(j), k);
                    let xhat =
                        _mm512_mul_ps(_mm512_sub_ps(_mm512_maskz_loadu_ps(k, x.add(j)), mu), inv);
                    let gw = _mm512_mul_ps(gv, _mm512_maskz_loadu_ps(k, w.add(c)));
                    c1 = _mm512_fmadd_ps(gw, xhat, c1);
                    c2 = _mm512_add_ps(c2, gw);
                    let sg = _mm512_fmadd_ps(gv, xhat, _mm512_maskz_loadu_ps(k, pg.add(c)));
                    _mm512_mask_storeu_ps(pg.add(c), k, sg);
                    let sb = _mm512_add_ps(gv, _mm512_maskz_loadu_ps(k, pb.add(c)));
                    _mm512_mask_storeu_ps(pb.add(c), k, sb);
                }
                let c1 = _mm512_set1_ps(_mm512_reduce_add_ps(_mm512_mul_ps(c1, scale)));
                let c2 = _mm512_set1_ps(_mm512_reduce_add_ps(_mm512_mul_ps(c2, scale)));
                for (j, k) in steps(r, d) {
                    let c = j - r * d;
                    let gw = _mm512_mul_ps(load(gp.add(j), k), _mm512_maskz_loadu_ps(k, w.add(c)));
                    let xhat =
                        _mm512_mul_ps(_mm512_sub_ps(_mm512_maskz_loadu_ps(k, x.add(j)), mu), inv);
                    let v = _mm512_sub_ps(_mm512_sub_ps(gw, c2), _mm512_mul_ps(xhat, c1));
                    _mm512_mask_storeu_ps(dx.add(j), k, _mm512_mul_ps(inv, v));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::masks::Bf16;
    use crate::rng::Rng;

    fn data(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = Rng::stream(seed, 0, 0);
        (0..n).map(|_| (rng.uniform() * 6.0 - 2.0) as f32).collect()
    }

    /// Slow reference in float64: outputs, dx, dgamma, dbeta.
    fn reference(
        x: &[f32],
        d: usize,
        w: &[f32],
        b: &[f32],
        dy: &[f32],
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
        let (mut y, mut dx) = (Vec::new(), Vec::new());
        let (mut dw, mut db) = (vec![0f64; d], vec![0f64; d]);
        for (xr, gr) in x.chunks(d).zip(dy.chunks(d)) {
            let mu = xr.iter().map(|&v| v as f64).sum::<f64>() / d as f64;
            let var = xr.iter().map(|&v| (v as f64 - mu).powi(2)).sum::<f64>() / d as f64;
            let inv = 1.0 / (var + 1e-5).sqrt();
            let xhat: Vec<f64> = xr.iter().map(|&v| (v as f64 - mu) * inv).collect();
            let gw: Vec<f64> = (0..d).map(|j| gr[j] as f64 * w[j] as f64).collect();
            let c1 = (0..d).map(|j| gw[j] * xhat[j]).sum::<f64>() / d as f64;
            let c2 = gw.iter().sum::<f64>() / d as f64;
            for j in 0..d {
                y.push(xhat[j] * w[j] as f64 + b[j] as f64);
                dx.push(inv * (gw[j] - c2 - xhat[j] * c1));
                dw[j] += gr[j] as f64 * xhat[j];
                db[j] += gr[j] as f64;
            }
        }
        (y, dx, dw, db)
    }

    fn close(got: &[f32], want: &[f64], tol: f64, what: &str) {
        for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
            assert!(
                (g as f64 - w).abs() <= tol * (1.0 + w.abs()),
                "{what}[{i}]: {g} vs {w}"
            );
        }
    }

    #[test]
    fn forward_and_backward_match_float64_reference_on_both_paths() {
        for &d in &[128usize, 20, 7] {
            let rows = 3 * TASK_ROWS + 5;
            let (x, dy) = (data(rows * d, 1), data(rows * d, 2));
            let (w, b) = (data(d, 3), data(d, 4));
            let (y_ref, dx_ref, dw_ref, db_ref) = reference(&x, d, &w, &b, &dy);
            let (mut y, mut mean, mut rstd) =
                (vec![0f32; x.len()], vec![0f32; rows], vec![0f32; rows]);
            layer_norm(&x, d, &w, &b, 1e-5, &mut y, &mut mean, &mut rstd).unwrap();
            close(&y, &y_ref, 2e-6, &format!("y d={d}"));
            let (mut dx, mut dw, mut db) = (vec![0f32; x.len()], vec![0f32; d], vec![0f32; d]);
            let moments = Moments {
                mean: &mean,
                rstd: &rstd,
            };
            layer_norm_backward(&dy, &x, d, &w, moments, &mut dx, &mut dw, &mut db).unwrap();
            close(&dx, &dx_ref, 1e-5, &format!("dx d={d}"));
            close(&dw, &dw_ref, 1e-5, &format!("dgamma d={d}"));
            close(&db, &db_ref, 1e-5, &format!("dbeta d={d}"));
            // The portable rows (what CPUs without AVX-512 run), as one task.
            let (mut yp, mut mp, mut rp) =
                (vec![0f32; x.len()], vec![0f32; rows], vec![0f32; rows]);
            forward_rows(&x, d, &w, &b, 1e-5, &mut yp, &mut mp, &mut rp);
            close(&yp, &y_ref, 2e-6, &format!("portable y d={d}"));
            let mut dxp = vec![0f32; x.len()];
            let mut part = vec![0f32; 2 * d];
            backward_rows(&dy, &x, d, &w, &mp, &rp, &mut dxp, &mut part);
            close(&dxp, &dx_ref, 1e-5, &format!("portable dx d={d}"));
            close(&part[..d], &dw_ref, 1e-5, &format!("portable dgamma d={d}"));
            close(&part[d..], &db_ref, 1e-5, &format!("portable dbeta d={d}"));
        }
    }

    #[test]
    fn bf16_output_and_gradient_and_thread_independence() {
        let (d, rows) = (128, 300);
        let (x, w, b) = (data(rows * d, 5), data(d, 6), data(d, 7));
        let mut yf = vec![0f32; x.len()];
        let mut yb = vec![Bf16::default(); x.len()];
        let (mut m, mut r) = (vec![0f32; rows], vec![0f32; rows]);
        layer_norm(&x, d, &w, &b, 1e-5, &mut yf, &mut m, &mut r).unwrap();
        layer_norm(&x, d, &w, &b, 1e-5, &mut yb, &mut m, &mut r).unwrap();
        for i in 0..x.len() {
            assert_eq!(yb[i], Bf16::from_f32(yf[i]));
        }
        let dy: Vec<Bf16> = data(rows * d, 8).into_iter().map(Bf16::from_f32).collect();
        let dyf: Vec<f32> = dy.iter().map(|v| v.to_f32()).collect();
        let run = |threads: usize, bf16: bool| {
            let (mut dx, mut dw, mut db) = (vec![0f32; x.len()], vec![0f32; d], vec![0f32; d]);
            let moments = Moments { mean: &m, rstd: &r };
            crate::pool::install(threads, || {
                if bf16 {
                    layer_norm_backward(&dy, &x, d, &w, moments, &mut dx, &mut dw, &mut db)
                } else {
                    layer_norm_backward(&dyf, &x, d, &w, moments, &mut dx, &mut dw, &mut db)
                }
            })
            .unwrap();
            (dx, dw, db)
        };
        assert_eq!(run(1, true), run(3, true));
        assert_eq!(run(2, true), run(2, false));
    }

    #[test]
    fn bad_shapes_error() {
        let (mut y, mut m, mut r) = (vec![0f32; 10], vec![0f32; 2], vec![0f32; 2]);
        let x = [0f32; 10];
        assert!(layer_norm(&x, 3, &[1.0; 3], &[0.0; 3], 1e-5, &mut y, &mut m, &mut r).is_err());
        assert!(layer_norm(&x, 5, &[1.0; 4], &[0.0; 5], 1e-5, &mut y, &mut m, &mut r).is_err());
        assert!(layer_norm(
            &x,
            5,
            &[1.0; 5],
            &[0.0; 5],
            1e-5,
            &mut y,
            &mut m[..1],
            &mut r
        )
        .is_err());
        assert!(layer_norm(&x, 0, &[], &[], 1e-5, &mut y, &mut m, &mut r).is_err());
        assert!(layer_norm(&x, 5, &[1.0; 5], &[0.0; 5], 1e-5, &mut y, &mut m, &mut r).is_ok());
        let moments = Moments { mean: &m, rstd: &r };
        let (mut dx, mut dw) = (vec![0f32; 10], vec![0f32; 4]);
        let err = layer_norm_backward(
            &x,
            &x,
            5,
            &[1.0; 5],
            moments,
            &mut dx,
            &mut dw,
            &mut [0.0; 5],
        );
        assert!(err.unwrap_err().to_string().starts_with("dgamma"));
    }
}
