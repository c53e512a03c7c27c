//! The report directory: the log, the summary (Markdown and JSON) and the pictures of
//! the paper's figures 3 to 6, as PNG:
//!
//! | file | what (paper) |
//! |---|---|
//! | `path3d.png` | the 3D path against the reference (fig. 3, first row) |
//! | `axes.png` | x, y and z against time (fig. 3, rows 2-4) |
//! | `error.png` | Euclidean error with the tolerance (fig. 4) |
//! | `delays.png` | uplink, execution and downlink delay over time and their histograms (fig. 5) |
//! | `cpu.png` | CPU user and system time of the controller and of the edge machine (fig. 6) |
//!
//! Text is drawn with a TrueType font read at run time (`EDGE_MPC_FONT`, else DejaVu Sans
//! or Liberation Sans from the usual Debian paths: package `fonts-dejavu-core`).

use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::recorder::{FlightLog, Histogram, Summary, controller_cpu_series, markdown, summarize};

const FONT: &str = "sans-serif";
const REF: RGBColor = RGBColor(220, 40, 40);
const REAL: RGBColor = RGBColor(30, 90, 200);
const GREY: RGBColor = RGBColor(150, 150, 150);
const GREEN: RGBColor = RGBColor(40, 150, 60);
const ORANGE: RGBColor = RGBColor(230, 140, 20);

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type Res = anyhow::Result<()>;
/// A named, coloured line of (time, ms) points.
type Line<'a> = (&'a str, RGBColor, Vec<(f64, f64)>);

fn font_candidates() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::env::var_os("EDGE_MPC_FONT")
        .map(PathBuf::from)
        .into_iter()
        .collect();
    v.extend(
        [
            "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
            "/usr/share/fonts/TTF/DejaVuSans.ttf",
            "/usr/share/fonts/dejavu/DejaVuSans.ttf",
            "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
            "/usr/share/fonts/truetype/freefont/FreeSans.ttf",
        ]
        .map(PathBuf::from),
    );
    v
}

/// Registers the font the pictures use (once).
pub fn init_font() -> anyhow::Result<()> {
    static DONE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    DONE.get_or_init(|| {
        let path = font_candidates().into_iter().find(|p| p.exists()).ok_or_else(|| {
            "no TrueType font found for the report's pictures: install fonts-dejavu-core, or set EDGE_MPC_FONT to a .ttf file".to_owned()
        })?;
        let bytes: &'static [u8] = Box::leak(std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?.into_boxed_slice());
        plotters::style::register_font(FONT, FontStyle::Normal, bytes).map_err(|_| format!("{} is not a usable TrueType font", path.display()))
    })
    .clone()
    .map_err(anyhow::Error::msg)
}

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing: {e:?}")
}

fn range(values: impl Iterator<Item = f64>, min_span: f64) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        return (0.0, min_span);
    }
    let mid = (lo + hi) / 2.0;
    let half = ((hi - lo) / 2.0).max(min_span / 2.0) * 1.08;
    (mid - half, mid + half)
}

/// Writes the log, `summary.json`, `summary.md` and the pictures into `dir`; returns the summary.
pub fn write_report(log: &FlightLog, dir: &Path) -> anyhow::Result<Summary> {
    log.save(dir)?;
    let summary = summarize(log);
    std::fs::write(dir.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;
    std::fs::write(dir.join("summary.md"), markdown(&summary))?;
    draw_all(log, &summary, dir)?;
    Ok(summary)
}

/// Draws every picture into `dir`.
pub fn draw_all(log: &FlightLog, summary: &Summary, dir: &Path) -> Res {
    init_font()?;
    if log.samples.is_empty() {
        bail!("the flight log has no samples: nothing to draw");
    }
    let title = format!(
        "{} ({} / {})",
        summary.trajectory, summary.uplink_delay, summary.downlink_delay
    );
    let png = |name: &str| dir.join(name);
    {
        let p = png("path3d.png");
        let root = BitMapBackend::new(&p, (900, 800)).into_drawing_area();
        path3d(&root, log, &title).with_context(|| p.display().to_string())?;
        root.present().map_err(err)?;
    }
    {
        let p = png("axes.png");
        let root = BitMapBackend::new(&p, (1200, 900)).into_drawing_area();
        axes(&root, log, &title)?;
        root.present().map_err(err)?;
    }
    {
        let p = png("error.png");
        let root = BitMapBackend::new(&p, (1200, 500)).into_drawing_area();
        error(&root, log, summary, &title)?;
        root.present().map_err(err)?;
    }
    {
        let p = png("delays.png");
        let root = BitMapBackend::new(&p, (1500, 850)).into_drawing_area();
        delays(&root, log, &title)?;
        root.present().map_err(err)?;
    }
    {
        let p = png("cpu.png");
        let root = BitMapBackend::new(&p, (1200, 700)).into_drawing_area();
        cpu(&root, log, &title)?;
        root.present().map_err(err)?;
    }
    Ok(())
}

fn legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
) -> Res {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 15))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(err)
}

