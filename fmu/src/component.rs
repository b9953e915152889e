//! The C-facing instance shared by both FMI shells: pointer validation, the per-function
//! state-machine check, logging through the importer's callback (which may be NULL),
//! and the panic barrier every exported function goes through.

use crate::instance::{Instance, Interface, Mode};
use crate::model::StepError;
use crate::model::VarType;
use crate::spec::LOG_CATEGORIES;
use crate::xml::FmiVersion;
use std::cell::UnsafeCell;
use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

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

/// Where log messages go: the importer's callback, the instance name, the category switches.
/// Shared by the instance and the C-facing slot, so a call refused because the instance is
/// busy can still be logged (the switches are atomics for that reason).
pub struct LogSink {
    pub name: CString,
    logger: Logger,
    /// One switch per entry of [`LOG_CATEGORIES`].
    log_on: [AtomicBool; LOG_CATEGORIES.len()],
}

// SAFETY: the logger callback and its environment pointer are the importer's, handed over
// for calls from whichever thread calls the FMU (the standard's logger contract); the sink
// only reads them, and its switches are atomics.
unsafe impl Send for LogSink {}
unsafe impl Sync for LogSink {}

const CAT_EVENTS: usize = 0;
const CAT_CALLS: usize = 1;

impl LogSink {
    pub fn log(&self, status: Status, msg: &str) {
        let cat = match status {
            Status::Ok => CAT_EVENTS,
            Status::Warning => 2,
            Status::Discard => 3,
            Status::Error => 4,
            Status::Fatal => 5,
        };
        if self.log_on[cat].load(Ordering::Relaxed) {
            self.logger
                .send(&self.name, status, LOG_CATEGORIES[cat].0, msg);
        }
    }
}

pub struct Component {
    pub version: FmiVersion,
    pub inst: Instance,
    pub sink: Arc<LogSink>,
    /// FMI2 CS: whether the last DoStep was discarded (fmi2GetStatus).
    pub last_step_discarded: bool,
    /// Owner key of the FMU states this instance hands out (see [`states`]).
    id: u64,
}

/// The block an `fmi2Component` / `fmi3Instance` points to. `magic` tells a live instance of
/// this library and FMI version from other pointers; `busy` is the per-instance try-lock
/// that turns concurrent (or re-entrant) calls into errors instead of data races.
struct Slot {
    magic: AtomicU64,
    busy: AtomicBool,
    sink: Arc<LogSink>,
    comp: UnsafeCell<Component>,
}

const MAGIC_V2: u64 = 0x524f_5450_454e_4632; // "ROTPENF2"
const MAGIC_V3: u64 = 0x524f_5450_454e_4633; // "ROTPENF3"

fn magic(version: FmiVersion) -> u64 {
    match version {
        FmiVersion::V2 => MAGIC_V2,
        FmiVersion::V3 => MAGIC_V3,
    }
}

/// Holds a slot's `busy` flag; released on drop (also when a panic unwinds through it).
struct Busy<'a>(&'a AtomicBool);

impl Drop for Busy<'_> {
    fn drop(&mut self) {
        self.0.store(false, Ordering::Release);
    }
}

impl Slot {
    /// The slot behind an importer's pointer, if it is a live instance of this version.
    ///
    /// # Safety
    /// `p` must be NULL or a pointer this library returned; NULL, misaligned and foreign
    /// pointers (wrong magic) are rejected, a freed one only as long as its memory still
    /// holds the cleared magic.
    unsafe fn from_ptr<'a>(p: *mut c_void, version: FmiVersion) -> Option<&'a Slot> {
        let p = p as *const Slot;
        if p.is_null() || !p.is_aligned() {
            return None;
        }
        let s = &*p;
        (s.magic.load(Ordering::Acquire) == magic(version)).then_some(s)
    }

    fn try_lock(&self) -> Option<Busy<'_>> {
        self.busy
            .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
            .ok()
            .map(|_| Busy(&self.busy))
    }
}

/// The refusal logged when a call finds its instance busy.
fn busy_message(fname: &str) -> String {
    format!(
        "{fname}: refused: another call on this instance is still running (from another \
         thread, or from inside a callback); the functions of one FMU instance must not be \
         called concurrently"
    )
}

