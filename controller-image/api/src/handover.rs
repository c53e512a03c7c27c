//! The handover calls: how command of the UAV passes from one controller process to
//! another with no period without a command and none with two. The protocol, its states
//! and its failure cases are written down in the README ("Handover protocol"); these are
//! its messages.
//!
//! - `POST /v1/takeover` ([`TakeoverRequest`] -> [`TakeoverResponse`]): the operator asks a
//!   shadow controller to take command, naming the outgoing one (or none).
//! - `POST /v1/yield` ([`YieldRequest`] -> [`YieldResponse`]): the incoming controller asks
//!   the outgoing one to stop after its next step and hand over its last command.
//!
//! Every error answer is a JSON [`Refusal`] with a non-2xx status: 409 for a request the
//! controller will not follow (stale term, wrong role, another controller commanding),
//! 502 when the outgoing controller could not be reached or did not yield, 503 while the
//! controller cannot command yet (not registered, no state).

use serde::{Deserialize, Serialize};

/// Path of the takeover call.
pub const TAKEOVER_PATH: &str = "/v1/takeover";
/// Path of the yield call.
pub const YIELD_PATH: &str = "/v1/yield";

/// What a controller does with its control steps.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Publishes its command every period.
    #[default]
    Active,
    /// Runs every step on live state, publishes nothing, and takes the command actually
    /// applied (seen on the command topic) as its last input.
    Shadow,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Active => "active",
            Self::Shadow => "shadow",
        }
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The operator's request to a shadow controller: take command at `term`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct TakeoverRequest {
    /// The command term this takeover opens; larger than every term the controller has
    /// seen, or the request is refused (a stale operator cannot move command).
    pub term: u64,
    /// Base URL (`http://host:port`) of the commanding controller to take over from;
    /// `None` when no controller commands (the first pod, or the commander is gone):
    /// then the controller takes command only after it has seen no command on the
    /// command topic for [`TakeoverRequest::silence_periods`].
    #[serde(default)]
    pub from: Option<String>,
    /// Revision of the outgoing controller, for the record.
    #[serde(default)]
    pub from_revision: Option<String>,
    /// Periods without any command on the topic after which a controller whose outgoing
    /// peer cannot be reached (or that has none) takes command; 0: the controller's default (3).
    #[serde(default)]
    pub silence_periods: u32,
}

/// The incoming controller's request to the commanding one.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct YieldRequest {
    /// The term of the takeover; the outgoing controller refuses a term not above its own.
    pub term: u64,
    /// Revision of the incoming controller, for the record.
    #[serde(default)]
    pub to_revision: Option<String>,
    /// When the incoming controller sent the request, nanoseconds since the Unix epoch
    /// (0: unknown). With [`YieldRequest::timeout_ms`] it lets the outgoing controller
    /// refuse a request its caller has given up on (one that waited in the socket while
    /// the outgoing process was paused, say): yielding then would leave nobody commanding.
    #[serde(default)]
    pub sent_at_ns: i64,
    /// How long the incoming controller waits for the answer, milliseconds (0: unknown).
    #[serde(default)]
    pub timeout_ms: f64,
}

/// The outgoing controller's answer, sent after it has published its last command.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct YieldResponse {
    /// `header.seq` of its last command; the incoming one continues from `last_seq + 1`,
    /// so the seq on the topic stays one increasing sequence across commanders (it is
    /// the fencing token: see the README).
    pub last_seq: u32,
    /// `header.stamp` of its last command, nanoseconds since the Unix epoch.
    pub last_stamp_ns: i64,
    /// The input behind its last command (thrust acceleration m/s^2, roll, pitch in the
    /// heading frame, rad), the incoming controller's last input.
    pub last_input: [f64; 3],
    /// Time from its last publication to this answer, milliseconds.
    pub since_last_ms: f64,
    /// Its control period, milliseconds.
    pub period_ms: f64,
    /// How long it waits for a command from the incoming controller before it takes
    /// command back, milliseconds from its last publication.
    pub reclaim_after_ms: f64,
    /// It was not commanding (nothing published for the reclaim time, or never: no state
    /// from the UAV): it yielded at once and will not take command back, so the incoming
    /// controller takes command without the timing bound.
    #[serde(default)]
    pub idle: bool,
}

/// The incoming controller's answer to the operator, sent after its first command.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct TakeoverResponse {
    pub role: Role,
    pub term: u64,
    /// `header.seq` of its first command.
    pub first_seq: u32,
    /// Time between the outgoing controller's last command and this controller's first
    /// (their `header.stamp`s), milliseconds; with no outgoing controller, the time since
    /// the last command it saw on the topic (`None` if it saw none).
    pub gap_ms: Option<f64>,
    /// How command was obtained: `yielded` (the outgoing controller handed over),
    /// `silence` (no outgoing controller, or it could not be reached, and the topic was silent).
    pub how: String,
}

/// Why a handover call was refused.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct Refusal {
    pub error: String,
    /// The controller's role and term when it refused.
    #[serde(default)]
    pub role: Role,
    #[serde(default)]
    pub term: u64,
}

/// The last handover this controller took part in, in its `/status`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct HandoverRecord {
    /// `incoming` (it took command) or `outgoing` (it yielded), or `reclaimed` (it yielded
    /// and took command back because the incoming controller sent nothing), or `fenced`
    /// (it saw another controller's command with a later seq and stopped).
    pub side: String,
    pub term: u64,
    /// The other controller's revision, when known.
    #[serde(default)]
    pub peer_revision: Option<String>,
    /// The command gap it measured, milliseconds (incoming side).
    #[serde(default)]
    pub gap_ms: Option<f64>,
    /// When, nanoseconds since the Unix epoch.
    pub at_ns: i64,
    /// Incoming side: `yielded` or `silence`, as in [`TakeoverResponse::how`].
    #[serde(default)]
    pub how: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_round_trip_and_default_their_optional_fields() {
        let r: TakeoverRequest = serde_json::from_str(r#"{"term": 4}"#).unwrap_or_default();
        assert_eq!((r.term, r.from.as_deref(), r.silence_periods), (4, None, 0));
        let y = YieldResponse {
            last_seq: 7,
            last_stamp_ns: 1_700_000_000_000_000_000,
            last_input: [9.81, 0.1, -0.1],
            since_last_ms: 0.4,
            period_ms: 10.0,
            reclaim_after_ms: 30.0,
            idle: false,
        };
        let text = serde_json::to_string(&y).unwrap_or_default();
        assert_eq!(serde_json::from_str::<YieldResponse>(&text).ok(), Some(y));
        // An answer of an older controller, without `idle`: not idle.
        let old: YieldResponse = serde_json::from_str(&text.replace(",\"idle\":false", "")).unwrap_or_default();
        assert_eq!((old.last_seq, old.idle), (7, false));
        assert_eq!(
            serde_json::to_value(Role::Shadow).ok(),
            Some(serde_json::json!("shadow"))
        );
    }
}
