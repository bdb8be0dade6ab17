//! Homographies between two views: the normalised DLT (Hartley and
//! Zisserman, Alg. 4.2), its transfer error, and the decomposition into
//! the motions it admits (Faugeras and Lustman 1988).
//!
//! Convention: `x2 ~ H x1` in pixels; a motion is `x_2 = R x_1 + t`.

use nalgebra::{Matrix3, SMatrix, Vector3};

/// The homography of four or more correspondences (pixels), least
/// squares in Hartley's normalised coordinates; `None` for a degenerate
/// set. RANSAC refits with it on the inliers; its draws take [`minimal`].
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

/// The homography of exactly four correspondences (pixels): the null
/// vector of the 8 x 9 DLT system in Hartley's normalised coordinates, by
/// elimination with full pivoting. The same answer as [`dlt`] (four points
/// fix H exactly) without its 9 x 9 eigenproblem: every RANSAC draw runs
/// this. `None` for a degenerate sample.
pub fn minimal(x1: &[[f64; 2]; 4], x2: &[[f64; 2]; 4]) -> Option<Matrix3<f64>> {
    let (t1, t2) = (normalising_transform(x1)?, normalising_transform(x2)?);
    let mut a = [[0.0f64; 9]; 8];
    for (k, (p, q)) in x1.iter().zip(x2).enumerate() {
        let a1 = t1 * Vector3::new(p[0], p[1], 1.0);
        let b = t2 * Vector3::new(q[0], q[1], 1.0);
        a[2 * k] = [0.0, 0.0, 0.0, -b.z * a1.x, -b.z * a1.y, -b.z * a1.z, b.y * a1.x, b.y * a1.y, b.y * a1.z];
        a[2 * k + 1] = [b.z * a1.x, b.z * a1.y, b.z * a1.z, 0.0, 0.0, 0.0, -b.x * a1.x, -b.x * a1.y, -b.x * a1.z];
    }
    let h = null_vector_8x9(a)?;
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let h = t2.try_inverse()? * hn * t1;
    let norm = h.norm();
    (norm > 1e-12 && h.iter().all(|v| v.is_finite())).then(|| h / norm)
}

/// The null vector of a rank-8 8 x 9 matrix: Gaussian elimination with
/// full pivoting to `[U | c]` (columns permuted), then the unknown left
/// free set to 1 and the others back-substituted. `None` below rank 8.
fn null_vector_8x9(mut a: [[f64; 9]; 8]) -> Option<[f64; 9]> {
    let mut columns: [usize; 9] = std::array::from_fn(|j| j);
    let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    for k in 0..8 {
        let (mut pr, mut pc, mut best) = (k, k, -1.0);
        for (r, row) in a.iter().enumerate().skip(k) {
            for (c, v) in row.iter().enumerate().skip(k) {
                if v.abs() > best {
                    (pr, pc, best) = (r, c, v.abs());
                }
            }
        }
        if best <= 1e-12 * scale || best == 0.0 {
            return None;
        }
        a.swap(k, pr);
        for row in a.iter_mut() {
            row.swap(k, pc);
        }
        columns.swap(k, pc);
        let pivot = a[k];
        for row in a.iter_mut().skip(k + 1) {
            let f = row[k] / pivot[k];
            row.iter_mut().zip(&pivot).for_each(|(v, p)| *v -= f * p);
        }
    }
    let mut permuted = [0.0; 9];
    permuted[8] = 1.0;
    for r in (0..8).rev() {
        let known: f64 = (r + 1..9).map(|c| a[r][c] * permuted[c]).sum();
        permuted[r] = -known / a[r][r];
    }
    let mut h = [0.0; 9];
    for (slot, &column) in columns.iter().enumerate() {
        h[column] = permuted[slot];
    }
    Some(h)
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
/// view: such a sample fixes no homography, or a wild one. Nearly: a
/// triangle's doubled area under 1 % of the square over the sample's
/// larger side (at least 1 px): kornia's test, which does not depend on
/// the image's scale as an absolute floor in pixels would.
pub fn sample_is_degenerate(x1: &[[f64; 2]; 4], x2: &[[f64; 2]; 4]) -> bool {
    let area2 = |a: &[f64; 2], b: &[f64; 2], c: &[f64; 2]| ((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])).abs();
    [x1, x2].iter().any(|x| {
        let extent = |axis: usize| {
            let (lo, hi) = x.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p[axis]), hi.max(p[axis])));
            hi - lo
        };
        let side = extent(0).max(extent(1)).max(1.0);
        let floor = 0.01 * side * side;
        [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)].iter().any(|&(i, j, k)| {
            let area = area2(&x[i], &x[j], &x[k]);
            area.is_nan() || area < floor
        })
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// Four points of a random homography: the minimal solver and the
    /// least-squares DLT give the same H (exact data), and it maps the
    /// points onto their images.
    #[test]
    fn the_minimal_solver_equals_the_dlt_on_four_points() {
        let mut rng = SplitMix64(3);
        for case in 0..200 {
            let truth = Matrix3::new(1.0 + 0.2 * rng.normal(), 0.2 * rng.normal(), 300.0 * rng.normal(), 0.2 * rng.normal(), 1.0 + 0.2 * rng.normal(), 200.0 * rng.normal(), 1e-4 * rng.normal(), 1e-4 * rng.normal(), 1.0);
            let x1: [[f64; 2]; 4] = std::array::from_fn(|_| [640.0 * rng.uniform(), 480.0 * rng.uniform()]);
            let x2 = x1.map(|p| {
                let q = truth * Vector3::new(p[0], p[1], 1.0);
                [q.x / q.z, q.y / q.z]
            });
            if sample_is_degenerate(&x1, &x2) {
                continue;
            }
            let minimal = minimal(&x1, &x2).expect("a homography");
            let dlt = dlt(&x1, &x2).expect("a homography");
            let difference = (minimal - dlt).norm().min((minimal + dlt).norm());
            // Measured up to ~1e-12; both are unit-norm.
            assert!(difference < 1e-9, "case {case}: {difference:.2e}");
            for (p, q) in x1.iter().zip(&x2) {
                assert!(transfer_error_sq(&minimal, p, q) < 1e-12, "case {case}");
            }
        }
        let collinear = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]];
        assert!(minimal(&collinear, &collinear).is_none());
    }
}
