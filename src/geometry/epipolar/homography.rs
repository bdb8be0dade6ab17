//! Homographies between two views: the normalised DLT (Hartley and
//! Zisserman, Alg. 4.2), its transfer error, and the decomposition into
//! the motions it admits (Faugeras and Lustman 1988).
//!
//! Convention: `x2 ~ H x1` in pixels; a motion is `x_2 = R x_1 + t`.

use nalgebra::{Matrix3, SMatrix, Vector3};

/// The homography of four or more correspondences (pixels), least
/// squares in Hartley's normalised coordinates; `None` for a degenerate
/// set.
pub fn dlt(x1: &[[f64; 2]], x2: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    if x1.len() < 4 || x1.len() != x2.len() {
        return None;
    }
    let (t1, t2) = (normalising_transform(x1)?, normalising_transform(x2)?);
    // A^T A accumulated directly: the smallest eigenvector of the 9 x 9
    // normal matrix is the DLT's solution.
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (p, q) in x1.iter().zip(x2) {
        let a = t1 * Vector3::new(p[0], p[1], 1.0);
        let b = t2 * Vector3::new(q[0], q[1], 1.0);
        let rows = [
            [0.0, 0.0, 0.0, -b.z * a.x, -b.z * a.y, -b.z * a.z, b.y * a.x, b.y * a.y, b.y * a.z],
            [b.z * a.x, b.z * a.y, b.z * a.z, 0.0, 0.0, 0.0, -b.x * a.x, -b.x * a.y, -b.x * a.z],
        ];
        for r in rows {
            let r = SMatrix::<f64, 9, 1>::from_column_slice(&r);
            ata += r * r.transpose();
        }
    }
    let eigen = ata.symmetric_eigen();
    let smallest = (0..9).min_by(|&i, &j| eigen.eigenvalues[i].total_cmp(&eigen.eigenvalues[j]))?;
    let h = eigen.eigenvectors.column(smallest);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let h = t2.try_inverse()? * hn * t1;
    let norm = h.norm();
    (norm > 1e-12 && h.iter().all(|v| v.is_finite())).then(|| h / norm)
}

/// Centroid to the origin, mean distance sqrt(2).
fn normalising_transform(x: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    let n = x.len() as f64;
    let (cx, cy) = (x.iter().map(|p| p[0]).sum::<f64>() / n, x.iter().map(|p| p[1]).sum::<f64>() / n);
    let mean_distance = x.iter().map(|p| ((p[0] - cx).powi(2) + (p[1] - cy).powi(2)).sqrt()).sum::<f64>() / n;
    if mean_distance.is_nan() || mean_distance <= 1e-12 {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean_distance;
    Some(Matrix3::new(s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0))
}

/// Squared distance in view 2 between `H x1` and `x2`, pixels squared.
pub fn transfer_error_sq(h: &Matrix3<f64>, x1: &[f64; 2], x2: &[f64; 2]) -> f64 {
    let p = h * Vector3::new(x1[0], x1[1], 1.0);
    if p.z.abs() < 1e-12 {
        return f64::INFINITY;
    }
    (p.x / p.z - x2[0]).powi(2) + (p.y / p.z - x2[1]).powi(2)
}

/// Whether three of the four points are (nearly) collinear in either
/// view: such a sample fixes no homography.
pub fn sample_is_degenerate(x1: &[[f64; 2]; 4], x2: &[[f64; 2]; 4]) -> bool {
    let area2 = |a: &[f64; 2], b: &[f64; 2], c: &[f64; 2]| ((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])).abs();
    [x1, x2].iter().any(|x| {
        [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)].iter().any(|&(i, j, k)| area2(&x[i], &x[j], &x[k]) < 1e-6)
    })
}

/// The motions `(R, unit t)` a homography of a plane admits: eight, four
/// with the plane in front (`d' > 0`) and four behind, for the cheirality
/// vote to choose among. Empty where two singular values coincide (no
/// translation: the rotation is then not determined apart from it).
pub fn decompose(h: &Matrix3<f64>, k1: &Matrix3<f64>, k2_inv: &Matrix3<f64>) -> Vec<(Matrix3<f64>, Vector3<f64>)> {
    let a = k2_inv * h * k1;
    let svd = a.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else { return Vec::new() };
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| svd.singular_values[j].total_cmp(&svd.singular_values[i]));
    let u = Matrix3::from_columns(&[u.column(order[0]), u.column(order[1]), u.column(order[2])]);
    let v_t = Matrix3::from_rows(&[v_t.row(order[0]), v_t.row(order[1]), v_t.row(order[2])]);
    let [d1, d2, d3] = order.map(|i| svd.singular_values[i]);
    if d3.is_nan() || d3 <= 0.0 || d1 / d2 < 1.00001 || d2 / d3 < 1.00001 {
        return Vec::new();
    }
    let s = u.determinant() * v_t.determinant();
    let x1 = ((d1 * d1 - d2 * d2) / (d1 * d1 - d3 * d3)).sqrt();
    let x3 = ((d2 * d2 - d3 * d3) / (d1 * d1 - d3 * d3)).sqrt();
    let root = ((d1 * d1 - d2 * d2) * (d2 * d2 - d3 * d3)).sqrt();
    let mut out = Vec::with_capacity(8);
    let signs = [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)];
    // d' = d2 > 0.
    let (cos_t, sin_t) = ((d2 * d2 + d1 * d3) / ((d1 + d3) * d2), root / ((d1 + d3) * d2));
    for (e1, e3) in signs {
        let st = e1 * e3 * sin_t;
        let rp = Matrix3::new(cos_t, 0.0, -st, 0.0, 1.0, 0.0, st, 0.0, cos_t);
        push_motion(&mut out, s * u * rp * v_t, u * Vector3::new(e1 * x1, 0.0, -e3 * x3) * (d1 - d3));
    }
    // d' = -d2 < 0.
    let (cos_p, sin_p) = ((d1 * d3 - d2 * d2) / ((d1 - d3) * d2), root / ((d1 - d3) * d2));
    for (e1, e3) in signs {
        let sp = e1 * e3 * sin_p;
        let rp = Matrix3::new(cos_p, 0.0, sp, 0.0, -1.0, 0.0, sp, 0.0, -cos_p);
        push_motion(&mut out, s * u * rp * v_t, u * Vector3::new(e1 * x1, 0.0, e3 * x3) * (d1 + d3));
    }
    out
}

fn push_motion(out: &mut Vec<(Matrix3<f64>, Vector3<f64>)>, r: Matrix3<f64>, t: Vector3<f64>) {
    let norm = t.norm();
    if norm > 1e-12 && r.iter().chain(t.iter()).all(|v| v.is_finite()) {
        out.push((r, t / norm));
    }
}
