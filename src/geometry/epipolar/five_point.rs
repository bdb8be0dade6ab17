//! The minimal essential-matrix solver: five correspondences in normalised
//! camera coordinates to the up to ten essential matrices they admit
//! (Nistér 2004, in the Gröbner-basis form of Stewénius, Engels and Nistér
//! 2006).
//!
//! ```text
//! 5 x 9 epipolar constraints ─→ null space (Householder QR of the 9 x 5
//!      transpose): E = x X + y Y + z Z + W
//!   ─→ det E = 0 and 2 E E^T E - tr(E E^T) E = 0: 10 cubics in x, y, z
//!   ─→ Gauss-Jordan on the 10 x 20 coefficients: each cubic monomial in
//!      terms of the 10 of degree <= 2 (the quotient ring's basis)
//!   ─→ the 10 x 10 matrix of multiplication by x: its real eigenvalues
//!      are the solutions' x
//!   ─→ each x's y and z from the six reduced cubics, linear in
//!      (y, z, y^2, yz, z^2) once x is known
//! ```
//!
//! Every RANSAC draw runs this, so it stays on the stack with fixed-size
//! arrays: no SVD (a QR gives the null space, a 6 x 5 elimination each
//! solution's eigenvector), no heap matrix, products of polynomials by
//! index tables built at compile time.
//!
//! Convention: `q2^T E q1 = 0` for `q = (x, y, 1)` of view 1 and view 2.

use nalgebra::{Matrix3, SMatrix, Schur};

