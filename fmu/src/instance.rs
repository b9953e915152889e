//! The FMI-independent engine of one instance: values, time, the model cache, the mode of
//! the state machine, value access rules, stepping, Model Exchange access and FMU-state
//! (de)serialization. The FMI 2 and FMI 3 shells only translate C calls into these methods.

use crate::model::{Causality, Model, StepError, Values, VarType, Variability};
use crate::spec::Spec;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interface {
    ModelExchange,
    CoSimulation,
}

/// States of the FMI state machine (FMI2 names in brackets where they differ).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Instantiated,
    Initialization,
    Event,
    ContinuousTime,
    /// Co-Simulation step mode [stepComplete].
    Step,
    /// A step returned Discard [stepFailed].
    StepFailed,
    Terminated,
    /// A panic was caught; only reset/free/get are allowed.
    Error,
}

impl Mode {
    pub const fn bit(self) -> u32 {
        1 << (self as u32)
    }

    fn from_u8(b: u8) -> Option<Self> {
        use Mode::*;
        [
            Instantiated,
            Initialization,
            Event,
            ContinuousTime,
            Step,
            StepFailed,
            Terminated,
            Error,
        ]
        .get(usize::from(b))
        .copied()
    }
}

pub const ANY_MODE: u32 = u32::MAX;

pub struct Instance {
    pub spec: &'static Spec,
    pub interface: Interface,
    pub mode: Mode,
    /// The values right after instantiation (the table's starts, or those of the FMU's
    /// resources: [`crate::spec::START_FILE`]); `reset` returns to them.
    start: Values,
    pub vals: Values,
    pub time: f64,
    model: Option<Box<dyn Model>>,
    /// A fixed parameter changed since `initialize` ran.
    params_dirty: bool,
    /// Inputs or states changed since `evaluate` ran.
    eval_dirty: bool,
    pub next_event: Option<f64>,
    /// Working copy for `do_step` (reused, so a step allocates nothing).
    scratch: Values,
}

const SNAPSHOT_MAGIC: &[u8; 8] = b"RPFMUST1";

/// How far (as a fraction of the step) the advance of the time, `(t + h) - t` in floating
/// point, may differ from the step `h`: beyond, the time cannot represent the step (1 ms steps
/// from about t = 1e10 s on; at t = 1e17 s the time does not move at all) and `do_step` refuses
/// it.
pub const TIME_RESOLUTION_STEPS: f64 = 1e-3;

impl Instance {
    pub fn new(spec: &'static Spec, interface: Interface) -> Self {
        Self::with_start(spec, interface, spec.start_values())
    }

    /// An instance starting from `start` (the spec's start values with some replaced).
    pub fn with_start(spec: &'static Spec, interface: Interface, start: Values) -> Self {
        Self {
            spec,
            interface,
            mode: Mode::Instantiated,
            vals: start.clone(),
            scratch: start.clone(),
            start,
            time: 0.0,
            model: None,
            params_dirty: true,
            eval_dirty: true,
            next_event: None,
        }
    }

    /// Back to the state right after instantiation (start values, t = 0).
    pub fn reset(&mut self) {
        *self = Self::with_start(self.spec, self.interface, self.start.clone());
    }

    pub fn n_states(&self) -> usize {
        self.spec.states.len()
    }

    /// Builds the model and runs `initialize` if parameters changed, then evaluates.
    /// Atomic: on error nothing changes.
    fn prepare(&mut self) -> Result<(), String> {
        if self.model.is_none() || self.params_dirty {
            let model = (self.spec.def.create)(&self.vals)?;
            let mut v = self.vals.clone();
            model.initialize(&mut v, self.time)?;
            model.evaluate(&mut v, self.time);
            self.vals = v;
            self.model = Some(model);
            self.params_dirty = false;
            self.eval_dirty = false;
        }
        self.refresh();
        Ok(())
    }

    /// Re-evaluates calculated variables if inputs or states changed.
    fn refresh(&mut self) {
        if self.eval_dirty {
            if let Some(m) = &self.model {
                m.evaluate(&mut self.vals, self.time);
                self.eval_dirty = false;
            }
        }
    }

