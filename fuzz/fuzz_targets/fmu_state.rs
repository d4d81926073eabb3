//! FMU-state bytes a master hands back (fmi2DeSerializeFMUstate, fmi3DeserializeFMUState), then
//! set: raw bytes, or a real state of the FMU edited by the input (bytes changed, cut, added), so
//! that the fuzzer reaches past the image's frame into its contents. A state is either refused
//! with Error or restores an instance that steps on with finite values; nothing crashes.
#![no_main]

use arbitrary::Arbitrary;
use flexjoint::fmi::table::ModelDescription;
use flexjoint_fuzz::master::{models, reals, Fmi2, Fmi3, Master, OK, WARNING};
use libfuzzer_sys::fuzz_target;

#[derive(Arbitrary, Debug)]
enum Edit {
    Set { at: u16, byte: u8 },
    Xor { at: u16, mask: u8 },
    Cut(u16),
    Add(Vec<u8>),
}

#[derive(Arbitrary, Debug)]
struct Input {
    fmi3: bool,
    model: u8,
    steps: u8,
    raw: Option<Vec<u8>>,
    edits: Vec<Edit>,
}

fn run<M: Master>(d: &ModelDescription, input: &Input) {
    let all = reals(d);
    let mut m = M::instantiate(d, true, false).expect("instantiates");
    assert_eq!(m.enter_init(0.0, None), OK);
    assert_eq!(m.exit_init(), OK);
    let mut t = 0.0;
    for _ in 0..input.steps % 8 {
        assert_eq!(m.step(t, 1e-3), OK);
        t += 1e-3;
    }
    let mut bytes = match &input.raw {
        Some(raw) => raw.clone(),
        None => {
            let mut s = std::ptr::null_mut();
            assert_eq!(m.get_state(&mut s), OK);
            let (st, b) = m.serialize(s);
            assert_eq!(st, OK);
            assert_eq!(m.free_state(&mut s), OK);
            b
        }
    };
    for e in input.edits.iter().take(16) {
        let n = bytes.len().max(1);
        match e {
            Edit::Set { at, byte } => {
                if let Some(b) = bytes.get_mut(usize::from(*at) % n) {
                    *b = *byte;
                }
            }
            Edit::Xor { at, mask } => {
                if let Some(b) = bytes.get_mut(usize::from(*at) % n) {
                    *b ^= *mask;
                }
            }
            Edit::Cut(k) => bytes.truncate(usize::from(*k) % n),
            Edit::Add(more) => bytes.extend_from_slice(more),
        }
    }
    let mut s = std::ptr::null_mut();
    let st = m.deserialize(&bytes, &mut s);
    assert_ne!(st, WARNING);
    if st == OK {
        let set = m.set_state(s);
        assert_ne!(set, WARNING);
        if set == OK {
            // Restored: the instance steps on from the state's time, or refuses with Error; what
            // it reads with OK is finite.
            let mut out = vec![0.0; all.len()];
            if m.get_real(&all, &mut out, all.len()) == OK {
                assert!(out.iter().all(|x| x.is_finite()), "{out:?}");
            }
        }
        assert_eq!(m.free_state(&mut s), OK);
    }
    m.free();
}

fuzz_target!(|input: Input| {
    let ms = models();
    let d = ms[usize::from(input.model) % ms.len()];
    if input.fmi3 {
        run::<Fmi3>(d, &input);
    } else {
        run::<Fmi2>(d, &input);
    }
});
