//! Two-sample Kolmogorov-Smirnov test, two-sided, matching scipy's
//! `ks_2samp(a, b, method="auto")` (scipy 1.17), which river's KSWIN calls.
//!
//! The statistic is the largest gap between the two empirical CDFs, evaluated at every
//! observed value (so ties are handled as scipy does, with right-continuous CDFs). The
//! p-value is exact while both samples have at most 10,000 values, as in scipy: for equal
//! sizes the proportion of lattice paths leaving the band `|x - y| < h` (a Horner-like
//! alternating sum), for unequal sizes the "inside" recursion of Hodges in the form that gives
//! `1 - p` directly (Viehmann 2021). The floating-point operations follow scipy's order, so
//! p-values agree to a few ulps (`tests/conformance.rs` checks 1e-9 relative).
//!
//! Beyond 10,000 values (or when the exact recursion cannot run) scipy switches to the finite-n
//! Kolmogorov distribution of `round(n1 n2 / (n1 + n2))` values; we use Kolmogorov's limiting
//! distribution at `sqrt(n1 n2 / (n1 + n2)) d` instead, which is within a few percent there
//! (documented in `docs/detectors.md`). KSWIN never reaches that branch with sane window sizes.

/// scipy's `MAX_AUTO_N`: above it, `method="auto"` uses the asymptotic distribution.
pub const MAX_EXACT_N: usize = 10_000;

/// Statistic and p-value of a two-sample KS test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KsResult {
    pub statistic: f64,
    pub pvalue: f64,
    /// Whether the p-value came from the exact distribution.
    pub exact: bool,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KsError {
    #[error("ks_2samp: sample {sample} is empty")]
    Empty { sample: char },
    #[error("ks_2samp: sample {sample} value {index} is {value}, not finite")]
    NonFinite {
        sample: char,
        index: usize,
        value: f64,
    },
}

/// Reusable scratch space, so a detector can test every update without allocating.
#[derive(Debug, Clone, Default)]
pub struct KsWorkspace {
    column: Vec<f64>,
}

impl KsWorkspace {
    /// Scratch space sized for samples of up to `n` values each.
    pub fn with_capacity(n: usize) -> Self {
        Self {
            column: Vec::with_capacity(n + 1),
        }
    }
}

/// Two-sided two-sample KS test on unsorted samples (copies and sorts them).
pub fn ks_2samp(a: &[f64], b: &[f64]) -> Result<KsResult, KsError> {
    check(a, 'a')?;
    check(b, 'b')?;
    let mut a = a.to_vec();
    let mut b = b.to_vec();
    a.sort_unstable_by(f64::total_cmp);
    b.sort_unstable_by(f64::total_cmp);
    ks_2samp_sorted(&a, &b, &mut KsWorkspace::default())
}

/// The same test on samples already sorted ascending and checked finite; allocation-free once
/// `ws` has grown to the sample size.
pub fn ks_2samp_sorted(a: &[f64], b: &[f64], ws: &mut KsWorkspace) -> Result<KsResult, KsError> {
    let (n1, n2) = (a.len(), b.len());
    if n1 == 0 {
        return Err(KsError::Empty { sample: 'a' });
    }
    if n2 == 0 {
        return Err(KsError::Empty { sample: 'b' });
    }
    let d = statistic_sorted(a, b);
    if n1.max(n2) <= MAX_EXACT_N {
        let (n1u, n2u) = (n1 as u64, n2 as u64);
        let g = gcd(n1u, n2u);
        let lcm = (n1u / g) * n2u;
        let h = (d * lcm as f64).round_ties_even() as u64;
        let d_exact = h as f64 * 1.0 / lcm as f64;
        if h == 0 {
            return Ok(KsResult {
                statistic: d_exact,
                pvalue: 1.0,
                exact: true,
            });
        }
        let p = if n1 == n2 {
            Some(prob_outside_square(n1u, h))
        } else {
            prob_outside_band(n1u, n2u, g, h, &mut ws.column)
        };
        if let Some(p) = p.filter(|p| (0.0..=1.0).contains(p)) {
            return Ok(KsResult {
                statistic: d_exact,
                pvalue: p,
                exact: true,
            });
        }
        return Ok(asymptotic(n1, n2, d_exact));
    }
    Ok(asymptotic(n1, n2, d))
}

