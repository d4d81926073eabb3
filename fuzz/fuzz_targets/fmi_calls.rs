//! FMI call sequences: the input becomes a sequence of FMI 2.0 or 3.0 calls (instantiate,
//! initialization, set and get of every type with any value references and counts, steps with
//! any time and size, FMU states got, set, freed, serialized and deserialized, reset, terminate,
//! free) on each FMU through the C ABI. After each call what the standard and
//! docs/status-policy.md promise is checked: no crash and no panic across the ABI (the fuzzer
//! would see either), never a Warning status, a refused Set or DoStep changes no value, and every
//! Real read with OK is finite.
#![no_main]

use arbitrary::Arbitrary;
use flexjoint::fmi::table::ModelDescription;
use flexjoint_fuzz::master::{models, reals, Fmi2, Fmi3, Master, ERROR, FATAL, OK, WARNING};
use libfuzzer_sys::fuzz_target;
use std::ffi::{c_void, CString};

#[derive(Arbitrary, Debug)]
enum Vrs {
    /// Value references of the model's table, by index.
    Known(Vec<u8>),
    /// Any numbers.
    Any(Vec<u32>),
}

#[derive(Arbitrary, Debug)]
enum Call {
    EnterInit {
        start: f64,
        stop: Option<f64>,
    },
    ExitInit,
    Step {
        at_current: bool,
        t: f64,
        h: f64,
    },
    Terminate,
    Reset,
    SetReal {
        vrs: Vrs,
        vals: Vec<f64>,
        n_values: u8,
    },
    GetReal {
        vrs: Vrs,
        n_values: u8,
    },
    SetInt {
        vrs: Vrs,
        vals: Vec<i32>,
    },
    GetInt {
        vrs: Vrs,
    },
    SetBool {
        vrs: Vrs,
        vals: Vec<bool>,
    },
    GetBool {
        vrs: Vrs,
    },
    SetString {
        vrs: Vrs,
        vals: Vec<String>,
    },
    GetString {
        vrs: Vrs,
    },
    Logging {
        on: bool,
        categories: Vec<String>,
    },
    GetState,
    SetState(u8),
    FreeState(u8),
    SerializeThenDeserialize(u8),
    Deserialize(Vec<u8>),
    /// A new instance in place of the current one.
    Renew {
        token_ok: bool,
        logging: bool,
    },
}

#[derive(Arbitrary, Debug)]
struct Input {
    fmi3: bool,
    model: u8,
    calls: Vec<Call>,
}

fn pick(d: &ModelDescription, vrs: &Vrs) -> Vec<u32> {
    match vrs {
        Vrs::Known(i) => i
            .iter()
            .take(64)
            .map(|i| d.variables[usize::from(*i) % d.variables.len()].vr)
            .collect(),
        Vrs::Any(v) => v.iter().take(64).copied().collect(),
    }
}

fn cstrings(v: &[String]) -> Vec<CString> {
    v.iter()
        .take(16)
        .map(|s| CString::new(s.replace('\0', "")).unwrap())
        .collect()
}

/// All Real values, when the instance lets them be read.
fn snapshot<M: Master>(m: &mut M, all: &[u32]) -> Option<Vec<u64>> {
    let mut out = vec![0.0; all.len()];
    (m.get_real(all, &mut out, all.len()) == OK).then(|| {
        for (v, x) in all.iter().zip(&out) {
            assert!(x.is_finite(), "vr {v} = {x} read with OK");
        }
        out.iter().map(|x| x.to_bits()).collect()
    })
}

