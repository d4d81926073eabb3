//! The C ABI: every exported symbol of the library ([`fmi2`], [`fmi3`], [`fmi3_refused`],
//! [`fmi3_types`]), the C loggers ([`log`]), and the FMI side's only `unsafe` code.
//!
//! # One calling convention
//!
//! Every export is a plain `#[no_mangle] pub extern "C" fn` (cbindgen reads these files and writes
//! `include/flexjoint_fmi2.h` and `include/flexjoint_fmi3.h`), and its body is one call of a
//! function here, generic over the FMI [`Version`]:
//! - [`guard`] checks the instance pointer and the function's allowed states, runs the call under
//!   `catch_unwind`, logs a failure with what to do, and moves the instance to the fatal state on
//!   a model's `Fatal` or a caught panic (the status is what the call did: docs/status-policy.md);
//! - [`slice`], [`string`], [`put`] turn C arguments into Rust values, refusing a
//!   NULL where data is required with a log line;
//! - the shells shared by both versions (values, FMU states, debug logging, instantiation) are
//!   written once below.
//!
//! # Safety
//!
//! The contract of every function is the FMI standard's: a non-null instance pointer is one this
//! library returned from its instantiation function and has not freed, calls on one instance do
//! not overlap, every non-null array holds at least the given number of elements, and every
//! non-null string is NUL-terminated. Within that contract the functions check what can be
//! checked: null pointers, value references, counts, states, values, and whether an instance or
//! FMU-state pointer is one this library made and has not freed (so that a call after a free, a
//! second free, or a foreign pointer gets an error and is never dereferenced). The exports are safe
//! functions (as in rustls-ffi): the pointers they take are the master's, and their validity is
//! the contract above, which no Rust signature can express.
#![allow(unsafe_code)]
#![allow(clippy::not_unsafe_ptr_arg_deref)] // the contract is the FMI standard's (above)
#![deny(unsafe_op_in_unsafe_fn)]

pub mod fmi2;
pub mod fmi3;
pub mod fmi3_refused;
pub mod fmi3_types;
pub mod log;

use crate::fmi::instance::{check_count, CallResult, Instance, SavedState, Version};
use crate::fmi::log::{Log, Sink};
use crate::fmi::model::{self, category, err, InstanceArgs, Logger as _, ModelError, Status};
use crate::fmi::table::{ModelDescription, Vr};
use crate::fmus;
use std::collections::BTreeMap;
use std::ffi::{c_char, c_void, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Mutex, MutexGuard};

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without message".to_owned())
}

/// Runs `f` on the instance behind `c` if `function` is allowed in its state (module docs).
pub(crate) fn guard<V: Version>(
    c: *mut c_void,
    function: &str,
    allowed: u8,
    f: impl FnOnce(&mut Instance<V>) -> CallResult,
) -> Status {
    if !is_live(c, instance::<V>()) {
        // No instance (NULL, freed, or one of the other FMI version), so no logger to tell: the
        // status is all a master gets.
        return Status::Error;
    }
    let inst = c.cast::<Instance<V>>();
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: `c` is a live instance made by this version's instantiation function
        // (checked above), not used concurrently (FMI contract, module docs); the reference
        // lives only for this call.
        let inst = unsafe { &mut *inst };
        inst.check_state(function, allowed)?;
        let r = f(inst);
        if inst.log.enabled(category::CALLS) {
            let s = match &r {
                Ok(s) => format!("{s:?}"),
                Err(e) => format!("{:?}", e.status),
            };
            inst.log
                .log(Status::Ok, category::CALLS, &format!("{function}: {s}"));
        }
        r
    }));
    // SAFETY: as above; the borrow inside the closure has ended.
    let inst = unsafe { &mut *inst };
    match outcome {
        Ok(Ok(s)) => s,
        Ok(Err(e)) => {
            if e.status == Status::Fatal {
                inst.state = V::FATAL;
            }
            inst.log
                .log(e.status, e.category, &format!("{function}: {}", e.message));
            e.status
        }
        Err(p) => {
            inst.state = V::FATAL;
            let msg = format!(
                "{function}: internal error (caught panic: {}); the instance is unusable, free \
                 it and report the message",
                panic_message(p.as_ref())
            );
            // The logger is the master's code; if it unwinds too, there is no one left to tell.
            let _ = catch_unwind(AssertUnwindSafe(|| inst.log.status(Status::Fatal, &msg)));
            Status::Fatal
        }
    }
}