fn path3d(root: &Area<'_>, log: &FlightLog, title: &str) -> Res {
    root.fill(&WHITE).map_err(err)?;
    let s = &log.samples;
    let xs = range(s.iter().flat_map(|v| [v.position[0], v.reference[0]]), 1.0);
    let ys = range(s.iter().flat_map(|v| [v.position[1], v.reference[1]]), 1.0);
    let zs = (
        0.0,
        range(s.iter().flat_map(|v| [v.position[2], v.reference[2]]), 1.0).1,
    );
    let mut chart = ChartBuilder::on(root)
        .caption(format!("3D path: {title}"), (FONT, 24))
        .margin(20)
        .build_cartesian_3d(xs.0..xs.1, zs.0..zs.1, ys.0..ys.1)
        .map_err(err)?;
    chart.with_projection(|mut p| {
        p.pitch = 0.45;
        p.yaw = 0.7;
        p.scale = 0.85;
        p.into_matrix()
    });
    chart
        .configure_axes()
        .label_style((FONT, 14))
        .light_grid_style(BLACK.mix(0.12))
        .max_light_lines(3)
        .draw()
        .map_err(err)?;
    chart
        .draw_series(
            s.iter()
                .step_by(10)
                .map(|v| Circle::new((v.reference[0], v.reference[2], v.reference[1]), 3, REF.filled())),
        )
        .map_err(err)?
        .label("reference (every 0.1 s)")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, REF.filled()));
    chart
        .draw_series(LineSeries::new(
            s.iter().map(|v| (v.position[0], v.position[2], v.position[1])),
            REAL.stroke_width(2),
        ))
        .map_err(err)?
        .label("UAV")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], REAL.stroke_width(2)));
    legend(&mut chart)?;
    root.draw(&Text::new(
        "x, y: horizontal; vertical axis: z (m)",
        (20, 770),
        (FONT, 14).into_font(),
    ))
    .map_err(err)?;
    Ok(())
}

fn takeoff_band<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    takeoff: f64,
    lo: f64,
    hi: f64,
) -> Res {
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(0.0, lo), (takeoff, hi)],
            GREY.mix(0.15).filled(),
        )))
        .map_err(err)?;
    Ok(())
}

fn axes(root: &Area<'_>, log: &FlightLog, title: &str) -> Res {
    root.fill(&WHITE).map_err(err)?;
    let (top, rest) = root.split_vertically(40);
    top.draw(&Text::new(
        format!("Position against time: {title}"),
        (20, 10),
        (FONT, 22).into_font(),
    ))
    .map_err(err)?;
    let s = &log.samples;
    let t_end = s.last().map_or(1.0, |v| v.t);
    let takeoff = log.extras.meta.takeoff_s;
    for (i, area) in rest.split_evenly((3, 1)).iter().enumerate() {
        let name = ["x", "y", "z"][i];
        let (lo, hi) = range(s.iter().flat_map(|v| [v.position[i], v.reference[i]]), 0.5);
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_end, lo..hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(format!("{name} (m)"))
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 15))
            .light_line_style(BLACK.mix(0.05))
            .draw()
            .map_err(err)?;
        takeoff_band(&mut chart, takeoff, lo, hi)?;
        chart
            .draw_series(LineSeries::new(
                s.iter().map(|v| (v.t, v.reference[i])),
                REF.stroke_width(5),
            ))
            .map_err(err)?
            .label("reference")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], REF.stroke_width(5)));
        chart
            .draw_series(LineSeries::new(
                s.iter().map(|v| (v.t, v.position[i])),
                REAL.stroke_width(2),
            ))
            .map_err(err)?
            .label("UAV")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], REAL.stroke_width(2)));
        legend(&mut chart)?;
    }
    Ok(())
}