static NEXT_ID: AtomicU64 = AtomicU64::new(1);

impl Component {
    pub fn new(
        version: FmiVersion,
        inst: Instance,
        name: CString,
        logger: Logger,
        logging_on: bool,
    ) -> Self {
        let log_on = std::array::from_fn(|i| {
            AtomicBool::new(if i == CAT_EVENTS || i == CAT_CALLS {
                logging_on
            } else {
                true
            })
        });
        Self {
            version,
            inst,
            sink: Arc::new(LogSink {
                name,
                logger,
                log_on,
            }),
            last_step_discarded: false,
            id: NEXT_ID.fetch_add(1, Ordering::Relaxed),
        }
    }

    /// Frees an instance returned by [`Component::into_raw`] and every FMU state it handed
    /// out. Refused (logged, nothing freed) while another call on the instance is running.
    ///
    /// # Safety
    /// As for [`call`].
    pub unsafe fn free(p: *mut c_void, version: FmiVersion, fname: &str) {
        let Some(slot) = Slot::from_ptr(p, version) else {
            return;
        };
        let Some(busy) = slot.try_lock() else {
            slot.sink.log(
                Status::Error,
                &format!("{}; the instance is not freed", busy_message(fname)),
            );
            return;
        };
        slot.magic.store(0, Ordering::Release);
        states::release_owner((*slot.comp.get()).id);
        // Never released: a call that read the magic just before it was cleared finds the
        // instance busy rather than getting it while it is dropped.
        std::mem::forget(busy);
        drop(Box::from_raw(p as *mut Slot));
    }

    pub fn into_raw(self) -> *mut c_void {
        let slot = Box::new(Slot {
            magic: AtomicU64::new(magic(self.version)),
            busy: AtomicBool::new(false),
            sink: Arc::clone(&self.sink),
            comp: UnsafeCell::new(self),
        });
        Box::into_raw(slot) as *mut c_void
    }

    pub fn log(&self, status: Status, msg: &str) {
        self.sink.log(status, msg);
    }

    pub fn log_event(&self, msg: &str) {
        self.log(Status::Ok, msg);
    }