/// A master's array: `*const T` for what it passes in, `*mut T` for what the call writes.
pub(crate) trait CArray<'a>: Copy {
    /// `&'a [T]` or `&'a mut [T]`.
    type Slice;
    fn is_null(self) -> bool;
    fn empty() -> Self::Slice;
    /// # Safety
    /// As [`slice`], with `self` non-null.
    unsafe fn to_slice(self, n: usize) -> Self::Slice;
}

impl<'a, T: 'a> CArray<'a> for *const T {
    type Slice = &'a [T];
    fn is_null(self) -> bool {
        <*const T>::is_null(self)
    }
    fn empty() -> &'a [T] {
        &[]
    }
    unsafe fn to_slice(self, n: usize) -> &'a [T] {
        // SAFETY: the caller's guarantee.
        unsafe { std::slice::from_raw_parts(self, n) }
    }
}

impl<'a, T: 'a> CArray<'a> for *mut T {
    type Slice = &'a mut [T];
    fn is_null(self) -> bool {
        <*mut T>::is_null(self)
    }
    fn empty() -> &'a mut [T] {
        &mut []
    }
    unsafe fn to_slice(self, n: usize) -> &'a mut [T] {
        // SAFETY: the caller's guarantee, with exclusive elements.
        unsafe { std::slice::from_raw_parts_mut(self, n) }
    }
}

/// A C array as a slice (mutable for a `*mut` one); an error for a null pointer with `n > 0`.
///
/// # Safety
/// A non-null `p` points to at least `n` initialized elements, valid and not written through
/// another pointer for `'a`; for a `*mut` one, no other reference to them exists for `'a`.
pub(crate) unsafe fn slice<'a, P: CArray<'a>>(
    p: P,
    n: usize,
    what: &str,
) -> Result<P::Slice, ModelError> {
    if n == 0 {
        return Ok(P::empty());
    }
    if p.is_null() {
        return Err(err(format!("{what} is NULL but its length is {n}")));
    }
    // SAFETY: non-null, and the caller guarantees n elements.
    Ok(unsafe { p.to_slice(n) })
}

/// A C string as `&str`.
///
/// # Safety
/// A non-null `p` is NUL-terminated and valid for `'a`.
pub(crate) unsafe fn string<'a>(p: *const c_char, what: &str) -> Result<&'a str, ModelError> {
    if p.is_null() {
        return Err(err(format!("{what} is NULL")));
    }
    // SAFETY: non-null and NUL-terminated by the caller's guarantee.
    unsafe { CStr::from_ptr(p) }
        .to_str()
        .map_err(|e| err(format!("{what} is not UTF-8: {e}")))
}

/// Writes through an optional out-pointer.
///
/// # Safety
/// A non-null `p` points to a writable `T`.
pub(crate) unsafe fn put<T>(p: *mut T, x: T) {
    if !p.is_null() {
        // SAFETY: non-null and writable by the caller's guarantee.
        unsafe { p.write(x) }
    }
}

// ---------------------------------------------------------------------------------------------
// Instantiation
// ---------------------------------------------------------------------------------------------

/// What a master passes to instantiate, already read from C.
pub(crate) struct Request<'a> {
    /// The standard's function, for messages.
    pub function: &'a str,
    pub name: &'a str,
    /// The GUID or instantiation token, or why it could not be read.
    pub token: Result<&'a str, ModelError>,
    /// The argument that carries it (`fmuGUID`, `instantiationToken`), for messages.
    pub token_argument: &'a str,
    pub resources: &'a str,
    pub logging_on: bool,
}