fn error(root: &Area<'_>, log: &FlightLog, summary: &Summary, title: &str) -> Res {
    root.fill(&WHITE).map_err(err)?;
    let s = &log.samples;
    let t_end = s.last().map_or(1.0, |v| v.t);
    let tol = summary.tolerance_m;
    let euclid_tol = tol * 3f64.sqrt();
    let after_max = s
        .iter()
        .filter(|v| v.t >= summary.takeoff_s)
        .map(|v| norm(v.error()))
        .fold(0.0, f64::max);
    let hi = (euclid_tol * 1.3).max(after_max * 1.15);
    let mut chart = ChartBuilder::on(root)
        .caption(format!("Euclidean error: {title}"), (FONT, 22))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_end, 0.0..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("error (m)")
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .light_line_style(BLACK.mix(0.05))
        .draw()
        .map_err(err)?;
    takeoff_band(&mut chart, summary.takeoff_s, 0.0, hi)?;
    chart
        .draw_series(LineSeries::new(
            s.iter().map(|v| (v.t, norm(v.error()).min(hi))),
            REAL.stroke_width(2),
        ))
        .map_err(err)?
        .label("Euclidean error")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], REAL.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(
            s.iter()
                .map(|v| (v.t, v.error().iter().map(|e| e.abs()).fold(0.0, f64::max).min(hi))),
            GREEN.mix(0.7),
        ))
        .map_err(err)?
        .label("largest per-axis error")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], GREEN));
    chart
        .draw_series(LineSeries::new(
            [(0.0, euclid_tol), (t_end, euclid_tol)],
            REF.stroke_width(2),
        ))
        .map_err(err)?
        .label(format!("tolerance {tol} m per axis = {euclid_tol:.2} m Euclidean"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], REF.stroke_width(2)));
    chart
        .draw_series(LineSeries::new([(0.0, tol), (t_end, tol)], ORANGE.stroke_width(1)))
        .map_err(err)?
        .label(format!("{tol} m (per-axis tolerance)"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], ORANGE));
    legend(&mut chart)?;
    root.draw(&Text::new(
        format!(
            "grey: take-off (before {:.0} s), not counted. RMS {:.3} m, max {:.3} m after it",
            summary.takeoff_s, summary.rms_error_m, summary.max_error_m
        ),
        (80, 478),
        (FONT, 14).into_font(),
    ))
    .map_err(err)?;
    Ok(())
}

fn norm(e: [f64; 3]) -> f64 {
    (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
}

/// A time series panel: point series (per message) and line series (windowed quantiles), in ms.
fn series_panel(area: &Area<'_>, caption: &str, t_end: f64, points: &[(f64, f64)], lines: &[Line<'_>]) -> Res {
    let hi = points
        .iter()
        .map(|p| p.1)
        .chain(lines.iter().flat_map(|l| l.2.iter().map(|p| p.1)))
        .fold(0.0, f64::max)
        .max(0.1)
        * 1.1;
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 17))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t_end, 0.0..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("ms")
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .light_line_style(BLACK.mix(0.05))
        .draw()
        .map_err(err)?;
    if !points.is_empty() {
        chart
            .draw_series(points.iter().map(|p| Circle::new(*p, 1, REAL.mix(0.6).filled())))
            .map_err(err)?
            .label("per message (UAV side)")
            .legend(|(x, y)| Circle::new((x + 10, y), 3, REAL.filled()));
    }
    for (name, color, data) in lines {
        let c = *color;
        chart
            .draw_series(LineSeries::new(data.iter().copied(), c.stroke_width(2)))
            .map_err(err)?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    legend(&mut chart)?;
    Ok(())
}

fn bucket_label(le: f64) -> String {
    if le >= f64::MAX / 2.0 {
        "Inf".into()
    } else {
        format!("{}", (le * 1e3 * 1000.0).round() / 1000.0)
    }
}

