//! The motion classes of the paper's claims (§3.1–3.4), what the paper
//! says of each, and the table that sets the rank test's findings beside
//! them.

use super::*;
/// The window of every [`MotionClass`], s.
pub const CLASS_DURATION_S: f64 = 5.0;

/// The points of every class with vision, in the camera at `t_0`:
/// normalised image position and depth, m. The first three (the gauge)
/// are far apart in the image.
const CLASS_POINTS: [(f64, f64, f64); 6] = [
    (-0.3, -0.2, 10.0),
    (0.3, -0.15, 12.0),
    (0.0, 0.3, 14.0),
    (-0.2, 0.2, 11.0),
    (0.25, 0.25, 15.0),
    (0.05, -0.05, 13.0),
];

/// The motion classes of the paper's claims (§3.1–3.4), each a
/// noise-free trajectory of the model over [`CLASS_DURATION_S`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MotionClass {
    /// Generic motion, the IMU (and the norm of gravity) alone, gravity
    /// a state as in the filter.
    InertialOnly,
    /// The same with gravity known, as in the paper's claim.
    InertialOnlyKnownGravity,
    /// Generic motion with the camera, no gauge fixed.
    GenericNoGauge,
    /// Generic motion with the camera, the gauge fixed by three points:
    /// rotation about all three axes, acceleration not constant.
    Generic,
    /// Horizontal motion, rotating about the vertical only.
    Planar,
    /// Constant velocity, no rotation.
    Cruise,
    /// The generic rotation, the IMU not moving.
    Rotation,
    /// Standing still.
    Still,
}

/// What the paper claims of a class.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Claim {
    /// The claim, in words, and where it is.
    pub text: &'static str,
    /// How many directions the claim leaves unobservable, where it says.
    pub nullity: Option<usize>,
    /// Directions the claim names, as [`Named::name`]s, that the rank
    /// test must find.
    pub names: &'static [&'static str],
}

impl MotionClass {
    /// Every class, in the order of the paper.
    pub const ALL: [MotionClass; 8] = [
        MotionClass::InertialOnly,
        MotionClass::InertialOnlyKnownGravity,
        MotionClass::GenericNoGauge,
        MotionClass::Generic,
        MotionClass::Planar,
        MotionClass::Cruise,
        MotionClass::Rotation,
        MotionClass::Still,
    ];

    /// Its name in the table.
    pub fn name(self) -> &'static str {
        match self {
            MotionClass::InertialOnly => "inertial only",
            MotionClass::InertialOnlyKnownGravity => "inertial only, gravity known",
            MotionClass::GenericNoGauge => "generic, no gauge",
            MotionClass::Generic => "generic, gauge fixed",
            MotionClass::Planar => "planar, one rotation axis",
            MotionClass::Cruise => "cruise (constant velocity)",
            MotionClass::Rotation => "pure rotation",
            MotionClass::Still => "standing still",
        }
    }

    /// What the paper claims of it.
    pub fn claim(self) -> Claim {
        match self {
            MotionClass::InertialOnly => Claim {
                text: "§3.1 (6): v̄, T̄ and R̄ free, γ̃ = R̄γ (γ unknown: R̄ any rotation)",
                nullity: Some(9),
                names: &[
                    "world translation",
                    "velocity offset",
                    "turn of the world about gravity",
                    "turn of the world about a horizontal axis, gravity with it",
                ],
            },
            MotionClass::InertialOnlyKnownGravity => Claim {
                text: "§3.1 (6): v̄, T̄ free and R̄ = exp(γ̂), a turn about gravity",
                nullity: Some(7),
                names: &[
                    "world translation",
                    "velocity offset",
                    "turn of the world about gravity",
                ],
            },
            MotionClass::GenericNoGauge => Claim {
                text: "§3: the reference frame is a gauge until fixed by three points ([3])",
                nullity: Some(6),
                names: &[
                    "world translation",
                    "turn of the world about gravity",
                    "turn of the world about a horizontal axis, gravity with it",
                ],
            },
            MotionClass::Generic => Claim {
                text: "§3.2–3.4: locally observable, calibration and gravity included",
                nullity: Some(0),
                names: &[],
            },
            MotionClass::Planar => Claim {
                text: "§3.4: not sufficiently exciting, [8]; (11): R̄ about ω, and T̄ along it (R̈T̄ = 0)",
                nullity: None,
                names: &["camera translation along the rotation axis"],
            },
            MotionClass::Cruise => Claim {
                text: "§3.4: not sufficiently exciting; (11) with α = 0, ω = 0: λ free, γ̃ = RR̄Rᵀγ with the calibration's R̄",
                nullity: None,
                names: &["scale", "camera rotation"],
            },
            MotionClass::Rotation => Claim {
                text: "§3.1: α = 0 leaves the scale λ free",
                nullity: None,
                names: &["scale"],
            },
            MotionClass::Still => Claim {
                text: "(11) with α = 0, ω = 0: λ, the calibration's R̄ and T̄, and γ with R̄ free",
                nullity: None,
                names: &["scale", "camera translation", "camera rotation"],
            },
        }
    }

    /// The setup of this class for a camera mounted at
    /// `body_from_camera`, the body starting at rest attitude `rest` at
    /// the world origin (world z up).
    pub fn setup(
        self,
        body_from_camera: Isometry3<f64>,
        rest: UnitQuaternion<f64>,
        sensors: Sensors,
    ) -> Setup {
        let z = Vector3::zeros();
        // Rates and accelerations that turn round within the window, so
        // that the body stays near the origin and the points in view.
        let (w0, dw) = (
            Vector3::new(0.15, -0.1, 0.12),
            Vector3::new(-0.05, 0.06, -0.06),
        );
        let (v0, a0, j0) = (
            Vector3::new(-0.2, -0.3, 0.2),
            Vector3::new(0.4, 0.3, -0.3),
            Vector3::new(-0.11, -0.2, 0.18),
        );
        let flat = |v: Vector3<f64>| Vector3::new(v.x, v.y, 0.0);
        let up = rest.inverse() * Vector3::z();
        let motion = |omega, ang_acc, v, acc, jerk| MotionStates {
            r: rest,
            p: z,
            v,
            omega,
            ang_acc,
            acc,
            jerk,
        };
        let start = match self {
            MotionClass::InertialOnly
            | MotionClass::InertialOnlyKnownGravity
            | MotionClass::GenericNoGauge
            | MotionClass::Generic => motion(w0, dw, v0, a0, j0),
            MotionClass::Planar => motion(up * 0.15, up * -0.06, flat(v0), flat(a0), flat(j0)),
            MotionClass::Cruise => motion(z, z, Vector3::new(1.5, 0.0, 0.0), z, z),
            MotionClass::Rotation => motion(w0, dw, z, z, z),
            MotionClass::Still => motion(z, z, z, z, z),
        };
        let world_from_camera = Isometry3::from_parts(z.into(), rest) * body_from_camera;
        let points = CLASS_POINTS
            .iter()
            .map(|&(x, y, d)| (world_from_camera * Point3::new(x * d, y * d, d)).coords)
            .collect();
        let inertial = matches!(
            self,
            MotionClass::InertialOnly | MotionClass::InertialOnlyKnownGravity
        );
        Setup {
            trajectory: Trajectory::Model(start),
            gravity: Vector3::new(0.0, 0.0, -9.81),
            body_from_camera,
            points,
            duration_s: CLASS_DURATION_S,
            vision: !inertial,
            gauge: !inertial && self != MotionClass::GenericNoGauge,
            gravity_known: self == MotionClass::InertialOnlyKnownGravity,
            sensors,
        }
    }
}

