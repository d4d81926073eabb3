//! An animated GIF of a run, drawn from its recorded signals (what the plant did, not a second
//! simulation): the base, both links at the link angles θ, the motors' angles θ_M as ghost links
//! coloured by the spring deflection θ_M − θ, the planned path and P_d, the tip's trace, the push
//! on the end effector as an arrow scaled in newtons, the wall where the scenario has one, and
//! the time.
//!
//! The links are drawn by the kinematics of docs/control-law.md (3) from the recorded θ; the
//! recorded tip P (the plant's own output) is not used for the arm, so a frame shows both agree
//! (tests/animate.rs checks the tip marker sits where P says).

use super::results::Record;
use super::scenario::RunSpec;
use crate::plant::Wall;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The file name the main job and `flexjoint run` write beside results.csv.
pub const FILE_NAME: &str = "arm.gif";

/// Frame size (pixels).
pub const SIZE: (u32, u32) = (640, 480);

/// The link colour, the tip marker's, the push arrow's, the wall contact's and the wall's (exact
/// in the GIF's palette; tests/animate.rs looks for them).
pub const LINK_COLOR: RGBColor = RGBColor(40, 40, 40);
pub const TIP_COLOR: RGBColor = RGBColor(0, 150, 70);
pub const PUSH_COLOR: RGBColor = RGBColor(220, 30, 30);
pub const CONTACT_COLOR: RGBColor = RGBColor(140, 60, 200);
const TRACE_COLOR: RGBColor = RGBColor(120, 200, 150);
const PLAN_COLOR: RGBColor = RGBColor(185, 185, 185);
const P_D_COLOR: RGBColor = RGBColor(31, 119, 180);
pub const WALL_COLOR: RGBColor = RGBColor(90, 90, 90);
const BASE_COLOR: RGBColor = RGBColor(150, 150, 150);
const BAR_COLOR: RGBColor = RGBColor(60, 60, 60);

/// Arrow length per newton of force (m/N, in the workspace): 3 N is 90 mm, about the 86 mm the
/// tip gives way under it with the paper's K_d.
pub const FORCE_SCALE: f64 = 0.03;

/// The colour scale of the deflection: steps from 0 to the scale's top (a small palette keeps
/// the GIF's colour table exact and the file small).
const DEFLECTION_STEPS: usize = 8;

/// The workspace drawing area of a frame (left, top, right, bottom pixels): the right panel holds
/// the legend and the scales.
pub const VIEW: (i32, i32, i32, i32) = (10, 40, 490, 470);

/// What a frame needs from the scenario besides the signals.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The run's name, in the title.
    pub name: String,
    /// Link lengths of the simulated arm (m).
    pub l: [f64; 2],
    pub wall: Option<Wall>,
    /// The force sensor's bias (N), taken off the measured force for the wall's contact arrow.
    pub force_bias: [f64; 2],
    /// Below this the measured contact force is noise and is not drawn (N).
    pub force_threshold: f64,
}

impl Scene {
    pub fn of(spec: &RunSpec) -> Self {
        Scene {
            name: spec.name.clone(),
            l: spec.plant.arm.l,
            wall: spec.plant.wall,
            force_bias: spec.sensor.force_bias,
            // The summary's test of a force acting (results.rs), with a floor of 0.05 N so
            // that a sliver of an arrow does not flicker.
            force_threshold: 0.05 + 6.0 * spec.sensor.force_noise,
        }
    }
}

/// How fast the animation plays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Frames per second. A GIF counts frame delays in hundredths of a second, so the delay is
    /// 100 / fps rounded; the simulated time between frames is that delay times `speed`.
    pub fps: f64,
    /// Simulated seconds per second of the animation: 1 is real time, 0.25 four times slower.
    pub speed: f64,
}

impl Default for Options {
    /// Real time at 25 frames per second (40 ms, exact in a GIF): the paper's 5 s run in 125
    /// frames, about 1 MB.
    fn default() -> Self {
        Options {
            fps: 25.0,
            speed: 1.0,
        }
    }
}

