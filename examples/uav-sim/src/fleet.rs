//! A fleet: many simulated UAVs in one process, each its own ROS node in its own
//! namespace, registered with its own controller's ROS master, flying its own copy of
//! the trajectory moved onto a grid so that no two paths come near each other.
//!
//! Pure parts here: the list of UAVs (`NAMESPACE=MASTER_URI[@CONTROLLER_HOST:PORT]`),
//! each UAV's flight options, and the fleet's summary; the flying is
//! [`crate::flight::fly_fleet`].

use std::fmt::Write as _;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::flight::FlightOptions;
use crate::recorder::Summary;

/// One UAV of a fleet: where it registers and which controller it flies with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FleetUav {
    /// Its ROS namespace (the MpcController's `spec.uav.rosNamespace`).
    pub namespace: String,
    /// Its controller's ROS master.
    pub master_uri: String,
    /// The controller's HTTP server (`/status`, `/metrics`), `host:port`.
    pub controller_http: Option<String>,
}

impl FromStr for FleetUav {
    type Err = String;

    /// `NAMESPACE=MASTER_URI` or `NAMESPACE=MASTER_URI@HOST:PORT`.
    fn from_str(s: &str) -> Result<Self, String> {
        let want = "want NAMESPACE=MASTER_URI[@CONTROLLER_HOST:PORT], e.g. /uav_0=http://10.0.0.2:20000@10.0.0.2:21000";
        let (namespace, rest) = s.trim().split_once('=').ok_or_else(|| format!("{s:?}: {want}"))?;
        let (master_uri, controller) = match rest.rsplit_once('@') {
            Some((m, c)) => (m, Some(c)),
            None => (rest, None),
        };
        if !namespace.starts_with('/') || namespace.len() < 2 || namespace.contains(char::is_whitespace) {
            return Err(format!("{s:?}: the namespace must be a global ROS name such as /uav_0"));
        }
        if !(master_uri.starts_with("http://") && master_uri.len() > "http://".len()) {
            return Err(format!("{s:?}: the master URI must be http://HOST:PORT; {want}"));
        }
        if let Some(c) = controller {
            let port_ok = c
                .rsplit_once(':')
                .is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok());
            if !port_ok {
                return Err(format!("{s:?}: the controller must be HOST:PORT; {want}"));
            }
        }
        Ok(Self {
            namespace: namespace.trim_end_matches('/').to_owned(),
            master_uri: master_uri.to_owned(),
            controller_http: controller.map(str::to_owned),
        })
    }
}

/// The UAVs of a list file: one per line, `#` starts a comment.
pub fn parse_list(text: &str) -> Result<Vec<FleetUav>, String> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i, l.split('#').next().unwrap_or("").trim()))
        .filter(|(_, l)| !l.is_empty())
        .map(|(i, l)| l.parse().map_err(|e| format!("line {}: {e}", i + 1)))
        .collect()
}

/// Where UAV `i` of `k` flies, relative to the trajectory's own centre: a square grid,
/// `spacing` apart, row by row.
pub fn grid_offset(i: usize, k: usize, spacing: f64) -> [f64; 2] {
    let columns = (k as f64).sqrt().ceil().max(1.0) as usize;
    [(i % columns) as f64 * spacing, (i / columns) as f64 * spacing]
}

/// Each UAV's flight: `base`'s, with its own namespace, master, controller, seed, and the
/// trajectory (and the start on the ground) moved to its place on the grid.
pub fn flight_options(base: &FlightOptions, uavs: &[FleetUav], spacing: f64) -> Result<Vec<FlightOptions>, String> {
    if uavs.is_empty() {
        return Err("a fleet needs at least one UAV".into());
    }
    let mut seen = std::collections::BTreeSet::new();
    for u in uavs {
        if !seen.insert(u.namespace.as_str()) {
            return Err(format!(
                "UAV {} is listed twice: each needs its own namespace",
                u.namespace
            ));
        }
    }
    Ok(uavs
        .iter()
        .enumerate()
        .map(|(i, u)| {
            let [dx, dy] = grid_offset(i, uavs.len(), spacing);
            let mut o = base.clone();
            o.namespace = u.namespace.clone();
            o.master_uri = u.master_uri.clone();
            o.controller_http = u.controller_http.clone();
            o.seed = base.seed.wrapping_add(i as u64);
            o.trajectory.center[0] += dx;
            o.trajectory.center[1] += dy;
            o.start_xy = base.start_xy.map(|[x, y]| [x + dx, y + dy]);
            o.progress = base.progress && i == 0;
            o
        })
        .collect())
}

