//! The Quanser HIL API, loaded at run time: the symbol table and thin safe wrappers, and this
//! backend's only `unsafe`. Nothing of the SDK is linked or committed: the declarations below are
//! written from its public headers (`hil.h`, `quanser_messages.h`, `quanser_types.h`,
//! `quanser_errors.h`), so that the project builds, tests and runs its main job without the SDK.
//!
//! # The symbols resolved, and their C signatures
//!
//! A stand-in library (the tests' board) must export exactly these, with these signatures.
//! Types (`quanser_types.h`, `hil.h`): `t_card` is an opaque pointer (`struct tag_card *`);
//! `t_error` and `t_int32` are `int` (32 bits; an error is negative); `t_uint` and `t_uint32`
//! are `unsigned int`; `t_double` is `double`; `t_boolean` is `char` (0 or 1);
//! `t_digital_state` is an `int` enum: `DIGITAL_STATE_LOW = 0`, `DIGITAL_STATE_HIGH = 1`,
//! `DIGITAL_STATE_TRISTATE = 2`, `DIGITAL_STATE_NO_CHANGE = 3`.
//!
//! From the HIL library (`libhil.so`):
//!
//! ```c
//! t_error hil_open(const char *card_type, const char *card_identifier, t_card *card);
//! t_error hil_close(t_card card);
//! t_error hil_read_encoder(t_card card, const t_uint32 encoder_channels[], t_uint32 num_channels, t_int32 buffer[]);
//! t_error hil_read_analog(t_card card, const t_uint32 analog_channels[], t_uint32 num_channels, t_double buffer[]);
//! t_error hil_write_analog(t_card card, const t_uint32 analog_channels[], t_uint32 num_channels, const t_double buffer[]);
//! t_error hil_read_digital(t_card card, const t_uint32 digital_lines[], t_uint32 num_lines, t_boolean buffer[]);
//! t_error hil_write_digital(t_card card, const t_uint32 digital_lines[], t_uint32 num_lines, const t_boolean buffer[]);
//! t_error hil_set_encoder_counts(t_card card, const t_uint32 encoder_channels[], t_uint32 num_channels, const t_int32 buffer[]);
//! t_error hil_set_digital_directions(t_card card, const t_uint32 digital_inputs[], t_uint32 num_digital_inputs,
//!                                    const t_uint32 digital_outputs[], t_uint32 num_digital_outputs);
//! t_error hil_watchdog_set_analog_expiration_state(t_card card, const t_uint channels[], t_uint num_channels, const t_double voltages[]);
//! t_error hil_watchdog_set_digital_expiration_state(t_card card, const t_uint channels[], t_uint num_channels, const t_digital_state states[]);
//! t_error hil_watchdog_start(t_card card, t_double timeout);   /* timeout in seconds */
//! t_error hil_watchdog_reload(t_card card);                    /* 1: reloaded in time; 0: it had expired */
//! t_error hil_watchdog_stop(t_card card);
//! t_error hil_watchdog_clear(t_card card);                     /* leave the expired ("protected") state */
//! t_error hil_watchdog_is_expired(t_card card);                /* 1: expired; 0: not */
//! ```
//!
//! The error message, from the HIL library when it exports it, else from the messages library
//! (`libquanser_common.so`); `msg_get_error_message` is a macro of `quanser_messages.h` for
//! `msg_get_error_messageA`, so that name is looked up first and the macro's name second:
//!
//! ```c
//! t_error msg_get_error_messageA(const char *locale, t_error error_code, char *buffer, size_t length);
//! ```
//!
//! (`locale` NULL: the current locale; it returns the message's length, or a negative error.)
//!
//! # Per-call I/O, not the task interface
//!
//! The backend uses the immediate I/O calls above, one tick at a time, and not the task interface
//! (`hil_task_*`): the driver's loop keeps its own absolute deadlines and its own watchdog, reads
//! the datagrams between them, and must see each tick's I/O result in that tick to latch a fault;
//! a task would pace the I/O by the card's clock instead and hand the samples over a buffer, one
//! period late. docs/robot-setup.md says how to measure a card's per-call cost and what to do if
//! a USB card cannot keep the period with it.
#![allow(unsafe_code)]

use libloading::Library;
use std::ffi::{c_char, c_double, c_int, c_uint, c_void, CString};
use std::path::{Path, PathBuf};

/// `t_card`: the card's opaque handle.
type CardPtr = *mut c_void;

/// `t_digital_state` (hil.h): the state a digital output takes when the card's watchdog expires.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub enum DigitalState {
    Low = 0,
    High = 1,
    Tristate = 2,
}

