//! Trajectory files. TUM: one pose a line, `t tx ty tz qx qy qz qw`, `t` in
//! seconds, `#` comments; extra columns (covariances, …) are ignored. This
//! is what `evo` reads. EuRoC's csv ground truth is read too, so that a
//! dataset's own `data.csv` can be the reference without a conversion.

use crate::rows::{data_lines, floats, read_text, stamp};
use crate::{Error, Loaded, Rejected, Result};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use std::io::Write;
use std::path::Path;

/// One pose of a trajectory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StampedPose {
    /// Time, ns (parsed from the decimal text exactly, not through f64).
    pub stamp_ns: i64,
    /// The pose.
    pub world_from_body: Isometry3<f64>,
}

impl StampedPose {
    /// Time in seconds.
    pub fn t_s(&self) -> f64 {
        self.stamp_ns as f64 * 1e-9
    }
}

/// Parses decimal seconds into nanoseconds without going through `f64`,
/// so that `1521753105.031429052` keeps its nanoseconds.
pub fn parse_seconds_ns(s: &str) -> Option<i64> {
    let s = s.trim();
    let (neg, s) = match s.strip_prefix('-') {
        Some(r) => (true, r),
        None => (false, s),
    };
    if s.contains(['e', 'E']) {
        let v: f64 = s.parse().ok()?;
        let ns = (v * 1e9).round();
        return (ns.is_finite() && ns.abs() < 9.2e18).then(|| if neg { -ns } else { ns } as i64);
    }
    let (int, frac) = s.split_once('.').unwrap_or((s, ""));
    if int.is_empty() && frac.is_empty() {
        return None;
    }
    if !int.chars().all(|c| c.is_ascii_digit()) || !frac.chars().all(|c| c.is_ascii_digit()) {
        return None;
    }
    let secs: i64 = if int.is_empty() { 0 } else { int.parse().ok()? };
    let mut digits: String = frac.chars().take(9).collect();
    while digits.len() < 9 {
        digits.push('0');
    }
    let ns: i64 = digits.parse().ok()?;
    let v = secs.checked_mul(1_000_000_000)?.checked_add(ns)?;
    Some(if neg { -v } else { v })
}

/// Formats nanoseconds as decimal seconds with all nine digits.
pub fn format_seconds(stamp_ns: i64) -> String {
    let sign = if stamp_ns < 0 { "-" } else { "" };
    let a = stamp_ns.unsigned_abs();
    format!("{sign}{}.{:09}", a / 1_000_000_000, a % 1_000_000_000)
}

/// How a trajectory file lays out its poses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseFormat {
    /// TUM: `t[s] x y z qx qy qz qw`, white space (or commas).
    Tum,
    /// EuRoC / ASL csv (ground truth, `vicon0`, TUM-VI's `mocap0`):
    /// `t[ns],x,y,z,qw,qx,qy,qz[,…]`; columns after the pose are ignored.
    EurocCsv,
}

impl PoseFormat {
    /// The layout a file's name implies: `.csv` is EuRoC's, anything else
    /// TUM's (evo's `tum` and `euroc` subcommands draw the same line).
    pub fn of_path(path: &Path) -> PoseFormat {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("csv") => PoseFormat::EurocCsv,
            _ => PoseFormat::Tum,
        }
    }
}

/// Reads a TUM file. Rows that are malformed, non-finite, carry a
/// degenerate quaternion, or do not move forward in time are skipped and
/// listed.
pub fn read(path: &Path) -> Result<Loaded<StampedPose>> {
    read_as(path, PoseFormat::Tum)
}

/// Reads a trajectory in the layout its name implies
/// ([`PoseFormat::of_path`]).
pub fn read_any(path: &Path) -> Result<Loaded<StampedPose>> {
    read_as(path, PoseFormat::of_path(path))
}

