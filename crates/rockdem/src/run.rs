//! What a long computation tells its caller, and how it fails.

use crate::engine::Engine;

/// The stage a run is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// Gravity deposition of the loose discs.
    Deposit,
    /// The bonded sample at rest after the side walls are removed.
    Release,
    /// The compression test.
    Load,
}

impl Stage {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Deposit => "deposit",
            Stage::Release => "release",
            Stage::Load => "load",
        }
    }
}

/// A progress report, sent every few hundred steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub stage: Stage,
    /// Steps taken in this stage.
    pub step: u64,
    /// The stage's step cap.
    pub max_steps: u64,
    /// Mean unbalanced / mean contact force.
    pub force_ratio: f64,
    /// Axial strain (loading only).
    pub strain: f64,
    /// Average axial stress, Pa (loading only).
    pub stress_pa: f64,
    /// Fraction of the stage done, in [0, 1], as well as can be judged.
    pub fraction: f64,
}

/// Whether to go on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    Continue,
    /// Stop as soon as possible: the run returns [`RunError::Cancelled`].
    Stop,
}

/// Receives progress reports. The default does nothing.
pub trait Observer {
    /// Called every few hundred steps.
    fn progress(&mut self, _p: &Progress) -> Control {
        Control::Continue
    }

    /// Called at every recorded point of the compression test with the engine in
    /// the state the point describes (breaks of the interval already counted), and
    /// once more with `last = true` at the final point. Writers of snapshots, VTK
    /// files or pictures hook in here; the default does nothing and costs nothing.
    fn record(&mut self, _engine: &Engine, _point: &crate::ucs::CurvePoint, _last: bool) {}
}

/// An observer that ignores everything.
pub struct Silent;
impl Observer for Silent {}

/// Why a run did not produce a result.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    /// A settling stage hit its step cap.
    #[error("{stage} did not settle within {steps} steps: force ratio {force_ratio:.3e} (tolerance {tolerance:.1e}){extra}; raise {cap_key} or the damping ({damping_key})", stage = stage.name())]
    NotSettled {
        stage: Stage,
        steps: u64,
        force_ratio: f64,
        tolerance: f64,
        extra: String,
        cap_key: &'static str,
        damping_key: &'static str,
    },
    /// The numerical state blew up.
    #[error("run went unstable during {stage} at step {step}: {diagnosis}. Hint: {hint}", stage = stage.name())]
    Unstable {
        stage: Stage,
        step: u64,
        diagnosis: String,
        hint: String,
    },
    /// The sample has nothing left to test.
    #[error("{0}")]
    EmptySample(String),
    /// The observer asked to stop.
    #[error("cancelled during {stage} at step {step}", stage = stage.name())]
    Cancelled { stage: Stage, step: u64 },
}

pub use crate::engine::MAX_OVERLAP_RATIO;

/// Turns the engine's fault (if any), or a non-finite state, into a diagnosis naming
/// the step and the likely cause. `stage_start` is the engine step at which the
/// stage began, so the step is reported within the stage.
pub fn check_health(engine: &Engine, stage: Stage, stage_step: u64) -> Result<(), RunError> {
    let hint = "the time step is probably too large for the stiffnesses: lower time.dt_factor \
                (or time.dt), or bring contact.kn_tension, kt_ratio and walls.stiffness_ratio \
                closer to contact.kn_compression; a very fast platen (loading.platen_velocity) \
                has the same effect";
    // the fault step, counted within the stage
    let at = |fault_step: u64| stage_step.saturating_sub(engine.step.saturating_sub(fault_step));
    let fault = engine.fault.or_else(|| {
        engine
            .has_non_finite_state()
            .then_some(crate::engine::Fault {
                step: engine.step,
                kind: crate::engine::FaultKind::NonFinite,
            })
    });
    match fault {
        None => Ok(()),
        Some(f) => Err(RunError::Unstable {
            stage,
            step: at(f.step),
            diagnosis: match f.kind {
                crate::engine::FaultKind::NonFinite => {
                    "positions or velocities became NaN or infinite".to_string()
                }
                crate::engine::FaultKind::Overlap(r) => format!(
                    "two discs overlap by {:.0} % of a radius (limit {:.0} %)",
                    100.0 * r,
                    100.0 * MAX_OVERLAP_RATIO
                ),
            },
            hint: hint.into(),
        }),
    }
}
