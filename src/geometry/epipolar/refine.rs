//! Levenberg-Marquardt on the Sampson errors of a relative pose: the
//! polish after RANSAC, which only ever saw minimal samples.
//!
//! Parameters: a rotation increment `R <- exp([w]x) R` (3) and a step of
//! the unit translation in its tangent plane (2): the essential matrix's
//! five degrees of freedom, so the normal equations are never singular
//! for want of a gauge. The Jacobian is analytic (`F` is linear in each
//! parameter's derivative of `E`): one pass over the matches per step, where
//! central differences took ten.

use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, Vector3};

/// `F = K2^-T [t]x R K1^-1`, the pixel-space fundamental matrix of a pose.
pub fn fundamental(r: &Matrix3<f64>, t: &Vector3<f64>, k1_inv: &Matrix3<f64>, k2_inv_t: &Matrix3<f64>) -> Matrix3<f64> {
    k2_inv_t * t.cross_matrix() * r * k1_inv
}

/// The signed Sampson error of one correspondence, pixels: the epipolar
/// residual over its first-order gradient.
pub fn sampson(f: &Matrix3<f64>, x1: &[f64; 2], x2: &[f64; 2]) -> f64 {
    let (p, q) = (Vector3::new(x1[0], x1[1], 1.0), Vector3::new(x2[0], x2[1], 1.0));
    let (fp, ftq) = (f * p, f.transpose() * q);
    let denominator = fp.x * fp.x + fp.y * fp.y + ftq.x * ftq.x + ftq.y * ftq.y;
    if denominator.is_nan() || denominator <= 1e-300 {
        return f64::INFINITY;
    }
    q.dot(&fp) / denominator.sqrt()
}

