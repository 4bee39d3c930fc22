//! Scalar functions of time carried with their first three derivatives.
//!
//! The analytic scenarios are built from these so that velocity,
//! acceleration and jerk are exact (no finite differences): the IMU is
//! synthesised from the derivatives, and the estimator's motion model is a
//! jerk random walk, so the trajectories must be C3 and their derivatives
//! must be the true ones.

use std::ops::{Add, Mul};

/// `f(t)` and `f'(t)`, `f''(t)`, `f'''(t)` at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Jet {
    /// Value.
    pub v: f64,
    /// First derivative.
    pub d1: f64,
    /// Second derivative.
    pub d2: f64,
    /// Third derivative.
    pub d3: f64,
}

impl Jet {
    /// A constant.
    pub const fn constant(v: f64) -> Jet {
        Jet {
            v,
            d1: 0.0,
            d2: 0.0,
            d3: 0.0,
        }
    }

    /// `f(g(t))` by the chain rule (Faà di Bruno to third order), given
    /// `f` and its three derivatives at `g(t)`.
    pub fn compose(self, f: [f64; 4]) -> Jet {
        let [f0, f1, f2, f3] = f;
        let (g1, g2, g3) = (self.d1, self.d2, self.d3);
        Jet {
            v: f0,
            d1: f1 * g1,
            d2: f2 * g1 * g1 + f1 * g2,
            d3: f3 * g1 * g1 * g1 + 3.0 * f2 * g1 * g2 + f1 * g3,
        }
    }

    /// `sin(self)`.
    pub fn sin(self) -> Jet {
        let (s, c) = self.v.sin_cos();
        self.compose([s, c, -s, -c])
    }

    /// `cos(self)`.
    pub fn cos(self) -> Jet {
        let (s, c) = self.v.sin_cos();
        self.compose([c, -s, -c, s])
    }

    /// Multiplies by a constant.
    pub fn scale(self, k: f64) -> Jet {
        Jet {
            v: self.v * k,
            d1: self.d1 * k,
            d2: self.d2 * k,
            d3: self.d3 * k,
        }
    }
}

impl Add for Jet {
    type Output = Jet;
    fn add(self, o: Jet) -> Jet {
        Jet {
            v: self.v + o.v,
            d1: self.d1 + o.d1,
            d2: self.d2 + o.d2,
            d3: self.d3 + o.d3,
        }
    }
}

impl Mul for Jet {
    type Output = Jet;
    /// Leibniz's rule.
    fn mul(self, o: Jet) -> Jet {
        Jet {
            v: self.v * o.v,
            d1: self.d1 * o.v + self.v * o.d1,
            d2: self.d2 * o.v + 2.0 * self.d1 * o.d1 + self.v * o.d2,
            d3: self.d3 * o.v + 3.0 * self.d2 * o.d1 + 3.0 * self.d1 * o.d2 + self.v * o.d3,
        }
    }
}

/// `Σ a·sin(2π f t + φ)` over `(a, f_hz, φ)` terms.
pub fn sines(terms: &[(f64, f64, f64)], t: f64) -> Jet {
    terms.iter().fold(Jet::constant(0.0), |acc, &(a, f, ph)| {
        let w = 2.0 * std::f64::consts::PI * f;
        let arg = Jet {
            v: w * t + ph,
            d1: w,
            d2: 0.0,
            d3: 0.0,
        };
        acc + arg.sin().scale(a)
    })
}

/// A C3 step from 0 (before `start`) to 1 (after `start + len`): the
/// septic smoothstep, whose first three derivatives vanish at both ends,
/// so a motion multiplied by it starts from rest with continuous jerk.
pub fn smoothstep7(t: f64, start: f64, len: f64) -> Jet {
    if t <= start {
        return Jet::constant(0.0);
    }
    if t >= start + len {
        return Jet::constant(1.0);
    }
    let u = (t - start) / len;
    let (u2, u3) = (u * u, u * u * u);
    let u4 = u2 * u2;
    Jet {
        v: u4 * (35.0 - 84.0 * u + 70.0 * u2 - 20.0 * u3),
        d1: u3 * (140.0 - 420.0 * u + 420.0 * u2 - 140.0 * u3) / len,
        d2: u2 * (420.0 - 1680.0 * u + 2100.0 * u2 - 840.0 * u3) / (len * len),
        d3: u * (840.0 - 5040.0 * u + 8400.0 * u2 - 4200.0 * u3) / (len * len * len),
    }
}