/// Monomials of degree <= 3 in (x, y, z), in the elimination's column
/// order: the ten cubics first (eliminated), then the basis
/// `x^2, xy, xz, y^2, yz, z^2, x, y, z, 1`.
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
    // No NaN reaches the Schur decomposition (see real_eigenvalues).
    if !q1.iter().chain(q2).flatten().all(|v| v.is_finite()) {
        return Vec::new();
    }
    let Some(basis) = null_space(q1, q2) else { return Vec::new() };
    let equations = constraint_equations(&basis);
    let Some(reduced) = eliminate_cubics(equations) else { return Vec::new() };
    let action = action_matrix_of_x(&reduced);
    let mut out = Vec::new();
    for x in real_eigenvalues(&action) {
        let Some([y, z]) = y_and_z(&reduced, x) else { continue };
        let e = Matrix3::from_fn(|i, j| {
            let k = 3 * i + j;
            x * basis[0][k] + y * basis[1][k] + z * basis[2][k] + basis[3][k]
        });
        let norm = e.norm();
        if norm > 1e-12 && e.iter().all(|v| v.is_finite()) {
            out.push(e / norm);
        }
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

/// Gauss-Jordan with partial pivoting on the ten cubic columns: row `m`
/// then reads `cubic_m + sum_j G[m][j] basis_j = 0`; returns G. `None`
/// where the cubic block is singular (a degenerate configuration).
fn eliminate_cubics(mut a: [Cubic; 10]) -> Option<[[f64; 10]; 10]> {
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

/// QR sweeps of the Schur decomposition at most: about 30 an eigenvalue,
/// EISPACK's `hqr` limit. Two or three an eigenvalue are usual.
const SCHUR_MAX_SWEEPS: usize = 300;

/// The action matrix's real eigenvalues: the solutions' x; none where the
/// Schur decomposition does not converge within [`SCHUR_MAX_SWEEPS`]
/// (the sample is then skipped as a degenerate one). Unbounded, nalgebra's
/// Schur ran forever on one action matrix of the demo's hybrid pass, and
/// on any with a non-finite entry.
fn real_eigenvalues(m: &SMatrix<f64, 10, 10>) -> Vec<f64> {
    if !m.iter().all(|v| v.is_finite()) {
        return Vec::new();
    }
    let scale = m.amax().max(1.0);
    let Some(schur) = Schur::try_new(*m, f64::EPSILON, SCHUR_MAX_SWEEPS) else { return Vec::new() };
    schur.complex_eigenvalues().iter().filter(|l| l.re.is_finite() && l.im.abs() <= 1e-8 * scale).map(|l| l.re).collect()
}

/// y and z of the solution whose x is known: the six reduced cubics
/// `cubic_r(x, y, z) + sum_j G[r][j] b_j = 0` (r < 6 are x^3, x^2 y, x^2 z,
/// x y^2, xyz, x z^2) are linear in u = (y, z, y^2, yz, z^2) at fixed x;
/// this is the eigenvector of the action matrix with its last entry 1.
/// Five of the six by elimination with partial pivoting, the sixth (the
/// least independent) left out. `None` where they do not fix u (a
/// repeated root).
fn y_and_z(g: &[[f64; 10]; 10], x: f64) -> Option<[f64; 2]> {
    // Where each basis monomial's coefficient goes at fixed x: into u's
    // column (times a power of x), or into the constant.
    const Y: usize = 0;
    const Z: usize = 1;
    const YY: usize = 2;
    const YZ: usize = 3;
    const ZZ: usize = 4;
    const CONSTANT: usize = 5;
    let x2 = x * x;
    let basis: [(usize, f64); 10] = [(CONSTANT, x2), (Y, x), (Z, x), (YY, 1.0), (YZ, 1.0), (ZZ, 1.0), (CONSTANT, x), (Y, 1.0), (Z, 1.0), (CONSTANT, 1.0)];
    let cubic: [(usize, f64); 6] = [(CONSTANT, x2 * x), (Y, x2), (Z, x2), (YY, x), (YZ, x), (ZZ, x)];
    let mut a = [[0.0f64; 6]; 6];
    for (r, row) in a.iter_mut().enumerate() {
        row[cubic[r].0] += cubic[r].1;
        for (j, &(col, factor)) in basis.iter().enumerate() {
            row[col] += g[r][j] * factor;
        }
    }
    let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs())).max(f64::MIN_POSITIVE);
    for col in 0..5 {
        let pivot = (col..6).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() <= 1e-12 * scale {
            return None;
        }
        a.swap(col, pivot);
        let pivot_row = a[col];
        for row in a.iter_mut().skip(col + 1) {
            let f = row[col] / pivot_row[col];
            *row = add(row, &pivot_row, -f);
        }
    }
    let mut u = [0.0; 5];
    for r in (0..5).rev() {
        let known: f64 = (r + 1..5).map(|c| a[r][c] * u[c]).sum();
        u[r] = (-a[r][CONSTANT] - known) / a[r][r];
    }
    Some([u[Y], u[Z]])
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

    /// An action matrix of the demo's hybrid pass (column-major) on which
    /// nalgebra's unbounded Schur decomposition never returned: the
    /// bounded one gives up on it in well under a second.
    #[test]
    fn the_eigenvalues_return_on_a_matrix_nalgebras_schur_cycles_on() {
        const CYCLING: [f64; 100] = [-0.4545433590212269, -0.03234864824275362, 0.26316865352863456, -0.28900832580280034, 0.05452162083466755, 1.0770412540757055, 1.0, 0.0, 0.0, 0.0, 0.0832976700704608, 0.30516405319084133, -0.767700335668821, -0.37785334756671385, -0.5103746907243538, -0.10722001944375456, 0.0, 1.0, 0.0, 0.0, -1.1658114966831832, 0.08045550160097736, -0.8991530133029735, 0.07888267044519365, -0.011646965611831483, 0.07365257173824302, 0.0, 0.0, 1.0, 0.0, 0.08175202474988905, 0.12389622186007788, 0.09228586452825543, 0.210124354451446, -0.07526913667719515, 0.02047822687304962, 0.0, 0.0, 0.0, 0.0, 0.9095289694810856, -0.3675231915190633, 0.4332912762817115, 0.10704871780633464, -0.4269125008014873, 0.664116689318574, 0.0, 0.0, 0.0, 0.0, 1.4626283455779858, -0.03822380173365936, 1.4233173910860617, 0.09311555603511984, -0.270767508663396, 1.3360682222148643, 0.0, 0.0, 0.0, 0.0, -1.6862648928228285, 0.10673989703545317, -2.7460171021297497, -0.2920506025917734, 0.4738633086064328, -2.0607291529194405, 0.0, 0.0, 0.0, 1.0, 1.1903577198491533, 0.12561335020893652, 0.8726507787218913, -0.1855369514351349, -0.6485646596199617, 0.768781348755928, 0.0, 0.0, 0.0, 0.0, -0.19989617079857425, -0.17286338064154447, 0.5341711347671668, -0.050573658623522116, 0.10819775658486747, 0.5281405817942121, 0.0, 0.0, 0.0, 0.0, 0.6920097414585206, -0.20920504110870983, 0.4382931575165314, 0.0181223755847556, -0.19173927175464178, 1.1847776554518832, 0.0, 0.0, 0.0, 0.0];
        let m = SMatrix::<f64, 10, 10>::from_column_slice(&CYCLING);
        let (done, wait) = std::sync::mpsc::channel();
        std::thread::spawn(move || done.send(real_eigenvalues(&m)).unwrap());
        let roots = wait.recv_timeout(std::time::Duration::from_secs(30)).expect("real_eigenvalues did not return");
        assert!(roots.iter().all(|x| x.is_finite()));
    }

    #[test]
    fn a_degenerate_sample_gives_nothing_and_never_panics() {
        let same = [[0.1, 0.2]; 5];
        assert!(essential_matrices(&same, &same).is_empty());
        let nan = [[f64::NAN, 0.0]; 5];
        let _ = essential_matrices(&nan, &nan);
    }
}