/// One UAV's row of the fleet's summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UavRow {
    pub namespace: String,
    pub rms_error_m: f64,
    /// The largest error on any axis after take-off, m.
    pub max_axis_error_m: f64,
    pub within_tolerance: f64,
    /// The controller's d2 (execution), d1 (uplink) and d3 (downlink): the largest of its
    /// windowed p99s over the flight, ms.
    pub execution_p99_ms: Option<f64>,
    pub uplink_p99_ms: Option<f64>,
    pub downlink_p99_ms: Option<f64>,
    /// Control steps and deadline misses over the flight (the controller's counters).
    pub steps: u64,
    pub deadline_misses: u64,
    pub commands_received: u64,
    /// The largest gap between two commands arriving after take-off, ms.
    pub max_command_gap_ms: Option<f64>,
    pub failsafe_s: f64,
}

impl UavRow {
    pub fn of(namespace: &str, s: &Summary) -> Self {
        Self {
            namespace: namespace.to_owned(),
            rms_error_m: s.rms_error_m,
            max_axis_error_m: s.max_error_axis_m.iter().copied().fold(0.0, f64::max),
            within_tolerance: s.within_tolerance,
            execution_p99_ms: s.execution.p99_ms,
            uplink_p99_ms: s.uplink.p99_ms,
            downlink_p99_ms: s.downlink.p99_ms,
            steps: s.steps,
            deadline_misses: s.deadline_misses,
            commands_received: s.commands_received,
            max_command_gap_ms: s.command_gaps.max_gap_ms,
            failsafe_s: s.failsafe_s,
        }
    }

    /// Deadline misses per control step (0 without a step).
    pub fn miss_ratio(&self) -> f64 {
        if self.steps == 0 {
            0.0
        } else {
            self.deadline_misses as f64 / self.steps as f64
        }
    }

    /// Within `tolerance` on every axis all the flight, under `max_miss_ratio` misses,
    /// commanded all along (no failsafe), and its controller's numbers arrived.
    pub fn meets(&self, tolerance: f64, max_miss_ratio: f64) -> bool {
        self.max_axis_error_m <= tolerance
            && self.miss_ratio() < max_miss_ratio
            && self.failsafe_s == 0.0
            && self.steps > 0
    }
}

/// The fleet's summary: every UAV's row and the worst of each.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FleetSummary {
    pub uavs: Vec<UavRow>,
    pub tolerance_m: f64,
    /// The goal's deadline-miss ratio bound (misses per step).
    pub max_miss_ratio: f64,
    /// UAVs that meet the goal ([`UavRow::meets`]).
    pub meeting_goal: usize,
    pub worst_axis_error_m: f64,
    pub worst_axis_error_uav: String,
    pub mean_rms_error_m: f64,
    pub worst_execution_p99_ms: Option<f64>,
    pub worst_uplink_p99_ms: Option<f64>,
    pub worst_downlink_p99_ms: Option<f64>,
    /// Misses over all UAVs' steps, and the worst UAV's ratio.
    pub miss_ratio: f64,
    pub worst_miss_ratio: f64,
    pub worst_command_gap_ms: Option<f64>,
    pub failsafe_s: f64,
}

fn worst(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    v.flatten()
        .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.max(x))))
}

/// The fleet's summary from its UAVs' rows.
pub fn summarize_fleet(uavs: Vec<UavRow>, tolerance_m: f64, max_miss_ratio: f64) -> FleetSummary {
    let n = uavs.len().max(1) as f64;
    let (worst_axis_error_m, worst_axis_error_uav) = uavs
        .iter()
        .map(|u| (u.max_axis_error_m, u.namespace.clone()))
        .fold((0.0, String::new()), |a, b| if b.0 > a.0 { b } else { a });
    let steps: u64 = uavs.iter().map(|u| u.steps).sum();
    let misses: u64 = uavs.iter().map(|u| u.deadline_misses).sum();
    FleetSummary {
        tolerance_m,
        max_miss_ratio,
        meeting_goal: uavs.iter().filter(|u| u.meets(tolerance_m, max_miss_ratio)).count(),
        worst_axis_error_m,
        worst_axis_error_uav,
        mean_rms_error_m: uavs.iter().map(|u| u.rms_error_m).sum::<f64>() / n,
        worst_execution_p99_ms: worst(uavs.iter().map(|u| u.execution_p99_ms)),
        worst_uplink_p99_ms: worst(uavs.iter().map(|u| u.uplink_p99_ms)),
        worst_downlink_p99_ms: worst(uavs.iter().map(|u| u.downlink_p99_ms)),
        miss_ratio: if steps == 0 { 0.0 } else { misses as f64 / steps as f64 },
        worst_miss_ratio: uavs.iter().map(UavRow::miss_ratio).fold(0.0, f64::max),
        worst_command_gap_ms: worst(uavs.iter().map(|u| u.max_command_gap_ms)),
        failsafe_s: uavs.iter().map(|u| u.failsafe_s).sum(),
        uavs,
    }
}

