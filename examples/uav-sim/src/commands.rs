//! The commands as the UAV received them, and the gaps between them.
//!
//! During a make-before-break handover two controller processes publish, in turn, on the
//! one command topic, and `header.seq` stays one increasing sequence across them (the
//! incoming controller continues from the outgoing one's last seq + 1). Whether the UAV
//! went without a command, or got commands from both at once, is measured here, on the
//! UAV's side: [`command_gaps`] looks at every command's arrival (after the injected
//! downlink delay) in a window of the flight.

use edge_mpc_controller::status::nearest_rank;
use serde::{Deserialize, Serialize};

/// One command as it arrived on the UAV (after the injected downlink delay).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CommandArrival {
    /// Flight time of the arrival, s.
    pub t: f64,
    /// The command's `header.seq`.
    pub seq: u32,
    /// The command's `header.stamp`, s since the Unix epoch.
    pub stamp_s: f64,
}

/// A gap is long when it is over this many command periods.
pub const LONG_GAP_PERIODS: f64 = 1.5;
/// An arrival is doubled when it comes less than this many periods after the one before.
pub const DOUBLED_PERIODS: f64 = 0.5;

/// How the commands arrived in a window of the flight.
///
/// A gap is the time between two consecutive arrivals; the window holds the gaps that
/// overlap it (`next.t >= from` and `previous.t <= to`), so a gap that spans the
/// window's start or end counts in full. The per-arrival counts (doubled, seq) are of the
/// later arrival of each of those pairs, compared with the one before it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CommandGaps {
    /// The window, flight time, s.
    pub from_s: f64,
    pub to_s: f64,
    /// The command period the counts are relative to, ms.
    pub period_ms: f64,
    /// Arrivals in the window.
    pub arrivals: u64,
    /// Flight time of the first and the last arrival in the window, s.
    pub first_arrival_s: Option<f64>,
    pub last_arrival_s: Option<f64>,
    /// Gaps between consecutive arrivals (ms): how many, the largest, and where it ended
    /// (flight time, s), the median and the 99th percentile (nearest rank).
    pub gaps: u64,
    pub max_gap_ms: Option<f64>,
    pub max_gap_end_s: Option<f64>,
    pub p50_gap_ms: Option<f64>,
    pub p99_gap_ms: Option<f64>,
    /// Gaps longer than [`LONG_GAP_PERIODS`] periods.
    pub long_gaps: u64,
    /// Arrivals less than [`DOUBLED_PERIODS`] of a period after the one before.
    pub doubled: u64,
    /// Arrivals with the same seq as the one before.
    pub seq_duplicates: u64,
    /// Arrivals with a lower seq than the one before.
    pub seq_regressions: u64,
    /// Arrivals whose seq is more than one above the one before.
    pub seq_skips: u64,
}

impl CommandGaps {
    /// No gap over 1.5 periods, no doubled arrival, one seq after the other.
    pub fn is_clean(&self) -> bool {
        self.long_gaps == 0
            && self.doubled == 0
            && self.seq_duplicates == 0
            && self.seq_regressions == 0
            && self.seq_skips == 0
    }
}

