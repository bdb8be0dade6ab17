//! The minimal essential-matrix solver: five correspondences in normalised
//! camera coordinates to the up to ten essential matrices they admit
//! (Nistér 2004: the hidden-variable form, a degree-10 polynomial in z).
//!
//! ```text
//! 5 x 9 epipolar constraints ─→ null space (Householder QR of the 9 x 5
//!      transpose): E = x X + y Y + z Z + W
//!   ─→ det E = 0 and 2 E E^T E - tr(E E^T) E = 0: 10 cubics in x, y, z
//!   ─→ Gauss-Jordan on the 10 x 20 coefficients, columns in Nistér's order
//!   ─→ three of the reduced rows less z times three others: B(z) (x, y, 1)^T
//!      = 0, B's entries polynomials in z of degree 3, 3 and 4
//!   ─→ det B(z), degree 10: its real roots (Sturm chain, sturm.rs) are the
//!      solutions' z
//!   ─→ each z's x and y: B(z)'s null vector, a cross product of two rows
//!   ─→ a solution off the cubics by more than 1e-12 (8 % of them): Gauss-
//!      Newton on the ten cubics from it
//! ```
//!
//! Every RANSAC draw runs this, so it stays on the stack with fixed-size
//! arrays: no SVD (a QR gives the null space), no eigenproblem (the
//! Gröbner form's 10 x 10 action matrix took two thirds of a draw's time in
//! nalgebra's Schur decomposition), no heap matrix, products of
//! polynomials by index tables built at compile time.
//!
//! Convention: `q2^T E q1 = 0` for `q = (x, y, 1)` of view 1 and view 2.

use super::sturm::{self, Poly};
use nalgebra::{Matrix3, Vector3};

/// Monomials of degree <= 3 in (x, y, z), the order in which the cubics'
/// coefficients are built: the ten of degree 3 first, then those of degree
/// <= 2 `x^2, xy, xz, y^2, yz, z^2, x, y, z, 1` (products of polynomials
/// index them; the elimination reorders them, [`HIDDEN_Z_ORDER`]).
const MONOMIALS: [[u8; 3]; 20] = [
    [3, 0, 0], [2, 1, 0], [2, 0, 1], [1, 2, 0], [1, 1, 1], [1, 0, 2], [0, 3, 0], [0, 2, 1], [0, 1, 2], [0, 0, 3],
    [2, 0, 0], [1, 1, 0], [1, 0, 1], [0, 2, 0], [0, 1, 1], [0, 0, 2], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0],
];
const CUBICS: usize = 10;
/// Where the quadratics' (the basis') columns start: after the cubics.
const QUADRATICS: usize = CUBICS;
/// The monomials of a linear polynomial: x, y, z, 1.
const LINEAR: [[u8; 3]; 4] = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]];
/// The basis' monomials, `MONOMIALS[QUADRATICS..]`.
const BASIS: [[u8; 3]; 10] = {
    let mut b = [[0; 3]; 10];
    let mut i = 0;
    while i < 10 {
        b[i] = MONOMIALS[QUADRATICS + i];
        i += 1;
    }
    b
};

/// `a x + b y + c z + d`.
type Linear = [f64; 4];
/// A polynomial of degree <= 2 on the basis (`MONOMIALS[10..]`).
type Quadratic = [f64; 10];
/// A polynomial of degree <= 3: coefficients in `MONOMIALS` order.
type Cubic = [f64; 20];

/// Column of the monomial `x^a y^b z^c` (degree <= 3).
const fn column(e: [u8; 3]) -> usize {
    let mut i = 0;
    while i < MONOMIALS.len() {
        let m = MONOMIALS[i];
        if m[0] == e[0] && m[1] == e[1] && m[2] == e[2] {
            return i;
        }
        i += 1;
    }
    panic!("degree > 3")
}