/// Reads a trajectory file laid out as `format`, with the row checks of
/// [`read`].
pub fn read_as(path: &Path, format: PoseFormat) -> Result<Loaded<StampedPose>> {
    let text = read_text(path)?;
    let mut rows: Vec<StampedPose> = Vec::new();
    let mut rejected = Vec::new();
    for (line, f) in data_lines(&text, format == PoseFormat::Tum) {
        let reject = |cause, detail: String| Rejected {
            line,
            cause,
            detail,
        };
        if f.len() < 8 {
            rejected.push(reject(
                "malformed",
                format!("{} fields, 8 expected", f.len()),
            ));
            continue;
        }
        let stamp_ns = match format {
            PoseFormat::Tum => parse_seconds_ns(f[0]),
            PoseFormat::EurocCsv => stamp(f[0]).ok(),
        };
        let Some(stamp_ns) = stamp_ns else {
            rejected.push(reject(
                "malformed",
                format!("time {:?} is not a number", f[0]),
            ));
            continue;
        };
        let v = match floats(&f[1..], 7) {
            Ok(v) => v,
            Err(e) => {
                rejected.push(reject("malformed", e));
                continue;
            }
        };
        if v.iter().any(|x| !x.is_finite()) {
            rejected.push(reject("non_finite", "NaN or infinity".into()));
            continue;
        }
        let q = match format {
            PoseFormat::Tum => Quaternion::new(v[6], v[3], v[4], v[5]),
            PoseFormat::EurocCsv => Quaternion::new(v[3], v[4], v[5], v[6]),
        };
        let n = q.norm();
        if !(0.5..=1.5).contains(&n) {
            rejected.push(reject("bad_quaternion", format!("quaternion norm {n}")));
            continue;
        }
        if let Some(last) = rows.last() {
            if stamp_ns <= last.stamp_ns {
                let cause = if stamp_ns == last.stamp_ns {
                    "duplicate_time"
                } else {
                    "time_backwards"
                };
                rejected.push(reject(cause, format!("t = {} after {}", f[0], last.t_s())));
                continue;
            }
        }
        rows.push(StampedPose {
            stamp_ns,
            world_from_body: Isometry3::from_parts(
                Translation3::from(Vector3::new(v[0], v[1], v[2])),
                UnitQuaternion::from_quaternion(q),
            ),
        });
    }
    if rows.is_empty() {
        let what = match format {
            PoseFormat::Tum => "no usable pose in the file (read as TUM: t[s] x y z qx qy qz qw)",
            PoseFormat::EurocCsv => {
                "no usable pose in the file (read as EuRoC csv: t[ns],x,y,z,qw,qx,qy,qz)"
            }
        };
        let loaded = Loaded {
            rows: Vec::<StampedPose>::new(),
            rejected,
        };
        let detail = loaded
            .rejected_report(path)
            .map(|r| format!("{what}; {r}"))
            .unwrap_or_else(|| what.to_string());
        return Err(Error::invalid(path, detail));
    }
    Ok(Loaded { rows, rejected })
}

/// One TUM line for a pose.
pub fn line(p: &StampedPose) -> String {
    let t = p.world_from_body.translation.vector;
    let q = p.world_from_body.rotation;
    format!(
        "{} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}\n",
        format_seconds(p.stamp_ns),
        t.x,
        t.y,
        t.z,
        q.i,
        q.j,
        q.k,
        q.w
    )
}