type Open = unsafe extern "C" fn(*const c_char, *const c_char, *mut CardPtr) -> c_int;
type OfCard = unsafe extern "C" fn(CardPtr) -> c_int;
type ReadI32 = unsafe extern "C" fn(CardPtr, *const c_uint, c_uint, *mut i32) -> c_int;
type WriteI32 = unsafe extern "C" fn(CardPtr, *const c_uint, c_uint, *const i32) -> c_int;
type ReadF64 = unsafe extern "C" fn(CardPtr, *const c_uint, c_uint, *mut c_double) -> c_int;
type WriteF64 = unsafe extern "C" fn(CardPtr, *const c_uint, c_uint, *const c_double) -> c_int;
type ReadBool = unsafe extern "C" fn(CardPtr, *const c_uint, c_uint, *mut c_char) -> c_int;
type WriteBool = unsafe extern "C" fn(CardPtr, *const c_uint, c_uint, *const c_char) -> c_int;
type Directions =
    unsafe extern "C" fn(CardPtr, *const c_uint, c_uint, *const c_uint, c_uint) -> c_int;
type Start = unsafe extern "C" fn(CardPtr, c_double) -> c_int;
type Message = unsafe extern "C" fn(*const c_char, c_int, *mut c_char, usize) -> c_int;

/// The functions of the HIL API this backend calls, resolved once.
#[derive(Clone, Copy)]
struct Fns {
    open: Open,
    close: OfCard,
    read_encoder: ReadI32,
    read_analog: ReadF64,
    write_analog: WriteF64,
    read_digital: ReadBool,
    write_digital: WriteBool,
    set_encoder_counts: WriteI32,
    set_digital_directions: Directions,
    watchdog_analog: WriteF64,
    watchdog_digital: WriteI32,
    watchdog_start: Start,
    watchdog_reload: OfCard,
    watchdog_stop: OfCard,
    watchdog_clear: OfCard,
    watchdog_is_expired: OfCard,
}

/// Why the HIL API could not be loaded, worded with what to check.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LoadError {
    #[error(
        "cannot load the Quanser HIL library {path}: {why}. Is the Quanser HIL SDK installed \
         (its setup_hil_sdk puts libhil.so in /opt/quanser/hil_sdk/lib)? Give its path as \
         [card] library in the robot file, or in the environment variable FLEXJOINT_HIL_LIBRARY"
    )]
    Library { path: PathBuf, why: String },
    #[error(
        "{path} has no symbol {symbol} ({why}): it is not the Quanser HIL library, or an SDK \
         older than this driver needs"
    )]
    Symbol {
        path: PathBuf,
        symbol: &'static str,
        why: String,
    },
}

/// An error a call of the HIL API returned: its code, and the API's own message for it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{call}: {message} (HIL error {code})")]
pub struct HilError {
    pub call: &'static str,
    pub code: i32,
    pub message: String,
}

/// The loaded HIL API: the libraries (kept loaded while any function of theirs may be called)
/// and the functions resolved from them.
pub struct Api {
    fns: Fns,
    message: Option<Message>,
    /// Why there is no message function, for the errors that then carry only their code.
    no_message: String,
    path: PathBuf,
    // Declared last: dropped after nothing can call into them any more (a `Card` holds the
    // `Api`, and closes its card in its own `drop`, before these fields drop).
    _messages: Option<Library>,
    _hil: Library,
}

/// Resolves one function from `lib` as a plain function pointer of type `T`.
///
/// # Safety
/// `T` must be the function-pointer type of the symbol's C declaration, and the pointer must
/// not be called after `lib` is unloaded.
unsafe fn resolve<T: Copy>(lib: &Library, path: &Path, name: &'static str) -> Result<T, LoadError> {
    let mut c = Vec::with_capacity(name.len() + 1);
    c.extend_from_slice(name.as_bytes());
    c.push(0);
    // SAFETY: the caller guarantees `T` is the symbol's type; the symbol is copied out as a
    // function pointer whose validity the caller ties to `lib`'s lifetime.
    match unsafe { lib.get::<T>(&c) } {
        Ok(s) => Ok(*s),
        Err(e) => Err(LoadError::Symbol {
            path: path.to_owned(),
            symbol: name,
            why: e.to_string(),
        }),
    }
}

