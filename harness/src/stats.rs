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

#[cfg(test)]
mod tests {
    use super::*;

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