/// One row of the table: a class, what the rank test found, what the
/// paper claims.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// The class.
    pub class: MotionClass,
    /// The rank test.
    pub report: Report,
}

impl Row {
    /// Whether the rank test agrees with the claim: the claimed number
    /// of unobservable directions (any, where the claim gives none), and
    /// every direction the claim names in the null space.
    pub fn agrees(&self) -> bool {
        let c = self.class.claim();
        let n = self.report.nullity();
        let count = c.nullity.map_or(n > 0, |k| k == n);
        count && c.names.iter().all(|nm| self.report.in_null.contains(nm))
    }
}

/// Every class of [`MotionClass::ALL`] analysed with one camera mounting
/// and rest attitude.
pub fn table(
    body_from_camera: Isometry3<f64>,
    rest: UnitQuaternion<f64>,
    sensors: Sensors,
) -> Result<Vec<Row>, Error> {
    MotionClass::ALL
        .iter()
        .map(|&class| {
            Ok(Row {
                class,
                report: analyse(&class.setup(body_from_camera, rest, sensors))?,
            })
        })
        .collect()
}

/// The table in markdown: class | state size | rank | expected rank
/// (paper) | unobservable directions found | paper's claim | agree?
pub fn markdown(rows: &[Row]) -> String {
    let mut out = String::from(
        "| class | state size | rank | expected rank (paper) | unobservable directions found | paper's claim | agree? |\n\
         | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for row in rows {
        let r = &row.report;
        let c = row.class.claim();
        let expected = c
            .nullity
            .map_or_else(|| format!("< {}", r.dim()), |k| (r.dim() - k).to_string());
        out += &format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            row.class.name(),
            r.dim(),
            r.rank,
            expected,
            r.null_names(),
            c.text,
            if row.agrees() { "yes" } else { "no" },
        );
    }
    out
}

/// The singular values around the cut of each row: the smallest counted
/// in the rank, the largest not counted, and their ratio.
pub fn cuts(rows: &[Row]) -> String {
    let mut out = String::from(
        "| class | largest σ | smallest σ in the rank | largest σ outside | gap | threshold |\n\
         | --- | --- | --- | --- | --- | --- |\n",
    );
    for row in rows {
        let r = &row.report;
        let sv = &r.singular_values;
        let top = sv.first().copied().unwrap_or(0.0);
        let inside = r.rank.checked_sub(1).map(|i| sv[i]);
        let outside = sv.get(r.rank).copied();
        let e = |x: Option<f64>| x.map_or("—".into(), |x| format!("{x:.1e}"));
        out += &format!(
            "| {} | {:.1e} | {} | {} | {} | {:.0e} |\n",
            row.class.name(),
            top,
            e(inside),
            e(outside),
            e(r.gap()),
            RANK_TOLERANCE * top,
        );
    }
    out
}