/// `table[i][j]`: the column, less `first`, of monomial `left[i]` times
/// linear monomial j.
const fn by_linear_columns<const N: usize>(left: [[u8; 3]; N], first: usize) -> [[usize; 4]; N] {
    let mut t = [[0; 4]; N];
    let mut i = 0;
    while i < N {
        let mut j = 0;
        while j < 4 {
            let (a, b) = (left[i], LINEAR[j]);
            t[i][j] = column([a[0] + b[0], a[1] + b[1], a[2] + b[2]]) - first;
            j += 1;
        }
        i += 1;
    }
    t
}

/// A linear polynomial times a linear one: basis indices (0-9).
const LINEAR_BY_LINEAR: [[usize; 4]; 4] = by_linear_columns(LINEAR, QUADRATICS);
/// A quadratic times a linear polynomial: columns (0-19).
const QUADRATIC_BY_LINEAR: [[usize; 4]; 10] = by_linear_columns(BASIS, 0);

/// `p` times the linear `l`, each product's coefficient added at the
/// column `columns` gives it.
fn times_linear<const N: usize, const OUT: usize>(p: &[f64; N], l: &Linear, columns: &[[usize; 4]; N]) -> [f64; OUT] {
    let mut out = [0.0; OUT];
    for (i, &pi) in p.iter().enumerate() {
        for (j, &lj) in l.iter().enumerate() {
            out[columns[i][j]] += pi * lj;
        }
    }
    out
}

fn linear_by_linear(a: &Linear, b: &Linear) -> Quadratic {
    times_linear(a, b, &LINEAR_BY_LINEAR)
}

fn quadratic_by_linear(q: &Quadratic, l: &Linear) -> Cubic {
    times_linear(q, l, &QUADRATIC_BY_LINEAR)
}

/// `p + scale q`, any fixed length.
fn add<const N: usize>(p: &[f64; N], q: &[f64; N], scale: f64) -> [f64; N] {
    std::array::from_fn(|k| p[k] + scale * q[k])
}

/// The essential matrices of five correspondences (normalised
/// coordinates, `q = (x, y)` with `z = 1`); unit Frobenius norm. Empty
/// for a degenerate sample.
pub fn essential_matrices(q1: &[[f64; 2]; 5], q2: &[[f64; 2]; 5]) -> Vec<Matrix3<f64>> {
    if !q1.iter().chain(q2).flatten().all(|v| v.is_finite()) {
        return Vec::new();
    }
    let Some(basis) = null_space(q1, q2) else { return Vec::new() };
    let cubics = constraint_equations(&basis);
    let Some(reduced) = eliminate(cubics.map(|row| HIDDEN_Z_COLUMNS.map(|c| row[c]))) else { return Vec::new() };
    let b = hidden_z_matrix(&reduced);
    let mut out = Vec::new();
    for z in sturm::real_roots(&determinant(&b)) {
        let Some([x, y]) = x_and_y(&b, z) else { continue };
        let Some(mut e) = essential(&basis, [x, y, z]) else { continue };
        // The expanded determinant's cancellations cost some roots digits,
        // and where two solutions share nearly one z, B(z)'s null vector
        // is ill-determined: such a solution is polished on the cubics.
        let residual = cubic_residual(&e);
        if residual > POLISH_ABOVE {
            if let Some(better) = essential(&basis, gauss_newton(&cubics, [x, y, z])).filter(|f| cubic_residual(f) < residual) {
                e = better;
            }
        }
        out.push(e);
    }
    out
}

