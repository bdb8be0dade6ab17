//! The real roots of a polynomial of degree at most 10 (the five-point
//! solver's), by Sturm's theorem:
//!
//! ```text
//! p, trimmed of vanishing leading terms, made monic
//!   ─→ Sturm chain p, p', -rem(p, p'), ... (each scaled to unit max)
//!   ─→ bisection of (-B, B] (Fujiwara's bound) by sign-change counts
//!      until each interval holds one root
//!   ─→ each root refined inside its interval: Newton's step where it
//!      stays inside and at least halves the last, else a bisection
//! ```
//!
//! Fixed arrays on the stack: every RANSAC draw runs it.

/// Coefficients, lowest degree first; room for degree 10.
pub type Poly = [f64; 11];

/// Leading coefficients at or below this share of the largest are taken as
/// zero: a root beyond `1 / TRIM` is a solution at infinity of the
/// problem's parametrisation, not one a caller can use.
const TRIM: f64 = 1e-14;
/// A chain remainder at or below this share of its dividend's largest
/// coefficient ends the chain: the polynomial has a repeated root there
/// (or rounding says so), and the chain up to it still counts distinct roots.
const CHAIN_FLOOR: f64 = 1e-13;
/// Bisections of the isolation at most, and Newton or bisection steps of a
/// refinement at most: 2^-60 of the root bound is below f64's resolution of
/// any root the solver meets.
const MAX_HALVINGS: usize = 60;
const MAX_REFINE_STEPS: usize = 100;
/// A refinement stops at a step this small relative to the root: 50 ulps,
/// past which Newton's steps are rounding noise that may never settle.
const CONVERGED: f64 = 50.0 * f64::EPSILON;

/// The distinct real roots of `p` (`p[i]` the coefficient of `z^i`),
/// ascending; none for a constant or a non-finite polynomial.
pub fn real_roots(p: &Poly) -> Vec<f64> {
    let Some((monic, degree)) = monic(p) else { return Vec::new() };
    let chain = Chain::of(&monic, degree);
    let bound = fujiwara_bound(&monic, degree);
    let mut roots = Vec::with_capacity(degree);
    // Intervals (a, b] still to split, with their sign changes V(a), V(b).
    let mut stack = vec![(-bound, bound, chain.sign_changes(-bound), chain.sign_changes(bound), 0)];
    while let Some((a, b, va, vb, depth)) = stack.pop() {
        let count = va.saturating_sub(vb);
        if count == 0 {
            continue;
        }
        if count == 1 {
            roots.push(refine(&monic, degree, a, b));
            continue;
        }
        let mid = 0.5 * (a + b);
        if depth >= MAX_HALVINGS || mid <= a || mid >= b {
            // Roots closer than f64 separates: one root, as a double one is.
            roots.push(mid);
            continue;
        }
        let vm = chain.sign_changes(mid);
        stack.push((mid, b, vm, vb, depth + 1));
        stack.push((a, mid, va, vm, depth + 1));
    }
    roots.sort_by(f64::total_cmp);
    roots
}

/// Every root of the monic `p` lies within this of 0 (Fujiwara 1916:
/// `2 max |a_i|^(1 / (n - i))`, the constant term halved). Tighter than
/// Cauchy's `1 + max |a_i|` where the coefficients are large, so the
/// bisection starts closer to the roots.
fn fujiwara_bound(p: &Poly, degree: usize) -> f64 {
    let term = |i: usize| {
        let a = if i == 0 { 0.5 * p[0].abs() } else { p[i].abs() };
        a.powf(1.0 / (degree - i) as f64)
    };
    // Nudged outward: a root on the bound itself belongs to (-B, B].
    2.0 * (0..degree).map(term).fold(0.0f64, f64::max) * (1.0 + 1e-12) + f64::MIN_POSITIVE
}

/// `p` divided by its leading coefficient, and its degree; `None` where
/// no coefficient above the constant survives [`TRIM`] or one is not finite.
fn monic(p: &Poly) -> Option<(Poly, usize)> {
    if !p.iter().all(|c| c.is_finite()) {
        return None;
    }
    let largest = largest_magnitude(p);
    let degree = (1..p.len()).rev().find(|&i| p[i].abs() > TRIM * largest)?;
    let inverse_lead = 1.0 / p[degree];
    let mut out = [0.0; 11];
    for (o, c) in out.iter_mut().zip(&p[..=degree]) {
        *o = c * inverse_lead;
    }
    Some((out, degree))
}

/// `p(z)`, `p`'s coefficients lowest degree first (Horner's scheme).
pub fn evaluate(p: &[f64], z: f64) -> f64 {
    p.iter().rev().fold(0.0, |acc, c| acc * z + c)
}

