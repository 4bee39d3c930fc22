//! The figures of `evo` 1.38.1 (PyPI) itself, pinned.
//!
//! Real data: `../shared/data/euroc-v101-micro/`, the 20 Hz ground truth
//! `groundtruth.tum` as the reference against EuRoC's original 200 Hz
//! `groundtruth_original.tum` as the "estimate" (2895 and 28712 poses; the
//! two differ by a few centimetres and 5.7° in orientation). The figures
//! come from, in that folder, with `MPLBACKEND=Agg`:
//!
//! ```text
//! evo_ape tum groundtruth.tum groundtruth_original.tum -a                  # APE_SE3
//! evo_ape tum groundtruth.tum groundtruth_original.tum -a --correct_scale  # APE_SIM3
//! evo_ape tum groundtruth.tum groundtruth_original.tum --correct_scale     # APE_SCALE
//! evo_ape tum groundtruth.tum groundtruth_original.tum                     # APE_NONE
//! evo_ape tum groundtruth.tum groundtruth_original.tum -a -r angle_deg     # APE_SE3_ROT
//! evo_rpe tum groundtruth.tum groundtruth_original.tum                     # RPE
//! evo_rpe tum groundtruth.tum groundtruth_original.tum -a --correct_scale  # RPE_SIM3
//! evo_rpe tum groundtruth.tum groundtruth_original.tum -r angle_deg        # RPE_ROT
//! evo_rpe tum groundtruth.tum groundtruth_original.tum --delta 1 --delta_unit m  # RPE_1M
//! ```
//!
//! each with `--save_results X.zip`, whose `stats.json` holds the full
//! precision; the Sim(3) scale is the cube root of the determinant of the
//! saved `alignment_transformation_sim3`. The data is found through
//! `ISFM_DATA` (default `../shared/data` from the repository root); where it
//! is absent the test says so and passes.

use isfm_dataset::tum;
use isfm_validator::cli::{evaluate, EvalArgs};
use isfm_validator::{
    associate, ate, matching_time_indices, rpe, Alignment, Associated, ErrorStats, RpeDelta,
};
use std::path::PathBuf;

/// `(rmse, mean, median, std, min, max)` as evo's `stats.json` has them.
type Pinned = [f64; 6];

const APE_SE3: Pinned = [
    0.03621765911132729,
    0.03380464433867316,
    0.03037834522841782,
    0.012998648108173446,
    0.013020232613055686,
    0.06205959561511065,
];
const APE_SIM3: Pinned = [
    0.03621637848283772,
    0.033819050813499084,
    0.0302997335422963,
    0.012957541143524024,
    0.01295414515839229,
    0.061814037116238646,
];
const SIM3_SCALE: f64 = 1.0001643617776073;
const APE_SCALE: Pinned = [
    0.043043014984609725,
    0.0429995608416324,
    0.04292022392958294,
    0.001933625194315187,
    0.03784455406419859,
    0.04803258639778302,
];
const APE_NONE: Pinned = [
    0.04309647046962681,
    0.043053806336375185,
    0.04299950791762677,
    0.0019171663697539212,
    0.0379654018021671,
    0.04788366749738365,
];
const APE_SE3_ROT: Pinned = [
    5.704161707391288,
    5.701894133813701,
    5.710985399889884,
    0.1608231042170361,
    5.308510004611301,
    6.280673031745552,
];
const RPE: Pinned = [
    0.0022846312803094277,
    0.0020009040500184277,
    0.0019261207340344547,
    0.0011026890176238026,
    1.2203826651291078e-05,
    0.005025030426501905,
];
const RPE_SIM3: Pinned = [
    0.0022849683323738564,
    0.0020012106622668093,
    0.0019257965274960844,
    0.0011028309776121637,
    1.2181854883506677e-05,
    0.005026801513596127,
];
const RPE_ROT: Pinned = [
    0.023375504527471346,
    0.02027371884280649,
    0.01813127769537328,
    0.011635743903879394,
    0.000618945537441864,
    0.06186503723509815,
];
const RPE_1M: Pinned = [
    0.08852402746415225,
    0.08508535550461162,
    0.0896942627230667,
    0.024433291164471533,
    0.009375950870566698,
    0.13349410250660532,
];

