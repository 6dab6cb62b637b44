//! Struct-of-arrays particle store.

/// A disc as it enters or leaves a simulation: centre (m) and radius (m).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Disc {
    pub x: f64,
    pub y: f64,
    pub r: f64,
}

/// All particles, one flat array per quantity (SI units). Velocities are at the
/// half step (leapfrog), forces are the unbalanced forces of the last step
/// (contacts + walls + gravity, without damping) of an `Engine::run` or
/// `Engine::step`, which is a measured one: the steps before it do not keep
/// `force` (their sums go to a scratch array of the thread's).
#[derive(Debug, Clone, Default)]
pub struct Particles {
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub vx: Vec<f64>,
    pub vy: Vec<f64>,
    /// Unbalanced force (x, y), N: the two components side by side, so that the
    /// contact pass adds a pair's force into a disc with one load and one store
    /// of both.
    pub force: Vec<[f64; 2]>,
    /// Spin, rad/s (stays 0 without rotation).
    pub omega: Vec<f64>,
    /// Unbalanced torque of the last step, N m (0 without rotation, where it is
    /// not formed).
    pub torque: Vec<f64>,
    pub radius: Vec<f64>,
    pub mass: Vec<f64>,
    pub inv_mass: Vec<f64>,
    pub inv_inertia: Vec<f64>,
}

impl Particles {
    /// Discs of density `density` (kg/m^3) and thickness `thickness` (m), at rest.
    pub fn from_discs(discs: &[Disc], density: f64, thickness: f64) -> Particles {
        let n = discs.len();
        let mass: Vec<f64> = discs
            .iter()
            .map(|d| density * std::f64::consts::PI * d.r * d.r * thickness)
            .collect();
        Particles {
            x: discs.iter().map(|d| d.x).collect(),
            y: discs.iter().map(|d| d.y).collect(),
            vx: vec![0.0; n],
            vy: vec![0.0; n],
            force: vec![[0.0; 2]; n],
            omega: vec![0.0; n],
            torque: vec![0.0; n],
            radius: discs.iter().map(|d| d.r).collect(),
            inv_mass: mass.iter().map(|m| 1.0 / m).collect(),
            inv_inertia: mass
                .iter()
                .zip(discs)
                .map(|(m, d)| 2.0 / (m * d.r * d.r))
                .collect(),
            mass,
        }
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// True when there are no particles.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// The discs (positions and radii) of the current state.
    pub fn discs(&self) -> Vec<Disc> {
        (0..self.len())
            .map(|i| Disc {
                x: self.x[i],
                y: self.y[i],
                r: self.radius[i],
            })
            .collect()
    }

    /// Kinetic energy (translation and spin), J, from the half-step velocities.
    pub fn kinetic_energy(&self) -> f64 {
        (0..self.len())
            .map(|i| {
                0.5 * self.mass[i] * (self.vx[i] * self.vx[i] + self.vy[i] * self.vy[i])
                    + 0.5 * self.omega[i] * self.omega[i] / self.inv_inertia[i]
            })
            .sum()
    }

    /// Vertical momentum `sum m v_y`, kg m/s, from the half-step velocities.
    pub fn momentum_y(&self) -> f64 {
        self.mass.iter().zip(&self.vy).map(|(m, v)| m * v).sum()
    }

    /// Total volume `sum pi a^2 t`, m^3.
    pub fn volume(&self, thickness: f64) -> f64 {
        self.radius
            .iter()
            .map(|r| std::f64::consts::PI * r * r * thickness)
            .sum()
    }

    /// Lateral extent `(min(x - a), max(x + a))`, m.
    pub fn x_extent(&self) -> (f64, f64) {
        let lo = (0..self.len())
            .map(|i| self.x[i] - self.radius[i])
            .fold(f64::INFINITY, f64::min);
        let hi = (0..self.len())
            .map(|i| self.x[i] + self.radius[i])
            .fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    }

    /// Vertical extent `(min(y - a), max(y + a))`, m.
    pub fn y_extent(&self) -> (f64, f64) {
        let lo = (0..self.len())
            .map(|i| self.y[i] - self.radius[i])
            .fold(f64::INFINITY, f64::min);
        let hi = (0..self.len())
            .map(|i| self.y[i] + self.radius[i])
            .fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    }
}