impl Api {
    /// Loads the HIL library at `hil`, and the message function from it or, failing that, from
    /// the library at `messages` (a missing messages library costs only the messages' text).
    pub fn load(hil: &Path, messages: Option<&Path>) -> Result<Api, LoadError> {
        // SAFETY: loading a shared library runs its initialisers; the HIL library's are the
        // vendor's own, and the path is the one the operator configured for this purpose.
        let lib = unsafe { Library::new(hil) }.map_err(|e| LoadError::Library {
            path: hil.to_owned(),
            why: e.to_string(),
        })?;
        // SAFETY (every `resolve` below): each type alias is the C declaration of its symbol
        // in the module doc, from hil.h; the pointers live in `Api` beside `_hil`, and are
        // called only while it is loaded.
        let fns = unsafe {
            Fns {
                open: resolve(&lib, hil, "hil_open")?,
                close: resolve(&lib, hil, "hil_close")?,
                read_encoder: resolve(&lib, hil, "hil_read_encoder")?,
                read_analog: resolve(&lib, hil, "hil_read_analog")?,
                write_analog: resolve(&lib, hil, "hil_write_analog")?,
                read_digital: resolve(&lib, hil, "hil_read_digital")?,
                write_digital: resolve(&lib, hil, "hil_write_digital")?,
                set_encoder_counts: resolve(&lib, hil, "hil_set_encoder_counts")?,
                set_digital_directions: resolve(&lib, hil, "hil_set_digital_directions")?,
                watchdog_analog: resolve(&lib, hil, "hil_watchdog_set_analog_expiration_state")?,
                watchdog_digital: resolve(&lib, hil, "hil_watchdog_set_digital_expiration_state")?,
                watchdog_start: resolve(&lib, hil, "hil_watchdog_start")?,
                watchdog_reload: resolve(&lib, hil, "hil_watchdog_reload")?,
                watchdog_stop: resolve(&lib, hil, "hil_watchdog_stop")?,
                watchdog_clear: resolve(&lib, hil, "hil_watchdog_clear")?,
                watchdog_is_expired: resolve(&lib, hil, "hil_watchdog_is_expired")?,
            }
        };
        let from = |l: &Library, p: &Path| {
            // SAFETY: `Message` is msg_get_error_messageA's declaration (quanser_messages.h);
            // the pointer is kept beside the library it came from.
            unsafe {
                resolve::<Message>(l, p, "msg_get_error_messageA")
                    .or_else(|_| resolve::<Message>(l, p, "msg_get_error_message"))
            }
        };
        let mut no_message = String::new();
        let (message, messages_lib) = match from(&lib, hil) {
            Ok(f) => (Some(f), None),
            Err(_) => match messages {
                None => {
                    no_message = format!("{} has no msg_get_error_messageA", hil.display());
                    (None, None)
                }
                Some(mp) => {
                    // SAFETY: as for the HIL library: the vendor's messages library, at the
                    // configured path.
                    match unsafe { Library::new(mp) } {
                        Ok(ml) => match from(&ml, mp) {
                            Ok(f) => (Some(f), Some(ml)),
                            Err(e) => {
                                no_message = e.to_string();
                                (None, None)
                            }
                        },
                        Err(e) => {
                            no_message =
                                format!("cannot load the messages library {}: {e}", mp.display());
                            (None, None)
                        }
                    }
                }
            },
        };
        Ok(Api {
            fns,
            message,
            no_message,
            path: hil.to_owned(),
            _messages: messages_lib,
            _hil: lib,
        })
    }

    /// The library's path, as loaded.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the API's own messages are available, and if not, why.
    pub fn messages(&self) -> Result<(), &str> {
        match self.message {
            Some(_) => Ok(()),
            None => Err(&self.no_message),
        }
    }

    /// The API's message for an error code.
    pub fn message(&self, code: i32) -> String {
        let Some(f) = self.message else {
            return format!("no message text ({})", self.no_message);
        };
        let mut buf = [0 as c_char; 512];
        // SAFETY: `buf` is writable for its whole length, which is passed as `length`; a NULL
        // locale selects the current one (quanser_messages.h).
        let n = unsafe { f(std::ptr::null(), code, buf.as_mut_ptr(), buf.len()) };
        if n < 0 {
            return format!("no message text for this code (the lookup returned {n})");
        }
        // The function writes a NUL-terminated string of at most `length` chars; read up to the
        // first NUL or the buffer's end, whichever comes first.
        let bytes: Vec<u8> = buf
            .iter()
            .take_while(|&&c| c != 0)
            .map(|&c| c as u8)
            .collect();
        String::from_utf8_lossy(&bytes).trim().to_owned()
    }

    fn check(&self, call: &'static str, code: c_int) -> Result<c_int, HilError> {
        if code < 0 {
            Err(HilError {
                call,
                code,
                message: self.message(code),
            })
        } else {
            Ok(code)
        }
    }