/// Distance along a path that is still until `start`, then speeds up to
/// `speed` over `ramp` seconds (speed follows the quintic smoothstep, so
/// acceleration and jerk are continuous), then keeps that speed.
pub fn ramped_distance(t: f64, start: f64, ramp: f64, speed: f64) -> Jet {
    if t <= start {
        return Jet::constant(0.0);
    }
    if t >= start + ramp {
        return Jet {
            v: speed * (0.5 * ramp + (t - start - ramp)),
            d1: speed,
            d2: 0.0,
            d3: 0.0,
        };
    }
    let u = (t - start) / ramp;
    let (u2, u3) = (u * u, u * u * u);
    Jet {
        // ∫ (10u³ − 15u⁴ + 6u⁵) du · ramp
        v: speed * ramp * u2 * u2 * (2.5 - 3.0 * u + u2),
        d1: speed * u3 * (10.0 - 15.0 * u + 6.0 * u2),
        d2: speed * u2 * (30.0 - 60.0 * u + 30.0 * u2) / ramp,
        d3: speed * u * (60.0 - 180.0 * u + 120.0 * u2) / (ramp * ramp),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Checks each derivative of `f` against central differences of the
    /// one below it.
    fn check(f: impl Fn(f64) -> Jet, ts: &[f64]) {
        let h = 1e-5;
        for &t in ts {
            let (a, b, m) = (f(t - h), f(t + h), f(t));
            let tol = |x: f64| 1e-5 * (1.0 + x.abs());
            assert!(
                (m.d1 - (b.v - a.v) / (2.0 * h)).abs() < tol(m.d1),
                "d1 at {t}"
            );
            assert!(
                (m.d2 - (b.d1 - a.d1) / (2.0 * h)).abs() < tol(m.d2),
                "d2 at {t}"
            );
            assert!(
                (m.d3 - (b.d2 - a.d2) / (2.0 * h)).abs() < tol(m.d3),
                "d3 at {t}"
            );
        }
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let ts = [0.3, 1.2, 2.0, 2.9, 4.5, 11.7];
        check(|t| smoothstep7(t, 1.0, 2.0), &ts);
        check(|t| ramped_distance(t, 1.0, 10.0, 2.78), &ts);
        check(|t| sines(&[(0.4, 0.13, 0.1), (0.2, 0.5, 1.0)], t), &ts);
        check(
            |t| {
                let th = ramped_distance(t, 1.0, 3.0, 2.0).scale(0.1);
                th.cos() * smoothstep7(t, 0.5, 2.0) + th.sin()
            },
            &ts,
        );
    }

    #[test]
    fn ramps_are_continuous_at_their_ends() {
        for (s, e) in [(1.0, 3.0), (0.0, 10.0)] {
            for t in [s, s + e] {
                let (a, b) = (smoothstep7(t - 1e-9, s, e), smoothstep7(t + 1e-9, s, e));
                assert!((a.v - b.v).abs() < 1e-6 && (a.d1 - b.d1).abs() < 1e-6);
                assert!((a.d2 - b.d2).abs() < 1e-6 && (a.d3 - b.d3).abs() < 1e-5);
                let (a, b) = (
                    ramped_distance(t - 1e-9, s, e, 2.0),
                    ramped_distance(t + 1e-9, s, e, 2.0),
                );
                assert!((a.v - b.v).abs() < 1e-6 && (a.d1 - b.d1).abs() < 1e-6);
                assert!((a.d2 - b.d2).abs() < 1e-6 && (a.d3 - b.d3).abs() < 1e-5);
            }
        }
    }
}