/// X, Y, Z, W (row-major, orthonormal) spanning the 4-dimensional null
/// space of the five constraints `q2^T E q1 = 0`: the last four columns
/// of Q in the Householder QR of the constraints' 9 x 5 transpose.
fn null_space(q1: &[[f64; 2]; 5], q2: &[[f64; 2]; 5]) -> Option<[[f64; 9]; 4]> {
    let mut columns: [[f64; 9]; 5] = std::array::from_fn(|k| {
        let (p, q) = ([q1[k][0], q1[k][1], 1.0], [q2[k][0], q2[k][1], 1.0]);
        std::array::from_fn(|m| q[m / 3] * p[m % 3])
    });
    let mut reflectors = [[0.0; 9]; 5];
    let mut diagonal = [0.0f64; 5];
    for k in 0..5 {
        let norm = columns[k][k..].iter().map(|v| v * v).sum::<f64>().sqrt();
        let alpha = if columns[k][k] > 0.0 { -norm } else { norm };
        let mut v = [0.0; 9];
        v[k..].copy_from_slice(&columns[k][k..]);
        v[k] -= alpha;
        let v_norm_sq: f64 = v.iter().map(|a| a * a).sum();
        if v_norm_sq > 0.0 {
            let scale = (2.0 / v_norm_sq).sqrt();
            v.iter_mut().for_each(|a| *a *= scale);
        }
        diagonal[k] = alpha;
        for column in columns.iter_mut().skip(k + 1) {
            reflect(&v, column);
        }
        reflectors[k] = v;
    }
    // The five constraints must be independent: R's smallest diagonal
    // entry far from zero next to its largest (as the SVD's fifth
    // singular value next to its first).
    let largest = diagonal.iter().fold(0.0f64, |m, d| m.max(d.abs()));
    if !(diagonal.iter().all(|d| d.abs() > 1e-10 * largest) && largest > 0.0) {
        return None;
    }
    // Q e_j = H_0 H_1 ... H_4 e_j.
    Some(std::array::from_fn(|j| {
        let mut e = [0.0; 9];
        e[5 + j] = 1.0;
        for v in reflectors.iter().rev() {
            reflect(v, &mut e);
        }
        e
    }))
}

/// `x <- (I - v v^T) x`, `v` scaled so that this is a reflection.
fn reflect(v: &[f64; 9], x: &mut [f64; 9]) {
    let dot: f64 = v.iter().zip(x.iter()).map(|(a, b)| a * b).sum();
    x.iter_mut().zip(v).for_each(|(a, b)| *a -= dot * b);
}

/// The ten cubic constraints on (x, y, z): the nine entries of
/// `E E^T E - tr(E E^T) E / 2` and `det E`, as rows of coefficients.
fn constraint_equations(basis: &[[f64; 9]; 4]) -> [Cubic; 10] {
    let e: [[Linear; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| std::array::from_fn(|b| basis[b][3 * i + j])));
    let eet: [[Quadratic; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|j| (0..3).fold([0.0; 10], |acc, k| add(&acc, &linear_by_linear(&e[i][k], &e[j][k]), 1.0)))
    });
    let trace = add(&add(&eet[0][0], &eet[1][1], 1.0), &eet[2][2], 1.0);
    let mut rows = [[0.0; 20]; 10];
    for i in 0..3 {
        for j in 0..3 {
            let eet_e = (0..3).fold([0.0; 20], |acc, k| add(&acc, &quadratic_by_linear(&eet[i][k], &e[k][j]), 1.0));
            rows[3 * i + j] = add(&eet_e, &quadratic_by_linear(&trace, &e[i][j]), -0.5);
        }
    }
    let minor = |a: usize, b: usize, c: usize, d: usize| add(&linear_by_linear(&e[a][c], &e[b][d]), &linear_by_linear(&e[a][d], &e[b][c]), -1.0);
    let det = add(
        &add(&quadratic_by_linear(&minor(1, 2, 1, 2), &e[0][0]), &quadratic_by_linear(&minor(1, 2, 0, 2), &e[0][1]), -1.0),
        &quadratic_by_linear(&minor(1, 2, 0, 1), &e[0][2]),
        1.0,
    );
    rows[9] = det;
    rows
}