    /// Opens a card (`hil_open`).
    pub fn open(self, card_type: &str, identifier: &str) -> Result<Card, HilError> {
        let (Ok(t), Ok(i)) = (CString::new(card_type), CString::new(identifier)) else {
            return Err(HilError {
                call: "hil_open",
                code: 0,
                message: "the card type or identifier contains a NUL byte".into(),
            });
        };
        let mut card: CardPtr = std::ptr::null_mut();
        // SAFETY: both strings are NUL-terminated and outlive the call; `card` is a valid
        // place for the handle.
        let r = unsafe { (self.fns.open)(t.as_ptr(), i.as_ptr(), &mut card) };
        self.check("hil_open", r)?;
        if card.is_null() {
            return Err(HilError {
                call: "hil_open",
                code: 0,
                message: "it succeeded without giving a card handle".into(),
            });
        }
        Ok(Card {
            handle: CardHandle(card),
            api: self,
        })
    }
}

/// The card's handle, owned by one [`Card`].
struct CardHandle(CardPtr);

// SAFETY: the HIL API's card handle is not tied to the thread that opened it; the backend
// moves it to the driver's loop thread once and calls it from that one thread only (the
// `RobotDriver` contract: never from more than one thread, never concurrently).
unsafe impl Send for CardHandle {}

/// An open card: each call one HIL function, its error with the API's message.
pub struct Card {
    handle: CardHandle,
    api: Api,
}

/// The lengths of a channel list and its buffer, as the C calls take them.
fn count(call: &'static str, channels: usize, buffer: usize) -> Result<c_uint, HilError> {
    if channels != buffer || channels > c_uint::MAX as usize {
        return Err(HilError {
            call,
            code: 0,
            message: format!("{channels} channels for a buffer of {buffer}"),
        });
    }
    Ok(channels as c_uint)
}

impl Card {
    pub fn api(&self) -> &Api {
        &self.api
    }

    pub fn read_encoder(&mut self, channels: &[u32], counts: &mut [i32]) -> Result<(), HilError> {
        const CALL: &str = "hil_read_encoder";
        let n = count(CALL, channels.len(), counts.len())?;
        // SAFETY: the card is open; `channels` holds `n` readable and `counts` `n` writable
        // elements of the declared types.
        let r = unsafe {
            (self.api.fns.read_encoder)(self.handle.0, channels.as_ptr(), n, counts.as_mut_ptr())
        };
        self.api.check(CALL, r).map(drop)
    }

    pub fn read_analog(&mut self, channels: &[u32], volts: &mut [f64]) -> Result<(), HilError> {
        const CALL: &str = "hil_read_analog";
        let n = count(CALL, channels.len(), volts.len())?;
        // SAFETY: as for read_encoder, with doubles.
        let r = unsafe {
            (self.api.fns.read_analog)(self.handle.0, channels.as_ptr(), n, volts.as_mut_ptr())
        };
        self.api.check(CALL, r).map(drop)
    }

    pub fn write_analog(&mut self, channels: &[u32], volts: &[f64]) -> Result<(), HilError> {
        const CALL: &str = "hil_write_analog";
        let n = count(CALL, channels.len(), volts.len())?;
        // SAFETY: the card is open; both arrays hold `n` readable elements.
        let r = unsafe {
            (self.api.fns.write_analog)(self.handle.0, channels.as_ptr(), n, volts.as_ptr())
        };
        self.api.check(CALL, r).map(drop)
    }

    pub fn read_digital(&mut self, lines: &[u32], levels: &mut [bool]) -> Result<(), HilError> {
        const CALL: &str = "hil_read_digital";
        let n = count(CALL, lines.len(), levels.len())?;
        let mut raw = vec![0 as c_char; lines.len()];
        // SAFETY: the card is open; `lines` holds `n` readable and `raw` `n` writable chars.
        let r = unsafe {
            (self.api.fns.read_digital)(self.handle.0, lines.as_ptr(), n, raw.as_mut_ptr())
        };
        self.api.check(CALL, r)?;
        for (l, r) in levels.iter_mut().zip(&raw) {
            *l = *r != 0;
        }
        Ok(())
    }

    pub fn write_digital(&mut self, lines: &[u32], levels: &[bool]) -> Result<(), HilError> {
        const CALL: &str = "hil_write_digital";
        let n = count(CALL, lines.len(), levels.len())?;
        let raw: Vec<c_char> = levels.iter().map(|&l| c_char::from(l)).collect();
        // SAFETY: the card is open; both arrays hold `n` readable elements.
        let r =
            unsafe { (self.api.fns.write_digital)(self.handle.0, lines.as_ptr(), n, raw.as_ptr()) };
        self.api.check(CALL, r).map(drop)
    }

