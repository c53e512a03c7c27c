//! The rules of a valid MpcController in Rust: what the CRD's schema and CEL rules
//! (`crds/mpccontroller.yaml`) refuse at admission, refused here too, so the operator makes
//! no child of a spec that got past an older or missing CRD. One table of cases
//! (`operator/tests/fixtures/spec-cases.yaml`) is fed to both, this function in
//! `operator/tests/spec_cases.rs` and the API server (a server-side dry run) in the e2e
//! suite, and both must give each case the verdict the table gives it.

use edge_mpc_config::InvalidField;
use kube::ResourceExt;

use crate::crd::{MAX_NAME_LENGTH, MpcController};
use crate::desired::SLOTS;

fn invalid(field: impl Into<String>, message: impl Into<String>) -> InvalidField {
    InvalidField {
        field: field.into(),
        message: message.into(),
    }
}

/// Whether `s` is a Kubernetes quantity: a signed decimal number and a suffix (a binary
/// SI one such as Ki or Mi, a decimal SI one such as m or k, or an exponent such as e3).
pub fn is_quantity(s: &str) -> bool {
    let s = s.strip_prefix(['+', '-']).unwrap_or(s);
    let number_end = s.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(s.len());
    let (number, suffix) = s.split_at(number_end);
    let digits = number.chars().filter(char::is_ascii_digit).count();
    if digits == 0 || number.matches('.').count() > 1 {
        return false;
    }
    const SUFFIXES: &[&str] = &[
        "", "Ki", "Mi", "Gi", "Ti", "Pi", "Ei", "n", "u", "m", "k", "M", "G", "T", "P", "E",
    ];
    if SUFFIXES.contains(&suffix) {
        return true;
    }
    match suffix.strip_prefix(['e', 'E']) {
        Some(exp) => {
            let exp = exp.strip_prefix(['+', '-']).unwrap_or(exp);
            !exp.is_empty() && exp.chars().all(|c| c.is_ascii_digit())
        }
        None => false,
    }
}

fn quantities(
    field: &str,
    resources: Option<&k8s_openapi::api::core::v1::ResourceRequirements>,
) -> Result<(), InvalidField> {
    let Some(r) = resources else {
        return Ok(());
    };
    for (part, map) in [("limits", &r.limits), ("requests", &r.requests)] {
        let map = map.as_ref();
        if map.is_some_and(|m| m.len() > crate::crd::MAX_RESOURCES) {
            return Err(invalid(
                format!("{field}.resources.{part}"),
                format!("must name at most {} resources", crate::crd::MAX_RESOURCES),
            ));
        }
        for (key, q) in map.into_iter().flatten() {
            if !is_quantity(&q.0) || q.0.len() > crate::crd::MAX_QUANTITY_LENGTH {
                return Err(invalid(
                    format!("{field}.resources.{part}.{key}"),
                    format!("must be a quantity such as 500m, 2 or 256Mi, got {:?}", q.0),
                ));
            }
        }
    }
    Ok(())
}

fn positive(field: &str, d: &edge_mpc_config::Duration) -> Result<(), InvalidField> {
    if d.0.is_zero() {
        return Err(invalid(field, "must be a positive duration"));
    }
    Ok(())
}

fn port(field: &str, p: u16) -> Result<(), InvalidField> {
    if p < 1024 {
        return Err(invalid(field, format!("must be a port from 1024 to 65535, got {p}")));
    }
    Ok(())
}

fn ratio(field: &str, r: Option<f64>) -> Result<(), InvalidField> {
    match r {
        Some(v) if !(0.0..=1.0).contains(&v) => Err(invalid(field, format!("must be from 0 to 1, got {v}"))),
        _ => Ok(()),
    }
}

fn within(field: &str, v: u32, min: u32, max: u32) -> Result<(), InvalidField> {
    if !(min..=max).contains(&v) {
        return Err(invalid(field, format!("must be from {min} to {max}, got {v}")));
    }
    Ok(())
}

