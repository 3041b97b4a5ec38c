//! Order statistics for the benchmarks' and tests' summaries.

/// The `q` quantile of `v`, sorting it: the element at the rounded position `q·(len − 1)`, so
/// that `q` = 0.5 is the median `v[len / 2]`; NaN when `v` is empty.
pub fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

#[cfg(test)]
mod tests {
    #[test]
    fn quantiles_pick_the_rounded_position() {
        let mut v = vec![5.0, 1.0, 4.0, 2.0, 3.0];
        assert_eq!(super::percentile(&mut v, 0.5), 3.0);
        assert_eq!(super::percentile(&mut v, 0.0), 1.0);
        assert_eq!(super::percentile(&mut v, 1.0), 5.0);
        assert_eq!(super::percentile(&mut v, 0.9), 5.0);
        assert!(super::percentile(&mut [], 0.5).is_nan());
    }
}
