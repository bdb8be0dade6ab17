//! The minimal essential-matrix solver: five correspondences in normalised
//! camera coordinates to the up to ten essential matrices they admit
//! (Nistér 2004, in the Gröbner-basis form of Stewénius, Engels and Nistér
//! 2006).
//!
//! ```text
//! 5 x 9 epipolar constraints ─→ null space: E = x X + y Y + z Z + W
//!   ─→ det E = 0 and 2 E E^T E - tr(E E^T) E = 0: 10 cubics in x, y, z
//!   ─→ Gauss-Jordan on the 10 x 20 coefficients: each cubic monomial in
//!      terms of the 10 of degree <= 2 (the quotient ring's basis)
//!   ─→ the 10 x 10 matrix of multiplication by x: its real eigenvalues
//!      are the solutions' x, its eigenvectors their (x^2, ..., x, y, z, 1)
//! ```
//!
//! Convention: `q2^T E q1 = 0` for `q = (x, y, 1)` of view 1 and view 2.

use nalgebra::{DMatrix, Matrix3, SMatrix};

/// Monomials of degree <= 3 in (x, y, z), in the elimination's column
/// order: the ten cubics first (eliminated), then the basis
/// `x^2, xy, xz, y^2, yz, z^2, x, y, z, 1`.
const MONOMIALS: [[u8; 3]; 20] = [
    [3, 0, 0], [2, 1, 0], [2, 0, 1], [1, 2, 0], [1, 1, 1], [1, 0, 2], [0, 3, 0], [0, 2, 1], [0, 1, 2], [0, 0, 3],
    [2, 0, 0], [1, 1, 0], [1, 0, 1], [0, 2, 0], [0, 1, 1], [0, 0, 2], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0],
];
const CUBICS: usize = 10;

/// A polynomial of degree <= 3: coefficients in `MONOMIALS` order.
type Poly = [f64; 20];

/// Column of the monomial `x^a y^b z^c`.
fn column(e: [u8; 3]) -> usize {
    MONOMIALS.iter().position(|m| *m == e).expect("degree <= 3")
}

/// `a x + b y + c z + d`.
fn linear(coeffs: [f64; 4]) -> Poly {
    let mut p = [0.0; 20];
    for (k, c) in coeffs.into_iter().enumerate() {
        p[16 + k] = c;
    }
    p
}

/// The product of two polynomials whose degrees sum to at most 3.
fn mul(p: &Poly, q: &Poly) -> Poly {
    let mut out = [0.0; 20];
    for (i, &a) in p.iter().enumerate().filter(|(_, a)| **a != 0.0) {
        for (j, &b) in q.iter().enumerate().filter(|(_, b)| **b != 0.0) {
            let (mi, mj) = (MONOMIALS[i], MONOMIALS[j]);
            out[column([mi[0] + mj[0], mi[1] + mj[1], mi[2] + mj[2]])] += a * b;
        }
    }
    out
}

fn add(p: &Poly, q: &Poly, scale: f64) -> Poly {
    std::array::from_fn(|k| p[k] + scale * q[k])
}

/// The essential matrices of five correspondences (normalised
/// coordinates, `q = (x, y)` with `z = 1`); unit Frobenius norm. Empty
/// for a degenerate sample.
pub fn essential_matrices(q1: &[[f64; 2]; 5], q2: &[[f64; 2]; 5]) -> Vec<Matrix3<f64>> {
    // nalgebra's SVD and Schur iterate without bound on NaN.
    if !q1.iter().chain(q2).flatten().all(|v| v.is_finite()) {
        return Vec::new();
    }
    let Some(basis) = null_space(q1, q2) else { return Vec::new() };
    let equations = constraint_equations(&basis);
    let Some(reduced) = eliminate_cubics(equations) else { return Vec::new() };
    let action = action_matrix_of_x(&reduced);
    let mut out = Vec::new();
    for [x, y, z] in real_solutions(&action) {
        let e = basis[0] * x + basis[1] * y + basis[2] * z + basis[3];
        let norm = e.norm();
        if norm > 1e-12 && e.iter().all(|v| v.is_finite()) {
            out.push(e / norm);
        }
    }
    out
}