impl Options {
    /// The frame delay in hundredths of a second (at least 2: browsers slow shorter ones down).
    pub fn delay_cs(&self) -> u32 {
        (100.0 / self.fps).round().clamp(2.0, 6000.0) as u32
    }

    /// Simulated time between frames (s).
    pub fn frame_step(&self) -> f64 {
        f64::from(self.delay_cs()) / 100.0 * self.speed
    }

    pub fn validate(&self) -> Result<(), String> {
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 50.0) {
            return Err(format!(
                "animation fps = {}: must be in (0, 50] (a GIF's frame delay is at least 2/100 s)",
                self.fps
            ));
        }
        if !(self.speed.is_finite() && self.speed > 0.0) {
            return Err(format!(
                "animation speed = {}: must be a positive number of simulated seconds per \
                 second (1 is real time, 0.25 slow motion)",
                self.speed
            ));
        }
        Ok(())
    }
}

/// The animation options of the command line (`flexjoint run FILE`).
#[derive(Debug, Clone, clap::Args)]
pub struct AnimationArgs {
    /// Do not write arm.gif.
    #[arg(long)]
    pub no_animation: bool,
    /// Simulated seconds per second of arm.gif: 1 is real time, 0.25 four times slower.
    #[arg(long, default_value_t = 1.0)]
    pub animation_speed: f64,
    /// Frames per second of arm.gif.
    #[arg(long, default_value_t = 25.0)]
    pub animation_fps: f64,
}

impl AnimationArgs {
    /// None with `--no-animation`.
    pub fn options(&self) -> Option<Options> {
        (!self.no_animation).then_some(Options {
            fps: self.animation_fps,
            speed: self.animation_speed,
        })
    }
}

/// What writing an animation cost.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    pub path: PathBuf,
    pub frames: usize,
    pub bytes: u64,
    /// Wall time of drawing and encoding (s).
    pub seconds: f64,
}

impl Written {
    /// One line for the summary: the file and its cost.
    pub fn line(&self, opts: &Options) -> String {
        let pace = if opts.speed == 1.0 {
            "real time".to_string()
        } else {
            format!("{} x real time", opts.speed)
        };
        format!(
            "  animation:                   {}, {} frames at {} fps ({pace}), {:.2} MB, written in {:.2} s",
            self.path.display(),
            self.frames,
            100.0 / f64::from(opts.delay_cs()),
            self.bytes as f64 / 1e6,
            self.seconds
        )
    }
}

/// The record shown in each frame: the first record, then one every [`Options::frame_step`]
/// of simulated time (the nearest record), to the last.
pub fn frames(records: &[Record], opts: &Options) -> Vec<usize> {
    let Some(first) = records.first() else {
        return Vec::new();
    };
    let dt = opts.frame_step();
    let n = frame_count(records, opts);
    let mut k = 0;
    (0..n)
        .map(|i| {
            let t = first.t + i as f64 * dt;
            while k + 1 < records.len() && (records[k + 1].t - t).abs() <= (records[k].t - t).abs()
            {
                k += 1;
            }
            k
        })
        .collect()
}

/// How many frames [`frames`] gives.
pub fn frame_count(records: &[Record], opts: &Options) -> usize {
    let (Some(first), Some(last)) = (records.first(), records.last()) else {
        return 0;
    };
    // A hair of tolerance so that a frame time on a record (5 s / 40 ms) is not lost to rounding.
    let n = ((last.t - first.t) / opts.frame_step() + 1e-9).floor();
    if n.is_finite() && n >= 0.0 {
        n as usize + 1
    } else {
        1
    }
}

/// The most frames an animation may have: 20 minutes at 25 fps.
pub const MAX_FRAMES: usize = 30_000;

/// The workspace's map to pixels: the same metres per pixel on both axes, every position the
/// run reaches inside.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// Pixels per metre.
    pub scale: f64,
    /// The workspace point at the view's centre (m), and the centre's pixel.
    centre: [f64; 2],
    pixel_centre: [f64; 2],
}

