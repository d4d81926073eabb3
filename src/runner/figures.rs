//! PNG figures of a run, one for each of the paper's figures 2 to 7, and V over time.

use super::results::Record;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

type Series = (String, Vec<(f64, f64)>);

const COLORS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

fn bounds(series: &[Series]) -> ((f64, f64), (f64, f64)) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, pts) in series {
        for &(a, b) in pts {
            x = (x.0.min(a), x.1.max(a));
            y = (y.0.min(b), y.1.max(b));
        }
    }
    let pad = |(lo, hi): (f64, f64)| {
        if !lo.is_finite() {
            return (0.0, 1.0);
        }
        let span = (hi - lo).max(1e-9 * (1.0 + lo.abs()));
        (lo - 0.05 * span, hi + 0.05 * span)
    };
    (pad(x), pad(y))
}

/// A line chart; `dashed` series (by index) are drawn thin, as planned or reference curves.
fn chart(
    path: &Path,
    caption: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    equal_aspect: bool,
) -> Result<(), Box<dyn std::error::Error>> {
    let size = if equal_aspect { (800, 700) } else { (900, 500) };
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE)?;
    let ((mut x0, mut x1), (mut y0, mut y1)) = bounds(series);
    if equal_aspect {
        // Same metres per pixel on both axes, so the path looks as it is.
        let (w, h) = (size.0 as f64 - 100.0, size.1 as f64 - 110.0);
        let scale = ((x1 - x0) / w).max((y1 - y0) / h);
        let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
        (x0, x1) = (cx - 0.5 * scale * w, cx + 0.5 * scale * w);
        (y0, y1) = (cy - 0.5 * scale * h, cy + 0.5 * scale * h);
    }
    let mut c = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    c.configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for (k, (name, pts)) in series.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        c.draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))?
            .label(name.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    root.present()?;
    Ok(())
}

fn over_time(records: &[Record], name: &str, f: impl Fn(&Record) -> f64) -> Series {
    (
        name.to_string(),
        records.iter().map(|r| (r.t, f(r))).collect(),
    )
}

/// A curve over time: its name and what of a record it plots.
type Curve = (&'static str, fn(&Record) -> f64);

/// A figure over time: its file, caption and y label, and its curves.
struct OverTime {
    file: &'static str,
    caption: &'static str,
    y_label: &'static str,
    curves: &'static [Curve],
}

/// Figures 3 to 7 and V, in the order they are written.
const OVER_TIME: [OverTime; 6] = [
    OverTime {
        file: "fig3_force.png",
        caption: "Fig. 3: force measured at the end effector",
        y_label: "F (N)",
        curves: &[("F x", |r| r.signals.f[0]), ("F y", |r| r.signals.f[1])],
    },
    OverTime {
        file: "fig4_xy_time.png",
        caption: "Fig. 4: planned and actual x and y",
        y_label: "position (m)",
        curves: &[
            ("x_d", |r| r.p_d[0]),
            ("x", |r| r.p[0]),
            ("y_d", |r| r.p_d[1]),
            ("y", |r| r.p[1]),
        ],
    },
    OverTime {
        file: "fig5_joint_angles.png",
        caption: "Fig. 5: link and motor angles",
        y_label: "angle (rad)",
        curves: &[
            ("theta 1", |r| r.signals.theta[0]),
            ("theta_m 1", |r| r.signals.theta_m[0]),
            ("theta 2", |r| r.signals.theta[1]),
            ("theta_m 2", |r| r.signals.theta_m[1]),
        ],
    },
    OverTime {
        file: "fig6_spring_deflection.png",
        caption: "Fig. 6: joint spring deflection theta_m - theta",
        y_label: "deflection (mrad)",
        curves: &[
            ("spring 1", |r| 1e3 * r.deflection()[0]),
            ("spring 2", |r| 1e3 * r.deflection()[1]),
        ],
    },
    OverTime {
        file: "fig7_control_inputs.png",
        caption: "Fig. 7: motor torque commands",
        y_label: "u (N.m)",
        curves: &[("u 1", |r| r.u[0]), ("u 2", |r| r.u[1])],
    },
    OverTime {
        file: "lyapunov_V.png",
        caption: "Lyapunov function V (eq. 18)",
        y_label: "V",
        curves: &[("V", |r| r.v)],
    },
];

/// Writes the figures into `dir`; returns their paths.
pub fn write_all(
    dir: &Path,
    records: &[Record],
) -> Result<Vec<PathBuf>, Box<dyn std::error::Error>> {
    let mut written = Vec::new();
    let mut out = |file: &str| {
        let p = dir.join(file);
        written.push(p.clone());
        p
    };
    let r = records;
    chart(
        &out("fig2_workspace_path.png"),
        "Fig. 2: planned and actual end-effector path",
        "x (m)",
        "y (m)",
        &[
            (
                "planned P_d".into(),
                r.iter().map(|r| (r.p_d[0], r.p_d[1])).collect(),
            ),
            (
                "actual P".into(),
                r.iter().map(|r| (r.p[0], r.p[1])).collect(),
            ),
        ],
        true,
    )?;
    for fig in &OVER_TIME {
        let series: Vec<Series> = fig
            .curves
            .iter()
            .map(|&(name, value)| over_time(r, name, value))
            .collect();
        chart(
            &out(fig.file),
            fig.caption,
            "t (s)",
            fig.y_label,
            &series,
            false,
        )?;
    }
    Ok(written)
}
