//! The revision history (`kubectl mpc history`) and what an undo puts back (`kubectl mpc
//! undo`), from the ControllerRevisions the operator keeps: pure.

use edge_mpc_operator::crd::{MpcController, MpcControllerStatus};
use edge_mpc_operator::revisions::{self, RevisionData, RevisionSpec};
use k8s_openapi::api::apps::v1::ControllerRevision;
use serde::Serialize;
use serde_json::Value;

/// One field that differs between two revisions.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Change {
    /// `mpc.horizon`, `mpc.weights.q[2]`, `controller.image`...
    pub path: String,
    /// Compact JSON, or `unset`.
    pub from: String,
    pub to: String,
}

fn show(v: Option<&Value>) -> String {
    match v {
        None | Some(Value::Null) => "unset".to_owned(),
        Some(Value::String(s)) => s.clone(),
        Some(v) => v.to_string(),
    }
}

fn join(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_owned()
    } else {
        format!("{prefix}.{key}")
    }
}

fn walk(path: &str, a: Option<&Value>, b: Option<&Value>, out: &mut Vec<Change>) {
    match (a, b) {
        (Some(Value::Object(x)), Some(Value::Object(y))) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                walk(&join(path, k), x.get(k), y.get(k), out);
            }
        }
        (Some(Value::Array(x)), Some(Value::Array(y))) if x.len() == y.len() => {
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                walk(&format!("{path}[{i}]"), Some(p), Some(q), out);
            }
        }
        (a, b) if a == b => {}
        (a, b) => out.push(Change {
            path: path.to_owned(),
            from: show(a),
            to: show(b),
        }),
    }
}

/// The fields that differ from `a` to `b`, leaves only, by path in order.
pub fn diff(a: &Value, b: &Value) -> Vec<Change> {
    let mut out = Vec::new();
    walk("", Some(a), Some(b), &mut out);
    out
}

/// What two revisions' records are compared by: the spec parts that made them when both
/// kept them, else the controller's config and the MPC pod's spec.
fn comparable(a: &RevisionData, b: &RevisionData) -> (Value, Value) {
    match (&a.spec, &b.spec) {
        (Some(x), Some(y)) => (
            serde_json::to_value(x).unwrap_or_default(),
            serde_json::to_value(y).unwrap_or_default(),
        ),
        _ => {
            let v = |d: &RevisionData| serde_json::json!({"config": d.config, "podSpec": d.pod_spec});
            (v(a), v(b))
        }
    }
}

/// One revision in the history.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct HistoryEntry {
    pub number: i64,
    pub hash: String,
    pub created: Option<String>,
    /// spec, commanding, shadow, stable, failed.
    pub marks: Vec<String>,
    /// The oldest revision kept.
    pub first: bool,
    /// What changed from the revision numbered just below it, when that one is kept.
    pub changes: Option<Vec<Change>>,
}

/// How a revision stands: the spec's, commanding, in shadow, stable, failed.
pub fn marks(hash: &str, status: &MpcControllerStatus, update: &str) -> Vec<String> {
    let is = |r: &Option<String>| r.as_deref() == Some(hash);
    let mut m = Vec::new();
    if hash == update {
        m.push("spec".to_owned());
    }
    if is(&status.current_revision) {
        m.push("commanding".to_owned());
    }
    if is(&status.shadow_revision) {
        m.push("shadow".to_owned());
    }
    if is(&status.stable_revision) {
        m.push("stable".to_owned());
    }
    if is(&status.failed_revision) {
        m.push("failed".to_owned());
    }
    m
}

/// The ControllerRevisions that hold an MPC revision, oldest first, with their data.
fn sorted(history: &[ControllerRevision]) -> Vec<(&ControllerRevision, Option<RevisionData>)> {
    let mut v: Vec<(&ControllerRevision, Option<RevisionData>)> = history
        .iter()
        .filter(|cr| revisions::hash_of(cr).is_some())
        .map(|cr| (cr, revisions::data_of(cr).ok()))
        .collect();
    v.sort_by_key(|(cr, _)| cr.revision);
    v
}

