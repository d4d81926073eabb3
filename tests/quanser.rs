//! The Quanser backend without hardware: the stand-in card (tests/standin/hil_standin.c, built
//! here with gcc) and its board process (examples/standin_board.rs), which simulates the arm
//! behind the card with the project's reference plant and records every call.
//!
//! - the card on its own, through its C ABI (libloading): every call the backend makes, its
//!   conversions against the board's wiring, its refusals and messages, and its watchdog, which
//!   expires on the board's clock when a killed client stops reloading it;
//! - the runner's `run FILE --hil`, against `flexjoint driver --sim`.
//!
//! Timing is never asserted tightly: the watchdog's expiry is checked against its timeout with
//! slack for a loaded machine, and the measured figures are printed.

mod common;
use common::TempDir;

use std::ffi::{c_char, c_double, c_int, c_uint, c_void, CStr, CString};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// This build's folder (target/release): the test binary is in its deps/.
fn build_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().parent().unwrap().to_owned()
}

/// The stand-in card, compiled once per test process into the build's folder.
fn standin_library() -> &'static Path {
    static LIB: OnceLock<PathBuf> = OnceLock::new();
    LIB.get_or_init(|| {
        let dir = build_dir().join("standin");
        std::fs::create_dir_all(&dir).unwrap();
        // One file per test process, moved into place: another process's test may be loading
        // the one before.
        let out = dir.join(format!("libhil_standin-{}.so", std::process::id()));
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/standin/hil_standin.c");
        let status = Command::new("gcc")
            .args([
                "-shared",
                "-fPIC",
                "-O2",
                "-Wall",
                "-Werror",
                "-fvisibility=hidden",
            ])
            .arg("-o")
            .arg(&out)
            .arg(&src)
            .status()
            .expect("gcc (scripts/test.sh installs it)");
        assert!(status.success(), "gcc failed on {}", src.display());
        let lib = dir.join("libhil_standin.so");
        std::fs::rename(&out, &lib).unwrap();
        lib
    })
}

/// The board process's binary: the example that `cargo test --release` builds; a targeted run
/// (`--test quanser`) builds it here.
fn board_binary() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let bin = build_dir().join("examples/standin_board");
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/standin_board.rs");
        let stale = |b: &Path| {
            let t = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
            t(b).is_none() || t(b) < t(&src)
        };
        if stale(&bin) {
            let status = Command::new(env!("CARGO"))
                .args(["build", "--release", "--example", "standin_board"])
                .current_dir(env!("CARGO_MANIFEST_DIR"))
                .status()
                .unwrap();
            assert!(status.success(), "cargo build --example standin_board");
        }
        bin
    })
}

// The rig of these tests: the paper's arm wired to a card with 8 channels of each kind, joint 1
// on a current amplifier, joint 2 on a voltage amplifier, with negative signs on joint 2's
// encoders and drive, so that every conversion has a sign and a mode to get wrong. The board's
// wiring (board_toml) and the driver's robot file (robot_toml) are written from these numbers.
const CARD: &str = "q8_usb";
const CARD_ID: &str = "0";
const THETA_0: [f64; 2] = [0.0, std::f64::consts::FRAC_PI_2];
/// Encoders: [motor, link] channels of each joint, counts per revolution of the shaft they sit
/// on (the motor's before the gear) and their signs.
const ENC_CHANNEL: [[u32; 2]; 2] = [[0, 1], [2, 3]];
const ENC_CPR: f64 = 4096.0;
const ENC_SIGN: [[f64; 2]; 2] = [[1.0, 1.0], [-1.0, -1.0]];
const GEAR: [f64; 2] = [100.0, 50.0];
/// Counts per revolution of θ_M (after the gear) and of q, as the board counts them.
const ENC_COUNTS: [[f64; 2]; 2] = [[ENC_CPR * GEAR[0], ENC_CPR], [ENC_CPR * GEAR[1], ENC_CPR]];
const OUT_CHANNEL: [u32; 2] = [0, 1];
const AMP_GAIN: [f64; 2] = [0.5, 1.0];
const K_T: [f64; 2] = [0.0993, 0.0502];
const EFFICIENCY: [f64; 2] = [0.9, 0.85];
const RESISTANCE: f64 = 3.9;
const K_M: f64 = 0.0502;
const TORQUE_SIGN: [f64; 2] = [1.0, -1.0];
const ENABLE_LINE: u32 = 0;
const ESTOP_LINE: u32 = 1;
const FORCE_CHANNELS: [u32; 3] = [2, 3, 4];
/// The board's volts per newton (sensor frame); the robot file's calibration is its inverse.
const VOLTS_PER_NEWTON: [[f64; 2]; 3] = [[0.1, 0.02], [-0.03, 0.12], [0.01, 0.0]];
const FORCE_BIAS: [f64; 3] = [0.05, -0.02, 0.0];
const MOUNTING: f64 = 0.3;
/// The card's watchdog in the robot file, in driver periods of 1 ms: longer than the shipped
/// file's 5, since the tests share 2 cores with builds and other tests, where a driver's tick is
/// now and then 10 ms late; the expiry is what is measured, not its length.
const CARD_WATCHDOG_PERIODS: u32 = 30;

fn board_toml() -> String {
    board_toml_with(&[])
}

/// The board, with a hand that pushes as `push` says from the arming on.
fn board_toml_with(push: &[flexjoint::closed_loop::PushSegment]) -> String {
    let joint = |i: usize| {
        format!(
            "[[joints]]\nmotor_encoder = {}\nmotor_counts = {:?}\nmotor_sign = {:?}\n\
             link_encoder = {}\nlink_counts = {:?}\nlink_sign = {:?}\noutput = {}\n\
             amplifier = \"{}\"\namp_gain = {:?}\nk_t = {:?}\ngear = {:?}\nefficiency = {:?}\n\
             resistance = {RESISTANCE:?}\nk_m = {K_M:?}\ntorque_sign = {:?}\n",
            ENC_CHANNEL[i][0],
            ENC_COUNTS[i][0],
            ENC_SIGN[i][0],
            ENC_CHANNEL[i][1],
            ENC_COUNTS[i][1],
            ENC_SIGN[i][1],
            OUT_CHANNEL[i],
            ["current", "voltage"][i],
            AMP_GAIN[i],
            K_T[i],
            GEAR[i],
            EFFICIENCY[i],
            TORQUE_SIGN[i],
        )
    };
    let hand: String = push
        .iter()
        .map(|p| {
            format!(
                "[[hand]]\nstart = {:?}\nend = {:?}\nforce = {:?}\nramp = {:?}\n",
                p.start, p.end, p.force, p.ramp
            )
        })
        .collect();
    format!(
        "card_type = \"{CARD}\"\ncard_identifier = \"{CARD_ID}\"\ntheta_0 = {THETA_0:?}\n\
         enable_line = {ENABLE_LINE}\nestop_line = {ESTOP_LINE}\n\n{}\n{}\n{hand}\n[force]\n\
         channels = {FORCE_CHANNELS:?}\nvolts_per_newton = {VOLTS_PER_NEWTON:?}\n\
         mounting = {MOUNTING:?}\nbias = {FORCE_BIAS:?}\n",
        joint(0),
        joint(1)
    )
}

/// The robot file's calibration rows for F_x and F_y: the left inverse of the board's volts per
/// newton, C = (GᵀG)⁻¹Gᵀ, so that C·G = I.
fn calibration_matrix() -> [[f64; 3]; 2] {
    let g = nalgebra::Matrix3x2::from_fn(|r, c| VOLTS_PER_NEWTON[r][c]);
    let c = (g.transpose() * g).try_inverse().unwrap() * g.transpose();
    std::array::from_fn(|r| std::array::from_fn(|k| c[(r, k)]))
}

