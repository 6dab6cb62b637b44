//! Automatic calibration: micro-parameters (k_n, k_t/k_n, d_crit/a_max, mu) whose
//! mean macro properties over R realizations match a rock's E, UCS and Poisson's ratio.
//!
//! The method (justified with run counts in docs/calibration.md) uses what is known
//! about the model instead of treating it as a black box:
//!
//! * **Exact scaling in k_n.** At fixed ratios every force in the bonded sample is
//!   proportional to k_n (the bond strength is `k d_crit`), so E and UCS are
//!   proportional to k_n and nu does not depend on it. So k_n never needs to be
//!   searched: the ratio parameters are searched at one k_n for the *k_n-free*
//!   targets (UCS/E and nu), then k_n is set in one step from E. Every new k_n needs
//!   new packings (the deposit depends on the stiffness), so k_n moves as rarely as
//!   possible: searches at a fixed k_n share their packings, and so their
//!   realization noise (common random numbers), which makes differences between
//!   points far less noisy than the points themselves.
//! * **Newton steps on a local linear model** of (ln E, ln UCS, nu) in normalized,
//!   log-scaled parameters, fitted by ridge least squares to the points evaluated at
//!   the current k_n, with physical priors (UCS roughly proportional to d_crit, nu and
//!   E from the affine lattice formulas in k_t/k_n) where there are no data yet.
//!   Steps are the minimum-norm, box-constrained least-squares solution (active set),
//!   limited to a trust region.
//! * **Honest failure.** When the constrained step cannot bring the targets within
//!   tolerance and barely improves them, every free parameter not yet varied is
//!   probed once (so a wrong prior cannot fake a limit); if that does not help, the
//!   calibration stops with [`Status::CannotReach`], the closest point found and the
//!   bounds that stop it.
//!
//! [`Calibrator`] is a pure state machine: [`Calibrator::advance`] proposes the next
//! parameter point (to be run for every realization), [`Calibrator::observe`] takes
//! back the means and standard errors measured there. Given the same measurements
//! it makes the same proposals, so a killed calibration replays its finished runs
//! and continues where it stopped.

use crate::params::{ParamError, Params};

/// A micro-parameter the calibration may change.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Free {
    /// Normal stiffness `contact.kn_compression`, with `contact.kn_tension` scaled
    /// by the same factor.
    Kn,
    /// `contact.kt_ratio`.
    KtRatio,
    /// `contact.dcrit_ratio`.
    DcritRatio,
    /// `contact.mu`.
    Mu,
}

/// Every free parameter, in the order of the parameter vectors.
pub const ALL_FREE: [Free; 4] = [Free::Kn, Free::KtRatio, Free::DcritRatio, Free::Mu];

impl Free {
    /// The name on the command line and in bounds files.
    pub fn name(self) -> &'static str {
        match self {
            Free::Kn => "k_n",
            Free::KtRatio => "kt_ratio",
            Free::DcritRatio => "dcrit_ratio",
            Free::Mu => "mu",
        }
    }

    /// The configuration key.
    pub fn key(self) -> &'static str {
        match self {
            Free::Kn => "contact.kn_compression",
            Free::KtRatio => "contact.kt_ratio",
            Free::DcritRatio => "contact.dcrit_ratio",
            Free::Mu => "contact.mu",
        }
    }

    /// Reads a name (`k_n`, `kt_ratio`, `dcrit_ratio`, `mu`; the configuration keys
    /// are accepted too).
    pub fn parse(s: &str) -> Option<Free> {
        ALL_FREE
            .iter()
            .copied()
            .find(|f| f.name() == s || f.key() == s || (s == "kn" && *f == Free::Kn))
    }

    fn index(self) -> usize {
        self as usize
    }

    /// Searched on a log scale (all but mu, which may be 0).
    fn log(self) -> bool {
        self != Free::Mu
    }

    /// The value in `p`.
    pub fn get(self, p: &Params) -> f64 {
        match self {
            Free::Kn => p.contact.kn_compression,
            Free::KtRatio => p.contact.kt_ratio,
            Free::DcritRatio => p.contact.dcrit_ratio,
            Free::Mu => p.contact.mu,
        }
    }

    /// What the configuration itself accepts, as (lo, hi, lo included).
    fn valid(self) -> (f64, f64, bool) {
        match self {
            Free::Kn => (0.0, f64::INFINITY, false),
            Free::KtRatio => (0.0, 10.0, false),
            Free::DcritRatio => (0.0, 1.0, false),
            Free::Mu => (0.0, 10.0, true),
        }
    }

    /// The paper's range (k_t/k_n in [0.1, 1], d_crit/a_max in [0.01, 0.07],
    /// mu in [0, 0.5]); k_n: see [`default_bounds`].
    fn paper_range(self) -> (f64, f64) {
        match self {
            Free::Kn => (f64::NAN, f64::NAN),
            Free::KtRatio => (0.1, 1.0),
            Free::DcritRatio => (0.01, 0.07),
            Free::Mu => (0.0, 0.5),
        }
    }
}

/// Reads a comma-separated list of free parameters.
pub fn parse_free_list(s: &str) -> Result<Vec<Free>, ParamError> {
    let mut out = Vec::new();
    for name in s.split(',').map(str::trim) {
        let f = Free::parse(name).ok_or_else(|| ParamError::Invalid {
            field: "--free".into(),
            value: format!("\"{name}\""),
            allowed: "must be a comma-separated list of k_n, kt_ratio, dcrit_ratio, mu".into(),
        })?;
        if !out.contains(&f) {
            out.push(f);
        }
    }
    Ok(out)
}

/// What the calibration aims at: the mean macro properties over the realizations.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Targets {
    /// Young's modulus (`youngs_modulus_pa`: paper stress, 20-60 % window), Pa.
    pub youngs_modulus_pa: f64,
    /// Uniaxial compressive strength (`ucs_pa`), Pa.
    pub ucs_pa: f64,
    /// Poisson's ratio, if it is a target.
    pub poisson_ratio: Option<f64>,
}

/// How close is close enough.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Tolerance {
    /// Relative tolerance on E and UCS (0.03 = 3 %).
    pub relative: f64,
    /// Absolute tolerance on nu.
    pub poisson_abs: f64,
}

impl Default for Tolerance {
    fn default() -> Self {
        Tolerance {
            relative: 0.03,
            poisson_abs: 0.02,
        }
    }
}

/// The lattice estimate of E for stiffness k and ratio kt (affine deformation of a
/// triangular lattice, docs/model.md): `2 sqrt 3 k (k + k_t) / ((3 k + k_t) t)`.
pub fn lattice_modulus(kn: f64, kt_ratio: f64, thickness: f64) -> f64 {
    2.0 * 3f64.sqrt() * kn * (1.0 + kt_ratio) / ((3.0 + kt_ratio) * thickness)
}

/// Default bounds: the paper's ranges for the ratios and, for k_n, two decades
/// around the stiffness that the lattice scaling predicts for the target E at the
/// base k_t/k_n (`E = 2 sqrt 3 k_n (1 + r) / ((3 + r) t)` solved for k_n).
pub fn default_bounds(base: &Params, targets: &Targets) -> [(f64, f64); 4] {
    let k_pred = targets.youngs_modulus_pa * base.sample.thickness
        / lattice_modulus(1.0, base.contact.kt_ratio, 1.0);
    let mut b = [(0.0, 0.0); 4];
    for f in ALL_FREE {
        b[f.index()] = match f {
            Free::Kn => (k_pred / 10.0, k_pred * 10.0),
            _ => f.paper_range(),
        };
    }
    b
}

/// A complete calibration request.
#[derive(Debug, Clone, PartialEq)]
pub struct Spec {
    /// The configuration everything else is taken from (its seed is realization 0's).
    pub base: Params,
    pub targets: Targets,
    pub tolerance: Tolerance,
    /// The parameters that may change, in any order.
    pub free: Vec<Free>,
    /// (lo, hi) per parameter, in the order of [`ALL_FREE`].
    pub bounds: [(f64, f64); 4],
    pub realizations: u32,
    /// Most compression tests to run (every realization of every point counts).
    pub budget: usize,
}

fn invalid(field: &str, value: impl std::fmt::Display, allowed: impl Into<String>) -> ParamError {
    ParamError::Invalid {
        field: field.into(),
        value: value.to_string(),
        allowed: allowed.into(),
    }
}

