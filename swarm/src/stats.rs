//! Order statistics for the report.

/// The `q` quantile (0..=1) of `values` by linear interpolation; NaN when empty.
pub fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// The median; NaN when empty.
pub fn median(values: &[f64]) -> f64 {
    quantile(values, 0.5)
}

/// The mean of the finite values; NaN when there are none.
pub fn mean(values: &[f64]) -> f64 {
    let (sum, n) = values
        .iter()
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        sum / n as f64
    }
}

/// A JSON number, or null for NaN and infinities (JSON has neither), rounded to `decimals`.
pub fn number(x: f64, decimals: i32) -> serde_json::Value {
    if x.is_finite() {
        let scale = 10f64.powi(decimals);
        serde_json::json!((x * scale).round() / scale)
    } else {
        serde_json::Value::Null
    }
}

/// `x` with `decimals` decimals, or `-` when it is not finite (tables).
pub fn fixed(x: f64, decimals: usize) -> String {
    if x.is_finite() {
        format!("{x:.decimals$}")
    } else {
        "-".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_and_skip_non_finite() {
        let v = [3.0, 1.0, f64::NAN, 2.0, 4.0];
        assert_eq!(median(&v), 2.5);
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 4.0);
        assert_eq!(mean(&v), 2.5);
        assert!(median(&[]).is_nan() && mean(&[]).is_nan());
        assert_eq!(number(f64::NAN, 2), serde_json::Value::Null);
        assert_eq!(number(0.12345, 3), serde_json::json!(0.123));
    }
}
