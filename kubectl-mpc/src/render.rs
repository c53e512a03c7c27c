//! The screens, as text: pure functions of a view. Colour (ANSI) only when asked for:
//! the binary asks for it on a terminal, never when piped or with `NO_COLOR`.

use std::fmt::Write as _;

use crate::history::HistoryEntry;
use crate::view::StatusView;

/// How to paint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Style {
    pub color: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tone {
    Good,
    Bad,
    Unsure,
    Plain,
}

impl Style {
    fn paint(&self, tone: Tone, text: &str) -> String {
        let code = match tone {
            Tone::Good => "32",
            Tone::Bad => "31",
            Tone::Unsure => "33",
            Tone::Plain => return text.to_owned(),
        };
        if self.color {
            format!("\x1b[{code}m{text}\x1b[0m")
        } else {
            text.to_owned()
        }
    }

    fn bold(&self, text: &str) -> String {
        if self.color {
            format!("\x1b[1m{text}\x1b[0m")
        } else {
            text.to_owned()
        }
    }
}

/// Pass, Fail, Inconclusive...
fn verdict_tone(verdict: &str) -> Tone {
    match verdict {
        "Pass" | "Passed" => Tone::Good,
        "Fail" | "Failed" => Tone::Bad,
        "Inconclusive" | "NotMeasured" | "Analyzing" | "Starting" => Tone::Unsure,
        _ => Tone::Plain,
    }
}

/// Whether a condition's status is good news.
fn condition_tone(type_: &str, status: &str) -> Tone {
    let good_when_true = !matches!(type_, "Degraded" | "RolledBack" | "Paused");
    match (status, good_when_true) {
        ("True", true) | ("False", false) => Tone::Good,
        ("Unknown", _) => Tone::Unsure,
        ("True", false) if type_ == "Paused" => Tone::Unsure,
        _ => Tone::Bad,
    }
}

/// 45s, 3m12s, 2h5m, 3d4h: as kubectl shows ages.
pub fn age(seconds: i64) -> String {
    let s = seconds.max(0);
    match s {
        0..60 => format!("{s}s"),
        60..3600 => format!("{}m{}s", s / 60, s % 60),
        3600..86400 => format!("{}h{}m", s / 3600, (s % 3600) / 60),
        _ => format!("{}d{}h", s / 86400, (s % 86400) / 3600),
    }
}

/// A table: a header and rows of cells, each cell with its tone. The last column is not
/// padded; the others are padded to their widest cell (measured before painting).
struct Table {
    header: Vec<&'static str>,
    rows: Vec<Vec<(String, Tone)>>,
}

impl Table {
    fn new(header: Vec<&'static str>) -> Self {
        Self {
            header,
            rows: Vec::new(),
        }
    }

    fn row(&mut self, cells: Vec<(String, Tone)>) {
        self.rows.push(cells);
    }

    fn render(&self, style: &Style, out: &mut String) {
        let n = self.header.len();
        let mut widths: Vec<usize> = self.header.iter().map(|h| h.chars().count()).collect();
        for r in &self.rows {
            for (i, (c, _)) in r.iter().enumerate().take(n) {
                widths[i] = widths[i].max(c.chars().count());
            }
        }
        let line = |cells: Vec<(String, Tone)>, out: &mut String| {
            let mut s = String::from("  ");
            for (i, (c, tone)) in cells.into_iter().enumerate() {
                let pad = if i + 1 < n {
                    widths[i].saturating_sub(c.chars().count()) + 2
                } else {
                    0
                };
                s.push_str(&style.paint(tone, &c));
                s.push_str(&" ".repeat(pad));
            }
            out.push_str(s.trim_end());
            out.push('\n');
        };
        line(
            self.header.iter().map(|h| ((*h).to_owned(), Tone::Plain)).collect(),
            out,
        );
        for r in &self.rows {
            line(r.clone(), out);
        }
    }
}

/// Characters of an evaluation's message on the screen (the whole one is in `-o json`,
/// and the newest one's numbers are in the objectives' table above it).
pub const EVALUATION_CHARS: usize = 100;

/// `text` cut to `max` characters, with an ellipsis when cut.
pub fn shorten(text: &str, max: usize) -> String {
    if text.chars().count() <= max {
        return text.to_owned();
    }
    let mut s: String = text.chars().take(max.saturating_sub(1)).collect();
    s.push('…');
    s
}

fn plain(s: impl Into<String>) -> (String, Tone) {
    (s.into(), Tone::Plain)
}

fn or_dash(s: Option<&str>) -> String {
    s.map_or_else(|| "-".to_owned(), str::to_owned)
}