fn check(x: &[f64], sample: char) -> Result<(), KsError> {
    if x.is_empty() {
        return Err(KsError::Empty { sample });
    }
    match x.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(KsError::NonFinite {
            sample,
            index,
            value: x.get(index).copied().unwrap_or(f64::NAN),
        }),
        None => Ok(()),
    }
}

/// `max |F_a(x) - F_b(x)|` over all observed x, with right-continuous ECDFs, computed as
/// scipy does: `cdf_a - cdf_b` at each value, then the larger of the maximum and the clipped
/// negated minimum.
fn statistic_sorted(a: &[f64], b: &[f64]) -> f64 {
    let (n1, n2) = (a.len() as f64, b.len() as f64);
    let (mut i, mut j) = (0usize, 0usize);
    let mut max_diff = f64::NEG_INFINITY;
    let mut min_diff = f64::INFINITY;
    loop {
        let v = match (a.get(i), b.get(j)) {
            (Some(&x), Some(&y)) => x.min(y),
            (Some(&x), None) => x,
            (None, Some(&y)) => y,
            (None, None) => break,
        };
        while a.get(i).is_some_and(|&x| x <= v) {
            i += 1;
        }
        while b.get(j).is_some_and(|&y| y <= v) {
            j += 1;
        }
        let diff = i as f64 / n1 - j as f64 / n2;
        max_diff = max_diff.max(diff);
        min_diff = min_diff.min(diff);
    }
    let min_s = (-min_diff).clamp(0.0, 1.0);
    if min_s > max_diff { min_s } else { max_diff }
}

fn gcd(mut a: u64, mut b: u64) -> u64 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

/// `P(D_{n,n} >= h/n)`: `2 (A0 (1 - A1 (1 - A2 (...))))`, scipy's
/// `_compute_prob_outside_square`.
fn prob_outside_square(n: u64, h: u64) -> f64 {
    let (n, h) = (n as i64, h as i64);
    let mut p = 0.0_f64;
    let mut k = n / h;
    while k >= 0 {
        let mut p1 = 1.0_f64;
        for j in 0..h {
            p1 = (n - k * h - j) as f64 * p1 / (n + k * h + j + 1) as f64;
        }
        p = p1 * (1.0 - p);
        k -= 1;
    }
    2.0 * p
}

/// `P(D_{m,n} >= h/lcm)` for unequal sizes: one sliding column of the lattice-path recursion
/// that counts paths leaving `|x/m - y/n| < h/lcm`, scaled so it yields `1 - p` directly
/// (scipy's `_compute_outer_prob_inside_method`). `None` if the recursion would step outside
/// its column (it cannot for valid input; this keeps a bad case from reading out of bounds).
fn prob_outside_band(m: u64, n: u64, g: u64, h: u64, col: &mut Vec<f64>) -> Option<f64> {
    let (mut m, mut n) = (m as i64, n as i64);
    if m < n {
        (m, n) = (n, m);
    }
    let (g, h) = (g as i64, h as i64);
    let mg = m / g;
    let ng = n / g;
    let ceil_div = |a: i64, b: i64| -> i64 { -((-a).div_euclid(b)) };
    let mut minj: i64 = 0;
    let mut maxj: i64 = ceil_div(h, mg).min(n + 1);
    let mut curlen = maxj - minj;
    let len_a = (2 * maxj + 2).min(n + 1);
    col.clear();
    col.resize(usize::try_from(len_a).ok()?, 1.0);
    for v in col.iter_mut().take(usize::try_from(maxj).ok()?) {
        *v = 0.0;
    }
    for i in 1..=m {
        let (lastminj, lastlen) = (minj, curlen);
        minj = ((ng * i - h).div_euclid(mg) + 1).max(0).min(n);
        maxj = ceil_div(ng * i + h, mg).min(n + 1);
        if maxj <= minj {
            return Some(1.0);
        }
        let mut val = if minj == 0 { 0.0 } else { 1.0 };
        for jj in 0..(maxj - minj) {
            let j = jj + minj;
            let src = usize::try_from(jj + minj - lastminj).ok()?;
            let prev = *col.get(src)?;
            val = (prev * i as f64 + val * j as f64) / (i + j) as f64;
            *col.get_mut(usize::try_from(jj).ok()?)? = val;
        }
        curlen = maxj - minj;
        if lastlen > curlen {
            let start = usize::try_from(maxj - minj).ok()?;
            let end = usize::try_from(maxj - minj + (lastlen - curlen)).ok()?;
            for v in col.iter_mut().take(end).skip(start) {
                *v = 1.0;
            }
        }
    }
    col.get(usize::try_from(maxj - minj - 1).ok()?).copied()
}