/// Makes an instance of the model whose token the master gave, or logs through the master's
/// callback why not and returns NULL. `check` refuses what the model cannot do (a Model
/// Exchange request, event mode).
pub(crate) fn instantiate<V: Version>(
    req: Request<'_>,
    sink: impl Fn() -> Option<Box<dyn Sink>>,
    check: impl FnOnce(&ModelDescription) -> Result<(), String>,
) -> *mut c_void {
    let made = catch_unwind(AssertUnwindSafe(|| {
        let fail = |msg: String| {
            Log::new(sink(), true, None).status(Status::Error, &format!("{}: {msg}", req.function));
            None
        };
        if req.name.is_empty() {
            return fail("instanceName is NULL or empty; give the instance a name".into());
        }
        let token = match req.token {
            Ok(t) => t,
            Err(e) => return fail(e.message),
        };
        let Some((entry, desc)) = model::fresh_by_guid(fmus::MODELS, token) else {
            let known: Vec<String> = fmus::MODELS
                .iter()
                .map(|m| {
                    let d = m.fresh_description();
                    format!("{} {}", d.model_identifier, d.guid)
                })
                .collect();
            return fail(format!(
                "{} {token} matches no model of this library (it has: {}); the FMU's binary and \
                 modelDescription.xml come from different builds: rebuild the FMU with \
                 `cargo run --release -- fmu`",
                req.token_argument,
                known.join(", ")
            ));
        };
        if let Err(msg) = check(&desc) {
            return fail(msg);
        }
        let log = Log::new(sink(), req.logging_on, Some(&desc));
        let args = InstanceArgs {
            instance_name: req.name,
            resource_location: req.resources,
        };
        match (entry.instantiate)(&args, &log) {
            Ok(model) => Some(Box::new(Instance::<V>::new(desc, model, log))),
            Err(e) => fail(e.message),
        }
    }));
    match made {
        Ok(Some(inst)) => {
            let c = Box::into_raw(inst).cast::<c_void>();
            live().insert(c as usize, instance::<V>());
            c
        }
        _ => std::ptr::null_mut(),
    }
}

/// Frees an instance (a NULL is ignored, as the standard asks).
pub(crate) fn free<V: Version>(c: *mut c_void) {
    if !take(c, instance::<V>()) {
        // NULL (the standard's no-op), freed before, or not this version's: nothing to free.
        return;
    }
    let _ = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: it was live, so made by this version's instantiation and not freed; it has
        // just left the live set, so this is its only free.
        drop(unsafe { Box::from_raw(c.cast::<Instance<V>>()) });
    }));
}

/// What this library has handed the master and not yet taken back, by address: its instances,
/// with the FMI version that made each, and its FMU states. A pointer the master passes is
/// dereferenced only as what this map says it is, so that a call after fmiXFreeInstance, a
/// second free, an FMI 2.0 instance in an FMI 3.0 call, a freed or foreign FMU state, or a state
/// where the address of its variable belongs gets an error (a free does nothing) and no crash.
static LIVE: Mutex<BTreeMap<usize, Handle>> = Mutex::new(BTreeMap::new());

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Handle {
    /// An instance, with its version's prefix.
    Instance(&'static str),
    State,
}

fn live() -> MutexGuard<'static, BTreeMap<usize, Handle>> {
    // Each use is one insert, remove or lookup: a panic cannot leave the map half-changed.
    LIVE.lock().unwrap_or_else(|e| e.into_inner())
}

fn is_live(p: *const c_void, what: Handle) -> bool {
    live().get(&(p as usize)) == Some(&what)
}