/// `kubectl mpc status`: the whole screen.
pub fn status(v: &StatusView, style: &Style) -> String {
    let mut out = String::new();
    let phase_tone = match v.phase.as_str() {
        "Running" => Tone::Good,
        "Degraded" | "RolledBack" => Tone::Bad,
        _ => Tone::Unsure,
    };
    let _ = writeln!(
        out,
        "{} {}/{}   phase {}{}",
        style.bold("MpcController"),
        v.namespace,
        v.name,
        style.paint(phase_tone, &v.phase),
        if v.paused {
            format!(
                "   {}",
                style.paint(Tone::Unsure, "PAUSED: the operator keeps its hands off the pods")
            )
        } else {
            String::new()
        }
    );
    let _ = writeln!(
        out,
        "UAV          {} ({}), N = {} at {} Hz",
        v.uav, v.uav_namespace, v.horizon, v.rate_hz
    );
    let master = match &v.ros_master {
        Some(m) => format!(
            "{} (pod {}, {}{})",
            or_dash(v.ros_master_uri.as_deref()),
            m.pod,
            if m.ready { "ready" } else { "not ready" },
            m.node.as_ref().map(|n| format!(" on {n}")).unwrap_or_default()
        ),
        None => or_dash(v.ros_master_uri.as_deref()),
    };
    let _ = writeln!(out, "ROS master   {master}");
    let _ = writeln!(
        out,
        "Revisions    spec {}   commanding {}   stable {}{}",
        or_dash(v.update_revision.as_deref()),
        or_dash(v.current_revision.as_deref()),
        or_dash(v.stable_revision.as_deref()),
        v.failed_revision
            .as_ref()
            .map(|f| format!("   failed {}", style.paint(Tone::Bad, f)))
            .unwrap_or_default()
    );

    out.push('\n');
    let _ = writeln!(out, "{}", style.bold("Controllers"));
    if v.pods.is_empty() {
        out.push_str("  none: no MPC pod commands the UAV\n");
    } else {
        let mut t = Table::new(vec!["ROLE", "POD", "REVISION", "NODE", "READY", "RESTARTS", "DETAIL"]);
        for p in &v.pods {
            t.row(vec![
                plain(p.role.clone()),
                plain(p.pod.clone()),
                plain(or_dash(p.revision.as_deref())),
                plain(or_dash(p.node.as_deref())),
                if p.ready {
                    ("yes".into(), Tone::Good)
                } else {
                    ("no".into(), Tone::Bad)
                },
                plain(p.restarts.to_string()),
                plain(p.detail.clone()),
            ]);
        }
        t.render(style, &mut out);
    }

    out.push('\n');
    let _ = writeln!(
        out,
        "{}{}",
        style.bold("Objectives"),
        v.objectives_at
            .as_ref()
            .map(|t| format!(" (commanding revision, evaluated {t})"))
            .unwrap_or_default()
    );
    if v.objectives.is_empty() {
        out.push_str("  not evaluated yet\n");
    } else {
        let mut t = Table::new(vec!["SLO", "MEASURED", "THRESHOLD", "SAMPLES", "VERDICT"]);
        for m in &v.objectives {
            t.row(vec![
                plain(m.slo.clone()),
                plain(or_dash(m.measured.as_deref())),
                plain(m.threshold.clone()),
                plain(m.samples.to_string()),
                (m.verdict.clone(), verdict_tone(&m.verdict)),
            ]);
        }
        t.render(style, &mut out);
    }

    if let Some(p) = &v.preflight {
        out.push('\n');
        let _ = writeln!(
            out,
            "{} revision {} ({}): {}, {} passed, {} failed, {} inconclusive{}",
            style.bold("Pre-flight"),
            p.revision,
            p.reason,
            style.paint(verdict_tone(&p.phase), &p.phase),
            p.passed,
            p.failed,
            p.inconclusive,
            if p.promoted { ", promoted by hand" } else { "" }
        );
        if let Some(m) = &p.message {
            let _ = writeln!(out, "  {m}");
        }
    }

    if !v.evaluations.is_empty() {
        out.push('\n');
        let _ = writeln!(out, "{}", style.bold("Evaluations"));
        let mut t = Table::new(vec!["TIME", "COUNTED", "MESSAGE"]);
        for e in &v.evaluations {
            t.row(vec![
                plain(e.time.clone()),
                (e.counted_as.clone(), verdict_tone(&e.counted_as)),
                plain(shorten(&e.message, EVALUATION_CHARS)),
            ]);
        }
        t.render(style, &mut out);
    }

    out.push('\n');
    let _ = writeln!(out, "{}", style.bold("History"));
    if v.revisions.is_empty() {
        out.push_str("  no revision recorded yet\n");
    } else {
        let mut t = Table::new(vec!["REVISION", "HASH", "MARKS"]);
        for r in &v.revisions {
            let tone = if r.marks.iter().any(|m| m == "failed") {
                Tone::Bad
            } else if r.marks.iter().any(|m| m == "stable") {
                Tone::Good
            } else {
                Tone::Plain
            };
            t.row(vec![
                plain(r.number.to_string()),
                plain(r.hash.clone()),
                (r.marks.join(", "), tone),
            ]);
        }
        t.render(style, &mut out);
    }

    let mut moves = Vec::new();
    if let Some(r) = &v.last_rollback {
        moves.push(format!(
            "  last rollback   {} -> {} at {} ({}): {}",
            r.from,
            r.to,
            r.time.0.strftime("%Y-%m-%dT%H:%M:%SZ"),
            r.reason,
            r.message
        ));
        if let Some(ready) = &r.stable_ready_at {
            moves.push(format!(
                "                  stable pod ready at {}",
                ready.0.strftime("%Y-%m-%dT%H:%M:%SZ")
            ));
        }
    }
    if let Some(h) = &v.last_handover {
        moves.push(format!(
            "  last handover   {} -> {} (term {}, {}, {}): gap {}; {} handovers",
            h.from.as_deref().unwrap_or("none"),
            h.to,
            h.term,
            h.reason,
            h.how.as_deref().unwrap_or("?"),
            h.gap_ms
                .map_or_else(|| "not measured".to_owned(), |g| format!("{g:.1} ms")),
            v.handovers
        ));
    }
    if let Some(f) = &v.last_failover {
        moves.push(format!(
            "  last failover   {} -> {} (term {}): gap {} after {:.1} ms of silence; {} failovers",
            f.from_pod.as_deref().unwrap_or("?"),
            f.to_pod,
            f.term,
            f.gap_ms
                .map_or_else(|| "not measured".to_owned(), |g| format!("{g:.1} ms")),
            f.silence_ms,
            v.failovers
        ));
    }
    if !moves.is_empty() {
        out.push('\n');
        let _ = writeln!(out, "{}", style.bold("Command moves"));
        for m in moves {
            out.push_str(&m);
            out.push('\n');
        }
    }

    out.push('\n');
    let _ = writeln!(out, "{}", style.bold("Conditions"));
    let mut t = Table::new(vec!["TYPE", "STATUS", "REASON", "MESSAGE"]);
    for c in &v.conditions {
        t.row(vec![
            plain(c.type_.clone()),
            (c.status.clone(), condition_tone(&c.type_, &c.status)),
            plain(c.reason.clone()),
            plain(c.message.clone()),
        ]);
    }
    t.render(style, &mut out);

    out.push('\n');
    let _ = writeln!(out, "{}", style.bold("Events"));
    if v.events.is_empty() {
        out.push_str("  none\n");
    } else {
        let mut t = Table::new(vec!["AGE", "TYPE", "REASON", "MESSAGE"]);
        for e in &v.events {
            let tone = if e.type_ == "Warning" { Tone::Bad } else { Tone::Plain };
            let count = if e.count > 1 {
                format!(" (x{})", e.count)
            } else {
                String::new()
            };
            t.row(vec![
                plain(age(e.age_seconds)),
                (e.type_.clone(), tone),
                plain(e.reason.clone()),
                plain(format!("{}{count}", e.message)),
            ]);
        }
        t.render(style, &mut out);
    }

    out.push('\n');
    let _ = writeln!(out, "promote  {}", v.promote);
    let _ = writeln!(out, "abort    {}", v.abort);
    out
}