/// Writes a TUM file with a header comment.
pub fn write(path: &Path, poses: &[StampedPose]) -> Result<()> {
    let mut out = Vec::with_capacity(poses.len() * 100 + 40);
    out.extend_from_slice(b"# timestamp(s) tx ty tz qx qy qz qw\n");
    for p in poses {
        out.extend_from_slice(line(p).as_bytes());
    }
    let mut f = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    f.write_all(&out).map_err(|e| Error::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_parse_exactly() {
        assert_eq!(
            parse_seconds_ns("1521753105.031429052352905"),
            Some(1_521_753_105_031_429_052)
        );
        assert_eq!(
            parse_seconds_ns("1403715273.26214"),
            Some(1_403_715_273_262_140_000)
        );
        assert_eq!(parse_seconds_ns("12"), Some(12_000_000_000));
        assert_eq!(parse_seconds_ns("-0.5"), Some(-500_000_000));
        assert_eq!(parse_seconds_ns("1.5e1"), Some(15_000_000_000));
        assert_eq!(parse_seconds_ns("abc"), None);
        assert_eq!(parse_seconds_ns("."), None);
        assert_eq!(
            format_seconds(1_403_715_273_262_140_000),
            "1403715273.262140000"
        );
    }

    #[test]
    fn bad_rows_are_skipped_and_listed() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.tum");
        std::fs::write(
            &p,
            "# t x y z qx qy qz qw\n\
             1.0 0 0 0 0 0 0 1 9 9 9\n\
             2.0 0 0 nan 0 0 0 1\n\
             0.5 0 0 0 0 0 0 1\n\
             3.0 0 0 0 0 0 0 0\n\
             4.0 1 2\n\
             5.0 1 2 3 0 0 0 1\n",
        )
        .unwrap();
        let l = read(&p).unwrap();
        assert_eq!(l.rows.len(), 2, "{:?} {:?}", l.rows, l.rejected);
        let causes: Vec<_> = l.rejected.iter().map(|r| (r.line, r.cause)).collect();
        assert_eq!(
            causes,
            vec![
                (3, "non_finite"),
                (4, "time_backwards"),
                (5, "bad_quaternion"),
                (6, "malformed")
            ]
        );
        write(&dir.path().join("o.tum"), &l.rows).unwrap();
        let again = read(&dir.path().join("o.tum")).unwrap();
        assert_eq!(again.rows, l.rows);
    }

    #[test]
    fn euroc_ground_truth_reads_by_its_name() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("data.csv");
        // EuRoC's state_groundtruth_estimate0 layout: pose then velocity
        // and biases, which are ignored here.
        std::fs::write(
            &p,
            "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v_x\n\
             1403715273262142976,0.878,2.142,0.947,0.060,-0.828,-0.058,-0.554,0.1\n\
             1403715273267142912,0.879,2.142,0.947,0.060,-0.828,-0.058,-0.554,0.1\n\
             1403715273.27,0.879,2.142,0.947,0.060,-0.828,-0.058,-0.554,0.1\n",
        )
        .unwrap();
        assert_eq!(PoseFormat::of_path(&p), PoseFormat::EurocCsv);
        let l = read_any(&p).unwrap();
        assert_eq!(l.rows.len(), 2);
        assert_eq!(l.rows[0].stamp_ns, 1_403_715_273_262_142_976);
        assert_eq!(l.rejected.len(), 1);
        assert_eq!((l.rejected[0].line, l.rejected[0].cause), (4, "malformed"));
        // w first: the rotation is the one EuRoC wrote, not a TUM reading
        // of the same numbers.
        let q = l.rows[0].world_from_body.rotation;
        let expect =
            UnitQuaternion::from_quaternion(Quaternion::new(0.060, -0.828, -0.058, -0.554));
        assert!(q.angle_to(&expect) < 1e-9);
        assert!(
            (l.rows[0].world_from_body.translation.vector - Vector3::new(0.878, 2.142, 0.947))
                .norm()
                < 1e-12
        );
        // Read as TUM the same file has no usable row, and the error says
        // which layout was tried and which lines failed.
        let two = dir.path().join("two.csv");
        let text = std::fs::read_to_string(&p).unwrap();
        std::fs::write(&two, text.lines().take(3).collect::<Vec<_>>().join("\n")).unwrap();
        let e = read(&two).unwrap_err().to_string();
        assert!(e.contains("read as TUM") && e.contains("line 2"), "{e}");
    }
}