/// The largest coefficient's magnitude (0 for none).
fn largest_magnitude(p: &[f64]) -> f64 {
    p.iter().fold(0.0f64, |m, c| m.max(c.abs()))
}

/// `p(z)` and `p'(z)`.
fn horner_with_derivative(p: &Poly, degree: usize, z: f64) -> (f64, f64) {
    let (mut value, mut slope) = (0.0, 0.0);
    for c in p[..=degree].iter().rev() {
        slope = slope * z + value;
        value = value * z + c;
    }
    (value, slope)
}

/// Sturm's chain of a monic polynomial.
struct Chain {
    polys: [Poly; 11],
    degrees: [usize; 11],
    len: usize,
}

impl Chain {
    fn of(p: &Poly, degree: usize) -> Chain {
        let mut chain = Chain { polys: [[0.0; 11]; 11], degrees: [0; 11], len: 2 };
        chain.polys[0] = *p;
        chain.degrees[0] = degree;
        let mut derivative = [0.0; 11];
        for i in 1..=degree {
            derivative[i - 1] = i as f64 * p[i];
        }
        chain.polys[1] = scaled(&derivative, degree - 1);
        chain.degrees[1] = degree - 1;
        while chain.degrees[chain.len - 1] > 0 {
            let (a, da) = (chain.polys[chain.len - 2], chain.degrees[chain.len - 2]);
            let (b, db) = (chain.polys[chain.len - 1], chain.degrees[chain.len - 1]);
            let (remainder, mut dr) = remainder(&a, da, &b, db);
            let scale = largest_magnitude(&a[..=da]);
            let largest = largest_magnitude(&remainder[..=dr]);
            if largest <= CHAIN_FLOOR * scale {
                break;
            }
            // A vanishing leading coefficient would be the next division's
            // divisor: the remainder's degree is the highest that stands.
            while dr > 0 && remainder[dr].abs() <= CHAIN_FLOOR * largest {
                dr -= 1;
            }
            let negated = remainder.map(|c| -c);
            chain.polys[chain.len] = scaled(&negated, dr);
            chain.degrees[chain.len] = dr;
            chain.len += 1;
        }
        chain
    }

    /// Sign changes along the chain at `z`, zeros skipped.
    fn sign_changes(&self, z: f64) -> usize {
        let mut changes = 0;
        let mut last = 0.0f64;
        for k in 0..self.len {
            let v = evaluate(&self.polys[k][..=self.degrees[k]], z);
            if v != 0.0 {
                if last != 0.0 && (v > 0.0) != (last > 0.0) {
                    changes += 1;
                }
                last = v;
            }
        }
        changes
    }
}

/// `p` scaled to unit largest coefficient (a positive factor: the signs,
/// all that the chain is read for, stay).
fn scaled(p: &Poly, degree: usize) -> Poly {
    let largest = largest_magnitude(&p[..=degree]);
    if largest == 0.0 {
        return *p;
    }
    let inverse = 1.0 / largest;
    p.map(|c| c * inverse)
}

/// The remainder of `a / b` (degrees `da > db`) and its nominal degree,
/// `db - 1` (0 where `db` is 0).
fn remainder(a: &Poly, da: usize, b: &Poly, db: usize) -> (Poly, usize) {
    let mut r = *a;
    let inverse_lead = 1.0 / b[db];
    for top in (db..=da).rev() {
        let q = r[top] * inverse_lead;
        for i in 0..=db {
            r[top - db + i] -= q * b[i];
        }
        r[top] = 0.0;
    }
    let dr = db.saturating_sub(1);
    for c in r.iter_mut().skip(dr + 1) {
        *c = 0.0;
    }
    (r, dr)
}

/// The one root of `p` in `(a, b]`. Where `p`'s signs at the ends differ:
/// Newton's step while it stays inside the bracket and is at most half the
/// step before it, else a bisection (so the bracket at least halves every
/// two steps; Newton alone crept where complex roots lie near). Where they
/// do not (a root of even multiplicity, or rounding at an end): Newton
/// from the middle, kept inside.
fn refine(p: &Poly, degree: usize, a: f64, b: f64) -> f64 {
    let (f_a, f_b) = (evaluate(&p[..=degree], a), evaluate(&p[..=degree], b));
    if f_b == 0.0 {
        return b;
    }
    if (f_a > 0.0) == (f_b > 0.0) {
        return newton_inside(p, degree, a, b);
    }
    // `lo` is the end where p is negative.
    let (mut lo, mut hi) = if f_a < 0.0 { (a, b) } else { (b, a) };
    let mut z = 0.5 * (a + b);
    let (mut step, mut last_step) = ((b - a).abs(), (b - a).abs());
    let (mut f, mut df) = horner_with_derivative(p, degree, z);
    for _ in 0..MAX_REFINE_STEPS {
        let newton_leaves = ((z - hi) * df - f) * ((z - lo) * df - f) > 0.0;
        let newton_slow = (2.0 * f).abs() > (last_step * df).abs();
        last_step = step;
        if newton_leaves || newton_slow {
            step = 0.5 * (hi - lo);
            z = lo + step;
        } else {
            step = f / df;
            z -= step;
        }
        if step.abs() <= CONVERGED * z.abs() || step == 0.0 {
            return z;
        }
        (f, df) = horner_with_derivative(p, degree, z);
        if f == 0.0 {
            return z;
        }
        if f < 0.0 {
            lo = z;
        } else {
            hi = z;
        }
    }
    z
}