    /// Makes calculated values current for reading in the present mode.
    pub fn update(&mut self) -> Result<(), String> {
        match self.mode {
            Mode::Instantiated => Ok(()),
            Mode::Initialization => self.prepare(),
            _ => {
                self.refresh();
                Ok(())
            }
        }
    }

    /// Called by the shells when leaving initialization mode.
    pub fn exit_initialization(&mut self) -> Result<(), String> {
        self.prepare()
    }

    pub fn set_start_time(&mut self, t0: f64) -> Result<(), String> {
        if !t0.is_finite() {
            return Err(format!("start time {t0} is not finite"));
        }
        self.time = t0;
        self.params_dirty = true;
        Ok(())
    }

    fn row(&self, vr: u32, ty: VarType) -> Result<usize, String> {
        let i = vr as usize;
        match self.spec.vars.get(i) {
            None => Err(format!(
                "invalid value reference {vr} (the unit has {} variables)",
                self.spec.vars.len()
            )),
            Some(v) if v.ty != ty => Err(format!(
                "value reference {vr} ({}) is {:?}, not {ty:?}",
                v.name, v.ty
            )),
            Some(_) => Ok(i),
        }
    }

    /// Reads values of type `ty`; `out` receives them in order.
    pub fn get(&mut self, ty: VarType, vrs: &[u32], out: &mut [f64]) -> Result<(), String> {
        if vrs.len() != out.len() {
            return Err(format!(
                "{} value references but {} values",
                vrs.len(),
                out.len()
            ));
        }
        // Every reference is checked before the outputs are brought up to date; the row of a
        // checked reference is its index, so the read needs no list of rows (no allocation).
        for &vr in vrs {
            self.row(vr, ty)?;
        }
        self.update()?;
        for (o, &vr) in out.iter_mut().zip(vrs) {
            let i = vr as usize;
            *o = if i == 0 { self.time } else { self.vals.var[i] };
        }
        Ok(())
    }

    /// Whether row `i` may be set in the current mode; the error says why not.
    fn settable(&self, i: usize) -> Result<(), String> {
        let v = &self.spec.vars[i];
        let m = self.mode;
        let before_init = matches!(m, Mode::Instantiated | Mode::Initialization);
        // FMI 2.0.1 (rule 5 of the Model Exchange table) and FMI 3.0 (3.2.1): in Continuous-Time
        // Mode the continuous states may be set by value reference too, like SetContinuousStates.
        if m == Mode::ContinuousTime && self.spec.states.contains(&i) {
            return Ok(());
        }
        let ok = match (v.causality, v.variability) {
            (Causality::Parameter, Variability::Fixed) => before_init,
            (Causality::Parameter, Variability::Tunable) => {
                before_init || matches!(m, Mode::Event | Mode::Step)
            }
            (Causality::Input, Variability::Continuous) => {
                before_init || matches!(m, Mode::Event | Mode::ContinuousTime | Mode::Step)
            }
            (Causality::Input, _) => before_init || matches!(m, Mode::Event | Mode::Step),
            _ => {
                return Err(format!(
                    "{} (causality {:?}, variability {:?}) cannot be set",
                    v.name, v.causality, v.variability
                ))
            }
        };
        if ok {
            Ok(())
        } else {
            Err(format!(
                "{} ({:?} {:?}) cannot be set in mode {m:?}",
                v.name, v.variability, v.causality
            ))
        }
    }

    /// Writes values of type `ty`, all or none.
    pub fn set(&mut self, ty: VarType, vrs: &[u32], values: &[f64]) -> Result<(), String> {
        if vrs.len() != values.len() {
            return Err(format!(
                "{} value references but {} values",
                vrs.len(),
                values.len()
            ));
        }
        // Check every value before writing any, so a refused call changes nothing; no
        // allocation unless a tunable parameter changes while running (the hot path of a
        // master is fmiSetReal of an input before every step).
        let mut params = false;
        let mut tunable = false;
        for (&vr, &x) in vrs.iter().zip(values) {
            let i = self.row(vr, ty)?;
            self.settable(i)?;
            let row = &self.spec.vars[i];
            row.check(x)?;
            if row.causality == Causality::Parameter {
                params = true;
                tunable |= row.variability == Variability::Tunable;
            }
        }
        let running = !matches!(self.mode, Mode::Instantiated | Mode::Initialization);
        if running && tunable {
            // Rebuild the cache with the new parameters; keep the old one if they are rejected.
            let mut v = self.vals.clone();
            write(&mut v, vrs, values);
            self.model = Some((self.spec.def.create)(&v)?);
            self.vals = v;
        } else {
            write(&mut self.vals, vrs, values);
        }
        self.params_dirty |= params && !running;
        self.eval_dirty = true;
        Ok(())
    }

