//! Names shared by the rollout, the plan and the status: condition types, reasons,
//! phases and annotations. Below all of them, so none imports another for a word.

/// Condition types.
pub const READY: &str = "Ready";
pub const PROGRESSING: &str = "Progressing";
pub const DEGRADED: &str = "Degraded";
pub const ROLLED_BACK: &str = "RolledBack";
pub const SLOS_MET: &str = "SLOsMet";
pub const STANDBY_READY: &str = "StandbyReady";
pub const PAUSED: &str = "Paused";

/// The annotation whose change asks the operator to run a failed revision again.
pub const RETRY_ANNOTATION: &str = "edgempc.io/retry";
/// The annotation whose change asks the operator to end a pre-flight or an analysis now,
/// as passed (`kubectl mpc promote`).
pub const PROMOTE_ANNOTATION: &str = "edgempc.io/promote";
/// The annotation whose change asks the operator to stop a rollout: the revision the
/// spec asks for is recorded failed and the commanding one (or the stable one) flies on
/// (`kubectl mpc abort`).
pub const ABORT_ANNOTATION: &str = "edgempc.io/abort";
/// The annotation that keeps the operator's hands off the pods (`kubectl mpc pause`): set
/// to `true`, it creates, deletes and replaces no MPC or ROS master pod.
pub const PAUSED_ANNOTATION: &str = "edgempc.io/paused";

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
/// The reason of a rollout stopped by the abort annotation.
pub const ABORTED: &str = "Aborted";

/// `preflight.phase`.
pub const PREFLIGHT_STARTING: &str = "Starting";
pub const PREFLIGHT_ANALYZING: &str = "Analyzing";
pub const PREFLIGHT_PASSED: &str = "Passed";
pub const PREFLIGHT_FAILED_PHASE: &str = "Failed";

/// Why a revision flies in pre-flight, or why command moved (`preflight.reason`, `handover.reason`).
pub const REASON_ROLLOUT: &str = "Rollout";
pub const REASON_ROLLBACK: &str = "Rollback";
pub const REASON_RESTORE: &str = "Restore";
