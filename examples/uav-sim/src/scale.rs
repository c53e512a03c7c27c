//! The fleet benchmark's results (`make scale`): one point per fleet size K, measured on
//! the edge node, its Markdown table, where it first misses the goal, and its picture.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context as _;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use crate::fleet::FleetSummary;

/// A named, coloured line of (K, value) points.
/// A curve: its name, colour, points, and whether it is a second layout's (drawn paler,
/// with hollow markers).
type Series = (String, RGBColor, Vec<(f64, f64)>, bool);

/// Values at or below this are drawn on it: the y axes are logarithmic (a fleet that falls
/// apart is orders of magnitude off one that flies).
const FLOOR: f64 = 0.01;

/// What a fleet of K UAVs cost and how it flew.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScalePoint {
    /// UAVs (MpcControllers).
    pub k: usize,
    /// How the ROS masters were laid out: `per-controller` or `shared`.
    #[serde(default)]
    pub masters: String,
    /// From the first apply to every MpcController Ready, s.
    pub ready_s: f64,
    /// The fleet's flight: every UAV's numbers and the worst of each.
    pub fleet: FleetSummary,
    /// CPU over the flight, % of one core: the mean over the MPC pods and the largest,
    /// the mean over the ROS master pods, the operator, the simulator (not on a real edge
    /// node: the UAVs fly elsewhere) and the whole node (% of all its cores).
    pub controller_cpu_pct: f64,
    pub controller_cpu_max_pct: f64,
    pub master_cpu_pct: f64,
    pub operator_cpu_pct: f64,
    pub simulator_cpu_pct: f64,
    pub node_cpu_pct: f64,
    /// The node's 1-minute load average at the end of the flight.
    pub load1: f64,
    /// Resident memory, MiB: mean per MPC pod, per ROS master pod, the operator's.
    pub controller_mem_mib: f64,
    pub master_mem_mib: f64,
    pub operator_mem_mib: f64,
    /// The operator's requests to the API server per second over the flight (at rest:
    /// every controller Ready), and by verb.
    pub operator_api_rps: f64,
    #[serde(default)]
    pub operator_api_by_verb: std::collections::BTreeMap<String, f64>,
    /// Pods on the node during the flight, and the kubelet's limit.
    pub pods: usize,
    pub max_pods: Option<usize>,
}

impl ScalePoint {
    /// Every UAV within the tolerance on every axis, under the miss bound, never in failsafe.
    pub fn meets_goal(&self) -> bool {
        self.fleet.meeting_goal == self.k && self.fleet.uavs.len() == self.k
    }
}

/// The first K that misses the goal, if any.
pub fn knee(points: &[ScalePoint]) -> Option<&ScalePoint> {
    points.iter().find(|p| !p.meets_goal())
}

fn ms(v: Option<f64>) -> String {
    v.map(|v| format!("{v:.2}")).unwrap_or_else(|| "-".into())
}

/// The table: one row per K.
pub fn scale_markdown(points: &[ScalePoint]) -> String {
    let mut m = String::new();
    let _ = writeln!(
        m,
        "| K | masters | ready | goal met | worst axis error | RMS (mean) | d2 p99 | d1 p99 | d3 p99 | misses (all / worst UAV) | largest command gap | CPU per MPC pod (max) | CPU per master | operator CPU | simulator CPU | node CPU | load | MiB per MPC pod / master / operator | operator API req/s | pods |"
    );
    let _ = writeln!(m, "|{}", "---|".repeat(20));
    for p in points {
        let _ = writeln!(
            m,
            "| {} | {} | {:.1} s | {}/{} | {:.3} m | {:.3} m | {} ms | {} ms | {} ms | {:.3}% / {:.3}% | {} ms | {:.1}% ({:.1}%) | {:.1}% | {:.1}% | {:.1}% | {:.0}% | {:.2} | {:.0} / {:.0} / {:.0} | {:.2} | {}{} |",
            p.k,
            p.masters,
            p.ready_s,
            p.fleet.meeting_goal,
            p.k,
            p.fleet.worst_axis_error_m,
            p.fleet.mean_rms_error_m,
            ms(p.fleet.worst_execution_p99_ms),
            ms(p.fleet.worst_uplink_p99_ms),
            ms(p.fleet.worst_downlink_p99_ms),
            p.fleet.miss_ratio * 100.0,
            p.fleet.worst_miss_ratio * 100.0,
            ms(p.fleet.worst_command_gap_ms),
            p.controller_cpu_pct,
            p.controller_cpu_max_pct,
            p.master_cpu_pct,
            p.operator_cpu_pct,
            p.simulator_cpu_pct,
            p.node_cpu_pct,
            p.load1,
            p.controller_mem_mib,
            p.master_mem_mib,
            p.operator_mem_mib,
            p.operator_api_rps,
            p.pods,
            p.max_pods.map(|n| format!(" of {n}")).unwrap_or_default(),
        );
    }
    m
}