/// Newton's iteration from the middle of `(a, b)`; a step that would leave
/// it goes halfway from the iterate to the bound it would cross instead.
fn newton_inside(p: &Poly, degree: usize, a: f64, b: f64) -> f64 {
    let mut z = 0.5 * (a + b);
    for _ in 0..MAX_REFINE_STEPS {
        let (f, df) = horner_with_derivative(p, degree, z);
        if f == 0.0 || df == 0.0 {
            return z;
        }
        let mut next = z - f / df;
        if !(next > a && next < b) {
            next = if next <= a { 0.5 * (z + a) } else { 0.5 * (z + b) };
        }
        if (next - z).abs() <= CONVERGED * z.abs().max(f64::MIN_POSITIVE) {
            return next;
        }
        z = next;
    }
    z
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// `prod (z - r_i)`, times `scale`, lowest degree first.
    fn from_roots(roots: &[f64], scale: f64) -> Poly {
        let mut p = [0.0; 11];
        p[0] = scale;
        for (n, r) in roots.iter().enumerate() {
            for i in (0..=n + 1).rev() {
                let lower = if i > 0 { p[i - 1] } else { 0.0 };
                p[i] = lower - r * p[i];
            }
        }
        p
    }

    #[test]
    fn finds_every_real_root_of_products_of_known_factors() {
        let mut rng = SplitMix64(3);
        for case in 0..500 {
            let real = 1 + case % 10;
            let mut roots: Vec<f64> = (0..real).map(|_| 3.0 * rng.normal()).collect();
            // Roots closer than 1e-6 are a double root to any solver in f64.
            roots.sort_by(f64::total_cmp);
            if roots.windows(2).any(|w| w[1] - w[0] < 1e-3) {
                continue;
            }
            let mut p = from_roots(&roots, 0.5 + rng.uniform());
            // Complex pairs (z^2 + 1 scaled) fill the degree up to 10.
            let pairs = (10 - real) / 2;
            for _ in 0..pairs {
                let (re, im) = (rng.normal(), 0.1 + rng.uniform());
                let q = [re * re + im * im, -2.0 * re, 1.0];
                let mut out = [0.0; 11];
                for i in 0..11 {
                    for (j, qj) in q.iter().enumerate() {
                        if i + j < 11 {
                            out[i + j] += p[i] * qj;
                        }
                    }
                }
                p = out;
            }
            let found = real_roots(&p);
            assert_eq!(found.len(), roots.len(), "case {case}: {found:?} against {roots:?}");
            for (f, r) in found.iter().zip(&roots) {
                // Measured up to ~1e-11 on these draws (roots spread over a
                // few units, conditioning set by their separation).
                assert!((f - r).abs() <= 1e-8 * r.abs().max(1.0), "case {case}: root {f} against {r}");
            }
        }
    }

    #[test]
    fn a_vanishing_leading_coefficient_lowers_the_degree() {
        let mut p = from_roots(&[-1.0, 2.0], 1.0);
        p[10] = 1e-20;
        assert_eq!(real_roots(&p), vec![-1.0, 2.0]);
    }

    #[test]
    fn constants_double_roots_and_non_finite_input_give_no_panic() {
        assert!(real_roots(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).is_empty());
        assert!(real_roots(&[0.0; 11]).is_empty());
        assert!(real_roots(&[f64::NAN; 11]).is_empty());
        // (z - 1)^2 (z + 2): 1 once (its double root), -2 once.
        let roots = real_roots(&from_roots(&[1.0, 1.0, -2.0], 1.0));
        assert_eq!(roots.len(), 2, "{roots:?}");
        assert!((roots[0] + 2.0).abs() < 1e-12 && (roots[1] - 1.0).abs() < 1e-6, "{roots:?}");
    }
}
