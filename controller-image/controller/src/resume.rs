//! The record of command a controller keeps across restarts of its container, and the
//! decision it takes from it at start (README, "Hot standby", the restart path).
//!
//! While it commands, the controller keeps `{role, term, seq, stamp_ns}` of its last
//! command in a file on the pod's memory-backed `emptyDir`, which outlives the container
//! but not the pod. A container restarted after a crash (kill -9, OOM) finds the record
//! says it was commanding a moment ago, and arms itself as its own standby for that term:
//! it takes command back by itself as soon as it has the UAV's state and the command
//! topic is silent (nobody took over), without waiting for the kubelet's readiness probe
//! and the operator. If anybody commands meanwhile (a standby failed over, the operator
//! handed command to another pod), the topic is not silent and it stays a shadow. A new
//! pod has no record: it never takes command by itself.

use serde::{Deserialize, Serialize};
use std::time::Duration;

use crate::handover::Role;

/// The record on disk.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
pub struct CommandRecord {
    pub role: Role,
    pub term: u64,
    /// `header.seq` and stamp (ns since the Unix epoch) of its last command.
    pub seq: u32,
    pub stamp_ns: i64,
}

/// How old a record may be and still be acted on: a controller that commanded longer
/// ago than this is not the one the UAV waits for (the operator has acted since).
pub const RESUME_WITHIN: Duration = Duration::from_secs(60);

/// What a restarted controller does with its record.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Resume {
    /// The term it guarded; it takes the next one.
    pub term: u64,
    /// Above every seq it can have sent: its last one plus one per period since its stamp.
    pub seq_floor: u32,
    pub last_stamp_ns: i64,
    /// Time since its last command.
    pub since: Duration,
}

/// The resume a record allows at `now_ns` (wall clock), if any: only a record of an
/// active controller, not from the future, younger than [`RESUME_WITHIN`].
pub fn resume_from(record: &CommandRecord, now_ns: i64, period: Duration) -> Option<Resume> {
    if record.role != Role::Active || record.stamp_ns <= 0 {
        return None;
    }
    let age_ns = now_ns.checked_sub(record.stamp_ns).filter(|a| *a >= 0)?;
    let since = Duration::from_nanos(age_ns as u64);
    if since > RESUME_WITHIN {
        return None;
    }
    let periods = if period.is_zero() {
        0
    } else {
        (since.as_nanos() / period.as_nanos()).min(u128::from(u32::MAX / 2)) as u32
    };
    Some(Resume {
        term: record.term,
        seq_floor: record.seq.saturating_add(periods),
        last_stamp_ns: record.stamp_ns,
        since,
    })
}

/// Reads a record; a missing, empty or unreadable file is no record.
pub fn read(path: &std::path::Path) -> Option<CommandRecord> {
    let text = std::fs::read(path).ok()?;
    serde_json::from_slice(&text).ok()
}

/// Writes a record atomically (a temporary file renamed over it).
pub fn write(path: &std::path::Path, record: &CommandRecord) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_vec(record).map_err(std::io::Error::other)?)?;
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: Duration = Duration::from_millis(10);
    const T0: i64 = 1_700_000_000_000_000_000;

    fn active(seq: u32) -> CommandRecord {
        CommandRecord {
            role: Role::Active,
            term: 3,
            seq,
            stamp_ns: T0,
        }
    }

    #[test]
    fn a_fresh_record_of_a_commander_resumes_above_every_seq_it_can_have_sent() {
        let r = resume_from(&active(500), T0 + 1_500_000_000, P).unwrap_or_else(|| panic!("no resume"));
        assert_eq!((r.term, r.seq_floor, r.since), (3, 650, Duration::from_millis(1500)));
    }

    #[test]
    fn a_shadow_an_old_a_future_or_an_empty_record_never_resumes() {
        let shadow = CommandRecord {
            role: Role::Shadow,
            ..active(5)
        };
        assert_eq!(resume_from(&shadow, T0 + 1, P), None);
        assert_eq!(resume_from(&active(5), T0 + 61_000_000_000, P), None, "too old");
        assert_eq!(resume_from(&active(5), T0 - 1, P), None, "from the future");
        let never = CommandRecord {
            stamp_ns: 0,
            ..active(0)
        };
        assert_eq!(resume_from(&never, T0, P), None);
    }

    #[test]
    fn records_round_trip_through_the_file_and_garbage_is_no_record() {
        let dir = std::env::temp_dir().join(format!("edge-mpc-resume-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let path = dir.join("command.json");
        assert_eq!(read(&path), None);
        write(&path, &active(7)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(read(&path), Some(active(7)));
        std::fs::write(&path, b"{\"role\": \"active\"").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(read(&path), None);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