/// A histogram panel over the controller's Prometheus buckets (or, without them, over the samples).
fn histogram_panel(area: &Area<'_>, caption: &str, h: Option<&Histogram>, fallback_seconds: &[f64]) -> Res {
    let fallback;
    let h = match h.filter(|h| h.count > 0.0) {
        Some(h) => h,
        None => {
            let le = vec![0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, f64::MAX];
            let mut counts = vec![0.0; le.len()];
            for s in fallback_seconds.iter().filter(|s| s.is_finite()) {
                let i = le.iter().position(|b| s <= b).unwrap_or(le.len() - 1);
                counts[i] += 1.0;
            }
            fallback = Histogram {
                le,
                counts,
                sum: fallback_seconds.iter().sum(),
                count: fallback_seconds.len() as f64,
            };
            &fallback
        }
    };
    // only the buckets from the first to the last that hold a sample, with one either side
    let first = h.counts.iter().position(|c| *c > 0.0).unwrap_or(0).saturating_sub(1);
    let last = (h.counts.iter().rposition(|c| *c > 0.0).unwrap_or(0) + 1).min(h.counts.len().saturating_sub(1));
    let hi = h.counts.iter().copied().fold(0.0, f64::max).max(1.0) * 1.1;
    let n = (last + 1 - first) as f64;
    let labels: Vec<String> = h.le[first..=last].iter().map(|l| bucket_label(*l)).collect();
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 17))
        .margin(10)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..n, 0.0..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(labels.len() * 2 + 1)
        .x_label_formatter(&|x| {
            let i = x.floor() as usize;
            let every = if labels.len() > 10 { 2 } else { 1 };
            if (x - x.floor() - 0.5).abs() < 0.26 && i.is_multiple_of(every) {
                labels.get(i).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .x_desc("bucket upper bound (ms)")
        .y_desc("messages")
        .label_style((FONT, 12))
        .axis_desc_style((FONT, 14))
        .draw()
        .map_err(err)?;
    chart
        .draw_series(
            h.counts[first..=last]
                .iter()
                .enumerate()
                .map(|(i, c)| Rectangle::new([(i as f64 + 0.1, 0.0), (i as f64 + 0.9, *c)], REAL.mix(0.75).filled())),
        )
        .map_err(err)?;
    Ok(())
}

fn delays(root: &Area<'_>, log: &FlightLog, title: &str) -> Res {
    root.fill(&WHITE).map_err(err)?;
    let (top, rest) = root.split_vertically(40);
    top.draw(&Text::new(format!("Delays: {title}"), (20, 10), (FONT, 22).into_font()))
        .map_err(err)?;
    let panels = rest.split_evenly((2, 3));
    let t_end = log.samples.last().map_or(1.0, |v| v.t);
    let polls = &log.extras.polls;
    let windowed = |f: fn(&edge_mpc_controller::status::StatusReport) -> Option<f64>| -> Vec<(f64, f64)> {
        polls.iter().filter_map(|p| f(&p.status).map(|v| (p.t, v))).collect()
    };
    let d1: Vec<(f64, f64)> = log
        .samples
        .iter()
        .filter(|s| s.uplink_hold.is_finite())
        .map(|s| (s.t, s.uplink_hold * 1e3))
        .collect();
    let d3: Vec<(f64, f64)> = log.downlink.iter().map(|d| (d.t, d.delay * 1e3)).collect();
    series_panel(
        &panels[0],
        "d1 uplink (UAV to edge)",
        t_end,
        &d1,
        &[
            ("controller: windowed p99", REF, windowed(|s| s.uplink.p99_ms)),
            ("controller: windowed max", ORANGE, windowed(|s| s.uplink.max_ms)),
        ],
    )?;
    series_panel(
        &panels[1],
        "d2 execution (controller step)",
        t_end,
        &[],
        &[
            ("windowed median", GREEN, windowed(|s| s.execution.p50_ms)),
            ("windowed p99", REF, windowed(|s| s.execution.p99_ms)),
            ("windowed max", ORANGE, windowed(|s| s.execution.max_ms)),
        ],
    )?;
    series_panel(
        &panels[2],
        "d3 downlink (edge to UAV)",
        t_end,
        &d3,
        &[
            ("controller: windowed p99", REF, windowed(|s| s.downlink.p99_ms)),
            ("controller: windowed max", ORANGE, windowed(|s| s.downlink.max_ms)),
        ],
    )?;
    let hist = &log.extras.histograms;
    let holds: Vec<f64> = log.samples.iter().map(|s| s.uplink_hold).collect();
    let downs: Vec<f64> = log.downlink.iter().map(|d| d.delay).collect();
    histogram_panel(&panels[3], "d1 histogram (controller)", hist.get("uplink"), &holds)?;
    histogram_panel(&panels[4], "d2 histogram (controller)", hist.get("execution"), &[])?;
    histogram_panel(&panels[5], "d3 histogram (controller)", hist.get("downlink"), &downs)?;
    Ok(())
}

fn stacked_bars(area: &Area<'_>, caption: &str, t_end: f64, data: &[(f64, f64, f64)], y_desc: &str) -> Res {
    let hi = data.iter().map(|d| d.1 + d.2).fold(0.0, f64::max).max(5.0) * 1.15;
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t_end, 0.0..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc(y_desc)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .light_line_style(BLACK.mix(0.05))
        .draw()
        .map_err(err)?;
    let width = data.windows(2).map(|w| w[1].0 - w[0].0).fold(f64::INFINITY, f64::min);
    let width = if width.is_finite() { width * 0.8 } else { 0.4 };
    chart
        .draw_series(
            data.iter()
                .map(|(t, u, _)| Rectangle::new([(t - width, 0.0), (*t, *u)], REF.mix(0.85).filled())),
        )
        .map_err(err)?
        .label("user (us)")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], REF.filled()));
    chart
        .draw_series(
            data.iter()
                .map(|(t, u, s)| Rectangle::new([(t - width, *u), (*t, u + s)], REAL.mix(0.85).filled())),
        )
        .map_err(err)?
        .label("system (sy)")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], REAL.filled()));
    legend(&mut chart)?;
    Ok(())
}

