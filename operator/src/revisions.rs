//! The revision history of an `MpcController`: one `apps/v1` ControllerRevision per distinct
//! configuration of the MPC pod, as pure functions.
//!
//! A ControllerRevision holds everything the MPC pod of that revision needs (the
//! controller's config file and the pod spec), so the operator can put a revision back
//! without the spec that made it. Its `revision` number grows: the spec's revision gets a
//! number above every other one when it is first seen, and again when the spec returns
//! to an older configuration (as Deployments and StatefulSets number theirs).

use std::collections::BTreeMap;

use edge_mpc_config::ControllerConfig;
use k8s_openapi::api::apps::v1::ControllerRevision;
use k8s_openapi::api::core::v1::PodSpec;
use k8s_openapi::apimachinery::pkg::runtime::RawExtension;
use kube::ResourceExt;
use serde::{Deserialize, Serialize};

use crate::crd::MpcController;
use crate::desired::{self, LABEL_REVISION, Revision};

/// What a ControllerRevision's `data` holds.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(rename_all = "camelCase")]
pub struct RevisionData {
    /// The revision's hash (also its label).
    pub hash: String,
    /// The controller's config file.
    pub config: ControllerConfig,
    /// The MPC pod's spec, before the revision's ConfigMap is mounted.
    pub pod_spec: PodSpec,
    /// The parts of the MpcController's spec that made it, as they were: what an undo
    /// puts back (`kubectl mpc undo`). Absent in revisions recorded before it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spec: Option<RevisionSpec>,
}

/// The parts of the spec a revision is made of: the UAV, the MPC and the MPC pod. (The
/// SLOs, the rollout, the standby and the ROS master are not part of a revision, apart
/// from `slo.window`, which sizes the controller's status window.)
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(rename_all = "camelCase")]
pub struct RevisionSpec {
    pub uav: edge_mpc_config::UavSpec,
    pub mpc: edge_mpc_config::MpcParams,
    pub controller: crate::crd::ControllerPodSpec,
    /// `slo.window`, as a Go duration.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slo_window: Option<String>,
}

impl RevisionSpec {
    pub fn of(mpc: &MpcController) -> Self {
        Self {
            uav: mpc.spec.uav.clone(),
            mpc: mpc.spec.mpc.clone(),
            controller: mpc.spec.controller.clone(),
            slo_window: Some(mpc.spec.slo.window.to_string()),
        }
    }
}

/// What a ControllerRevision holds, read back.
pub fn data_of(cr: &ControllerRevision) -> Result<RevisionData, String> {
    let raw = cr
        .data
        .as_ref()
        .ok_or_else(|| format!("ControllerRevision {} has no data", cr.name_any()))?;
    serde_json::from_value(raw.0.clone())
        .map_err(|e| format!("ControllerRevision {} holds no MPC revision: {e}", cr.name_any()))
}

/// Name of the ControllerRevision of one revision.
pub fn name(mpc: &MpcController, hash: &str) -> String {
    format!("{}-{hash}", mpc.name_any())
}

/// The ControllerRevision of `rev`, numbered `number`.
pub fn controller_revision(mpc: &MpcController, rev: &Revision, number: i64) -> ControllerRevision {
    let data = RevisionData {
        hash: rev.hash.clone(),
        config: rev.config.clone(),
        pod_spec: rev.pod_spec.clone(),
        spec: Some(RevisionSpec::of(mpc)),
    };
    let mut metadata = desired::metadata(mpc, name(mpc, &rev.hash), "mpc");
    metadata
        .labels
        .get_or_insert_with(BTreeMap::new)
        .insert(LABEL_REVISION.into(), rev.hash.clone());
    ControllerRevision {
        metadata,
        data: Some(RawExtension(serde_json::to_value(&data).unwrap_or_default())),
        revision: number,
    }
}

/// The revision a ControllerRevision holds, ready to be run again.
pub fn revision_of(cr: &ControllerRevision) -> Result<Revision, String> {
    let data = data_of(cr)?;
    let config_yaml = serde_yaml_ng::to_string(&data.config).unwrap_or_default();
    Ok(Revision {
        hash: data.hash,
        config: data.config,
        config_yaml,
        pod_spec: data.pod_spec,
    })
}

/// The hash a ControllerRevision stands for (its label).
pub fn hash_of(cr: &ControllerRevision) -> Option<&str> {
    cr.labels().get(LABEL_REVISION).map(String::as_str)
}

/// The number the ControllerRevision of `hash` should have when `hash` is the spec's
/// revision: unchanged when it already has the highest number, else one above the highest.
pub fn number_for(existing: &[ControllerRevision], hash: &str) -> i64 {
    let highest = existing.iter().map(|cr| cr.revision).max().unwrap_or(0);
    match existing.iter().find(|cr| hash_of(cr) == Some(hash)) {
        Some(cr) if cr.revision == highest => highest,
        _ => highest + 1,
    }
}

/// The ControllerRevisions to delete, oldest first: all but the `keep` hashes (current,
/// update, stable) and the `limit` newest of the others.
pub fn to_prune<'a>(existing: &'a [ControllerRevision], keep: &[&str], limit: u32) -> Vec<&'a ControllerRevision> {
    let mut old: Vec<&ControllerRevision> = existing
        .iter()
        .filter(|cr| hash_of(cr).is_some_and(|h| !keep.contains(&h)))
        .collect();
    old.sort_by_key(|cr| std::cmp::Reverse(cr.revision));
    let mut prune: Vec<&ControllerRevision> = old.into_iter().skip(limit as usize).collect();
    // Oldest first, so an interrupted prune has removed the oldest history.
    prune.reverse();
    prune
}
