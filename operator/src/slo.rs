//! Evaluation of an `MpcController`'s latency SLOs against one reading of the controller's
//! JSON status: a pure function, measurements and spec in, verdict out.
//!
//! Each objective set in `spec.slo` is judged on its own:
//! - Fail when its window holds at least `minSamples` samples and the measured value is
//!   above the threshold;
//! - Inconclusive when the window holds fewer samples;
//! - Pass otherwise.
//!
//! The evaluation fails when any objective fails (a measured violation is not hidden by a
//! missing one), is inconclusive when none fails but one lacks data (or the endpoint could
//! not be read, or it reports another revision), and passes when every objective passes.
//! [`counted_as`] then applies `slo.noData` to an inconclusive verdict.
//!
//! A shadow controller (in pre-flight, [`Mode::Shadow`]) sends no command and flies no
//! UAV: its downlink and tracking error are `NotMeasured` and do not enter the verdict.

use std::fmt;

use edge_mpc_api::status::{DelaySummary, StatusReport};

use crate::crd::{NoDataPolicy, SloMeasurement, SloSpec};

/// The outcome of one evaluation, or of one objective in it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Verdict {
    Pass,
    Fail,
    Inconclusive,
    /// Of one objective only: a shadow cannot measure it.
    NotMeasured,
}

/// Whose measurements are judged.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Mode {
    /// The controller that commands the UAV: every objective.
    #[default]
    Commanding,
    /// A controller in shadow: no downlink (it sends nothing), no tracking error (the UAV
    /// is flown by another controller).
    Shadow,
}

impl Verdict {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Pass => "Pass",
            Self::Fail => "Fail",
            Self::Inconclusive => "Inconclusive",
            Self::NotMeasured => "NotMeasured",
        }
    }

    /// Parses what [`Verdict::as_str`] wrote (the status stores verdicts as words).
    pub fn parse(word: &str) -> Option<Self> {
        match word {
            "Pass" => Some(Self::Pass),
            "Fail" => Some(Self::Fail),
            "Inconclusive" => Some(Self::Inconclusive),
            "NotMeasured" => Some(Self::NotMeasured),
            _ => None,
        }
    }
}

impl fmt::Display for Verdict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One reading of the controller's status endpoint.
#[derive(Clone, Debug, PartialEq)]
pub enum Reading {
    /// The endpoint answered with this report.
    Report(Box<StatusReport>),
    /// The endpoint could not be read (connection refused, timeout, not JSON): why.
    Unreachable(String),
}

/// The objectives, in the order they are reported.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Objective {
    ExecutionP99,
    UplinkP99,
    DownlinkP99,
    DeadlineMissRatio,
    TrackingErrorP99,
    FallbackRatio,
    SolverFailureRatio,
}

impl Objective {
    pub const ALL: [Objective; 7] = [
        Self::ExecutionP99,
        Self::UplinkP99,
        Self::DownlinkP99,
        Self::DeadlineMissRatio,
        Self::TrackingErrorP99,
        Self::FallbackRatio,
        Self::SolverFailureRatio,
    ];

    /// Whether a controller in `mode` measures it.
    pub fn measured_in(self, mode: Mode) -> bool {
        mode == Mode::Commanding || !matches!(self, Self::DownlinkP99 | Self::TrackingErrorP99)
    }