fn ms(v: Option<f64>) -> String {
    v.map(|v| format!("{v:.2}")).unwrap_or_else(|| "-".into())
}

/// The fleet's summary as Markdown: the worst of each, then a row per UAV.
pub fn fleet_markdown(s: &FleetSummary) -> String {
    let mut m = String::new();
    let _ = writeln!(m, "# Fleet of {}\n", s.uavs.len());
    let _ = writeln!(
        m,
        "{} of {} UAVs within {} m on every axis, under {:.1}% deadline misses and never in failsafe.\n",
        s.meeting_goal,
        s.uavs.len(),
        s.tolerance_m,
        s.max_miss_ratio * 100.0
    );
    let _ = writeln!(m, "| | worst | |\n|---|---|---|");
    let _ = writeln!(
        m,
        "| axis error | {:.3} m | {} |",
        s.worst_axis_error_m, s.worst_axis_error_uav
    );
    let _ = writeln!(m, "| RMS error (mean over UAVs) | {:.3} m | |", s.mean_rms_error_m);
    let _ = writeln!(m, "| d2 execution p99 | {} ms | |", ms(s.worst_execution_p99_ms));
    let _ = writeln!(m, "| d1 uplink p99 | {} ms | |", ms(s.worst_uplink_p99_ms));
    let _ = writeln!(m, "| d3 downlink p99 | {} ms | |", ms(s.worst_downlink_p99_ms));
    let _ = writeln!(
        m,
        "| deadline misses | {:.3}% of one UAV's steps | {:.3}% of all |",
        s.worst_miss_ratio * 100.0,
        s.miss_ratio * 100.0
    );
    let _ = writeln!(m, "| command gap at the UAV | {} ms | |", ms(s.worst_command_gap_ms));
    let _ = writeln!(m, "| failsafe | {:.2} s in all | |\n", s.failsafe_s);
    let _ = writeln!(
        m,
        "| UAV | RMS error | max axis error | d2 p99 | d1 p99 | d3 p99 | misses | largest gap | failsafe |\n|---|---|---|---|---|---|---|---|---|"
    );
    for u in &s.uavs {
        let _ = writeln!(
            m,
            "| {} | {:.3} m | {:.3} m | {} ms | {} ms | {} ms | {}/{} | {} ms | {:.2} s |",
            u.namespace,
            u.rms_error_m,
            u.max_axis_error_m,
            ms(u.execution_p99_ms),
            ms(u.uplink_p99_ms),
            ms(u.downlink_p99_ms),
            u.deadline_misses,
            u.steps,
            ms(u.max_command_gap_ms),
            u.failsafe_s
        );
    }
    m
}