fn run<M: Master>(d: &ModelDescription, calls: &[Call]) {
    let all = reals(d);
    let Some(mut m) = M::instantiate(d, true, false) else {
        panic!("{} does not instantiate", d.model_identifier);
    };
    let mut states: Vec<*mut c_void> = Vec::new();
    let mut t = 0.0;
    let mut fatal = false;
    for c in calls.iter().take(48) {
        let before = snapshot(&mut m, &all);
        let (status, changes_nothing_if_refused) = match c {
            Call::EnterInit { start, stop } => {
                let s = m.enter_init(*start, *stop);
                if s == OK {
                    t = *start;
                }
                (s, false)
            }
            Call::ExitInit => (m.exit_init(), false),
            Call::Step {
                at_current,
                t: at,
                h,
            } => {
                // Long steps are legitimate and cost their length: kept short, so that the
                // fuzzer's time goes to the calls.
                let h = if h.is_finite() && *h > 0.05 {
                    0.05 * (h.fract().abs())
                } else {
                    *h
                };
                let at = if *at_current { t } else { *at };
                let s = m.step(at, h);
                if s == OK {
                    t = at + h;
                }
                (s, true)
            }
            Call::Terminate => (m.terminate(), false),
            Call::Reset => (m.reset(), false),
            Call::SetReal {
                vrs,
                vals,
                n_values,
            } => {
                let v = pick(d, vrs);
                let n = if *n_values == 0 {
                    vals.len()
                } else {
                    usize::from(*n_values)
                };
                (m.set_real(&v, vals, n), true)
            }
            Call::GetReal { vrs, n_values } => {
                let v = pick(d, vrs);
                let n = if *n_values == 0 {
                    v.len()
                } else {
                    usize::from(*n_values)
                };
                let mut out = vec![0.0; n.min(64)];
                let s = m.get_real(&v, &mut out, n);
                if s == OK {
                    assert!(out.iter().all(|x| x.is_finite()), "{out:?} read with OK");
                }
                (s, true)
            }
            Call::SetInt { vrs, vals } => (m.set_int(&pick(d, vrs), vals), true),
            Call::GetInt { vrs } => {
                let v = pick(d, vrs);
                let mut out = vec![0; v.len()];
                (m.get_int(&v, &mut out), true)
            }
            Call::SetBool { vrs, vals } => (m.set_bool(&pick(d, vrs), vals), true),
            Call::GetBool { vrs } => {
                let v = pick(d, vrs);
                let mut out = vec![false; v.len()];
                (m.get_bool(&v, &mut out), true)
            }
            Call::SetString { vrs, vals } => (m.set_string(&pick(d, vrs), &cstrings(vals)), true),
            Call::GetString { vrs } => (m.get_string(&pick(d, vrs)), true),
            Call::Logging { on, categories } => (m.debug_logging(*on, &cstrings(categories)), true),
            Call::GetState => {
                let mut s = std::ptr::null_mut();
                let st = m.get_state(&mut s);
                if st == OK {
                    assert!(!s.is_null());
                    states.push(s);
                }
                (st, true)
            }
            Call::SetState(i) if !states.is_empty() => {
                let s = states[usize::from(*i) % states.len()];
                (m.set_state(s), true)
            }
            Call::FreeState(i) if !states.is_empty() => {
                let mut s = states.swap_remove(usize::from(*i) % states.len());
                (m.free_state(&mut s), false)
            }
            Call::SerializeThenDeserialize(i) if !states.is_empty() => {
                let s = states[usize::from(*i) % states.len()];
                let (st, bytes) = m.serialize(s);
                if st == OK {
                    let mut back = std::ptr::null_mut();
                    let st = m.deserialize(&bytes, &mut back);
                    assert_eq!(st, OK, "a state it serialized does not deserialize");
                    states.push(back);
                }
                (st, true)
            }
            Call::Deserialize(bytes) => {
                let mut s = std::ptr::null_mut();
                let st = m.deserialize(bytes, &mut s);
                if st == OK {
                    states.push(s);
                }
                (st, true)
            }
            Call::Renew { token_ok, logging } => {
                for mut s in states.drain(..) {
                    let _ = m.free_state(&mut s);
                }
                m.free();
                t = 0.0;
                match M::instantiate(d, *token_ok, *logging) {
                    Some(n) => m = n,
                    None => {
                        assert!(!token_ok, "instantiation with its own token failed");
                        m = M::instantiate(d, true, *logging).expect("instantiates");
                    }
                }
                (OK, false)
            }
            _ => (OK, false),
        };
        assert_ne!(status, WARNING, "{c:?}: Warning is never returned");
        if status == FATAL {
            fatal = true;
        }
        if status == ERROR && changes_nothing_if_refused && !fatal {
            assert_eq!(
                snapshot(&mut m, &all),
                before,
                "{c:?} was refused and changed values"
            );
        }
    }
    for mut s in states {
        let _ = m.free_state(&mut s);
    }
    m.free();
}

fuzz_target!(|input: Input| {
    let ms = models();
    let d = ms[usize::from(input.model) % ms.len()];
    if input.fmi3 {
        run::<Fmi3>(d, &input.calls);
    } else {
        run::<Fmi2>(d, &input.calls);
    }
});
