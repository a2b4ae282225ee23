//! Real roots of small polynomials on an interval.
//!
//! A polynomial `p(x) = a_0 + a_1 x + … + a_n x^n` (coefficients in
//! ascending order) is monotone between consecutive real roots of its
//! derivative, so it has at most one root there. [`real_roots_in`] finds
//! the derivative's roots recursively (a linear polynomial's root in closed
//! form), and in each monotone piece `[l, h]` where `p` changes sign it
//! finds the root by Newton's method kept inside the bracket (a bisection
//! step whenever Newton would leave it or shrinks it too little). Every
//! simple root is found to a few ulps. A double root (where `p` touches
//! zero without crossing it), or two roots closer than rounding can tell
//! apart, is no sign change: it is reported as the critical point between,
//! where `|p|` is within [`NEAR_ZERO`] of the size of its terms. So the
//! result may hold a point that is only nearly a root; a caller checks its
//! candidates against its own equations.
//!
//! Used by the closed-form P3P solver (a quartic), so written for degree
//! ≤ [`MAX_DEGREE`] without allocation.

use std::cmp::Ordering;

/// The highest degree [`real_roots_in`] takes.
pub const MAX_DEGREE: usize = 4;

/// The roots found: at most the degree's sign changes and the critical
/// points between them, `2 · MAX_DEGREE − 1` in all.
pub type Roots = ([f64; 2 * MAX_DEGREE - 1], usize);

/// A critical point is reported as a (double) root when `|p|` there is at
/// most this fraction of `Σ |a_k x^k|`.
pub const NEAR_ZERO: f64 = 1e-9;

/// `p(x)` by Horner's rule.
pub fn eval(a: &[f64], x: f64) -> f64 {
    a.iter().rev().fold(0.0, |acc, &c| acc * x + c)
}

/// `(p(x), p'(x))` by Horner's rule.
fn eval_with_derivative(a: &[f64], x: f64) -> (f64, f64) {
    let mut p = 0.0;
    let mut d = 0.0;
    for &c in a.iter().rev() {
        d = d * x + p;
        p = p * x + c;
    }
    (p, d)
}

/// The coefficients of `p · q`; their degrees may sum to at most
/// [`MAX_DEGREE`].
///
/// # Panics
/// If they sum to more.
pub fn product(p: &[f64], q: &[f64]) -> [f64; MAX_DEGREE + 1] {
    assert!(
        p.len() + q.len() <= MAX_DEGREE + 2,
        "degree above {MAX_DEGREE}"
    );
    let mut out = [0.0; MAX_DEGREE + 1];
    for (i, pi) in p.iter().enumerate() {
        for (j, qj) in q.iter().enumerate() {
            out[i + j] += pi * qj;
        }
    }
    out
}

/// Cauchy's bound `1 + max_k |a_k / a_n|`: every root has a smaller
/// modulus. `None` for a polynomial that is zero everywhere.
pub fn cauchy_bound(a: &[f64]) -> Option<f64> {
    let a = trimmed(a);
    let (lead, rest) = a.split_last()?;
    Some(1.0 + rest.iter().map(|c| (c / lead).abs()).fold(0.0, f64::max))
}

/// The coefficients without trailing (leading-order) zeros.
fn trimmed(a: &[f64]) -> &[f64] {
    let mut n = a.len();
    while n > 0 && a[n - 1] == 0.0 {
        n -= 1;
    }
    &a[..n]
}