    /// Co-Simulation step from `t` by `h`.
    pub fn do_step(&mut self, t: f64, h: f64) -> Result<(), StepError> {
        if !(h.is_finite() && h > 0.0) {
            return Err(StepError::Error(format!(
                "communicationStepSize must be finite and > 0, got {h}"
            )));
        }
        let tol = 1e-9 * self.time.abs().max(1.0);
        // Written so that a NaN anywhere refuses the step (a NaN compares false).
        if !(t.is_finite() && (t - self.time).abs() <= tol) {
            return Err(StepError::Error(format!(
                "currentCommunicationPoint = {t} but the instance is at t = {}",
                self.time
            )));
        }
        let t1 = self.time + h;
        // A step the time cannot represent (at t = 1e17 s the resolution is 16 s) would leave
        // the time where it is, or somewhere else than t + h, while the state moved by h.
        if ((t1 - self.time) - h).abs() > TIME_RESOLUTION_STEPS * h {
            return Err(StepError::Error(format!(
                "the step of {h} s from t = {} s is below the time's resolution there (t + h = \
                 {t1}): the time cannot advance by it",
                self.time
            )));
        }
        if self.model.as_ref().is_some_and(|m| m.step_reads_outputs()) {
            self.refresh();
        }
        let model = self
            .model
            .as_ref()
            .ok_or_else(|| StepError::Error("the model is not initialized".into()))?;
        // Step a copy so that a failed step leaves the instance as it was.
        self.scratch.var.clone_from(&self.vals.var);
        self.scratch.internal.clone_from(&self.vals.internal);
        let v = &mut self.scratch;
        model.do_step(v, self.time, h)?;
        model.evaluate(v, t1);
        if let Some(i) = v.var.iter().position(|x| !x.is_finite()) {
            return Err(StepError::Discard(format!(
                "the step to t = {t1} made {} non-finite; state kept at t = {}",
                self.spec.vars[i].name, self.time
            )));
        }
        std::mem::swap(&mut self.vals, &mut self.scratch);
        self.time = t1;
        self.eval_dirty = false; // evaluated at t1 just above
        Ok(())
    }

    /// `out[i] = sum_j d unknowns[i] / d knowns[j] * seed[j]` at the current values.
    pub fn directional_derivative(
        &mut self,
        unknowns: &[u32],
        knowns: &[u32],
        seed: &[f64],
        out: &mut [f64],
    ) -> Result<(), String> {
        if !self.spec.def.directional_derivatives {
            return Err(format!(
                "{} provides no directional derivatives",
                self.spec.name()
            ));
        }
        if seed.len() != knowns.len() || out.len() != unknowns.len() {
            return Err(format!(
                "need one seed per known ({} for {}) and one sensitivity per unknown ({} for {})",
                seed.len(),
                knowns.len(),
                out.len(),
                unknowns.len()
            ));
        }
        let n = self.spec.vars.len();
        let index = |vrs: &[u32], what: &str| -> Result<Vec<usize>, String> {
            vrs.iter()
                .map(|&vr| {
                    let k = vr as usize;
                    if k < n {
                        Ok(k)
                    } else {
                        Err(format!("{what} value reference {vr} does not exist"))
                    }
                })
                .collect()
        };
        let (unknowns, knowns) = (index(unknowns, "unknown")?, index(knowns, "known")?);
        if let Some(j) = seed.iter().position(|s| !s.is_finite()) {
            return Err(format!("seed[{j}] = {} is not finite", seed[j]));
        }
        self.update()?;
        let model = self.model.as_ref().ok_or("the model is not initialized")?;
        model.directional_derivative(&self.vals, &unknowns, &knowns, seed, out)
    }