/// The driver's robot file (src/hil/quanser/config.rs) for the board of [`board_toml`].
fn robot_toml() -> String {
    let joint = |i: usize| {
        let voltage = i == 1;
        format!(
            "[[joint]]\nname = \"joint {}\"\ngear_ratio = {:?}\ncalibration = {:?}\n\
             [joint.motor_encoder]\nchannel = {}\ncounts_per_rev = {ENC_CPR:?}\nsign = {:?}\n\
             after_gear = false\n[joint.link_encoder]\nchannel = {}\ncounts_per_rev = \
             {ENC_CPR:?}\nsign = {:?}\n[joint.drive]\nchannel = {}\nmode = \"{}\"\nsign = {:?}\n\
             gain = {:?}\ntorque_constant = {:?}\nefficiency = {:?}\n{}output_range = \
             [-10.0, 10.0]\ntorque_limit = 25.0\n",
            i + 1,
            GEAR[i],
            THETA_0[i],
            ENC_CHANNEL[i][0],
            ENC_SIGN[i][0],
            ENC_CHANNEL[i][1],
            ENC_SIGN[i][1],
            OUT_CHANNEL[i],
            if voltage { "voltage" } else { "current" },
            TORQUE_SIGN[i],
            AMP_GAIN[i],
            K_T[i],
            EFFICIENCY[i],
            if voltage {
                format!("resistance = {RESISTANCE:?}\nback_emf = {K_M:?}\n")
            } else {
                String::new()
            },
        )
    };
    let m = calibration_matrix();
    format!(
        "name = \"stand-in 2-DOF serial flexible joint\"\n[card]\ntype = \"{CARD}\"\n\
         identifier = \"{CARD_ID}\"\nwatchdog_periods = {CARD_WATCHDOG_PERIODS}\n\n{}\n{}\n\
         [amplifier]\nenable_line = {ENABLE_LINE}\nenable_level = \"high\"\n\
         expiration_state = \"tristate\"\nestop_line = {ESTOP_LINE}\nestop_level = \"low\"\n\
         [force]\nchannels = {FORCE_CHANNELS:?}\nmatrix = [{:?}, {:?}]\nmounting_angle = \
         {MOUNTING:?}\ntare_samples = 100\n",
        joint(0),
        joint(1),
        m[0],
        m[1]
    )
}

/// The torque after the gear that volts `v` on joint i's output make at motor velocity
/// `dtheta_m` (after the gear), by the amplifier models of examples/standin_board.rs.
fn torque_of(i: usize, v: f64, dtheta_m: f64) -> f64 {
    let s = TORQUE_SIGN[i];
    let current = if i == 0 {
        AMP_GAIN[0] * v
    } else {
        (AMP_GAIN[1] * v - K_M * GEAR[1] * s * dtheta_m) / RESISTANCE
    };
    s * EFFICIENCY[i] * GEAR[i] * K_T[i] * current
}

/// A running board process; killed and reaped when dropped.
struct Board {
    child: Child,
    socket: PathBuf,
    log: PathBuf,
    _dir: TempDir,
}

impl Board {
    fn start(name: &str) -> Board {
        Self::start_with(name, &board_toml())
    }

    fn start_with(name: &str, toml: &str) -> Board {
        let dir = TempDir::new(name);
        let config = dir.0.join("board.toml");
        std::fs::write(&config, toml).unwrap();
        let socket = dir.0.join("board.sock");
        let log = dir.0.join("board.log");
        let mut child = Command::new(board_binary())
            .arg("--config")
            .arg(&config)
            .arg("--socket")
            .arg(&socket)
            .arg("--log")
            .arg(&log)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("the board process");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        assert!(line.contains("listening"), "board: {line:?}");
        Board {
            child,
            socket,
            log,
            _dir: dir,
        }
    }

    /// One control line (`ctl ...`); its answer after the result.
    fn ctl(&self, cmd: &str) -> String {
        let mut s = UnixStream::connect(&self.socket).unwrap();
        s.write_all(format!("ctl {cmd}\n").as_bytes()).unwrap();
        let mut line = String::new();
        BufReader::new(s).read_line(&mut line).unwrap();
        let line = line.trim_end();
        let (result, rest) = line.split_once(' ').unwrap_or((line, ""));
        assert_eq!(result, "0", "ctl {cmd}: {line}");
        rest.to_owned()
    }

    fn state(&self) -> serde_json::Value {
        serde_json::from_str(&self.ctl("state")).unwrap()
    }

    /// The recorded calls and events, one per line.
    fn log(&self) -> Vec<String> {
        std::fs::read_to_string(&self.log)
            .unwrap()
            .lines()
            .map(str::to_owned)
            .collect()
    }
}

impl Drop for Board {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

type Card = *mut c_void;

/// The HIL API as the stand-in exports it, by the public headers' signatures.
struct Hil {
    _lib: libloading::Library,
    open: unsafe extern "C" fn(*const c_char, *const c_char, *mut Card) -> c_int,
    close: unsafe extern "C" fn(Card) -> c_int,
    read_encoder: unsafe extern "C" fn(Card, *const c_uint, c_uint, *mut i32) -> c_int,
    read_analog: unsafe extern "C" fn(Card, *const c_uint, c_uint, *mut c_double) -> c_int,
    write_analog: unsafe extern "C" fn(Card, *const c_uint, c_uint, *const c_double) -> c_int,
    read_digital: unsafe extern "C" fn(Card, *const c_uint, c_uint, *mut c_char) -> c_int,
    write_digital: unsafe extern "C" fn(Card, *const c_uint, c_uint, *const c_char) -> c_int,
    set_encoder_counts: unsafe extern "C" fn(Card, *const c_uint, c_uint, *const i32) -> c_int,
    set_digital_directions:
        unsafe extern "C" fn(Card, *const c_uint, c_uint, *const c_uint, c_uint) -> c_int,
    wd_analog: unsafe extern "C" fn(Card, *const c_uint, c_uint, *const c_double) -> c_int,
    wd_digital: unsafe extern "C" fn(Card, *const c_uint, c_uint, *const c_int) -> c_int,
    wd_start: unsafe extern "C" fn(Card, c_double) -> c_int,
    wd_reload: unsafe extern "C" fn(Card) -> c_int,
    wd_stop: unsafe extern "C" fn(Card) -> c_int,
    wd_clear: unsafe extern "C" fn(Card) -> c_int,
    wd_is_expired: unsafe extern "C" fn(Card) -> c_int,
    message: unsafe extern "C" fn(*const c_char, c_int, *mut c_char, usize) -> c_int,
}

impl Hil {
    fn load() -> Hil {
        // SAFETY: the stand-in is this test's own C file; loading it runs no initializer.
        let lib = unsafe { libloading::Library::new(standin_library()) }.unwrap();
        macro_rules! sym {
            ($name:literal) => {
                // SAFETY: the types are hil.h's signatures, which hil_standin.c defines.
                *unsafe { lib.get($name) }.unwrap()
            };
        }
        Hil {
            open: sym!(b"hil_open"),
            close: sym!(b"hil_close"),
            read_encoder: sym!(b"hil_read_encoder"),
            read_analog: sym!(b"hil_read_analog"),
            write_analog: sym!(b"hil_write_analog"),
            read_digital: sym!(b"hil_read_digital"),
            write_digital: sym!(b"hil_write_digital"),
            set_encoder_counts: sym!(b"hil_set_encoder_counts"),
            set_digital_directions: sym!(b"hil_set_digital_directions"),
            wd_analog: sym!(b"hil_watchdog_set_analog_expiration_state"),
            wd_digital: sym!(b"hil_watchdog_set_digital_expiration_state"),
            wd_start: sym!(b"hil_watchdog_start"),
            wd_reload: sym!(b"hil_watchdog_reload"),
            wd_stop: sym!(b"hil_watchdog_stop"),
            wd_clear: sym!(b"hil_watchdog_clear"),
            wd_is_expired: sym!(b"hil_watchdog_is_expired"),
            message: sym!(b"msg_get_error_message"),
            _lib: lib,
        }
    }

