//! What the FMUs log during one run of a sweep, kept with the run rather than printed: a sweep
//! of 300 runs would otherwise put 300 copies of the same warning on the terminal. A run on a
//! thread that [`capture`]s has the FMUs' warnings and errors taken by the process's logger
//! ([`Capturing`], which wraps the command line's and the Python package's loggers), counted by
//! kind; the sweep puts them in the run's row and prints one line per kind ([`lines`]).
//!
//! The FMUs log synchronously, inside the FMI call of the thread that made it (the importer's
//! logger callback, crates/fmi-sys), so a thread-local collector sees exactly its own run's lines.

use std::cell::RefCell;

thread_local! {
    static COLLECTOR: RefCell<Option<Vec<Warning>>> = const { RefCell::new(None) };
}

/// One kind of line an FMU logged in a run, how often, and the first such line in full.
#[derive(Debug, Clone, PartialEq)]
pub struct Warning {
    /// "controller FMU: the sampled motor loop of joint 2 is unstable" ([`kind`]).
    pub kind: String,
    pub count: usize,
    /// The first line of this kind, as the FMU logged it.
    pub first: String,
}

/// Runs `f` with the FMUs' warnings and errors of this thread taken from the logger, and
/// returns them by kind, in the order each kind first came.
pub fn capture<R>(f: impl FnOnce() -> R) -> (R, Vec<Warning>) {
    // A process with no logger of its own (a test, a program using the crate) gets one that
    // only captures; the command line and the Python package install theirs, wrapped.
    static INSTALL: std::sync::Once = std::sync::Once::new();
    INSTALL.call_once(|| {
        let _ = log::set_boxed_logger(Box::new(Capturing(Silent)));
    });
    let outer = COLLECTOR.with(|c| c.borrow_mut().replace(Vec::new()));
    let r = f();
    let got = COLLECTOR.with(|c| std::mem::replace(&mut *c.borrow_mut(), outer));
    (r, got.unwrap_or_default())
}

/// Whether a log record is an FMU's line (the importer logs them with the module path
/// `logger` and the instance name as the target, crates/fmi-sys/src/fmi2/logger.rs).
fn from_fmu(r: &log::Record) -> bool {
    r.module_path() == Some("logger")
}

/// Takes `r` into this thread's collector if it captures and `r` is an FMU's warning or error;
/// false where the logger should show it as usual.
pub fn take(r: &log::Record) -> bool {
    if !from_fmu(r) || r.level() > log::Level::Warn {
        return false;
    }
    COLLECTOR.with(|c| {
        let mut c = c.borrow_mut();
        let Some(list) = c.as_mut() else {
            return false;
        };
        let text = r.args().to_string();
        let kind = format!("{} FMU: {}", r.target(), kind(&text));
        match list.iter_mut().find(|w| w.kind == kind) {
            Some(w) => w.count += 1,
            None => list.push(Warning {
                kind,
                count: 1,
                first: text,
            }),
        }
        true
    })
}

/// The logger of a process that has none: it shows nothing.
struct Silent;

impl log::Log for Silent {
    fn enabled(&self, _: &log::Metadata) -> bool {
        false
    }
    fn log(&self, _: &log::Record) {}
    fn flush(&self) {}
}

/// A process's logger that first offers every record to [`take`]. A program that sets its own
/// logger wraps it in this, or its sweeps' rows have no warnings.
pub struct Capturing<L>(pub L);

impl<L: log::Log> log::Log for Capturing<L> {
    fn enabled(&self, m: &log::Metadata) -> bool {
        self.0.enabled(m)
    }

    fn log(&self, r: &log::Record) {
        if !take(r) {
            self.0.log(r);
        }
    }

    fn flush(&self) {
        self.0.flush()
    }
}