    pub fn set_time(&mut self, t: f64) -> Result<(), String> {
        if !t.is_finite() {
            return Err(format!("time {t} is not finite"));
        }
        self.time = t;
        self.eval_dirty = true;
        Ok(())
    }

    fn check_n(&self, n: usize, what: &str) -> Result<(), String> {
        if n == self.n_states() {
            Ok(())
        } else {
            Err(format!(
                "{what}: the unit has {} continuous states, got n = {n}",
                self.n_states()
            ))
        }
    }

    pub fn continuous_states(&mut self, out: &mut [f64]) -> Result<(), String> {
        self.check_n(out.len(), "continuous states")?;
        self.update()?;
        for (o, &i) in out.iter_mut().zip(&self.spec.states) {
            *o = self.vals.var[i];
        }
        Ok(())
    }

    pub fn set_continuous_states(&mut self, x: &[f64]) -> Result<(), String> {
        self.check_n(x.len(), "continuous states")?;
        if let Some(k) = x.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "continuous state {k} ({}) = {} is not finite",
                self.spec.vars[self.spec.states[k]].name, x[k]
            ));
        }
        for (&xi, &i) in x.iter().zip(&self.spec.states) {
            self.vals.var[i] = xi;
        }
        self.eval_dirty = true;
        Ok(())
    }

    /// Derivatives of the continuous states; Discard if they are not finite.
    pub fn derivatives(&mut self, out: &mut [f64]) -> Result<(), StepError> {
        self.check_n(out.len(), "derivatives")
            .map_err(StepError::Error)?;
        self.update().map_err(StepError::Error)?;
        for (o, &i) in out.iter_mut().zip(&self.spec.derivatives) {
            *o = self.vals.var[i];
        }
        if out.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(StepError::Discard(format!(
                "derivatives are not finite at t = {}",
                self.time
            )))
        }
    }

    pub fn nominals(&self, out: &mut [f64]) -> Result<(), String> {
        self.check_n(out.len(), "nominals")?;
        for (o, &i) in out.iter_mut().zip(&self.spec.states) {
            *o = self.spec.vars[i].nominal.unwrap_or(1.0);
        }
        Ok(())
    }

    /// Event mode: discrete update; returns the next time event.
    pub fn update_discrete(&mut self) -> Result<Option<f64>, String> {
        self.update()?;
        let model = self.model.as_ref().ok_or("the model is not initialized")?;
        self.next_event = model.update_discrete(&mut self.vals, self.time);
        self.eval_dirty = true;
        self.refresh();
        Ok(self.next_event)
    }

    /// The length of [`serialize`](Self::serialize)'s bytes (fixed per unit).
    pub fn serialized_size(&self) -> usize {
        48 + 8 + 8 * (self.vals.var.len() + self.vals.internal.len())
    }

    /// The complete instance state as bytes (also the in-memory FMU state, so get/set and
    /// serialize/deserialize share one path and are bit-exact by construction).
    pub fn serialize(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(self.serialized_size());
        b.extend_from_slice(SNAPSHOT_MAGIC);
        b.extend_from_slice(&token_hash(&self.spec.token).to_le_bytes());
        b.push(self.mode as u8);
        b.push(self.interface as u8);
        b.push(u8::from(self.model.is_some()));
        b.push(u8::from(self.params_dirty));
        b.push(u8::from(self.eval_dirty));
        b.push(u8::from(self.next_event.is_some()));
        b.extend_from_slice(&[0, 0]);
        b.extend_from_slice(&self.time.to_le_bytes());
        b.extend_from_slice(&self.next_event.unwrap_or(0.0).to_le_bytes());
        for part in [&self.vals.var, &self.vals.internal] {
            b.extend_from_slice(&(part.len() as u64).to_le_bytes());
            for x in part.iter() {
                b.extend_from_slice(&x.to_le_bytes());
            }
        }
        b
    }

    /// Restores a state produced by [`serialize`](Self::serialize) of the same unit and
    /// interface type; atomic (on error nothing changes). Every field is checked as the
    /// setters would check it (see [`Instance::check_state`]), so a corrupt or forged state
    /// cannot put the instance where no sequence of FMI calls could.
    pub fn deserialize(&mut self, b: &[u8]) -> Result<(), String> {
        let mut r = Reader { b, pos: 0 };
        if r.take(8)? != SNAPSHOT_MAGIC {
            return Err("not a rotpen FMU state".into());
        }
        if r.u64()? != token_hash(&self.spec.token) {
            return Err(format!(
                "the FMU state belongs to another unit than {}",
                self.spec.name()
            ));
        }
        let flags: [u8; 8] = r.take(8)?.try_into().expect("8 bytes");
        let mode = Mode::from_u8(flags[0]).ok_or_else(|| {
            format!(
                "corrupt FMU state: mode {} is not a mode of the state machine",
                flags[0]
            )
        })?;
        if flags[1] != self.interface as u8 {
            return Err("the FMU state belongs to another interface type".into());
        }
        let time = r.f64()?;
        let next_event = r.f64()?;
        let mut parts = [Vec::new(), Vec::new()];
        for (k, part) in parts.iter_mut().enumerate() {
            let n = r.u64()? as usize;
            let expected = if k == 0 {
                self.vals.var.len()
            } else {
                self.vals.internal.len()
            };
            if n != expected {
                return Err(format!(
                    "corrupt FMU state (length {n}, expected {expected})"
                ));
            }
            for _ in 0..n {
                part.push(r.f64()?);
            }
        }
        if r.pos != b.len() {
            return Err(format!(
                "corrupt FMU state ({} trailing bytes)",
                b.len() - r.pos
            ));
        }
        let [var, internal] = parts;
        let vals = Values { var, internal };
        let model = self.check_state(mode, &flags, time, next_event, &vals)?;
        self.mode = mode;
        self.vals = vals;
        self.time = time;
        self.model = model;
        self.params_dirty = flags[3] != 0;
        self.eval_dirty = flags[4] != 0;
        self.next_event = (flags[5] != 0).then_some(next_event);
        Ok(())
    }

    /// The checks of [`deserialize`](Self::deserialize): the flags, the mode (one this
    /// interface type has), the time, every table row against its type and min/max, then
    /// the unit's own internal slots. Returns the model built from the restored values.
    fn check_state(
        &self,
        mode: Mode,
        flags: &[u8; 8],
        time: f64,
        next_event: f64,
        vals: &Values,
    ) -> Result<Option<Box<dyn Model>>, String> {
        let corrupt = |what: String| Err(format!("corrupt FMU state: {what}"));
        for (i, name) in [
            (2, "model built"),
            (3, "parameters changed"),
            (4, "evaluation pending"),
            (5, "time event defined"),
        ] {
            if flags[i] > 1 {
                return corrupt(format!("flag {name:?} is {}, not 0 or 1", flags[i]));
            }
        }
        if flags[6..] != [0, 0] {
            return corrupt("the reserved bytes are not zero".into());
        }
        let valid = match self.interface {
            Interface::ModelExchange => !matches!(mode, Mode::Step | Mode::StepFailed),
            Interface::CoSimulation => !matches!(mode, Mode::Event | Mode::ContinuousTime),
        };
        if !valid {
            return corrupt(format!(
                "mode {mode:?} does not exist for {:?}",
                self.interface
            ));
        }
        let running = !matches!(
            mode,
            Mode::Instantiated | Mode::Initialization | Mode::Error
        );
        if running && flags[2] == 0 {
            return corrupt(format!("mode {mode:?} without an initialized model"));
        }
        if running && flags[3] != 0 {
            return corrupt(format!(
                "parameters changed after initialization (mode {mode:?})"
            ));
        }
        if !time.is_finite() {
            return corrupt(format!("time = {time} is not finite"));
        }
        if flags[5] != 0 {
            if self.interface == Interface::CoSimulation {
                return corrupt("a time event in a Co-Simulation instance".into());
            }
            if !next_event.is_finite() {
                return corrupt(format!("next event time = {next_event} is not finite"));
            }
        } else if next_event.to_bits() != 0 {
            return corrupt(format!(
                "next event time {next_event} stored although none is defined"
            ));
        }
        // The time row is not a value (time is kept apart); every other row is checked as
        // fmiSetReal / fmiSetFloat64 would check it.
        if vals.var[0].to_bits() != 0 {
            return corrupt(format!("the time row holds {}", vals.var[0]));
        }
        for (row, &x) in self.spec.vars.iter().zip(&vals.var).skip(1) {
            row.check(x)
                .map_err(|e| format!("invalid FMU state: {e}"))?;
        }
        if flags[2] == 0 {
            // Without a model the slots are still at their start (initialization sets them).
            return match vals.internal.iter().position(|&x| x.to_bits() != 0) {
                Some(i) => corrupt(format!(
                    "internal slot {i} = {} before initialization",
                    vals.internal[i]
                )),
                None => Ok(None),
            };
        }
        let model = (self.spec.def.create)(vals).map_err(|e| format!("invalid FMU state: {e}"))?;
        model
            .check_state(vals)
            .map_err(|e| format!("invalid FMU state of {}: {e}", self.spec.name()))?;
        Ok(Some(model))
    }
}

