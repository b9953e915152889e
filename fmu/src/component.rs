//! The C-facing instance shared by both FMI shells: pointer validation, the per-function
//! state-machine check, logging through the importer's callback (which may be NULL),
//! and the panic barrier every exported function goes through.

use crate::instance::{Instance, Interface, Mode};
use crate::model::StepError;
use crate::spec::LOG_CATEGORIES;
use crate::xml::FmiVersion;
use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};

/// fmi2Status / fmi3Status (same numbering).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
#[repr(C)]
pub enum Status {
    Ok = 0,
    Warning = 1,
    Discard = 2,
    Error = 3,
    Fatal = 4,
}

/// fmi2CallbackLogger (variadic: the message is a printf format).
pub type Fmi2Logger =
    unsafe extern "C" fn(*mut c_void, *const c_char, c_int, *const c_char, *const c_char, ...);
/// fmi3LogMessageCallback.
pub type Fmi3Logger = unsafe extern "C" fn(*mut c_void, c_int, *const c_char, *const c_char);

#[derive(Clone, Copy)]
pub enum Logger {
    None,
    Fmi2(Fmi2Logger, *mut c_void),
    Fmi3(Fmi3Logger, *mut c_void),
}

impl Logger {
    /// Sends one message; `%` is escaped for the printf-style FMI 2 logger.
    pub fn send(&self, name: &CStr, status: Status, category: &str, msg: &str) {
        let clean = |s: &str| CString::new(s.replace('\0', " ")).unwrap_or_default();
        let cat = clean(category);
        match *self {
            Logger::None => {}
            Logger::Fmi2(f, env) => {
                let m = clean(&msg.replace('%', "%%"));
                // SAFETY: the importer passed this callback for exactly this use.
                unsafe {
                    f(
                        env,
                        name.as_ptr(),
                        status as c_int,
                        cat.as_ptr(),
                        m.as_ptr(),
                    )
                }
            }
            Logger::Fmi3(f, env) => {
                let m = clean(msg);
                // SAFETY: as above.
                unsafe { f(env, status as c_int, cat.as_ptr(), m.as_ptr()) }
            }
        }
    }
}

const MAGIC: u64 = 0x524f_5450_454e_464d; // "ROTPENFM"

pub struct Component {
    magic: u64,
    pub version: FmiVersion,
    pub inst: Instance,
    pub name: CString,
    logger: Logger,
    /// One switch per entry of [`LOG_CATEGORIES`].
    log_on: [bool; LOG_CATEGORIES.len()],
    /// FMI2 CS: whether the last DoStep was discarded (fmi2GetStatus).
    pub last_step_discarded: bool,
}

const CAT_EVENTS: usize = 0;
const CAT_CALLS: usize = 1;

impl Component {
    pub fn new(
        version: FmiVersion,
        inst: Instance,
        name: CString,
        logger: Logger,
        logging_on: bool,
    ) -> Box<Self> {
        let mut log_on = [true; LOG_CATEGORIES.len()];
        log_on[CAT_EVENTS] = logging_on;
        log_on[CAT_CALLS] = logging_on;
        Box::new(Self {
            magic: MAGIC,
            version,
            inst,
            name,
            logger,
            log_on,
            last_step_discarded: false,
        })
    }

    /// The component behind an importer's pointer, if it is a live one of this version.
    ///
    /// # Safety
    /// `p` must be NULL or a pointer this library returned and that was not freed; other
    /// pointers are rejected where they can be detected (NULL, misaligned, wrong magic).
    pub unsafe fn from_ptr<'a>(p: *mut c_void, version: FmiVersion) -> Option<&'a mut Component> {
        let p = p as *mut Component;
        if p.is_null() || !p.is_aligned() {
            return None;
        }
        let c = &mut *p;
        (c.magic == MAGIC && c.version == version).then_some(c)
    }

    /// Frees a component returned by [`Component::into_raw`].
    ///
    /// # Safety
    /// As for [`Component::from_ptr`].
    pub unsafe fn free(p: *mut c_void, version: FmiVersion) {
        if let Some(c) = Self::from_ptr(p, version) {
            c.magic = 0;
            drop(Box::from_raw(c as *mut Component));
        }
    }

    pub fn into_raw(self: Box<Self>) -> *mut c_void {
        Box::into_raw(self) as *mut c_void
    }

    pub fn log(&self, status: Status, msg: &str) {
        let cat = match status {
            Status::Ok => CAT_EVENTS,
            Status::Warning => 2,
            Status::Discard => 3,
            Status::Error => 4,
            Status::Fatal => 5,
        };
        if self.log_on[cat] {
            self.logger
                .send(&self.name, status, LOG_CATEGORIES[cat].0, msg);
        }
    }

    pub fn log_event(&self, msg: &str) {
        self.log(Status::Ok, msg);
    }