    fn msg(&self, code: c_int) -> String {
        let mut buf = [0 as c_char; 512];
        // SAFETY: the buffer and its length are this frame's.
        let n = unsafe { (self.message)(std::ptr::null(), code, buf.as_mut_ptr(), buf.len()) };
        assert!(n >= 0, "msg_get_error_message({code}) = {n}");
        // SAFETY: msg_get_error_message NUL-terminates within the buffer.
        unsafe { CStr::from_ptr(buf.as_ptr()) }
            .to_string_lossy()
            .into_owned()
    }

    /// hil_open against the board at `socket` (the stand-in reads FLEXJOINT_STANDIN_SOCKET at
    /// each open; the tests that open cards run one at a time, [`serial`]).
    fn open_at(&self, socket: &Path, ty: &str, id: &str) -> Result<Card, c_int> {
        std::env::set_var("FLEXJOINT_STANDIN_SOCKET", socket);
        let (ty, id) = (CString::new(ty).unwrap(), CString::new(id).unwrap());
        let mut card: Card = std::ptr::null_mut();
        // SAFETY: valid C strings and an out-pointer of this frame.
        let r = unsafe { (self.open)(ty.as_ptr(), id.as_ptr(), &mut card) };
        if r < 0 {
            Err(r)
        } else {
            Ok(card)
        }
    }
}

/// Every call below passes a card from `open_at` and slices of the lengths it names.
macro_rules! hil {
    ($api:expr, $f:ident($($a:expr),*)) => {
        // SAFETY: a card that hil_open returned and not closed; pointers and lengths of slices.
        unsafe { ($api.$f)($($a),*) }
    };
}

/// The sessions run one at a time: their drivers, boards and co-simulations run at SCHED_FIFO,
/// and side by side on 2 cores they would make each other miss the periods they measure.
fn paced() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// The tests that set FLEXJOINT_STANDIN_SOCKET in this process run one at a time.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// The counter's arithmetic (examples/standin_board.rs): ⌊raw − raw_set + ½⌋ + set, with
/// raw = sign·angle·counts/2π.
fn expected_counts(angle: f64, at_set: f64, counts: f64, sign: f64, set: i32) -> i32 {
    let raw = |a: f64| sign * a * counts / std::f64::consts::TAU;
    ((raw(angle) - raw(at_set) + 0.5).floor() as i64 + i64::from(set)) as i32
}

/// Volts on the force channels for a tip force `f` (base frame) at link angles `q`: rotated by
/// −(q1 + q2 + mounting) into the sensor's frame, through the inverse calibration, plus the bias.
fn expected_volts(f: [f64; 2], q: [f64; 2]) -> [f64; 3] {
    let (s, c) = (q[0] + q[1] + MOUNTING).sin_cos();
    let fs = [c * f[0] + s * f[1], -s * f[0] + c * f[1]];
    std::array::from_fn(|k| {
        let g = VOLTS_PER_NEWTON[k];
        g[0] * fs[0] + g[1] * fs[1] + FORCE_BIAS[k]
    })
}

#[test]
fn the_standin_card_answers_every_call_and_converts_exactly() {
    let _serial = serial();
    let board = Board::start("api");
    let api = Hil::load();

    // Refusals: a card that is not there, a board that is not running.
    let e = api.open_at(&board.socket, CARD, "7").unwrap_err();
    assert!(api.msg(e).contains("could not be found"), "{}", api.msg(e));
    let e = api
        .open_at(Path::new("/nonexistent/board.sock"), CARD, CARD_ID)
        .unwrap_err();
    assert!(
        api.msg(e).contains("board process not running"),
        "{}",
        api.msg(e)
    );
    assert!(api.msg(-99_999).contains("99999"));

    let card = api.open_at(&board.socket, CARD, CARD_ID).unwrap();
    let enc: Vec<u32> = ENC_CHANNEL.iter().flatten().copied().collect();
    let mut counts = [0i32; 4];
    // A channel the card lacks.
    let r = hil!(
        api,
        read_encoder(card, [8u32].as_ptr(), 1, counts.as_mut_ptr())
    );
    assert!(
        r < 0 && api.msg(r).contains("does not have that channel"),
        "{r}"
    );

    // Calibration: the counts at the start pose.
    let set = [1000, -2000, 0, 123_456];
    assert_eq!(
        hil!(api, set_encoder_counts(card, enc.as_ptr(), 4, set.as_ptr())),
        0
    );
    assert_eq!(
        hil!(
            api,
            read_encoder(card, enc.as_ptr(), 4, counts.as_mut_ptr())
        ),
        0
    );
    assert_eq!(counts, set);

    // Digital lines: the enable line is an output only once set so; the e-stop reads its level.
    let on = [1 as c_char];
    let r = hil!(
        api,
        write_digital(card, [ENABLE_LINE].as_ptr(), 1, on.as_ptr())
    );
    assert!(
        r < 0 && api.msg(r).contains("not configured as an output"),
        "{r}"
    );
    let r = hil!(
        api,
        set_digital_directions(card, [ESTOP_LINE].as_ptr(), 1, [ENABLE_LINE].as_ptr(), 1)
    );
    assert_eq!(r, 0);
    assert_eq!(
        hil!(
            api,
            write_digital(card, [ENABLE_LINE].as_ptr(), 1, on.as_ptr())
        ),
        0
    );
    let mut level = [9 as c_char];
    assert_eq!(
        hil!(
            api,
            read_digital(card, [ESTOP_LINE].as_ptr(), 1, level.as_mut_ptr())
        ),
        0
    );
    assert_eq!(level[0], 1, "released: the e-stop input reads high");
    board.ctl("estop 1");
    hil!(
        api,
        read_digital(card, [ESTOP_LINE].as_ptr(), 1, level.as_mut_ptr())
    );
    assert_eq!(level[0], 0, "engaged: it reads low");
    board.ctl("estop 0");

    // Torque: volts through each amplifier model, at rest (no back-EMF yet).
    let volts = [0.8, -1.5];
    assert_eq!(
        hil!(
            api,
            write_analog(card, OUT_CHANNEL.as_ptr(), 2, volts.as_ptr())
        ),
        0
    );
    let st = board.state();
    assert_eq!(st["amplifier_enabled"], true);
    let torque = f64s(&st["torque"]);
    for i in 0..2 {
        let want = torque_of(i, volts[i], 0.0);
        assert!(
            (torque[i] - want).abs() <= 1e-12 * want.abs(),
            "joint {}: {} against {want}",
            i + 1,
            torque[i]
        );
    }

    // The watchdog's expiration states, then the paced run: one plant step per reload.
    let zero = [0.0f64; 2];
    assert_eq!(
        hil!(api, wd_analog(card, OUT_CHANNEL.as_ptr(), 2, zero.as_ptr())),
        0
    );
    assert_eq!(
        hil!(
            api,
            wd_digital(card, [ENABLE_LINE].as_ptr(), 1, [0 as c_int].as_ptr())
        ),
        0
    );
    let timeout = 0.05;
    assert_eq!(hil!(api, wd_start(card, timeout)), 0);
    let n = 200;
    for _ in 0..n {
        assert_eq!(hil!(api, wd_reload(card)), 1);
    }
    let st = board.state();
    assert_eq!(st["steps"], n);
    // The counts are the counter's arithmetic on the arm's angles, exactly, for both signs.
    let (q, th) = (f64s(&st["q"]), f64s(&st["theta_m"]));
    assert_eq!(
        hil!(
            api,
            read_encoder(card, enc.as_ptr(), 4, counts.as_mut_ptr())
        ),
        0
    );
    for i in 0..2 {
        let motor = expected_counts(
            th[i],
            THETA_0[i],
            ENC_COUNTS[i][0],
            ENC_SIGN[i][0],
            set[2 * i],
        );
        let link = expected_counts(
            q[i],
            THETA_0[i],
            ENC_COUNTS[i][1],
            ENC_SIGN[i][1],
            set[2 * i + 1],
        );
        assert_eq!(
            [counts[2 * i], counts[2 * i + 1]],
            [motor, link],
            "joint {}",
            i + 1
        );
    }
    assert_ne!(counts, set, "the torque moved the arm");
    // The voltage amplifier's torque falls with the back-EMF of the motor's velocity.
    let torque = f64s(&st["torque"]);
    let dth = f64s(&st["dtheta_m"]);
    let want = torque_of(1, volts[1], dth[1]);
    assert!(
        (torque[1] - want).abs() <= 1e-12 * want.abs(),
        "{} against {want}",
        torque[1]
    );
    assert_ne!(torque[1], torque_of(1, volts[1], 0.0));

    // Force: a hand's push through the rotation into the sensor's frame and the calibration.
    board.ctl("hand 2.5 -1.25");
    let mut v = [0.0f64; 3];
    assert_eq!(
        hil!(
            api,
            read_analog(card, FORCE_CHANNELS.as_ptr(), 3, v.as_mut_ptr())
        ),
        0
    );
    let want = expected_volts([2.5, -1.25], [q[0], q[1]]);
    for k in 0..3 {
        assert!(
            (v[k] - want[k]).abs() < 1e-12,
            "channel {}: {} against {}",
            FORCE_CHANNELS[k],
            v[k],
            want[k]
        );
    }
    board.ctl("hand 0 0");

    // An injected I/O error, with the API's message, until it is cleared.
    board.ctl("fail read_analog -1004");
    let r = hil!(
        api,
        read_analog(card, FORCE_CHANNELS.as_ptr(), 3, v.as_mut_ptr())
    );
    assert!(r < 0 && api.msg(r).contains("I/O error"), "{r}");
    board.ctl("fail read_analog 0");

    // No reload: the watchdog expires on the board's clock, the outputs take their expiration
    // states, and the card refuses writes until cleared.
    let t0 = Instant::now();
    while hil!(api, wd_is_expired(card)) == 0 && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(hil!(api, wd_is_expired(card)), 1);
    let st = board.state();
    assert_eq!(f64s(&st["analog_out"])[..2], [0.0, 0.0]);
    assert_eq!(st["amplifier_enabled"], false);
    assert_eq!(f64s(&st["torque"]), [0.0, 0.0]);
    let after = st["expired_after"].as_f64().unwrap();
    assert!(after >= timeout, "expired {after} s after the last reload");
    assert_eq!(hil!(api, wd_reload(card)), 0, "reload after expiry");
    let r = hil!(
        api,
        write_analog(card, OUT_CHANNEL.as_ptr(), 2, volts.as_ptr())
    );
    assert!(
        r < 0 && api.msg(r).contains("watchdog timer has expired"),
        "{r}"
    );
    assert_eq!(hil!(api, wd_clear(card)), 0);
    assert_eq!(
        hil!(
            api,
            write_analog(card, OUT_CHANNEL.as_ptr(), 2, zero.as_ptr())
        ),
        0
    );
    assert_eq!(hil!(api, wd_stop(card)), 0);
    assert_eq!(hil!(api, close(card)), 0);

    // Every call is in the log, with its answer.
    let log = board.log();
    let calls = |name: &str| {
        log.iter()
            .filter(|l| l.contains(&format!(" {name} ")))
            .count()
    };
    assert_eq!(calls("watchdog_reload"), n as usize + 1);
    assert!(log.iter().any(|l| l.contains("board watchdog expired")));
    assert!(log
        .iter()
        .any(|l| l.contains("write_analog 0,1 0.80000000000000004,-1.5 -> 0")));
    eprintln!("stand-in card: watchdog of {timeout} s expired {after:.4} s after the last reload");
}

/// Holds the card named by FLEXJOINT_STANDIN_SOCKET as a driver would (amplifier enabled,
/// torque on, watchdog reloaded every millisecond) until killed; run as a child process by
/// `a_killed_client_leaves_the_board_to_expire_its_watchdog`. Without the variable, it returns.
#[test]
fn child_card_holder() {
    let Ok(socket) = std::env::var("FLEXJOINT_STANDIN_CHILD") else {
        return;
    };
    let api = Hil::load();
    let card = api.open_at(Path::new(&socket), CARD, CARD_ID).unwrap();
    hil!(
        api,
        set_digital_directions(card, [ESTOP_LINE].as_ptr(), 1, [ENABLE_LINE].as_ptr(), 1)
    );
    hil!(
        api,
        wd_analog(card, OUT_CHANNEL.as_ptr(), 2, [0.0f64; 2].as_ptr())
    );
    hil!(
        api,
        wd_digital(card, [ENABLE_LINE].as_ptr(), 1, [0 as c_int].as_ptr())
    );
    let timeout: f64 = std::env::var("FLEXJOINT_STANDIN_TIMEOUT")
        .unwrap()
        .parse()
        .unwrap();
    hil!(api, wd_start(card, timeout));
    hil!(
        api,
        write_digital(card, [ENABLE_LINE].as_ptr(), 1, [1 as c_char].as_ptr())
    );
    loop {
        hil!(api, wd_reload(card));
        hil!(
            api,
            write_analog(card, OUT_CHANNEL.as_ptr(), 2, [0.2f64, -0.1].as_ptr())
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn a_killed_client_leaves_the_board_to_expire_its_watchdog() {
    let board = Board::start("killed");
    let timeout = 0.02;
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "child_card_holder",
            "--exact",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("FLEXJOINT_STANDIN_CHILD", &board.socket)
        .env("FLEXJOINT_STANDIN_TIMEOUT", timeout.to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    loop {
        let st = board.state();
        if st["steps"].as_u64().unwrap() >= 200 {
            assert_eq!(st["amplifier_enabled"], true);
            assert_ne!(f64s(&st["torque"]), [0.0, 0.0]);
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the child never ran: {st}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL: no handler, no goodbye
    let killed = Instant::now();
    child.wait().unwrap();
    let st = loop {
        let st = board.state();
        if st["watchdog_expired"] == true || killed.elapsed() > Duration::from_secs(5) {
            break st;
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    let seen = killed.elapsed().as_secs_f64();
    assert_eq!(st["watchdog_expired"], true, "{st}");
    assert_eq!(f64s(&st["analog_out"])[..2], [0.0, 0.0]);
    assert_eq!(st["amplifier_enabled"], false);
    assert_eq!(f64s(&st["torque"]), [0.0, 0.0]);
    let after = st["expired_after"].as_f64().unwrap();
    // The board's own bound is the timeout; the slack covers a loaded scheduler.
    assert!(
        (timeout..timeout + 0.05).contains(&after),
        "expired {after} s after the last reload"
    );
    assert!(board.log().iter().any(|l| l.contains("gone")));
    eprintln!(
        "kill -9 of the card's client: the watchdog ({:.0} ms) expired {:.1} ms after the last \
         reload, seen {:.1} ms after the kill",
        timeout * 1e3,
        after * 1e3,
        seen * 1e3
    );
}

// ---------------------------------------------------------------------------------------------
// The runner against a driver: `flexjoint run FILE --hil HOST:PORT --key-file KEY`.

fn flexjoint() -> Command {
    Command::new(env!("CARGO_BIN_EXE_flexjoint"))
}

/// `flexjoint keygen` into `dir`.
fn keygen(dir: &TempDir) -> PathBuf {
    let path = dir.0.join("hil.key");
    let out = flexjoint().arg("keygen").arg(&path).output().unwrap();
    assert!(out.status.success(), "{out:?}");
    path
}

/// `flexjoint driver ARGS` as a process (stdin piped: the operator's), killed when dropped; its
/// address from its start-up lines.
struct Driver {
    child: Child,
    addr: std::net::SocketAddr,
    /// Its start-up lines.
    banner: Vec<String>,
}

impl Driver {
    fn start(args: &[&str], env: &[(&str, &Path)]) -> Driver {
        let mut cmd = flexjoint();
        cmd.arg("driver").args(args);
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("driver process");
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let mut banner: Vec<String> = Vec::new();
        while banner
            .last()
            .is_none_or(|l| !l.contains("operator commands"))
        {
            let mut line = String::new();
            if out.read_line(&mut line).unwrap() == 0 {
                let mut err = String::new();
                let _ = std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err);
                panic!("the driver ended during start-up: {banner:?} {err}");
            }
            banner.push(line);
        }
        let addr = banner
            .iter()
            .find_map(|l| l.split("udp://").nth(1))
            .and_then(|s| s.split([',', ' ']).next())
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("driver banner: {banner:?}"));
        std::thread::spawn(move || for _ in out.lines() {});
        Driver {
            child,
            addr,
            banner,
        }
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `flexjoint run SCENARIO --hil ADDR --key-file KEY --out OUT`: its output and exit status.
fn run_hil(scenario: &Path, addr: &str, key: &Path, dir: &TempDir) -> std::process::Output {
    flexjoint()
        .arg("--fmu-dir")
        .arg(dir.0.join("fmu"))
        .arg("run")
        .arg(scenario)
        .args(["--hil", addr, "--key-file"])
        .arg(key)
        .arg("--out")
        .arg(dir.0.join("out"))
        .env("RUST_LOG", "error")
        .output()
        .unwrap()
}

fn tips(records: &[flexjoint::runner::results::Record]) -> Vec<[f64; 2]> {
    records.iter().map(|r| r.p).collect()
}

fn max_distance(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
        .fold(0.0, f64::max)
}

/// How far a run through the link may stray from the same run on the plant: a period the driver
/// held the torque over is a one-step delay in the loop, and a loaded machine makes dozens in
/// 5 s, which move the tip by up to about 2 mm (tests/hil.rs, LINK_TOLERANCE_M); 5 mm is 6 % of
/// the tip's 86 mm yield to the 3 N push, so it still tells a faithful run from a wrong one.
const LINK_TOLERANCE_M: f64 = 5e-3;

/// The paper's scenario from the runner against the simulated driver (the reference plant, wide
/// torque limits): the same records as the run on the exact reference loop within the link's
/// tolerance, the summary with the robot's and the link's lines, the CSV and the figures.
#[test]
fn the_runner_runs_the_paper_scenario_against_the_simulated_driver() {
    let _paced = paced();
    let dir = TempDir::new("runner-sim");
    let key = keygen(&dir);
    let key_s = key.to_str().unwrap();
    let driver = Driver::start(
        &[
            "--sim",
            "--plant",
            "reference",
            "--key-file",
            key_s,
            "--port",
            "0",
            "--status-every",
            "0",
            "--u-max",
            "25",
            "25",
        ],
        &[],
    );
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/paper.toml");
    let out = run_hil(&scenario, &driver.addr.to_string(), &key, &dir);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = std::fs::read_to_string(dir.0.join("out/summary.txt")).unwrap();
    assert!(summary.contains("FlexibleJointArmHIL"), "{summary}");
    assert!(
        summary.contains("simulated (the scenario's push was sent to it)"),
        "{summary}"
    );
    assert!(
        summary.contains("command delay") && summary.contains("sent = "),
        "{summary}"
    );
    assert!(summary.contains("push 1 at t = 2.30 s"), "{summary}");
    for f in ["results.csv", "fig2_workspace_path.png", "fig4_xy_time.png"] {
        assert!(dir.0.join("out").join(f).is_file(), "{f}");
    }

    let spec = flexjoint::runner::scenario::Scenario::from_file(&scenario).unwrap();
    let reference = flexjoint::runner::simulate(
        &flexjoint::runner::scenario::RunSpec {
            backend: flexjoint::runner::scenario::Backend::Reference,
            ..spec.clone()
        },
        Path::new("unused"),
    );
    let records = flexjoint::runner::results::read_csv(&dir.0.join("out/results.csv")).unwrap();
    assert_eq!(records.len(), reference.records.len());
    let worst = max_distance(&tips(&records), &tips(&reference.records));
    let link = summary
        .lines()
        .find(|l| l.contains("sent = "))
        .unwrap_or("");
    eprintln!("runner --hil against driver --sim (reference plant): max tip difference {worst:.3e} m from the reference loop; {}", link.trim());
    assert!(worst < LINK_TOLERANCE_M, "{worst} m apart\n{summary}");
    // The summary's compliance is the reference run's, within the same tolerance.
    let ratio = |s: &flexjoint::runner::results::Summary| s.compliance[0].ratio;
    let hil = flexjoint::runner::results::Summary::of(&spec, &records);
    assert!(
        (ratio(&hil) - ratio(&reference.summary)).abs() < 0.06,
        "{hil:?}"
    );
}

#[test]
fn the_runner_without_a_driver_says_so_and_fails() {
    let dir = TempDir::new("runner-none");
    let key = keygen(&dir);
    // A port nothing listens on: the OS's choice, released at once.
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/paper.toml");
    let out = run_hil(&scenario, &format!("127.0.0.1:{port}"), &key, &dir);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("cannot open a session with the driver"),
        "{err}"
    );
    let out = run_hil(&scenario, "no-port", &key, &dir);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("HOST:PORT"));
}

// ---------------------------------------------------------------------------------------------
// The driver on the Quanser backend (`flexjoint driver --robot quanser`) on the stand-in.

/// A board, the driver's robot file for it, and a key.
struct Rig {
    board: Board,
    robot: PathBuf,
    key: PathBuf,
    _dir: TempDir,
}

impl Rig {
    fn new(name: &str, board: &str, robot: &str) -> Rig {
        let dir = TempDir::new(&format!("{name}-rig"));
        let key = keygen(&dir);
        let path = dir.0.join("robot.toml");
        std::fs::write(&path, robot).unwrap();
        Rig {
            board: Board::start_with(name, board),
            robot: path,
            key,
            _dir: dir,
        }
    }

    fn standard(name: &str) -> Rig {
        Rig::new(name, &board_toml(), &robot_toml())
    }

    fn args<'a>(&'a self, extra: &[&'a str]) -> Vec<&'a str> {
        let mut a = vec![
            "--robot",
            "quanser",
            "--robot-config",
            self.robot.to_str().unwrap(),
            "--key-file",
            self.key.to_str().unwrap(),
            "--port",
            "0",
            "--status-every",
            "0",
        ];
        a.extend_from_slice(extra);
        a
    }

    fn env(&self) -> [(&'static str, &Path); 2] {
        [
            ("FLEXJOINT_HIL_LIBRARY", standin_library()),
            ("FLEXJOINT_STANDIN_SOCKET", &self.board.socket),
        ]
    }

    /// The driver on this board, started and waiting for a client.
    fn driver(&self, extra: &[&str]) -> Driver {
        Driver::start(&self.args(extra), &self.env())
    }

    /// The driver run to its end (a refusal): its exit status and stderr.
    fn refused(&self, extra: &[&str], env: &[(&str, &Path)]) -> (bool, String) {
        let mut cmd = flexjoint();
        cmd.arg("driver")
            .args(self.args(extra))
            .args(["--duration", "2"]);
        for (k, v) in self.env().iter().chain(env) {
            cmd.env(k, v);
        }
        let out = cmd.stdin(Stdio::null()).output().unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    }
}

fn adapter(addr: std::net::SocketAddr, key: &Path) -> flexjoint::hil::HilAdapter {
    let auth = flexjoint::hil::Auth::Key(flexjoint::hil::Psk::from_file(key).unwrap());
    flexjoint::hil::HilAdapter::connect(flexjoint::hil::AdapterConfig {
        port: addr.port(),
        timeout: Duration::from_millis(500),
        realtime: false,
        ..flexjoint::hil::AdapterConfig::new(auth)
    })
    .unwrap()
}

/// Steps the adapter `n` times with torque `u` (a step's error ends it and is returned).
/// Arms as a client that knows the driver reads its e-stop input once a tick: a Refused(EStop)
/// within the first ticks of a driver, or of an input just released, is asked again until the
/// driver has read the line (at most 2 s), and anything else is the answer.
fn arm(a: &mut flexjoint::hil::HilAdapter, t: f64) -> Result<(), flexjoint::hil::HilError> {
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        match a.arm(t) {
            Err(flexjoint::hil::HilError::Refused {
                reason: flexjoint::hil::protocol::Fault::EStop,
                ..
            }) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(5)),
            other => return other,
        }
    }
}

fn hold(a: &mut flexjoint::hil::HilAdapter, t0: f64, n: usize, u: [f64; 2]) -> Result<f64, String> {
    let mut t = t0;
    for _ in 0..n {
        match a.do_step(t, 1e-3, u) {
            flexjoint::hil::StepStatus::Ok | flexjoint::hil::StepStatus::Noted(_) => {}
            flexjoint::hil::StepStatus::Discard(m) | flexjoint::hil::StepStatus::Error(m) => {
                return Err(m)
            }
        }
        t += 1e-3;
    }
    Ok(t)
}

/// Polls the board until `pred` holds, at most `limit`; its state then.
fn wait_board(
    board: &Board,
    limit: Duration,
    pred: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        let st = board.state();
        if pred(&st) || t0.elapsed() > limit {
            return st;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn outputs_zero_and_disabled(st: &serde_json::Value) -> bool {
    f64s(&st["analog_out"])[..2] == [0.0, 0.0] && st["amplifier_enabled"] == false
}

/// The log's calls from line `from` on, and whether they end with both outputs written to zero
/// and the enable line to disabled (the backend's cut), after the last nonzero torque.
fn cut_recorded(log: &[String], from: usize) -> bool {
    let tail = &log[from.min(log.len())..];
    let zero = tail
        .iter()
        .rposition(|l| l.contains(" write_analog 0,1 0,0 -> 0"));
    let off = tail
        .iter()
        .rposition(|l| l.contains(&format!(" write_digital {ENABLE_LINE} 0 -> 0")));
    let last_torque = tail
        .iter()
        .rposition(|l| l.contains(" write_analog 0,1 ") && !l.contains(" write_analog 0,1 0,0 "));
    match (zero, off) {
        (Some(z), Some(o)) => last_torque.is_none_or(|t| t < z && t < o),
        _ => false,
    }
}

#[test]
fn kill_9_of_the_driver_leaves_the_card_watchdog_to_zero_and_disable() {
    let _paced = paced();
    let rig = Rig::standard("kill9");
    let mut driver = rig.driver(&[]);
    let banner = driver.banner.concat();
    assert!(banner.contains("card watchdog 30 ms"), "{banner}");
    assert!(banner.contains("libhil_standin.so"), "{banner}");
    let mut a = adapter(driver.addr, &rig.key);
    arm(&mut a, 0.0).unwrap();
    hold(&mut a, 0.0, 300, [0.3, -0.1]).unwrap();
    let st = rig.board.state();
    assert_eq!(st["amplifier_enabled"], true, "{st}");
    assert_ne!(f64s(&st["torque"]), [0.0, 0.0]);
    driver.child.kill().unwrap(); // SIGKILL: the driver zeroes nothing
    let killed = Instant::now();
    driver.child.wait().unwrap();
    let st = wait_board(&rig.board, Duration::from_secs(5), |s| {
        s["watchdog_expired"] == true
    });
    let seen = killed.elapsed().as_secs_f64();
    assert_eq!(st["watchdog_expired"], true, "{st}");
    assert!(outputs_zero_and_disabled(&st), "{st}");
    assert_eq!(f64s(&st["torque"]), [0.0, 0.0]);
    let timeout = st["watchdog_timeout"].as_f64().unwrap();
    assert_eq!(timeout, f64::from(CARD_WATCHDOG_PERIODS) * 1e-3);
    let after = st["expired_after"].as_f64().unwrap();
    assert!(
        (timeout..timeout + 0.05).contains(&after),
        "expired {after} s after the last reload"
    );
    // Nothing after the kill wrote zero: the card did it by itself.
    let log = rig.board.log();
    assert!(
        !cut_recorded(&log, 0) || {
            let last_torque = log
                .iter()
                .rposition(|l| l.contains(" write_analog 0,1 ") && !l.contains(" 0,0 "))
                .unwrap();
            !log[last_torque..]
                .iter()
                .any(|l| l.contains(" write_analog 0,1 0,0 "))
        }
    );
    eprintln!(
        "kill -9 of the Quanser driver: the card's watchdog ({:.0} ms) expired {:.1} ms after \
         the last reload, seen {:.1} ms after the kill; outputs 0 V, amplifier disabled",
        timeout * 1e3,
        after * 1e3,
        seen * 1e3
    );
}

/// Every way a session ends or faults leaves zero output and the amplifier disabled, written by
/// the backend (the recorded calls) and so on the board: the driver's watchdog, the deflection
/// limit, the e-stop input, an I/O error, a disarm, and the driver's exit.
#[test]
fn every_fault_path_zeroes_the_outputs_and_disables_the_amplifier() {
    let _paced = paced();
    let rig = Rig::standard("faults");
    let mut driver = rig.driver(&["--watchdog-ms", "40", "--deflection-max", "0.2", "0.2"]);
    let board = &rig.board;
    type Fault<'a> = &'a dyn Fn(&mut flexjoint::hil::HilAdapter);
    // Each path on a session of its own, as a master's reset would open (a new adapter).
    let check = |addr, what: &str, fault: Fault, clear: &dyn Fn()| {
        let mut a = adapter(addr, &rig.key);
        arm(&mut a, 0.0).unwrap_or_else(|e| panic!("{what}: arming: {e}"));
        hold(&mut a, 0.0, 100, [0.3, -0.1]).unwrap_or_else(|e| panic!("{what}: {e}"));
        let st = board.state();
        assert!(
            st["amplifier_enabled"] == true && f64s(&st["torque"]) != [0.0, 0.0],
            "{what}: {st}"
        );
        let from = board.log().len();
        fault(&mut a);
        let st = wait_board(board, Duration::from_secs(3), outputs_zero_and_disabled);
        assert!(outputs_zero_and_disabled(&st), "{what}: {st}");
        // The cut is the backend's own calls, not the card watchdog's expiry.
        assert_eq!(st["watchdog_expired"], false, "{what}");
        let log = board.log();
        assert!(
            cut_recorded(&log, from),
            "{what}: {:?}",
            &log[from..(from + 40).min(log.len())]
        );
        clear();
        eprintln!("{what}: zero output and amplifier disabled, in the recorded calls");
    };
    check(
        driver.addr,
        "driver watchdog",
        &|_| std::thread::sleep(Duration::from_millis(200)),
        &|| {},
    );
    check(
        driver.addr,
        "e-stop input",
        &|a| {
            board.ctl("estop 1");
            let _ = hold(a, 0.1, 50, [0.3, -0.1]);
        },
        &|| {
            board.ctl("estop 0");
        },
    );
    check(
        driver.addr,
        "I/O error",
        &|a| {
            board.ctl("fail read_encoder -1004");
            let _ = hold(a, 0.1, 50, [0.3, -0.1]);
        },
        &|| {
            board.ctl("fail read_encoder 0");
        },
    );
    check(
        driver.addr,
        "disarm",
        &|a| {
            a.disarm();
            std::thread::sleep(Duration::from_millis(100));
        },
        &|| {},
    );
    let mut a = adapter(driver.addr, &rig.key);
    let t = 0.0;
    // Exit: SIGTERM, the driver's normal end.
    arm(&mut a, t).unwrap();
    hold(&mut a, t, 100, [0.3, -0.1]).unwrap();
    let from = board.log().len();
    // SAFETY-free: the child's pid, a signal the driver handles.
    let _ = Command::new("kill")
        .arg("-TERM")
        .arg(driver.child.id().to_string())
        .status();
    let status = driver.child.wait().unwrap();
    drop(a);
    assert!(status.success(), "{status:?}");
    let st = board.state();
    assert!(outputs_zero_and_disabled(&st), "exit: {st}");
    let log = board.log();
    assert!(cut_recorded(&log, from), "exit");
    assert!(log[from..]
        .iter()
        .any(|l| l.contains(" watchdog_stop -> 0")));
    assert!(log[from..].iter().any(|l| l.contains(" close -> 0")));
    // Deflection last, on a driver of its own: the arm swings on after it (the board's plant has no
    // friction), beyond the limit that refuses to arm again.
    let driver = rig.driver(&["--deflection-max", "0.2", "0.2"]);
    check(
        driver.addr,
        "deflection",
        // A torque the spring cannot hold within the limit.
        &|a| {
            let _ = hold(a, 0.1, 2000, [25.0, 0.0]);
        },
        &|| {},
    );
}

#[test]
fn refusals_name_the_cause_and_exit_non_zero() {
    // No library.
    let rig = Rig::standard("refusals");
    let (ok, err) = rig.refused(
        &[],
        &[("FLEXJOINT_HIL_LIBRARY", Path::new("/nonexistent/libhil.so"))],
    );
    assert!(!ok);
    assert!(err.contains("/nonexistent/libhil.so"), "{err}");
    // A card that will not open: the board is card 1, the file asks for card 0.
    let other = board_toml().replace("card_identifier = \"0\"", "card_identifier = \"1\"");
    let rig = Rig::new("refusals-card", &other, &robot_toml());
    let (ok, err) = rig.refused(&[], &[]);
    assert!(!ok);
    assert!(err.contains("could not be found"), "{err}");
    // A channel the card lacks.
    let robot = robot_toml().replacen("channel = 3", "channel = 9", 1);
    let rig = Rig::new("refusals-channel", &board_toml(), &robot);
    let (ok, err) = rig.refused(&[], &[]);
    assert!(!ok);
    assert!(err.contains("does not have that channel"), "{err}");
    eprintln!("refusals: {}", err.lines().last().unwrap_or(""));
}

/// The paper's scenario with the robot's signals: encoders, velocities from their differences,
/// and the controller's estimator on them (as scenarios/realistic.toml, without its force noise);
/// its first 2.6 s, the first push whole, to keep the test's time short.
const SESSION_SCENARIO: &str = r#"
name = "standin"
duration = 2.6
step = 0.001
coupling = "direct"
backend = "fmu"
[path]
p_o = [0.343, 0.267]
p_f = [0.15, 0.40]
t_f = 5.0
[gains]
K_theta = [4.5, 2.0]
u_max = [25.0, 25.0]
[estimator]
velocities = true
cutoff_link = 30.0
cutoff_motor = 150.0
[[push]]
start = 1.0
end = 2.5
force = [3.0, 0.0]
ramp = 0.2
"#;

/// A whole session from the runner: the controller FMU, FlexibleJointArmHIL and the driver on the
/// Quanser backend on the stand-in (its hand pushing as the scenario says), against the same
/// scenario on the simulator backend (the reference plant, encoders of the same resolution,
/// velocities from their differences, the push a virtual one). The tips agree within the
/// encoders' quantization carried through the loop.
#[test]
fn a_session_through_the_standin_follows_the_simulator_backend() {
    let _paced = paced();
    let dir = TempDir::new("session-files");
    let scenario = dir.0.join("standin.toml");
    std::fs::write(&scenario, SESSION_SCENARIO).unwrap();
    let spec = flexjoint::runner::scenario::Scenario::from_file(&scenario).unwrap();
    let rig = Rig::new(
        "session",
        &board_toml_with(&spec.push.segments),
        &robot_toml(),
    );
    let driver = rig.driver(&["--u-max", "25", "25"]);
    let run = TempDir::new("session-quanser");
    let out = run_hil(&scenario, &driver.addr.to_string(), &rig.key, &run);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("physical (no virtual push"), "{text}");
    assert!(text.contains("push segment(s) were not sent"), "{text}");
    let standin = flexjoint::runner::results::read_csv(&run.0.join("out/results.csv")).unwrap();
    drop(driver);

    let motor = format!("{}", ENC_COUNTS[0][0]);
    let motor2 = format!("{}", ENC_COUNTS[1][0]);
    let link = format!("{ENC_CPR}");
    let sim = Driver::start(
        &[
            "--sim",
            "--plant",
            "reference",
            "--key-file",
            rig.key.to_str().unwrap(),
            "--port",
            "0",
            "--status-every",
            "0",
            "--u-max",
            "25",
            "25",
            "--enc-link",
            &link,
            &link,
            "--enc-motor",
            &motor,
            &motor2,
            "--velocity-from-counts",
        ],
        &[],
    );
    let run = TempDir::new("session-sim");
    let out = run_hil(&scenario, &sim.addr.to_string(), &rig.key, &run);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let simulated = flexjoint::runner::results::read_csv(&run.0.join("out/results.csv")).unwrap();

    assert_eq!(standin.len(), simulated.len());
    let worst = max_distance(&tips(&standin), &tips(&simulated));
    let rms = (tips(&standin)
        .iter()
        .zip(tips(&simulated))
        .map(|(p, q)| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2))
        .sum::<f64>()
        / standin.len() as f64)
        .sqrt();
    let before = (0..standin.len())
        .filter(|k| standin[*k].t < 1.0)
        .map(|k| {
            let (p, q) = (standin[k].p, simulated[k].p);
            (p[0] - q[0]).hypot(p[1] - q[1])
        })
        .fold(0.0, f64::max);
    let link_line = |t: &str| {
        t.lines()
            .find(|l| l.contains("sent = "))
            .unwrap_or("")
            .trim()
            .to_owned()
    };
    eprintln!(
        "session: Quanser backend on the stand-in against the simulator backend: tip difference \
         max {:.3} mm, RMS {:.3} mm, max before the first push {:.3} mm; stand-in {}",
        worst * 1e3,
        rms * 1e3,
        before * 1e3,
        link_line(&text)
    );
    // One link count is 1.5 mrad, 0.5 mm at the tip; the two backends round at different points
    // (the counter's floor from the calibration count, the sensor model's rounding about the
    // pose), which the law's estimator turns into torques that differ by its quantization noise.
    assert!(worst < LINK_TOLERANCE_M, "tips {worst} m apart");
    // The push reached the arm through the hand: the tip yields as much as on the simulator.
    let yield_x = |r: &[flexjoint::runner::results::Record]| {
        let k = r.iter().position(|x| x.t >= 2.3).unwrap();
        r[k].dp()[0]
    };
    assert!((yield_x(&standin) - yield_x(&simulated)).abs() < 0.1 * yield_x(&simulated).abs());
}

/// Percentile `p` (0..1) of `v` (sorted here), in µs from ns.
fn percentile_us(v: &mut [u64], p: f64) -> f64 {
    v.sort_unstable();
    v[((v.len() - 1) as f64 * p).round() as usize] as f64 / 1e3
}

/// The driver's tick cost (wake-up to measurement sent, docs/benchmarks.md "HIL timing") with the
/// Quanser backend on the stand-in beside the simulator backend's (the reference plant), armed
/// and holding a torque, one after the other on the same machine. A measurement, not a claim:
/// `cargo test --release --test quanser tick_cost -- --ignored --nocapture`.
#[test]
#[ignore]
fn tick_cost_of_the_quanser_backend_beside_the_simulator() {
    use flexjoint::hil::driver::{self, DriverConfig};
    let _serial = serial();
    let _paced = paced();
    let secs: f64 = std::env::var("TICK_COST_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3.0);
    let measure = |name: &str, d: flexjoint::hil::DriverHandle| {
        let key = TempDir::new(&format!("tick-{name}"));
        let path = key.0.join("hil.key");
        match d.auth() {
            flexjoint::hil::Auth::Key(k) => k.write_new(&path).unwrap(),
            flexjoint::hil::Auth::Insecure => unreachable!(),
        }
        d.wait_started(Duration::from_secs(2));
        let mut a = adapter(d.addr(), &path);
        std::thread::sleep(Duration::from_millis(300));
        if let Err(e) = a.arm(0.0) {
            panic!("{name}: {e} {:?}", d.snapshot());
        }
        flexjoint::hil::os::try_realtime(40);
        d.clear_logs();
        d.capture_lateness(true);
        let n = (secs * 1e3) as usize;
        let _ = hold(&mut a, 0.0, n, [0.2, -0.05]);
        d.capture_lateness(false);
        let s = d.snapshot();
        let mut tick = s.tick_ns.clone();
        let mut late = s.lateness_ns.clone();
        let (p50, p99, max) = (
            percentile_us(&mut tick, 0.5),
            percentile_us(&mut tick, 0.99),
            percentile_us(&mut tick, 1.0),
        );
        eprintln!(
            "{name}: tick cost p50 {p50:.1} µs, p99 {p99:.1} µs, max {max:.0} µs over {} ticks; \
             lateness p50 {:.1} µs, p99 {:.1} µs; missed deadlines {}",
            tick.len(),
            percentile_us(&mut late, 0.5),
            percentile_us(&mut late, 0.99),
            s.counters.missed_deadlines
        );
        drop(a);
        d.stop();
    };
    let sim = flexjoint::hil::SimRobot::new(
        flexjoint::plant::ReferencePlant::new(flexjoint::plant::PlantParams::default()).unwrap(),
    );
    measure(
        "simulator backend (reference plant)",
        driver::spawn(DriverConfig::default(), sim).unwrap(),
    );
    let board = Board::start("tick");
    std::env::set_var("FLEXJOINT_HIL_LIBRARY", standin_library());
    std::env::set_var("FLEXJOINT_STANDIN_SOCKET", &board.socket);
    let file =
        flexjoint::hil::quanser::config::RobotFile::parse(&robot_toml(), "robot.toml").unwrap();
    let robot =
        flexjoint::hil::quanser::QuanserRobot::open(file, Duration::from_millis(1)).unwrap();
    measure(
        "Quanser backend on the stand-in",
        driver::spawn(DriverConfig::default(), robot).unwrap(),
    );
    let calls = board.log().len();
    eprintln!(
        "(the stand-in recorded {calls} calls; load: {})",
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );
}

/// One recorded call of the driver's: its name, arguments and answer's values.
struct Call {
    name: String,
    args: Vec<String>,
    answer: Vec<String>,
}

fn calls(log: &[String]) -> Vec<Call> {
    log.iter()
        .filter(|l| !l.contains(" board "))
        .filter_map(|l| {
            let (req, ans) = l.split_once(" -> ")?;
            let mut w = req.split_whitespace().skip(2);
            Some(Call {
                name: w.next()?.to_owned(),
                args: w.map(str::to_owned).collect(),
                answer: ans.split_whitespace().skip(1).map(str::to_owned).collect(),
            })
        })
        .collect()
}

fn list(s: &str) -> Vec<f64> {
    s.split(',').map(|x| x.parse().unwrap()).collect()
}

/// Counts to radians and radians per second, volts to newtons, torque to amperes (current mode)
/// and volts (voltage mode, with the back-EMF of the motor's velocity from the counts): what the
/// driver reports and writes, against the robot file's numbers and the board's recorded calls.
/// Joint 2 has negative signs on its encoders and its drive.
#[test]
fn conversions_are_exact_against_the_robot_file_in_the_recorded_calls() {
    let _paced = paced();
    let rig = Rig::standard("conversions");
    let driver = rig.driver(&["--u-max", "25", "25"]);
    let mut a = adapter(driver.addr, &rig.key);
    // The backend reads the e-stop input before it lets the driver arm.
    std::thread::sleep(Duration::from_millis(300));
    arm(&mut a, 0.0).unwrap();
    let hand = [1.5, -0.75];
    rig.board.ctl(&format!("hand {} {}", hand[0], hand[1]));
    let u = [0.4, -0.15];
    hold(&mut a, 0.0, 300, u).unwrap();
    let y = a.outputs().signals;
    let log = rig.board.log();
    let calls = calls(&log);
    let tau = std::f64::consts::TAU;
    let per_rad = |i: usize, motor: bool| {
        if motor {
            ENC_CPR * GEAR[i] / tau
        } else {
            ENC_CPR / tau
        }
    };

    // Every reported angle is sign·counts/(counts per radian) of counts the card gave.
    let reads: Vec<Vec<i64>> = calls
        .iter()
        .filter(|c| c.name == "read_encoder" && c.args[0] == "0,1,2,3")
        .map(|c| c.answer.iter().map(|x| x.parse().unwrap()).collect())
        .collect();
    assert!(reads.len() > 300, "{} reads", reads.len());
    for (i, motor, angle, ch) in [
        (0, true, y.theta_m[0], 0),
        (0, false, y.theta[0], 1),
        (1, true, y.theta_m[1], 2),
        (1, false, y.theta[1], 3),
    ] {
        let sign = ENC_SIGN[i][usize::from(!motor)];
        let n = (sign * angle * per_rad(i, motor)).round() as i64;
        assert_eq!(angle, sign * n as f64 / per_rad(i, motor), "channel {ch}");
        assert!(
            reads.iter().any(|r| r[ch] == n),
            "channel {ch}: {n} never read"
        );
    }

    // Torque to volts, on every write with the torque held (after the rate limit's first ticks):
    // joint 1 current mode, v = s·τ/(K_t·N·η)/k_a; joint 2 voltage mode,
    // v = s·(R·τ/(K_t·N·η) + K_b·N·θ̇_M)/k_a, θ̇_M the difference of the last two reads of its
    // motor counts over the period between them.
    let mut checked = 0;
    let mut last_reads: Vec<&[String]> = Vec::new();
    // Ticks between the last two reads (one reload each): the velocity's period.
    let (mut reloads, mut gap) = (0, 0);
    for c in &calls {
        match c.name.as_str() {
            "read_encoder" if c.args[0] == "0,1,2,3" => {
                last_reads.push(&c.answer);
                gap = reloads;
                reloads = 0;
            }
            "watchdog_reload" => reloads += 1,
            "write_analog" if c.args[0] == "0,1" => {
                let v = list(&c.args[1]);
                if v == [0.0, 0.0] || last_reads.len() < 2 || gap != 1 {
                    continue;
                }
                let i0 = u[0] / (K_T[0] * GEAR[0] * EFFICIENCY[0]);
                let want0 = TORQUE_SIGN[0] * (i0 / AMP_GAIN[0]);
                if (v[0] - want0).abs() > 1e-12 * want0.abs() {
                    continue; // still on the rate limit's ramp
                }
                let angle =
                    |r: &[String]| ENC_SIGN[1][0] * r[2].parse::<f64>().unwrap() / per_rad(1, true);
                let k = last_reads.len();
                let w = (angle(last_reads[k - 1]) - angle(last_reads[k - 2])) / 1e-3;
                let i1 = u[1] / (K_T[1] * GEAR[1] * EFFICIENCY[1]);
                // The card's output range clips it.
                let want1 = (TORQUE_SIGN[1]
                    * ((RESISTANCE * i1 + K_M * GEAR[1] * w) / AMP_GAIN[1]))
                    .clamp(-10.0, 10.0);
                assert!(
                    (v[1] - want1).abs() <= 1e-12 * want1.abs().max(1.0),
                    "joint 2: {} V written, {want1} V by the robot file (θ̇_M = {w}) reads {:?}",
                    v[1],
                    &last_reads[k.saturating_sub(4)..]
                );
                checked += 1;
            }
            _ => {}
        }
    }
    assert!(checked > 200, "{checked} writes checked");

    // Volts to newtons: the hand's force comes back through the calibration and the rotation
    // by q1 + q2 + mounting, within the angle error of the encoders' counts.
    let f = y.f;
    let err = (f[0] - hand[0]).hypot(f[1] - hand[1]);
    let angle_error = 2.0 * tau / ENC_CPR;
    assert!(
        err <= hand[0].hypot(hand[1]) * angle_error + 1e-9,
        "F = {f:?} for a hand of {hand:?}"
    );
    eprintln!(
        "conversions: {checked} torque writes exact for both modes and signs; force {f:?} N for a \
         hand of {hand:?} N"
    );
}