    /// The field name in `spec.slo`.
    pub fn field(self) -> &'static str {
        match self {
            Self::ExecutionP99 => "executionP99",
            Self::UplinkP99 => "uplinkP99",
            Self::DownlinkP99 => "downlinkP99",
            Self::DeadlineMissRatio => "deadlineMissRatio",
            Self::TrackingErrorP99 => "trackingErrorP99",
            Self::FallbackRatio => "fallbackRatio",
            Self::SolverFailureRatio => "solverFailureRatio",
        }
    }

    /// How a message names it.
    pub fn label(self) -> &'static str {
        match self {
            Self::ExecutionP99 => "execution p99",
            Self::UplinkP99 => "uplink p99",
            Self::DownlinkP99 => "downlink p99",
            Self::DeadlineMissRatio => "deadline-miss ratio",
            Self::TrackingErrorP99 => "tracking error p99",
            Self::FallbackRatio => "fallback ratio",
            Self::SolverFailureRatio => "solver-failure ratio",
        }
    }

    /// The threshold: milliseconds for the delays, metres for the tracking error, a ratio
    /// for the rest; `None` when unset.
    fn threshold(self, slo: &SloSpec) -> Option<f64> {
        // From whole nanoseconds, so that 1001ms is 1001.0 and not 1000.9999999999999.
        let ms = |d: &Option<edge_mpc_config::Duration>| d.map(|d| d.std().as_nanos() as f64 / 1e6);
        match self {
            Self::ExecutionP99 => ms(&slo.execution_p99),
            Self::UplinkP99 => ms(&slo.uplink_p99),
            Self::DownlinkP99 => ms(&slo.downlink_p99),
            Self::DeadlineMissRatio => slo.deadline_miss_ratio,
            Self::TrackingErrorP99 => slo.tracking_error_p99,
            Self::FallbackRatio => slo.fallback_ratio,
            Self::SolverFailureRatio => slo.solver_failure_ratio,
        }
    }

    /// The measured value and its sample count.
    fn measure(self, report: &StatusReport) -> (Option<f64>, u64) {
        let p99 = |d: &DelaySummary| (d.p99_ms, d.samples);
        match self {
            Self::ExecutionP99 => p99(&report.execution),
            Self::UplinkP99 => p99(&report.uplink),
            Self::DownlinkP99 => p99(&report.downlink),
            Self::DeadlineMissRatio => (Some(report.deadline_miss_ratio), report.steps),
            Self::TrackingErrorP99 => (
                report.quality.tracking_error.p99_m,
                report.quality.tracking_error.samples,
            ),
            Self::FallbackRatio => (Some(report.quality.fallback_ratio), report.quality.steps_with_state),
            Self::SolverFailureRatio => (
                Some(report.quality.solver_failure_ratio),
                report.quality.steps_with_state,
            ),
        }
    }

    fn format(self, value: f64) -> String {
        match self {
            Self::DeadlineMissRatio | Self::FallbackRatio | Self::SolverFailureRatio => format_ratio(value),
            Self::TrackingErrorP99 => format_metres(value),
            _ => format_ms(value),
        }
    }
}

/// One objective measured against its threshold.
#[derive(Clone, Debug, PartialEq)]
pub struct Measurement {
    pub objective: Objective,
    /// Milliseconds or a ratio; `None` without enough samples.
    pub measured: Option<f64>,
    pub threshold: f64,
    pub samples: u64,
    pub verdict: Verdict,
}

impl Measurement {
    /// As stored in the status.
    pub fn record(&self) -> SloMeasurement {
        SloMeasurement {
            slo: self.objective.field().into(),
            measured: self.measured.map(|v| self.objective.format(v)),
            threshold: self.objective.format(self.threshold),
            samples: self.samples,
            verdict: self.verdict.as_str().into(),
        }
    }
}

impl fmt::Display for Measurement {
    /// `execution p99 12.3ms > 5ms (812 samples)`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let o = self.objective;
        let threshold = o.format(self.threshold);
        match (self.verdict, self.measured) {
            (Verdict::NotMeasured, _) => write!(f, "{} not measured in shadow, objective {threshold}", o.label()),
            (Verdict::Inconclusive, _) | (_, None) => write!(
                f,
                "{} has {} samples (< minSamples), objective {threshold}",
                o.label(),
                self.samples
            ),
            (Verdict::Fail, Some(v)) => write!(
                f,
                "{} {} > {threshold} ({} samples)",
                o.label(),
                o.format(v),
                self.samples
            ),
            (Verdict::Pass, Some(v)) => write!(
                f,
                "{} {} <= {threshold} ({} samples)",
                o.label(),
                o.format(v),
                self.samples
            ),
        }
    }
}

/// The result of one evaluation.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    /// As measured, before `noData` is applied.
    pub verdict: Verdict,
    /// Every objective set in the spec, in [`Objective::ALL`] order (empty when the
    /// endpoint could not be read or reported another revision).
    pub measurements: Vec<Measurement>,
    /// Why the evaluation is inconclusive without any measurement (unreachable endpoint,
    /// wrong revision); `None` otherwise.
    pub no_reading: Option<String>,
}

impl Evaluation {
    /// The failed objectives, the ones without data, or all: one line for conditions and Events.
    pub fn message(&self) -> String {
        if let Some(why) = &self.no_reading {
            return why.clone();
        }
        if self.measurements.is_empty() {
            return "no objective is set in spec.slo".into();
        }
        let wanted = match self.verdict {
            Verdict::Pass => None,
            v => Some(v),
        };
        let parts: Vec<String> = self
            .measurements
            .iter()
            .filter(|m| m.verdict != Verdict::NotMeasured || wanted.is_none())
            .filter(|m| wanted.is_none_or(|v| m.verdict == v))
            .map(Measurement::to_string)
            .collect();
        parts.join(", ")
    }