/// The curve against K: deadline misses and the worst tracking error, the worst p99 of
/// the three delays, and CPU per pod and of the node.
pub fn draw_scale(points: &[ScalePoint], path: &Path) -> anyhow::Result<()> {
    crate::report::init_font()?;
    anyhow::ensure!(!points.is_empty(), "no point to draw");
    let err = |e: &dyn std::fmt::Debug| anyhow::anyhow!("{e:?}");
    let root = BitMapBackend::new(path, (1200, 1200)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let panels = root.split_evenly((3, 1));
    let k_max = points.iter().map(|p| p.k).max().unwrap_or(1) as f64;
    let x = 0.0..(k_max * 1.05).max(1.0);
    let lines = |area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
                 title: &str,
                 unit: &str,
                 series: Vec<Series>|
     -> anyhow::Result<()> {
        let top = series
            .iter()
            .flat_map(|s| s.2.iter().map(|p| p.1))
            .filter(|v| v.is_finite())
            .fold(0.0f64, f64::max)
            .max(FLOOR * 10.0)
            * 2.0;
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(64)
            .build_cartesian_2d(x.clone(), (FLOOR..top).log_scale())
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("UAVs (K)")
            .y_desc(unit)
            .draw()
            .map_err(|e| err(&e))?;
        for (name, colour, pts, second) in series {
            let pts: Vec<(f64, f64)> = pts.into_iter().map(|(k, v)| (k, v.max(FLOOR))).collect();
            let style = if second {
                colour.mix(0.45).stroke_width(2)
            } else {
                colour.stroke_width(2)
            };
            chart
                .draw_series(LineSeries::new(pts.clone(), style))
                .map_err(|e| err(&e))?
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
            let marker = if second { style } else { colour.filled() };
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 4, marker)))
                .map_err(|e| err(&e))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(|e| err(&e))?;
        Ok(())
    };
    // one curve per layout of the masters, in the order they were flown
    let mut layouts: Vec<&str> = Vec::new();
    for p in points {
        if !layouts.contains(&p.masters.as_str()) {
            layouts.push(&p.masters);
        }
    }
    let curves = |name: &str, colour: RGBColor, f: &dyn Fn(&ScalePoint) -> Option<f64>| -> Vec<Series> {
        layouts
            .iter()
            .enumerate()
            .map(|(i, layout)| {
                let pts = points
                    .iter()
                    .filter(|p| p.masters == *layout)
                    .filter_map(|p| f(p).map(|v| (p.k as f64, v)))
                    .collect();
                let label = if layouts.len() > 1 {
                    format!("{name}, {layout} masters")
                } else {
                    name.to_owned()
                };
                (label, colour, pts, i > 0)
            })
            .collect()
    };
    let (red, blue, green, orange) = (
        RGBColor(220, 40, 40),
        RGBColor(30, 90, 200),
        RGBColor(40, 150, 60),
        RGBColor(230, 140, 20),
    );
    lines(
        &panels[0],
        "deadline misses and tracking (goal: misses < 1%, every axis within 0.4 m)",
        "% / cm",
        [
            curves("misses, worst UAV (%)", red, &|p| {
                Some(p.fleet.worst_miss_ratio * 100.0)
            }),
            curves("misses, all UAVs (%)", orange, &|p| Some(p.fleet.miss_ratio * 100.0)),
            curves("worst axis error (cm)", blue, &|p| {
                Some(p.fleet.worst_axis_error_m * 100.0)
            }),
        ]
        .concat(),
    )?;
    lines(
        &panels[1],
        "worst UAV's p99 of the three delays",
        "ms",
        [
            curves("d2 execution", red, &|p| p.fleet.worst_execution_p99_ms),
            curves("d1 uplink", blue, &|p| p.fleet.worst_uplink_p99_ms),
            curves("d3 downlink", green, &|p| p.fleet.worst_downlink_p99_ms),
        ]
        .concat(),
    )?;
    lines(
        &panels[2],
        "CPU",
        "% of one core (node: % of all)",
        [
            curves("per MPC pod", red, &|p| Some(p.controller_cpu_pct)),
            curves("per ROS master pod", blue, &|p| Some(p.master_cpu_pct)),
            curves("operator", green, &|p| Some(p.operator_cpu_pct)),
            curves("node", orange, &|p| Some(p.node_cpu_pct)),
        ]
        .concat(),
    )?;
    root.present()
        .map_err(|e| err(&e))
        .with_context(|| path.display().to_string())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fleet::{UavRow, summarize_fleet};

    fn point(k: usize, misses_per_uav: u64) -> ScalePoint {
        let uavs = (0..k)
            .map(|i| UavRow {
                namespace: format!("/uav_{i}"),
                rms_error_m: 0.05,
                max_axis_error_m: 0.1,
                within_tolerance: 1.0,
                execution_p99_ms: Some(0.5 + k as f64 * 0.01),
                uplink_p99_ms: Some(1.0),
                downlink_p99_ms: Some(1.0),
                steps: 3000,
                deadline_misses: misses_per_uav,
                commands_received: 3000,
                max_command_gap_ms: Some(15.0),
                failsafe_s: 0.0,
            })
            .collect();
        ScalePoint {
            k,
            masters: "per-controller".into(),
            ready_s: 2.0 * k as f64,
            fleet: summarize_fleet(uavs, 0.4, 0.01),
            controller_cpu_pct: 3.0,
            controller_cpu_max_pct: 4.0,
            master_cpu_pct: 1.5,
            operator_cpu_pct: 0.5,
            simulator_cpu_pct: 2.0 * k as f64,
            node_cpu_pct: 4.0 * k as f64,
            load1: 0.1 * k as f64,
            controller_mem_mib: 12.0,
            master_mem_mib: 30.0,
            operator_mem_mib: 40.0,
            operator_api_rps: 0.5,
            operator_api_by_verb: Default::default(),
            pods: 2 * k,
            max_pods: Some(250),
        }
    }

    #[test]
    fn the_knee_is_the_first_fleet_that_misses_the_goal() {
        let points = vec![point(1, 0), point(10, 10), point(20, 30), point(40, 100)];
        assert!(points[0].meets_goal() && points[1].meets_goal());
        assert_eq!(
            knee(&points).map(|p| p.k),
            Some(20),
            "30 misses in 3000 steps is 1%: not below"
        );
        assert_eq!(knee(&points[..2]), None);
        let md = scale_markdown(&points);
        assert_eq!(md.lines().count(), 2 + points.len(), "{md}");
        assert!(md.contains("| 20 | per-controller | 40.0 s | 0/20 |"), "{md}");
        assert!(md.contains("| 40 of 250 |"), "{md}");
        // a fleet whose summary lost a UAV does not meet the goal
        let mut short = point(3, 0);
        short.fleet.uavs.pop();
        assert!(!short.meets_goal());
    }

    #[test]
    fn the_curve_is_a_png() {
        if !crate::report::font_or_skip() {
            return;
        }
        let path = std::env::temp_dir().join(format!("scale-{}.png", std::process::id()));
        draw_scale(&[point(1, 0), point(10, 5), point(20, 40)], &path).unwrap_or_else(|e| panic!("{e:#}"));
        let bytes = std::fs::read(&path).unwrap_or_default();
        let _ = std::fs::remove_file(&path);
        assert!(bytes.starts_with(b"\x89PNG"), "not a PNG");
        assert!(draw_scale(&[], &path).is_err());
    }
}