fn cpu(root: &Area<'_>, log: &FlightLog, title: &str) -> Res {
    root.fill(&WHITE).map_err(err)?;
    let (top, rest) = root.split_vertically(40);
    top.draw(&Text::new(format!("CPU: {title}"), (20, 10), (FONT, 22).into_font()))
        .map_err(err)?;
    let panels = rest.split_evenly((2, 1));
    let t_end = log.samples.last().map_or(1.0, |v| v.t);
    stacked_bars(
        &panels[0],
        "controller process (its /status cpu times)",
        t_end,
        &controller_cpu_series(&log.extras.polls),
        "% of one core",
    )?;
    let host: Vec<(f64, f64, f64)> = log
        .extras
        .host_cpu
        .iter()
        .map(|c| (c.t, c.user_pct, c.system_pct))
        .collect();
    stacked_bars(
        &panels[1],
        "edge machine, all processes (/proc/stat)",
        t_end,
        &host,
        "% of all cores",
    )?;
    Ok(())
}

/// For the tests that draw: whether the font loads; without it, a failure under `CI`,
/// else SKIPPED on the terminal.
#[cfg(test)]
pub(crate) fn font_or_skip() -> bool {
    if init_font().is_ok() {
        return true;
    }
    let why = "no TrueType font (install fonts-dejavu-core)";
    assert!(
        std::env::var_os("CI").is_none(),
        "{why}: CI is set, so this is a failure"
    );
    let _ = std::io::Write::write_fmt(&mut std::io::stderr(), format_args!("SKIPPED: {why}\n"));
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recorder::{DownlinkSample, Extras, FlightMeta, HostCpu, Sample, StatusPoll};

    #[test]
    fn report_files_are_written_and_are_pngs() {
        if !font_or_skip() {
            return;
        }
        let samples: Vec<Sample> = (0..500)
            .map(|k| {
                let t = k as f64 * 0.02;
                let r = [2.0 * (t / 3.0).cos(), 2.0 * (t / 3.0).sin(), 1.5, 0.0, 0.0, 0.0];
                Sample {
                    t,
                    reference: r,
                    position: [r[0] + 0.05, r[1], (t / 2.0).min(1.5)],
                    uplink_hold: 0.001 * (k % 7) as f64,
                    ..Sample::default()
                }
            })
            .collect();
        let mut status = edge_mpc_controller::status::StatusReport::default();
        let polls = (0..10)
            .map(|k| {
                status.cpu.user_seconds += 0.2;
                status.execution.p99_ms = Some(0.5 + k as f64 * 0.01);
                StatusPoll {
                    t: k as f64,
                    status: status.clone(),
                }
            })
            .collect();
        let log = FlightLog {
            samples,
            downlink: (0..300)
                .map(|k| DownlinkSample {
                    t: k as f64 * 0.03,
                    delay: 0.0002 * (k % 5) as f64,
                })
                .collect(),
            commands: Vec::new(),
            extras: Extras {
                meta: FlightMeta {
                    trajectory: "circle".into(),
                    duration_s: 10.0,
                    takeoff_s: 3.0,
                    tolerance_m: 0.4,
                    ..FlightMeta::default()
                },
                polls,
                host_cpu: (1..10)
                    .map(|k| HostCpu {
                        t: k as f64,
                        user_pct: 20.0,
                        system_pct: 5.0,
                    })
                    .collect(),
                histograms: Default::default(),
            },
        };
        let dir = std::env::temp_dir().join(format!("uav-sim-report-{}", std::process::id()));
        let summary = write_report(&log, &dir).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(summary.trajectory, "circle");
        for f in [
            "path3d.png",
            "axes.png",
            "error.png",
            "delays.png",
            "cpu.png",
            "summary.md",
            "summary.json",
            "flight.csv",
        ] {
            let bytes = std::fs::read(dir.join(f)).unwrap_or_default();
            assert!(bytes.len() > 100, "{f} is empty");
            if f.ends_with(".png") {
                assert_eq!(&bytes[1..4], b"PNG", "{f}");
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
