//! Scoring (MODEL.md section 5): log-space normalisation. The BIC prior `-N log k` is
//! added where children are scored.

/// `log(x_i / sum_j x_j)` for each `x_i` given as logs, or `None` when every term is
/// `-inf` (or there is none). Computed as `(x_i - max) - log sum exp(x_j - max)`, so that
/// the result stays exact however large the logs are (with `x_i - (max + log sum)`, the
/// log sum vanishes next to a max of 1e300).
pub fn log_normalise(xs: &[f64]) -> Option<Vec<f64>> {
    let max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if max == f64::NEG_INFINITY {
        return None;
    }
    let ln_sum = xs.iter().map(|x| (x - max).exp()).sum::<f64>().ln();
    Some(xs.iter().map(|x| (x - max) - ln_sum).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalising_is_stable_at_any_scale() {
        for scale in [0.0, 1000.0, -1e300, 1e300] {
            let p = log_normalise(&[scale, scale, scale, scale]).unwrap();
            assert!(
                p.iter().all(|&x| (x + 4f64.ln()).abs() < 1e-12),
                "{scale}: {p:?}"
            );
        }
        let p = log_normalise(&[0.0, f64::NEG_INFINITY]).unwrap();
        assert_eq!(p, vec![0.0, f64::NEG_INFINITY]);
        assert_eq!(log_normalise(&[]), None);
        assert_eq!(log_normalise(&[f64::NEG_INFINITY]), None);
    }
}