/// X, Y, Z, W spanning the 4-dimensional null space of the five
/// constraints `q2^T E q1 = 0` (E row-major in each row).
fn null_space(q1: &[[f64; 2]; 5], q2: &[[f64; 2]; 5]) -> Option<[Matrix3<f64>; 4]> {
    // Padded to 9 x 9 so that the SVD returns a full V.
    let mut a = SMatrix::<f64, 9, 9>::zeros();
    for k in 0..5 {
        let (p, q) = ([q1[k][0], q1[k][1], 1.0], [q2[k][0], q2[k][1], 1.0]);
        for i in 0..3 {
            for j in 0..3 {
                a[(k, 3 * i + j)] = q[i] * p[j];
            }
        }
    }
    let svd = a.svd(false, true);
    let v_t = svd.v_t?;
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&i, &j| svd.singular_values[j].total_cmp(&svd.singular_values[i]));
    // The five constraints must be independent: the fifth largest singular
    // value far from zero next to the first.
    if svd.singular_values[order[4]] <= 1e-10 * svd.singular_values[order[0]] {
        return None;
    }
    let matrix = |row: usize| Matrix3::from_fn(|i, j| v_t[(row, 3 * i + j)]);
    Some([matrix(order[5]), matrix(order[6]), matrix(order[7]), matrix(order[8])])
}

/// The ten cubic constraints on (x, y, z): the nine entries of
/// `2 E E^T E - tr(E E^T) E` and `det E`, as rows of coefficients.
fn constraint_equations(basis: &[Matrix3<f64>; 4]) -> [Poly; 10] {
    let e: [[Poly; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| linear([basis[0][(i, j)], basis[1][(i, j)], basis[2][(i, j)], basis[3][(i, j)]])));
    let eet: [[Poly; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|j| (0..3).fold([0.0; 20], |acc, k| add(&acc, &mul(&e[i][k], &e[j][k]), 1.0)))
    });
    let trace = add(&add(&eet[0][0], &eet[1][1], 1.0), &eet[2][2], 1.0);
    let mut rows = [[0.0; 20]; 10];
    for i in 0..3 {
        for j in 0..3 {
            let eet_e = (0..3).fold([0.0; 20], |acc, k| add(&acc, &mul(&eet[i][k], &e[k][j]), 1.0));
            rows[3 * i + j] = add(&eet_e, &mul(&trace, &e[i][j]), -0.5);
        }
    }
    let minor = |a: usize, b: usize, c: usize, d: usize| add(&mul(&e[a][c], &e[b][d]), &mul(&e[a][d], &e[b][c]), -1.0);
    let det = add(
        &add(&mul(&e[0][0], &minor(1, 2, 1, 2)), &mul(&e[0][1], &minor(1, 2, 0, 2)), -1.0),
        &mul(&e[0][2], &minor(1, 2, 0, 1)),
        1.0,
    );
    rows[9] = det;
    rows
}

/// Gauss-Jordan with partial pivoting on the ten cubic columns: row `m`
/// then reads `cubic_m + sum_j G[m][j] basis_j = 0`; returns G. `None`
/// where the cubic block is singular (a degenerate configuration).
fn eliminate_cubics(rows: [Poly; 10]) -> Option<[[f64; 10]; 10]> {
    let mut a = DMatrix::from_fn(10, 20, |i, j| rows[i][j]);
    let scale = a.amax().max(f64::MIN_POSITIVE);
    for col in 0..CUBICS {
        let pivot = (col..10).max_by(|&i, &j| a[(i, col)].abs().total_cmp(&a[(j, col)].abs()))?;
        if a[(pivot, col)].abs() <= 1e-14 * scale {
            return None;
        }
        a.swap_rows(col, pivot);
        let p = a[(col, col)];
        for j in 0..20 {
            a[(col, j)] /= p;
        }
        for i in (0..10).filter(|&i| i != col) {
            let f = a[(i, col)];
            if f != 0.0 {
                for j in 0..20 {
                    a[(i, j)] -= f * a[(col, j)];
                }
            }
        }
    }
    Some(std::array::from_fn(|m| std::array::from_fn(|j| a[(m, CUBICS + j)])))
}

