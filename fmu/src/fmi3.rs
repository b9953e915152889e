//! The FMI 3.0 shell: every function of the C API (Model Exchange and Co-Simulation; the
//! Scheduled Execution, clock, binary and unused scalar-type functions exist and answer
//! with fmi3Error and a logged reason). fmi3Boolean is read as a byte so foreign values can
//! never form an invalid Rust `bool`; a byte other than 0 or 1 is refused.
//!
//! The `allowed` masks follow the state tables of FMI 3.0 (sections 3.2 to 4.2: the functions
//! each state lists); a call in any other state is an error, logged.
//!
//! Safety: as for the FMI 2 shell.
#![allow(non_snake_case, clippy::missing_safety_doc, clippy::too_many_arguments)]

use crate::component::{
    call, get_values, put, set_values, slice, slice_mut, state, string, CallResult, Component,
    Fmi3Logger, Logger, Status,
};
use crate::instance::{Instance, Interface, Mode, ANY_MODE};
use crate::model::VarType;
use crate::spec;
use crate::xml::FmiVersion;
use std::ffi::{c_char, c_int, c_void, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::ptr::null_mut;

type Fmi3Instance = *mut c_void;
type Fmi3Status = c_int;
type Fmi3Boolean = u8;
type Vr = u32;

const I: u32 = Mode::Instantiated.bit();
const N: u32 = Mode::Initialization.bit();
const E: u32 = Mode::Event.bit();
const C: u32 = Mode::ContinuousTime.bit();
const S: u32 = Mode::Step.bit();
const F: u32 = Mode::StepFailed.bit();
const T: u32 = Mode::Terminated.bit();
const X: u32 = Mode::Error.bit();

const GET: u32 = N | E | C | S | F | T | X;
const SET: u32 = I | N | E | C | S;
const ME: Option<Interface> = Some(Interface::ModelExchange);
const CS: Option<Interface> = Some(Interface::CoSimulation);

fn run(
    c: Fmi3Instance,
    fname: &str,
    mask: u32,
    iface: Option<Interface>,
    f: impl FnOnce(&mut Component) -> CallResult,
) -> Fmi3Status {
    // SAFETY: as in the FMI 2 shell.
    unsafe { call(c, FmiVersion::V3, fname, mask, iface, f) as Fmi3Status }
}

static VERSION: &[u8] = b"3.0\0";

#[no_mangle]
pub extern "C" fn fmi3GetVersion() -> *const c_char {
    VERSION.as_ptr() as *const c_char
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetDebugLogging(
    c: Fmi3Instance,
    on: Fmi3Boolean,
    n: usize,
    categories: *const *const c_char,
) -> Fmi3Status {
    run(c, "fmi3SetDebugLogging", ANY_MODE, None, |c| {
        let cats = slice(categories, n, "categories")?;
        let names = cats
            .iter()
            .map(|&p| string(p, "category"))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(c.set_debug_logging(on != 0, &names)?)
    })
}

unsafe fn instantiate(
    fname: &str,
    iface: Interface,
    instance_name: *const c_char,
    token: *const c_char,
    resource_path: *const c_char,
    logging_on: Fmi3Boolean,
    env: *mut c_void,
    log: Option<Fmi3Logger>,
    extra_check: Option<String>,
) -> Fmi3Instance {
    catch_unwind(AssertUnwindSafe(|| {
        let logger = match log {
            Some(f) => Logger::Fmi3(f, env),
            None => Logger::None,
        };
        let fail = |name: &str, msg: String| {
            let n = CString::new(name).unwrap_or_default();
            logger.send(&n, Status::Error, "logStatusError", &format!("{fname}: {msg}"));
            null_mut()
        };
        let name = match string(instance_name, "instanceName") {
            Ok(n) => n,
            Err(e) => return fail("?", e),
        };
        let token = match string(token, "instantiationToken") {
            Ok(t) => t,
            Err(e) => return fail(&name, e),
        };
        let Some(spec) = spec::by_token(&token) else {
            return fail(&name, format!("unknown instantiationToken {token:?} (the modelDescription.xml does not belong to this binary)"));
        };
        if iface == Interface::ModelExchange && !spec.def.model_exchange {
            return fail(&name, format!("{} does not support Model Exchange", spec.name()));
        }
        if let Some(e) = extra_check {
            return fail(&name, e);
        }
        // Start values from the FMU's resources (`rotpen fmu build --params`), if it has them.
        let dir = string(resource_path, "resourcePath").ok().filter(|p| !p.is_empty());
        let start = match spec.start_values_in(dir.as_deref().map(std::path::Path::new)) {
            Ok(s) => s,
            Err(e) => return fail(&name, e),
        };
        let cname = CString::new(name.clone()).unwrap_or_default();
        let comp = Component::new(FmiVersion::V3, Instance::with_start(spec, iface, start), cname, logger, logging_on != 0);
        comp.log_event(&format!("instantiated {} ({iface:?})", spec.name()));
        comp.into_raw()
    }))
    .unwrap_or(null_mut())
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateModelExchange(
    instance_name: *const c_char,
    token: *const c_char,
    resource_path: *const c_char,
    _visible: Fmi3Boolean,
    logging_on: Fmi3Boolean,
    env: *mut c_void,
    log: Option<Fmi3Logger>,
) -> Fmi3Instance {
    instantiate(
        "fmi3InstantiateModelExchange",
        Interface::ModelExchange,
        instance_name,
        token,
        resource_path,
        logging_on,
        env,
        log,
        None,
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateCoSimulation(
    instance_name: *const c_char,
    token: *const c_char,
    resource_path: *const c_char,
    _visible: Fmi3Boolean,
    logging_on: Fmi3Boolean,
    event_mode_used: Fmi3Boolean,
    _early_return_allowed: Fmi3Boolean,
    _required_intermediate: *const Vr,
    _n_required_intermediate: usize,
    env: *mut c_void,
    log: Option<Fmi3Logger>,
    _intermediate_update: *mut c_void,
) -> Fmi3Instance {
    let extra = (event_mode_used != 0)
        .then(|| "eventModeUsed = true is not supported (hasEventMode=false)".to_string());
    instantiate(
        "fmi3InstantiateCoSimulation",
        Interface::CoSimulation,
        instance_name,
        token,
        resource_path,
        logging_on,
        env,
        log,
        extra,
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateScheduledExecution(
    instance_name: *const c_char,
    token: *const c_char,
    resource_path: *const c_char,
    _visible: Fmi3Boolean,
    logging_on: Fmi3Boolean,
    env: *mut c_void,
    log: Option<Fmi3Logger>,
    _clock_update: *mut c_void,
    _lock_preemption: *mut c_void,
    _unlock_preemption: *mut c_void,
) -> Fmi3Instance {
    let extra = Some("Scheduled Execution is not supported".to_string());
    instantiate(
        "fmi3InstantiateScheduledExecution",
        Interface::CoSimulation,
        instance_name,
        token,
        resource_path,
        logging_on,
        env,
        log,
        extra,
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3FreeInstance(c: Fmi3Instance) {
    let _ = catch_unwind(|| Component::free(c, FmiVersion::V3, "fmi3FreeInstance"));
}

#[no_mangle]
pub unsafe extern "C" fn fmi3EnterInitializationMode(
    c: Fmi3Instance,
    _tolerance_defined: Fmi3Boolean,
    _tolerance: f64,
    start_time: f64,
    stop_time_defined: Fmi3Boolean,
    stop_time: f64,
) -> Fmi3Status {
    run(c, "fmi3EnterInitializationMode", I, None, |c| {
        if stop_time_defined != 0 && !(stop_time.is_finite() && stop_time >= start_time) {
            return Err(format!(
                "stopTime {stop_time} must be finite and >= startTime {start_time}"
            )
            .into());
        }
        c.inst.set_start_time(start_time)?;
        c.set_mode(Mode::Initialization);
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3ExitInitializationMode(c: Fmi3Instance) -> Fmi3Status {
    run(c, "fmi3ExitInitializationMode", N, None, |c| {
        c.inst.exit_initialization()?;
        c.set_mode(match c.inst.interface {
            Interface::ModelExchange => Mode::Event,
            Interface::CoSimulation => Mode::Step,
        });
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3EnterEventMode(c: Fmi3Instance) -> Fmi3Status {
    // Model Exchange: from Continuous-Time Mode only (FMI 3.0, 3.2.1); not again in Event
    // Mode. Co-Simulation would need eventModeUsed, which the units do not offer.
    run(c, "fmi3EnterEventMode", C, ME, |c| {
        c.set_mode(Mode::Event);
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3Terminate(c: Fmi3Instance) -> Fmi3Status {
    run(c, "fmi3Terminate", E | C | S | F, None, |c| {
        c.set_mode(Mode::Terminated);
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3Reset(c: Fmi3Instance) -> Fmi3Status {
    run(c, "fmi3Reset", ANY_MODE, None, |c| {
        c.inst.reset();
        c.log_event("reset to the instantiated state");
        Ok(())
    })
}

unsafe fn get<Tc: Copy>(
    c: &mut Component,
    ty: VarType,
    vr: *const Vr,
    nvr: usize,
    out: *mut Tc,
    n: usize,
    conv: impl Fn(f64) -> Tc,
) -> CallResult {
    if n != nvr {
        return Err(format!(
            "nValues = {n} but nValueReferences = {nvr} (all variables are scalars)"
        )
        .into());
    }
    let vrs = slice(vr, nvr, "valueReferences")?;
    let out = slice_mut(out, n, "values")?;
    Ok(get_values(&mut c.inst, ty, vrs, out, conv)?)
}

unsafe fn set<Tc: Copy>(
    c: &mut Component,
    ty: VarType,
    vr: *const Vr,
    nvr: usize,
    values: *const Tc,
    n: usize,
    conv: impl Fn(Tc) -> f64,
) -> CallResult {
    if n != nvr {
        return Err(format!(
            "nValues = {n} but nValueReferences = {nvr} (all variables are scalars)"
        )
        .into());
    }
    let vrs = slice(vr, nvr, "valueReferences")?;
    Ok(set_values(
        &mut c.inst,
        ty,
        vrs,
        slice(values, n, "values")?,
        conv,
    )?)
}

/// The answer for a type the unit has no variables of: OK for an empty request, else an
/// error naming the value reference and its real type.
unsafe fn none_of(c: &Component, type_name: &str, vr: *const Vr, nvr: usize) -> CallResult {
    let vrs = slice(vr, nvr, "valueReferences")?;
    match vrs.first() {
        None => Ok(()),
        Some(&v) => {
            let actual = c
                .inst
                .spec
                .vars
                .get(v as usize)
                .map(|r| format!("{} is {:?}", r.name, r.ty));
            Err(format!(
                "the unit {} has no {type_name} variables (value reference {v}: {})",
                c.inst.spec.name(),
                actual.unwrap_or_else(|| "invalid".into())
            )
            .into())
        }
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetFloat64(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    v: *mut f64,
    n: usize,
) -> Fmi3Status {
    run(c, "fmi3GetFloat64", GET, None, |c| {
        get(c, VarType::Real, vr, nvr, v, n, |x| x)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetInt32(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    v: *mut i32,
    n: usize,
) -> Fmi3Status {
    run(c, "fmi3GetInt32", GET, None, |c| {
        get(c, VarType::Integer, vr, nvr, v, n, |x| x as i32)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetBoolean(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    v: *mut Fmi3Boolean,
    n: usize,
) -> Fmi3Status {
    run(c, "fmi3GetBoolean", GET, None, |c| {
        get(c, VarType::Boolean, vr, nvr, v, n, |x| u8::from(x != 0.0))
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetFloat64(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    v: *const f64,
    n: usize,
) -> Fmi3Status {
    run(c, "fmi3SetFloat64", SET, None, |c| {
        set(c, VarType::Real, vr, nvr, v, n, |x| x)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetInt32(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    v: *const i32,
    n: usize,
) -> Fmi3Status {
    run(c, "fmi3SetInt32", SET, None, |c| {
        set(c, VarType::Integer, vr, nvr, v, n, f64::from)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetBoolean(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    v: *const Fmi3Boolean,
    n: usize,
) -> Fmi3Status {
    run(c, "fmi3SetBoolean", SET, None, |c| {
        // Passed on as given: a byte other than 0 (fmi3False) or 1 (fmi3True) is refused.
        set(c, VarType::Boolean, vr, nvr, v, n, f64::from)
    })
}

/// Getters and setters of the scalar types no unit uses (Float32, the small and 64-bit
/// integers, String): present, answering as [`none_of`].
macro_rules! unused_type {
    ($get:ident, $set:ident, $t:ty, $tn:literal) => {
        #[no_mangle]
        pub unsafe extern "C" fn $get(
            c: Fmi3Instance,
            vr: *const Vr,
            nvr: usize,
            _v: *mut $t,
            _n: usize,
        ) -> Fmi3Status {
            run(c, stringify!($get), GET, None, |c| none_of(c, $tn, vr, nvr))
        }

        #[no_mangle]
        pub unsafe extern "C" fn $set(
            c: Fmi3Instance,
            vr: *const Vr,
            nvr: usize,
            _v: *const $t,
            _n: usize,
        ) -> Fmi3Status {
            run(c, stringify!($set), SET, None, |c| none_of(c, $tn, vr, nvr))
        }
    };
}

unused_type!(fmi3GetFloat32, fmi3SetFloat32, f32, "Float32");
unused_type!(fmi3GetInt8, fmi3SetInt8, i8, "Int8");
unused_type!(fmi3GetUInt8, fmi3SetUInt8, u8, "UInt8");
unused_type!(fmi3GetInt16, fmi3SetInt16, i16, "Int16");
unused_type!(fmi3GetUInt16, fmi3SetUInt16, u16, "UInt16");
unused_type!(fmi3GetUInt32, fmi3SetUInt32, u32, "UInt32");
unused_type!(fmi3GetInt64, fmi3SetInt64, i64, "Int64");
unused_type!(fmi3GetUInt64, fmi3SetUInt64, u64, "UInt64");
unused_type!(fmi3GetString, fmi3SetString, *const c_char, "String");

#[no_mangle]
pub unsafe extern "C" fn fmi3GetBinary(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    _sizes: *mut usize,
    _v: *mut *const u8,
    _n: usize,
) -> Fmi3Status {
    run(c, "fmi3GetBinary", GET, None, |c| {
        none_of(c, "Binary", vr, nvr)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetBinary(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    _sizes: *const usize,
    _v: *const *const u8,
    _n: usize,
) -> Fmi3Status {
    run(c, "fmi3SetBinary", SET, None, |c| {
        none_of(c, "Binary", vr, nvr)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetClock(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    _v: *mut Fmi3Boolean,
) -> Fmi3Status {
    run(c, "fmi3GetClock", GET, None, |c| {
        none_of(c, "Clock", vr, nvr)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetClock(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    _v: *const Fmi3Boolean,
) -> Fmi3Status {
    run(c, "fmi3SetClock", SET, None, |c| {
        none_of(c, "Clock", vr, nvr)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetNumberOfVariableDependencies(
    c: Fmi3Instance,
    _vr: Vr,
    _n: *mut usize,
) -> Fmi3Status {
    run(
        c,
        "fmi3GetNumberOfVariableDependencies",
        ANY_MODE,
        None,
        |_| Err("variable dependencies are not provided at run time (see ModelStructure)".into()),
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetVariableDependencies(
    c: Fmi3Instance,
    _dependent: Vr,
    _element_indices_of_dependent: *mut usize,
    _independents: *mut Vr,
    _element_indices_of_independents: *mut usize,
    _dependency_kinds: *mut c_int,
    _n: usize,
) -> Fmi3Status {
    run(c, "fmi3GetVariableDependencies", ANY_MODE, None, |_| {
        Err("variable dependencies are not provided at run time (see ModelStructure)".into())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetFMUState(c: Fmi3Instance, s: *mut *mut c_void) -> Fmi3Status {
    run(c, "fmi3GetFMUState", ANY_MODE, None, |c| state::get(c, s))
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetFMUState(c: Fmi3Instance, s: *mut c_void) -> Fmi3Status {
    run(c, "fmi3SetFMUState", ANY_MODE, None, |c| state::set(c, s))
}

#[no_mangle]
pub unsafe extern "C" fn fmi3FreeFMUState(c: Fmi3Instance, s: *mut *mut c_void) -> Fmi3Status {
    run(c, "fmi3FreeFMUState", ANY_MODE, None, |_| state::free(s))
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SerializedFMUStateSize(
    c: Fmi3Instance,
    s: *mut c_void,
    size: *mut usize,
) -> Fmi3Status {
    run(c, "fmi3SerializedFMUStateSize", ANY_MODE, None, |_| {
        state::size(s, size)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SerializeFMUState(
    c: Fmi3Instance,
    s: *mut c_void,
    buf: *mut u8,
    size: usize,
) -> Fmi3Status {
    run(c, "fmi3SerializeFMUState", ANY_MODE, None, |_| {
        state::serialize(s, buf, size)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3DeserializeFMUState(
    c: Fmi3Instance,
    buf: *const u8,
    size: usize,
    s: *mut *mut c_void,
) -> Fmi3Status {
    run(c, "fmi3DeserializeFMUState", ANY_MODE, None, |c| {
        state::deserialize(c, buf, size, s)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetDirectionalDerivative(
    c: Fmi3Instance,
    unknowns: *const Vr,
    n_unknowns: usize,
    knowns: *const Vr,
    n_knowns: usize,
    seed: *const f64,
    n_seed: usize,
    sensitivity: *mut f64,
    n_sensitivity: usize,
) -> Fmi3Status {
    run(c, "fmi3GetDirectionalDerivative", GET, None, |c| {
        let unknowns = slice(unknowns, n_unknowns, "unknowns")?;
        let knowns = slice(knowns, n_knowns, "knowns")?;
        let seed = slice(seed, n_seed, "seed")?;
        let out = slice_mut(sensitivity, n_sensitivity, "sensitivity")?;
        Ok(c.inst.directional_derivative(unknowns, knowns, seed, out)?)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetAdjointDerivative(
    c: Fmi3Instance,
    _unknowns: *const Vr,
    _n_unknowns: usize,
    _knowns: *const Vr,
    _n_knowns: usize,
    _seed: *const f64,
    _n_seed: usize,
    _sensitivity: *mut f64,
    _n_sensitivity: usize,
) -> Fmi3Status {
    run(c, "fmi3GetAdjointDerivative", GET, None, |_| {
        Err("adjoint derivatives are not provided (providesAdjointDerivatives=false)".into())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3EnterConfigurationMode(c: Fmi3Instance) -> Fmi3Status {
    run(c, "fmi3EnterConfigurationMode", ANY_MODE, None, |_| {
        Err("the unit has no structural parameters".into())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3ExitConfigurationMode(c: Fmi3Instance) -> Fmi3Status {
    // Configuration mode can never be entered.
    run(c, "fmi3ExitConfigurationMode", 0, None, |_| Ok(()))
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetIntervalDecimal(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    _i: *mut f64,
    _q: *mut c_int,
) -> Fmi3Status {
    run(c, "fmi3GetIntervalDecimal", GET, None, |c| {
        none_of(c, "Clock", vr, nvr)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetIntervalFraction(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    _counters: *mut u64,
    _resolutions: *mut u64,
    _q: *mut c_int,
) -> Fmi3Status {
    run(c, "fmi3GetIntervalFraction", GET, None, |c| {
        none_of(c, "Clock", vr, nvr)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetShiftDecimal(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    _s: *mut f64,
) -> Fmi3Status {
    run(c, "fmi3GetShiftDecimal", GET, None, |c| {
        none_of(c, "Clock", vr, nvr)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetShiftFraction(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    _counters: *mut u64,
    _resolutions: *mut u64,
) -> Fmi3Status {
    run(c, "fmi3GetShiftFraction", GET, None, |c| {
        none_of(c, "Clock", vr, nvr)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetIntervalDecimal(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    _i: *const f64,
) -> Fmi3Status {
    run(c, "fmi3SetIntervalDecimal", SET, None, |c| {
        none_of(c, "Clock", vr, nvr)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetIntervalFraction(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    _counters: *const u64,
    _resolutions: *const u64,
) -> Fmi3Status {
    run(c, "fmi3SetIntervalFraction", SET, None, |c| {
        none_of(c, "Clock", vr, nvr)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetShiftDecimal(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    _s: *const f64,
) -> Fmi3Status {
    run(c, "fmi3SetShiftDecimal", SET, None, |c| {
        none_of(c, "Clock", vr, nvr)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetShiftFraction(
    c: Fmi3Instance,
    vr: *const Vr,
    nvr: usize,
    _counters: *const u64,
    _resolutions: *const u64,
) -> Fmi3Status {
    run(c, "fmi3SetShiftFraction", SET, None, |c| {
        none_of(c, "Clock", vr, nvr)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3EvaluateDiscreteStates(c: Fmi3Instance) -> Fmi3Status {
    // No clocked partitions: nothing to evaluate.
    run(c, "fmi3EvaluateDiscreteStates", E, None, |_| Ok(()))
}

#[no_mangle]
pub unsafe extern "C" fn fmi3UpdateDiscreteStates(
    c: Fmi3Instance,
    discrete_states_need_update: *mut Fmi3Boolean,
    terminate: *mut Fmi3Boolean,
    nominals_changed: *mut Fmi3Boolean,
    values_changed: *mut Fmi3Boolean,
    next_event_time_defined: *mut Fmi3Boolean,
    next_event_time: *mut f64,
) -> Fmi3Status {
    run(c, "fmi3UpdateDiscreteStates", E, None, |c| {
        let next = c.inst.update_discrete()?;
        put(discrete_states_need_update, 0);
        put(terminate, 0);
        put(nominals_changed, 0);
        put(values_changed, 0);
        put(next_event_time_defined, u8::from(next.is_some()));
        put(next_event_time, next.unwrap_or(0.0));
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3EnterContinuousTimeMode(c: Fmi3Instance) -> Fmi3Status {
    run(c, "fmi3EnterContinuousTimeMode", E, ME, |c| {
        c.set_mode(Mode::ContinuousTime);
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3CompletedIntegratorStep(
    c: Fmi3Instance,
    _no_set_prior: Fmi3Boolean,
    enter_event_mode: *mut Fmi3Boolean,
    terminate: *mut Fmi3Boolean,
) -> Fmi3Status {
    run(c, "fmi3CompletedIntegratorStep", C, ME, |_| {
        if enter_event_mode.is_null() || terminate.is_null() {
            return Err("enterEventMode and terminateSimulation must not be NULL".into());
        }
        put(enter_event_mode, 0);
        put(terminate, 0);
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetTime(c: Fmi3Instance, time: f64) -> Fmi3Status {
    run(c, "fmi3SetTime", C, ME, |c| Ok(c.inst.set_time(time)?))
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetContinuousStates(
    c: Fmi3Instance,
    x: *const f64,
    nx: usize,
) -> Fmi3Status {
    run(c, "fmi3SetContinuousStates", C, ME, |c| {
        let x = slice(x, nx, "continuousStates")?;
        Ok(c.inst.set_continuous_states(x)?)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetContinuousStateDerivatives(
    c: Fmi3Instance,
    dx: *mut f64,
    nx: usize,
) -> Fmi3Status {
    run(
        c,
        "fmi3GetContinuousStateDerivatives",
        N | E | C | T | X,
        ME,
        |c| {
            let out = slice_mut(dx, nx, "derivatives")?;
            c.inst.derivatives(out)
        },
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetEventIndicators(
    c: Fmi3Instance,
    z: *mut f64,
    ni: usize,
) -> Fmi3Status {
    run(c, "fmi3GetEventIndicators", N | E | C | T | X, ME, |_| {
        slice_mut(z, ni, "eventIndicators")?;
        if ni != 0 {
            return Err(
                format!("the unit has 0 event indicators, got nEventIndicators = {ni}").into(),
            );
        }
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetContinuousStates(
    c: Fmi3Instance,
    x: *mut f64,
    nx: usize,
) -> Fmi3Status {
    run(c, "fmi3GetContinuousStates", N | E | C | T | X, ME, |c| {
        let out = slice_mut(x, nx, "continuousStates")?;
        Ok(c.inst.continuous_states(out)?)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetNominalsOfContinuousStates(
    c: Fmi3Instance,
    x: *mut f64,
    nx: usize,
) -> Fmi3Status {
    run(
        c,
        "fmi3GetNominalsOfContinuousStates",
        N | E | C | T | X,
        ME,
        |c| {
            let out = slice_mut(x, nx, "nominals")?;
            Ok(c.inst.nominals(out)?)
        },
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetNumberOfEventIndicators(
    c: Fmi3Instance,
    n: *mut usize,
) -> Fmi3Status {
    run(c, "fmi3GetNumberOfEventIndicators", I | E, ME, |_| {
        if n.is_null() {
            return Err("nEventIndicators is NULL".into());
        }
        put(n, 0);
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetNumberOfContinuousStates(
    c: Fmi3Instance,
    n: *mut usize,
) -> Fmi3Status {
    run(c, "fmi3GetNumberOfContinuousStates", I | E, ME, |c| {
        if n.is_null() {
            return Err("nContinuousStates is NULL".into());
        }
        put(n, c.inst.n_states());
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3EnterStepMode(c: Fmi3Instance) -> Fmi3Status {
    // Event mode is never entered by a Co-Simulation instance (hasEventMode=false).
    run(c, "fmi3EnterStepMode", E, CS, |c| {
        c.set_mode(Mode::Step);
        Ok(())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetOutputDerivatives(
    c: Fmi3Instance,
    _vr: *const Vr,
    _nvr: usize,
    _orders: *const i32,
    _values: *mut f64,
    _n: usize,
) -> Fmi3Status {
    run(c, "fmi3GetOutputDerivatives", S | F | T | X, CS, |_| {
        Err("output derivatives are not provided (maxOutputDerivativeOrder=0)".into())
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3DoStep(
    c: Fmi3Instance,
    t: f64,
    h: f64,
    _no_set_prior: Fmi3Boolean,
    event_handling_needed: *mut Fmi3Boolean,
    terminate: *mut Fmi3Boolean,
    early_return: *mut Fmi3Boolean,
    last_successful_time: *mut f64,
) -> Fmi3Status {
    run(c, "fmi3DoStep", S, CS, |c| {
        // A discarded step leaves the instance at its last successful time, still in step
        // mode: the importer may retry with a smaller step, restore a state, or terminate.
        let r = c.inst.do_step(t, h);
        put(event_handling_needed, 0);
        put(terminate, 0);
        put(early_return, 0);
        put(last_successful_time, c.inst.time);
        r
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3ActivateModelPartition(
    c: Fmi3Instance,
    _clock: Vr,
    _t: f64,
) -> Fmi3Status {
    // Only Scheduled Execution instances (never created) have model partitions.
    run(c, "fmi3ActivateModelPartition", 0, None, |_| Ok(()))
}