/// The elimination's column order (Nistér 2004): the ten monomials
/// eliminated, then x, y and 1 times powers of the hidden variable z.
/// Rows 4-9 of the reduced system then lead with x^2 z, x^2, y^2 z, y^2,
/// xyz and xy, so that row 4 minus z times row 5 (and 6, 7 and 8, 9 alike)
/// leaves only x, y and 1 with polynomials in z as coefficients.
const HIDDEN_Z_ORDER: [[u8; 3]; 20] = [
    [3, 0, 0], [0, 3, 0], [2, 1, 0], [1, 2, 0], [2, 0, 1], [2, 0, 0], [0, 2, 1], [0, 2, 0], [1, 1, 1], [1, 1, 0],
    [1, 0, 2], [1, 0, 1], [1, 0, 0], [0, 1, 2], [0, 1, 1], [0, 1, 0], [0, 0, 3], [0, 0, 2], [0, 0, 1], [0, 0, 0],
];
/// `HIDDEN_Z_ORDER` as columns of `MONOMIALS`.
const HIDDEN_Z_COLUMNS: [usize; 20] = {
    let mut c = [0; 20];
    let mut i = 0;
    while i < 20 {
        c[i] = column(HIDDEN_Z_ORDER[i]);
        i += 1;
    }
    c
};
/// Pairs of reduced rows (`upper - z lower`) that give the three equations.
const HIDDEN_Z_PAIRS: [(usize, usize); 3] = [(4, 5), (6, 7), (8, 9)];

/// A polynomial in z, lowest degree first, up to z^4.
type InZ = [f64; 5];

/// Gauss-Jordan with partial pivoting on the first ten columns (in
/// [`HIDDEN_Z_ORDER`]): row `m` then reads `lead_m + sum_j G[m][j] tail_j
/// = 0`; returns G. `None` where that block is singular (a degenerate
/// configuration).
fn eliminate(mut a: [Cubic; 10]) -> Option<[[f64; 10]; 10]> {
    let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs())).max(f64::MIN_POSITIVE);
    for col in 0..CUBICS {
        let pivot = (col..10).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() <= 1e-14 * scale {
            return None;
        }
        a.swap(col, pivot);
        let p = a[col][col];
        a[col].iter_mut().for_each(|v| *v /= p);
        let pivot_row = a[col];
        for (_, row) in a.iter_mut().enumerate().filter(|(i, _)| *i != col) {
            let f = row[col];
            if f != 0.0 {
                *row = add(row, &pivot_row, -f);
            }
        }
    }
    Some(std::array::from_fn(|m| std::array::from_fn(|j| a[m][CUBICS + j])))
}

/// The 3 x 3 matrix B(z) with `B(z) (x, y, 1)^T = 0` at every solution:
/// row r is reduced row `upper - z lower` of [`HIDDEN_Z_PAIRS`], its
/// entries the coefficients of x, y and 1. G's tail columns are xz^2, xz,
/// x, yz^2, yz, y, z^3, z^2, z, 1.
fn hidden_z_matrix(g: &[[f64; 10]; 10]) -> [[InZ; 3]; 3] {
    HIDDEN_Z_PAIRS.map(|(upper, lower)| {
        let (e, f) = (&g[upper], &g[lower]);
        let times_x_or_y = |k: usize| [e[k + 2], e[k + 1] - f[k + 2], e[k] - f[k + 1], -f[k], 0.0];
        [times_x_or_y(0), times_x_or_y(3), [e[9], e[8] - f[9], e[7] - f[8], e[6] - f[7], -f[6]]]
    })
}

/// The product of two polynomials in z (degree at most 10 together).
fn times(a: &[f64], b: &[f64]) -> Poly {
    let mut out = [0.0; 11];
    for (i, ai) in a.iter().enumerate() {
        for (j, bj) in b.iter().enumerate() {
            out[i + j] += ai * bj;
        }
    }
    out
}

/// det B(z): degree 10 (3 + 3 + 4), the solutions' z among its roots.
fn determinant(b: &[[InZ; 3]; 3]) -> Poly {
    let minor = |r: usize, s: usize, c: usize, d: usize| -> Poly {
        let (p, q) = (times(&b[r][c], &b[s][d]), times(&b[r][d], &b[s][c]));
        std::array::from_fn(|k| p[k] - q[k])
    };
    let (m0, m1, m2) = (minor(1, 2, 1, 2), minor(1, 2, 0, 2), minor(1, 2, 0, 1));
    // x's and y's entries are cubics (their z^4 slot 0), 1's a quartic.
    let (t0, t1, t2) = (times(&b[0][0][..4], &m0[..8]), times(&b[0][1][..4], &m1[..8]), times(&b[0][2], &m2[..7]));
    std::array::from_fn(|k| t0[k] - t1[k] + t2[k])
}

