//! Levenberg-Marquardt on the Sampson errors of a relative pose: the
//! polish after RANSAC, which only ever saw minimal samples.
//!
//! Parameters: a rotation increment `R <- exp([w]x) R` (3) and a step of
//! the unit translation in its tangent plane (2): the essential matrix's
//! five degrees of freedom, so the normal equations are never singular
//! for want of a gauge.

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
    let mut res = residuals(&r, &t);
    let mut current = cost(&res);
    if !current.is_finite() {
        return (r, t);
    }
    let mut lambda = 1e-3;
    for _ in 0..max_iterations {
        let (b1, b2) = tangent_basis(&t);
        let step = |d: &SVector<f64, 5>| {
            let dr = Rotation3::new(Vector3::new(d[0], d[1], d[2])).into_inner() * r;
            (dr, (t + b1 * d[3] + b2 * d[4]).normalize())
        };
        // Central differences: 5 parameters, cheap next to the RANSAC.
        let h = 1e-6;
        let mut jac = vec![SVector::<f64, 5>::zeros(); res.len()];
        for k in 0..5 {
            let mut d = SVector::<f64, 5>::zeros();
            d[k] = h;
            let (rp, tp) = step(&d);
            let (rm, tm) = step(&-d);
            let (plus, minus) = (residuals(&rp, &tp), residuals(&rm, &tm));
            for (row, (p, m)) in jac.iter_mut().zip(plus.iter().zip(&minus)) {
                row[k] = (p - m) / (2.0 * h);
            }
        }
        let mut jtj = SMatrix::<f64, 5, 5>::zeros();
        let mut jtr = SVector::<f64, 5>::zeros();
        for (row, e) in jac.iter().zip(&res) {
            if row.iter().all(|v| v.is_finite()) && e.is_finite() {
                jtj += row * row.transpose();
                jtr += row * *e;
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
            let trial = residuals(&rn, &tn);
            let trial_cost = cost(&trial);
            if trial_cost < current {
                let relative_gain = (current - trial_cost) / current.max(1e-300);
                (r, t, res, current) = (rn, tn, trial, trial_cost);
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

/// Two unit vectors orthogonal to `t` and to each other.
fn tangent_basis(t: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if t.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let b1 = t.cross(&helper).normalize();
    (b1, t.cross(&b1).normalize())
}
