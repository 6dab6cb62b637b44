//! The paper's contact law (SPEC section 2), as pure functions of one pair.
//!
//! The engine calls exactly these functions for every contact, so the unit tests
//! below test the law the simulation uses.

/// Constants of the particle–particle law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Law {
    /// Normal stiffness in compression k_r^n, N/m.
    pub kn_compression: f64,
    /// Normal stiffness of a bond in tension k_a^n, N/m.
    pub kn_tension: f64,
    /// Tangential stiffness k_t, N/m.
    pub kt: f64,
    /// Critical bond length d_crit, m.
    pub dcrit: f64,
    /// Coulomb friction coefficient of unbonded contacts.
    pub mu: f64,
}

/// How a bond failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BreakMode {
    /// The gap exceeded d_crit (`delta < -d_crit`).
    Tensile,
    /// The tangential displacement reached d_crit (`|xi| >= d_crit`).
    Shear,
}

impl BreakMode {
    /// Lower-case name as written in result files.
    pub fn name(self) -> &'static str {
        match self {
            BreakMode::Tensile => "tensile",
            BreakMode::Shear => "shear",
        }
    }
}

/// Force of one pair in its local frame: on particle i it is `f_n n + f_t t`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PairForce {
    /// Normal component, N (positive pushes i away from j).
    pub f_n: f64,
    /// Tangential component along `t = (-n_y, n_x)`, N.
    pub f_t: f64,
}

/// Evaluates the law for one pair and advances its state by one step.
///
/// * `bonded`, `xi`: the pair's state (bond intact; tangential displacement in m),
///   updated in place.
/// * `delta`: overlap `a_i + a_j - d` in m (negative for a gap).
/// * `v_t`: tangential relative velocity of i with respect to j at the contact, m/s.
/// * `dt`: time step, s.
///
/// Returns the force and the break that happened in this step, if any. Tension is
/// tested first, so a bond that fails both ways in one step counts as tensile.
#[inline(always)]
pub fn pair_force(
    law: &Law,
    bonded: &mut bool,
    xi: &mut f64,
    delta: f64,
    v_t: f64,
    dt: f64,
) -> (PairForce, Option<BreakMode>) {
    let mut broke = None;
    if *bonded {
        if delta < -law.dcrit {
            *bonded = false;
            broke = Some(BreakMode::Tensile);
        } else {
            *xi += dt * v_t;
            if xi.abs() >= law.dcrit {
                *bonded = false;
                broke = Some(BreakMode::Shear);
            } else {
                let k = if delta > 0.0 {
                    law.kn_compression
                } else {
                    law.kn_tension
                };
                return (
                    PairForce {
                        f_n: k * delta,
                        f_t: -law.kt * *xi,
                    },
                    None,
                );
            }
        }
    }
    // Unbonded: repulsion and Coulomb friction only while the discs overlap.
    if delta <= 0.0 {
        *xi = 0.0;
        return (PairForce::default(), broke);
    }
    if broke != Some(BreakMode::Shear) {
        *xi += dt * v_t;
    }
    let f_n = law.kn_compression * delta;
    let f0 = -law.kt * *xi;
    let limit = law.mu * f_n;
    let f_t = if f0.abs() <= limit {
        f0
    } else {
        let f = limit.copysign(f0);
        *xi = -f / law.kt;
        f
    };
    (PairForce { f_n, f_t }, broke)
}

/// Repulsive (never bonded) contact of a disc with a wall, with optional Coulomb
/// friction. `delta` is the overlap `a - distance` in m; `xi` the tangential spring of
/// this disc–wall pair; `v_t` the tangential slip velocity; `kt` the tangential
/// stiffness used when `mu > 0`. Returns (normal, tangential) force on the disc.
#[inline(always)]
pub fn wall_force(
    kw: f64,
    kt: f64,
    mu: f64,
    xi: &mut f64,
    delta: f64,
    v_t: f64,
    dt: f64,
) -> (f64, f64) {
    if delta <= 0.0 {
        *xi = 0.0;
        return (0.0, 0.0);
    }
    let f_n = kw * delta;
    if mu <= 0.0 {
        *xi = 0.0;
        return (f_n, 0.0);
    }
    *xi += dt * v_t;
    let f0 = -kt * *xi;
    let limit = mu * f_n;
    if f0.abs() <= limit {
        (f_n, f0)
    } else {
        let f = limit.copysign(f0);
        *xi = -f / kt;
        (f_n, f)
    }
}