impl Spec {
    /// Checks targets, tolerances, bounds, realizations and budget; errors name the
    /// field, the value and what is allowed.
    pub fn validate(&self) -> Result<(), ParamError> {
        let t = &self.targets;
        for (field, v) in [
            ("--target-e", t.youngs_modulus_pa),
            ("--target-ucs", t.ucs_pa),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(field, v, "must be a finite number > 0 (Pa)"));
            }
        }
        if let Some(nu) = t.poisson_ratio {
            if !(nu.is_finite() && nu > -1.0 && nu < 1.0) {
                return Err(invalid(
                    "--target-nu",
                    nu,
                    "must be a finite number in (-1, 1), the range of an isotropic 2D solid",
                ));
            }
        }
        let tol = &self.tolerance;
        if !(tol.relative.is_finite() && tol.relative > 0.0 && tol.relative < 1.0) {
            return Err(invalid(
                "--tolerance",
                tol.relative,
                "must be a fraction in (0, 1), e.g. 0.03 for 3 %",
            ));
        }
        if !(tol.poisson_abs.is_finite() && tol.poisson_abs > 0.0 && tol.poisson_abs < 1.0) {
            return Err(invalid(
                "--tolerance-nu",
                tol.poisson_abs,
                "must be a number in (0, 1) (absolute tolerance on Poisson's ratio)",
            ));
        }
        if self.free.is_empty() {
            return Err(invalid(
                "--free",
                "\"\"",
                "must name at least one parameter",
            ));
        }
        for f in ALL_FREE {
            let (lo, hi) = self.bounds[f.index()];
            let field = format!("bounds.{}", f.name());
            let (vlo, vhi, lo_incl) = f.valid();
            let shown = format!("[{lo}, {hi}]");
            if !(lo.is_finite() && hi.is_finite()) {
                return Err(invalid(
                    &field,
                    shown,
                    "must be two finite numbers [lo, hi]",
                ));
            }
            if lo >= hi {
                return Err(invalid(&field, shown, "must have lo < hi"));
            }
            let lo_ok = if lo_incl { lo >= vlo } else { lo > vlo };
            if !lo_ok || hi > vhi {
                let range = match (lo_incl, vhi.is_finite()) {
                    (true, true) => format!("[{vlo}, {vhi}]"),
                    (false, true) => format!("({vlo}, {vhi}]"),
                    (_, false) => format!("> {vlo}"),
                };
                return Err(invalid(
                    &field,
                    shown,
                    format!("must lie inside the valid range of {}, {range}", f.key()),
                ));
            }
        }
        if self.realizations == 0 || self.realizations > 1000 {
            return Err(invalid(
                "--realizations",
                self.realizations,
                "must be an integer in [1, 1000]",
            ));
        }
        if self.budget < self.realizations as usize {
            return Err(invalid(
                "--budget",
                self.budget,
                format!(
                    "must be at least the number of realizations ({}): one point costs that many runs",
                    self.realizations
                ),
            ));
        }
        self.base.validate()?;
        Ok(())
    }

    /// The configuration of the point with natural parameter values `x` (order of
    /// [`ALL_FREE`]): k_n sets both normal stiffnesses (their ratio kept) and scales
    /// the platen velocity with sqrt(k_n), which keeps the loading rate per time step
    /// (dt is proportional to 1/sqrt(k_n)) and so the test exactly as quasi-static as
    /// at the base stiffness.
    pub fn params_at(&self, x: &[f64; 4]) -> Params {
        let mut p = self.base.clone();
        let k0 = self.base.contact.kn_compression;
        let k = x[Free::Kn.index()];
        p.contact.kn_compression = k;
        p.contact.kn_tension = self.base.contact.kn_tension * (k / k0);
        p.loading.platen_velocity = self.base.loading.platen_velocity * (k / k0).sqrt();
        p.contact.kt_ratio = x[Free::KtRatio.index()];
        p.contact.dcrit_ratio = x[Free::DcritRatio.index()];
        p.contact.mu = x[Free::Mu.index()];
        p
    }
}

/// What was measured at a point: means and standard errors over the realizations.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Measurement {
    /// (mean, standard error) of E, Pa.
    pub youngs_modulus_pa: (f64, f64),
    /// (mean, standard error) of UCS, Pa.
    pub ucs_pa: (f64, f64),
    /// (mean, standard error) of nu, if every realization gave one.
    pub poisson_ratio: Option<(f64, f64)>,
    /// Mean initial (self-weight) stress, Pa: UCS can never be below it.
    pub initial_stress_pa: Option<f64>,
    /// Realizations that gave E and UCS.
    pub n: usize,
}

/// Why a point was proposed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// The base configuration (clipped into the bounds).
    Start,
    /// A Newton step on the k_n-free targets (UCS/E, nu) at a fixed k_n.
    Search,
    /// One free parameter moved alone to measure its effect.
    Probe,
    /// k_n set from E by the scaling (new packings).
    Scale,
    /// A Newton step on all targets at a fixed k_n (same packings).
    Tune,
}

/// The model's prediction for a proposed point.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Prediction {
    pub youngs_modulus_pa: f64,
    pub ucs_pa: f64,
    pub poisson_ratio: Option<f64>,
}

/// A point to evaluate (every realization).
#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    /// Running number.
    pub index: usize,
    pub phase: Phase,
    /// Natural values in the order of [`ALL_FREE`].
    pub x: [f64; 4],
    pub params: Params,
    pub predicted: Option<Prediction>,
}

/// A point with what was measured there.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluated {
    pub point: Point,
    pub measured: Measurement,
    /// Compression tests run up to and including this point.
    pub simulations: usize,
    /// Signed errors: E and UCS relative, nu absolute.
    pub error: Errors,
}

/// Signed errors of a measurement against the targets.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Errors {
    /// E / E_target - 1.
    pub youngs_modulus: f64,
    /// UCS / UCS_target - 1.
    pub ucs: f64,
    /// nu - nu_target (None when nu is no target or was not measured).
    pub poisson_ratio: Option<f64>,
    /// The largest error in units of its tolerance (<= 1: within tolerance).
    pub score: f64,
}

/// How a calibration ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Every target within its tolerance at the reported point.
    Calibrated,
    /// The targets cannot be reached inside the bounds (or at all): the reported
    /// point is the closest found, `reason` says what stops it.
    CannotReach,
    /// The budget ran out, or noise stopped progress, before the tolerance was met.
    NotConverged,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Status::Calibrated => "calibrated",
            Status::CannotReach => "cannot_reach",
            Status::NotConverged => "not_converged",
        }
    }
}

/// The end of a calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub status: Status,
    /// Index into [`Calibrator::history`] of the reported point (the calibrated
    /// point, or the closest one).
    pub best: usize,
    pub reason: String,
}

/// What the calibrator wants next.
#[derive(Debug, Clone, PartialEq)]
pub enum Next {
    /// Run this point for every realization, then call [`Calibrator::observe`].
    Evaluate(Box<Point>),
    Done(Outcome),
}

/// Responses: ln E, ln UCS, nu.
const NR: usize = 3;
const RE: usize = 0;
const RU: usize = 1;
const RNU: usize = 2;
/// Largest step in normalized coordinates (each parameter's bound interval is 1).
const TRUST: f64 = 0.4;
/// Size of a probe step in normalized coordinates.
const PROBE: f64 = 0.25;
/// Ridge weight that pulls the fitted sensitivities toward their prior.
const RIDGE: f64 = 0.02;
/// A reduced (k_n-free) residual below this many tolerances is good enough to scale:
/// within tolerance (the realization noise of a point's UCS between nearby d_crit
/// is of that size, and a new k_n re-rolls it anyway; the tune steps at the new
/// k_n finish the job).
const SCALE_READY: f64 = 1.0;
/// k_n moves when E is off by more than this many tolerances; closer, E is tuned
/// with the ratio parameters on the same packings (a new k_n re-rolls the
/// realizations' noise, a few per cent on the mean E of five).
const E_SCALE: f64 = 3.0;
/// Most k_n steps.
const MAX_SCALES: usize = 4;
/// Prior uncertainty of d ln E / d ln k_n (1 by the scaling).
const K_SLOPE_SD: f64 = 0.3;
/// Noise of ln E between two sets of packings (a mean of five realizations).
const K_NOISE: f64 = 0.05;
/// Points at one k_n without improving on the best there before giving up on it.
const STALL: usize = 3;

/// The calibration state machine (see the module docs).
#[derive(Debug, Clone)]
pub struct Calibrator {
    spec: Spec,
    /// Transformed bounds (log for k_n, k_t/k_n, d_crit/a_max).
    tlo: [f64; 4],
    thi: [f64; 4],
    history: Vec<Evaluated>,
    pending: Option<Point>,
    done: Option<Outcome>,
    /// Sensitivities d y / d z (unscaled responses, normalized parameters), the
    /// latest fit, carried to the next k_n as its prior.
    jac: [[f64; 4]; NR],
    /// Parameters whose effect has been measured (varied by a step or a probe).
    probed: [bool; 4],
    scales: usize,
    /// Set when a search at some k_n found the k_n-free targets out of reach.
    reduced_blocked: Option<String>,
    /// Set when k_n sits on the bound that the scaling points beyond.
    k_blocked: Option<String>,
    /// k_n steps taken after the k_n-free targets were found out of reach.
    scales_after_block: usize,
}