impl View {
    pub fn of(scene: &Scene, records: &[Record]) -> Self {
        let mut lo = [0.0f64; 2];
        let mut hi = [0.0f64; 2];
        let mut take = |p: [f64; 2]| {
            if p[0].is_finite() && p[1].is_finite() {
                for i in 0..2 {
                    lo[i] = lo[i].min(p[i]);
                    hi[i] = hi[i].max(p[i]);
                }
            }
        };
        for r in records {
            let arm = Pose::of(scene, r);
            for p in [arm.elbow, arm.tip, arm.motor_elbow, arm.motor_tip, r.p_d] {
                take(p);
            }
            let push = r.f_ext;
            take([
                arm.tip[0] - FORCE_SCALE * push[0],
                arm.tip[1] - FORCE_SCALE * push[1],
            ]);
        }
        let margin = 0.06 * (hi[0] - lo[0]).max(hi[1] - lo[1]) + 0.02;
        let (x0, y0, x1, y1) = VIEW;
        let w = f64::from(x1 - x0);
        let h = f64::from(y1 - y0);
        let span = [hi[0] - lo[0] + 2.0 * margin, hi[1] - lo[1] + 2.0 * margin];
        View {
            scale: (w / span[0]).min(h / span[1]),
            centre: [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])],
            pixel_centre: [f64::from(x0) + 0.5 * w, f64::from(y0) + 0.5 * h],
        }
    }

    /// The pixel (column, row) of a workspace point.
    pub fn pixel(&self, p: [f64; 2]) -> (i32, i32) {
        let x = self.pixel_centre[0] + self.scale * (p[0] - self.centre[0]);
        let y = self.pixel_centre[1] - self.scale * (p[1] - self.centre[1]);
        (x.round() as i32, y.round() as i32)
    }
}

/// The arm at one record: the link ends at θ, and the ghosts' ends at θ_M (ghost 1 from the
/// base at θ_M1, ghost 2 from the actual elbow at θ1 + θ_M2, so each shows its own spring).
struct Pose {
    elbow: [f64; 2],
    tip: [f64; 2],
    motor_elbow: [f64; 2],
    motor_tip: [f64; 2],
}

impl Pose {
    /// docs/control-law.md (3), P = f(q) = (l1 c1 + l2 c12, l1 s1 + l2 s12), link by link.
    fn of(scene: &Scene, r: &Record) -> Self {
        let [l1, l2] = scene.l;
        let th = r.signals.theta;
        let tm = r.signals.theta_m;
        let at = |from: [f64; 2], len: f64, angle: f64| {
            [from[0] + len * angle.cos(), from[1] + len * angle.sin()]
        };
        let elbow = at([0.0; 2], l1, th[0]);
        Pose {
            elbow,
            tip: at(elbow, l2, th[0] + th[1]),
            motor_elbow: at([0.0; 2], l1, tm[0]),
            motor_tip: at(elbow, l2, th[0] + tm[1]),
        }
    }
}

/// The colour of a deflection on a scale from 0 to `top` (rad): steel blue to crimson.
fn deflection_color(d: f64, top: f64) -> RGBColor {
    let k = ((d.abs() / top) * DEFLECTION_STEPS as f64).floor();
    deflection_step(if k.is_finite() {
        (k as usize).min(DEFLECTION_STEPS - 1)
    } else {
        DEFLECTION_STEPS - 1
    })
}

/// Step `k` of the deflection's colour scale.
fn deflection_step(k: usize) -> RGBColor {
    let s = k as f64 / (DEFLECTION_STEPS - 1) as f64;
    let mix = |a: f64, b: f64| (a + s * (b - a)).round() as u8;
    RGBColor(mix(70.0, 220.0), mix(130.0, 20.0), mix(180.0, 60.0))
}

