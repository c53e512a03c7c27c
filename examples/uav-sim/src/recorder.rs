//! The flight log and its summary.
//!
//! The log holds what the UAV side saw (reference, true state, the command it applied,
//! how long each odometry message was held on the uplink, the downlink delay d3 of every
//! command) and what the controller reported (its `/status` polled twice a second, its
//! Prometheus delay histograms at the start and the end of the flight), and the edge
//! machine's CPU load, and when the UAV's command-loss failsafe held it level (see
//! [`crate::failsafe`]), and every command's arrival with its `header.seq` and stamp (see
//! [`crate::commands`]). A report directory holds it as `flight.csv`, `downlink.csv`,
//! `commands.csv` and `log.json`; [`summarize`] computes the summary from those alone.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context as _;
use edge_mpc_controller::status::{StatusReport, nearest_rank};
use serde::{Deserialize, Serialize};

use crate::commands::{CommandArrival, CommandGaps, command_gaps};

/// One odometry tick (100 Hz): reference, truth and the command held.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// Flight time, s.
    pub t: f64,
    /// Reference position and velocity.
    pub reference: [f64; 6],
    /// True position, m.
    pub position: [f64; 3],
    /// True velocity, m/s.
    pub velocity: [f64; 3],
    /// True roll, pitch, yaw, rad.
    pub rpy: [f64; 3],
    /// The command applied: thrust (N), roll, pitch (rad), yaw rate (rad/s).
    pub command: [f64; 4],
    /// How long this odometry message was held on the UAV side before it went out
    /// (the injected uplink delay plus the simulator's own scheduling), s; NaN if never sent.
    pub uplink_hold: f64,
    /// The command-loss failsafe was engaged (the command is its level hover).
    pub failsafe: bool,
}

const SAMPLE_COLUMNS: &str = "t,ref_x,ref_y,ref_z,ref_vx,ref_vy,ref_vz,x,y,z,vx,vy,vz,roll,pitch,yaw,thrust_n,cmd_roll,cmd_pitch,cmd_yaw_rate,uplink_hold_s,failsafe";

impl Sample {
    fn values(&self) -> Vec<f64> {
        let mut v = vec![self.t];
        v.extend(self.reference);
        v.extend(self.position);
        v.extend(self.velocity);
        v.extend(self.rpy);
        v.extend(self.command);
        v.push(self.uplink_hold);
        v.push(if self.failsafe { 1.0 } else { 0.0 });
        v
    }

    /// A row of 22 columns, or of the 21 before the failsafe column (never engaged).
    fn from_values(v: &[f64]) -> Option<Self> {
        if v.len() != 21 && v.len() != 22 {
            return None;
        }
        let a3 = |i: usize| [v[i], v[i + 1], v[i + 2]];
        Some(Self {
            t: v[0],
            reference: [v[1], v[2], v[3], v[4], v[5], v[6]],
            position: a3(7),
            velocity: a3(10),
            rpy: a3(13),
            command: [v[16], v[17], v[18], v[19]],
            uplink_hold: v[20],
            failsafe: v.get(21).is_some_and(|&f| f != 0.0),
        })
    }

    /// Position error, truth minus reference, m.
    pub fn error(&self) -> [f64; 3] {
        [0, 1, 2].map(|i| self.position[i] - self.reference[i])
    }
}

/// The downlink delay d3 of one command as the UAV measured it (arrival, after the
/// injected delay, minus the command's stamp).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DownlinkSample {
    /// Flight time of the arrival, s.
    pub t: f64,
    /// d3, s.
    pub delay: f64,
}

/// One poll of the controller's `/status`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusPoll {
    pub t: f64,
    pub status: StatusReport,
}

/// CPU load of the edge machine over one poll interval (from /proc/stat), percent of all cores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HostCpu {
    pub t: f64,
    pub user_pct: f64,
    pub system_pct: f64,
}

/// One Prometheus histogram over the flight (end minus start).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Histogram {
    /// Upper bounds of the buckets, s (the last, +Inf, is `f64::MAX`).
    pub le: Vec<f64>,
    /// Samples per bucket (not cumulative).
    pub counts: Vec<f64>,
    pub sum: f64,
    pub count: f64,
}

/// What was flown, for the report.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FlightMeta {
    pub trajectory: String,
    pub trajectory_params: serde_json::Value,
    pub duration_s: f64,
    pub takeoff_s: f64,
    pub tolerance_m: f64,
    pub uplink_delay: String,
    pub downlink_delay: String,
    pub controller: String,
    pub master_uri: String,
    pub wind: String,
    pub noise: String,
    pub started_unix_s: f64,
    pub odometry_sent: u64,
    pub commands_received: u64,
    /// The command-loss failsafe's timeout, s (0: disabled).
    #[serde(default)]
    pub command_timeout_s: f64,
    /// How many times the failsafe engaged, counted every plant step.
    #[serde(default)]
    pub failsafe_engagements: u64,
    /// Total time the failsafe was engaged, s, counted every plant step.
    #[serde(default)]
    pub failsafe_s: f64,
    /// The controller's command period, s, that command gaps are counted against
    /// (0 in logs written before it: [`DEFAULT_COMMAND_PERIOD_S`]).
    #[serde(default)]
    pub command_period_s: f64,
    /// The injected delays apply from these flight times on, s (0: from the start).
    #[serde(default)]
    pub uplink_delay_after_s: f64,
    #[serde(default)]
    pub downlink_delay_after_s: f64,
    /// The plant flown: `paper-model` or `rotors` (empty in logs written before the choice).
    #[serde(default)]
    pub plant: String,
    /// The plant's mass, kg (0 in logs written before it).
    #[serde(default)]
    pub mass_kg: f64,
}