/// The pose after LM over `x1`, `x2` (pixels), at most `max_iterations`
/// accepted or rejected steps; the input where nothing improves it.
pub fn refine_pose(
    r: Matrix3<f64>,
    t: Vector3<f64>,
    x1: &[[f64; 2]],
    x2: &[[f64; 2]],
    k1_inv: &Matrix3<f64>,
    k2_inv_t: &Matrix3<f64>,
    max_iterations: usize,
) -> (Matrix3<f64>, Vector3<f64>) {
    let residuals = |r: &Matrix3<f64>, t: &Vector3<f64>| {
        let f = fundamental(r, t, k1_inv, k2_inv_t);
        x1.iter().zip(x2).map(|(a, b)| sampson(&f, a, b)).collect::<Vec<f64>>()
    };
    let cost = |res: &[f64]| res.iter().map(|v| v * v).sum::<f64>();
    let (mut r, mut t) = (r, t);
    let mut current = cost(&residuals(&r, &t));
    if !current.is_finite() {
        return (r, t);
    }
    let mut lambda = 1e-3;
    for _ in 0..max_iterations {
        let (b1, b2) = tangent_basis(&t);
        let step = |d: &SVector<f64, 5>| perturbed(&r, &t, (&b1, &b2), d);
        let f = fundamental(&r, &t, k1_inv, k2_inv_t);
        let df = fundamental_derivatives(&r, &t, (&b1, &b2), k1_inv, k2_inv_t);
        let mut jtj = SMatrix::<f64, 5, 5>::zeros();
        let mut jtr = SVector::<f64, 5>::zeros();
        for (a, b) in x1.iter().zip(x2) {
            let (e, row) = sampson_with_gradient(&f, &df, a, b);
            if row.iter().all(|v| v.is_finite()) && e.is_finite() {
                jtj += row * row.transpose();
                jtr += row * e;
            }
        }
        let mut improved = false;
        while lambda < 1e12 {
            let mut damped = jtj;
            for k in 0..5 {
                damped[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
            }
            let Some(delta) = damped.cholesky().map(|c| -c.solve(&jtr)) else {
                lambda *= 10.0;
                continue;
            };
            let (rn, tn) = step(&delta);
            let trial_cost = cost(&residuals(&rn, &tn));
            if trial_cost < current {
                let relative_gain = (current - trial_cost) / current.max(1e-300);
                (r, t, current) = (rn, tn, trial_cost);
                lambda = (lambda * 0.1).max(1e-12);
                improved = relative_gain > 1e-12;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    // Back onto SO(3) exactly (the increments are rotations; this only
    // removes rounding).
    let svd = r.svd(true, true);
    if let (Some(u), Some(v_t)) = (svd.u, svd.v_t) {
        let ortho = u * v_t;
        if ortho.determinant() > 0.0 {
            r = ortho;
        }
    }
    (r, t)
}

/// The pose moved by the parameters `d`: `R <- exp([d0..2]x) R`, `t` along
/// `b1`, `b2` by `d3`, `d4` and back onto the unit sphere.
fn perturbed(r: &Matrix3<f64>, t: &Vector3<f64>, (b1, b2): (&Vector3<f64>, &Vector3<f64>), d: &SVector<f64, 5>) -> (Matrix3<f64>, Vector3<f64>) {
    let dr = Rotation3::new(Vector3::new(d[0], d[1], d[2])).into_inner() * r;
    (dr, (t + b1 * d[3] + b2 * d[4]).normalize())
}

/// The derivatives of `F` along the five parameters at zero: rotation
/// increments about x, y, z (`dR = [e_k]x R`), then steps of `t` along
/// `b1` and `b2` (unit `t` orthogonal to both, so the normalisation's
/// derivative there is the step itself).
fn fundamental_derivatives(r: &Matrix3<f64>, t: &Vector3<f64>, (b1, b2): (&Vector3<f64>, &Vector3<f64>), k1_inv: &Matrix3<f64>, k2_inv_t: &Matrix3<f64>) -> [Matrix3<f64>; 5] {
    let tx = t.cross_matrix();
    let axis = |k: usize| k2_inv_t * tx * Vector3::ith(k, 1.0).cross_matrix() * r * k1_inv;
    [axis(0), axis(1), axis(2), k2_inv_t * b1.cross_matrix() * r * k1_inv, k2_inv_t * b2.cross_matrix() * r * k1_inv]
}

/// [`sampson`] and its gradient along the parameters whose `F`
/// derivatives are `df`: with `a = F p`, `b = F^T q`, `n = q.a` and
/// `d = a0^2 + a1^2 + b0^2 + b1^2`, the error is `n / sqrt(d)` and its
/// derivative `dn / sqrt(d) - n dd / (2 d^1.5)`. The gradient is NaN where
/// the error is not finite (the caller skips such rows).
fn sampson_with_gradient(f: &Matrix3<f64>, df: &[Matrix3<f64>; 5], x1: &[f64; 2], x2: &[f64; 2]) -> (f64, SVector<f64, 5>) {
    let (p, q) = (Vector3::new(x1[0], x1[1], 1.0), Vector3::new(x2[0], x2[1], 1.0));
    let (a, b) = (f * p, f.transpose() * q);
    let d = a.x * a.x + a.y * a.y + b.x * b.x + b.y * b.y;
    if d.is_nan() || d <= 1e-300 {
        return (f64::INFINITY, SVector::repeat(f64::NAN));
    }
    let n = q.dot(&a);
    let s = d.sqrt();
    let gradient = SVector::<f64, 5>::from_fn(|k, _| {
        let (da, db) = (df[k] * p, df[k].transpose() * q);
        let dd = 2.0 * (a.x * da.x + a.y * da.y + b.x * db.x + b.y * db.y);
        q.dot(&da) / s - n * dd / (2.0 * d * s)
    });
    (n / s, gradient)
}

/// Two unit vectors orthogonal to `t` and to each other.
fn tangent_basis(t: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if t.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let b1 = t.cross(&helper).normalize();
    (b1, t.cross(&b1).normalize())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The analytic gradient against central differences of the error
    /// itself, at random poses, intrinsics and points.
    #[test]
    fn sampson_gradient_matches_central_differences() {
        let mut rng = crate::rng::SplitMix64(17);
        let mut u = || rng.uniform() * 2.0 - 1.0;
        let mut worst = 0.0f64;
        for _ in 0..200 {
            let r = Rotation3::new(Vector3::new(u(), u(), u()) * 0.5).into_inner();
            let t = Vector3::new(u(), u(), u()).normalize();
            let k = Matrix3::new(500.0 + 100.0 * u(), 0.0, 320.0 + 20.0 * u(), 0.0, 500.0 + 100.0 * u(), 240.0 + 20.0 * u(), 0.0, 0.0, 1.0);
            let k_inv = k.try_inverse().unwrap();
            let (x1, x2) = ([320.0 + 300.0 * u(), 240.0 + 200.0 * u()], [320.0 + 300.0 * u(), 240.0 + 200.0 * u()]);
            let (b1, b2) = tangent_basis(&t);
            let step = |d: &SVector<f64, 5>| perturbed(&r, &t, (&b1, &b2), d);
            let f = fundamental(&r, &t, &k_inv, &k_inv.transpose());
            let df = fundamental_derivatives(&r, &t, (&b1, &b2), &k_inv, &k_inv.transpose());
            let (e, gradient) = sampson_with_gradient(&f, &df, &x1, &x2);
            assert!((e - sampson(&f, &x1, &x2)).abs() <= 1e-12 * e.abs().max(1.0));
            let h = 1e-6;
            for k in 0..5 {
                let mut d = SVector::<f64, 5>::zeros();
                d[k] = h;
                let ((rp, tp), (rm, tm)) = (step(&d), step(&-d));
                let numeric = (sampson(&fundamental(&rp, &tp, &k_inv, &k_inv.transpose()), &x1, &x2) - sampson(&fundamental(&rm, &tm, &k_inv, &k_inv.transpose()), &x1, &x2)) / (2.0 * h);
                worst = worst.max((gradient[k] - numeric).abs() / numeric.abs().max(1.0));
            }
        }
        // Central differences at h = 1e-6 carry ~1e-9 of rounding and truncation.
        assert!(worst < 1e-6, "worst relative gradient error {worst:e}");
    }
}