/// The top of the deflection scale: the run's peak rounded up to 10 mrad.
fn deflection_top(records: &[Record]) -> f64 {
    let peak = records
        .iter()
        .flat_map(|r| r.deflection())
        .map(f64::abs)
        .filter(|d| d.is_finite())
        .fold(0.0, f64::max);
    (peak / 0.01).ceil().max(1.0) * 0.01
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// An arrow from `from` to `to` (pixels) with a filled head.
fn arrow(root: &Area, from: (i32, i32), to: (i32, i32), color: RGBColor) -> DrawResult {
    let (dx, dy) = (f64::from(to.0 - from.0), f64::from(to.1 - from.1));
    let len = dx.hypot(dy);
    if len < 1.0 {
        return Ok(());
    }
    let (ux, uy) = (dx / len, dy / len);
    let head = 12.0f64.min(0.6 * len);
    let base = (f64::from(to.0) - head * ux, f64::from(to.1) - head * uy);
    let side = 0.45 * head;
    let corner = |s: f64| {
        (
            (base.0 - s * uy).round() as i32,
            (base.1 + s * ux).round() as i32,
        )
    };
    let shaft_end = (base.0.round() as i32, base.1.round() as i32);
    root.draw(&PathElement::new(
        vec![from, shaft_end],
        color.stroke_width(3),
    ))?;
    root.draw(&Polygon::new(
        vec![to, corner(side), corner(-side)],
        color.filled(),
    ))?;
    Ok(())
}

/// The wall's surface across the view, hatched on its inside.
fn wall(root: &Area, view: &View, w: &Wall) -> DrawResult {
    let n = w.normal;
    let norm = n[0].hypot(n[1]);
    let n = [n[0] / norm, n[1] / norm];
    let t = [-n[1], n[0]];
    // Long enough to cross the view whatever its zoom; the drawing area clips it.
    let reach = 4.0 * f64::from(SIZE.0) / view.scale;
    let along = |s: f64| [w.point[0] + s * t[0], w.point[1] + s * t[1]];
    let (a, b) = (view.pixel(along(-reach)), view.pixel(along(reach)));
    let clip = root.clone().shrink(
        (VIEW.0 as u32, VIEW.1 as u32),
        ((VIEW.2 - VIEW.0) as u32, (VIEW.3 - VIEW.1) as u32),
    );
    let shift = |p: (i32, i32)| (p.0 - VIEW.0, p.1 - VIEW.1);
    let wall_color = WALL_COLOR;
    clip.draw(&PathElement::new(
        vec![shift(a), shift(b)],
        wall_color.stroke_width(3),
    ))?;
    // Hatches every 14 px along the surface, 10 px deep into the wall, slanted.
    let spacing = 14.0 / view.scale;
    let depth = 10.0 / view.scale;
    let count = (2.0 * reach / spacing) as i64;
    for k in 0..=count {
        let s = -reach + k as f64 * spacing;
        let p = along(s);
        let q = [
            p[0] - depth * (n[0] + 0.6 * t[0]),
            p[1] - depth * (n[1] + 0.6 * t[1]),
        ];
        let (pp, qq) = (view.pixel(p), view.pixel(q));
        let inside = |c: (i32, i32)| c.0 > VIEW.0 - 20 && c.0 < VIEW.2 + 20;
        if inside(pp) && pp.1 > VIEW.1 - 20 && pp.1 < VIEW.3 + 20 {
            clip.draw(&PathElement::new(vec![shift(pp), shift(qq)], wall_color))?;
        }
    }
    Ok(())
}

/// The pixels of a curve without repeats: a wide line is drawn segment by segment, and 1 ms
/// samples put many on one pixel.
fn polyline(points: impl Iterator<Item = (i32, i32)>) -> Vec<(i32, i32)> {
    let mut v: Vec<(i32, i32)> = Vec::new();
    for p in points {
        if v.last() != Some(&p) {
            v.push(p);
        }
    }
    v
}

/// The GIF's one colour table: white, then every colour a frame uses blended over white in
/// [`Palette::LEVELS`] steps (the edges plotters anti-aliases, the text). Each drawn pixel
/// takes its nearest entry, so the named colours stay exact and no frame needs quantizing.
struct Palette {
    colors: Vec<[u8; 3]>,
    nearest: std::collections::HashMap<[u8; 3], u8>,
}

impl Palette {
    const LEVELS: usize = 12;

    fn new() -> Self {
        let mut base: Vec<RGBColor> = vec![
            BLACK,
            LINK_COLOR,
            TIP_COLOR,
            PUSH_COLOR,
            CONTACT_COLOR,
            TRACE_COLOR,
            PLAN_COLOR,
            P_D_COLOR,
            WALL_COLOR,
            BASE_COLOR,
            BAR_COLOR,
        ];
        base.extend((0..DEFLECTION_STEPS).map(deflection_step));
        let mut colors = vec![[255u8; 3]];
        for c in base {
            for level in 1..=Self::LEVELS {
                let a = level as f64 / Self::LEVELS as f64;
                let mix = |v: u8| (255.0 + a * (f64::from(v) - 255.0)).round() as u8;
                let rgb = [mix(c.0), mix(c.1), mix(c.2)];
                if !colors.contains(&rgb) {
                    colors.push(rgb);
                }
            }
        }
        debug_assert!(colors.len() <= 256, "{} colours", colors.len());
        Palette {
            colors,
            nearest: std::collections::HashMap::new(),
        }
    }

    fn index(&mut self, rgb: [u8; 3]) -> u8 {
        if rgb == [255; 3] {
            return 0;
        }
        let colors = &self.colors;
        *self.nearest.entry(rgb).or_insert_with(|| {
            let d = |c: &[u8; 3]| -> i32 {
                (0..3)
                    .map(|i| (i32::from(c[i]) - i32::from(rgb[i])).pow(2))
                    .sum()
            };
            // At most 256 entries: the index fits in a byte.
            (0..colors.len())
                .min_by_key(|&k| d(&colors[k]))
                .expect("white at least") as u8
        })
    }

    /// The palette indices of a row of RGB pixels, appended to `out`. Drawn rows are long runs
    /// of one colour (white, a line), so a pixel like the one before takes its index unlooked.
    fn map_row(&mut self, rgb: &[u8], out: &mut Vec<u8>) {
        let mut last: Option<([u8; 3], u8)> = None;
        for p in rgb.chunks_exact(3) {
            let c = [p[0], p[1], p[2]];
            let index = match last {
                Some((l, i)) if l == c => i,
                _ => self.index(c),
            };
            last = Some((c, index));
            out.push(index);
        }
    }

    fn table(&self) -> Vec<u8> {
        self.colors.iter().flatten().copied().collect()
    }
}

/// The smallest rectangle (left, top, width, height, in pixels) holding every pixel of two RGB
/// images `width` pixels wide that differs.
fn changed(before: &[u8], after: &[u8], width: usize) -> Option<(usize, usize, usize, usize)> {
    let stride = 3 * width;
    let row = |y: usize| y * stride..(y + 1) * stride;
    let rows: Vec<usize> = (0..before.len() / stride)
        .filter(|&y| before[row(y)] != after[row(y)])
        .collect();
    let (&first, &last) = (rows.first()?, rows.last()?);
    let (mut left, mut right) = (stride - 1, 0);
    for &y in &rows {
        let pairs = || before[row(y)].iter().zip(&after[row(y)]);
        if let Some(l) = pairs().position(|(p, q)| p != q) {
            left = left.min(l);
        }
        if let Some(r) = pairs().rposition(|(p, q)| p != q) {
            right = right.max(r);
        }
    }
    let (left, right) = (left / 3, right / 3);
    Some((left, first, right + 1 - left, last + 1 - first))
}

/// Writes the animation of `records` to `path` (a GIF); returns its cost.
///
/// Every frame is drawn whole with plotters; the GIF holds the first frame and then, for each
/// next one, only the rectangle that changed (the rest is kept from before), in one fixed
/// palette: a fifth of the size of whole frames, and no per-frame colour quantizing.
pub fn write(
    path: &Path,
    scene: &Scene,
    records: &[Record],
    opts: &Options,
) -> Result<Written, Box<dyn std::error::Error>> {
    opts.validate()?;
    if records.is_empty() {
        return Err("no samples to animate".into());
    }
    let count = frame_count(records, opts);
    if count > MAX_FRAMES {
        return Err(format!(
            "{count} frames at animation speed {} and {} fps: more than {MAX_FRAMES}; \
             raise the speed or lower the fps",
            opts.speed, opts.fps
        )
        .into());
    }
    let start = Instant::now();
    let shown = frames(records, opts);
    let view = View::of(scene, records);
    let top = deflection_top(records);
    let plan = polyline(records.iter().map(|r| view.pixel(r.p_d)));
    let mut background = vec![0u8; 3 * SIZE.0 as usize * SIZE.1 as usize];
    {
        let root = BitMapBackend::with_buffer(&mut background, SIZE).into_drawing_area();
        draw_background(&root, scene, &view, top, &plan)?;
        root.present()?;
    }
    let drawing = Drawing {
        background,
        scene,
        view: &view,
        top,
        records,
        opts,
    };
    // The frames are drawn and encoded on every core, in contiguous parts: each part draws the
    // frame before its first again (from scratch) to know what changed, so the file is the
    // same, to the byte, whatever the number of parts.
    let parts = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .clamp(1, shown.len().div_ceil(8).max(1));
    let size = shown.len().div_ceil(parts);
    let encoded: Vec<Result<Vec<gif::Frame<'static>>, String>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..parts)
            .map(|p| {
                let range = p * size..((p + 1) * size).min(shown.len());
                let (shown, drawing) = (&shown, &drawing);
                s.spawn(move || drawing.part(shown, range).map_err(|e| e.to_string()))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err("a frame's drawing panicked".into()))
            })
            .collect()
    });
    let file =
        std::fs::File::create(path).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    let mut gif = gif::Encoder::new(
        std::io::BufWriter::new(file),
        SIZE.0 as u16,
        SIZE.1 as u16,
        &Palette::new().table(),
    )?;
    gif.set_repeat(gif::Repeat::Infinite)?;
    for part in encoded {
        for frame in part? {
            gif.write_lzw_pre_encoded_frame(&frame)?;
        }
    }
    let mut out = gif.into_inner()?;
    std::io::Write::flush(&mut out)?;
    drop(out);
    let bytes = std::fs::metadata(path)?.len();
    Ok(Written {
        path: path.to_path_buf(),
        frames: shown.len(),
        bytes,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// What every frame of one animation is drawn from.
struct Drawing<'a> {
    /// The frames' common background, RGB ([`draw_background`]).
    background: Vec<u8>,
    scene: &'a Scene,
    view: &'a View,
    top: f64,
    records: &'a [Record],
    opts: &'a Options,
}

impl Drawing<'_> {
    fn draw(&self, rgb: &mut [u8], k: usize) -> DrawResult {
        rgb.copy_from_slice(&self.background);
        let root = BitMapBackend::with_buffer(rgb, SIZE).into_drawing_area();
        draw_frame(
            &root,
            self.scene,
            self.view,
            self.top,
            self.records,
            k,
            self.opts,
        )?;
        root.present()?;
        Ok(())
    }

    /// The frames `range` of `shown`, each the rectangle that changed since the frame before
    /// (the first frame whole), mapped to the palette and LZW-encoded.
    fn part(
        &self,
        shown: &[usize],
        range: std::ops::Range<usize>,
    ) -> Result<Vec<gif::Frame<'static>>, Box<dyn std::error::Error>> {
        let (w, h) = (SIZE.0 as usize, SIZE.1 as usize);
        let mut palette = Palette::new();
        let mut rgb = vec![0u8; 3 * w * h];
        let mut before: Option<Vec<u8>> = None;
        if range.start > 0 {
            let mut b = vec![0u8; 3 * w * h];
            self.draw(&mut b, shown[range.start - 1])?;
            before = Some(b);
        }
        let mut out = Vec::with_capacity(range.len());
        for &k in &shown[range] {
            self.draw(&mut rgb, k)?;
            let (left, top_row, width, height) = match &before {
                None => (0, 0, w, h),
                // An unchanged frame still takes its time: one pixel, as it was.
                Some(b) => changed(b, &rgb, w).unwrap_or((0, 0, 1, 1)),
            };
            // Only the changed part is looked up in the palette and encoded.
            let mut part = Vec::with_capacity(width * height);
            for row in rgb.chunks_exact(3 * w).skip(top_row).take(height) {
                palette.map_row(&row[3 * left..3 * (left + width)], &mut part);
            }
            let mut frame = gif::Frame {
                delay: self.opts.delay_cs() as u16,
                dispose: gif::DisposalMethod::Keep,
                left: left as u16,
                top: top_row as u16,
                width: width as u16,
                height: height as u16,
                buffer: std::borrow::Cow::Owned(part),
                ..gif::Frame::default()
            };
            frame.make_lzw_pre_encoded();
            out.push(frame);
            match &mut before {
                Some(b) => b.copy_from_slice(&rgb),
                None => before = Some(rgb.clone()),
            }
        }
        Ok(out)
    }
}