/// The history, oldest first. `update` is the spec's revision.
pub fn build(mpc: &MpcController, update: &str, history: &[ControllerRevision]) -> Vec<HistoryEntry> {
    let status = mpc.status.clone().unwrap_or_default();
    let list = sorted(history);
    list.iter()
        .enumerate()
        .map(|(i, (cr, data))| {
            let hash = revisions::hash_of(cr).unwrap_or_default().to_owned();
            let before = i.checked_sub(1).map(|j| &list[j]);
            let changes = match (before, data) {
                (Some((prev, Some(p))), Some(d)) if prev.revision == cr.revision - 1 => {
                    let (a, b) = comparable(p, d);
                    Some(diff(&a, &b))
                }
                _ => None,
            };
            HistoryEntry {
                number: cr.revision,
                hash: hash.clone(),
                created: cr
                    .metadata
                    .creation_timestamp
                    .as_ref()
                    .map(|t| t.0.strftime("%Y-%m-%dT%H:%M:%SZ").to_string()),
                marks: marks(&hash, &status, update),
                first: i == 0,
                changes,
            }
        })
        .collect()
}

/// The revision an undo goes back to: `to` by number, or the newest one before the
/// spec's revision (as `kubectl rollout undo` does), with the spec parts it holds.
pub fn undo_target(
    mpc: &MpcController,
    update: &str,
    history: &[ControllerRevision],
    to: Option<i64>,
) -> Result<(i64, String, RevisionSpec), String> {
    let list = sorted(history);
    let current = list
        .iter()
        .find(|(cr, _)| revisions::hash_of(cr) == Some(update))
        .map(|(cr, _)| cr.revision);
    let chosen = match to {
        Some(n) => list.iter().find(|(cr, _)| cr.revision == n).ok_or_else(|| {
            format!(
                "there is no revision {n}; `kubectl mpc history {}` lists them",
                mpc_name(mpc)
            )
        })?,
        None => list
            .iter()
            .rev()
            .find(|(cr, _)| revisions::hash_of(cr) != Some(update) && current.is_none_or(|c| cr.revision < c))
            .ok_or_else(|| "there is no revision before the spec's to go back to".to_owned())?,
    };
    let (cr, data) = chosen;
    let hash = revisions::hash_of(cr).unwrap_or_default().to_owned();
    if hash == update {
        return Err(format!(
            "revision {} ({hash}) is the one the spec asks for already",
            cr.revision
        ));
    }
    let spec = data.as_ref().and_then(|d| d.spec.clone()).ok_or_else(|| {
        format!(
            "revision {} ({hash}) was recorded before revisions kept the spec that made them: set the spec by hand (`kubectl mpc history` shows its configuration changes)",
            cr.revision
        )
    })?;
    Ok((cr.revision, hash, spec))
}

fn mpc_name(mpc: &MpcController) -> String {
    mpc.metadata.name.clone().unwrap_or_default()
}

/// The JSON patch that puts `spec` back: the UAV, the MPC and the MPC pod replaced whole,
/// `slo.window` set; guarded by the object's generation, so a spec changed meanwhile is
/// not overwritten. (Not by its resourceVersion: the operator's status writes move that
/// every few seconds while a controller flies, and the undo failed on one of them.)
pub fn undo_patch(mpc: &MpcController, spec: &RevisionSpec) -> Value {
    let mut ops = Vec::new();
    if let Some(generation) = mpc.metadata.generation {
        ops.push(serde_json::json!({"op": "test", "path": "/metadata/generation", "value": generation}));
    }
    ops.push(serde_json::json!({"op": "add", "path": "/spec/uav", "value": spec.uav}));
    ops.push(serde_json::json!({"op": "add", "path": "/spec/mpc", "value": spec.mpc}));
    ops.push(serde_json::json!({"op": "add", "path": "/spec/controller", "value": spec.controller}));
    if let Some(window) = spec.slo_window.as_deref().and_then(|w| w.parse().ok()) {
        // The SLOs as they are, with the window the revision was made with (the whole
        // object: `slo` may be absent from the stored spec).
        let mut slo = mpc.spec.slo.clone();
        slo.window = window;
        ops.push(serde_json::json!({"op": "add", "path": "/spec/slo", "value": slo}));
    }
    Value::Array(ops)
}