    fn log_call(&self, fname: &str) {
        if self.log_on[CAT_CALLS] {
            self.logger.send(
                &self.name,
                Status::Ok,
                LOG_CATEGORIES[CAT_CALLS].0,
                &format!("{fname} (mode {:?})", self.inst.mode),
            );
        }
    }

    /// SetDebugLogging: `categories` empty means all of them.
    pub fn set_debug_logging(&mut self, on: bool, categories: &[String]) -> Result<(), String> {
        let mut idx = Vec::new();
        for c in categories {
            match LOG_CATEGORIES.iter().position(|(n, _)| n == c) {
                Some(i) => idx.push(i),
                None => {
                    let known: Vec<&str> = LOG_CATEGORIES.iter().map(|c| c.0).collect();
                    return Err(format!("unknown log category {c:?}; known: {known:?}"));
                }
            }
        }
        if categories.is_empty() {
            self.log_on = [on; LOG_CATEGORIES.len()];
        } else {
            for i in idx {
                self.log_on[i] = on;
            }
        }
        Ok(())
    }

    pub fn set_mode(&mut self, mode: Mode) {
        if mode != self.inst.mode {
            self.log_event(&format!("{:?} -> {mode:?}", self.inst.mode));
            self.inst.mode = mode;
        }
    }
}

impl From<String> for StepError {
    fn from(s: String) -> Self {
        StepError::Error(s)
    }
}

impl From<&str> for StepError {
    fn from(s: &str) -> Self {
        StepError::Error(s.to_string())
    }
}

pub type CallResult = Result<(), StepError>;

/// The body of every exported function that takes an instance: validates the pointer,
/// checks the state machine (`allowed` is a mask of [`Mode::bit`]s) and the interface type,
/// runs `f` behind a panic barrier and logs any failure with the function's name.
///
/// # Safety
/// `p` must be NULL or a pointer returned by this library's instantiate functions.
pub unsafe fn call(
    p: *mut c_void,
    version: FmiVersion,
    fname: &str,
    allowed: u32,
    interface: Option<Interface>,
    f: impl FnOnce(&mut Component) -> CallResult,
) -> Status {
    let outer = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: see Component::from_ptr; NULL and foreign pointers are rejected.
        let Some(c) = Component::from_ptr(p, version) else {
            return Status::Error;
        };
        c.log_call(fname);
        if let Some(iface) = interface {
            if c.inst.interface != iface {
                c.log(
                    Status::Error,
                    &format!(
                        "{fname}: not available for a {:?} instance",
                        c.inst.interface
                    ),
                );
                return Status::Error;
            }
        }
        if allowed & c.inst.mode.bit() == 0 {
            c.log(
                Status::Error,
                &format!("{fname}: not allowed in mode {:?}", c.inst.mode),
            );
            return Status::Error;
        }
        match catch_unwind(AssertUnwindSafe(|| f(&mut *c))) {
            Ok(Ok(())) => Status::Ok,
            Ok(Err(StepError::Discard(m))) => {
                c.log(Status::Discard, &format!("{fname}: {m}"));
                Status::Discard
            }
            Ok(Err(StepError::Error(m))) => {
                c.log(Status::Error, &format!("{fname}: {m}"));
                Status::Error
            }
            Err(_) => {
                c.inst.mode = Mode::Error;
                c.log(
                    Status::Fatal,
                    &format!(
                        "{fname}: internal error (panic caught); only reset or free are possible"
                    ),
                );
                Status::Error
            }
        }
    }));
    outer.unwrap_or(Status::Fatal)
}

/// An importer's array as a slice: NULL is accepted only with length 0.
///
/// # Safety
/// A non-NULL `p` must point to `n` readable elements.
pub unsafe fn slice<'a, T>(p: *const T, n: usize, what: &str) -> Result<&'a [T], String> {
    if n == 0 {
        return Ok(&[]);
    }
    if p.is_null() {
        return Err(format!("{what} is NULL but its length is {n}"));
    }
    if !p.is_aligned() || n > isize::MAX as usize / std::mem::size_of::<T>().max(1) {
        return Err(format!("{what}: invalid pointer or length {n}"));
    }
    Ok(std::slice::from_raw_parts(p, n))
}

/// Mutable counterpart of [`slice`].
///
/// # Safety
/// A non-NULL `p` must point to `n` writable elements.
pub unsafe fn slice_mut<'a, T>(p: *mut T, n: usize, what: &str) -> Result<&'a mut [T], String> {
    if n == 0 {
        return Ok(&mut []);
    }
    if p.is_null() {
        return Err(format!("{what} is NULL but its length is {n}"));
    }
    if !p.is_aligned() || n > isize::MAX as usize / std::mem::size_of::<T>().max(1) {
        return Err(format!("{what}: invalid pointer or length {n}"));
    }
    Ok(std::slice::from_raw_parts_mut(p, n))
}

