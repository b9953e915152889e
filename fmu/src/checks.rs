//! Checks of the hidden internal slots an FMU state brings when it is restored, for the
//! units' `Model::check_state` (the generic layer checks the table rows, the time and the
//! flags). Each error names the slot group and why its value cannot be one the unit stored.
//! The layouts are those of the rotpen_core blocks' `save`/`to_slots`.

use rotpen_core::control::{Estimator, ReferenceGenerator};
use rotpen_core::rng::Rng;

pub fn finite(what: &str, s: &[f64]) -> Result<(), String> {
    match s.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(format!("{what}[{i}] = {} is not finite", s[i])),
        None => Ok(()),
    }
}

/// Finite and >= 0 (a duration).
pub fn non_negative(what: &str, x: f64) -> Result<(), String> {
    if x.is_finite() && x >= 0.0 {
        Ok(())
    } else {
        Err(format!("{what} = {x} is not finite and >= 0"))
    }
}

/// A Boolean kept as 0 or 1.
pub fn flag(what: &str, x: f64) -> Result<(), String> {
    if x == 0.0 || x == 1.0 {
        Ok(())
    } else {
        Err(format!("{what} = {x} is not 0 or 1"))
    }
}

/// A whole number in 0..=max.
pub fn count(what: &str, x: f64, max: f64) -> Result<(), String> {
    if x.is_finite() && x >= 0.0 && x <= max && x.fract() == 0.0 {
        Ok(())
    } else {
        Err(format!("{what} = {x} is not a whole number in 0..={max}"))
    }
}

/// Halves of u64 words (`Values::set_internal_u64`, `Rng::to_slots`): whole numbers below 2^32.
pub fn half_words(what: &str, s: &[f64]) -> Result<(), String> {
    for (i, &x) in s.iter().enumerate() {
        count(&format!("{what}[{i}]"), x, f64::from(u32::MAX))?;
    }
    Ok(())
}

/// `Rng::to_slots`: four state words as halves (not all zero: xoshiro would stay at zero).
pub fn rng(what: &str, s: &[f64]) -> Result<(), String> {
    if s.len() != Rng::SLOTS {
        return Err(format!(
            "{what}: {} slots, expected {}",
            s.len(),
            Rng::SLOTS
        ));
    }
    half_words(what, s)?;
    if s.iter().all(|&x| x == 0.0) {
        return Err(format!(
            "{what}: the generator state is all zero (it would never leave it)"
        ));
    }
    Ok(())
}

/// `Estimator::save`: estimate (4), held-sample flag, held y (2) and u, then the gain or
/// covariance (16): all finite.
pub fn estimator(what: &str, s: &[f64]) -> Result<(), String> {
    if s.len() != Estimator::SLOTS {
        return Err(format!(
            "{what}: {} slots, expected {}",
            s.len(),
            Estimator::SLOTS
        ));
    }
    finite(what, s)?;
    flag(&format!("{what}[4] (held-sample flag)"), s[4])
}

/// `ReferenceGenerator::save`: [index, held time, filter output, finished, turn offset].
pub fn reference(what: &str, s: &[f64], n_waypoints: usize) -> Result<(), String> {
    if s.len() != ReferenceGenerator::SLOTS {
        return Err(format!(
            "{what}: {} slots, expected {}",
            s.len(),
            ReferenceGenerator::SLOTS
        ));
    }
    finite(what, s)?;
    count(
        &format!("{what}[0] (waypoint index)"),
        s[0],
        n_waypoints.saturating_sub(1) as f64,
    )?;
    non_negative(&format!("{what}[1] (held time)"), s[1])?;
    flag(&format!("{what}[3] (finished)"), s[3])
}

/// `ClosedLoop::save_state` (the slots named in `rotpen_core::sim::closed_loop::slot`): plant state
/// and time, sensor generator, estimator, reference, swing-up mode, tick count, whether the
/// reference runs, estimator warnings.
pub fn closed_loop(s: &[f64], n_waypoints: usize) -> Result<(), String> {
    use rotpen_core::sim::closed_loop::slot;
    if s.len() != slot::COUNT {
        return Err(format!(
            "loop state: {} slots, expected {}",
            s.len(),
            slot::COUNT
        ));
    }
    finite(
        "loop state (plant state and time)",
        &s[slot::PLANT..slot::SENSOR],
    )?;
    rng(
        "loop state (sensor generator)",
        &s[slot::SENSOR..slot::ESTIMATOR],
    )?;
    estimator(
        "loop state (estimator)",
        &s[slot::ESTIMATOR..slot::REFERENCE],
    )?;
    reference(
        "loop state (reference)",
        &s[slot::REFERENCE..slot::MODE],
        n_waypoints,
    )?;
    flag("loop state (swing-up mode)", s[slot::MODE])?;
    count("loop state (ticks)", s[slot::TICKS], 2f64.powi(53))?;
    flag("loop state (reference running)", s[slot::REFERENCE_RUNNING])?;
    count(
        "loop state (estimator warnings)",
        s[slot::WARNINGS],
        2f64.powi(53),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_checks_accept_what_the_blocks_store_and_name_what_they_refuse() {
        let r = Rng::new(7).to_slots();
        rng("g", &r).unwrap();
        let mut bad = r;
        bad[3] = 0.5;
        assert!(rng("g", &bad).unwrap_err().contains("g[3]"));
        bad = r;
        bad[1] = 2f64.powi(32);
        assert!(rng("g", &bad).is_err());
        assert!(rng("g", &[0.0; Rng::SLOTS])
            .unwrap_err()
            .contains("all zero"));
        assert!(rng("g", &r[..7])
            .unwrap_err()
            .contains("7 slots, expected 8"));
        assert!(count("k", -1.0, 10.0).is_err() && count("k", f64::NAN, 10.0).is_err());
        assert!(reference("r", &[3.0, 0.0, 0.0, 0.0, 0.0], 3).is_err());
        reference("r", &[2.0, 0.5, 0.1, 1.0, std::f64::consts::TAU], 3).unwrap();
        assert!(estimator("e", &[f64::INFINITY; Estimator::SLOTS]).is_err());
    }
}