/// One line for the terminal.
pub fn fleet_line(s: &FleetSummary) -> String {
    format!(
        "fleet of {}: {} meet the goal; worst axis error {:.3} m ({}), d2 p99 {} ms, d1 p99 {} ms, d3 p99 {} ms, misses {:.3}% (worst UAV {:.3}%), largest command gap {} ms, failsafe {:.2} s",
        s.uavs.len(),
        s.meeting_goal,
        s.worst_axis_error_m,
        s.worst_axis_error_uav,
        ms(s.worst_execution_p99_ms),
        ms(s.worst_uplink_p99_ms),
        ms(s.worst_downlink_p99_ms),
        s.miss_ratio * 100.0,
        s.worst_miss_ratio * 100.0,
        ms(s.worst_command_gap_ms),
        s.failsafe_s
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_uav_is_a_namespace_a_master_and_maybe_a_controller() {
        let u: FleetUav = "/uav_3=http://10.0.0.2:20030@10.0.0.2:21030"
            .parse()
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(u.namespace, "/uav_3");
        assert_eq!(u.master_uri, "http://10.0.0.2:20030");
        assert_eq!(u.controller_http.as_deref(), Some("10.0.0.2:21030"));
        let bare: FleetUav = "/uav_0/=http://master.lab.svc:11311/"
            .parse()
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((bare.namespace.as_str(), bare.controller_http), ("/uav_0", None));
        for bad in [
            "uav_0=http://h:1",
            "/uav_0",
            "/=http://h:1",
            "/uav 0=http://h:1",
            "/uav_0=h:1",
            "/uav_0=http://h:1@h",
            "/uav_0=http://h:1@h:99999",
        ] {
            assert!(bad.parse::<FleetUav>().is_err(), "{bad} accepted");
        }
        let list =
            parse_list("# the fleet\n/a=http://h:1\n\n/b=http://h:2@h:3  # second\n").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(list.len(), 2);
        assert_eq!(list[1].controller_http.as_deref(), Some("h:3"));
        let err = parse_list("/a=http://h:1\nnonsense\n").err().unwrap_or_default();
        assert!(err.starts_with("line 2:"), "{err}");
    }

    #[test]
    fn the_fleet_flies_on_a_grid_far_enough_apart() {
        let k = 40;
        let base = FlightOptions::default();
        let uavs: Vec<FleetUav> = (0..k)
            .map(|i| FleetUav {
                namespace: format!("/uav_{i}"),
                master_uri: format!("http://10.0.0.2:{}", 20000 + 10 * i),
                controller_http: Some(format!("10.0.0.2:{}", 21000 + 10 * i)),
            })
            .collect();
        let opts = flight_options(&base, &uavs, 6.0).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(opts.len(), k);
        // every pair of centres is a spacing apart at least: two 2 m circles never meet
        for (i, a) in opts.iter().enumerate() {
            for b in &opts[i + 1..] {
                let d = ((a.trajectory.center[0] - b.trajectory.center[0]).powi(2)
                    + (a.trajectory.center[1] - b.trajectory.center[1]).powi(2))
                .sqrt();
                assert!(d >= 6.0 - 1e-9, "{} and {} are {d} m apart", a.namespace, b.namespace);
            }
        }
        assert_eq!(opts[7].namespace, "/uav_7");
        assert_eq!(opts[7].master_uri, "http://10.0.0.2:20070");
        assert_eq!(opts[7].seed, base.seed + 7);
        assert_eq!(opts[0].trajectory.center, base.trajectory.center);
        // a 7 x 7 grid for 40
        assert_eq!(grid_offset(39, 40, 6.0), [4.0 * 6.0, 5.0 * 6.0]);
        assert!(opts[0].progress && !opts[1].progress, "one progress line for the fleet");
        let twice = [uavs[0].clone(), uavs[0].clone()];
        assert!(flight_options(&base, &twice, 6.0).is_err_and(|e| e.contains("twice")));
        assert!(flight_options(&base, &[], 6.0).is_err());
    }

    fn row(ns: &str, axis: f64, steps: u64, misses: u64, failsafe: f64) -> UavRow {
        UavRow {
            namespace: ns.into(),
            rms_error_m: axis / 2.0,
            max_axis_error_m: axis,
            within_tolerance: 1.0,
            execution_p99_ms: Some(axis * 10.0),
            uplink_p99_ms: None,
            downlink_p99_ms: Some(1.0),
            steps,
            deadline_misses: misses,
            commands_received: steps,
            max_command_gap_ms: Some(12.0),
            failsafe_s: failsafe,
        }
    }

    #[test]
    fn the_fleet_summary_names_the_worst() {
        let s = summarize_fleet(
            vec![
                row("/a", 0.1, 3000, 0, 0.0),
                row("/b", 0.3, 3000, 29, 0.0), // 0.97%: meets
                row("/c", 0.2, 3000, 30, 0.0), // 1%: does not
                row("/d", 0.45, 3000, 0, 0.0), // too far
                row("/e", 0.1, 3000, 0, 0.6),  // failsafe
                row("/f", 0.1, 0, 0, 0.0),     // no numbers from its controller
            ],
            0.4,
            0.01,
        );
        assert_eq!(s.meeting_goal, 2);
        assert_eq!((s.worst_axis_error_m, s.worst_axis_error_uav.as_str()), (0.45, "/d"));
        assert_eq!(s.worst_execution_p99_ms, Some(4.5));
        assert_eq!(s.worst_uplink_p99_ms, None);
        assert!((s.miss_ratio - 59.0 / 15000.0).abs() < 1e-12);
        assert!((s.worst_miss_ratio - 0.01).abs() < 1e-12);
        assert!((s.failsafe_s - 0.6).abs() < 1e-12);
        let md = fleet_markdown(&s);
        assert!(md.contains("2 of 6 UAVs within 0.4 m"), "{md}");
        assert!(
            md.contains("| /b | 0.150 m | 0.300 m | 3.00 ms | - ms | 1.00 ms | 29/3000 | 12.00 ms | 0.00 s |"),
            "{md}"
        );
        assert!(fleet_line(&s).contains("worst axis error 0.450 m (/d)"));
    }
}