/// Kolmogorov's limiting distribution at `sqrt(m n / (m + n)) d`.
fn asymptotic(n1: usize, n2: usize, d: f64) -> KsResult {
    let (m, n) = (n1 as f64, n2 as f64);
    let en = m * n / (m + n);
    KsResult {
        statistic: d,
        pvalue: kolmogorov_sf(en.sqrt() * d).clamp(0.0, 1.0),
        exact: false,
    }
}

/// `P(K > z)` for the Kolmogorov distribution: `2 sum_{k>=1} (-1)^{k-1} exp(-2 k^2 z^2)`
/// for z not small, and `1 - sqrt(2 pi)/z sum exp(-(2k-1)^2 pi^2 / (8 z^2))` below 1.
fn kolmogorov_sf(z: f64) -> f64 {
    if z <= 0.0 {
        return 1.0;
    }
    if z < 1.0 {
        let q = (-std::f64::consts::PI * std::f64::consts::PI / (8.0 * z * z)).exp();
        let mut s = 0.0;
        for k in 1..=20i32 {
            let m = (2 * k - 1) as f64;
            s += q.powf(m * m);
        }
        return 1.0 - (2.0 * std::f64::consts::PI).sqrt() / z * s;
    }
    let mut s = 0.0;
    for k in 1..=100i32 {
        let kf = k as f64;
        let term = (-2.0 * kf * kf * z * z).exp();
        s += if k % 2 == 1 { term } else { -term };
        if term < 1e-300 {
            break;
        }
    }
    2.0 * s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_samples_give_zero_and_one() {
        let a = [1.0, 2.0, 3.0, 4.0];
        let r = ks_2samp(&a, &a).unwrap();
        assert_eq!(r.statistic, 0.0);
        assert_eq!(r.pvalue, 1.0);
    }

    #[test]
    fn disjoint_samples_give_one_and_small_p() {
        let a: Vec<f64> = (0..10).map(f64::from).collect();
        let b: Vec<f64> = (100..110).map(f64::from).collect();
        let r = ks_2samp(&a, &b).unwrap();
        assert_eq!(r.statistic, 1.0);
        // P(D_{10,10} = 1) = 2 / binom(20, 10).
        let expect = 2.0 / 184_756.0;
        assert!(
            (r.pvalue - expect).abs() < 1e-15 * expect.max(1.0),
            "{}",
            r.pvalue
        );
    }

    #[test]
    fn unequal_disjoint_matches_combinatorics() {
        let a: Vec<f64> = (0..3).map(f64::from).collect();
        let b: Vec<f64> = (10..15).map(f64::from).collect();
        let r = ks_2samp(&a, &b).unwrap();
        assert_eq!(r.statistic, 1.0);
        // Two of binom(8, 3) = 56 orderings reach D = 1.
        assert!((r.pvalue - 2.0 / 56.0).abs() < 1e-14, "{}", r.pvalue);
    }

    #[test]
    fn ties_use_right_continuous_cdfs() {
        // F_a jumps to 1 at 1.0; F_b is 1/2 there and 1 at 2.0.
        let r = ks_2samp(&[1.0, 1.0], &[1.0, 2.0]).unwrap();
        assert_eq!(r.statistic, 0.5);
    }

    #[test]
    fn symmetric_in_its_arguments() {
        let a = [0.3, 1.2, -0.7, 2.2, 0.1, 0.9, 1.7];
        let b = [0.5, -1.1, 0.0, 0.4, -0.2];
        let (x, y) = (ks_2samp(&a, &b).unwrap(), ks_2samp(&b, &a).unwrap());
        assert_eq!(x.statistic, y.statistic);
        assert_eq!(x.pvalue, y.pvalue);
    }

    #[test]
    fn rejects_empty_and_non_finite() {
        assert!(matches!(
            ks_2samp(&[], &[1.0]),
            Err(KsError::Empty { sample: 'a' })
        ));
        assert!(matches!(
            ks_2samp(&[1.0, f64::NAN], &[1.0]),
            Err(KsError::NonFinite {
                sample: 'a',
                index: 1,
                ..
            })
        ));
    }

    #[test]
    fn large_samples_use_the_limiting_distribution() {
        let a: Vec<f64> = (0..10_001).map(|i| i as f64).collect();
        let b: Vec<f64> = (0..10_001).map(|i| i as f64 + 300.0).collect();
        let r = ks_2samp(&a, &b).unwrap();
        assert!(!r.exact);
        assert!((r.statistic - 300.0 / 10_001.0).abs() < 1e-12);
        let z = (10_001.0_f64 / 2.0).sqrt() * r.statistic;
        assert_eq!(r.pvalue, kolmogorov_sf(z));
        assert!(r.pvalue > 1e-4 && r.pvalue < 1e-3, "{}", r.pvalue);
    }

    #[test]
    fn kolmogorov_series_agree_where_they_meet() {
        // Both branches at z = 1 (the switch point).
        let z: f64 = 1.0;
        let q = (-std::f64::consts::PI.powi(2) / (8.0 * z * z)).exp();
        let small: f64 = 1.0
            - (2.0 * std::f64::consts::PI).sqrt() / z
                * (1..=20)
                    .map(|k| q.powi((2 * k - 1) * (2 * k - 1)))
                    .sum::<f64>();
        assert!((small - kolmogorov_sf(z)).abs() < 1e-14);
        // Known value: P(K > 1) = 0.26999967167735456.
        assert!((kolmogorov_sf(1.0) - 0.269_999_671_677_354_6).abs() < 1e-13);
    }

    proptest::proptest! {
        #[test]
        fn statistic_and_p_value_are_in_range_and_symmetric(
            a in proptest::collection::vec(-5.0f64..5.0, 1..60),
            b in proptest::collection::vec(-5.0f64..5.0, 1..60),
            round in proptest::bool::ANY,
        ) {
            // Rounding to one decimal makes ties common.
            let r1 = |v: &Vec<f64>| -> Vec<f64> {
                v.iter().map(|x| if round { (x * 10.0).round() / 10.0 } else { *x }).collect()
            };
            let (a, b) = (r1(&a), r1(&b));
            let x = ks_2samp(&a, &b).unwrap();
            let y = ks_2samp(&b, &a).unwrap();
            proptest::prop_assert!((0.0..=1.0).contains(&x.statistic));
            proptest::prop_assert!((0.0..=1.0).contains(&x.pvalue));
            // Exact at these sizes, unless the recursion's probability falls outside [0, 1] by
            // rounding, when scipy and this code fall back to the asymptotic p-value.
            proptest::prop_assert_eq!(x.exact, y.exact);
            proptest::prop_assert_eq!(x.statistic, y.statistic);
            proptest::prop_assert_eq!(x.pvalue, y.pvalue);
        }
    }
}