/// Agreement asked of every figure. Observed: better than 1e-9.
const REL_TOL: f64 = 1e-6;

fn assert_pinned(what: &str, s: &ErrorStats, evo: &Pinned) {
    let ours = [s.rmse, s.mean, s.median, s.std, s.min, s.max];
    let names = ["rmse", "mean", "median", "std", "min", "max"];
    for ((o, e), n) in ours.iter().zip(evo).zip(names) {
        let rel = ((o - e) / e).abs();
        assert!(
            rel < REL_TOL,
            "{what} {n}: ours {o:e}, evo {e:e} (relative {rel:e})"
        );
    }
}

fn data_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("ISFM_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            // At run time first: cargo sets it for `cargo test`, and a test
            // binary built from another checkout must not look there.
            let manifest = std::env::var_os("CARGO_MANIFEST_DIR")
                .map(PathBuf::from)
                .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")));
            manifest.join("../../../shared/data")
        })
        .join("euroc-v101-micro");
    if dir.join("groundtruth.tum").is_file() && dir.join("groundtruth_original.tum").is_file() {
        Some(dir)
    } else {
        eprintln!(
            "SKIPPED: {} not found (set ISFM_DATA to the shared data folder)",
            dir.display()
        );
        None
    }
}

#[test]
fn ape_and_rpe_match_evo_on_euroc_ground_truth() {
    let Some(dir) = data_dir() else { return };
    let gt = tum::read(&dir.join("groundtruth.tum"))
        .expect("reference")
        .rows;
    let est = tum::read(&dir.join("groundtruth_original.tum"))
        .expect("estimate")
        .rows;
    assert_eq!((gt.len(), est.len()), (2895, 28712));
    let a = Associated::new(&gt, &est, 0.01, 0.0).unwrap();
    assert_eq!(a.pairs.len(), 2872, "evo pairs 2872 poses");
    let (r, e) = (&a.reference, &a.estimate);

    let se3 = ate(r, e, Alignment::Se3).unwrap();
    assert_pinned("APE -a", &se3.translation_m, &APE_SE3);
    assert_pinned("APE -a -r angle_deg", &se3.rotation_deg, &APE_SE3_ROT);
    let sim3 = ate(r, e, Alignment::Sim3).unwrap();
    assert_pinned("APE -a -s", &sim3.translation_m, &APE_SIM3);
    assert!(((sim3.transform.scale - SIM3_SCALE) / SIM3_SCALE).abs() < 1e-12);
    assert_pinned(
        "APE -s",
        &ate(r, e, Alignment::Scale).unwrap().translation_m,
        &APE_SCALE,
    );
    assert_pinned(
        "APE",
        &ate(r, e, Alignment::None).unwrap().translation_m,
        &APE_NONE,
    );

    let d1 = RpeDelta::Frames(1);
    let plain = rpe(r, e, d1, Alignment::None).unwrap();
    assert_eq!(plain.pairs, 2871);
    assert_pinned("RPE", &plain.translation_m, &RPE);
    assert_pinned("RPE -r angle_deg", &plain.rotation_deg, &RPE_ROT);
    // A rigid alignment does not change the RPE; evo -a prints the same.
    assert_pinned(
        "RPE -a",
        &rpe(r, e, d1, Alignment::Se3).unwrap().translation_m,
        &RPE,
    );
    assert_pinned(
        "RPE -a -s",
        &rpe(r, e, d1, Alignment::Sim3).unwrap().translation_m,
        &RPE_SIM3,
    );
    let m1 = rpe(r, e, RpeDelta::Meters(1.0), Alignment::None).unwrap();
    assert_eq!(m1.pairs, 57);
    assert_pinned("RPE --delta 1 --delta_unit m", &m1.translation_m, &RPE_1M);
}