/// The real roots of `p` in the closed interval `[lo, hi]`, ascending.
///
/// `a` holds at most `MAX_DEGREE + 1` coefficients (ascending order; zero
/// leading coefficients lower the degree). A polynomial that is zero
/// everywhere, or coefficients that are not finite, give no roots.
///
/// # Panics
/// If `a` has more than `MAX_DEGREE + 1` coefficients.
pub fn real_roots_in(a: &[f64], lo: f64, hi: f64) -> Roots {
    assert!(a.len() <= MAX_DEGREE + 1, "degree above {MAX_DEGREE}");
    let mut out = ([0.0; 2 * MAX_DEGREE - 1], 0);
    let a = trimmed(a);
    let ordered = matches!(lo.partial_cmp(&hi), Some(Ordering::Less | Ordering::Equal));
    if a.len() < 2 || !ordered || a.iter().any(|c| !c.is_finite()) {
        return out;
    }
    // the derivative's roots split [lo, hi] into monotone pieces
    let mut d = [0.0; MAX_DEGREE];
    for (k, c) in a.iter().enumerate().skip(1) {
        d[k - 1] = k as f64 * c;
    }
    let critical = if a.len() == 2 {
        ([0.0; 2 * MAX_DEGREE - 1], 0)
    } else {
        real_roots_in(&d[..a.len() - 1], lo, hi)
    };
    let mut left = lo;
    let mut f_left = eval(a, lo);
    let ends = critical.0[..critical.1].iter().copied().chain([hi]);
    for (k, right) in ends.enumerate() {
        let f_right = eval(a, right);
        if f_left == 0.0 {
            push(&mut out, left);
        } else if f_right != 0.0 && (f_left < 0.0) != (f_right < 0.0) {
            push(&mut out, bracketed_root(a, left, right, f_left));
        }
        if k < critical.1 && f_right != 0.0 && f_right.abs() <= NEAR_ZERO * magnitude(a, right) {
            push(&mut out, right);
        }
        left = right;
        f_left = f_right;
    }
    if f_left == 0.0 {
        push(&mut out, left);
    }
    out
}

/// `Σ |a_k x^k|`, the size of the terms whose sum is `p(x)`.
fn magnitude(a: &[f64], x: f64) -> f64 {
    let x = x.abs();
    a.iter().rev().fold(0.0, |acc, &c| acc * x + c.abs())
}

/// Appends `x` unless it repeats the last root (a root on a critical point
/// that ends one piece and starts the next).
fn push(out: &mut Roots, x: f64) {
    if out.1 > 0 && out.0[out.1 - 1] == x {
        return;
    }
    if out.1 < out.0.len() {
        out.0[out.1] = x;
        out.1 += 1;
    }
}