    pub fn records(&self) -> Vec<SloMeasurement> {
        self.measurements.iter().map(Measurement::record).collect()
    }
}

/// Evaluates the SLOs against one reading of the commanding controller of `revision`.
pub fn evaluate(slo: &SloSpec, reading: &Reading, revision: &str) -> Evaluation {
    evaluate_as(slo, reading, revision, Mode::Commanding)
}

/// Evaluates the SLOs against one reading of the controller of `revision`, in `mode`.
pub fn evaluate_as(slo: &SloSpec, reading: &Reading, revision: &str, mode: Mode) -> Evaluation {
    let report = match reading {
        Reading::Unreachable(why) => {
            return Evaluation {
                verdict: Verdict::Inconclusive,
                measurements: Vec::new(),
                no_reading: Some(format!("status endpoint unreachable: {why}")),
            };
        }
        Reading::Report(report) => report,
    };
    if report.revision != revision {
        return Evaluation {
            verdict: Verdict::Inconclusive,
            measurements: Vec::new(),
            no_reading: Some(format!(
                "status endpoint reports revision {:?}, not {revision:?}",
                report.revision
            )),
        };
    }
    let min_samples = u64::from(slo.min_samples);
    let measurements: Vec<Measurement> = Objective::ALL
        .into_iter()
        .filter_map(|objective| {
            let threshold = objective.threshold(slo)?;
            if !objective.measured_in(mode) {
                return Some(Measurement {
                    objective,
                    measured: None,
                    threshold,
                    samples: 0,
                    verdict: Verdict::NotMeasured,
                });
            }
            let (measured, samples) = objective.measure(report);
            let measured = measured.filter(|v| v.is_finite() && samples >= min_samples);
            let verdict = match measured {
                None => Verdict::Inconclusive,
                Some(v) if v > threshold => Verdict::Fail,
                Some(_) => Verdict::Pass,
            };
            Some(Measurement {
                objective,
                measured,
                threshold,
                samples,
                verdict,
            })
        })
        .collect();
    let verdict = if measurements.iter().any(|m| m.verdict == Verdict::Fail) {
        Verdict::Fail
    } else if measurements.iter().any(|m| m.verdict == Verdict::Inconclusive) {
        Verdict::Inconclusive
    } else {
        Verdict::Pass
    };
    Evaluation {
        verdict,
        measurements,
        no_reading: None,
    }
}

/// What an evaluation counts as once `slo.noData` is applied to an inconclusive one.
pub fn counted_as(verdict: Verdict, no_data: NoDataPolicy) -> Verdict {
    match (verdict, no_data) {
        (Verdict::Inconclusive, NoDataPolicy::Breach) => Verdict::Fail,
        (Verdict::Inconclusive, NoDataPolicy::Pass) => Verdict::Pass,
        (v, _) => v,
    }
}

/// Milliseconds as a Go duration with three significant digits: `0.482ms`, `12.3ms`, `1.25s`.
pub fn format_ms(ms: f64) -> String {
    if !ms.is_finite() || ms < 0.0 {
        return format!("{ms}ms");
    }
    let significant = |value: f64| {
        let decimals = if value >= 100.0 {
            0
        } else if value >= 10.0 {
            1
        } else if value >= 1.0 {
            2
        } else {
            3
        };
        format!("{value:.decimals$}")
    };
    let mut text = significant(ms);
    let mut unit = "ms";
    // 999.6ms rounds to 1000: write seconds from there on.
    if text.parse::<f64>().is_ok_and(|v| v >= 1000.0) {
        text = significant(ms / 1000.0);
        unit = "s";
    }
    let text = if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        text
    };
    format!("{text}{unit}")
}

/// Metres with three significant decimals where they matter: `0.012m`, `1.25m`, `12m`.
pub fn format_metres(m: f64) -> String {
    let text = if m.abs() >= 10.0 {
        format!("{m:.1}")
    } else {
        format!("{m:.3}")
    };
    let text = if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        text
    };
    format!("{text}m")
}

/// A ratio with four decimals, trailing zeros dropped: `0.0213`, `0.01`, `0`.
pub fn format_ratio(ratio: f64) -> String {
    let text = format!("{ratio:.4}");
    if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        text
    }
}