/// Multiplication by x on the basis `b = (x^2, xy, xz, y^2, yz, z^2, x, y,
/// z, 1)`: `x b = M b` at every solution. The first six products are
/// cubics (x^3, x^2 y, x^2 z, x y^2, xyz, x z^2: columns 0-5, reduced by
/// G); the last four stay in the basis (x^2, xy, xz, x).
fn action_matrix_of_x(g: &[[f64; 10]; 10]) -> SMatrix<f64, 10, 10> {
    let mut m = SMatrix::<f64, 10, 10>::zeros();
    for row in 0..6 {
        for j in 0..10 {
            m[(row, j)] = -g[row][j];
        }
    }
    for (row, basis_index) in [(6, 0), (7, 1), (8, 2), (9, 6)] {
        m[(row, basis_index)] = 1.0;
    }
    m
}

/// Real eigenpairs of the action matrix, read as (x, y, z) from the
/// eigenvector's last four entries `(x, y, z, 1)`.
fn real_solutions(m: &SMatrix<f64, 10, 10>) -> Vec<[f64; 3]> {
    let eigenvalues = m.complex_eigenvalues();
    let scale = m.amax().max(1.0);
    let mut out = Vec::new();
    for lambda in eigenvalues.iter() {
        if !lambda.re.is_finite() || lambda.im.abs() > 1e-8 * scale {
            continue;
        }
        // The eigenvector: the null vector of M - lambda I.
        let shifted = m - SMatrix::<f64, 10, 10>::identity() * lambda.re;
        let svd = shifted.svd(false, true);
        let Some(v_t) = svd.v_t else { continue };
        let smallest = (0..10).min_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j])).unwrap_or(9);
        let v = v_t.row(smallest);
        if v[9].abs() < 1e-12 {
            continue;
        }
        out.push([v[6] / v[9], v[7] / v[9], v[8] / v[9]]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;
    use nalgebra::{Rotation3, Vector3};

    fn skew(t: &Vector3<f64>) -> Matrix3<f64> {
        Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0)
    }

    /// Random points in front of both cameras of x2 = R x1 + t; their
    /// normalised projections and the true E = [t]x R.
    fn scene(seed: u64) -> ([[f64; 2]; 5], [[f64; 2]; 5], Matrix3<f64>) {
        let mut rng = SplitMix64(seed);
        let r = Rotation3::from_euler_angles(0.3 * rng.normal(), 0.3 * rng.normal(), 0.3 * rng.normal()).into_inner();
        let t = Vector3::new(rng.normal(), 0.3 * rng.normal(), 0.3 * rng.normal()).normalize();
        let (mut q1, mut q2) = ([[0.0; 2]; 5], [[0.0; 2]; 5]);
        for k in 0..5 {
            let x = Vector3::new(rng.normal(), rng.normal(), 4.0 + 2.0 * rng.uniform());
            let y = r * x + t;
            q1[k] = [x.x / x.z, x.y / x.z];
            q2[k] = [y.x / y.z, y.y / y.z];
        }
        let e = skew(&t) * r;
        (q1, q2, e / e.norm())
    }

    #[test]
    fn the_true_essential_matrix_is_among_the_solutions() {
        for seed in 0..50 {
            let (q1, q2, truth) = scene(seed);
            let solutions = essential_matrices(&q1, &q2);
            assert!(!solutions.is_empty() && solutions.len() <= 10, "seed {seed}: {} solutions", solutions.len());
            let best = solutions.iter().map(|e| (e - truth).norm().min((e + truth).norm())).fold(f64::INFINITY, f64::min);
            // Measured up to ~1e-12 in f64; the bound leaves room for the
            // worse-conditioned draws.
            assert!(best < 1e-8, "seed {seed}: nearest solution {best:.2e} from the truth");
            for e in &solutions {
                for k in 0..5 {
                    let residual = Vector3::new(q2[k][0], q2[k][1], 1.0).dot(&(e * Vector3::new(q1[k][0], q1[k][1], 1.0)));
                    assert!(residual.abs() < 1e-9, "seed {seed}: epipolar residual {residual:.2e}");
                }
                let svd = e.svd(false, false);
                let mut s: Vec<f64> = svd.singular_values.iter().copied().collect();
                s.sort_by(|a, b| b.total_cmp(a));
                assert!((s[0] - s[1]).abs() < 1e-8 && s[2].abs() < 1e-8, "seed {seed}: singular values {s:?}");
            }
        }
    }

    #[test]
    fn a_degenerate_sample_gives_nothing_and_never_panics() {
        let same = [[0.1, 0.2]; 5];
        assert!(essential_matrices(&same, &same).is_empty());
        let nan = [[f64::NAN, 0.0]; 5];
        let _ = essential_matrices(&nan, &nan);
    }
}