/// The controller's default command period (`mpc.rateHz` 100), s.
pub const DEFAULT_COMMAND_PERIOD_S: f64 = 0.01;

impl FlightMeta {
    /// The command period gaps are counted against, s.
    pub fn command_period(&self) -> f64 {
        if self.command_period_s > 0.0 {
            self.command_period_s
        } else {
            DEFAULT_COMMAND_PERIOD_S
        }
    }
}

/// The part of the log that is not a table.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Extras {
    pub meta: FlightMeta,
    pub polls: Vec<StatusPoll>,
    pub host_cpu: Vec<HostCpu>,
    /// `uplink`, `execution`, `downlink`: the controller's histograms over the flight.
    pub histograms: BTreeMap<String, Histogram>,
}

/// A whole flight.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FlightLog {
    pub samples: Vec<Sample>,
    pub downlink: Vec<DownlinkSample>,
    /// Every command's arrival, in order (empty in logs written before `commands.csv`).
    pub commands: Vec<CommandArrival>,
    pub extras: Extras,
}

const COMMAND_COLUMNS: &str = "t,seq,stamp_s";

fn csv(header: &str, rows: impl Iterator<Item = Vec<f64>>) -> String {
    let mut out = String::from(header);
    out.push('\n');
    for r in rows {
        let line: Vec<String> = r.iter().map(|v| format!("{v}")).collect();
        out.push_str(&line.join(","));
        out.push('\n');
    }
    out
}

fn parse_csv(text: &str) -> anyhow::Result<Vec<Vec<f64>>> {
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| {
            l.split(',')
                .map(|v| v.trim().parse::<f64>())
                .collect::<Result<Vec<_>, _>>()
                .with_context(|| format!("row {}", i + 2))
        })
        .collect()
}

impl FlightLog {
    /// Writes `flight.csv`, `downlink.csv`, `commands.csv` and `log.json` into `dir`.
    pub fn save(&self, dir: &Path) -> anyhow::Result<()> {
        std::fs::create_dir_all(dir)?;
        std::fs::write(
            dir.join("flight.csv"),
            csv(SAMPLE_COLUMNS, self.samples.iter().map(Sample::values)),
        )?;
        std::fs::write(
            dir.join("downlink.csv"),
            csv("t,downlink_s", self.downlink.iter().map(|d| vec![d.t, d.delay])),
        )?;
        std::fs::write(
            dir.join("commands.csv"),
            csv(
                COMMAND_COLUMNS,
                self.commands.iter().map(|c| vec![c.t, f64::from(c.seq), c.stamp_s]),
            ),
        )?;
        std::fs::write(dir.join("log.json"), serde_json::to_string_pretty(&self.extras)?)?;
        Ok(())
    }

    /// Reads what [`FlightLog::save`] wrote.
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let read = |f: &str| {
            std::fs::read_to_string(dir.join(f)).with_context(|| format!("reading {}", dir.join(f).display()))
        };
        let samples = parse_csv(&read("flight.csv")?)
            .context("flight.csv")?
            .iter()
            .map(|r| Sample::from_values(r).context("flight.csv: a row without 22 (or 21) columns"))
            .collect::<anyhow::Result<_>>()?;
        let downlink = parse_csv(&read("downlink.csv")?)
            .context("downlink.csv")?
            .iter()
            .map(|r| match r[..] {
                [t, delay] => Ok(DownlinkSample { t, delay }),
                _ => anyhow::bail!("downlink.csv: a row without 2 columns"),
            })
            .collect::<anyhow::Result<_>>()?;
        // logs written before commands.csv have none
        let commands = if dir.join("commands.csv").exists() {
            parse_csv(&read("commands.csv")?)
                .context("commands.csv")?
                .iter()
                .map(|r| match r[..] {
                    [t, seq, stamp_s] if seq >= 0.0 && seq <= f64::from(u32::MAX) && seq.fract() == 0.0 => {
                        Ok(CommandArrival {
                            t,
                            seq: seq as u32,
                            stamp_s,
                        })
                    }
                    _ => anyhow::bail!("commands.csv: a row without 3 columns ({COMMAND_COLUMNS}) or a bad seq"),
                })
                .collect::<anyhow::Result<_>>()?
        } else {
            Vec::new()
        };
        let extras = serde_json::from_str(&read("log.json")?).context("log.json")?;
        Ok(Self {
            samples,
            downlink,
            commands,
            extras,
        })
    }

    /// The command gaps in a window of the flight (flight time, s), against the flight's
    /// command period.
    pub fn command_gaps(&self, from: f64, to: f64) -> CommandGaps {
        command_gaps(&self.commands, from, to, self.extras.meta.command_period())
    }
}

/// Quantiles of one delay, milliseconds.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DelayStats {
    /// Where the numbers come from.
    pub source: String,
    pub samples: u64,
    pub mean_ms: Option<f64>,
    pub p50_ms: Option<f64>,
    pub p99_ms: Option<f64>,
    pub max_ms: Option<f64>,
}

impl DelayStats {
    /// Exact statistics of samples in seconds.
    pub fn of_samples(source: &str, seconds: &[f64]) -> Self {
        let mut v: Vec<f64> = seconds.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        let ms = |q: f64| nearest_rank(&v, q).map(|s| s * 1e3);
        Self {
            source: source.into(),
            samples: v.len() as u64,
            mean_ms: (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64 * 1e3),
            p50_ms: ms(0.5),
            p99_ms: ms(0.99),
            max_ms: ms(1.0),
        }
    }
}

/// CPU load, percent.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CpuStats {
    pub source: String,
    pub user_avg_pct: f64,
    pub system_avg_pct: f64,
    pub user_max_pct: f64,
    pub system_max_pct: f64,
    pub total_max_pct: f64,
}

