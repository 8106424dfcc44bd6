//! Success-rate statistics.

/// Two-sided 95% normal quantile.
pub const Z95: f64 = 1.959_963_984_540_054;

/// Wilson score interval for `successes` out of `n` (the interval LIBERO-style tables should carry:
/// unlike the normal approximation it stays inside [0, 1] and is sensible at 0% and 100%).
pub fn wilson(successes: u64, n: u64, z: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let n = n as f64;
    let p = successes as f64 / n;
    let z2 = z * z;
    let denom = 1.0 + z2 / n;
    let center = (p + z2 / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / denom;
    // At 0 and n the bounds are exactly 0 and 1; say so instead of leaving rounding residue.
    let lo = if successes == 0 { 0.0 } else { (center - half).max(0.0) };
    let hi = if successes as f64 == n { 1.0 } else { (center + half).min(1.0) };
    (lo, hi)
}

fn ln_choose(ln_fact: &[f64], n: u64, k: u64) -> f64 {
    ln_fact[n as usize] - ln_fact[k as usize] - ln_fact[(n - k) as usize]
}

/// Two-sided Fisher exact test of the 2x2 table (successes, failures) of two samples: the total
/// probability, under a common rate, of every table with the same margins that is at most as likely
/// as the observed one (scipy's and R's definition, with their relative tolerance of 1e-7).
pub fn fisher_exact(s1: u64, f1: u64, s2: u64, f2: u64) -> f64 {
    let (n1, n2) = (s1 + f1, s2 + f2);
    let (k, n) = (s1 + s2, n1 + n2);
    if n1 == 0 || n2 == 0 {
        return 1.0;
    }
    let mut ln_fact = vec![0.0f64; n as usize + 1];
    for i in 1..=n as usize {
        ln_fact[i] = ln_fact[i - 1] + (i as f64).ln();
    }
    let ln_total = ln_choose(&ln_fact, n, k);
    let p = |x: u64| (ln_choose(&ln_fact, n1, x) + ln_choose(&ln_fact, n2, k - x) - ln_total).exp();
    let observed = p(s1);
    let (lo, hi) = (k.saturating_sub(n2), k.min(n1));
    let total: f64 = (lo..=hi).map(p).filter(|&q| q <= observed * (1.0 + 1e-7)).sum();
    total.min(1.0)
}

/// The smallest two-sided Fisher p-value any outcome could reach with these sample sizes (all
/// successes in one sample, none in the other): above alpha, no result can be significant.
pub fn fisher_min_p(n1: u64, n2: u64) -> f64 {
    fisher_exact(n1, 0, 0, n2).min(fisher_exact(0, n1, n2, 0))
}

/// McNemar's exact test of paired outcomes: the two-sided sign test of the discordant pairs, `b`
/// won by one side and `c` by the other, against even odds (twice the smaller binomial tail, at
/// most 1). Concordant pairs carry no information about a difference and do not enter it. For
/// p = 1/2 this is R's `binom.test(min(b, c), b + c)` and `mcnemar.test`'s exact counterpart.
pub fn mcnemar_exact(b: u64, c: u64) -> f64 {
    let n = b + c;
    if n == 0 {
        return 1.0;
    }
    let mut ln_fact = vec![0.0f64; n as usize + 1];
    for i in 1..=n as usize {
        ln_fact[i] = ln_fact[i - 1] + (i as f64).ln();
    }
    let ln_half_n = n as f64 * std::f64::consts::LN_2;
    let tail: f64 = (0..=b.min(c)).map(|x| (ln_choose(&ln_fact, n, x) - ln_half_n).exp()).sum();
    (2.0 * tail).min(1.0)
}

/// The smallest p-value [`mcnemar_exact`] could reach with `pairs` pairs (every one discordant,
/// all the same way): above alpha, no outcome of so few pairs can be significant.
pub fn mcnemar_min_p(pairs: u64) -> f64 {
    mcnemar_exact(pairs, 0)
}

/// Holm's step-down adjustment of a family of p-values (R's `p.adjust(p, "holm")`), in the input
/// order: the i-th smallest is multiplied by (m - i + 1), made monotone, capped at 1. Rejecting
/// where the adjusted value is below alpha keeps the family-wise error rate at alpha under any
/// dependence between the tests.
pub fn holm(p: &[f64]) -> Vec<f64> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&i, &j| p[i].total_cmp(&p[j]));
    let mut out = vec![0.0; m];
    let mut running = 0.0f64;
    for (rank, &i) in order.iter().enumerate() {
        running = running.max(((m - rank) as f64 * p[i]).min(1.0));
        out[i] = running;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mcnemar_matches_exact_binomial_sums() {
        // Reference: exact rational arithmetic (Python's fractions and math.comb) of twice the
        // smaller Binomial(b + c, 1/2) tail, which is what R's binom.test computes for p = 1/2.
        // (150, 86) is the discordant pair count of Agresti's presidential-approval table
        // (An Introduction to Categorical Data Analysis, 2nd ed., Table 8.1: 794, 150, 86, 570).
        for ((b, c), want) in [
            ((150, 86), 3.715936139571442e-05),
            ((2, 10), 0.03857421875),
            ((1, 9), 0.021484375),
            ((0, 5), 0.0625),
            ((0, 6), 0.03125),
            ((7, 2), 0.1796875),
            ((12, 4), 0.076812744140625),
        ] {
            let got = mcnemar_exact(b, c);
            assert!((got - want).abs() <= 1e-9 * want, "({b}, {c}): {got} vs {want}");
            assert_eq!(got, mcnemar_exact(c, b), "symmetric");
        }
        assert_eq!(mcnemar_exact(3, 3), 1.0);
        assert_eq!(mcnemar_exact(0, 0), 1.0, "no discordant pair: no evidence either way");
        assert!(mcnemar_min_p(5) >= 0.05 && mcnemar_min_p(6) < 0.05, "six pairs are the fewest that can reach 0.05");
    }

    #[test]
    fn holm_matches_r_p_adjust() {
        // R: p.adjust(c(0.01, 0.04, 0.03, 0.005), "holm") is 0.03 0.06 0.06 0.02 (sorted
        // 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1 = 0.02, 0.03, 0.06, 0.04, then monotone).
        let got = holm(&[0.01, 0.04, 0.03, 0.005]);
        for (g, w) in got.iter().zip([0.03, 0.06, 0.06, 0.02]) {
            assert!((g - w).abs() < 1e-12, "{got:?}");
        }
        assert_eq!(holm(&[0.5, 0.9]), vec![1.0, 1.0], "capped at 1");
        assert_eq!(holm(&[0.02]), vec![0.02], "one test is not adjusted");
        assert!(holm(&[]).is_empty());
    }

    #[test]
    fn fisher_matches_exact_reference_values() {
        // Reference: exact rational arithmetic (Python's math.comb), the definition scipy uses.
        for (t, want) in [
            ((8, 2, 1, 5), 0.03496503496503496),
            ((45, 5, 30, 20), 0.0009668432030628979),
            ((0, 10, 0, 10), 1.0),
            ((10, 0, 0, 10), 1.082508822446903e-05),
            ((3, 0, 0, 3), 0.1),
            ((20, 30, 35, 15), 0.004635020180798909),
            ((50, 0, 47, 3), 0.24242424242424243),
        ] {
            let got = fisher_exact(t.0, t.1, t.2, t.3);
            assert!((got - want).abs() <= 1e-9 * want.max(1e-3), "{t:?}: {got} vs {want}");
        }
        assert_eq!(fisher_min_p(3, 3), fisher_exact(3, 0, 0, 3));
        assert!(fisher_min_p(1, 1) >= 0.99);
    }

    #[test]
    fn wilson_matches_reference_values() {
        // Reference: statsmodels proportion_confint(method="wilson") for these counts.
        let (lo, hi) = wilson(8, 10, Z95);
        assert!((lo - 0.4901625).abs() < 1e-6 && (hi - 0.9433178).abs() < 1e-6, "{lo} {hi}");
        let (lo, hi) = wilson(0, 50, Z95);
        assert!(lo == 0.0 && (hi - 0.0713476).abs() < 1e-6, "{hi}");
        let (lo, hi) = wilson(50, 50, Z95);
        assert!((lo - 0.9286524).abs() < 1e-6 && hi == 1.0, "{lo}");
        assert_eq!(wilson(0, 0, Z95), (0.0, 1.0));
    }
}