fn transform(f: Free, v: f64) -> f64 {
    if f.log() {
        v.ln()
    } else {
        v
    }
}

fn untransform(f: Free, t: f64) -> f64 {
    if f.log() {
        t.exp()
    } else {
        t
    }
}

/// Solves the small dense system `a x = b` (Gaussian elimination, partial pivoting).
#[allow(clippy::needless_range_loop)]
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for c in 0..n {
        let p = (c..n).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        if a[p][c].abs() < 1e-300 {
            return None;
        }
        a.swap(c, p);
        b.swap(c, p);
        for r in c + 1..n {
            let f = a[r][c] / a[c][c];
            for k in c..n {
                a[r][k] -= f * a[c][k];
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        let s: f64 = (r + 1..n).map(|k| a[r][k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// A box-constrained, damped least-squares step: minimizes
/// `|A d - r|^2 + lambda |d|^2` over the columns `cols`, with `lo_j <= d_j <= hi_j`.
/// With at most four columns every active set (each column free, at its lower or at
/// its upper bound) is tried and the best feasible solution kept, so the result is
/// the exact constrained optimum (the damping makes it the minimum-norm one among
/// equals). Returns the step (zero outside `cols`) and the columns held at a bound,
/// with true for the upper one.
fn box_lsq(
    a: &[Vec<f64>],
    r: &[f64],
    cols: &[usize],
    lo: &[f64; 4],
    hi: &[f64; 4],
) -> ([f64; 4], Vec<(usize, bool)>) {
    let m = cols.len();
    let trace: f64 = cols
        .iter()
        .map(|&c| a.iter().map(|row| row[c] * row[c]).sum::<f64>())
        .sum::<f64>()
        / m.max(1) as f64;
    let lambda = 1e-6 * trace + 1e-12;
    let objective = |d: &[f64; 4]| -> f64 {
        let res: f64 = (0..r.len())
            .map(|i| {
                let v = r[i] - (0..4).map(|j| a[i][j] * d[j]).sum::<f64>();
                v * v
            })
            .sum();
        res + lambda * d.iter().map(|v| v * v).sum::<f64>()
    };
    type Candidate = ([f64; 4], Vec<(usize, bool)>, f64);
    let mut best: Option<Candidate> = None;
    for code in 0..3usize.pow(m as u32) {
        // state of column k: 0 free, 1 at lo, 2 at hi
        let mut d = [0.0; 4];
        let mut fixed = Vec::new();
        let mut free = Vec::new();
        let mut rest = code;
        for &c in cols {
            match rest % 3 {
                0 => free.push(c),
                1 => {
                    d[c] = lo[c];
                    fixed.push((c, false));
                }
                _ => {
                    d[c] = hi[c];
                    fixed.push((c, true));
                }
            }
            rest /= 3;
        }
        if !free.is_empty() {
            let n = free.len();
            let resid: Vec<f64> = (0..r.len())
                .map(|i| r[i] - fixed.iter().map(|&(c, _)| a[i][c] * d[c]).sum::<f64>())
                .collect();
            let mut ata = vec![vec![0.0; n]; n];
            let mut atr = vec![0.0; n];
            for i in 0..r.len() {
                for (p, &cp) in free.iter().enumerate() {
                    atr[p] += a[i][cp] * resid[i];
                    for (q, &cq) in free.iter().enumerate() {
                        ata[p][q] += a[i][cp] * a[i][cq];
                    }
                }
            }
            for (p, row) in ata.iter_mut().enumerate() {
                row[p] += lambda;
            }
            let Some(sol) = solve(ata, atr) else { continue };
            let feasible = free
                .iter()
                .zip(&sol)
                .all(|(&c, &v)| v >= lo[c] - 1e-12 && v <= hi[c] + 1e-12);
            if !feasible {
                continue;
            }
            for (&c, &v) in free.iter().zip(&sol) {
                d[c] = v.clamp(lo[c], hi[c]);
            }
        }
        let f = objective(&d);
        // strictly better, or as good with fewer columns on bounds
        let better = match &best {
            None => true,
            Some((_, bf, bv)) => {
                f < bv - 1e-12 * bv.abs().max(1.0)
                    || (f <= bv + 1e-12 * bv.abs().max(1.0) && fixed.len() < bf.len())
            }
        };
        if better {
            best = Some((d, fixed, f));
        }
    }
    match best {
        Some((d, fixed, _)) => (d, fixed),
        None => ([0.0; 4], Vec::new()),
    }
}

impl Calibrator {
    /// Starts a calibration; the spec is validated.
    pub fn new(spec: Spec) -> Result<Calibrator, ParamError> {
        spec.validate()?;
        let mut tlo = [0.0; 4];
        let mut thi = [0.0; 4];
        for f in ALL_FREE {
            let (lo, hi) = spec.bounds[f.index()];
            tlo[f.index()] = transform(f, lo);
            thi[f.index()] = transform(f, hi);
        }
        let mut c = Calibrator {
            spec,
            tlo,
            thi,
            history: Vec::new(),
            pending: None,
            done: None,
            jac: [[0.0; 4]; NR],
            probed: [false; 4],
            scales: 0,
            reduced_blocked: None,
            k_blocked: None,
            scales_after_block: 0,
        };
        c.jac = c.prior_jacobian();
        // d_crit's effect on strength is physics (a bond holds k d_crit), not a guess:
        // it is not probed
        c.probed[Free::DcritRatio.index()] = true;
        Ok(c)
    }

    pub fn spec(&self) -> &Spec {
        &self.spec
    }

    /// Every evaluated point, in order.
    pub fn history(&self) -> &[Evaluated] {
        &self.history
    }

    /// Compression tests run so far.
    pub fn simulations(&self) -> usize {
        self.history.last().map(|e| e.simulations).unwrap_or(0)
    }

    /// The latest fitted sensitivities `d response / d parameter` in natural
    /// transformed units: rows ln E, ln UCS, nu; columns ln k_n, ln(k_t/k_n),
    /// ln(d_crit/a_max), mu.
    pub fn sensitivities(&self) -> [[f64; 4]; NR] {
        let mut s = [[0.0; 4]; NR];
        for (i, row) in s.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = self.jac[i][j] / (self.thi[j] - self.tlo[j]);
            }
        }
        s
    }

    fn is_free(&self, f: Free) -> bool {
        self.spec.free.contains(&f)
    }

    fn width(&self, j: usize) -> f64 {
        self.thi[j] - self.tlo[j]
    }

    /// Physical priors, per unit of normalized parameter.
    fn prior_jacobian(&self) -> [[f64; 4]; NR] {
        let kt = self.spec.base.contact.kt_ratio.clamp(
            self.spec.bounds[Free::KtRatio.index()].0,
            self.spec.bounds[Free::KtRatio.index()].1,
        );
        // per unit of the transformed parameter
        let mut j = [[0.0; 4]; NR];
        // k_n: exact scaling
        j[RE][0] = 1.0;
        j[RU][0] = 1.0;
        // k_t/k_n: the affine lattice, d/d ln r of ln E and of nu
        j[RE][1] = kt / (1.0 + kt) - kt / (3.0 + kt);
        j[RNU][1] = -4.0 * kt / (3.0 + kt).powi(2);
        // strength grows with k_t (the paper); d ln UCS / d ln(k_t/k_n) = 0.8 on the
        // default sample between k_t/k_n = 0.3 and 1 (docs/calibration.md)
        j[RU][1] = 0.7;
        // d_crit: bond strength k d_crit; a few more bonds made at preparation
        j[RE][2] = 0.1;
        j[RU][2] = 1.0;
        // mu: acts after the first breaks
        j[RU][3] = 0.3;
        for row in j.iter_mut() {
            for (c, v) in row.iter_mut().enumerate() {
                *v *= self.width(c);
            }
        }
        j
    }

    fn z_of(&self, x: &[f64; 4]) -> [f64; 4] {
        let mut z = [0.0; 4];
        for f in ALL_FREE {
            let j = f.index();
            z[j] = (transform(f, x[j]) - self.tlo[j]) / self.width(j);
        }
        z
    }

    /// The natural values of `center` moved by `dz`; coordinates that do not move
    /// keep their exact value (the same k_n must give the same packings).
    fn moved(&self, center: usize, dz: &[f64; 4]) -> [f64; 4] {
        let xc = self.history[center].point.x;
        let x = self.x_of(&add(&self.z_of(&xc), dz));
        let mut out = xc;
        for j in 0..4 {
            if dz[j] != 0.0 {
                out[j] = x[j];
            }
        }
        out
    }

    fn x_of(&self, z: &[f64; 4]) -> [f64; 4] {
        let mut x = [0.0; 4];
        for f in ALL_FREE {
            let j = f.index();
            let t = self.tlo[j] + z[j].clamp(0.0, 1.0) * self.width(j);
            x[j] = untransform(f, t).clamp(self.spec.bounds[j].0, self.spec.bounds[j].1);
        }
        x
    }

    /// Responses ln E, ln UCS, nu of a measurement.
    fn y_of(m: &Measurement) -> [Option<f64>; NR] {
        [
            Some(m.youngs_modulus_pa.0.ln()),
            Some(m.ucs_pa.0.ln()),
            m.poisson_ratio.map(|p| p.0),
        ]
    }

    /// Target responses and their scales (tolerances in response units).
    fn target_y(&self) -> ([f64; NR], [f64; NR]) {
        let t = &self.spec.targets;
        let tol = &self.spec.tolerance;
        (
            [
                t.youngs_modulus_pa.ln(),
                t.ucs_pa.ln(),
                t.poisson_ratio.unwrap_or(0.0),
            ],
            [tol.relative, tol.relative, tol.poisson_abs],
        )
    }

    fn nu_targeted(&self) -> bool {
        self.spec.targets.poisson_ratio.is_some()
    }

    /// Signed errors of a measurement.
    pub fn errors(&self, m: &Measurement) -> Errors {
        let t = &self.spec.targets;
        let tol = &self.spec.tolerance;
        let e = m.youngs_modulus_pa.0 / t.youngs_modulus_pa - 1.0;
        let u = m.ucs_pa.0 / t.ucs_pa - 1.0;
        let nu = t
            .poisson_ratio
            .map(|target| m.poisson_ratio.map(|p| p.0 - target));
        let mut score = (e.abs() / tol.relative).max(u.abs() / tol.relative);
        match nu {
            Some(Some(d)) => score = score.max(d.abs() / tol.poisson_abs),
            // a targeted nu that was not measured is as far off as can be
            Some(None) => score = f64::INFINITY,
            None => {}
        }
        Errors {
            youngs_modulus: e,
            ucs: u,
            poisson_ratio: nu.flatten(),
            score: if score.is_nan() { f64::INFINITY } else { score },
        }
    }

    /// Normalized residuals (target - measured) / tolerance of the responses.
    fn residual(&self, m: &Measurement) -> [f64; NR] {
        let (ty, s) = self.target_y();
        let y = Self::y_of(m);
        let mut r = [0.0; NR];
        for i in 0..NR {
            r[i] = match y[i] {
                Some(v) => (ty[i] - v) / s[i],
                None => 0.0,
            };
        }
        if !self.nu_targeted() {
            r[RNU] = 0.0;
        }
        r
    }

    /// The index of the best point (lowest score; the earliest of equals).
    pub fn best(&self) -> Option<usize> {
        let mut best: Option<usize> = None;
        for (i, e) in self.history.iter().enumerate() {
            if best.is_none_or(|b| e.error.score < self.history[b].error.score) {
                best = Some(i);
            }
        }
        best
    }

    /// The closest point: the best in every target, except when UCS/E or nu is out
    /// of reach, where it is the best in those among the points whose E is within
    /// tolerance (k_n sets E; the ratios are what cannot be reached).
    fn closest(&self) -> Option<usize> {
        if self.reduced_blocked.is_some() {
            let tol = self.spec.tolerance.relative;
            let mut best: Option<usize> = None;
            for (i, e) in self.history.iter().enumerate() {
                if e.error.youngs_modulus.abs() > tol {
                    continue;
                }
                if best.is_none_or(|b| self.reduced_score(i) < self.reduced_score(b)) {
                    best = Some(i);
                }
            }
            if best.is_some() {
                return best;
            }
            // E within tolerance nowhere (a new k_n re-rolls the noise): the point
            // with E closest
            return (0..self.history.len()).min_by(|&a, &b| {
                let e = |i: usize| self.history[i].error.youngs_modulus.abs();
                e(a).total_cmp(&e(b))
            });
        }
        self.best()
    }

    /// Takes the measurement of the pending point.
    ///
    /// # Panics
    /// If no point is pending (a programming error of the caller).
    pub fn observe(&mut self, m: Measurement) {
        let point = self
            .pending
            .take()
            .expect("observe() follows an Evaluate from advance()");
        let simulations = self.simulations() + self.spec.realizations as usize;
        let error = self.errors(&m);
        self.history.push(Evaluated {
            point,
            measured: m,
            simulations,
            error,
        });
    }

    fn propose(&mut self, phase: Phase, x: [f64; 4], predicted: Option<Prediction>) -> Next {
        let p = Point {
            index: self.history.len(),
            phase,
            params: self.spec.params_at(&x),
            x,
            predicted,
        };
        self.pending = Some(p.clone());
        Next::Evaluate(Box::new(p))
    }

    fn finish(&mut self, status: Status, reason: String) -> Next {
        let best = match status {
            Status::Calibrated => self.history.len() - 1,
            _ => self.closest().unwrap_or(0),
        };
        let o = Outcome {
            status,
            best,
            reason,
        };
        self.done = Some(o.clone());
        Next::Done(o)
    }

    /// Fits the sensitivities at the k_n of `center` from the points there.
    fn fit_jacobian(&mut self, center: usize) {
        let c = &self.history[center];
        let zc = self.z_of(&c.point.x);
        let yc = Self::y_of(&c.measured);
        let kc = c.point.x[0];
        let cols: Vec<usize> = (1..4).collect();
        let prior = self.jac;
        let mut jac = prior;
        for i in 0..NR {
            let Some(yci) = yc[i] else { continue };
            let n = cols.len();
            let mut a = vec![vec![0.0; n]; n];
            let mut b = vec![0.0; n];
            for (p, &cp) in cols.iter().enumerate() {
                a[p][p] += RIDGE;
                b[p] += RIDGE * prior[i][cp];
            }
            for (k, e) in self.history.iter().enumerate() {
                if k == center || e.point.x[0] != kc {
                    continue;
                }
                let Some(yi) = Self::y_of(&e.measured)[i] else {
                    continue;
                };
                let z = self.z_of(&e.point.x);
                let dz: Vec<f64> = cols.iter().map(|&cp| z[cp] - zc[cp]).collect();
                for p in 0..n {
                    b[p] += dz[p] * (yi - yci);
                    for q in 0..n {
                        a[p][q] += dz[p] * dz[q];
                    }
                }
            }
            if let Some(sol) = solve(a, b) {
                for (p, &cp) in cols.iter().enumerate() {
                    jac[i][cp] = sol[p];
                }
            }
        }
        self.jac = jac;
    }

    fn predict(&self, center: usize, dz: &[f64; 4]) -> Prediction {
        let c = &self.history[center];
        let y = Self::y_of(&c.measured);
        let slope = self.k_slope();
        let dy = |i: usize| {
            let k = if i == RNU { 1.0 } else { slope };
            k * self.jac[i][0] * dz[0] + (1..4).map(|j| self.jac[i][j] * dz[j]).sum::<f64>()
        };
        Prediction {
            youngs_modulus_pa: (y[RE].unwrap_or(0.0) + dy(RE)).exp(),
            ucs_pa: (y[RU].unwrap_or(0.0) + dy(RU)).exp(),
            poisson_ratio: y[RNU].map(|v| v + dy(RNU)),
        }
    }

    /// Rows of a least-squares step: (sensitivity rows scaled to tolerances, residuals).
    /// `reduced`: the k_n-free targets ln(UCS/E) and nu; otherwise E, UCS, nu.
    fn rows(&self, center: usize, reduced: bool) -> (Vec<Vec<f64>>, Vec<f64>) {
        let r = self.residual(&self.history[center].measured);
        let (_, s) = self.target_y();
        let mut a = Vec::new();
        let mut b = Vec::new();
        let nu_row = self.nu_targeted() && self.history[center].measured.poisson_ratio.is_some();
        if reduced {
            // ln UCS - ln E in units of the UCS tolerance
            a.push(
                (0..4)
                    .map(|j| (self.jac[RU][j] - self.jac[RE][j]) / s[RU])
                    .collect(),
            );
            b.push(r[RU] - r[RE] * s[RE] / s[RU]);
        } else {
            for i in [RE, RU] {
                a.push((0..4).map(|j| self.jac[i][j] / s[i]).collect());
                b.push(r[i]);
            }
        }
        if nu_row {
            a.push((0..4).map(|j| self.jac[RNU][j] / s[RNU]).collect());
            b.push(r[RNU]);
        }
        (a, b)
    }

    /// Free ratio columns (k_n excluded).
    fn ratio_cols(&self) -> Vec<usize> {
        [Free::KtRatio, Free::DcritRatio, Free::Mu]
            .into_iter()
            .filter(|f| self.is_free(*f))
            .map(|f| f.index())
            .collect()
    }

    /// A constrained Newton step on the ratio parameters from `center`.
    /// Returns the step, the rows' predicted residual and the bound-stopped columns.
    fn ratio_step(&self, center: usize, reduced: bool) -> StepPlan {
        let (a, r) = self.rows(center, reduced);
        let zc = self.z_of(&self.history[center].point.x);
        let mut lo = [0.0; 4];
        let mut hi = [0.0; 4];
        for j in 0..4 {
            lo[j] = -zc[j];
            hi[j] = 1.0 - zc[j];
        }
        let cols = self.ratio_cols();
        let (mut dz, stopped) = box_lsq(&a, &r, &cols, &lo, &hi);
        let pred: Vec<f64> = (0..r.len())
            .map(|i| r[i] - (0..4).map(|j| a[i][j] * dz[j]).sum::<f64>())
            .collect();
        let big = dz.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if big > TRUST {
            for v in dz.iter_mut() {
                *v *= TRUST / big;
            }
        }
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        StepPlan {
            dz,
            now: norm(&r),
            after: norm(&pred),
            worst_after: pred.iter().fold(0.0f64, |m, v| m.max(v.abs())),
            stopped,
            moved: big,
        }
    }

    /// A step is worth taking if the linear model says it reaches the tolerance or
    /// gains at least 5 % of the residual.
    fn worth(plan: &StepPlan) -> bool {
        plan.moved > 1e-3 && (plan.worst_after <= 0.8 || plan.after < 0.95 * plan.now)
    }

    /// The next unprobed free ratio parameter and the probe point from `center`.
    fn probe(&mut self, center: usize, reduced: bool) -> Option<[f64; 4]> {
        let zc = self.z_of(&self.history[center].point.x);
        let (a, r) = self.rows(center, reduced);
        // most promising first: by the prior's predicted gain
        let mut cands: Vec<(usize, f64)> = self
            .ratio_cols()
            .into_iter()
            .filter(|&j| !self.probed[j])
            .map(|j| {
                let g: f64 = (0..r.len()).map(|i| a[i][j] * r[i]).sum();
                (j, g)
            })
            .collect();
        cands.sort_by(|p, q| q.1.abs().total_cmp(&p.1.abs()));
        let (j, g) = *cands.first()?;
        // toward the prior's helpful direction if there is room, else inward
        let mut dir = if g >= 0.0 { 1.0 } else { -1.0 };
        let room = |d: f64| if d > 0.0 { 1.0 - zc[j] } else { zc[j] };
        if room(dir) < 0.5 * PROBE {
            dir = -dir;
        }
        let mut dz = [0.0; 4];
        dz[j] = dir * PROBE.min(room(dir));
        self.probed[j] = true;
        Some(dz)
    }

    fn describe_stop(&self, center: usize, stopped: &[(usize, bool)], reduced: bool) -> String {
        let c = &self.history[center];
        let m = &c.measured;
        let t = &self.spec.targets;
        let mut parts = Vec::new();
        let e = &c.error;
        let tol = self.spec.tolerance;
        if reduced || e.ucs.abs() > tol.relative || e.youngs_modulus.abs() > tol.relative {
            parts.push(format!(
                "UCS/E = {:.3e} at the closest point against the target {:.3e}",
                m.ucs_pa.0 / m.youngs_modulus_pa.0,
                t.ucs_pa / t.youngs_modulus_pa
            ));
        }
        if let (Some(d), Some(nu)) = (e.poisson_ratio, m.poisson_ratio) {
            if d.abs() > tol.poisson_abs {
                parts.push(format!(
                    "nu = {:.3} against the target {:.3}",
                    nu.0,
                    t.poisson_ratio.unwrap_or(f64::NAN)
                ));
            }
        }
        let mut why: Vec<String> = stopped
            .iter()
            .map(|&(j, upper)| {
                let f = ALL_FREE[j];
                let (lo, hi) = self.spec.bounds[j];
                if upper {
                    format!("{} at its upper bound {hi}", f.name())
                } else {
                    format!("{} at its lower bound {lo}", f.name())
                }
            })
            .collect();
        // a parameter that sits at a bound stops the step too, even if the
        // active set did not have to fix it
        let z = self.z_of(&c.point.x);
        for j in self.ratio_cols() {
            if stopped.iter().any(|s| s.0 == j) {
                continue;
            }
            let f = ALL_FREE[j];
            let (lo, hi) = self.spec.bounds[j];
            if z[j] <= 1e-9 {
                why.push(format!("{} at its lower bound {lo}", f.name()));
            } else if z[j] >= 1.0 - 1e-9 {
                why.push(format!("{} at its upper bound {hi}", f.name()));
            }
        }
        let mut s = parts.join("; ");
        if why.is_empty() {
            s.push_str("; no free parameter moves it further (all probed)");
        } else {
            s.push_str(&format!("; stopped by {}", why.join(", ")));
        }
        let free: Vec<&str> = self
            .ratio_cols()
            .iter()
            .map(|&j| ALL_FREE[j].name())
            .collect();
        if free.is_empty() {
            s.push_str("; no ratio parameter is free (--free)");
        }
        if let Some(sw) = m.initial_stress_pa {
            if t.ucs_pa <= sw {
                s.push_str(&format!(
                    "; the target UCS is below the sample's initial self-weight stress {:.3e} Pa, which no bond can undercut",
                    sw
                ));
            }
        }
        s
    }

    /// The next point, or the end of the calibration.
    pub fn advance(&mut self) -> Next {
        if let Some(o) = &self.done {
            return Next::Done(o.clone());
        }
        if let Some(p) = &self.pending {
            return Next::Evaluate(Box::new(p.clone()));
        }
        let r = self.spec.realizations as usize;
        if self.history.is_empty() {
            let mut x = [0.0; 4];
            for f in ALL_FREE {
                let (lo, hi) = self.spec.bounds[f.index()];
                x[f.index()] = f.get(&self.spec.base).clamp(lo, hi);
            }
            return self.propose(Phase::Start, x, None);
        }
        let last = self.history.len() - 1;
        if self.history[last].error.score <= 1.0 {
            return self.finish(
                Status::Calibrated,
                "every target within its tolerance".into(),
            );
        }
        let budget_left = self.spec.budget.saturating_sub(self.simulations());
        if budget_left < r {
            return self.finish(
                Status::NotConverged,
                format!(
                    "budget of {} simulations spent before the tolerance was met (raise --budget; a rerun continues)",
                    self.spec.budget
                ),
            );
        }
        // the best point at the latest k_n is the centre of the local model: best in
        // every target, or, while k_n still has to move, best in the k_n-free ones
        let k = self.history[last].point.x[0];
        let at_k: Vec<usize> = (0..self.history.len())
            .filter(|&i| self.history[i].point.x[0] == k)
            .collect();
        let by = |score: &dyn Fn(usize) -> f64| -> usize {
            *at_k
                .iter()
                .min_by(|&&a, &&b| score(a).total_cmp(&score(b)))
                .expect("the latest point is at k")
        };
        let full = by(&|i| self.history[i].error.score);
        let k_movable = self.is_free(Free::Kn) && self.k_blocked.is_none();
        let e_res = |i: usize| self.residual(&self.history[i].measured)[RE].abs();
        let scaling = k_movable && e_res(full) > E_SCALE;
        let center = if scaling || self.reduced_blocked.is_some() {
            by(&|i| self.reduced_score(i))
        } else {
            full
        };
        self.fit_jacobian(center);
        // stall: the last STALL points at this k_n did not improve on its best
        let stalled = at_k.len() > STALL && at_k[at_k.len() - STALL..].iter().all(|&i| i != center);
        if self.reduced_blocked.is_some() {
            // UCS/E or nu is out of reach: E is set by k_n (twice at most: each new
            // k_n re-rolls the realizations' noise), nothing else can improve
            let e_out = self.residual(&self.history[center].measured)[RE].abs() > 1.0;
            if k_movable && e_out && self.scales_after_block < 2 {
                self.scales_after_block += 1;
                let plan = self.ratio_step(center, true);
                return self.scale_step(center, plan, false);
            }
            let why = self.stop_reason(center, &[], false);
            return self.finish(Status::CannotReach, why);
        }
        if scaling {
            // get the k_n-free targets right at this k_n, then scale k_n from E
            let plan = self.ratio_step(center, true);
            if self.reduced_score(center) > SCALE_READY && !stalled {
                if Self::worth(&plan) {
                    return self.step(center, Phase::Search, plan.dz);
                }
                if let Some(dz) = self.probe(center, true) {
                    return self.step(center, Phase::Probe, dz);
                }
                if plan.worst_after > 1.0 {
                    self.reduced_blocked = Some(self.describe_stop(center, &plan.stopped, true));
                }
            }
            let use_plan = self.reduced_blocked.is_none() && Self::worth(&plan);
            return self.scale_step(center, plan, use_plan);
        }
        // E is close (or k_n cannot move): tune every target at this k_n, same packings
        let plan = self.ratio_step(center, false);
        let e_out = self.residual(&self.history[center].measured)[RE].abs() > 1.0;
        if k_movable && e_out && (plan.worst_after > 0.8 || stalled) {
            // the ratios cannot fix E here: scale k_n after all
            let plan = self.ratio_step(center, true);
            let use_plan = Self::worth(&plan);
            return self.scale_step(center, plan, use_plan);
        }
        if !stalled && Self::worth(&plan) {
            return self.step(center, Phase::Tune, plan.dz);
        }
        if !stalled {
            if let Some(dz) = self.probe(center, false) {
                return self.step(center, Phase::Probe, dz);
            }
        }
        if stalled || plan.worst_after <= 1.0 {
            return self.finish(
                Status::NotConverged,
                format!(
                    "steps at k_n = {k:.4e} N/m no longer improve on the best point: the realization noise \
                     (standard errors in calibration.json) is about the size of the tolerance; \
                     raise --realizations or --tolerance"
                ),
            );
        }
        let why = self.stop_reason(center, &plan.stopped, false);
        self.finish(Status::CannotReach, why)
    }

    /// Everything that stops the calibration, for a CannotReach.
    fn stop_reason(&self, center: usize, stopped: &[(usize, bool)], reduced: bool) -> String {
        let mut parts = Vec::new();
        if let Some(r) = &self.reduced_blocked {
            parts.push(r.clone());
        } else {
            parts.push(self.describe_stop(center, stopped, reduced));
        }
        if let Some(k) = &self.k_blocked {
            parts.push(k.clone());
        }
        parts.join("; ")
    }

    /// Proposes `center + dz`.
    fn step(&mut self, center: usize, phase: Phase, dz: [f64; 4]) -> Next {
        self.mark_probed(&dz);
        let pred = self.predict(center, &dz);
        let x = self.moved(center, &dz);
        self.propose(phase, x, Some(pred))
    }

    /// The largest k_n-free residual (UCS/E and nu) of a point, in tolerances.
    fn reduced_score(&self, i: usize) -> f64 {
        let (_, b) = self.rows(i, true);
        let s = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if s.is_nan() {
            f64::INFINITY
        } else {
            s
        }
    }

    #[allow(clippy::needless_range_loop)]
    fn mark_probed(&mut self, dz: &[f64; 4]) {
        for j in 0..4 {
            if dz[j].abs() >= 0.05 {
                self.probed[j] = true;
            }
        }
    }

    /// d ln E / d ln k_n as the latest k_n step measured it (1 before any), kept in
    /// [0.25, 2]: the exact scaling is only approximate once gravity and the fixed
    /// seating pressure matter (docs/calibration.md).
    pub fn k_slope(&self) -> f64 {
        // each k_n step was predicted with the slope known before it: correct it
        // by what that step missed, in order
        let mut slope = 1.0;
        for (i, h) in self.history.iter().enumerate() {
            if h.point.phase != Phase::Scale {
                continue;
            }
            let Some(pred) = h.point.predicted else {
                continue;
            };
            let Some(prev) = self.history[..i]
                .iter()
                .rev()
                .find(|p| p.point.x[0] != h.point.x[0])
            else {
                continue;
            };
            let dlnk = (h.point.x[0] / prev.point.x[0]).ln();
            if dlnk.abs() < 1e-6 {
                continue;
            }
            // the miss holds the re-rolled realization noise too (about 5 % on a
            // mean of five): weigh the secant against the prior slope 1 (sd 0.3)
            // by its own uncertainty, 0.05 / |d ln k|
            // (and its own standard error: one outlying realization must not
            // teach a slope)
            let miss = (h.measured.youngs_modulus_pa.0 / pred.youngs_modulus_pa).ln();
            let se = h.measured.youngs_modulus_pa.1 / h.measured.youngs_modulus_pa.0;
            let noise = K_NOISE.hypot(2.0 * se);
            let w = K_SLOPE_SD.powi(2) / (K_SLOPE_SD.powi(2) + (noise / dlnk).powi(2));
            slope = (slope + w * miss / dlnk).clamp(0.25, 2.0);
        }
        slope
    }

    /// Sets k_n from E by the scaling E ~ k_n (with the ratio step of `plan` if
    /// `use_plan`).
    fn scale_step(&mut self, center: usize, plan: StepPlan, use_plan: bool) -> Next {
        let c = &self.history[center];
        let (ty, _) = self.target_y();
        let y = Self::y_of(&c.measured);
        let mut dz = if use_plan { plan.dz } else { [0.0; 4] };
        dz[0] = 0.0;
        // E's change from the ratio step, then k_n for the rest: d ln E / d ln k = 1
        // at first, then the slope the previous k_n step showed (secant)
        let de_ratio: f64 = (1..4).map(|j| self.jac[RE][j] * dz[j]).sum();
        let dlnk = (ty[RE] - y[RE].unwrap_or(ty[RE]) - de_ratio) / self.k_slope();
        let zc = self.z_of(&c.point.x);
        let want = zc[0] + dlnk / self.width(0);
        dz[0] = want.clamp(0.0, 1.0) - zc[0];
        if self.scales >= MAX_SCALES {
            if self.reduced_blocked.is_some() || self.k_blocked.is_some() {
                let why = self.stop_reason(center, &[], false);
                return self.finish(Status::CannotReach, why);
            }
            return self.finish(
                Status::NotConverged,
                format!(
                    "{MAX_SCALES} k_n steps without meeting the tolerance: E does not scale with k_n \
                     closely enough at these settings (see the history in calibration.json)"
                ),
            );
        }
        if dz[0].abs() < 1e-9 {
            // k_n sits on the bound the scaling points beyond: from here on only the
            // ratio parameters move
            let (lo, hi) = self.spec.bounds[0];
            let bound = if want > 1.0 {
                format!("k_n at its upper bound {hi:e} N/m")
            } else {
                format!("k_n at its lower bound {lo:e} N/m")
            };
            self.k_blocked = Some(format!(
                "E = {:.4e} Pa needs k_n {:.4e} N/m; stopped by {bound}",
                c.measured.youngs_modulus_pa.0,
                c.point.x[0] * dlnk.exp()
            ));
            self.reduced_blocked = None;
            return self.advance();
        }
        self.scales += 1;
        self.step(center, Phase::Scale, dz)
    }
}

struct StepPlan {
    dz: [f64; 4],
    now: f64,
    after: f64,
    worst_after: f64,
    stopped: Vec<(usize, bool)>,
    moved: f64,
}

fn add(a: &[f64; 4], b: &[f64; 4]) -> [f64; 4] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3]]
}