/// Takes `p` out of the map if it is `what` there; true if it was.
fn take(p: *const c_void, what: Handle) -> bool {
    let mut live = live();
    let live_as_what = live.get(&(p as usize)) == Some(&what);
    if live_as_what {
        live.remove(&(p as usize));
        if live.is_empty() {
            // An emptied map still holds its node; a new one holds nothing, so that a library
            // unloaded with nothing live leaves nothing on the heap.
            *live = BTreeMap::new();
        }
    }
    live_as_what
}

fn instance<V: Version>() -> Handle {
    Handle::Instance(V::PREFIX)
}

pub(crate) fn set_debug_logging<V: Version>(
    c: *mut c_void,
    function: &str,
    allowed: u8,
    on: bool,
    n: usize,
    categories: *const *const c_char,
) -> Status {
    guard::<V>(c, function, allowed, |inst| {
        // SAFETY: FMI contract: `categories` holds n strings.
        let cats = unsafe { slice(categories, n, "categories") }?;
        let mut names = Vec::with_capacity(cats.len());
        for &p in cats {
            // SAFETY: each element is a NUL-terminated string (FMI contract).
            names.push(unsafe { string(p, "a category") }?);
        }
        inst.set_debug_logging(on, &names)
    })
}

// ---------------------------------------------------------------------------------------------
// Values. FMI 2.0 passes one count for value references and values; FMI 3.0 two, which must be
// equal for scalar variables (`n_values`; FMI 2.0 passes `nvr` again).
// ---------------------------------------------------------------------------------------------

/// A get or a set: `access` reads into the master's `values` (a `*mut` array) or writes from
/// them (a `*const` one) at the checked value references; it is one of [`Instance`]'s typed
/// getters and setters, or [`set_c_strings`].
pub(crate) fn access<'a, V: Version, P: CArray<'a>>(
    c: *mut c_void,
    function: &str,
    allowed: u8,
    (vr, nvr): (*const Vr, usize),
    (values, n_values): (P, usize),
    access: impl FnOnce(&mut Instance<V>, &[Vr], P::Slice) -> CallResult,
) -> Status {
    guard::<V>(c, function, allowed, |inst| {
        check_count(nvr, n_values)?;
        // SAFETY: FMI contract (module docs): the arrays hold `nvr` and `n_values` elements.
        let (vrs, vals) = unsafe {
            (
                slice(vr, nvr, V::VR_ARRAY)?,
                slice(values, n_values, V::VALUE_ARRAY)?,
            )
        };
        access(inst, vrs, vals)
    })
}

/// Writes Strings given as C strings.
pub(crate) fn set_c_strings<V: Version>(
    inst: &mut Instance<V>,
    vrs: &[Vr],
    ptrs: &[*const c_char],
) -> CallResult {
    let mut strings = Vec::with_capacity(ptrs.len());
    for &p in ptrs {
        // SAFETY: each element is NUL-terminated (FMI contract).
        strings.push(unsafe { string(p, &format!("a {} string", V::VALUE_ARRAY)) }?);
    }
    inst.set_strings(vrs, &strings)
}

// ---------------------------------------------------------------------------------------------
// FMU states: an `fmiXFMUstate` is a `Box<SavedState>` made here; the master's variable holding
// one is reused by later gets (FMI 2.0 and 3.0 alike). A pointer the master passes as a state is
// dereferenced only if `LIVE` holds it as one: a freed state or a foreign pointer gets an error,
// not a crash. A state passed to
// fmiXFreeFMUstate where the address of its variable belongs (as fmusim's FMU-state files do) is
// freed, with a warning in the log.
// ---------------------------------------------------------------------------------------------

fn not_live<V: Version>(what: &str) -> ModelError {
    err(format!(
        "{what} is not an {1}{0} of this FMU that is still alive (it was freed, or never came \
         from {1}Get{0} or a deserialization); pass one that is",
        V::FMU_STATE_WORD,
        V::PREFIX
    ))
}

/// The refusal of a state passed where the address of the variable holding it belongs.
fn state_for_slot<V: Version>() -> ModelError {
    err(format!(
        "{0} points to an {1}{0} itself, not to the variable holding one; pass the variable's \
         address (&{0})",
        V::FMU_STATE_WORD,
        V::PREFIX
    ))
}

