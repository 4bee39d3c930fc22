//! Summary statistics of an error series, computed as evo (numpy) does.

use serde::{Deserialize, Serialize};

/// The statistics evo prints for an error series. `std` is the population
/// standard deviation (numpy's default `ddof = 0`) and `median` averages the
/// two middle values of an even count, so the figures match evo's.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    /// Number of errors.
    pub count: usize,
    /// Root mean square.
    pub rmse: f64,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Smallest error.
    pub min: f64,
    /// Largest error.
    pub max: f64,
    /// Sum of squared errors.
    pub sse: f64,
}

impl ErrorStats {
    /// The statistics of `errors`; `None` for an empty series or one that
    /// holds a non-finite value (a NaN would otherwise poison every figure
    /// silently).
    pub fn from_errors(errors: &[f64]) -> Option<ErrorStats> {
        if errors.is_empty() || errors.iter().any(|e| !e.is_finite()) {
            return None;
        }
        let n = errors.len() as f64;
        let sse: f64 = errors.iter().map(|e| e * e).sum();
        let mean = errors.iter().sum::<f64>() / n;
        let var = errors.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / n;
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        let mid = sorted.len() / 2;
        let median = if sorted.len() % 2 == 1 {
            sorted[mid]
        } else {
            0.5 * (sorted[mid - 1] + sorted[mid])
        };
        Some(ErrorStats {
            count: errors.len(),
            rmse: (sse / n).sqrt(),
            mean,
            median,
            std: var.sqrt(),
            min: sorted[0],
            max: sorted[sorted.len() - 1],
            sse,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn matches_numpy_on_a_small_series() {
        // numpy: rmse 2.7386127875258306, std 1.118033988749895, median 2.5.
        let s = ErrorStats::from_errors(&[4.0, 1.0, 3.0, 2.0]).unwrap();
        assert_eq!(s.count, 4);
        assert_relative_eq!(s.rmse, 2.7386127875258306, max_relative = 1e-15);
        assert_relative_eq!(s.std, 1.118033988749895, max_relative = 1e-15);
        assert_eq!(
            (s.median, s.mean, s.min, s.max, s.sse),
            (2.5, 2.5, 1.0, 4.0, 30.0)
        );
        assert_eq!(
            ErrorStats::from_errors(&[1.0, 5.0, 2.0]).unwrap().median,
            2.0
        );
    }

    #[test]
    fn empty_or_nan_gives_none() {
        assert!(ErrorStats::from_errors(&[]).is_none());
        assert!(ErrorStats::from_errors(&[1.0, f64::NAN]).is_none());
    }
}