/// The gaps between the commands that arrived in the window `[from, to]` (flight time,
/// s), counted against the command period `period` (s); gaps are rounded to the
/// microsecond. `arrivals` are in the order
/// they arrived (by `t`; the order of equal times is kept).
pub fn command_gaps(arrivals: &[CommandArrival], from: f64, to: f64, period: f64) -> CommandGaps {
    let mut sorted = arrivals.to_vec();
    sorted.sort_by(|a, b| a.t.total_cmp(&b.t));
    let inside: Vec<&CommandArrival> = sorted.iter().filter(|a| a.t >= from && a.t <= to).collect();
    let mut out = CommandGaps {
        from_s: from,
        to_s: to,
        period_ms: period * 1e3,
        arrivals: inside.len() as u64,
        first_arrival_s: inside.first().map(|a| a.t),
        last_arrival_s: inside.last().map(|a| a.t),
        ..CommandGaps::default()
    };
    let mut gaps = Vec::new();
    for w in sorted.windows(2) {
        let (prev, next) = (&w[0], &w[1]);
        if next.t < from || prev.t > to {
            continue;
        }
        // to the microsecond: arrival times come in plant steps (1 ms), so finer digits
        // are rounding noise of the differences
        let gap_ms = ((next.t - prev.t) * 1e6).round() / 1e3;
        if out.max_gap_ms.is_none_or(|m| gap_ms > m) {
            out.max_gap_ms = Some(gap_ms);
            out.max_gap_end_s = Some(next.t);
        }
        gaps.push(gap_ms);
        out.long_gaps += u64::from(gap_ms > LONG_GAP_PERIODS * period * 1e3);
        out.doubled += u64::from(gap_ms < DOUBLED_PERIODS * period * 1e3);
        match next.seq.cmp(&prev.seq) {
            std::cmp::Ordering::Equal => out.seq_duplicates += 1,
            std::cmp::Ordering::Less => out.seq_regressions += 1,
            std::cmp::Ordering::Greater if next.seq - prev.seq > 1 => out.seq_skips += 1,
            std::cmp::Ordering::Greater => {}
        }
    }
    gaps.sort_by(f64::total_cmp);
    out.gaps = gaps.len() as u64;
    out.p50_gap_ms = nearest_rank(&gaps, 0.5);
    out.p99_gap_ms = nearest_rank(&gaps, 0.99);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD: f64 = 0.01;

    /// One commander at 100 Hz from `t0`: `n` commands, seq from `seq0`.
    fn commander(t0: f64, seq0: u32, n: u32) -> Vec<CommandArrival> {
        (0..n)
            .map(|k| CommandArrival {
                t: t0 + f64::from(k) * PERIOD,
                seq: seq0 + k,
                stamp_s: 1e9 + t0 + f64::from(k) * PERIOD,
            })
            .collect()
    }

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() < 1e-6)
    }

    #[test]
    fn a_clean_series_has_one_period_between_commands() {
        let g = command_gaps(&commander(0.0, 100, 1000), 0.0, 100.0, PERIOD);
        assert_eq!((g.arrivals, g.gaps), (1000, 999));
        assert!(g.is_clean(), "{g:?}");
        assert!(close(g.max_gap_ms, 10.0) && close(g.p50_gap_ms, 10.0) && close(g.p99_gap_ms, 10.0));
        assert!(close(g.first_arrival_s, 0.0) && close(g.last_arrival_s, 9.99));
        assert_eq!(g.period_ms, 10.0);
    }

    #[test]
    fn a_handover_that_continues_the_seq_on_time_is_clean() {
        // the outgoing commander's last command at 4.99 s with seq 599, the incoming's
        // first one period later with seq 600
        let mut a = commander(0.0, 100, 500);
        a.extend(commander(5.0, 600, 500));
        let g = command_gaps(&a, 4.0, 6.0, PERIOD);
        assert!(g.is_clean(), "{g:?}");
        assert_eq!(g.arrivals, 201);
    }

    #[test]
    fn a_gap_is_found_measured_and_placed() {
        // nothing from 3.00 s to 3.25 s: the next command arrives 250 ms after the last
        let mut a = commander(0.0, 0, 301);
        a.extend(commander(3.25, 301, 300));
        let g = command_gaps(&a, 0.0, 10.0, PERIOD);
        assert!(close(g.max_gap_ms, 250.0), "{g:?}");
        assert!(close(g.max_gap_end_s, 3.25));
        assert_eq!(g.long_gaps, 1);
        assert!(close(g.p50_gap_ms, 10.0) && close(g.p99_gap_ms, 10.0));
        assert_eq!(
            (g.doubled, g.seq_duplicates, g.seq_regressions, g.seq_skips),
            (0, 0, 0, 0)
        );
        assert!(!g.is_clean());
        // a window just after the gap starts still sees it in full; one after it does not
        assert!(close(command_gaps(&a, 3.1, 3.2, PERIOD).max_gap_ms, 250.0));
        assert_eq!(command_gaps(&a, 3.1, 3.2, PERIOD).arrivals, 0);
        assert!(command_gaps(&a, 3.3, 5.0, PERIOD).is_clean());
        // exactly 1.5 periods is not a long gap, nor exactly half a period a doubled arrival
        let c = [(0.0, 0), (0.015, 1), (0.020, 2)].map(|(t, seq)| CommandArrival { t, seq, stamp_s: 0.0 });
        let g = command_gaps(&c, 0.0, 1.0, PERIOD);
        assert_eq!((g.long_gaps, g.doubled), (0, 0), "{g:?}");
        // a delay of 1.4 periods is not a long gap, 1.6 is
        let b = [(0.0, 0), (0.014, 1), (0.030, 2)].map(|(t, seq)| CommandArrival { t, seq, stamp_s: 0.0 });
        let g = command_gaps(&b, 0.0, 1.0, PERIOD);
        assert_eq!(g.long_gaps, 1, "{g:?}");
        assert!(close(g.max_gap_ms, 16.0));
    }

    #[test]
    fn two_commanders_at_once_are_doubled() {
        // the outgoing commander goes on to 5.99 s; the incoming one starts at 5.004 s,
        // 4 ms after the outgoing one's command, from the same seq: both publish for a second
        let mut a = commander(0.0, 0, 600);
        a.extend(commander(5.004, 500, 200));
        let g = command_gaps(&a, 4.0, 8.0, PERIOD);
        // the arrivals alternate: 500 (out), 500 (in), 501 (out), 501 (in), ...
        assert_eq!(g.doubled, 100, "{g:?}");
        assert_eq!(g.seq_duplicates, 100, "{g:?}");
        assert_eq!((g.seq_regressions, g.seq_skips, g.long_gaps), (0, 0, 0), "{g:?}");
        assert!(close(g.max_gap_ms, 10.0), "no command is missing: {g:?}");
        assert!(!g.is_clean());
        // outside the overlap it is clean
        assert!(command_gaps(&a, 1.0, 4.99, PERIOD).is_clean());
        assert!(command_gaps(&a, 6.0, 6.9, PERIOD).is_clean());

        // the incoming one from a seq 50 ahead: every one of its commands in the overlap
        // jumps ahead, every one of the outgoing's after it goes back
        let mut a = commander(0.0, 0, 600);
        a.extend(commander(5.004, 550, 200));
        let g = command_gaps(&a, 4.0, 8.0, PERIOD);
        assert_eq!(
            (g.doubled, g.seq_skips, g.seq_regressions, g.seq_duplicates),
            (100, 100, 99, 0),
            "{g:?}"
        );
    }

    #[test]
    fn a_seq_skip_is_counted_once_without_a_time_gap() {
        // the incoming commander starts 10 seqs too far on, on time
        let mut a = commander(0.0, 0, 500);
        a.extend(commander(5.0, 510, 500));
        let g = command_gaps(&a, 0.0, 10.0, PERIOD);
        assert_eq!((g.seq_skips, g.seq_duplicates, g.seq_regressions), (1, 0, 0), "{g:?}");
        assert_eq!((g.long_gaps, g.doubled), (0, 0));
        assert!(!g.is_clean());
    }

    #[test]
    fn an_empty_window_has_no_gaps() {
        let g = command_gaps(&[], 0.0, 10.0, PERIOD);
        assert_eq!((g.arrivals, g.gaps, g.max_gap_ms, g.p99_gap_ms), (0, 0, None, None));
        let one = command_gaps(&commander(1.0, 0, 1), 0.0, 10.0, PERIOD);
        assert_eq!((one.arrivals, one.gaps), (1, 0));
        // arrivals out of order are taken by time
        let mut a = commander(0.0, 0, 10);
        a.reverse();
        assert!(command_gaps(&a, 0.0, 1.0, PERIOD).is_clean());
    }
}
