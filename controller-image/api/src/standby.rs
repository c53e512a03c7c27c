//! The hot-standby calls (README, "Hot standby"): the operator arms a shadow controller
//! of the commanding revision as the standby, holds it over a planned change of
//! commander, and disarms it. An armed standby takes command by itself when the command
//! topic falls silent for `failover_after_ms`: no operator in the loop.
//!
//! - `POST /v1/standby` ([`ArmRequest`] -> [`StandbyState`]): arm (or re-arm) it.
//! - `POST /v1/standby/hold` ([`HoldRequest`] -> [`StandbyState`]): no failover until the hold ends.
//! - `DELETE /v1/standby` (-> [`StandbyState`]): disarm it; an ordinary shadow again.
//!
//! Refusals are a JSON [`crate::handover::Refusal`] with status 409 (stale term, the
//! controller commands, a failover period below two control periods, a hold of a
//! standby that is not armed).

use serde::{Deserialize, Serialize};

/// Path of the arm and disarm calls.
pub const STANDBY_PATH: &str = "/v1/standby";
/// Path of the hold call.
pub const HOLD_PATH: &str = "/v1/standby/hold";
/// How long the operator holds a standby over a planned handover, milliseconds: longer
/// than any handover takes (the yield call times out after 20 periods, the reclaim comes
/// 3 periods after the last command).
pub const DEFAULT_HOLD_MS: u64 = 3000;

/// The operator's request to a shadow controller: stand by for the commander of `term`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct ArmRequest {
    /// The commanding term it guards; a failover takes `term + 1`. Refused when below a
    /// term the controller has seen.
    pub term: u64,
    /// Silence on the command topic after which it takes command, milliseconds; at
    /// least two control periods.
    pub failover_after_ms: f64,
    /// The commanding pod, for the record.
    #[serde(default)]
    pub active_pod: Option<String>,
}

/// The operator's request to an armed standby: no failover for `for_ms`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct HoldRequest {
    /// The term of the arm (or later).
    pub term: u64,
    pub for_ms: u64,
}

/// The standby side of a controller, in its `/status` and in the answers of the calls.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct StandbyState {
    /// Armed: it takes command on a silence of `failover_after_ms`.
    pub armed: bool,
    /// The term it guards, when armed.
    #[serde(default)]
    pub guarded_term: Option<u64>,
    #[serde(default)]
    pub failover_after_ms: Option<f64>,
    /// The commanding pod it was armed for.
    #[serde(default)]
    pub active_pod: Option<String>,
    /// Remaining time of a hold, milliseconds (none: not held).
    #[serde(default)]
    pub held_for_ms: Option<f64>,
    /// Time since the newest command it saw on the topic, milliseconds.
    #[serde(default)]
    pub last_command_age_ms: Option<f64>,
    /// Why it could not take command now, if it could not (its state is stale, it is
    /// held, it is not armed): the operator's `StandbyReady` reason.
    #[serde(default)]
    pub unable: Option<String>,
}

/// The last failover this controller made, in its `/status`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct FailoverRecord {
    /// The term it took command with.
    pub term: u64,
    /// Its first command's seq, and the highest seq it had seen before.
    pub first_seq: u32,
    pub last_seen_seq: u32,
    /// The silence it saw on the topic before it commanded, milliseconds.
    pub silence_ms: f64,
    /// Its first command's stamp minus the last command's stamp it saw, milliseconds.
    #[serde(default)]
    pub gap_ms: Option<f64>,
    /// When, nanoseconds since the Unix epoch.
    pub at_ns: i64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_older_status_without_standby_fields_parses() {
        let s: StandbyState = serde_json::from_str(r#"{"armed": false}"#).unwrap_or_default();
        assert_eq!((s.armed, s.guarded_term, s.unable), (false, None, None));
        let a: ArmRequest = serde_json::from_str(r#"{"term": 3, "failover_after_ms": 30}"#).unwrap_or_default();
        assert_eq!((a.term, a.failover_after_ms, a.active_pod), (3, 30.0, None));
    }
}
