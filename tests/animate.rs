//! The runner's animation (src/runner/animate.rs), looked at as pictures: a short run is drawn,
//! the GIF decoded, and each frame checked where the signals say something must be.

use flexjoint::closed_loop::{Push, PushSegment};
use flexjoint::plant::Wall;
use flexjoint::runner::animate::{self, Options, Scene, View};
use flexjoint::runner::results::Record;
use flexjoint::runner::scenario::{Backend, RunSpec};
use flexjoint::runner::simulate;
use plotters::style::RGBColor;
use std::path::{Path, PathBuf};

fn tempdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("flexjoint-animate-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A decoded frame: RGBA rows, and its delay (1/100 s).
struct Frame {
    width: usize,
    rgba: Vec<u8>,
    delay: u16,
}

impl Frame {
    fn at(&self, (x, y): (i32, i32)) -> [u8; 3] {
        let k = 4 * (y as usize * self.width + x as usize);
        [self.rgba[k], self.rgba[k + 1], self.rgba[k + 2]]
    }

    /// The pixels of `color` in the workspace view (left of the legend panel).
    fn count(&self, color: RGBColor, region: (i32, i32, i32, i32)) -> Vec<(i32, i32)> {
        let (x0, y0, x1, y1) = region;
        let mut out = Vec::new();
        for y in y0..y1 {
            for x in x0..x1 {
                if near(self.at((x, y)), color) {
                    out.push((x, y));
                }
            }
        }
        out
    }
}

/// Exact while a frame has at most 256 colours (the GIF's palette is then exact); a little
/// slack in case a frame's colours go through the quantizer.
fn near(p: [u8; 3], c: RGBColor) -> bool {
    let d = |a: u8, b: u8| (i16::from(a) - i16::from(b)).abs();
    d(p[0], c.0).max(d(p[1], c.1)).max(d(p[2], c.2)) <= 12
}

/// Every frame as shown: each GIF frame after the first holds only what changed, pasted over
/// the frame before (the runner's frames keep what they do not cover).
fn decode(path: &Path) -> (u16, u16, Vec<Frame>) {
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut d = options
        .read_info(std::fs::File::open(path).unwrap())
        .unwrap();
    let (w, h) = (d.width(), d.height());
    let mut canvas = vec![255u8; 4 * usize::from(w) * usize::from(h)];
    let mut frames = Vec::new();
    while let Some(f) = d.read_next_frame().unwrap() {
        if frames.is_empty() {
            assert_eq!(
                (f.left, f.top, f.width, f.height),
                (0, 0, w, h),
                "a whole first frame"
            );
        }
        assert_eq!(f.dispose, gif::DisposalMethod::Keep);
        let (left, top, fw) = (
            usize::from(f.left),
            usize::from(f.top),
            usize::from(f.width),
        );
        for (y, row) in f.buffer.chunks_exact(4 * fw).enumerate() {
            let at = 4 * ((top + y) * usize::from(w) + left);
            canvas[at..at + 4 * fw].copy_from_slice(row);
        }
        frames.push(Frame {
            width: usize::from(w),
            rgba: canvas.clone(),
            delay: f.delay,
        });
    }
    (w, h, frames)
}

/// The workspace part of a frame.
const WORKSPACE: (i32, i32, i32, i32) = animate::VIEW;

fn short_run(push: Push, wall: Option<Wall>, duration: f64) -> (RunSpec, Vec<Record>) {
    let mut spec = RunSpec {
        backend: Backend::Reference,
        duration,
        push,
        ..RunSpec::default()
    };
    spec.plant.wall = wall;
    let out = simulate(&spec, Path::new("unused"));
    assert!(out.error.is_none(), "{:?}", out.error);
    (spec, out.records)
}

/// A 0.6 s run with a 3 N step push along x from 0.21 to 0.39 s: the tip marker is drawn where
/// the plant's recorded tip P is (and so where the links at θ end), in every frame; the push's
/// arrow is there, ending on the tip and 3 N long on the force scale, exactly while the push
/// acts, and nowhere else.
#[test]
fn the_frames_show_the_tip_where_it_is_and_the_push_while_it_acts() {
    let push = Push {
        segments: vec![PushSegment {
            start: 0.21,
            end: 0.39,
            force: [3.0, 0.0],
            ramp: 0.0,
        }],
    };
    let (spec, records) = short_run(push, None, 0.6);
    let scene = Scene::of(&spec);
    let opts = Options::default();
    let path = tempdir("push").join("arm.gif");
    let written = animate::write(&path, &scene, &records, &opts).unwrap();
    let shown = animate::frames(&records, &opts);
    // 0 to 0.599 s every 40 ms.
    assert_eq!(shown.len(), 15);
    assert_eq!(written.frames, 15);
    assert_eq!(written.bytes, std::fs::metadata(&path).unwrap().len());
    let (w, h, frames) = decode(&path);
    assert_eq!((u32::from(w), u32::from(h)), animate::SIZE);
    assert_eq!(frames.len(), 15);
    let view = View::of(&scene, &records);
    let mut pushed = 0;
    for (i, (frame, &k)) in frames.iter().zip(&shown).enumerate() {
        let r = &records[k];
        assert_eq!(frame.delay, 4, "25 fps");
        assert!(
            (r.t - 0.04 * i as f64).abs() < 1e-9,
            "frame {i} at {} s",
            r.t
        );
        // The recorded tip, not the drawing's own kinematics.
        let tip = view.pixel(r.p);
        assert!(
            near(frame.at(tip), animate::TIP_COLOR),
            "t = {}: the pixel at the tip {tip:?} is {:?}",
            r.t,
            frame.at(tip)
        );
        // The marker is a small disc, not the whole picture.
        let marker = frame.count(animate::TIP_COLOR, WORKSPACE);
        assert!(
            (40..200).contains(&marker.len()),
            "t = {}: {} tip pixels",
            r.t,
            marker.len()
        );
        let arrow = frame.count(animate::PUSH_COLOR, WORKSPACE);
        let acting = r.f_ext[0].hypot(r.f_ext[1]) > 0.0;
        assert_eq!(acting, (0.21..0.39).contains(&r.t), "t = {}", r.t);
        if acting {
            pushed += 1;
            // From the tail at P - FORCE_SCALE F to the head at P: 90 mm to the tip's left,
            // on its row.
            let left = arrow.iter().map(|p| p.0).min().unwrap();
            let right = arrow.iter().map(|p| p.0).max().unwrap();
            let length = animate::FORCE_SCALE * 3.0 * view.scale;
            assert!(
                (f64::from(tip.0 - left) - length).abs() <= 3.0,
                "t = {}: the arrow starts {} px left of the tip, not {length:.0}",
                r.t,
                tip.0 - left
            );
            assert!((right - tip.0).abs() <= 6, "the head ends on the tip");
            assert!(arrow.iter().all(|p| (p.1 - tip.1).abs() <= 8));
        } else {
            assert!(
                arrow.is_empty(),
                "t = {}: {} arrow pixels with no push",
                r.t,
                arrow.len()
            );
        }
    }
    assert_eq!(pushed, 4, "frames at 0.24, 0.28, 0.32, 0.36 s");
    // The frames differ: the arm moves.
    assert_ne!(frames[0].rgba, frames[14].rgba);
}

/// The wall scenario's frames show the wall's surface, and the contact's arrow once the tip
/// presses on it (not before).
#[test]
fn a_wall_is_drawn_and_its_contact_shows_once_touched() {
    let wall = Wall {
        point: [0.25, 0.0],
        normal: [1.0, 0.0],
        k: 1000.0,
        c: 10.0,
    };
    let (spec, records) = short_run(Push::none(), Some(wall), 4.0);
    let scene = Scene::of(&spec);
    // Fast: two frames a second.
    let opts = Options {
        fps: 2.0,
        speed: 1.0,
    };
    let path = tempdir("wall").join("arm.gif");
    animate::write(&path, &scene, &records, &opts).unwrap();
    let (_, _, frames) = decode(&path);
    let shown = animate::frames(&records, &opts);
    assert_eq!(frames.len(), shown.len());
    assert_eq!(frames.len(), 8);
    let view = View::of(&scene, &records);
    let mut touched = 0;
    for (frame, &k) in frames.iter().zip(&shown) {
        let r = &records[k];
        // The surface x = 0.25 m at y = 0.2 m, below the path and above where link 1 crosses
        // it.
        let on_wall = view.pixel([0.25, 0.2]);
        assert!(
            near(frame.at(on_wall), animate::WALL_COLOR),
            "t = {}: {:?} at the wall",
            r.t,
            frame.at(on_wall)
        );
        let contact = frame.count(animate::CONTACT_COLOR, WORKSPACE);
        let pressing = r.signals.f[0] > 0.5;
        if pressing {
            touched += 1;
            assert!(contact.len() > 30, "t = {}: no contact arrow", r.t);
        }
        if r.p[0] > 0.25 {
            assert!(
                contact.is_empty(),
                "t = {}: a contact arrow in free space",
                r.t
            );
        }
    }
    assert!(touched >= 2, "the tip reaches the wall in the run");
}

/// Slow motion: a quarter of real time shows four times the frames, at the same frame rate.
#[test]
fn slow_motion_shows_more_frames_and_bad_options_are_refused() {
    let (_, records) = short_run(Push::none(), None, 0.5);
    let real = animate::frames(&records, &Options::default());
    let slow = animate::frames(
        &records,
        &Options {
            fps: 25.0,
            speed: 0.25,
        },
    );
    assert_eq!(real.len(), 13);
    assert_eq!(slow.len(), 50);
    assert_eq!(slow[4], real[1]);
    for (opts, word) in [
        (
            Options {
                fps: 25.0,
                speed: 0.0,
            },
            "speed",
        ),
        (
            Options {
                fps: 100.0,
                speed: 1.0,
            },
            "fps",
        ),
        (
            Options {
                fps: f64::NAN,
                speed: 1.0,
            },
            "fps",
        ),
    ] {
        let e = opts.validate().unwrap_err();
        assert!(e.contains(word), "{e}");
    }
    // A speed so slow the frames would not end is refused before any is drawn.
    let path = tempdir("slow").join("arm.gif");
    let crawl = Options {
        fps: 25.0,
        speed: 1e-6,
    };
    let scene = Scene::of(&RunSpec::default());
    let e = animate::write(&path, &scene, &records, &crawl)
        .unwrap_err()
        .to_string();
    assert!(e.contains("raise the speed"), "{e}");
    assert!(!path.exists());
}

/// `flexjoint run FILE` writes arm.gif beside the results unless `--no-animation`; a bad
/// animation option is refused before the run, by name.
#[test]
fn run_writes_an_animation_unless_told_not_to() {
    let dir = tempdir("cli");
    let file = dir.join("short.toml");
    std::fs::write(
        &file,
        "name = \"short\"\nduration = 0.2\nbackend = \"reference\"\n",
    )
    .unwrap();
    let run = |out: &str, extra: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_flexjoint"))
            .arg("run")
            .arg(&file)
            .arg("--out")
            .arg(dir.join(out))
            .args(extra)
            .output()
            .unwrap()
    };
    let with = run("with", &["--animation-speed", "0.5"]);
    let stdout = String::from_utf8_lossy(&with.stdout);
    assert!(with.status.success(), "{stdout}");
    assert!(
        stdout.contains("animation:") && stdout.contains("10 frames"),
        "{stdout}"
    );
    let (_, _, frames) = decode(&dir.join("with").join(animate::FILE_NAME));
    assert_eq!(frames.len(), 10, "0 to 0.199 s at half speed, 20 ms apart");
    let without = run("without", &["--no-animation"]);
    assert!(without.status.success());
    assert!(dir.join("without/results.csv").exists());
    assert!(!dir.join("without").join(animate::FILE_NAME).exists());
    let bad = run("bad", &["--animation-speed", "0"]);
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success());
    assert!(stderr.contains("animation speed = 0"), "{stderr}");
    assert!(
        !dir.join("bad/results.csv").exists(),
        "refused before the run"
    );
}