/// The realizations of a point as study cases, with a stable id from the point's
/// fingerprint: `p<fingerprint of the configuration of realization 0>-r<r>`.
/// Realization r uses seed `base seed + r`, as in a study.
pub fn point_cases(params: &Params, realizations: u32, index: usize) -> Vec<crate::study::Case> {
    let fp = crate::study::fingerprint(params);
    (0..realizations)
        .map(|r| {
            let mut p = params.clone();
            p.sample.seed = params.sample.seed + r as u64;
            crate::study::Case {
                index: index * realizations as usize + r as usize,
                combination: index,
                realization: r,
                id: format!("p{fp}-r{r}"),
                values: Vec::new(),
                params: p,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic model of the sample's response with the structure of the real
    /// one (E and UCS nearly proportional to k_n, UCS roughly to d_crit, nu from
    /// k_t/k_n) plus realization noise: a part fixed per k_n (the packings) and a
    /// smaller part per point.
    struct Synthetic {
        /// Relative noise of a point's mean E and UCS; absolute noise of nu.
        noise: f64,
        /// Extra noise of E that comes with the packings (fixed per k_n).
        packing_e: f64,
        /// Deviation from exact k_n scaling: E ~ k^(1 + dev), UCS ~ k^(1 - dev).
        dev: f64,
        /// A departure of both: E ~ k^(1 + dev + common), UCS ~ k^(1 - dev + common).
        common: f64,
    }

    /// The plainest response: exact k_n scaling, 0.5 % noise, no packing noise.
    const EXACT: Synthetic = Synthetic {
        noise: 0.005,
        packing_e: 0.0,
        dev: 0.0,
        common: 0.0,
    };

    fn hash_unit(mut h: u64) -> f64 {
        // splitmix64 -> [-1, 1)
        h = h.wrapping_add(0x9e3779b97f4a7c15);
        h = (h ^ (h >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
        h = (h ^ (h >> 27)).wrapping_mul(0x94d049bb133111eb);
        h ^= h >> 31;
        (h >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    impl Synthetic {
        fn truth(&self, x: &[f64; 4]) -> (f64, f64, f64) {
            let (k, kt, dc, mu) = (x[0], x[1], x[2], x[3]);
            let s = k / 128e9;
            let e = 125e9
                * s.powf(1.0 + self.dev + self.common)
                * (2.0 * (1.0 + kt) / (3.0 + kt))
                * (1.0 + 0.1 * (dc / 0.01).ln());
            let u = 964e6
                * s.powf(1.0 - self.dev + self.common)
                * (dc / 0.01).powf(0.8)
                * (0.6 + 0.4 * kt)
                * (1.0 + 0.6 * mu * mu);
            let nu = 0.8 * (1.0 - kt) / (3.0 + kt) + 0.02 * mu;
            (e, u, nu)
        }

        fn measure(&self, x: &[f64; 4]) -> Measurement {
            let (e, u, nu) = self.truth(x);
            let kbits = x[0].to_bits();
            let pbits = x.iter().fold(kbits, |h, v| h.rotate_left(17) ^ v.to_bits());
            let pack = |salt: u64| hash_unit(kbits ^ salt);
            let pt = |salt: u64| hash_unit(pbits ^ salt);
            let n = self.noise;
            Measurement {
                youngs_modulus_pa: (
                    e * (1.0 + n * (0.8 * pack(1) + 0.2 * pt(2)) + self.packing_e * pack(7)),
                    e * (n + self.packing_e),
                ),
                ucs_pa: (u * (1.0 + n * (0.8 * pack(3) + 0.3 * pt(4))), u * n),
                poisson_ratio: Some((nu + 0.5 * n * (pack(5) + pt(6)), 0.5 * n)),
                initial_stress_pa: Some(25e6),
                n: 5,
            }
        }
    }

    fn spec(targets: Targets, free: &[Free]) -> Spec {
        let base = Params::default();
        Spec {
            bounds: default_bounds(&base, &targets),
            base,
            targets,
            tolerance: Tolerance::default(),
            free: free.to_vec(),
            realizations: 5,
            budget: 200,
        }
    }

    fn run(spec: Spec, model: &Synthetic) -> (Outcome, Calibrator) {
        let mut c = Calibrator::new(spec).unwrap();
        loop {
            match c.advance() {
                Next::Evaluate(p) => {
                    // the configuration carries the point
                    for f in ALL_FREE {
                        assert_eq!(f.get(&p.params), p.x[f.index()]);
                    }
                    let m = model.measure(&p.x);
                    c.observe(m);
                }
                Next::Done(o) => return (o, c),
            }
        }
    }

    const ALL: [Free; 4] = ALL_FREE;

    fn show(c: &Calibrator) -> String {
        c.history()
            .iter()
            .map(|h| {
                format!(
                    "{:?} x={:?} E={:.3e} U={:.3e} nu={:?} err={:?}\n",
                    h.point.phase,
                    h.point.x,
                    h.measured.youngs_modulus_pa.0,
                    h.measured.ucs_pa.0,
                    h.measured.poisson_ratio.map(|p| p.0),
                    h.error
                )
            })
            .collect()
    }

    #[test]
    fn reachable_targets_are_met_in_few_simulations() {
        let model = Synthetic {
            noise: 0.01,
            packing_e: 0.0,
            dev: 0.02,
            common: 0.0,
        };
        let mut sims = Vec::new();
        // targets produced by the model itself at points spread over the bounds
        for i in 0..24 {
            let u = |s: u64| 0.5 * (hash_unit(i * 31 + s) + 1.0);
            let x = [
                20e9 * (10f64).powf(u(1)),
                0.1 * 10f64.powf(u(2) * 0.9 + 0.05),
                0.01 * 7f64.powf(u(3) * 0.9 + 0.05),
                0.5 * u(4),
            ];
            let (e, uc, nu) = model.truth(&x);
            let with_nu = i % 2 == 0;
            let targets = Targets {
                youngs_modulus_pa: e,
                ucs_pa: uc,
                poisson_ratio: with_nu.then_some(nu),
            };
            let (o, c) = run(spec(targets, &ALL), &model);
            assert_eq!(o.status, Status::Calibrated, "target {i}: {}", o.reason);
            let best = &c.history()[o.best];
            assert!(best.error.score <= 1.0);
            // the noise-free response there is close too (noise is 1 %, tolerance 3 %)
            let (te, tu, tnu) = model.truth(&best.point.x);
            assert!((te / e - 1.0).abs() < 0.06, "{i}: E {te} vs {e}");
            assert!((tu / uc - 1.0).abs() < 0.06, "{i}: UCS {tu} vs {uc}");
            if with_nu {
                assert!((tnu - nu).abs() < 0.04);
            }
            // bounds are respected
            for f in ALL_FREE {
                let (lo, hi) = c.spec().bounds[f.index()];
                for h in c.history() {
                    assert!(h.point.x[f.index()] >= lo && h.point.x[f.index()] <= hi);
                }
            }
            sims.push(c.simulations());
        }
        sims.sort();
        if std::env::var("CAL_DEBUG").is_ok() {
            eprintln!("simulations: {sims:?}");
        }
        let median = sims[sims.len() / 2];
        assert!(median <= 40, "median {median} simulations: {sims:?}");
        assert!(*sims.last().unwrap() <= 80, "{sims:?}");
    }

    #[test]
    fn noise_of_the_measured_size_is_met_or_reported_within_the_budget() {
        // the default sample: a mean of five has standard errors of about 3.5 % on
        // E and 1 % on UCS, and a new k_n re-rolls them (docs/calibration.md)
        let model = Synthetic {
            noise: 0.01,
            packing_e: 0.04,
            dev: 0.02,
            common: 0.0,
        };
        let mut calibrated = 0;
        let mut sims = Vec::new();
        for i in 0..24 {
            let u = |s: u64| 0.5 * (hash_unit(i * 17 + s) + 1.0);
            let x = [
                20e9 * (10f64).powf(u(1)),
                0.1 * 10f64.powf(u(2) * 0.9 + 0.05),
                0.01 * 7f64.powf(u(3) * 0.9 + 0.05),
                0.5 * u(4),
            ];
            let (e, uc, nu) = model.truth(&x);
            let targets = Targets {
                youngs_modulus_pa: e,
                ucs_pa: uc,
                poisson_ratio: (i % 2 == 0).then_some(nu),
            };
            let mut s = spec(targets, &ALL);
            s.budget = 60;
            let (o, c) = run(s, &model);
            assert!(c.simulations() <= 60);
            let best = &c.history()[o.best];
            match o.status {
                Status::Calibrated => {
                    calibrated += 1;
                    assert!(best.error.score <= 1.0);
                }
                Status::NotConverged => assert!(best.error.score > 1.0),
                Status::CannotReach => {
                    panic!("target {i} is reachable: {}\n{}", o.reason, show(&c))
                }
            }
            sims.push(c.simulations());
        }
        sims.sort();
        if std::env::var("CAL_DEBUG").is_ok() {
            eprintln!("calibrated {calibrated} of 24; simulations {sims:?}");
        }
        assert!(calibrated >= 20, "{calibrated} of 24 calibrated: {sims:?}");
        assert!(sims[sims.len() / 2] <= 60);
    }

    #[test]
    fn a_stiffness_exponent_far_from_one_is_learned_from_the_first_step() {
        // the default sample between k_n = 128e9 and 101e9 N/m: E ~ k_n^0.53
        let model = Synthetic {
            noise: 0.005,
            packing_e: 0.0,
            dev: 0.0,
            common: -0.47,
        };
        let targets = Targets {
            youngs_modulus_pa: 30e9,
            ucs_pa: 300e6,
            poisson_ratio: None,
        };
        let (o, c) = run(spec(targets, &ALL), &model);
        assert_eq!(o.status, Status::Calibrated, "{}\n{}", o.reason, show(&c));
        let scales = c
            .history()
            .iter()
            .filter(|h| h.point.phase == Phase::Scale)
            .count();
        assert!(scales <= 3, "{}", show(&c));
        // a long first step: its secant dominates the prior
        assert!((c.k_slope() - 0.53).abs() < 0.15, "{}", c.k_slope());
    }

    #[test]
    fn few_distinct_stiffnesses_are_used() {
        let model = EXACT;
        let targets = Targets {
            youngs_modulus_pa: 69e9,
            ucs_pa: 500e6,
            poisson_ratio: None,
        };
        let (o, c) = run(spec(targets, &ALL), &model);
        assert_eq!(o.status, Status::Calibrated, "{}", o.reason);
        let mut ks: Vec<u64> = c.history().iter().map(|h| h.point.x[0].to_bits()).collect();
        ks.dedup();
        assert!(ks.len() <= 3, "{} stiffnesses", ks.len());
        // with exact scaling, one k_n step sets E
        assert!(
            c.history()
                .iter()
                .filter(|h| h.point.phase == Phase::Scale)
                .count()
                <= 2
        );
    }

    #[test]
    fn fixed_stiffness_is_calibrated_through_the_ratios() {
        let model = EXACT;
        let x = [128e9, 0.4, 0.02, 0.2];
        let (e, u, _) = model.truth(&x);
        let targets = Targets {
            youngs_modulus_pa: e,
            ucs_pa: u,
            poisson_ratio: None,
        };
        let (o, c) = run(
            spec(targets, &[Free::KtRatio, Free::DcritRatio, Free::Mu]),
            &model,
        );
        assert_eq!(o.status, Status::Calibrated, "{}", o.reason);
        assert!(c.history().iter().all(|h| h.point.x[0] == 128e9));
    }

    #[test]
    fn a_poisson_ratio_out_of_reach_is_reported_with_its_bound() {
        let model = EXACT;
        // the model's largest nu (k_t/k_n = 0.1, mu = 0.5) is 0.8 * 0.9 / 3.1 + 0.01 = 0.242
        let targets = Targets {
            youngs_modulus_pa: 60e9,
            ucs_pa: 300e6,
            poisson_ratio: Some(0.4),
        };
        let (o, c) = run(spec(targets, &ALL), &model);
        assert_eq!(o.status, Status::CannotReach, "{}", o.reason);
        assert!(
            o.reason.contains("kt_ratio at its lower bound 0.1"),
            "{}",
            o.reason
        );
        let best = &c.history()[o.best];
        assert!(best.error.score > 1.0);
        assert!((best.point.x[1] - 0.1).abs() < 1e-12, "{}", show(&c));
        // E is still matched at the closest point: k_n was scaled
        assert!(best.error.youngs_modulus.abs() < 0.03, "{:?}", best.error);
        assert!(c.simulations() <= 60, "{}", c.simulations());
    }

    #[test]
    fn a_strength_ratio_below_the_bond_length_range_is_reported() {
        let model = EXACT;
        // UCS/E at d_crit = 0.01 a_max is about 7.7e-3 at best 5e-3 (low k_t, mu 0);
        // a granite's 2.9e-3 needs a shorter bond than the paper's range allows
        let targets = Targets {
            youngs_modulus_pa: 69e9,
            ucs_pa: 200e6,
            poisson_ratio: None,
        };
        let (o, c) = run(spec(targets, &ALL), &model);
        assert_eq!(o.status, Status::CannotReach, "{}", o.reason);
        assert!(
            o.reason.contains("dcrit_ratio at its lower bound 0.01"),
            "{}",
            o.reason
        );
        assert!(o.reason.contains("UCS/E"), "{}", o.reason);
        // every free ratio parameter was tried before giving up
        let phases: Vec<Phase> = c.history().iter().map(|h| h.point.phase).collect();
        assert!(phases.contains(&Phase::Probe) || phases.contains(&Phase::Search));
        let best = &c.history()[o.best];
        assert!(best.error.youngs_modulus.abs() < 0.03, "{}", show(&c));
        assert!(best.error.ucs > 0.03);
        // wider bounds make it reachable
        let mut s = spec(targets, &ALL);
        s.bounds[Free::DcritRatio.index()].0 = 0.001;
        let (o, _) = run(s, &model);
        assert_eq!(o.status, Status::Calibrated, "{}", o.reason);
    }

    #[test]
    fn a_modulus_beyond_the_stiffness_bounds_is_reported() {
        let model = EXACT;
        // at k_n >= 100e9 the model's E is at least 125e9 * 100/128 * 0.71 = 69e9
        let targets = Targets {
            youngs_modulus_pa: 20e9,
            ucs_pa: 150e6,
            poisson_ratio: None,
        };
        let mut s = spec(targets, &ALL);
        s.bounds[0] = (100e9, 200e9);
        let (o, c) = run(s, &model);
        assert_eq!(o.status, Status::CannotReach, "{}\n{}", o.reason, show(&c));
        assert!(o.reason.contains("k_n at its lower bound"), "{}", o.reason);
    }

    #[test]
    fn the_budget_is_never_exceeded() {
        let model = Synthetic {
            noise: 0.01,
            packing_e: 0.0,
            dev: 0.05,
            common: 0.0,
        };
        let targets = Targets {
            youngs_modulus_pa: 30e9,
            ucs_pa: 300e6,
            poisson_ratio: Some(0.15),
        };
        for budget in [5, 12, 20] {
            let mut s = spec(targets, &ALL);
            s.budget = budget;
            let (o, c) = run(s, &model);
            assert!(c.simulations() <= budget);
            if o.status != Status::Calibrated {
                assert!(c.simulations() + 5 > budget || o.status == Status::CannotReach);
            }
        }
    }

    #[test]
    fn same_measurements_give_the_same_proposals() {
        let model = Synthetic {
            noise: 0.01,
            packing_e: 0.0,
            dev: 0.03,
            common: 0.0,
        };
        let targets = Targets {
            youngs_modulus_pa: 40e9,
            ucs_pa: 250e6,
            poisson_ratio: Some(0.1),
        };
        let (_, a) = run(spec(targets, &ALL), &model);
        let (_, b) = run(spec(targets, &ALL), &model);
        assert_eq!(a.history(), b.history());
    }

    #[test]
    fn bad_targets_and_bounds_name_the_field() {
        let t = Targets {
            youngs_modulus_pa: 69e9,
            ucs_pa: 200e6,
            poisson_ratio: None,
        };
        let err = |s: Spec| Calibrator::new(s).unwrap_err().to_string();
        for (v, shown) in [(-1e9, "-1000000000"), (0.0, "0"), (f64::NAN, "NaN")] {
            let mut s = spec(t, &ALL);
            s.targets.youngs_modulus_pa = v;
            let e = err(s);
            assert!(
                e.contains(&format!("--target-e = {shown}")) && e.contains("> 0"),
                "{e}"
            );
            let mut s = spec(t, &ALL);
            s.targets.ucs_pa = v;
            assert!(err(s).contains("--target-ucs"));
        }
        let mut s = spec(t, &ALL);
        s.targets.poisson_ratio = Some(1.5);
        assert!(err(s).contains("--target-nu = 1.5"));
        let mut s = spec(t, &ALL);
        s.bounds[2] = (0.05, 0.01);
        let e = err(s);
        assert!(
            e.contains("bounds.dcrit_ratio = [0.05, 0.01]") && e.contains("lo < hi"),
            "{e}"
        );
        let mut s = spec(t, &ALL);
        s.bounds[1] = (0.1, 20.0);
        let e = err(s);
        assert!(
            e.contains("bounds.kt_ratio") && e.contains("(0, 10]"),
            "{e}"
        );
        let mut s = spec(t, &ALL);
        s.bounds[3] = (-0.1, 0.5);
        assert!(err(s).contains("bounds.mu"));
        let mut s = spec(t, &ALL);
        s.tolerance.relative = 0.0;
        assert!(err(s).contains("--tolerance = 0"));
        let mut s = spec(t, &ALL);
        s.budget = 3;
        assert!(err(s).contains("--budget = 3"));
        let e = parse_free_list("k_n,dcrit").unwrap_err().to_string();
        assert!(
            e.contains("--free = \"dcrit\"") && e.contains("kt_ratio"),
            "{e}"
        );
        assert_eq!(
            parse_free_list("mu, k_n,contact.dcrit_ratio").unwrap(),
            vec![Free::Mu, Free::Kn, Free::DcritRatio]
        );
    }

    #[test]
    fn stiffness_moves_both_normal_springs_and_the_platen_in_step() {
        let t = Targets {
            youngs_modulus_pa: 69e9,
            ucs_pa: 200e6,
            poisson_ratio: None,
        };
        let mut s = spec(t, &ALL);
        s.base.contact.kn_tension = 64e9;
        let p = s.params_at(&[32e9, 0.5, 0.02, 0.3]);
        assert_eq!(p.contact.kn_compression, 32e9);
        assert_eq!(p.contact.kn_tension, 16e9);
        // a quarter of the stiffness: dt doubles, so half the velocity keeps the
        // strain per step
        assert!((p.loading.platen_velocity - 0.25).abs() < 1e-15);
        assert!((p.dt_s() / s.base.dt_s() - 2.0).abs() < 1e-12);
        // two decades around the lattice estimate k = E t (3 + r) / (2 sqrt 3 (1 + r))
        let b = default_bounds(&s.base, &t);
        let k = 69e9 * 4.0 / (2.0 * 3f64.sqrt() * 2.0);
        assert!((b[0].0 - k / 10.0).abs() < 1.0 && (b[0].1 - 10.0 * k).abs() < 1e3);
        let cases = point_cases(&p, 3, 7);
        assert_eq!(cases.len(), 3);
        assert_eq!(cases[2].params.sample.seed, p.sample.seed + 2);
        assert!(cases[0].id.ends_with("-r0") && cases[0].id.starts_with('p'));
        assert_eq!(cases[0].id[..17], cases[1].id[..17]);
        assert_ne!(point_cases(&s.base, 1, 0)[0].id, cases[0].id);
    }
}