/// `x X + y Y + z Z + W` at unit Frobenius norm; `None` where it is not finite or vanishes.
fn essential(basis: &[[f64; 9]; 4], [x, y, z]: [f64; 3]) -> Option<Matrix3<f64>> {
    let e = Matrix3::from_fn(|i, j| {
        let k = 3 * i + j;
        x * basis[0][k] + y * basis[1][k] + z * basis[2][k] + basis[3][k]
    });
    let norm = e.norm();
    (norm > 1e-12 && e.iter().all(|v| v.is_finite())).then(|| e / norm)
}

/// How far a unit-norm E is from the essential matrices' constraints:
/// `|2 E E^T E - tr(E E^T) E| + |det E|` (the epipolar ones hold by
/// construction, E lying in their null space).
fn cubic_residual(e: &Matrix3<f64>) -> f64 {
    let eet = e * e.transpose();
    (2.0 * eet * e - eet.trace() * e).norm() + e.determinant().abs()
}

/// A solution whose [`cubic_residual`] exceeds this is polished: the
/// eigenproblem's solutions (the Gröbner form this replaced) stood at
/// 1e-10 in one draw of a thousand; of this form's, 8 % exceed it before the
/// polish (measured on 4 000 samples, half true scenes, half random points).
const POLISH_ABOVE: f64 = 1e-12;
/// Gauss-Newton steps of the polish at most; one or two are usual, and
/// four took the worst of those 4 000 samples' solutions from 8e-3 to 6e-10.
const POLISH_STEPS: usize = 4;

/// Gauss-Newton on the ten cubics (x, y, z) from a solution: each
/// residual the cubic's value, each Jacobian row its gradient.
fn gauss_newton(cubics: &[Cubic; 10], mut p: [f64; 3]) -> [f64; 3] {
    for _ in 0..POLISH_STEPS {
        let [x, y, z] = p;
        let power = |v: f64, e: u8| [1.0, v, v * v, v * v * v][e as usize];
        let slope = |v: f64, e: u8| if e == 0 { 0.0 } else { e as f64 * power(v, e - 1) };
        let mut value = [0.0; 20];
        let mut gradient = [[0.0; 3]; 20];
        for (k, m) in MONOMIALS.iter().enumerate() {
            let (a, b, c) = (power(x, m[0]), power(y, m[1]), power(z, m[2]));
            value[k] = a * b * c;
            gradient[k] = [slope(x, m[0]) * b * c, a * slope(y, m[1]) * c, a * b * slope(z, m[2])];
        }
        let (mut jtj, mut jtr) = (Matrix3::<f64>::zeros(), Vector3::<f64>::zeros());
        for row in cubics {
            let r: f64 = row.iter().zip(&value).map(|(c, v)| c * v).sum();
            let j = Vector3::from_fn(|i, _| row.iter().zip(&gradient).map(|(c, g)| c * g[i]).sum());
            jtj += j * j.transpose();
            jtr += j * r;
        }
        let Some(step) = jtj.lu().solve(&jtr).filter(|s| s.iter().all(|v| v.is_finite())) else { break };
        p = [x - step.x, y - step.y, z - step.z];
        if step.norm() <= 1e-12 * (x * x + y * y + z * z).sqrt().max(1.0) {
            break;
        }
    }
    p
}