fn token_hash(token: &str) -> u64 {
    token.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

struct Reader<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or("truncated FMU state")?;
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u64(&mut self) -> Result<u64, String> {
        let mut a = [0u8; 8];
        a.copy_from_slice(self.take(8)?);
        Ok(u64::from_le_bytes(a))
    }

    fn f64(&mut self) -> Result<f64, String> {
        Ok(f64::from_bits(self.u64()?))
    }
}

/// Writes values `set` has checked (so each reference is a row of the unit) into `v`.
fn write(v: &mut Values, vrs: &[u32], values: &[f64]) {
    for (&vr, &x) in vrs.iter().zip(values) {
        v.var[vr as usize] = x;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::by_name;

    fn plant(interface: Interface) -> Instance {
        Instance::new(by_name("RotpenPlant").unwrap(), interface)
    }

    fn vr(i: &Instance, name: &str) -> u32 {
        i.spec.index(name).unwrap() as u32
    }

    #[test]
    fn set_is_atomic_and_follows_the_mode_rules() {
        let mut i = plant(Interface::CoSimulation);
        let (vm, mp) = (vr(&i, "V_m"), vr(&i, "m_p"));
        let before = i.vals.clone();
        // The second value is invalid: nothing is written.
        assert!(i.set(VarType::Real, &[vm, mp], &[1.0, f64::NAN]).is_err());
        assert_eq!(i.vals, before);
        assert!(
            i.set(VarType::Integer, &[vm], &[1.0]).is_err(),
            "type mismatch"
        );
        assert!(i.set(VarType::Real, &[999], &[1.0]).is_err(), "invalid vr");
        i.set(VarType::Real, &[mp], &[0.14]).unwrap();
        i.mode = Mode::Initialization;
        i.exit_initialization().unwrap();
        i.mode = Mode::Step;
        assert!(i
            .set(VarType::Real, &[mp], &[0.15])
            .unwrap_err()
            .contains("cannot be set in mode Step"));
        i.set(VarType::Real, &[vm], &[2.0]).unwrap();
        let mut out = [0.0];
        i.get(VarType::Real, &[mp], &mut out).unwrap();
        assert_eq!(out[0], 0.14);
    }

    #[test]
    fn continuous_states_are_settable_by_reference_in_continuous_time_mode_only() {
        let mut i = plant(Interface::ModelExchange);
        let x = vr(&i, "state.alpha");
        i.mode = Mode::Initialization;
        i.exit_initialization().unwrap();
        i.mode = Mode::Event;
        assert!(
            i.set(VarType::Real, &[x], &[0.2]).is_err(),
            "not in Event Mode"
        );
        i.mode = Mode::ContinuousTime;
        i.set(VarType::Real, &[x], &[0.2]).unwrap();
        let mut out = [0.0; 4];
        i.continuous_states(&mut out).unwrap();
        assert_eq!(out[1], 0.2);
        assert!(i.set(VarType::Real, &[x], &[f64::NAN]).is_err());
        let theta = vr(&i, "theta");
        assert!(
            i.set(VarType::Real, &[theta], &[0.1]).is_err(),
            "a measured output is no state"
        );
    }

    #[test]
    fn serialization_round_trips_and_rejects_bad_bytes() {
        let mut a = plant(Interface::CoSimulation);
        a.set(VarType::Real, &[vr(&a, "sensor.noise_std[1]")], &[0.01])
            .unwrap();
        a.mode = Mode::Initialization;
        a.exit_initialization().unwrap();
        a.mode = Mode::Step;
        a.set(VarType::Real, &[vr(&a, "V_m")], &[1.0]).unwrap();
        for k in 0..10 {
            a.do_step(f64::from(k) * 1e-3, 1e-3).unwrap();
        }
        let bytes = a.serialize();
        let mut b = plant(Interface::CoSimulation);
        b.deserialize(&bytes).unwrap();
        assert_eq!(b.serialize(), bytes);
        let t = a.time;
        a.do_step(t, 1e-3).unwrap();
        b.do_step(t, 1e-3).unwrap();
        assert_eq!(
            a.vals, b.vals,
            "same noise sample and state after restoring"
        );
        assert!(b.deserialize(&bytes[..bytes.len() - 1]).is_err());
        assert!(b.deserialize(&[0u8; 16]).is_err());
        let mut extra = bytes.clone();
        extra.push(0);
        assert!(b.deserialize(&extra).is_err());
        assert!(
            plant(Interface::ModelExchange).deserialize(&bytes).is_err(),
            "interface type is checked"
        );
        assert_eq!(b.vals, a.vals, "failed restores change nothing");
    }

    /// Instances of every unit, stepped with some non-default settings, and the values to set.
    fn exercised() -> Vec<(Instance, Vec<(&'static str, f64)>)> {
        let mut out = Vec::new();
        for def in crate::units::UNITS {
            let spec = by_name(def.name).unwrap();
            let variants: Vec<Vec<(&str, f64)>> = match def.name {
                "RotpenPlant" => vec![vec![
                    ("sensor.noise_std[1]", 0.01),
                    ("sensor.noise_std[2]", 0.02),
                ]],
                "RotpenObserver" => (1..4)
                    .map(|k| vec![("kind", f64::from(k)), ("y_alpha", 0.1)])
                    .collect(),
                "RotpenClosedLoop" => (0..4)
                    .map(|k| {
                        vec![
                            ("estimator.kind", f64::from(k)),
                            ("swing_up.enabled", f64::from(k % 2)),
                            ("plant.x0.alpha", 0.05),
                            ("sensor.noise_std[1]", 1e-3),
                        ]
                    })
                    .collect(),
                "RotpenReference" => vec![vec![("x.theta", 0.4), ("hold_time", 0.002)]],
                _ => vec![vec![]],
            };
            for set in variants {
                let mut ifaces = vec![Interface::CoSimulation];
                if def.model_exchange {
                    ifaces.push(Interface::ModelExchange);
                }
                for iface in ifaces {
                    out.push((Instance::new(spec, iface), set.clone()));
                }
            }
        }
        out
    }

    fn restores(i: &Instance) {
        let bytes = i.serialize();
        assert_eq!(bytes.len(), i.serialized_size());
        let mut j = Instance::new(i.spec, i.interface);
        if let Err(e) = j.deserialize(&bytes) {
            panic!(
                "{} {:?} in {:?}: own state refused: {e}",
                i.spec.name(),
                i.interface,
                i.mode
            );
        }
        assert_eq!(j.serialize(), bytes);
    }

    #[test]
    fn every_unit_restores_its_own_states_in_every_mode() {
        for (mut i, set) in exercised() {
            restores(&i);
            for (name, x) in &set {
                let k = vr(&i, name);
                let ty = i.spec.vars[k as usize].ty;
                i.set(ty, &[k], &[*x]).unwrap();
            }
            restores(&i);
            i.mode = Mode::Initialization;
            i.update().unwrap();
            restores(&i);
            i.exit_initialization().unwrap();
            match i.interface {
                Interface::CoSimulation => {
                    i.mode = Mode::Step;
                    for k in 0..300 {
                        i.do_step(f64::from(k) * 1e-3, 1e-3).unwrap();
                        if k % 50 == 0 {
                            restores(&i);
                        }
                    }
                }
                Interface::ModelExchange => {
                    i.mode = Mode::Event;
                    i.update_discrete().unwrap();
                    restores(&i);
                    i.mode = Mode::ContinuousTime;
                    i.set_time(0.5e-3).unwrap();
                    restores(&i);
                }
            }
            i.mode = Mode::Terminated;
            restores(&i);
            i.reset();
            restores(&i);
        }
    }

    #[test]
    fn restored_states_are_checked_field_by_field() {
        let mut a = plant(Interface::CoSimulation);
        a.mode = Mode::Initialization;
        a.exit_initialization().unwrap();
        a.mode = Mode::Step;
        a.do_step(0.0, 1e-3).unwrap();
        let good = a.serialize();
        let nvar = a.vals.var.len();
        let internal = 48 + 8 * nvar + 8;
        let with = |at: usize, x: f64| {
            let mut b = good.clone();
            b[at..at + 8].copy_from_slice(&x.to_le_bytes());
            b
        };
        let byte = |at: usize, x: u8| {
            let mut b = good.clone();
            b[at] = x;
            b
        };
        let row = |name: &str| 48 + 8 * a.spec.index(name).unwrap();
        let cases = [
            (with(24, f64::NAN), "time"),
            (with(row("sensor.seed"), -5.0), "sensor.seed"),
            (with(row("saturate"), 0.5), "saturate"),
            (with(row("state.theta"), f64::INFINITY), "state.theta"),
            (with(48, 2.0), "time row"),
            (byte(16, Mode::Event as u8), "mode Event"),
            (byte(18, 0), "without an initialized model"),
            (byte(19, 1), "parameters changed"),
            (byte(21, 1), "time event"),
            (byte(22, 1), "reserved"),
            (with(internal, f64::NAN), "noise samples"),
            (with(internal + 8 * 4, 0.5), "sensor generator"),
            (with(internal + 8 * 10, 2f64.powi(32)), "sensor generator"),
        ];
        let mut b = plant(Interface::CoSimulation);
        let before = b.serialize();
        for (bytes, what) in cases {
            let e = b.deserialize(&bytes).expect_err(what);
            assert!(e.contains(what), "{what}: {e}");
            assert_eq!(
                b.serialize(),
                before,
                "a refused state changed the instance"
            );
        }
        b.deserialize(&good).unwrap();
        // Before initialization the slots hold their start values.
        let fresh = plant(Interface::CoSimulation).serialize();
        let mut forged = fresh.clone();
        let at = 48 + 8 * nvar + 8;
        forged[at..at + 8].copy_from_slice(&1.0f64.to_le_bytes());
        assert!(b
            .deserialize(&forged)
            .unwrap_err()
            .contains("before initialization"));
    }

    #[test]
    fn bad_steps_and_divergence_leave_the_instance_usable() {
        let mut i = plant(Interface::CoSimulation);
        i.mode = Mode::Initialization;
        i.exit_initialization().unwrap();
        i.mode = Mode::Step;
        for h in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(i.do_step(0.0, h), Err(StepError::Error(_))));
        }
        assert!(
            matches!(i.do_step(1.0, 1e-3), Err(StepError::Error(_))),
            "wrong communication point"
        );
        let before = i.vals.clone();
        i.set(VarType::Real, &[vr(&i, "V_m")], &[1e300]).unwrap();
        let states = |i: &Instance| {
            i.spec
                .states
                .iter()
                .map(|&k| i.vals.var[k])
                .collect::<Vec<_>>()
        };
        let states_of =
            |v: &Values, i: &Instance| i.spec.states.iter().map(|&k| v.var[k]).collect::<Vec<_>>();
        let x = states(&i);
        assert!(matches!(i.do_step(0.0, 1e-2), Err(StepError::Discard(_))));
        assert_eq!((i.time, states(&i)), (0.0, x));
        i.set(VarType::Real, &[vr(&i, "V_m")], &[1.0]).unwrap();
        i.do_step(0.0, 1e-3).unwrap();
        assert_eq!(i.time, 1e-3);
        assert_ne!(states(&i), states_of(&before, &i));
    }
}