/// What every frame shares, drawn once: the legend and scales, the wall and the planned path.
/// A frame draws over it ([`draw_frame`]); what it draws first (the title, the push's label)
/// lies outside the view, where the wall and the path are not, so the order is as it was.
fn draw_background(
    root: &Area,
    scene: &Scene,
    view: &View,
    top: f64,
    plan: &[(i32, i32)],
) -> DrawResult {
    root.fill(&WHITE)?;
    legend(root, scene, view, top)?;
    if let Some(w) = &scene.wall {
        wall(root, view, w)?;
    }
    root.draw(&PathElement::new(plan.to_vec(), PLAN_COLOR.stroke_width(2)))?;
    Ok(())
}

/// One frame: record `k` of `records`, over the [`draw_background`].
fn draw_frame(
    root: &Area,
    scene: &Scene,
    view: &View,
    top: f64,
    records: &[Record],
    k: usize,
    opts: &Options,
) -> DrawResult {
    let r = &records[k];
    let pace = if opts.speed == 1.0 {
        String::new()
    } else {
        format!("  ({} x real time)", opts.speed)
    };
    root.draw_text(
        &format!("{}: t = {:.2} s{pace}", scene.name, r.t),
        &("sans-serif", 20).into_font().color(&BLACK),
        (12, 10),
    )?;
    let f = r.f_ext;
    if f[0].hypot(f[1]) > 1e-9 {
        root.draw_text(
            &format!("push F = ({:+.1}, {:+.1}) N", f[0], f[1]),
            &("sans-serif", 16).into_font().color(&PUSH_COLOR),
            (280, 13),
        )?;
    }
    let trace = polyline(records[..=k].iter().map(|r| view.pixel(r.p)));
    root.draw(&PathElement::new(trace, TRACE_COLOR.stroke_width(2)))?;
    // The base: a grey block under joint 1.
    let base = view.pixel([0.0, 0.0]);
    root.draw(&Rectangle::new(
        [(base.0 - 14, base.1 + 6), (base.0 + 14, base.1 + 16)],
        BASE_COLOR.filled(),
    ))?;
    let arm = Pose::of(scene, r);
    let (elbow, tip) = (view.pixel(arm.elbow), view.pixel(arm.tip));
    root.draw(&PathElement::new(
        vec![base, elbow, tip],
        LINK_COLOR.stroke_width(7),
    ))?;
    let d = r.deflection();
    for (from, to, di) in [
        (base, view.pixel(arm.motor_elbow), d[0]),
        (elbow, view.pixel(arm.motor_tip), d[1]),
    ] {
        let c = deflection_color(di, top);
        root.draw(&PathElement::new(vec![from, to], c.stroke_width(3)))?;
        root.draw(&Circle::new(to, 3, c.filled()))?;
    }
    for joint in [base, elbow] {
        root.draw(&Circle::new(joint, 6, WHITE.filled()))?;
        root.draw(&Circle::new(joint, 6, LINK_COLOR.stroke_width(2)))?;
    }
    root.draw(&Circle::new(
        view.pixel(r.p_d),
        7,
        P_D_COLOR.stroke_width(2),
    ))?;
    // The push, its head on the tip: the hand pushes the arm.
    if f[0].hypot(f[1]) > 1e-9 {
        let tail = [
            arm.tip[0] - FORCE_SCALE * f[0],
            arm.tip[1] - FORCE_SCALE * f[1],
        ];
        arrow(root, view.pixel(tail), tip, PUSH_COLOR)?;
    }
    // The wall's contact: what the sensor measures beyond the push.
    if scene.wall.is_some() {
        let c = [
            r.signals.f[0] - scene.force_bias[0] - f[0],
            r.signals.f[1] - scene.force_bias[1] - f[1],
        ];
        if c[0].hypot(c[1]) > scene.force_threshold {
            let tail = [
                arm.tip[0] - FORCE_SCALE * c[0],
                arm.tip[1] - FORCE_SCALE * c[1],
            ];
            arrow(root, view.pixel(tail), tip, CONTACT_COLOR)?;
        }
    }
    // The recorded tip P, on top: where the plant says the tip is.
    root.draw(&Circle::new(view.pixel(r.p), 5, TIP_COLOR.filled()))?;
    Ok(())
}