/// x and y of the solution with this z: B(z)'s null vector, the cross
/// product of the two rows that span most; `None` where B(z) has rank
/// below 2 or the null vector lies at infinity (its last entry 0).
fn x_and_y(b: &[[InZ; 3]; 3], z: f64) -> Option<[f64; 2]> {
    let rows = b.map(|row| Vector3::new(sturm::evaluate(&row[0], z), sturm::evaluate(&row[1], z), sturm::evaluate(&row[2], z)));
    let v = [rows[0].cross(&rows[1]), rows[0].cross(&rows[2]), rows[1].cross(&rows[2])].into_iter().max_by(|a, c| a.norm_squared().total_cmp(&c.norm_squared()))?;
    let scale = rows.iter().map(|r| r.norm_squared()).fold(0.0, f64::max);
    if !(v.z.abs() > 1e-12 * scale && v.norm_squared() > 0.0) {
        return None;
    }
    Some([v.x / v.z, v.y / v.z])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;
    use nalgebra::Rotation3;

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

    /// How far `e` is from solving the sample: the largest of the
    /// epipolar residuals, `|2 E E^T E - tr(E E^T) E|` and `|det E|`.
    fn residual(e: &Matrix3<f64>, q1: &[[f64; 2]; 5], q2: &[[f64; 2]; 5]) -> f64 {
        let cubic = 2.0 * e * e.transpose() * e - (e * e.transpose()).trace() * e;
        let epipolar = (0..5).map(|k| Vector3::new(q2[k][0], q2[k][1], 1.0).dot(&(e * Vector3::new(q1[k][0], q1[k][1], 1.0))).abs());
        epipolar.fold(cubic.norm().max(e.determinant().abs()), f64::max)
    }

    /// kornia-3d's `essential_5pt` (the Gröbner form with its eigenproblem,
    /// a solver we did not write) as the reference: every solution of
    /// ours solves the sample, and every one of kornia's that does (within
    /// [`SOLVES`]) is one of ours, up to sign. On true scenes and on draws
    /// of random points, as RANSAC's wrong samples are. kornia's own
    /// solutions near a double root can be off (one at 6e-5 of the
    /// equations where ours were at 1e-16), so those are not held against us.
    #[cfg(not(target_arch = "wasm32"))]
    #[test]
    fn every_solution_kornia_finds_is_found() {
        /// Measured on 4 000 such samples: ours at most 6.3e-10 (8.9e-13 at
        /// the 99.9th percentile), the eigenproblem's this replaced 1.1e-9.
        const SOLVES: f64 = 1e-9;
        /// Two unit-norm solutions this close are one (measured ~1e-11).
        const SAME: f64 = 1e-6;
        let mut rng = SplitMix64(11);
        let (mut found, mut theirs_valid) = (0, 0);
        for case in 0..1000 {
            let (q1, q2) = if case % 2 == 0 {
                let (q1, q2, _) = scene(1000 + case);
                (q1, q2)
            } else {
                let mut point = || [rng.normal(), rng.normal()];
                (std::array::from_fn(|_| point()), std::array::from_fn(|_| point()))
            };
            let ours = essential_matrices(&q1, &q2);
            for e in &ours {
                let r = residual(e, &q1, &q2);
                assert!(r < SOLVES, "case {case}: a solution of ours is {r:.1e} from solving the sample");
            }
            let to_kornia = |q: &[[f64; 2]; 5]| q.map(|v| kornia_algebra::Vec2F64::new(v[0], v[1]));
            for m in kornia_3d::pose::essential_5pt(&to_kornia(&q1), &to_kornia(&q2)) {
                let e = Matrix3::from_column_slice(&m.to_cols_array());
                let e = e / e.norm();
                if residual(&e, &q1, &q2) >= SOLVES {
                    continue;
                }
                theirs_valid += 1;
                let nearest = ours.iter().map(|f| (e - f).norm().min((e + f).norm())).fold(f64::INFINITY, f64::min);
                assert!(nearest < SAME, "case {case}: kornia's solution is {nearest:.1e} from the nearest of our {}", ours.len());
                found += 1;
            }
        }
        assert!(theirs_valid > 2000 && found == theirs_valid, "{found} of kornia's {theirs_valid} solutions found");
    }

    #[test]
    fn a_degenerate_sample_gives_nothing_and_never_panics() {
        let same = [[0.1, 0.2]; 5];
        assert!(essential_matrices(&same, &same).is_empty());
        let nan = [[f64::NAN, 0.0]; 5];
        let _ = essential_matrices(&nan, &nan);
    }
}