impl CpuStats {
    fn of(source: &str, points: &[(f64, f64)]) -> Self {
        let n = points.len().max(1) as f64;
        Self {
            source: source.into(),
            user_avg_pct: points.iter().map(|p| p.0).sum::<f64>() / n,
            system_avg_pct: points.iter().map(|p| p.1).sum::<f64>() / n,
            user_max_pct: points.iter().map(|p| p.0).fold(0.0, f64::max),
            system_max_pct: points.iter().map(|p| p.1).fold(0.0, f64::max),
            total_max_pct: points.iter().map(|p| p.0 + p.1).fold(0.0, f64::max),
        }
    }
}

/// The flight's summary.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Summary {
    pub trajectory: String,
    pub uplink_delay: String,
    pub downlink_delay: String,
    pub duration_s: f64,
    /// Errors count from this flight time on.
    pub takeoff_s: f64,
    /// Tolerance on each axis, m (the paper's 0.4).
    pub tolerance_m: f64,
    /// Samples after take-off.
    pub samples: u64,
    /// RMS of the Euclidean position error after take-off, m.
    pub rms_error_m: f64,
    /// Largest Euclidean position error after take-off, m.
    pub max_error_m: f64,
    /// Per axis, m.
    pub rms_error_axis_m: [f64; 3],
    pub max_error_axis_m: [f64; 3],
    /// Share of the samples after take-off with every axis within the tolerance.
    pub within_tolerance: f64,
    /// d1, d2, d3 as the controller measured them.
    pub uplink: DelayStats,
    pub execution: DelayStats,
    pub downlink: DelayStats,
    /// The same links as the UAV side saw them, per message.
    pub uplink_uav_side: DelayStats,
    pub downlink_uav_side: DelayStats,
    pub controller_cpu: CpuStats,
    pub host_cpu: CpuStats,
    pub odometry_sent: u64,
    pub commands_received: u64,
    /// Controller counters over the flight (last poll minus first).
    #[serde(default)]
    pub steps: u64,
    pub deadline_misses: u64,
    pub fallbacks: u64,
    pub hover_commands: u64,
    /// The UAV's command-loss failsafe: its timeout (s, 0: disabled), how many times it
    /// engaged (no command for the timeout) and how long it held the UAV level in all, s.
    #[serde(default)]
    pub command_timeout_s: f64,
    #[serde(default)]
    pub failsafe_engagements: u64,
    #[serde(default)]
    pub failsafe_s: f64,
    /// The injected delays' start, flight time, s (0: from the start).
    #[serde(default)]
    pub uplink_delay_after_s: f64,
    #[serde(default)]
    pub downlink_delay_after_s: f64,
    /// The commands as they arrived on the UAV after take-off, to the end of the flight:
    /// gaps between them (ms) against the command period, doubled arrivals and `header.seq`
    /// anomalies ([`command_gaps`]).
    #[serde(default)]
    pub command_gaps: CommandGaps,
}

/// The controller's view of one delay over the flight: the mean from its Prometheus
/// histogram (exact: sum over count), the median of its windowed medians, the largest
/// of its windowed p99s and maxima.
fn controller_delay(
    log: &FlightLog,
    name: &str,
    pick: impl Fn(&StatusReport) -> &edge_mpc_controller::status::DelaySummary,
) -> DelayStats {
    let polls = &log.extras.polls;
    let mut p50: Vec<f64> = polls.iter().filter_map(|p| pick(&p.status).p50_ms).collect();
    p50.sort_by(f64::total_cmp);
    let top = |f: &dyn Fn(&edge_mpc_controller::status::DelaySummary) -> Option<f64>| {
        polls
            .iter()
            .filter_map(|p| f(pick(&p.status)))
            .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))))
    };
    let h = log.extras.histograms.get(name);
    DelayStats {
        source: "controller (Prometheus mean; windowed /status quantiles)".into(),
        samples: h.map(|h| h.count.round() as u64).unwrap_or(0),
        mean_ms: h.filter(|h| h.count > 0.0).map(|h| h.sum / h.count * 1e3),
        p50_ms: nearest_rank(&p50, 0.5),
        p99_ms: top(&|d| d.p99_ms),
        max_ms: top(&|d| d.max_ms),
    }
}

/// CPU percent of one core, user and system, over spans of at least a second (the
/// process's CPU times count in 10 ms ticks).
pub fn controller_cpu_series(polls: &[StatusPoll]) -> Vec<(f64, f64, f64)> {
    let mut spans: Vec<&StatusPoll> = Vec::new();
    for p in polls {
        if spans.last().is_none_or(|l| p.t - l.t >= 0.999) {
            spans.push(p);
        }
    }
    spans
        .windows(2)
        .filter(|w| w[1].t > w[0].t)
        .map(|w| {
            let dt = w[1].t - w[0].t;
            let (a, b) = (&w[0].status.cpu, &w[1].status.cpu);
            (
                w[1].t,
                ((b.user_seconds - a.user_seconds) / dt * 100.0).max(0.0),
                ((b.system_seconds - a.system_seconds) / dt * 100.0).max(0.0),
            )
        })
        .collect()
}