/// The right panel: what each mark is, the force's scale and the deflection's colour scale.
fn legend(root: &Area, scene: &Scene, view: &View, top: f64) -> DrawResult {
    let x = VIEW.2 + 12;
    let font = ("sans-serif", 14).into_font().color(&BLACK);
    let mut y = 48;
    let mut item = |root: &Area, label: &str, mark: &dyn Fn(&Area, i32) -> DrawResult| {
        mark(root, y)?;
        root.draw_text(label, &font, (x + 34, y - 7))?;
        y += 24;
        Ok::<(), Box<dyn std::error::Error>>(())
    };
    item(root, "link at θ", &|a, y| {
        a.draw(&PathElement::new(
            vec![(x, y), (x + 26, y)],
            LINK_COLOR.stroke_width(7),
        ))?;
        Ok(())
    })?;
    item(root, "motor at θ_M", &|a, y| {
        a.draw(&PathElement::new(
            vec![(x, y), (x + 26, y)],
            deflection_color(0.5 * top, top).stroke_width(3),
        ))?;
        Ok(())
    })?;
    item(root, "planned path", &|a, y| {
        a.draw(&PathElement::new(
            vec![(x, y), (x + 26, y)],
            PLAN_COLOR.stroke_width(2),
        ))?;
        Ok(())
    })?;
    item(root, "P_d", &|a, y| {
        a.draw(&Circle::new((x + 13, y), 7, P_D_COLOR.stroke_width(2)))?;
        Ok(())
    })?;
    item(root, "tip P, trace", &|a, y| {
        a.draw(&PathElement::new(
            vec![(x, y), (x + 26, y)],
            TRACE_COLOR.stroke_width(2),
        ))?;
        a.draw(&Circle::new((x + 13, y), 5, TIP_COLOR.filled()))?;
        Ok(())
    })?;
    item(root, "push F", &|a, y| {
        arrow(a, (x, y), (x + 26, y), PUSH_COLOR)
    })?;
    if scene.wall.is_some() {
        item(root, "wall contact", &|a, y| {
            arrow(a, (x, y), (x + 26, y), CONTACT_COLOR)
        })?;
    }
    // The force scale: 1 N as long as the arrows draw it.
    y += 4;
    let one_newton = (FORCE_SCALE * view.scale).round() as i32;
    let bar = BAR_COLOR;
    root.draw(&PathElement::new(
        vec![(x, y), (x + one_newton, y)],
        bar.stroke_width(2),
    ))?;
    for end in [x, x + one_newton] {
        root.draw(&PathElement::new(vec![(end, y - 5), (end, y + 5)], bar))?;
    }
    root.draw_text("1 N", &font, (x + one_newton + 8, y - 7))?;
    // The deflection's colour scale, one box per step, 0 at the bottom.
    y += 26;
    root.draw_text("|θ_M − θ| (mrad)", &font, (x, y))?;
    y += 22;
    let box_h = 16;
    for k in 0..DEFLECTION_STEPS {
        let row = y + (DEFLECTION_STEPS - 1 - k) as i32 * box_h;
        let d = (k as f64 + 0.5) / DEFLECTION_STEPS as f64 * top;
        root.draw(&Rectangle::new(
            [(x, row), (x + 22, row + box_h)],
            deflection_color(d, top).filled(),
        ))?;
    }
    let right = Pos::new(HPos::Left, VPos::Center);
    let label = font.clone().pos(right);
    root.draw_text(&format!("{:.0}", 1e3 * top), &label, (x + 30, y))?;
    root.draw_text("0", &label, (x + 30, y + DEFLECTION_STEPS as i32 * box_h))?;
    Ok(())
}