    pub fn set_encoder_counts(&mut self, channels: &[u32], counts: &[i32]) -> Result<(), HilError> {
        const CALL: &str = "hil_set_encoder_counts";
        let n = count(CALL, channels.len(), counts.len())?;
        // SAFETY: the card is open; both arrays hold `n` readable elements.
        let r = unsafe {
            (self.api.fns.set_encoder_counts)(self.handle.0, channels.as_ptr(), n, counts.as_ptr())
        };
        self.api.check(CALL, r).map(drop)
    }

    pub fn set_digital_directions(
        &mut self,
        inputs: &[u32],
        outputs: &[u32],
    ) -> Result<(), HilError> {
        const CALL: &str = "hil_set_digital_directions";
        let ni = count(CALL, inputs.len(), inputs.len())?;
        let no = count(CALL, outputs.len(), outputs.len())?;
        // SAFETY: the card is open; each array holds the count passed with it (an empty one is
        // passed with 0 and never read).
        let r = unsafe {
            (self.api.fns.set_digital_directions)(
                self.handle.0,
                inputs.as_ptr(),
                ni,
                outputs.as_ptr(),
                no,
            )
        };
        self.api.check(CALL, r).map(drop)
    }

    pub fn watchdog_set_analog_expiration_state(
        &mut self,
        channels: &[u32],
        volts: &[f64],
    ) -> Result<(), HilError> {
        const CALL: &str = "hil_watchdog_set_analog_expiration_state";
        let n = count(CALL, channels.len(), volts.len())?;
        // SAFETY: the card is open; both arrays hold `n` readable elements.
        let r = unsafe {
            (self.api.fns.watchdog_analog)(self.handle.0, channels.as_ptr(), n, volts.as_ptr())
        };
        self.api.check(CALL, r).map(drop)
    }

    pub fn watchdog_set_digital_expiration_state(
        &mut self,
        lines: &[u32],
        states: &[DigitalState],
    ) -> Result<(), HilError> {
        const CALL: &str = "hil_watchdog_set_digital_expiration_state";
        let n = count(CALL, lines.len(), states.len())?;
        let raw: Vec<i32> = states.iter().map(|&s| s as i32).collect();
        // SAFETY: the card is open; both arrays hold `n` readable elements, `raw` as the C
        // enum's int values.
        let r = unsafe {
            (self.api.fns.watchdog_digital)(self.handle.0, lines.as_ptr(), n, raw.as_ptr())
        };
        self.api.check(CALL, r).map(drop)
    }

    /// Starts the card's watchdog with this timeout (s).
    pub fn watchdog_start(&mut self, timeout: f64) -> Result<(), HilError> {
        // SAFETY: the card is open; the timeout is passed by value.
        let r = unsafe { (self.api.fns.watchdog_start)(self.handle.0, timeout) };
        self.api.check("hil_watchdog_start", r).map(drop)
    }

    /// Reloads the card's watchdog: `Ok(true)` in time, `Ok(false)` if it had expired.
    pub fn watchdog_reload(&mut self) -> Result<bool, HilError> {
        // SAFETY: the card is open.
        let r = unsafe { (self.api.fns.watchdog_reload)(self.handle.0) };
        self.api.check("hil_watchdog_reload", r).map(|r| r != 0)
    }

    pub fn watchdog_stop(&mut self) -> Result<(), HilError> {
        // SAFETY: the card is open.
        let r = unsafe { (self.api.fns.watchdog_stop)(self.handle.0) };
        self.api.check("hil_watchdog_stop", r).map(drop)
    }

    pub fn watchdog_clear(&mut self) -> Result<(), HilError> {
        // SAFETY: the card is open.
        let r = unsafe { (self.api.fns.watchdog_clear)(self.handle.0) };
        self.api.check("hil_watchdog_clear", r).map(drop)
    }

    pub fn watchdog_is_expired(&mut self) -> Result<bool, HilError> {
        // SAFETY: the card is open.
        let r = unsafe { (self.api.fns.watchdog_is_expired)(self.handle.0) };
        self.api.check("hil_watchdog_is_expired", r).map(|r| r != 0)
    }
}

impl Drop for Card {
    fn drop(&mut self) {
        // SAFETY: the handle came from hil_open and is closed once, here; nothing uses it after.
        let _ = unsafe { (self.api.fns.close)(self.handle.0) };
    }
}