/// Checks every rule of the CRD; the first broken one, with its field.
pub fn validate(mpc: &MpcController) -> Result<(), InvalidField> {
    let name = mpc.name_any();
    if name.len() > MAX_NAME_LENGTH {
        return Err(invalid(
            "metadata.name",
            format!(
                "must be at most {MAX_NAME_LENGTH} characters (it is a label value on every child), got {}",
                name.len()
            ),
        ));
    }
    let spec = &mpc.spec;
    spec.uav.validate("spec.uav")?;
    spec.mpc.validate("spec.mpc")?;

    let m = &spec.ros_master;
    port("spec.rosMaster.port", m.port)?;
    if m.image.is_empty() {
        return Err(invalid("spec.rosMaster.image", "must not be empty"));
    }
    match (&m.uri, m.managed) {
        (None, false) => {
            return Err(invalid(
                "spec.rosMaster.uri",
                "is required when rosMaster.managed is false",
            ));
        }
        (Some(_), true) => {
            return Err(invalid(
                "spec.rosMaster.uri",
                "names an external master: set rosMaster.managed to false to use it",
            ));
        }
        _ => {}
    }
    if m.shared && !m.managed {
        return Err(invalid(
            "spec.rosMaster.shared",
            "shares a master the operator manages: set rosMaster.managed to true (an external master named by rosMaster.uri can be shared as it is)",
        ));
    }
    if let Some(uri) = &m.uri {
        let rest = uri.strip_prefix("http://").or_else(|| uri.strip_prefix("https://"));
        let host_port = rest.map(|r| r.strip_suffix('/').unwrap_or(r));
        let ok = host_port.is_some_and(|hp| {
            let (host, p) = hp.split_once(':').map_or((hp, None), |(h, p)| (h, Some(p)));
            !host.is_empty()
                && !host.contains(|c: char| c.is_whitespace() || c == '/')
                && p.is_none_or(|p| (1..=5).contains(&p.len()) && p.chars().all(|c| c.is_ascii_digit()))
        });
        if !ok {
            return Err(invalid(
                "spec.rosMaster.uri",
                "must be an http:// URI such as http://10.0.0.5:11311",
            ));
        }
    }
    quantities("spec.rosMaster", m.resources.as_ref())?;

    let c = &spec.controller;
    if c.image.is_empty() {
        return Err(invalid("spec.controller.image", "must not be empty"));
    }
    port("spec.controller.metricsPort", c.metrics_port)?;
    let last = u32::from(c.metrics_port) + u32::from(SLOTS) - 1;
    if last > 65535 {
        return Err(invalid(
            "spec.controller.metricsPort",
            format!(
                "must be at most {}: the MPC pods take metricsPort to metricsPort + {}",
                65536 - u32::from(SLOTS),
                SLOTS - 1
            ),
        ));
    }
    if m.managed && (u32::from(c.metrics_port)..=last).contains(&u32::from(m.port)) {
        return Err(invalid(
            "spec.rosMaster.port",
            format!(
                "must lie outside controller.metricsPort to metricsPort + {} ({} to {last}): the MPC pods take those ports",
                SLOTS - 1,
                c.metrics_port
            ),
        ));
    }
    positive("spec.controller.staleStateAfter", &c.stale_state_after)?;
    quantities("spec.controller", c.resources.as_ref())?;

    let s = &spec.slo;
    positive("spec.slo.window", &s.window)?;
    positive("spec.slo.interval", &s.interval)?;
    if s.interval.0 > s.window.0 {
        return Err(invalid("spec.slo.interval", "must not be longer than slo.window"));
    }
    for (field, d) in [
        ("spec.slo.executionP99", &s.execution_p99),
        ("spec.slo.uplinkP99", &s.uplink_p99),
        ("spec.slo.downlinkP99", &s.downlink_p99),
    ] {
        if let Some(d) = d {
            positive(field, d)?;
        }
    }
    if s.tracking_error_p99.is_some_and(|t| t <= 0.0 || !t.is_finite()) {
        return Err(invalid(
            "spec.slo.trackingErrorP99",
            "must be a positive distance in metres",
        ));
    }
    ratio("spec.slo.deadlineMissRatio", s.deadline_miss_ratio)?;
    ratio("spec.slo.fallbackRatio", s.fallback_ratio)?;
    ratio("spec.slo.solverFailureRatio", s.solver_failure_ratio)?;
    within("spec.slo.minSamples", s.min_samples, 1, 1_000_000)?;
    within("spec.slo.consecutiveBreaches", s.consecutive_breaches, 1, 100)?;

    let r = &spec.rollout;
    positive("spec.rollout.analysis", &r.analysis)?;
    positive("spec.rollout.progressDeadline", &r.progress_deadline)?;
    if let Some(p) = &r.preflight {
        positive("spec.rollout.preflight", p)?;
    }
    within("spec.rollout.revisionHistoryLimit", r.revision_history_limit, 1, 100)?;

    if let Some(f) = &spec.standby.failover_after {
        positive("spec.standby.failoverAfter", f)?;
        if f.0.as_secs_f64() * 1000.0 * spec.mpc.rate_hz < 2000.0 {
            return Err(invalid(
                "spec.standby.failoverAfter",
                "must be at least two control periods: a shorter silence is a late command, not a dead commander",
            ));
        }
    }
    Ok(())
}

/// The table of cases both the operator's rules and the API server are held to
/// (`operator/tests/fixtures/spec-cases.yaml`): each a JSON merge patch on
/// `examples/circle.yaml`, its verdict, and a piece of the API server's message.
pub mod table {
    use std::path::Path;

    use serde::Deserialize;

    /// One case.
    #[derive(Clone, Debug, Deserialize)]
    pub struct Case {
        pub name: String,
        pub patch: serde_json::Value,
        pub valid: bool,
        #[serde(default)]
        pub says: Option<String>,
    }

    /// The cases, read from the repository at `root`.
    pub fn cases(root: &Path) -> Result<Vec<Case>, String> {
        let path = root.join("operator/tests/fixtures/spec-cases.yaml");
        let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        serde_yaml_ng::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// `examples/circle.yaml` with the case's patch applied, as JSON.
    pub fn object(root: &Path, case: &Case) -> Result<serde_json::Value, String> {
        let path = root.join("examples/circle.yaml");
        let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let mut doc: serde_json::Value = serde_yaml_ng::from_str(&text).map_err(|e| e.to_string())?;
        merge(&mut doc, &case.patch);
        Ok(doc)
    }

    /// A JSON merge patch (RFC 7386, without deletions).
    fn merge(base: &mut serde_json::Value, patch: &serde_json::Value) {
        match (base, patch) {
            (serde_json::Value::Object(b), serde_json::Value::Object(p)) => {
                for (k, v) in p {
                    match b.get_mut(k) {
                        Some(slot) if slot.is_object() && v.is_object() => merge(slot, v),
                        _ => {
                            b.insert(k.clone(), v.clone());
                        }
                    }
                }
            }
            (b, p) => *b = p.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::is_quantity;

    #[test]
    fn quantities_read_as_kubernetes_reads_them() {
        for ok in [
            "500m", "2", "0.5", "256Mi", "1Gi", "1e3", "1E-3", "+1", "-1", "1.5k", ".5", "5.",
        ] {
            assert!(is_quantity(ok), "{ok}");
        }
        for bad in ["lots", "", "m", "1.2.3", "1Mb", "1e", "1 m", "Ki"] {
            assert!(!is_quantity(bad), "{bad}");
        }
    }
}