/// The kind of an FMU's line: its text without the context that differs from run to run. A
/// leading "t = …: " goes, the text ends before the first " (", "; " or ": ", and every decimal
/// number is `#` (small integers stay: "joint 2" is a kind of its own).
pub fn kind(text: &str) -> String {
    let mut s = text.trim();
    if s.starts_with("t = ") {
        if let Some((_, rest)) = s.split_once(": ") {
            s = rest;
        }
    }
    let end = [" (", "; ", ": "]
        .iter()
        .filter_map(|p| s.find(p))
        .min()
        .unwrap_or(s.len());
    let s = &s[..end];
    let b = s.as_bytes();
    let mut out = String::with_capacity(s.len());
    let (mut i, mut literal) = (0, 0);
    while i < b.len() {
        let in_word = i > 0 && (b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_');
        if !b[i].is_ascii_digit() || in_word {
            i += 1;
            continue;
        }
        // A number: digits, a point, an exponent with its sign; a point that ends it is text.
        let mut j = i;
        while j < b.len() {
            let exponent = matches!(b[j], b'e' | b'E')
                && b.get(j + 1)
                    .is_some_and(|c| c.is_ascii_digit() || *c == b'-' || *c == b'+');
            let sign = matches!(b[j], b'-' | b'+') && matches!(b[j - 1], b'e' | b'E');
            if b[j].is_ascii_digit() || b[j] == b'.' || exponent || sign {
                j += 1;
            } else {
                break;
            }
        }
        while b[j - 1] == b'.' {
            j -= 1;
        }
        out.push_str(&s[literal..i]);
        let number = &s[i..j];
        out.push_str(if number.contains(['.', 'e', 'E']) {
            "#"
        } else {
            number
        });
        (i, literal) = (j, j);
    }
    out.push_str(&s[literal..]);
    out
}

/// The runs each kind concerns, one line per kind, in the order kinds first came: "controller
/// FMU: … in 40 of 80 runs (3, 5, 9, … 77); first, run 3: <the line>". `rows` gives each run's
/// index and its warnings.
pub fn lines<'a>(rows: impl Iterator<Item = (usize, &'a [Warning])>, total: usize) -> Vec<String> {
    let mut kinds: Vec<(&str, Vec<usize>, usize, &str)> = Vec::new();
    for (run, warnings) in rows {
        for w in warnings {
            match kinds.iter_mut().find(|k| k.0 == w.kind) {
                Some(k) => {
                    k.1.push(run);
                    k.2 += w.count;
                }
                None => kinds.push((&w.kind, vec![run], w.count, &w.first)),
            }
        }
    }
    kinds
        .into_iter()
        .map(|(kind, runs, count, first)| {
            const SHOWN: usize = 8;
            let mut list: Vec<String> = runs.iter().take(SHOWN).map(usize::to_string).collect();
            if runs.len() > SHOWN {
                list.push(format!("… {}", runs[runs.len() - 1]));
            }
            let times = if count > runs.len() {
                format!(", {count} lines")
            } else {
                String::new()
            };
            format!(
                "{kind}: in {} of {total} runs{times} (run {}); first, run {}: {first}",
                runs.len(),
                list.join(", "),
                runs[0]
            )
        })
        .collect()
}

/// A run's warnings as one field of summary.csv: "kind ×count" joined by " | ".
pub fn to_field(warnings: &[Warning]) -> String {
    warnings
        .iter()
        .map(|w| format!("{} ×{}", w.kind, w.count))
        .collect::<Vec<_>>()
        .join(" | ")
}

/// [`to_field`] read back (the first lines are not in the field: each kind's is its kind).
pub fn from_field(field: &str) -> Vec<Warning> {
    field
        .split(" | ")
        .filter(|p| !p.is_empty())
        .map(|p| {
            let (kind, count) = p
                .rsplit_once(" ×")
                .and_then(|(k, n)| Some((k, n.parse().ok()?)))
                .unwrap_or((p, 1));
            Warning {
                kind: kind.to_string(),
                count,
                first: kind.to_string(),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_kind_drops_what_differs_between_runs() {
        let a = "t = 0, step h = 0.001 s: the sampled motor loop of joint 2 is unstable \
                 (spectral radius 2.0183, pole near 209 Hz; K_theta[2] = 6)";
        let b = "t = 0.25, step h = 0.002 s: the sampled motor loop of joint 2 is unstable \
                 (spectral radius 1.1, pole near 9 Hz)";
        assert_eq!(kind(a), "the sampled motor loop of joint 2 is unstable");
        assert_eq!(kind(a), kind(b));
        assert_ne!(
            kind(a),
            kind("t = 0: the sampled motor loop of joint 1 is unstable (x)")
        );
        assert_eq!(kind("u = 1.5e-3 beyond 0.82 N.m"), "u = # beyond # N.m");
        assert_eq!(kind("K_theta2 too large"), "K_theta2 too large");
    }

    #[test]
    fn lines_name_each_kind_once_with_its_runs() {
        let w = |k: &str, n| Warning {
            kind: k.into(),
            count: n,
            first: format!("{k}, in full"),
        };
        let r1 = [w("controller FMU: a", 1)];
        let r2 = [w("controller FMU: a", 2), w("plant FMU: b", 1)];
        let rows = [(0, &r1[..]), (3, &r2[..])];
        let l = lines(rows.into_iter(), 5);
        assert_eq!(
            l,
            [
                "controller FMU: a: in 2 of 5 runs, 3 lines (run 0, 3); first, run 0: \
                 controller FMU: a, in full",
                "plant FMU: b: in 1 of 5 runs (run 3); first, run 3: plant FMU: b, in full",
            ]
        );
        assert_eq!(from_field(&to_field(&r2))[0].count, 2);
        assert_eq!(from_field(&to_field(&r2))[1].kind, "plant FMU: b");
        assert!(from_field("").is_empty());
    }
}
