//! A stateful plant: the model, its state and time, stepped at a control period with the
//! input held over each step (zero-order hold), integrated by RK4 substeps.

use crate::plant::model::{out_of_range, Pendulum, State, ANGLE_MAX, RATE_MAX};
use std::fmt;

/// Why a step was refused; the plant state is unchanged when this is returned.
#[derive(Debug, Clone, PartialEq)]
pub enum StepError {
    /// dt must be finite and > 0.
    BadStep(f64),
    /// The input must be finite.
    BadInput(f64),
    /// The step left the model's valid state range ([`ANGLE_MAX`], [`RATE_MAX`]; NaN
    /// included): it diverged. The state is kept as before the step.
    Diverged,
    /// The RK4 substep h = dt / substeps exceeds the model's stability limit
    /// [`Pendulum::h_max`]: refused rather than silently wrong (use more substeps).
    TooLong { h: f64, h_max: f64 },
}

impl fmt::Display for StepError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadStep(dt) => write!(f, "dt must be finite and > 0, got {dt:?}"),
            Self::BadInput(u) => write!(f, "input voltage must be finite, got {u:?}"),
            Self::Diverged => write!(
                f,
                "the step diverged: the state left the model's valid range \
                 (|angles| <= {ANGLE_MAX:e} rad, |rates| <= {RATE_MAX:e} rad/s)"
            ),
            Self::TooLong { h, h_max } => write!(
                f,
                "dt / substeps = {h:?} s is beyond RK4's stability limit for this model \
                 ({h_max:.3e} s): use at least {} substeps for this dt",
                (h / h_max).ceil()
            ),
        }
    }
}

impl std::error::Error for StepError {}

/// Checks a step size once, so the hot loop need not.
pub fn check_dt(dt: f64) -> Result<(), StepError> {
    if dt.is_finite() && dt > 0.0 {
        Ok(())
    } else {
        Err(StepError::BadStep(dt))
    }
}

/// Checks a step size and its RK4 substep against the model's stability limit.
pub fn check_step(model: &Pendulum, dt: f64, substeps: u32) -> Result<(), StepError> {
    check_dt(dt)?;
    let h = dt / f64::from(substeps.max(1));
    if h <= model.h_max() {
        Ok(())
    } else {
        Err(StepError::TooLong {
            h,
            h_max: model.h_max(),
        })
    }
}

/// The input `u` as `model`'s motor sees it: clamped to [-V_max, V_max] when `saturate`.
#[inline]
pub fn applied(model: &Pendulum, u: f64, saturate: bool) -> f64 {
    if saturate {
        let v = model.params().V_max;
        u.clamp(-v, v)
    } else {
        u
    }
}

/// One checked step of `model` from `x` with `u` held for `dt` (as given: no saturation):
/// what [`Plant::step`] does, for a caller that keeps the state itself (the plant FMU keeps
/// it among its variables) and need not build a `Plant` for every step.
pub fn step_from(
    model: &Pendulum,
    x: &State,
    u: f64,
    dt: f64,
    substeps: u32,
) -> Result<State, StepError> {
    let substeps = substeps.max(1);
    check_step(model, dt, substeps)?;
    if !u.is_finite() {
        return Err(StepError::BadInput(u));
    }
    integrate(model, x, u, dt, substeps)
}

/// RK4 over one step, refusing a result outside the model's valid range (no other checks).
#[inline]
fn integrate(
    model: &Pendulum,
    x: &State,
    u: f64,
    dt: f64,
    substeps: u32,
) -> Result<State, StepError> {
    let next = model.rk4(x, u, dt, substeps);
    if out_of_range(next.as_slice()).is_some() {
        return Err(StepError::Diverged);
    }
    Ok(next)
}

/// RK4 substeps per control step when none are given: the one default of `Plant`, the plant
/// of a closed loop (and its FMU unit) and the environments.
pub const DEFAULT_SUBSTEPS: u32 = 2;