/// `kubectl mpc history`: revisions in order, each with what changed from the one before.
pub fn history(entries: &[HistoryEntry], style: &Style) -> String {
    let mut out = String::new();
    if entries.is_empty() {
        out.push_str("no revision recorded yet\n");
        return out;
    }
    for e in entries {
        let tone = if e.marks.iter().any(|m| m == "failed") {
            Tone::Bad
        } else if e.marks.iter().any(|m| m == "stable") {
            Tone::Good
        } else {
            Tone::Plain
        };
        let marks = if e.marks.is_empty() {
            String::new()
        } else {
            format!("  {}", style.paint(tone, &format!("[{}]", e.marks.join(", "))))
        };
        let _ = writeln!(
            out,
            "{} {}{}{}",
            style.bold(&format!("revision {}", e.number)),
            e.hash,
            e.created.as_ref().map(|c| format!("  made {c}")).unwrap_or_default(),
            marks
        );
        match (&e.changes, e.first) {
            (_, true) => out.push_str("  the first revision\n"),
            (None, false) => out.push_str("  changes unknown: the revision before it is no longer kept\n"),
            (Some(c), false) if c.is_empty() => {
                out.push_str("  no field changed (the same configuration, made current again)\n")
            }
            (Some(c), false) => {
                for ch in c {
                    let _ = writeln!(out, "  {}: {} -> {}", ch.path, ch.from, ch.to);
                }
            }
        }
    }
    out
}