#[test]
fn eval_command_reports_the_evo_figures() {
    let Some(dir) = data_dir() else { return };
    let args = EvalArgs {
        gt: dir.join("groundtruth.tum"),
        est: dir.join("groundtruth_original.tum"),
        align: Alignment::Se3,
        max_diff: 0.01,
        offset: 0.0,
        delta: 1,
        delta_m: None,
        json: isfm_bus::JsonArgs { json: Some(None) },
        max_ate: None,
    };
    let report = evaluate(&args).unwrap();
    assert_pinned("eval ATE", &report.ate.translation_m, &APE_SE3);
    assert_pinned("eval RPE", &report.rpe.translation_m, &RPE);
    let json: serde_json::Value = serde_json::to_value(&report).unwrap();
    assert_eq!(json["ate"]["pairs"], 2872);
    assert_eq!(json["ate"]["alignment"], "se3");
    let text = isfm_validator::cli::format_report(&report);
    assert!(
        text.contains("2872 pairs") && text.contains("0.036218"),
        "{text}"
    );
}

/// Deterministic jittered stamps, ns (the same formulas as the Python
/// below).
fn jittered(base_s: i64) -> (Vec<i64>, Vec<i64>) {
    let b = base_s * 1_000_000_000;
    let s1 = (0..300).map(|i: i64| b + i * 10_000_000 + ((i * 7919) % 13 - 6) * 500_000);
    let s2 =
        (0..1000).map(|j: i64| b + j * 3_000_000 + ((j * 104_729) % 11 - 5) * 400_000 + 1_234_567);
    (s1.collect(), s2.collect())
}

/// evo's `matching_time_indices` on the stamps of [`jittered`], as float
/// seconds, printed as `(matches, Σ i₁, Σ i₂, Σ i₁·i₂)` by
///
/// ```python
/// a, b = evo.core.sync.matching_time_indices(f1, f2, max_diff, offset)
/// print(len(a), sum(a), sum(b), sum(i * j for i, j in zip(a, b)))
/// ```
///
/// for `base` 0 and 1403715273 s (the same figures for both).
const EVO_JITTER: [(f64, f64, [usize; 4]); 3] = [
    (0.01, 0.0, [300, 44850, 149375, 29832788]),
    (0.001, 0.0, [199, 29705, 98933, 19792777]),
    (0.0005, 0.0021, [105, 16445, 54696, 11895724]),
];

#[test]
fn association_matches_evo_on_jittered_stamps() {
    for base in [0, 1_403_715_273] {
        let (s1, s2) = jittered(base);
        for (max_diff, offset, evo) in EVO_JITTER {
            let m = matching_time_indices(&s1, &s2, max_diff, offset);
            let ours = [
                m.len(),
                m.iter().map(|p| p.0).sum(),
                m.iter().map(|p| p.1).sum(),
                m.iter().map(|p| p.0 * p.1).sum(),
            ];
            assert_eq!(
                ours, evo,
                "base {base} s, max_diff {max_diff}, offset {offset}"
            );
        }
        // Through `associate`, the shorter trajectory (here the reference)
        // is walked, so the pairs are the same.
        let pose = |s: &i64| tum::StampedPose {
            stamp_ns: *s,
            world_from_body: nalgebra::Isometry3::identity(),
        };
        let reference: Vec<_> = s1.iter().map(pose).collect();
        let estimate: Vec<_> = s2.iter().map(pose).collect();
        assert_eq!(
            associate(&reference, &estimate, 0.001, 0.0),
            matching_time_indices(&s1, &s2, 0.001, 0.0)
        );
        // Swapped, the estimate is walked and the pairs come back as
        // (reference, estimate) all the same.
        let swapped = associate(&estimate, &reference, 0.001, 0.0);
        assert_eq!(swapped.len(), 199);
        assert!(swapped
            .iter()
            .all(|&(r, e)| (s2[r] - s1[e]).abs() <= 1_000_000));
    }
}