#[derive(Debug, Clone, PartialEq)]
pub struct Plant {
    pub model: Pendulum,
    pub state: State,
    pub t: f64,
    /// RK4 substeps per control step.
    pub substeps: u32,
    /// Clamp the input to [-V_max, V_max] before it reaches the motor (off by default:
    /// the voltage is applied as given).
    pub saturate: bool,
}

impl Plant {
    pub fn new(model: Pendulum, x0: State, substeps: u32) -> Self {
        Self {
            model,
            state: x0,
            t: 0.0,
            substeps: substeps.max(1),
            saturate: false,
        }
    }

    /// The input as the motor sees it (clamped when `saturate`).
    #[inline]
    pub fn applied(&self, u: f64) -> f64 {
        applied(&self.model, u, self.saturate)
    }

    /// Advances one control step; on error nothing changes.
    #[inline]
    pub fn step(&mut self, u: f64, dt: f64) -> Result<&State, StepError> {
        if !u.is_finite() {
            return Err(StepError::BadInput(u)); // before saturation, which would clamp an inf
        }
        self.state = step_from(&self.model, &self.state, self.applied(u), dt, self.substeps)?;
        self.t += dt;
        Ok(&self.state)
    }

    /// `step` for arguments already checked: integrates and rejects a divergence.
    #[inline]
    fn advance(&mut self, u: f64, dt: f64) -> Result<&State, StepError> {
        self.state = integrate(&self.model, &self.state, self.applied(u), dt, self.substeps)?;
        self.t += dt;
        Ok(&self.state)
    }

    /// Steps through `inputs`, writing the state after each step into `out` (4 values a step).
    /// Stops at the first error and returns how many steps were completed.
    pub fn run_into(
        &mut self,
        inputs: &[f64],
        dt: f64,
        out: &mut [f64],
    ) -> Result<usize, (usize, StepError)> {
        check_step(&self.model, dt, self.substeps).map_err(|e| (0, e))?;
        if let Some(i) = inputs.iter().position(|u| !u.is_finite()) {
            return Err((i, StepError::BadInput(inputs[i])));
        }
        // Checked once above, so the loop only integrates and watches for divergence.
        for (i, (&u, row)) in inputs.iter().zip(out.chunks_exact_mut(4)).enumerate() {
            let x = self.advance(u, dt).map_err(|e| (i, e))?;
            row.copy_from_slice(x.as_slice());
        }
        Ok(inputs.len().min(out.len() / 4))
    }

    pub fn reset(&mut self, x0: State) {
        self.state = x0;
        self.t = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_steps_leave_state_untouched() {
        let mut p = Plant::new(Pendulum::paper(), State::new(0.0, 0.1, 0.0, 0.0), 1);
        let before = p.clone();
        assert_eq!(p.step(0.0, 0.0), Err(StepError::BadStep(0.0)));
        assert!(p.step(0.0, -1e-3).is_err());
        assert!(p.step(f64::NAN, 1e-3).is_err());
        assert!(p.step(0.0, f64::INFINITY).is_err());
        assert_eq!(p, before);
        p.step(1.0, 1e-3).unwrap();
        assert!((p.t - 1e-3).abs() < 1e-18);
    }

    #[test]
    fn run_matches_repeated_steps() {
        let mut a = Plant::new(Pendulum::paper(), State::new(0.0, 0.1, 0.0, 0.0), 2);
        let mut b = a.clone();
        let u: Vec<f64> = (0..100).map(|i| (i as f64 * 0.1).sin()).collect();
        let mut out = vec![0.0; 400];
        assert_eq!(a.run_into(&u, 1e-3, &mut out), Ok(100));
        for (i, &ui) in u.iter().enumerate() {
            let x = *b.step(ui, 1e-3).unwrap();
            assert_eq!(&out[4 * i..4 * i + 4], x.as_slice());
        }
    }
}
