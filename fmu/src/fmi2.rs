//! The FMI 2.0 shell: every function of the C API for Model Exchange and Co-Simulation,
//! with the standard signatures (fmi2Component = void*, fmi2Status/fmi2Boolean/fmi2Integer =
//! int, fmi2ValueReference = unsigned int). Each body goes through [`call`], which checks
//! the pointer, the state machine and catches panics; no function ever unwinds into C.
//!
//! Safety: the importer must pass pointers as the standard prescribes; NULL, misaligned
//! and foreign instance pointers are detected and answered with fmi2Error.
//!
//! The `allowed` masks follow the tables of allowed calls per state of FMI 2.0 (sections
//! 3.2.3 and 4.2.4); a call in any other state is an error, logged.
#![allow(non_snake_case, clippy::missing_safety_doc, clippy::too_many_arguments)]

use crate::component::{
    call, get_values, put, set_values, slice, slice_mut, state, string, CallResult, Component,
    Fmi2Logger, Logger, Status,
};
use crate::instance::{Instance, Interface, Mode, ANY_MODE};
use crate::model::{StepError, VarType};
use crate::spec;
use crate::xml::FmiVersion;
use std::ffi::{c_char, c_int, c_uint, c_void, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::ptr::null_mut;

type Fmi2Component = *mut c_void;
type Fmi2Status = c_int;
type Fmi2Boolean = c_int;
type Vr = c_uint;

#[repr(C)]
pub struct Fmi2Callbacks {
    pub logger: Option<Fmi2Logger>,
    pub allocate_memory: Option<unsafe extern "C" fn(usize, usize) -> *mut c_void>,
    pub free_memory: Option<unsafe extern "C" fn(*mut c_void)>,
    pub step_finished: Option<unsafe extern "C" fn(*mut c_void, c_int)>,
    pub component_environment: *mut c_void,
}

#[repr(C)]
pub struct Fmi2EventInfo {
    pub new_discrete_states_needed: Fmi2Boolean,
    pub terminate_simulation: Fmi2Boolean,
    pub nominals_of_continuous_states_changed: Fmi2Boolean,
    pub values_of_continuous_states_changed: Fmi2Boolean,
    pub next_event_time_defined: Fmi2Boolean,
    pub next_event_time: f64,
}

const I: u32 = Mode::Instantiated.bit();
const N: u32 = Mode::Initialization.bit();
const E: u32 = Mode::Event.bit();
const C: u32 = Mode::ContinuousTime.bit();
const S: u32 = Mode::Step.bit();
const F: u32 = Mode::StepFailed.bit();
const T: u32 = Mode::Terminated.bit();
const X: u32 = Mode::Error.bit();

const GET: u32 = N | E | C | S | F | T | X;
const ME: Option<Interface> = Some(Interface::ModelExchange);
const CS: Option<Interface> = Some(Interface::CoSimulation);

fn run(
    c: Fmi2Component,
    fname: &str,
    mask: u32,
    iface: Option<Interface>,
    f: impl FnOnce(&mut Component) -> CallResult,
) -> Fmi2Status {
    // SAFETY: `call` validates `c` (NULL, alignment, magic, FMI version) before use.
    unsafe { call(c, FmiVersion::V2, fname, mask, iface, f) as Fmi2Status }
}

static TYPES_PLATFORM: &[u8] = b"default\0";
static VERSION: &[u8] = b"2.0\0";

#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    TYPES_PLATFORM.as_ptr() as *const c_char
}

