//! Names shared by the rollout, the plan and the status: condition types, reasons,
//! phases and annotations. Below all of them, so none imports another for a word.

/// Condition types.
pub const READY: &str = "Ready";
pub const PROGRESSING: &str = "Progressing";
pub const DEGRADED: &str = "Degraded";
pub const ROLLED_BACK: &str = "RolledBack";
pub const SLOS_MET: &str = "SLOsMet";
pub const STANDBY_READY: &str = "StandbyReady";

/// The annotation whose change asks the operator to run a failed revision again.
pub const RETRY_ANNOTATION: &str = "edgempc.io/retry";

/// `analysis.phase` of a revision that is not stable yet.
pub const ANALYZING: &str = "Analyzing";
/// `analysis.phase` of the stable revision.
pub const WATCHING: &str = "Watching";
/// Earlier evaluations kept in `analysis.recentEvaluations`.
pub const RECENT_EVALUATIONS: usize = 10;
/// The reason of a rollback, and of the conditions it sets.
pub const LATENCY_SLO_BREACHED: &str = "LatencySLOBreached";
/// The reason of a failed pre-flight.
pub const PREFLIGHT_FAILED: &str = "PreflightFailed";

/// `preflight.phase`.
pub const PREFLIGHT_STARTING: &str = "Starting";
pub const PREFLIGHT_ANALYZING: &str = "Analyzing";
pub const PREFLIGHT_PASSED: &str = "Passed";
pub const PREFLIGHT_FAILED_PHASE: &str = "Failed";

/// Why a revision flies in pre-flight, or why command moved (`preflight.reason`, `handover.reason`).
pub const REASON_ROLLOUT: &str = "Rollout";
pub const REASON_ROLLBACK: &str = "Rollback";
pub const REASON_RESTORE: &str = "Restore";