/// The root of `p` in `[l, h]`, where `p` is monotone, `p(l) = f_l` and
/// `p(h)` has the other sign.
fn bracketed_root(a: &[f64], mut l: f64, mut h: f64, f_l: f64) -> f64 {
    let rising = f_l < 0.0;
    let mut x = 0.5 * (l + h);
    for _ in 0..100 {
        let (f, df) = eval_with_derivative(a, x);
        if f == 0.0 {
            return x;
        }
        if (f < 0.0) == rising {
            l = x;
        } else {
            h = x;
        }
        let newton = x - f / df;
        let next = if newton > l && newton < h && (newton - x).abs() < 0.5 * (h - l) {
            newton
        } else {
            0.5 * (l + h)
        };
        if next == x || h - l <= 4.0 * f64::EPSILON * l.abs().max(h.abs()) {
            return next;
        }
        x = next;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Coefficients of `c · Π (x − r_k)`.
    fn from_roots(c: f64, roots: &[f64]) -> Vec<f64> {
        let mut a = vec![c];
        for &r in roots {
            let mut next = vec![0.0; a.len() + 1];
            for (k, &ak) in a.iter().enumerate() {
                next[k + 1] += ak;
                next[k] -= r * ak;
            }
            a = next;
        }
        a
    }

    /// `got` holds every one of `roots` (to 1e-9 relative), and nothing
    /// else but critical points where `a` nearly vanishes (see the module
    /// doc: two roots close together, or a complex pair near the axis, are
    /// no sign change there).
    fn are_the_roots(a: &[f64], roots: &[f64], got: &[f64]) -> bool {
        let near = |x: f64, r: f64| (x - r).abs() <= 1e-9 * (1.0 + r.abs());
        roots.iter().all(|r| got.iter().any(|g| near(*g, *r)))
            && got.iter().all(|g| {
                roots.iter().any(|r| near(*g, *r))
                    || eval(a, *g).abs() <= NEAR_ZERO * magnitude(a, *g)
            })
    }

    #[test]
    fn known_polynomials() {
        // (x − 1)(x − 2)(x − 3)(x − 4)
        let (r, n) = real_roots_in(&from_roots(1.0, &[1.0, 2.0, 3.0, 4.0]), -10.0, 10.0);
        assert_eq!(n, 4);
        for (got, want) in r.iter().zip([1.0, 2.0, 3.0, 4.0]) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        // the interval limits which are reported
        let (r, n) = real_roots_in(&from_roots(1.0, &[1.0, 2.0, 3.0, 4.0]), 1.5, 3.5);
        assert_eq!(&r[..n], &[2.0, 3.0]);
        // x² + 1: none
        assert_eq!(real_roots_in(&[1.0, 0.0, 1.0], -5.0, 5.0).1, 0);
        // a double root on a critical point: x² (reported once)
        let (r, n) = real_roots_in(&[0.0, 0.0, 1.0], -1.0, 1.0);
        assert_eq!(&r[..n], &[0.0]);
        // a double root off the grid of exact values: (x − 0.1)² (x − 3),
        // and two roots 1e-9 apart, which rounding cannot separate
        for gap in [0.0, 1e-9] {
            let (r, n) = real_roots_in(&from_roots(1.0, &[0.1, 0.1 + gap, 3.0]), -5.0, 5.0);
            assert!(
                r[..n].iter().any(|x| (x - 0.1).abs() < 1e-7),
                "{:?}",
                &r[..n]
            );
            assert!(
                r[..n].iter().any(|x| (x - 3.0).abs() < 1e-12),
                "{:?}",
                &r[..n]
            );
        }
        // a minimum away from zero is no root: x² + 1e-3
        assert_eq!(real_roots_in(&[1e-3, 0.0, 1.0], -1.0, 1.0).1, 0);
        // leading zeros lower the degree; constants and zero have no roots
        let (r, n) = real_roots_in(&[-2.0, 1.0, 0.0, 0.0, 0.0], 0.0, 5.0);
        assert_eq!(&r[..n], &[2.0]);
        assert_eq!(real_roots_in(&[3.0], -1.0, 1.0).1, 0);
        assert_eq!(real_roots_in(&[0.0; 5], -1.0, 1.0).1, 0);
        assert_eq!(real_roots_in(&[f64::NAN, 1.0], -1.0, 1.0).1, 0);
        // a root at an end of the interval
        let (r, n) = real_roots_in(&[-1.0, 1.0], 1.0, 2.0);
        assert_eq!(&r[..n], &[1.0]);
    }

    #[test]
    fn products_and_bounds() {
        // (x − 1)(x + 2) = x² + x − 2, times (x − 3)
        let p = product(&[-1.0, 1.0], &[2.0, 1.0]);
        assert_eq!(p, [-2.0, 1.0, 1.0, 0.0, 0.0]);
        assert_eq!(product(&p[..3], &[-3.0, 1.0]), [6.0, -5.0, -2.0, 1.0, 0.0]);
        // roots 1, −2, 3: the bound 1 + 6 = 7 exceeds them all
        assert_eq!(cauchy_bound(&[6.0, -5.0, -2.0, 1.0, 0.0]), Some(7.0));
        assert_eq!(cauchy_bound(&[0.0; 3]), None);
    }

    proptest! {
        /// Every root of a product of distinct linear factors is found,
        /// whatever the scale of the leading coefficient.
        #[test]
        fn roots_of_a_product_are_found(
            mut roots in proptest::collection::vec(-50.0f64..50.0, 1..=4),
            scale in -6i32..6,
            sign in prop_oneof![Just(1.0), Just(-1.0)],
        ) {
            roots.sort_by(f64::total_cmp);
            prop_assume!(roots.windows(2).all(|w| w[1] - w[0] > 1e-2));
            let a = from_roots(sign * 10f64.powi(scale), &roots);
            let (got, n) = real_roots_in(&a, -100.0, 100.0);
            prop_assert!(are_the_roots(&a, &roots, &got[..n]), "{:?} for {:?}", &got[..n], roots);
        }

        /// A quadratic factor without real roots adds none.
        #[test]
        fn complex_pairs_are_not_roots(
            r in -20.0f64..20.0, s in -20.0f64..20.0,
            re in -20.0f64..20.0, im in 0.1f64..20.0,
        ) {
            prop_assume!((r - s).abs() > 1e-2);
            let lin = from_roots(1.0, &[r, s]);
            let quad = [re * re + im * im, -2.0 * re, 1.0];
            let a = product(&lin, &quad);
            let (got, n) = real_roots_in(&a, -100.0, 100.0);
            prop_assert!(are_the_roots(&a, &[r, s], &got[..n]), "{:?} for {} {}", &got[..n], r, s);
        }
    }
}