/// A C string argument, copied; NULL or invalid UTF-8 is an error naming the argument.
///
/// # Safety
/// A non-NULL `p` must point to a NUL-terminated string.
pub unsafe fn string(p: *const c_char, what: &str) -> Result<String, String> {
    if p.is_null() {
        return Err(format!("{what} is NULL"));
    }
    CStr::from_ptr(p)
        .to_str()
        .map(str::to_string)
        .map_err(|_| format!("{what} is not valid UTF-8"))
}

/// Writes through an out-pointer if it is not NULL.
///
/// # Safety
/// A non-NULL `p` must be writable.
pub unsafe fn put<T>(p: *mut T, v: T) {
    if !p.is_null() && p.is_aligned() {
        p.write(v);
    }
}

/// The opaque FMU state handed to importers: a serialized instance state.
pub struct FmuState {
    magic: u64,
    pub bytes: Vec<u8>,
}

const STATE_MAGIC: u64 = 0x524f_5450_5354_4154;

impl FmuState {
    pub fn into_raw(bytes: Vec<u8>) -> *mut c_void {
        Box::into_raw(Box::new(FmuState {
            magic: STATE_MAGIC,
            bytes,
        })) as *mut c_void
    }

    /// # Safety
    /// `p` must be NULL or a state this library returned and that was not freed.
    pub unsafe fn from_ptr<'a>(p: *mut c_void) -> Result<&'a mut FmuState, String> {
        let p = p as *mut FmuState;
        if p.is_null() {
            return Err("the FMU state is NULL".into());
        }
        if !p.is_aligned() || (*p).magic != STATE_MAGIC {
            return Err("not an FMU state of this library (or already freed)".into());
        }
        Ok(&mut *p)
    }

    /// # Safety
    /// As for [`FmuState::from_ptr`].
    pub unsafe fn free(p: *mut c_void) -> Result<(), String> {
        let s = Self::from_ptr(p)?;
        s.magic = 0;
        drop(Box::from_raw(s as *mut FmuState));
        Ok(())
    }
}

/// Shared implementations of the FMU-state functions (identical in FMI 2 and 3).
pub mod state {
    use super::*;

    /// # Safety
    /// `out` must be NULL or writable; `*out` NULL or a live FMU state.
    pub unsafe fn get(c: &mut Component, out: *mut *mut c_void) -> CallResult {
        if out.is_null() || !out.is_aligned() {
            return Err("the FMU state pointer is NULL".into());
        }
        let bytes = c.inst.serialize();
        if (*out).is_null() {
            *out = FmuState::into_raw(bytes);
        } else {
            FmuState::from_ptr(*out)?.bytes = bytes;
        }
        Ok(())
    }

    /// # Safety
    /// `s` must be NULL or a live FMU state.
    pub unsafe fn set(c: &mut Component, s: *mut c_void) -> CallResult {
        let bytes = FmuState::from_ptr(s)?.bytes.clone();
        c.inst.deserialize(&bytes)?;
        Ok(())
    }

    /// # Safety
    /// `s` must be NULL or point to NULL or a live FMU state.
    pub unsafe fn free(s: *mut *mut c_void) -> CallResult {
        if s.is_null() || !s.is_aligned() {
            return Err("the FMU state pointer is NULL".into());
        }
        if (*s).is_null() {
            return Ok(());
        }
        FmuState::free(*s)?;
        *s = std::ptr::null_mut();
        Ok(())
    }

    /// # Safety
    /// As above; `size` must be NULL or writable.
    pub unsafe fn size(s: *mut c_void, size: *mut usize) -> CallResult {
        let n = FmuState::from_ptr(s)?.bytes.len();
        if size.is_null() || !size.is_aligned() {
            return Err("size is NULL".into());
        }
        *size = n;
        Ok(())
    }

    /// # Safety
    /// `buf` must be NULL or `n` writable bytes.
    pub unsafe fn serialize(s: *mut c_void, buf: *mut u8, n: usize) -> CallResult {
        let st = FmuState::from_ptr(s)?;
        if n != st.bytes.len() {
            return Err(format!(
                "buffer size {n} differs from the serialized size {}",
                st.bytes.len()
            )
            .into());
        }
        slice_mut(buf, n, "serializedState")?.copy_from_slice(&st.bytes);
        Ok(())
    }

    /// Checks the bytes against the instance's unit, then stores them as a new FMU state.
    ///
    /// # Safety
    /// `buf` must be NULL or `n` readable bytes; `out` NULL or writable.
    pub unsafe fn deserialize(
        c: &mut Component,
        buf: *const u8,
        n: usize,
        out: *mut *mut c_void,
    ) -> CallResult {
        let bytes = slice(buf, n, "serializedState")?.to_vec();
        if out.is_null() || !out.is_aligned() {
            return Err("the FMU state pointer is NULL".into());
        }
        // Validate by restoring into a scratch instance of the same unit.
        let mut probe = Instance::new(c.inst.spec, c.inst.interface);
        probe.deserialize(&bytes)?;
        if (*out).is_null() {
            *out = FmuState::into_raw(bytes);
        } else {
            FmuState::from_ptr(*out)?.bytes = bytes;
        }
        Ok(())
    }
}
