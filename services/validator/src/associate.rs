//! Timestamp association of two trajectories, as evo's
//! `evo.core.sync.associate_trajectories` (method `nearest_time`) does it.
//!
//! evo walks the trajectory with *fewer* poses and, for each of its stamps,
//! takes the nearest stamp of the other one (an earlier one on a tie) if it
//! is within `max_diff`; the `offset` is added to the second (estimated)
//! trajectory's stamps. A pose of the longer trajectory can therefore be
//! matched twice, and a pose of the shorter one at most once. Reproducing
//! this exactly matters because `evo_ape` figures depend on which poses
//! pair up.
//!
//! One deliberate difference: evo compares stamps as `f64` seconds (about
//! 0.2 µs resolution at Unix-epoch magnitudes); here they are compared in
//! exact integer nanoseconds, so only a difference lying within rounding of
//! `max_diff`, or an exact tie between two neighbours, could be decided
//! differently.

use isfm_dataset::tum::StampedPose;

/// Seconds to nanoseconds, rounded; saturating so that a silly value (say
/// `--max-diff 1e300`) means "anything" instead of wrapping.
pub(crate) fn seconds_to_ns(s: f64) -> i128 {
    let ns = (s * 1e9).round();
    if ns.is_nan() {
        0
    } else {
        ns.clamp(-1e30, 1e30) as i128
    }
}

/// evo's `matching_time_indices`: for each stamp of `stamps_1`, the index of
/// the nearest stamp of `stamps_2 + offset_2` within `max_diff`, as
/// `(index_1, index_2)` pairs in the order of `stamps_1`.
///
/// As in evo, a non-decreasing `stamps_2` is searched by bisection (ties go
/// to the earlier neighbour, duplicates to the last of the equal run), an
/// unsorted one linearly (ties to the first minimum).
pub fn matching_time_indices(
    stamps_1_ns: &[i64],
    stamps_2_ns: &[i64],
    max_diff_s: f64,
    offset_2_s: f64,
) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    if stamps_2_ns.is_empty() {
        return out;
    }
    let max_diff = seconds_to_ns(max_diff_s);
    let offset = seconds_to_ns(offset_2_s);
    let s2: Vec<i128> = stamps_2_ns.iter().map(|&s| s as i128 + offset).collect();
    let sorted = s2.windows(2).all(|w| w[1] >= w[0]);
    for (i1, &s1) in stamps_1_ns.iter().enumerate() {
        let s1 = s1 as i128;
        if !sorted {
            // Linear search: first index of the smallest difference.
            let (i2, d) = s2.iter().map(|&s| (s - s1).abs()).enumerate().fold(
                (0, i128::MAX),
                |best, (i, d)| if d < best.1 { (i, d) } else { best },
            );
            if d <= max_diff {
                out.push((i1, i2));
            }
            continue;
        }
        let (first, last) = (s2[0], s2[s2.len() - 1]);
        if s1 < first - max_diff || s1 > last + max_diff {
            continue;
        }
        // numpy's searchsorted(side="right"), clamped to the last index.
        let i2 = s2.partition_point(|&s| s <= s1).min(s2.len() - 1);
        let diff_ub = s2[i2] - s1;
        let diff_lb = if i2 > 0 { s1 - s2[i2 - 1] } else { i128::MAX };
        if diff_ub <= max_diff && diff_ub < diff_lb {
            out.push((i1, i2));
        } else if diff_lb <= max_diff && diff_lb <= diff_ub {
            out.push((i1, i2 - 1));
        }
    }
    out
}

/// Pairs poses of `reference` and `estimate` by time as evo does (see the
/// module documentation): `offset_s` is added to the estimate's stamps, and
/// each returned pair is `(reference index, estimate index)`, ordered by the
/// index of the trajectory with fewer poses (the estimate's on a tie in
/// length, as in evo).
pub fn associate(
    reference: &[StampedPose],
    estimate: &[StampedPose],
    max_diff_s: f64,
    offset_s: f64,
) -> Vec<(usize, usize)> {
    let stamps = |t: &[StampedPose]| t.iter().map(|p| p.stamp_ns).collect::<Vec<_>>();
    let (r, e) = (stamps(reference), stamps(estimate));
    if estimate.len() > reference.len() {
        matching_time_indices(&r, &e, max_diff_s, offset_s)
    } else {
        matching_time_indices(&e, &r, max_diff_s, -offset_s)
            .into_iter()
            .map(|(ie, ir)| (ir, ie))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_within_tolerance_earlier_on_tie() {
        let s2 = [0, 10_000_000, 20_000_000, 30_000_000];
        // 5 ms lies half-way between 0 and 10 ms: the earlier one wins.
        let m = matching_time_indices(&[5_000_000, 19_000_000, 45_000_000], &s2, 0.01, 0.0);
        assert_eq!(m, vec![(0, 0), (1, 2)]);
        // Past the last stamp but within max_diff: matched to the last.
        let m = matching_time_indices(&[39_000_000], &s2, 0.01, 0.0);
        assert_eq!(m, vec![(0, 3)]);
    }

    #[test]
    fn unsorted_falls_back_to_linear_search() {
        let s2 = [30, 10, 20, 10];
        let m = matching_time_indices(&[11, 29], &s2, 1e-8, 0.0);
        assert_eq!(m, vec![(0, 1), (1, 0)]);
    }

    #[test]
    fn offset_moves_the_second_trajectory() {
        let m = matching_time_indices(&[1_000_000_000], &[0], 0.01, 1.0);
        assert_eq!(m, vec![(0, 0)]);
    }
}