/// [`guard`] for the FMU-state calls, which first need the capability they use: `serialize`
/// for canSerializeFMUstate, otherwise canGetAndSetFMUstate.
fn state_guard<V: Version>(
    c: *mut c_void,
    function: &str,
    allowed: u8,
    serialize: bool,
    f: impl FnOnce(&mut Instance<V>) -> CallResult,
) -> Status {
    guard::<V>(c, function, allowed, |inst| {
        inst.check_state_capability(function, serialize)?;
        f(inst)
    })
}

fn null_slot<V: Version>() -> ModelError {
    err(format!(
        "{0} is NULL; pass the address of an {1}{0}",
        V::FMU_STATE_WORD,
        V::PREFIX
    ))
}

/// Stores `bytes` in the master's FMU-state variable `slot`: a new state when it holds NULL, the
/// state it holds overwritten otherwise.
///
/// # Safety
/// A non-null `slot` that is not itself a live state points to the master's variable.
unsafe fn store<V: Version>(slot: *mut *mut c_void, bytes: Vec<u8>) -> Result<(), ModelError> {
    if slot.is_null() {
        return Err(null_slot::<V>());
    }
    if is_live(slot.cast(), Handle::State) {
        return Err(state_for_slot::<V>());
    }
    // SAFETY: non-null pointer to the master's variable (the caller's guarantee).
    let slot = unsafe { &mut *slot };
    if slot.is_null() {
        let state = Box::into_raw(Box::new(SavedState { bytes }));
        live().insert(state as usize, Handle::State);
        *slot = state.cast();
    } else if is_live(*slot, Handle::State) {
        // SAFETY: a live state: made by this library with Box::into_raw and not freed; the
        // standard lets the master pass it again to be overwritten.
        unsafe { &mut *slot.cast::<SavedState>() }.bytes = bytes;
    } else {
        return Err(not_live::<V>(&format!("*{}", V::FMU_STATE_WORD)));
    }
    Ok(())
}

/// The saved state behind a master's FMU-state value; `null` says what a NULL one means.
///
/// # Safety
/// The reference is not held past the call it was made for: a live state is freed only by the
/// master's fmiXFreeFMUstate, which does not overlap that call (FMI contract).
unsafe fn saved<'a, V: Version>(p: *mut c_void, null: &str) -> Result<&'a SavedState, ModelError> {
    if p.is_null() {
        return Err(err(null.to_owned()));
    }
    if !is_live(p, Handle::State) {
        return Err(not_live::<V>(V::FMU_STATE_WORD));
    }
    // SAFETY: a live state: made by this library with Box::into_raw and not freed; it stays
    // alive while the reference is used (the caller's guarantee).
    Ok(unsafe { &*p.cast::<SavedState>() })
}

pub(crate) fn get_fmu_state<V: Version>(
    c: *mut c_void,
    function: &str,
    allowed: u8,
    slot: *mut *mut c_void,
) -> Status {
    state_guard::<V>(c, function, allowed, false, |inst| {
        // SAFETY: FMI contract: the master's variable (what it holds is checked).
        unsafe { store::<V>(slot, inst.serialize()) }?;
        Ok(Status::Ok)
    })
}

pub(crate) fn set_fmu_state<V: Version>(
    c: *mut c_void,
    function: &str,
    allowed: u8,
    state: *mut c_void,
) -> Status {
    state_guard::<V>(c, function, allowed, false, |inst| {
        let what = format!(
            "{0} is NULL; pass one from {1}Get{0}",
            V::FMU_STATE_WORD,
            V::PREFIX
        );
        // SAFETY: used within this call only.
        inst.restore(&unsafe { saved::<V>(state, &what) }?.bytes)
    })
}