    fn log_call(&self, fname: &str) {
        if self.sink.log_on[CAT_CALLS].load(Ordering::Relaxed) {
            self.sink.logger.send(
                &self.sink.name,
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
            idx = (0..LOG_CATEGORIES.len()).collect();
        }
        for i in idx {
            self.sink.log_on[i].store(on, Ordering::Relaxed);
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
        // SAFETY: see Slot::from_ptr; NULL and foreign pointers are rejected.
        let Some(slot) = Slot::from_ptr(p, version) else {
            return Status::Error;
        };
        let Some(_busy) = slot.try_lock() else {
            slot.sink.log(Status::Error, &busy_message(fname));
            return Status::Error;
        };
        // SAFETY: the try-lock makes this the only reference to the component.
        let c = &mut *slot.comp.get();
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

/// Values per get/set call held on the stack; a longer call gets a buffer allocated fallibly
/// (a length no array can have is an error, not an allocation failure, which aborts).
const STACK_VALUES: usize = 32;

/// Runs `f` on a zeroed scratch buffer of `n` values: on the stack for the few values a
/// master passes before and after every step (no allocation on that path), else on the heap.
fn with_scratch<R>(n: usize, f: impl FnOnce(&mut [f64]) -> R) -> Result<R, String> {
    let mut stack = [0.0; STACK_VALUES];
    if n <= STACK_VALUES {
        return Ok(f(&mut stack[..n]));
    }
    let mut heap = Vec::new();
    heap.try_reserve_exact(n)
        .map_err(|_| format!("{n} values do not fit in memory (is the length right?)"))?;
    heap.resize(n, 0.0);
    Ok(f(&mut heap))
}

/// GetReal/GetInteger/...: the values of `vrs` of type `ty`, converted into `out`.
pub fn get_values<T>(
    inst: &mut Instance,
    ty: VarType,
    vrs: &[u32],
    out: &mut [T],
    conv: impl Fn(f64) -> T,
) -> Result<(), String> {
    with_scratch(vrs.len(), |buf| {
        inst.get(ty, vrs, buf)?;
        for (o, &x) in out.iter_mut().zip(buf.iter()) {
            *o = conv(x);
        }
        Ok(())
    })?
}

/// SetReal/SetInteger/...: `src`, converted, into the variables `vrs` of type `ty`.
pub fn set_values<T: Copy>(
    inst: &mut Instance,
    ty: VarType,
    vrs: &[u32],
    src: &[T],
    conv: impl Fn(T) -> f64,
) -> Result<(), String> {
    with_scratch(src.len(), |buf| {
        for (d, &x) in buf.iter_mut().zip(src) {
            *d = conv(x);
        }
        inst.set(ty, vrs, buf)
    })?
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

/// The FMU states handed out, by handle. A handle is the address of a ticket in a static,
/// zeroed region that is never written: readable memory (so a handle passed where an
/// instance belongs fails the instance's magic check instead of faulting), but never
/// dereferenced as a state. The importer's `fmiFMUState` values are looked up here, so a
/// foreign, freed, misaligned or forged value is an error, not a crash. Tickets are handed out
/// round-robin, so a handle recurs only after 65536 newer states. Each state belongs to the
/// instance that handed it out and is freed with it; any instance of the same unit and
/// interface type may set it (the standard does not tie an FMU state to its instance, and
/// its contents are checked on every set).
pub mod states {
    use super::*;
    use std::collections::HashMap;
    use std::sync::{Mutex, MutexGuard};

    struct Entry {
        owner: u64,
        bytes: Vec<u8>,
    }

    fn table() -> MutexGuard<'static, HashMap<usize, Entry>> {
        static TABLE: OnceLock<Mutex<HashMap<usize, Entry>>> = OnceLock::new();
        TABLE
            .get_or_init(Default::default)
            .lock()
            .unwrap_or_else(|e| e.into_inner())
    }

    /// At most this many states are alive at once (a clean error beyond).
    pub const MAX_LIVE: usize = 1 << 16;

    #[repr(align(16))]
    struct Ticket(#[allow(dead_code)] AtomicU64, #[allow(dead_code)] AtomicU64);

    // Atomics: interior mutability puts the zeroed region in .bss, not in the file.
    static TICKETS: [Ticket; MAX_LIVE] =
        [const { Ticket(AtomicU64::new(0), AtomicU64::new(0)) }; MAX_LIVE];
    static NEXT: AtomicUsize = AtomicUsize::new(0);

    fn new_handle(live: &HashMap<usize, Entry>) -> Result<usize, String> {
        for _ in 0..MAX_LIVE {
            let i = NEXT.fetch_add(1, Ordering::Relaxed) % MAX_LIVE;
            let h = std::ptr::addr_of!(TICKETS[i]) as usize;
            if !live.contains_key(&h) {
                return Ok(h);
            }
        }
        Err(format!(
            "{MAX_LIVE} FMU states are alive; free some (fmiFreeFMUState) first"
        ))
    }

    const UNKNOWN: &str = "not an FMU state of this library: never handed out, already freed \
                           (also when its instance was freed), or not the state itself";

    fn key(s: *mut c_void) -> Result<usize, String> {
        if s.is_null() {
            return Err("the FMU state is NULL".into());
        }
        Ok(s as usize)
    }

    /// A copy of a live state's bytes.
    pub fn bytes(s: *mut c_void) -> Result<Vec<u8>, String> {
        let k = key(s)?;
        table()
            .get(&k)
            .map(|e| e.bytes.clone())
            .ok_or_else(|| format!("{k:#x} is {UNKNOWN}"))
    }

    pub fn size(s: *mut c_void) -> Result<usize, String> {
        let k = key(s)?;
        table()
            .get(&k)
            .map(|e| e.bytes.len())
            .ok_or_else(|| format!("{k:#x} is {UNKNOWN}"))
    }

    /// A new state owned by `owner`, or `bytes` stored into the live state `into`.
    pub fn store(owner: u64, into: *mut c_void, bytes: Vec<u8>) -> Result<*mut c_void, String> {
        let mut t = table();
        if into.is_null() {
            let h = new_handle(&t)?;
            t.insert(h, Entry { owner, bytes });
            return Ok(h as *mut c_void);
        }
        let k = into as usize;
        match t.get_mut(&k) {
            Some(e) => {
                e.bytes = bytes;
                Ok(into)
            }
            None => Err(format!(
                "*FMUState = {k:#x} is {UNKNOWN}; pass NULL to get a new state"
            )),
        }
    }

    pub fn free(s: *mut c_void) -> Result<(), String> {
        let k = key(s)?;
        table()
            .remove(&k)
            .map(|_| ())
            .ok_or_else(|| format!("{k:#x} is {UNKNOWN}"))
    }

    /// Whether `p` is itself a live state (an importer passed the state where a pointer to
    /// it belongs).
    pub fn is_live(p: *const c_void) -> bool {
        table().contains_key(&(p as usize))
    }

    /// Frees every state `owner` handed out (its instance is being freed).
    pub fn release_owner(owner: u64) {
        table().retain(|_, e| e.owner != owner);
    }

    #[cfg(test)]
    pub fn live_of(owner: u64) -> usize {
        table().values().filter(|e| e.owner == owner).count()
    }
}

/// Shared implementations of the FMU-state functions (identical in FMI 2 and 3).
pub mod state {
    use super::*;

    /// The importer's `fmiFMUState*` argument, checked: not NULL, aligned, and not a state
    /// handle itself (fmusim passes the state where the standard has a pointer to it).
    fn out_pointer(p: *mut *mut c_void, what: &str) -> Result<(), String> {
        if p.is_null() {
            return Err(format!("{what} is NULL"));
        }
        if !p.is_aligned() {
            return Err(format!("{what} = {p:p} is misaligned"));
        }
        if states::is_live(p as *const c_void) {
            return Err(format!(
                "{what} = {p:p} is an FMU state, not a pointer to one (pass &state)"
            ));
        }
        Ok(())
    }

    /// # Safety
    /// `out` must be NULL or point to a readable and writable `fmiFMUState`.
    pub unsafe fn get(c: &mut Component, out: *mut *mut c_void) -> CallResult {
        out_pointer(out, "the FMU state pointer")?;
        let h = states::store(c.id, *out, c.inst.serialize())?;
        *out = h;
        Ok(())
    }

    pub fn set(c: &mut Component, s: *mut c_void) -> CallResult {
        c.inst.deserialize(&states::bytes(s)?)?;
        Ok(())
    }

    /// # Safety
    /// `s` must be NULL or point to a readable and writable `fmiFMUState`.
    pub unsafe fn free(s: *mut *mut c_void) -> CallResult {
        out_pointer(s, "the FMU state pointer")?;
        if (*s).is_null() {
            return Ok(());
        }
        states::free(*s)?;
        *s = std::ptr::null_mut();
        Ok(())
    }

    /// # Safety
    /// `size` must be NULL or writable.
    pub unsafe fn size(s: *mut c_void, size: *mut usize) -> CallResult {
        let n = states::size(s)?;
        if size.is_null() || !size.is_aligned() {
            return Err("size is NULL".into());
        }
        *size = n;
        Ok(())
    }

    /// # Safety
    /// `buf` must be NULL or `n` writable bytes.
    pub unsafe fn serialize(s: *mut c_void, buf: *mut u8, n: usize) -> CallResult {
        let bytes = states::bytes(s)?;
        if n != bytes.len() {
            return Err(format!(
                "buffer size {n} differs from the serialized size {}",
                bytes.len()
            )
            .into());
        }
        slice_mut(buf, n, "serializedState")?.copy_from_slice(&bytes);
        Ok(())
    }

    /// Checks the bytes against the instance's unit, then stores them as a new FMU state.
    ///
    /// # Safety
    /// `buf` must be NULL or `n` readable bytes; `out` NULL or a readable and writable
    /// `fmiFMUState`.
    pub unsafe fn deserialize(
        c: &mut Component,
        buf: *const u8,
        n: usize,
        out: *mut *mut c_void,
    ) -> CallResult {
        // The size first: a wrong one is refused before a byte is read.
        let want = c.inst.serialized_size();
        if n != want {
            return Err(format!(
                "size {n}: an FMU state of {} ({:?}) has {want} bytes",
                c.inst.spec.name(),
                c.inst.interface
            )
            .into());
        }
        let bytes = slice(buf, n, "serializedState")?;
        out_pointer(out, "the FMU state pointer")?;
        // Validate by restoring into a scratch instance of the same unit.
        let mut probe = Instance::new(c.inst.spec, c.inst.interface);
        probe.deserialize(bytes)?;
        let h = states::store(c.id, *out, bytes.to_vec())?;
        *out = h;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::by_name;

    #[test]
    fn get_and_set_convert_few_values_on_the_stack_and_many_on_the_heap() {
        let mut inst = Instance::new(
            by_name("RotpenClosedLoop").unwrap(),
            Interface::CoSimulation,
        );
        let reals: Vec<u32> = (0..inst.spec.vars.len())
            .filter(|&i| inst.spec.vars[i].ty == VarType::Real)
            .map(|i| i as u32)
            .collect();
        assert!(reals.len() > STACK_VALUES, "the heap path is exercised");
        for n in [1, STACK_VALUES, reals.len()] {
            let mut out = vec![f32::NAN; n];
            get_values(&mut inst, VarType::Real, &reals[..n], &mut out, |x| {
                x as f32
            })
            .unwrap();
            let mut want = vec![0.0; n];
            inst.get(VarType::Real, &reals[..n], &mut want).unwrap();
            assert!(
                out.iter().zip(&want).all(|(a, b)| *a == *b as f32),
                "n = {n}"
            );
        }
        let settable = reals
            .iter()
            .copied()
            .find(|&k| {
                inst.set(VarType::Real, &[k], &[inst.vals.var[k as usize]])
                    .is_ok()
            })
            .unwrap();
        set_values(&mut inst, VarType::Real, &[settable], &[0.5f32], f64::from).unwrap();
        assert_eq!(inst.vals.var[settable as usize], 0.5);
        let before = inst.vals.clone();
        // A refused value in a long call writes nothing.
        let many: Vec<u32> = vec![settable; STACK_VALUES + 1];
        let mut vals = vec![0.0; many.len()];
        vals[STACK_VALUES] = f64::NAN;
        assert!(set_values(&mut inst, VarType::Real, &many, &vals, |x| x).is_err());
        assert_eq!(inst.vals.var, before.var);
    }

    #[test]
    fn state_handles_are_looked_up_never_dereferenced_and_die_with_their_owner() {
        let (a, b) = (
            NEXT_ID.fetch_add(1, Ordering::Relaxed),
            NEXT_ID.fetch_add(1, Ordering::Relaxed),
        );
        let s1 = states::store(a, std::ptr::null_mut(), vec![1, 2, 3]).unwrap();
        let s2 = states::store(a, std::ptr::null_mut(), vec![4]).unwrap();
        let s3 = states::store(b, std::ptr::null_mut(), vec![5]).unwrap();
        assert!(!s1.is_null() && s1 != s2 && s2 != s3);
        assert_eq!(states::bytes(s1).unwrap(), [1, 2, 3]);
        assert_eq!(
            states::store(b, s1, vec![9]).unwrap(),
            s1,
            "reused in place"
        );
        assert_eq!(states::size(s1).unwrap(), 1);
        // Values that were never handed out, or no longer are: errors, whatever they point to.
        let local = 0u64;
        for p in [
            std::ptr::addr_of!(local) as *mut c_void,
            std::ptr::dangling_mut(),
        ] {
            assert!(states::bytes(p).is_err() && states::free(p).is_err());
            assert!(states::store(a, p, vec![]).is_err());
        }
        assert!(states::bytes(std::ptr::null_mut())
            .unwrap_err()
            .contains("NULL"));
        states::free(s2).unwrap();
        assert!(states::free(s2).is_err(), "double free");
        assert_eq!((states::live_of(a), states::live_of(b)), (1, 1));
        states::release_owner(a);
        assert!(states::bytes(s1).is_err());
        assert_eq!(states::bytes(s3).unwrap(), [5]);
        states::release_owner(b);
        let s4 = states::store(a, std::ptr::null_mut(), vec![]).unwrap();
        assert!(
            ![s1, s2, s3].contains(&s4),
            "handles recur only after MAX_LIVE newer states"
        );
        states::free(s4).unwrap();
    }
}