/// The summary, from the log alone.
pub fn summarize(log: &FlightLog) -> Summary {
    let meta = &log.extras.meta;
    let tol = meta.tolerance_m;
    let after: Vec<[f64; 3]> = log
        .samples
        .iter()
        .filter(|s| s.t >= meta.takeoff_s)
        .map(Sample::error)
        .collect();
    let n = after.len().max(1) as f64;
    let dist = |e: &[f64; 3]| (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
    let rms_axis = [0, 1, 2].map(|i| (after.iter().map(|e| e[i] * e[i]).sum::<f64>() / n).sqrt());
    let max_axis = [0, 1, 2].map(|i| after.iter().map(|e| e[i].abs()).fold(0.0, f64::max));
    let within = after.iter().filter(|e| e.iter().all(|v| v.abs() <= tol)).count() as f64 / n;
    let polls = &log.extras.polls;
    let counter = |f: fn(&StatusReport) -> u64| match (polls.first(), polls.last()) {
        (Some(a), Some(b)) => f(&b.status).saturating_sub(f(&a.status)),
        _ => 0,
    };
    let cpu: Vec<(f64, f64)> = controller_cpu_series(polls).iter().map(|c| (c.1, c.2)).collect();
    let host: Vec<(f64, f64)> = log.extras.host_cpu.iter().map(|c| (c.user_pct, c.system_pct)).collect();
    let holds: Vec<f64> = log.samples.iter().map(|s| s.uplink_hold).collect();
    let d3: Vec<f64> = log.downlink.iter().map(|d| d.delay).collect();
    Summary {
        trajectory: meta.trajectory.clone(),
        uplink_delay: meta.uplink_delay.clone(),
        downlink_delay: meta.downlink_delay.clone(),
        duration_s: meta.duration_s,
        takeoff_s: meta.takeoff_s,
        tolerance_m: tol,
        samples: after.len() as u64,
        rms_error_m: (after.iter().map(|e| dist(e).powi(2)).sum::<f64>() / n).sqrt(),
        max_error_m: after.iter().map(dist).fold(0.0, f64::max),
        rms_error_axis_m: rms_axis,
        max_error_axis_m: max_axis,
        within_tolerance: if after.is_empty() { 0.0 } else { within },
        uplink: controller_delay(log, "uplink", |s| &s.uplink),
        execution: controller_delay(log, "execution", |s| &s.execution),
        downlink: controller_delay(log, "downlink", |s| &s.downlink),
        uplink_uav_side: DelayStats::of_samples(
            "UAV side: odometry held before sending (injected + scheduling)",
            &holds,
        ),
        downlink_uav_side: DelayStats::of_samples("UAV side: command arrival (after injection) minus its stamp", &d3),
        controller_cpu: CpuStats::of("controller process, % of one core (/status cpu)", &cpu),
        host_cpu: CpuStats::of("edge machine, % of all cores (/proc/stat)", &host),
        odometry_sent: meta.odometry_sent,
        commands_received: meta.commands_received,
        steps: counter(|s| s.counters.steps_total),
        deadline_misses: counter(|s| s.counters.deadline_misses_total),
        fallbacks: counter(|s| s.counters.fallbacks_total),
        hover_commands: counter(|s| s.counters.hover_commands_total),
        command_timeout_s: meta.command_timeout_s,
        failsafe_engagements: meta.failsafe_engagements,
        failsafe_s: meta.failsafe_s,
        uplink_delay_after_s: meta.uplink_delay_after_s,
        downlink_delay_after_s: meta.downlink_delay_after_s,
        command_gaps: log.command_gaps(meta.takeoff_s, meta.duration_s),
    }
}

fn ms(v: Option<f64>) -> String {
    v.map(|v| format!("{v:.2}")).unwrap_or_else(|| "-".into())
}

/// The summary as Markdown.
pub fn markdown(s: &Summary) -> String {
    let mut m = String::new();
    let _ = writeln!(m, "# Flight report: {}\n", s.trajectory);
    let after = |t: f64| {
        if t > 0.0 {
            format!(" from {t} s on")
        } else {
            String::new()
        }
    };
    let _ = writeln!(
        m,
        "{:.0} s flight, errors from {:.0} s on (after take-off); injected delays: uplink `{}`{}, downlink `{}`{}.\n",
        s.duration_s,
        s.takeoff_s,
        s.uplink_delay,
        after(s.uplink_delay_after_s),
        s.downlink_delay,
        after(s.downlink_delay_after_s)
    );
    let _ = writeln!(m, "## Tracking\n\n| | value |\n|---|---|");
    let _ = writeln!(m, "| RMS error (Euclidean) | {:.3} m |", s.rms_error_m);
    let _ = writeln!(m, "| max error (Euclidean) | {:.3} m |", s.max_error_m);
    let a = s.rms_error_axis_m;
    let b = s.max_error_axis_m;
    let _ = writeln!(m, "| RMS error x / y / z | {:.3} / {:.3} / {:.3} m |", a[0], a[1], a[2]);
    let _ = writeln!(m, "| max error x / y / z | {:.3} / {:.3} / {:.3} m |", b[0], b[1], b[2]);
    let _ = writeln!(
        m,
        "| time within {} m on every axis | {:.1} % |",
        s.tolerance_m,
        s.within_tolerance * 100.0
    );
    let _ = writeln!(m, "| samples after take-off | {} |\n", s.samples);
    let _ = writeln!(
        m,
        "## Delays (ms)\n\n| delay | source | samples | mean | p50 | p99 | max |\n|---|---|---|---|---|---|---|"
    );
    for (name, d) in [
        ("d1 uplink", &s.uplink),
        ("d2 execution", &s.execution),
        ("d3 downlink", &s.downlink),
        ("d1 uplink", &s.uplink_uav_side),
        ("d3 downlink", &s.downlink_uav_side),
    ] {
        let _ = writeln!(
            m,
            "| {name} | {} | {} | {} | {} | {} | {} |",
            d.source,
            d.samples,
            ms(d.mean_ms),
            ms(d.p50_ms),
            ms(d.p99_ms),
            ms(d.max_ms)
        );
    }
    let _ = writeln!(
        m,
        "\n## CPU\n\n| | user avg | system avg | user max | system max | total max |\n|---|---|---|---|---|---|"
    );
    for c in [&s.controller_cpu, &s.host_cpu] {
        let _ = writeln!(
            m,
            "| {} | {:.1} % | {:.1} % | {:.1} % | {:.1} % | {:.1} % |",
            c.source, c.user_avg_pct, c.system_avg_pct, c.user_max_pct, c.system_max_pct, c.total_max_pct
        );
    }
    let _ = writeln!(
        m,
        "\nOdometry sent {}, commands received {}; controller over the flight: {} deadline misses, {} fallbacks, {} hover commands.",
        s.odometry_sent, s.commands_received, s.deadline_misses, s.fallbacks, s.hover_commands
    );
    let g = &s.command_gaps;
    let _ = writeln!(
        m,
        "\n## Commands on the UAV\n\nAs they arrived (after the injected delay), {:.1} s to {:.1} s, against a {} ms command period.\n\n| | value |\n|---|---|",
        g.from_s, g.to_s, g.period_ms
    );
    let _ = writeln!(m, "| arrivals | {} |", g.arrivals);
    let _ = writeln!(
        m,
        "| gap between commands: p50 / p99 / max | {} / {} / {} ms |",
        ms(g.p50_gap_ms),
        ms(g.p99_gap_ms),
        ms(g.max_gap_ms)
    );
    if let Some(t) = g.max_gap_end_s {
        let _ = writeln!(m, "| the largest gap ended at | {t:.3} s |");
    }
    let _ = writeln!(m, "| gaps over 1.5 periods | {} |", g.long_gaps);
    let _ = writeln!(
        m,
        "| doubled (under half a period after the one before) | {} |",
        g.doubled
    );
    let _ = writeln!(
        m,
        "| header.seq: duplicates / regressions / skips | {} / {} / {} |",
        g.seq_duplicates, g.seq_regressions, g.seq_skips
    );
    if s.command_timeout_s > 0.0 {
        let _ = writeln!(
            m,
            "\nUAV command-loss failsafe (level hover after {} s without a command): engaged {} times, {:.3} s in all.",
            s.command_timeout_s, s.failsafe_engagements, s.failsafe_s
        );
    } else {
        let _ = writeln!(m, "\nUAV command-loss failsafe: disabled.");
    }
    m
}

/// The header of [`table_row`]'s table.
pub const TABLE_HEADER: &str = "| flight | RMS error | max error | within 0.4 m per axis | d1 uplink | d2 execution | d3 downlink | controller CPU user / system |\n|---|---|---|---|---|---|---|---|";

/// One flight as a row of the README's flight table: tracking in cm, each delay as the
/// controller measured it (mean / p99 / max, ms), the controller's CPU.
pub fn table_row(label: &str, s: &Summary) -> String {
    let delay = |d: &DelayStats| format!("{} / {} / {}", ms(d.mean_ms), ms(d.p99_ms), ms(d.max_ms));
    let within = if s.tolerance_m == 0.4 {
        format!("{:.0} %", s.within_tolerance * 100.0)
    } else {
        format!("{:.0} % (of {} m)", s.within_tolerance * 100.0, s.tolerance_m)
    };
    format!(
        "| {label} | {:.1} cm | {:.1} cm | {within} | {} | {} | {} | {:.1} % / {:.1} % |",
        s.rms_error_m * 100.0,
        s.max_error_m * 100.0,
        delay(&s.uplink),
        delay(&s.execution),
        delay(&s.downlink),
        s.controller_cpu.user_avg_pct,
        s.controller_cpu.system_avg_pct
    )
}

/// One line for a terminal.
pub fn one_line(s: &Summary) -> String {
    let failsafe = if s.failsafe_engagements > 0 {
        format!(
            "; failsafe engaged {} times, {:.2} s",
            s.failsafe_engagements, s.failsafe_s
        )
    } else {
        String::new()
    };
    let g = &s.command_gaps;
    let commands = if g.arrivals > 0 {
        format!(
            "; command gap max {} ms, {} long, {} doubled, seq {} dup {} back {} skip",
            ms(g.max_gap_ms),
            g.long_gaps,
            g.doubled,
            g.seq_duplicates,
            g.seq_regressions,
            g.seq_skips
        )
    } else {
        String::new()
    };
    format!(
        "{}: RMS {:.3} m, max {:.3} m, {:.1} % within {} m per axis; d1 p99 {} ms, d2 p99 {} ms, d3 p99 {} ms{commands}{failsafe}",
        s.trajectory,
        s.rms_error_m,
        s.max_error_m,
        s.within_tolerance * 100.0,
        s.tolerance_m,
        ms(s.uplink.p99_ms),
        ms(s.execution.p99_ms),
        ms(s.downlink.p99_ms.or(s.downlink_uav_side.p99_ms))
    )
}

/// Parses the controller's Prometheus (OpenMetrics) text into histograms by metric name
/// (cumulative bucket counts, sum, count).
pub fn parse_histograms(text: &str) -> BTreeMap<String, Histogram> {
    let mut out: BTreeMap<String, Histogram> = BTreeMap::new();
    for line in text.lines().filter(|l| !l.starts_with('#')) {
        let Some((key, value)) = line.rsplit_once(' ') else {
            continue;
        };
        let Ok(value) = value.trim().parse::<f64>() else {
            continue;
        };
        let (name, labels) = key
            .split_once('{')
            .map(|(n, l)| (n, l.trim_end_matches('}')))
            .unwrap_or((key, ""));
        if let Some(base) = name.strip_suffix("_bucket") {
            let le = labels
                .split(',')
                .find_map(|l| l.trim().strip_prefix("le="))
                .map(|v| v.trim_matches('"'));
            // +Inf is kept as f64::MAX: JSON has no infinity
            let le = match le {
                Some("+Inf") => f64::MAX,
                Some(v) => match v.parse() {
                    Ok(v) => v,
                    Err(_) => continue,
                },
                None => continue,
            };
            let h = out.entry(base.to_owned()).or_default();
            h.le.push(le);
            h.counts.push(value);
        } else if let Some(base) = name.strip_suffix("_sum") {
            out.entry(base.to_owned()).or_default().sum = value;
        } else if let Some(base) = name.strip_suffix("_count") {
            out.entry(base.to_owned()).or_default().count = value;
        }
    }
    out
}

/// `end - start` of a cumulative histogram, as per-bucket counts.
pub fn histogram_delta(start: Option<&Histogram>, end: &Histogram) -> Histogram {
    let base = |i: usize| start.and_then(|s| s.counts.get(i)).copied().unwrap_or(0.0);
    let cumulative: Vec<f64> = end
        .counts
        .iter()
        .enumerate()
        .map(|(i, c)| (c - base(i)).max(0.0))
        .collect();
    let counts = cumulative
        .iter()
        .enumerate()
        .map(|(i, c)| if i == 0 { *c } else { (c - cumulative[i - 1]).max(0.0) })
        .collect();
    Histogram {
        le: end.le.clone(),
        counts,
        sum: end.sum - start.map_or(0.0, |s| s.sum),
        count: end.count - start.map_or(0.0, |s| s.count),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_table_row_has_the_tracking_in_cm_and_each_delay_as_mean_p99_max() {
        let d = |mean, p99, max| DelayStats {
            mean_ms: Some(mean),
            p99_ms: Some(p99),
            max_ms: Some(max),
            ..DelayStats::default()
        };
        let s = Summary {
            tolerance_m: 0.4,
            rms_error_m: 0.0351,
            max_error_m: 0.062,
            within_tolerance: 0.996,
            uplink: d(0.26, 2.93, 22.43),
            execution: d(0.2, 0.4, 1.0),
            downlink: DelayStats::default(),
            controller_cpu: CpuStats {
                user_avg_pct: 1.64,
                system_avg_pct: 1.35,
                ..CpuStats::default()
            },
            ..Summary::default()
        };
        let row = table_row("circle", &s);
        assert_eq!(
            row,
            "| circle | 3.5 cm | 6.2 cm | 100 % | 0.26 / 2.93 / 22.43 | 0.20 / 0.40 / 1.00 | - / - / - | 1.6 % / 1.4 % |"
        );
        assert_eq!(
            row.matches('|').count(),
            TABLE_HEADER.lines().next().map_or(0, |h| h.matches('|').count())
        );
        let other = Summary { tolerance_m: 0.2, ..s };
        assert!(table_row("x", &other).contains("100 % (of 0.2 m)"));
    }

    use super::*;

    /// A flight whose numbers are known: after take-off (t >= 5) the x error is 0.1 m for
    /// the first half and 0.5 m for the second; y and z are exact.
    fn known_flight() -> FlightLog {
        let samples = (0..1000)
            .map(|k| {
                let t = k as f64 * 0.01;
                let ex = if t < 5.0 {
                    3.0
                } else if t < 7.5 {
                    0.1
                } else {
                    0.5
                };
                let r = [t, 2.0, 1.5, 0.1, 0.0, 0.0];
                Sample {
                    t,
                    reference: r,
                    position: [r[0] + ex, r[1], r[2]],
                    uplink_hold: (k % 10) as f64 * 0.001,
                    // the failsafe held it level from 8 s to 8.5 s
                    failsafe: (800..850).contains(&k),
                    ..Sample::default()
                }
            })
            .collect();
        let downlink = (1..=100)
            .map(|k| DownlinkSample {
                t: k as f64 * 0.1,
                delay: k as f64 * 0.001,
            })
            .collect();
        // commands at 100 Hz from 5 s, seq from 7: a 100 ms gap after 6 s (seq 107, then
        // 108 at 6.1 s), and seq 300 arriving twice, 1 ms apart, at 8.02 s
        let mut commands: Vec<CommandArrival> = (0..500)
            .map(|k| {
                let t = 5.0 + f64::from(k) * 0.01 + if k > 100 { 0.09 } else { 0.0 };
                CommandArrival {
                    t,
                    seq: 7 + k,
                    stamp_s: 1.7e9 + t - 0.004,
                }
            })
            .collect();
        let twice = CommandArrival {
            t: commands[293].t + 0.001,
            ..commands[293]
        };
        commands.insert(294, twice);
        let mut s0 = StatusReport::default();
        s0.cpu.user_seconds = 1.0;
        s0.counters.deadline_misses_total = 3;
        s0.execution.p99_ms = Some(0.5);
        s0.execution.p50_ms = Some(0.2);
        let mut s1 = s0.clone();
        s1.cpu.user_seconds = 1.5;
        s1.cpu.system_seconds = 0.1;
        s1.counters.deadline_misses_total = 5;
        s1.execution.p99_ms = Some(0.9);
        s1.execution.max_ms = Some(2.0);
        let mut histograms = BTreeMap::new();
        histograms.insert(
            "execution".into(),
            Histogram {
                le: vec![0.001, f64::MAX],
                counts: vec![900.0, 100.0],
                sum: 0.5,
                count: 1000.0,
            },
        );
        FlightLog {
            samples,
            downlink,
            commands,
            extras: Extras {
                meta: FlightMeta {
                    trajectory: "circle".into(),
                    duration_s: 10.0,
                    takeoff_s: 5.0,
                    tolerance_m: 0.4,
                    command_timeout_s: 0.5,
                    failsafe_engagements: 1,
                    failsafe_s: 0.4996,
                    ..FlightMeta::default()
                },
                polls: vec![StatusPoll { t: 1.0, status: s0 }, StatusPoll { t: 2.0, status: s1 }],
                host_cpu: vec![
                    HostCpu {
                        t: 1.0,
                        user_pct: 20.0,
                        system_pct: 5.0,
                    },
                    HostCpu {
                        t: 2.0,
                        user_pct: 40.0,
                        system_pct: 15.0,
                    },
                ],
                histograms,
            },
        }
    }

    #[test]
    fn summary_matches_the_raw_log() {
        let dir = std::env::temp_dir().join(format!("uav-sim-summary-{}", std::process::id()));
        known_flight().save(&dir).unwrap_or_else(|e| panic!("{e:#}"));
        let log = FlightLog::load(&dir).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(log, known_flight(), "the log round-trips through its files");
        // recompute from the CSV text itself
        let text = std::fs::read_to_string(dir.join("flight.csv")).unwrap_or_default();
        let errors: Vec<f64> = text
            .lines()
            .skip(1)
            .map(|l| {
                l.split(',')
                    .map(|v| v.parse::<f64>().unwrap_or(f64::NAN))
                    .collect::<Vec<_>>()
            })
            .filter(|r| r[0] >= 5.0)
            .map(|r| ((r[7] - r[1]).powi(2) + (r[8] - r[2]).powi(2) + (r[9] - r[3]).powi(2)).sqrt())
            .collect();
        let _ = std::fs::remove_dir_all(&dir);
        let s = summarize(&log);
        assert_eq!(s.samples, errors.len() as u64);
        let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        assert!((s.rms_error_m - rms).abs() < 1e-9 && (rms - ((0.01 + 0.25) / 2.0f64).sqrt()).abs() < 1e-3);
        assert!((s.max_error_m - 0.5).abs() < 1e-9);
        assert!((s.max_error_axis_m[0] - 0.5).abs() < 1e-9 && s.max_error_axis_m[1] == 0.0);
        assert!((s.within_tolerance - 0.5).abs() < 1e-9, "{}", s.within_tolerance);
        // d3 1..100 ms: nearest-rank quantiles
        assert_eq!(s.downlink_uav_side.samples, 100);
        assert!((s.downlink_uav_side.p50_ms.unwrap_or(0.0) - 50.0).abs() < 1e-9);
        assert!((s.downlink_uav_side.p99_ms.unwrap_or(0.0) - 99.0).abs() < 1e-9);
        assert!((s.downlink_uav_side.max_ms.unwrap_or(0.0) - 100.0).abs() < 1e-9);
        assert!((s.downlink_uav_side.mean_ms.unwrap_or(0.0) - 50.5).abs() < 1e-9);
        assert!((s.uplink_uav_side.max_ms.unwrap_or(0.0) - 9.0).abs() < 1e-9);
        // the controller's numbers
        assert!((s.execution.mean_ms.unwrap_or(0.0) - 0.5).abs() < 1e-9);
        assert_eq!(s.execution.p99_ms, Some(0.9));
        assert_eq!(s.execution.max_ms, Some(2.0));
        assert_eq!(s.execution.samples, 1000);
        assert_eq!(s.deadline_misses, 2);
        assert!(
            (s.controller_cpu.user_avg_pct - 50.0).abs() < 1e-9
                && (s.controller_cpu.system_avg_pct - 10.0).abs() < 1e-9
        );
        assert!((s.host_cpu.user_avg_pct - 30.0).abs() < 1e-9 && (s.host_cpu.total_max_pct - 55.0).abs() < 1e-9);
        let md = markdown(&s);
        assert!(md.contains("| RMS error (Euclidean) | 0.361 m |"), "{md}");
        assert!(md.contains("50.0 %"));
        // the failsafe: counted by the UAV every plant step, in the summary as measured
        assert_eq!(
            (s.failsafe_engagements, s.failsafe_s, s.command_timeout_s),
            (1, 0.4996, 0.5)
        );
        assert!(
            md.contains("level hover after 0.5 s without a command): engaged 1 times, 0.500 s in all"),
            "{md}"
        );
        assert!(
            one_line(&s).ends_with("; failsafe engaged 1 times, 0.50 s"),
            "{}",
            one_line(&s)
        );
        let json = serde_json::to_value(&s).unwrap_or_default();
        assert_eq!(json["failsafe_engagements"], 1);
        assert_eq!(json["failsafe_s"], 0.4996);
    }

    #[test]
    fn commands_round_trip_and_their_gaps_are_in_the_summary() {
        let dir = std::env::temp_dir().join(format!("uav-sim-commands-{}", std::process::id()));
        known_flight().save(&dir).unwrap_or_else(|e| panic!("{e:#}"));
        let text = std::fs::read_to_string(dir.join("commands.csv")).unwrap_or_default();
        let log = FlightLog::load(&dir).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(text.lines().next(), Some("t,seq,stamp_s"));
        assert_eq!(text.lines().nth(1), Some("5,7,1700000004.996"));
        assert_eq!(log.commands, known_flight().commands, "seq and stamps exact");
        // after take-off (5 s) to the end (10 s), 100 ms period, as the controller's default
        let s = summarize(&log);
        let g = &s.command_gaps;
        assert_eq!((g.from_s, g.to_s, g.period_ms), (5.0, 10.0, 10.0));
        assert_eq!((g.arrivals, g.gaps), (493, 493), "{g:?}");
        assert!((g.max_gap_ms.unwrap_or(0.0) - 100.0).abs() < 1e-6, "{g:?}");
        assert!((g.max_gap_end_s.unwrap_or(0.0) - 6.1).abs() < 1e-9);
        assert!((g.p99_gap_ms.unwrap_or(0.0) - 10.0).abs() < 1e-6);
        assert_eq!(
            (g.long_gaps, g.doubled, g.seq_duplicates, g.seq_regressions, g.seq_skips),
            (1, 1, 1, 0, 0)
        );
        let md = markdown(&s);
        assert!(
            md.contains("| gap between commands: p50 / p99 / max | 10.00 / 10.00 / 100.00 ms |"),
            "{md}"
        );
        assert!(
            md.contains("| header.seq: duplicates / regressions / skips | 1 / 0 / 0 |"),
            "{md}"
        );
        assert!(
            one_line(&s).contains("; command gap max 100.00 ms, 1 long, 1 doubled, seq 1 dup 0 back 0 skip;"),
            "{}",
            one_line(&s)
        );
        // a window: the gap alone
        let w = log.command_gaps(6.05, 6.06);
        assert_eq!((w.arrivals, w.gaps, w.long_gaps), (0, 1, 1), "{w:?}");
        // a log written before commands.csv loads without commands, and so does its summary
        std::fs::remove_file(dir.join("commands.csv")).unwrap_or_else(|e| panic!("{e}"));
        let old = FlightLog::load(&dir).unwrap_or_else(|e| panic!("{e:#}"));
        let _ = std::fs::remove_dir_all(&dir);
        assert!(old.commands.is_empty());
        assert_eq!(summarize(&old).command_gaps.arrivals, 0);
        assert!(!one_line(&summarize(&old)).contains("command gap"));
        let mut json = serde_json::to_value(&s).unwrap_or_default();
        for key in ["command_gaps", "uplink_delay_after_s", "downlink_delay_after_s"] {
            assert!(json.as_object_mut().and_then(|m| m.remove(key)).is_some(), "{key}");
        }
        let back: Summary = serde_json::from_value(json).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.command_gaps, CommandGaps::default());
    }

    #[test]
    fn a_bad_commands_csv_is_refused() {
        let dir = std::env::temp_dir().join(format!("uav-sim-bad-commands-{}", std::process::id()));
        known_flight().save(&dir).unwrap_or_else(|e| panic!("{e:#}"));
        for bad in [
            "t,seq,stamp_s\n1,2\n",
            "t,seq,stamp_s\n1,-2,3\n",
            "t,seq,stamp_s\n1,2.5,3\n",
        ] {
            std::fs::write(dir.join("commands.csv"), bad).unwrap_or_else(|e| panic!("{e}"));
            assert!(FlightLog::load(&dir).is_err(), "{bad:?} accepted");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn flight_csv_has_the_failsafe_as_its_last_column() {
        let dir = std::env::temp_dir().join(format!("uav-sim-failsafe-csv-{}", std::process::id()));
        known_flight().save(&dir).unwrap_or_else(|e| panic!("{e:#}"));
        let text = std::fs::read_to_string(dir.join("flight.csv")).unwrap_or_default();
        let header: Vec<&str> = text.lines().next().unwrap_or_default().split(',').collect();
        // the columns before it keep their places (the e2e tests read them by name)
        let before = "t,ref_x,ref_y,ref_z,ref_vx,ref_vy,ref_vz,x,y,z,vx,vy,vz,roll,pitch,yaw,thrust_n,cmd_roll,cmd_pitch,cmd_yaw_rate,uplink_hold_s";
        assert_eq!(header[..header.len() - 1].join(","), before);
        assert_eq!(header.last(), Some(&"failsafe"));
        let column: Vec<&str> = text
            .lines()
            .skip(1)
            .map(|l| l.rsplit(',').next().unwrap_or_default())
            .collect();
        assert_eq!(column.len(), 1000);
        assert!(column.iter().all(|v| *v == "0" || *v == "1"), "0/1 only");
        let ones: Vec<usize> = (0..column.len()).filter(|&k| column[k] == "1").collect();
        assert_eq!(ones, (800..850).collect::<Vec<_>>());
        // a log written before the column still loads: never engaged
        let old: String = text
            .lines()
            .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_owned() + "\n")
            .collect();
        std::fs::write(dir.join("flight.csv"), old).unwrap_or_else(|e| panic!("{e}"));
        let mut meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("log.json")).unwrap_or_default())
                .unwrap_or_default();
        for key in ["command_timeout_s", "failsafe_engagements", "failsafe_s"] {
            assert!(
                meta["meta"].as_object_mut().and_then(|m| m.remove(key)).is_some(),
                "{key}"
            );
        }
        std::fs::write(dir.join("log.json"), meta.to_string()).unwrap_or_else(|e| panic!("{e}"));
        let log = FlightLog::load(&dir).unwrap_or_else(|e| panic!("{e:#}"));
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(log.samples.len(), 1000);
        assert!(log.samples.iter().all(|s| !s.failsafe));
        assert_eq!(log.samples[3].position, known_flight().samples[3].position);
        assert_eq!(
            (summarize(&log).failsafe_engagements, summarize(&log).failsafe_s),
            (0, 0.0)
        );
    }

    #[test]
    fn prometheus_histograms_parse_and_subtract() {
        let before = "# TYPE edge_mpc_execution_time_seconds histogram\n\
            edge_mpc_execution_time_seconds_sum 0.5\nedge_mpc_execution_time_seconds_count 10\n\
            edge_mpc_execution_time_seconds_bucket{le=\"0.001\"} 8\nedge_mpc_execution_time_seconds_bucket{le=\"+Inf\"} 10\n\
            edge_mpc_steps_total 10\n";
        let after = before
            .replace("_sum 0.5", "_sum 1.5")
            .replace("_count 10", "_count 30")
            .replace("} 8", "} 20")
            .replace("} 10", "} 30");
        let (a, b) = (parse_histograms(before), parse_histograms(&after));
        let h = &b["edge_mpc_execution_time_seconds"];
        assert_eq!(h.le, vec![0.001, f64::MAX]);
        assert_eq!(h.counts, vec![20.0, 30.0]);
        let d = histogram_delta(a.get("edge_mpc_execution_time_seconds"), h);
        assert_eq!(d.counts, vec![12.0, 8.0]);
        assert_eq!((d.sum, d.count), (1.0, 20.0));
    }
}