pub(crate) fn free_fmu_state<V: Version>(
    c: *mut c_void,
    function: &str,
    allowed: u8,
    slot: *mut *mut c_void,
) -> Status {
    state_guard::<V>(c, function, allowed, false, |inst| {
        if slot.is_null() {
            return Err(null_slot::<V>());
        }
        if take(slot.cast(), Handle::State) {
            // The state itself where the address of its variable belongs: what to free is not
            // in doubt, so it is freed, and the master is told (fmusim does this).
            // SAFETY: it was live, so made by this library with Box::into_raw and not freed; it
            // has just left the live set, so this is its only free.
            drop(unsafe { Box::from_raw(slot.cast::<SavedState>()) });
            inst.log.log(
                Status::Warning,
                category::WARNING,
                &format!(
                    "{function}: {}; freed it, but the variable still holds its old value",
                    state_for_slot::<V>().message
                ),
            );
            return Ok(Status::Ok);
        }
        // SAFETY: non-null and not a state: the master's variable (FMI contract).
        let slot = unsafe { &mut *slot };
        if slot.is_null() {
            return Ok(Status::Ok);
        }
        if !take(*slot, Handle::State) {
            return Err(not_live::<V>(&format!("*{}", V::FMU_STATE_WORD)));
        }
        // SAFETY: it was live, so made by this library with Box::into_raw and not freed; it has
        // just left the live set, so this is its only free.
        drop(unsafe { Box::from_raw(slot.cast::<SavedState>()) });
        *slot = std::ptr::null_mut();
        Ok(Status::Ok)
    })
}

pub(crate) fn serialized_fmu_state_size<V: Version>(
    c: *mut c_void,
    function: &str,
    allowed: u8,
    state: *mut c_void,
    size: *mut usize,
) -> Status {
    state_guard::<V>(c, function, allowed, true, |_| {
        if size.is_null() {
            return Err(err(format!("{} or size is NULL", V::FMU_STATE_WORD)));
        }
        let what = format!("{} or size is NULL", V::FMU_STATE_WORD);
        // SAFETY: used within this call only.
        let n = unsafe { saved::<V>(state, &what) }?.bytes.len();
        // SAFETY: non-null: the master's variable (FMI contract).
        unsafe { put(size, n) };
        Ok(Status::Ok)
    })
}

pub(crate) fn serialize_fmu_state<V: Version>(
    c: *mut c_void,
    function: &str,
    allowed: u8,
    state: *mut c_void,
    (out, size): (*mut u8, usize),
) -> Status {
    state_guard::<V>(c, function, allowed, true, |_| {
        let null = format!("{} is NULL", V::FMU_STATE_WORD);
        // SAFETY: used within this call only.
        let bytes = &unsafe { saved::<V>(state, &null) }?.bytes;
        if size < bytes.len() {
            return Err(err(format!(
                "size = {size}, but the state needs {} bytes (ask {}Serialized{}Size)",
                bytes.len(),
                V::PREFIX,
                V::FMU_STATE_WORD
            )));
        }
        // SAFETY: the master's buffer of `size` bytes (FMI contract).
        let out = unsafe { slice(out, size, "serializedState") }?;
        out[..bytes.len()].copy_from_slice(bytes);
        Ok(Status::Ok)
    })
}

pub(crate) fn deserialize_fmu_state<V: Version>(
    c: *mut c_void,
    function: &str,
    allowed: u8,
    (data, size): (*const u8, usize),
    slot: *mut *mut c_void,
) -> Status {
    state_guard::<V>(c, function, allowed, true, |inst| {
        if slot.is_null() {
            return Err(null_slot::<V>());
        }
        // SAFETY: the master's buffer of `size` bytes (FMI contract).
        let bytes = unsafe { slice(data, size, "serializedState") }?;
        inst.check_serialized(bytes)?;
        // SAFETY: FMI contract: the master's variable (what it holds is checked).
        unsafe { store::<V>(slot, bytes.to_vec()) }?;
        Ok(Status::Ok)
    })
}

#[cfg(test)]
mod tests;