/// Elastic energy stored in a pair, J: `k delta^2 / 2` normal (compression or bond
/// tension) plus `k_t xi^2 / 2` tangential.
pub fn pair_energy(law: &Law, bonded: bool, xi: f64, delta: f64) -> f64 {
    let normal = if delta > 0.0 {
        0.5 * law.kn_compression * delta * delta
    } else if bonded && delta >= -law.dcrit {
        0.5 * law.kn_tension * delta * delta
    } else {
        0.0
    };
    let touching = bonded || delta > 0.0;
    normal
        + if touching {
            0.5 * law.kt * xi * xi
        } else {
            0.0
        }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAW: Law = Law {
        kn_compression: 2.0e9,
        kn_tension: 1.0e9,
        kt: 5.0e8,
        dcrit: 0.125,
        mu: 0.3,
    };
    /// A power of two, so that `xi + DT v` is exact in the threshold tests.
    const DT: f64 = 0.0009765625;

    fn eval(
        bonded: bool,
        xi: f64,
        delta: f64,
        vt: f64,
    ) -> (PairForce, Option<BreakMode>, bool, f64) {
        let (mut b, mut x) = (bonded, xi);
        let (f, br) = pair_force(&LAW, &mut b, &mut x, delta, vt, DT);
        (f, br, b, x)
    }

    #[test]
    fn normal_law_rows() {
        // compression, bonded and unbonded: k_r delta
        for bonded in [true, false] {
            let (f, br, b, _) = eval(bonded, 0.0, 0.01, 0.0);
            assert_eq!(f.f_n, 2.0e9 * 0.01);
            assert_eq!((br, b), (None, bonded));
        }
        // bonded tension inside d_crit: k_a delta (attractive, negative)
        let (f, br, b, _) = eval(true, 0.0, -0.05, 0.0);
        assert_eq!(f.f_n, 1.0e9 * -0.05);
        assert!(f.f_n < 0.0);
        assert_eq!((br, b), (None, true));
        // unbonded gap: nothing
        let (f, _, _, xi) = eval(false, 0.02, -0.05, 1.0);
        assert_eq!(f, PairForce::default());
        assert_eq!(xi, 0.0, "open contact resets xi");
    }

    #[test]
    fn tensile_break_at_exact_threshold() {
        // delta == -d_crit is still bonded ...
        let (f, br, b, _) = eval(true, 0.0, -0.125, 0.0);
        assert_eq!((br, b), (None, true));
        assert_eq!(f.f_n, -1.25e8);
        // ... just past it breaks, with zero force in the same step
        let (f, br, b, xi) = eval(true, 0.01, -0.125 - 1e-12, 0.0);
        assert_eq!((br, b), (Some(BreakMode::Tensile), false));
        assert_eq!(f, PairForce::default());
        assert_eq!(xi, 0.0);
    }

    #[test]
    fn shear_break_at_exact_threshold() {
        // xi reaches d_crit exactly in this step (0.1171875 + 8 DT = 0.125): breaks
        let (f, br, b, _) = eval(true, 0.1171875, 0.01, 8.0);
        assert_eq!((br, b), (Some(BreakMode::Shear), false));
        // now unbonded and overlapping: Coulomb limit, spring put on the limit
        let limit = LAW.mu * LAW.kn_compression * 0.01;
        assert!((f.f_t.abs() - limit).abs() < 1e-6 * limit);
        assert!(f.f_t < 0.0, "friction opposes the displacement");
        // just below the threshold: intact, linear spring
        let (f, br, b, xi) = eval(true, 0.1171875, 0.01, 7.999999);
        assert!(xi < 0.125);
        assert_eq!((br, b), (None, true));
        assert_eq!(f.f_t, -LAW.kt * xi);
        // negative direction too
        let (_, br, _, _) = eval(true, -0.1171875, 0.0, -8.0);
        assert_eq!(br, Some(BreakMode::Shear));
    }

    #[test]
    fn shear_break_with_gap_is_open() {
        let (f, br, b, xi) = eval(true, 0.124, -0.01, 8.0);
        assert_eq!((br, b), (Some(BreakMode::Shear), false));
        assert_eq!(f, PairForce::default());
        assert_eq!(xi, 0.0);
    }

    #[test]
    fn both_ways_counts_as_tensile() {
        let (_, br, _, _) = eval(true, 0.124, -0.2, 8.0);
        assert_eq!(br, Some(BreakMode::Tensile));
    }

    #[test]
    fn stick_and_slip() {
        let delta = 0.01;
        let limit = LAW.mu * LAW.kn_compression * delta; // 6e6 N
                                                         // stick: small xi, force is the spring
        let (f, _, _, xi) = eval(false, 0.001, delta, 0.0);
        assert_eq!(xi, 0.001);
        assert_eq!(f.f_t, -LAW.kt * 0.001);
        assert!(f.f_t.abs() < limit);
        // slip: spring would exceed the limit; force sits on it, xi reset to -f/k_t
        let (f, _, _, xi) = eval(false, 0.05, delta, 0.0);
        assert!((f.f_t + limit).abs() < 1e-9 * limit);
        assert!((xi - limit / LAW.kt).abs() < 1e-15);
        // and from the other side
        let (f, _, _, xi) = eval(false, -0.05, delta, 0.0);
        assert!((f.f_t - limit).abs() < 1e-9 * limit);
        assert!((xi + limit / LAW.kt).abs() < 1e-15);
    }

    #[test]
    fn frictionless_unbonded_has_no_tangential_force() {
        let law = Law { mu: 0.0, ..LAW };
        let (mut b, mut xi) = (false, 0.0);
        let (f, _) = pair_force(&law, &mut b, &mut xi, 0.01, 3.0, 1e-3);
        assert_eq!(f.f_t, 0.0);
        assert_eq!(xi, 0.0);
    }

    #[test]
    fn wall_is_repulsive_only() {
        let mut xi = 0.0;
        assert_eq!(
            wall_force(1e9, 1e9, 0.0, &mut xi, -0.1, 0.0, 1e-3),
            (0.0, 0.0)
        );
        assert_eq!(
            wall_force(1e9, 1e9, 0.0, &mut xi, 0.1, 5.0, 1e-3),
            (1e8, 0.0)
        );
        let (fn_, ft) = wall_force(1e9, 1e9, 0.5, &mut xi, 0.1, 1e6, 1e-3);
        assert_eq!(fn_, 1e8);
        assert!((ft + 0.5e8).abs() < 1e-6);
    }

    #[test]
    fn energy_is_zero_for_open_pairs() {
        assert_eq!(pair_energy(&LAW, false, 0.0, -0.05), 0.0);
        assert_eq!(pair_energy(&LAW, true, 0.0, -0.05), 0.5 * 1e9 * 0.0025);
        assert_eq!(pair_energy(&LAW, false, 0.0, 0.01), 0.5 * 2e9 * 1e-4);
    }
}