#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    VERSION.as_ptr() as *const c_char
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetDebugLogging(
    c: Fmi2Component,
    on: Fmi2Boolean,
    n: usize,
    categories: *const *const c_char,
) -> Fmi2Status {
    run(c, "fmi2SetDebugLogging", ANY_MODE, None, |c| {
        let cats = slice(categories, n, "categories")?;
        let names = cats
            .iter()
            .map(|&p| string(p, "category"))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(c.set_debug_logging(on != 0, &names)?)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
    instance_name: *const c_char,
    fmu_type: c_int,
    guid: *const c_char,
    resource_location: *const c_char,
    functions: *const Fmi2Callbacks,
    _visible: Fmi2Boolean,
    logging_on: Fmi2Boolean,
) -> Fmi2Component {
    catch_unwind(AssertUnwindSafe(|| {
        if functions.is_null() || !functions.is_aligned() {
            return null_mut();
        }
        let cb = &*functions;
        let logger = match cb.logger {
            Some(f) => Logger::Fmi2(f, cb.component_environment),
            None => Logger::None,
        };
        let fail = |name: &str, msg: String| {
            let n = CString::new(name).unwrap_or_default();
            logger.send(&n, Status::Error, "logStatusError", &format!("fmi2Instantiate: {msg}"));
            null_mut()
        };
        let name = match string(instance_name, "instanceName") {
            Ok(n) => n,
            Err(e) => return fail("?", e),
        };
        let token = match string(guid, "fmuGUID") {
            Ok(t) => t,
            Err(e) => return fail(&name, e),
        };
        let Some(spec) = spec::by_token(&token) else {
            return fail(&name, format!("unknown GUID {token:?} (the modelDescription.xml does not belong to this binary)"));
        };
        let iface = match fmu_type {
            0 if spec.def.model_exchange => Interface::ModelExchange,
            1 => Interface::CoSimulation,
            0 => return fail(&name, format!("{} does not support Model Exchange", spec.name())),
            t => return fail(&name, format!("invalid fmuType {t}")),
        };
        // Start values from the FMU's resources (`rotpen fmu build --params`), if it has them.
        let dir = string(resource_location, "fmuResourceLocation")
            .ok()
            .and_then(|uri| spec::resource_dir_of_uri(&uri));
        let start = match spec.start_values_in(dir.as_deref()) {
            Ok(s) => s,
            Err(e) => return fail(&name, e),
        };
        let cname = CString::new(name.clone()).unwrap_or_default();
        let comp = Component::new(FmiVersion::V2, Instance::with_start(spec, iface, start), cname, logger, logging_on != 0);
        comp.log_event(&format!("instantiated {} ({iface:?})", spec.name()));
        comp.into_raw()
    }))
    .unwrap_or(null_mut())
}

#[no_mangle]
pub unsafe extern "C" fn fmi2FreeInstance(c: Fmi2Component) {
    let _ = catch_unwind(|| Component::free(c, FmiVersion::V2, "fmi2FreeInstance"));
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetupExperiment(
    c: Fmi2Component,
    _tolerance_defined: Fmi2Boolean,
    _tolerance: f64,
    start_time: f64,
    stop_time_defined: Fmi2Boolean,
    stop_time: f64,
) -> Fmi2Status {
    run(c, "fmi2SetupExperiment", I, None, |c| {
        if stop_time_defined != 0 && !(stop_time.is_finite() && stop_time >= start_time) {
            return Err(format!(
                "stopTime {stop_time} must be finite and >= startTime {start_time}"
            )
            .into());
        }
        Ok(c.inst.set_start_time(start_time)?)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2EnterInitializationMode(c: Fmi2Component) -> Fmi2Status {
    run(c, "fmi2EnterInitializationMode", I, None, |c| {
        c.set_mode(Mode::Initialization);
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2ExitInitializationMode(c: Fmi2Component) -> Fmi2Status {
    run(c, "fmi2ExitInitializationMode", N, None, |c| {
        c.inst.exit_initialization()?;
        c.set_mode(match c.inst.interface {
            Interface::ModelExchange => Mode::Event,
            Interface::CoSimulation => Mode::Step,
        });
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Terminate(c: Fmi2Component) -> Fmi2Status {
    run(c, "fmi2Terminate", E | C | S | F, None, |c| {
        c.set_mode(Mode::Terminated);
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Reset(c: Fmi2Component) -> Fmi2Status {
    run(c, "fmi2Reset", ANY_MODE, None, |c| {
        c.inst.reset();
        c.last_step_discarded = false;
        c.log_event("reset to the instantiated state");
        Ok(())
    })
}

unsafe fn get<Tc: Copy>(
    c: &mut Component,
    ty: VarType,
    vr: *const Vr,
    n: usize,
    out: *mut Tc,
    conv: impl Fn(f64) -> Tc,
) -> CallResult {
    let vrs = slice(vr, n, "vr")?;
    let out = slice_mut(out, n, "value")?;
    Ok(get_values(&mut c.inst, ty, vrs, out, conv)?)
}

unsafe fn set<Tc: Copy>(
    c: &mut Component,
    ty: VarType,
    vr: *const Vr,
    n: usize,
    values: *const Tc,
    conv: impl Fn(Tc) -> f64,
) -> CallResult {
    let vrs = slice(vr, n, "vr")?;
    Ok(set_values(
        &mut c.inst,
        ty,
        vrs,
        slice(values, n, "value")?,
        conv,
    )?)
}

fn no_strings(c: &Component, vr: *const Vr, n: usize) -> CallResult {
    if n == 0 {
        return Ok(());
    }
    // SAFETY: length checked by slice.
    let vrs = unsafe { slice(vr, n, "vr")? };
    Err(format!(
        "the unit {} has no String variables (value reference {})",
        c.inst.spec.name(),
        vrs[0]
    )
    .into())
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetReal(
    c: Fmi2Component,
    vr: *const Vr,
    n: usize,
    value: *mut f64,
) -> Fmi2Status {
    run(c, "fmi2GetReal", GET, None, |c| {
        get(c, VarType::Real, vr, n, value, |x| x)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetInteger(
    c: Fmi2Component,
    vr: *const Vr,
    n: usize,
    value: *mut c_int,
) -> Fmi2Status {
    run(c, "fmi2GetInteger", GET, None, |c| {
        get(c, VarType::Integer, vr, n, value, |x| x as c_int)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetBoolean(
    c: Fmi2Component,
    vr: *const Vr,
    n: usize,
    value: *mut Fmi2Boolean,
) -> Fmi2Status {
    run(c, "fmi2GetBoolean", GET, None, |c| {
        get(c, VarType::Boolean, vr, n, value, |x| {
            Fmi2Boolean::from(x != 0.0)
        })
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetString(
    c: Fmi2Component,
    vr: *const Vr,
    n: usize,
    _value: *mut *const c_char,
) -> Fmi2Status {
    run(c, "fmi2GetString", GET, None, |c| no_strings(c, vr, n))
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetReal(
    c: Fmi2Component,
    vr: *const Vr,
    n: usize,
    value: *const f64,
) -> Fmi2Status {
    run(c, "fmi2SetReal", I | N | E | C | S, None, |c| {
        set(c, VarType::Real, vr, n, value, |x| x)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetInteger(
    c: Fmi2Component,
    vr: *const Vr,
    n: usize,
    value: *const c_int,
) -> Fmi2Status {
    run(c, "fmi2SetInteger", I | N | E | S, None, |c| {
        set(c, VarType::Integer, vr, n, value, f64::from)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetBoolean(
    c: Fmi2Component,
    vr: *const Vr,
    n: usize,
    value: *const Fmi2Boolean,
) -> Fmi2Status {
    run(c, "fmi2SetBoolean", I | N | E | S, None, |c| {
        // Passed on as given: a value other than fmi2False (0) or fmi2True (1) is refused.
        set(c, VarType::Boolean, vr, n, value, f64::from)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetString(
    c: Fmi2Component,
    vr: *const Vr,
    n: usize,
    _value: *const *const c_char,
) -> Fmi2Status {
    run(c, "fmi2SetString", I | N | E | S, None, |c| {
        no_strings(c, vr, n)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetFMUstate(c: Fmi2Component, s: *mut *mut c_void) -> Fmi2Status {
    run(c, "fmi2GetFMUstate", ANY_MODE, None, |c| state::get(c, s))
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetFMUstate(c: Fmi2Component, s: *mut c_void) -> Fmi2Status {
    run(c, "fmi2SetFMUstate", ANY_MODE, None, |c| {
        state::set(c, s)?;
        c.last_step_discarded = false;
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2FreeFMUstate(c: Fmi2Component, s: *mut *mut c_void) -> Fmi2Status {
    run(c, "fmi2FreeFMUstate", ANY_MODE, None, |_| state::free(s))
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SerializedFMUstateSize(
    c: Fmi2Component,
    s: *mut c_void,
    size: *mut usize,
) -> Fmi2Status {
    run(c, "fmi2SerializedFMUstateSize", ANY_MODE, None, |_| {
        state::size(s, size)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SerializeFMUstate(
    c: Fmi2Component,
    s: *mut c_void,
    buf: *mut u8,
    size: usize,
) -> Fmi2Status {
    run(c, "fmi2SerializeFMUstate", ANY_MODE, None, |_| {
        state::serialize(s, buf, size)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2DeSerializeFMUstate(
    c: Fmi2Component,
    buf: *const u8,
    size: usize,
    s: *mut *mut c_void,
) -> Fmi2Status {
    run(c, "fmi2DeSerializeFMUstate", ANY_MODE, None, |c| {
        state::deserialize(c, buf, size, s)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetDirectionalDerivative(
    c: Fmi2Component,
    unknown: *const Vr,
    n_unknown: usize,
    known: *const Vr,
    n_known: usize,
    dv_known: *const f64,
    dv_unknown: *mut f64,
) -> Fmi2Status {
    run(c, "fmi2GetDirectionalDerivative", GET, None, |c| {
        let unknown = slice(unknown, n_unknown, "vUnknown_ref")?;
        let known = slice(known, n_known, "vKnown_ref")?;
        let seed = slice(dv_known, n_known, "dvKnown")?;
        let out = slice_mut(dv_unknown, n_unknown, "dvUnknown")?;
        Ok(c.inst.directional_derivative(unknown, known, seed, out)?)
    })
}

// ---- Model Exchange ----

#[no_mangle]
pub unsafe extern "C" fn fmi2EnterEventMode(c: Fmi2Component) -> Fmi2Status {
    run(c, "fmi2EnterEventMode", E | C, ME, |c| {
        c.set_mode(Mode::Event);
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2NewDiscreteStates(
    c: Fmi2Component,
    info: *mut Fmi2EventInfo,
) -> Fmi2Status {
    run(c, "fmi2NewDiscreteStates", E, ME, |c| {
        if info.is_null() || !info.is_aligned() {
            return Err("eventInfo is NULL".into());
        }
        let next = c.inst.update_discrete()?;
        *info = Fmi2EventInfo {
            new_discrete_states_needed: 0,
            terminate_simulation: 0,
            nominals_of_continuous_states_changed: 0,
            values_of_continuous_states_changed: 0,
            next_event_time_defined: Fmi2Boolean::from(next.is_some()),
            next_event_time: next.unwrap_or(0.0),
        };
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2EnterContinuousTimeMode(c: Fmi2Component) -> Fmi2Status {
    run(c, "fmi2EnterContinuousTimeMode", E, ME, |c| {
        c.set_mode(Mode::ContinuousTime);
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2CompletedIntegratorStep(
    c: Fmi2Component,
    _no_set_prior: Fmi2Boolean,
    enter_event_mode: *mut Fmi2Boolean,
    terminate: *mut Fmi2Boolean,
) -> Fmi2Status {
    run(c, "fmi2CompletedIntegratorStep", C, ME, |_| {
        if enter_event_mode.is_null() || terminate.is_null() {
            return Err("enterEventMode and terminateSimulation must not be NULL".into());
        }
        put(enter_event_mode, 0);
        put(terminate, 0);
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetTime(c: Fmi2Component, time: f64) -> Fmi2Status {
    run(c, "fmi2SetTime", E | C, ME, |c| {
        Ok(c.inst.set_time(time)?)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetContinuousStates(
    c: Fmi2Component,
    x: *const f64,
    nx: usize,
) -> Fmi2Status {
    run(c, "fmi2SetContinuousStates", C, ME, |c| {
        let x = slice(x, nx, "x")?;
        Ok(c.inst.set_continuous_states(x)?)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetDerivatives(
    c: Fmi2Component,
    dx: *mut f64,
    nx: usize,
) -> Fmi2Status {
    run(c, "fmi2GetDerivatives", N | E | C | T | X, ME, |c| {
        let out = slice_mut(dx, nx, "derivatives")?;
        c.inst.derivatives(out)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetEventIndicators(
    c: Fmi2Component,
    z: *mut f64,
    ni: usize,
) -> Fmi2Status {
    run(c, "fmi2GetEventIndicators", N | E | C | T | X, ME, |_| {
        slice_mut(z, ni, "eventIndicators")?;
        if ni != 0 {
            return Err(format!("the unit has 0 event indicators, got ni = {ni}").into());
        }
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetContinuousStates(
    c: Fmi2Component,
    x: *mut f64,
    nx: usize,
) -> Fmi2Status {
    run(c, "fmi2GetContinuousStates", N | E | C | T | X, ME, |c| {
        let out = slice_mut(x, nx, "x")?;
        Ok(c.inst.continuous_states(out)?)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetNominalsOfContinuousStates(
    c: Fmi2Component,
    x: *mut f64,
    nx: usize,
) -> Fmi2Status {
    run(
        c,
        "fmi2GetNominalsOfContinuousStates",
        I | N | E | C | T | X,
        ME,
        |c| {
            let out = slice_mut(x, nx, "x_nominal")?;
            Ok(c.inst.nominals(out)?)
        },
    )
}

// ---- Co-Simulation ----

#[no_mangle]
pub unsafe extern "C" fn fmi2SetRealInputDerivatives(
    c: Fmi2Component,
    _vr: *const Vr,
    _n: usize,
    _order: *const c_int,
    _value: *const f64,
) -> Fmi2Status {
    run(c, "fmi2SetRealInputDerivatives", I | N | S, CS, |_| {
        Err("input derivatives are not supported (canInterpolateInputs=false)".into())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealOutputDerivatives(
    c: Fmi2Component,
    _vr: *const Vr,
    _n: usize,
    _order: *const c_int,
    _value: *mut f64,
) -> Fmi2Status {
    run(c, "fmi2GetRealOutputDerivatives", S | F | T | X, CS, |_| {
        Err("output derivatives are not provided (maxOutputDerivativeOrder=0)".into())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2DoStep(
    c: Fmi2Component,
    t: f64,
    h: f64,
    _no_set_prior: Fmi2Boolean,
) -> Fmi2Status {
    run(c, "fmi2DoStep", S, CS, |c| match c.inst.do_step(t, h) {
        Ok(()) => {
            c.last_step_discarded = false;
            Ok(())
        }
        Err(StepError::Discard(m)) => {
            c.last_step_discarded = true;
            c.set_mode(Mode::StepFailed);
            Err(StepError::Discard(m))
        }
        Err(e) => Err(e),
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2CancelStep(c: Fmi2Component) -> Fmi2Status {
    // Steps are synchronous: there is never a step in progress to cancel.
    run(c, "fmi2CancelStep", 0, CS, |_| Ok(()))
}

const STATUS: u32 = S | F | T;

#[no_mangle]
pub unsafe extern "C" fn fmi2GetStatus(
    c: Fmi2Component,
    kind: c_int,
    value: *mut Fmi2Status,
) -> Fmi2Status {
    run(c, "fmi2GetStatus", STATUS, CS, |c| {
        if value.is_null() {
            return Err("value is NULL".into());
        }
        match kind {
            0 => {
                put(
                    value,
                    if c.last_step_discarded {
                        Status::Discard
                    } else {
                        Status::Ok
                    } as Fmi2Status,
                );
                Ok(())
            }
            _ => Err(format!("status kind {kind} is not available (no asynchronous steps)").into()),
        }
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealStatus(
    c: Fmi2Component,
    kind: c_int,
    value: *mut f64,
) -> Fmi2Status {
    run(c, "fmi2GetRealStatus", STATUS, CS, |c| {
        if value.is_null() {
            return Err("value is NULL".into());
        }
        match kind {
            2 => {
                put(value, c.inst.time);
                Ok(())
            }
            _ => Err(format!(
                "real status kind {kind} is not available (only fmi2LastSuccessfulTime)"
            )
            .into()),
        }
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetIntegerStatus(
    c: Fmi2Component,
    kind: c_int,
    _value: *mut c_int,
) -> Fmi2Status {
    run(c, "fmi2GetIntegerStatus", STATUS, CS, |_| {
        Err(format!("integer status kind {kind} is not available").into())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetBooleanStatus(
    c: Fmi2Component,
    kind: c_int,
    value: *mut Fmi2Boolean,
) -> Fmi2Status {
    run(c, "fmi2GetBooleanStatus", STATUS, CS, |_| {
        if value.is_null() {
            return Err("value is NULL".into());
        }
        match kind {
            3 => {
                put(value, 0);
                Ok(())
            }
            _ => Err(
                format!("boolean status kind {kind} is not available (only fmi2Terminated)").into(),
            ),
        }
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetStringStatus(
    c: Fmi2Component,
    kind: c_int,
    _value: *mut *const c_char,
) -> Fmi2Status {
    run(c, "fmi2GetStringStatus", STATUS, CS, |_| {
        Err(format!("string status kind {kind} is not available (no asynchronous steps)").into())
    })
}
