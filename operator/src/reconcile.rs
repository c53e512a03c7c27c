//! The reconciler: applies the desired children with server-side apply and writes status.

use std::sync::Arc;
use std::time::{Duration, Instant};

use futures::StreamExt;
use k8s_openapi::api::apps::v1::ControllerRevision;
use k8s_openapi::api::core::v1::{ConfigMap, ObjectReference, Pod};
use k8s_openapi::apimachinery::pkg::apis::meta::v1::Time;
use kube::api::{Api, DeleteParams, ListParams, Patch, PatchParams};
use kube::runtime::controller::{Action, Controller};
use kube::runtime::events::{Event, EventType, Recorder, Reporter};
use kube::runtime::watcher;
use kube::{Client, Resource, ResourceExt};
use serde_json::json;
use tracing::{debug, info, warn};

use crate::crd::{MpcController, MpcControllerStatus};
use crate::desired::{self, LABEL_CONTROLLER, LABEL_REVISION};
use crate::metrics::Metrics;
use crate::probe::{self, StatusProbe};
use crate::revisions;
use crate::rollout::{self, RolloutState};
use crate::slo;
use crate::status::{self, Observed};

/// The one field manager of every write of this operator.
pub const FIELD_MANAGER: &str = "edge-mpc-operator";

/// Errors of one reconcile pass.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("Kubernetes API: {0}")]
    Kube(#[from] kube::Error),
    #[error("MpcController has no namespace")]
    NoNamespace,
}

impl Error {
    /// A short, bounded label for metrics.
    pub fn metric_label(&self) -> &'static str {
        match self {
            Self::Kube(kube::Error::Api(_)) => "api",
            Self::Kube(_) => "client",
            Self::NoNamespace => "no_namespace",
        }
    }
}

/// Everything a reconcile needs: the client, the event recorder and the metrics.
#[derive(Clone)]
pub struct Context {
    pub client: Client,
    pub recorder: Recorder,
    pub metrics: Arc<Metrics>,
    /// The one namespace to reconcile, or all.
    pub namespace: Option<String>,
    /// Reads the controllers' status endpoints.
    pub probe: StatusProbe,
}

impl std::fmt::Debug for Context {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Context").finish_non_exhaustive()
    }
}

impl Context {
    pub fn new(client: Client, metrics: Arc<Metrics>, instance: String, namespace: Option<String>) -> Self {
        let reporter = Reporter {
            controller: FIELD_MANAGER.into(),
            instance: Some(instance),
        };
        Self {
            recorder: Recorder::new(client.clone(), reporter),
            client,
            metrics,
            namespace,
            probe: StatusProbe::default(),
        }
    }

    fn api<K>(&self) -> Api<K>
    where
        K: Resource<Scope = kube::core::NamespaceResourceScope, DynamicType = ()>,
    {
        match &self.namespace {
            Some(ns) => Api::namespaced(self.client.clone(), ns),
            None => Api::all(self.client.clone()),
        }
    }

    async fn event(&self, mpc: &MpcController, type_: EventType, reason: &str, action: &str, note: String) {
        self.event_about(mpc, None, type_, reason, action, note).await;
    }

    /// An Event about `mpc` that names a related object (a pod, a ControllerRevision).
    /// Events are aggregated by type, reason, action and related object, not by note:
    /// the related object keeps the events about different revisions or pods apart.
    async fn event_about(
        &self,
        mpc: &MpcController,
        related: Option<ObjectReference>,
        type_: EventType,
        reason: &str,
        action: &str,
        note: String,
    ) {
        let event = Event {
            type_,
            reason: reason.into(),
            note: Some(note),
            action: action.into(),
            secondary: related,
        };
        if let Err(e) = self.recorder.publish(&event, &mpc.object_ref(&())).await {
            warn!(error = %e, "could not publish event");
        }
    }
}

fn apply_params() -> PatchParams {
    PatchParams::apply(FIELD_MANAGER).force()
}

/// One reconcile pass of one MpcController.
pub async fn reconcile(mpc: Arc<MpcController>, ctx: Arc<Context>) -> Result<Action, Error> {
    let started = Instant::now();
    let result = reconcile_inner(&mpc, &ctx).await;
    ctx.metrics
        .observe_reconcile(started.elapsed(), result.as_ref().err().map(Error::metric_label));
    if let Err(e) = &result {
        ctx.event(&mpc, EventType::Warning, "ReconcileFailed", "Reconcile", e.to_string())
            .await;
    }
    result
}

async fn reconcile_inner(cached: &MpcController, ctx: &Context) -> Result<Action, Error> {
    let ns = cached.namespace().ok_or(Error::NoNamespace)?;
    let api: Api<MpcController> = Api::namespaced(ctx.client.clone(), &ns);
    // The rollout state must never be read stale: the watch cache can lag behind this
    // operator's own last status write (a rollback just recorded, say).
    let Some(mpc) = api.get_opt(&cached.name_any()).await? else {
        return Ok(Action::await_change());
    };
    if mpc.metadata.deletion_timestamp.is_some() {
        return Ok(Action::await_change());
    }
    let mpc = &mpc;
    let pods: Api<Pod> = Api::namespaced(ctx.client.clone(), &ns);
    let config_maps: Api<ConfigMap> = Api::namespaced(ctx.client.clone(), &ns);
    let history_api: Api<ControllerRevision> = Api::namespaced(ctx.client.clone(), &ns);
    let mut observed_error = None;

    // 1. The ROS master, and from it the URI the controller must use.
    let master = match desired::rosmaster_pod(mpc) {
        Some(want) => Some(ensure_rosmaster(mpc, ctx, &pods, want).await?),
        None => {
            let name = desired::rosmaster_pod_name(mpc);
            if let Some(stale) = pods.get_opt(&name).await?
                && owned_by(&stale, mpc)
            {
                pods.delete(&name, &DeleteParams::default()).await?;
            }
            None
        }
    };
    let master_ready = master.as_ref().is_none_or(status::is_ready);
    let master_ip = master.as_ref().and_then(|p| p.status.as_ref()?.host_ip.clone());
    let master_uri = desired::ros_master_uri(mpc, master_ip.as_deref());

    // 2. The revision the spec asks for, the one to run, and its SLO analysis.
    let mut controller = pods.get_opt(&desired::controller_pod_name(mpc)).await?;
    let mut update_revision = None;
    let mut target_revision = None;
    let mut rollout_state = None;
    let mut latency = None;
    let mut next_evaluation = None;
    if let (Some(uri), true) = (&master_uri, master_ready) {
        let update = desired::revision(mpc, uri);
        update_revision = Some(update.hash.clone());
        let mut history = list_history(mpc, &history_api).await?;
        record_revision(mpc, &history_api, &mut history, &update).await?;

        let mut state = RolloutState::from_status(mpc.status.as_ref());
        if let Some(stable) = state.stable.clone()
            && revision_for(&update, &history, &stable).is_none()
        {
            ctx.event_about(
                mpc,
                revision_ref(mpc, &stable),
                EventType::Warning,
                "StableRevisionLost",
                "Rollout",
                format!("the ControllerRevision of stable revision {stable} is gone; there is nothing to roll back to"),
            )
            .await;
            state.stable = None;
        }
        let retry = mpc.annotations().get(status::RETRY_ANNOTATION).map(String::as_str);
        let slo_spec = &mpc.spec.slo;
        let target = rollout::target(&state, &update.hash, retry);
        let pod_view = rollout::pod_view(controller.as_ref());
        let now = jiff::Timestamp::now();
        let mut evaluation = None;
        if rollout::evaluable(&state, &target, &pod_view) {
            match rollout::evaluation_due(&state, &target, slo_spec, now) {
                Ok(()) => {
                    let port = revision_for(&update, &history, &target)
                        .map_or(update.config.runtime.metrics_port, |r| r.config.runtime.metrics_port);
                    let host = controller.as_ref().and_then(|p| p.status.as_ref()?.host_ip.clone());
                    let reading = match host {
                        _ if !pod_view.ready => slo::Reading::Unreachable("the MPC pod is not ready".into()),
                        Some(host) => {
                            let timeout = slo_spec.interval.std().min(Duration::from_secs(2));
                            ctx.probe.read(&probe::status_url(&host, port), timeout).await
                        }
                        None => slo::Reading::Unreachable("the MPC pod has no host IP".into()),
                    };
                    let e = slo::evaluate(slo_spec, &reading, &target);
                    ctx.metrics.observe_evaluation(e.verdict.as_str());
                    debug!(mpccontroller = %mpc.name_any(), revision = %target, verdict = %e.verdict, measured = %e.message(), "SLO evaluation");
                    latency = status::latency_summary(&reading, &target);
                    evaluation = Some(e);
                    next_evaluation = Some(slo_spec.interval.std());
                }
                Err(wait) => next_evaluation = Some(Duration::from_secs_f64(wait.max(0.05))),
            }
        }
        let inputs = rollout::Inputs {
            update: &update.hash,
            retry,
            pod: &pod_view,
            evaluation: evaluation.as_ref(),
            now,
        };
        let decision = rollout::step(&state, &inputs, slo_spec, &mpc.spec.rollout);
        let rolling_back = decision
            .effects
            .iter()
            .any(|e| matches!(e, rollout::Effect::RolledBack(_)));
        if rolling_back {
            // Record the decision before acting on it: an operator that stops between the
            // two finds the rollback in the status and completes it.
            let observed = Observed {
                master: master.as_ref(),
                controller: controller.as_ref(),
                master_uri: master_uri.clone(),
                update_revision: update_revision.clone(),
                error: None,
                target_revision: Some(decision.target.clone()),
                rollout: Some(decision.state.clone()),
                latency: latency.clone(),
            };
            write_status(mpc, ctx, &api, &observed).await?;
        }
        for effect in &decision.effects {
            report_effect(mpc, ctx, effect).await;
        }
        let target = decision.target.clone();
        let target_rev = revision_for(&update, &history, &target).unwrap_or_else(|| {
            observed_error = Some(format!("the ControllerRevision of revision {target} cannot be read"));
            update.clone()
        });
        target_revision = Some(target_rev.hash.clone());

        let cm = desired::config_map(mpc, &target_rev);
        config_maps
            .patch(&cm.name_any(), &apply_params(), &Patch::Apply(&cm))
            .await?;
        let want = desired::controller_pod(mpc, &target_rev);
        controller = match controller {
            Some(live) if live.metadata.deletion_timestamp.is_some() => Some(live),
            Some(live) if desired::pod_revision(&live) != Some(target_rev.hash.as_str()) => {
                let from = desired::pod_revision(&live).unwrap_or("none").to_owned();
                let params = if rolling_back || decision.state.failed.as_deref() == Some(from.as_str()) {
                    // The breaching pod is already commanding the UAV badly: no grace.
                    DeleteParams {
                        grace_period_seconds: Some(1),
                        ..DeleteParams::default()
                    }
                } else {
                    DeleteParams::default()
                };
                pods.delete(&live.name_any(), &params).await?;
                ctx.event_about(
                    mpc,
                    revision_ref(mpc, &target_rev.hash),
                    EventType::Normal,
                    "Replacing",
                    "Replace",
                    format!("replacing MPC pod: revision {from} -> {}", target_rev.hash),
                )
                .await;
                pods.get_opt(&live.name_any()).await?
            }
            Some(_) => Some(
                pods.patch(&want.name_any(), &apply_params(), &Patch::Apply(&want))
                    .await?,
            ),
            None => {
                let created = pods
                    .patch(&want.name_any(), &apply_params(), &Patch::Apply(&want))
                    .await?;
                ctx.event_about(
                    mpc,
                    Some(created.object_ref(&())),
                    EventType::Normal,
                    "Created",
                    "Create",
                    format!("created MPC pod {} at revision {}", want.name_any(), target_rev.hash),
                )
                .await;
                Some(created)
            }
        };
        let mut keep: Vec<&str> = vec![&update.hash, &target_rev.hash];
        keep.extend(decision.state.stable.as_deref());
        keep.extend(controller.as_ref().and_then(desired::pod_revision));
        prune_config_maps(mpc, &config_maps, &[&target_rev.hash]).await?;
        for old in revisions::to_prune(&history, &keep, mpc.spec.rollout.revision_history_limit) {
            history_api.delete(&old.name_any(), &DeleteParams::default()).await?;
        }
        rollout_state = Some(decision.state);
    } else if master_uri.is_none() && !mpc.spec.ros_master.managed {
        observed_error = Some("rosMaster.uri is not set".to_owned());
    }

    // 3. Status.
    let observed = Observed {
        master: master.as_ref(),
        controller: controller.as_ref(),
        master_uri,
        update_revision,
        error: observed_error,
        target_revision,
        rollout: rollout_state,
        latency,
    };
    let new_status = write_status(mpc, ctx, &api, &observed).await?;

    // Pods and ConfigMaps are watched; the SLOs are evaluated on a timer.
    let ready = status::find(&new_status.conditions, status::READY).is_some_and(|c| c.status == "True");
    let fallback = if ready {
        Duration::from_secs(300)
    } else {
        Duration::from_secs(5)
    };
    Ok(Action::requeue(next_evaluation.map_or(fallback, |d| d.min(fallback))))
}

/// Computes the status from what was observed, publishes a Degraded transition caused by a
/// failing pod, and writes the status when it changed.
async fn write_status(
    mpc: &MpcController,
    ctx: &Context,
    api: &Api<MpcController>,
    observed: &Observed<'_>,
) -> Result<MpcControllerStatus, Error> {
    let previous = mpc.status.as_ref();
    let now = Time(jiff::Timestamp::now());
    let new_status = status::compute(mpc, observed, previous, now);
    let degraded_before = previous
        .and_then(|s| status::find(&s.conditions, status::DEGRADED))
        .map(|c| c.status == "True");
    let degraded_now = status::find(&new_status.conditions, status::DEGRADED)
        .filter(|c| c.status == "True" && c.reason != rollout::LATENCY_SLO_BREACHED);
    if let (Some(c), Some(false) | None) = (degraded_now, degraded_before) {
        ctx.event(mpc, EventType::Warning, &c.reason, "Observe", c.message.clone())
            .await;
    }
    if previous != Some(&new_status) {
        let patch = json!({
            "apiVersion": "edgempc.io/v1alpha1",
            "kind": "MpcController",
            "status": new_status,
        });
        api.patch_status(&mpc.name_any(), &apply_params(), &Patch::Apply(&patch))
            .await?;
    }
    Ok(new_status)
}

/// Events, metrics and logs of what the rollout machine did.
async fn report_effect(mpc: &MpcController, ctx: &Context, effect: &rollout::Effect) {
    use rollout::Effect;
    let name = mpc.name_any();
    match effect {
        Effect::Retrying { revision } => {
            info!(mpccontroller = %name, %revision, "retrying a failed revision");
            ctx.event_about(
                mpc,
                revision_ref(mpc, revision),
                EventType::Normal,
                "Retrying",
                "Rollout",
                format!(
                    "running revision {revision} again, as the {} annotation asks",
                    status::RETRY_ANNOTATION
                ),
            )
            .await;
        }
        Effect::Promoted {
            revision,
            analysed_seconds,
        } => {
            ctx.metrics.promotions.inc();
            info!(mpccontroller = %name, %revision, "revision promoted to stable");
            ctx.event_about(
                mpc,
                revision_ref(mpc, revision),
                EventType::Normal,
                "Promoted",
                "Rollout",
                format!(
                    "revision {revision} met its latency SLOs for {analysed_seconds:.0}s and is now the stable revision"
                ),
            )
            .await;
        }
        Effect::RolledBack(record) => {
            ctx.metrics.rollbacks.inc();
            warn!(mpccontroller = %name, from = %record.from, to = %record.to, measured = %record.message, "SLO breach: rolling back");
            ctx.event_about(
                mpc,
                revision_ref(mpc, &record.from),
                EventType::Warning,
                "RolledBack",
                "Rollback",
                format!(
                    "revision {} breached its latency SLOs ({}); rolled back to stable revision {}",
                    record.from, record.message, record.to
                ),
            )
            .await;
        }
        Effect::Breached {
            revision,
            message,
            why_no_rollback,
        } => {
            ctx.metrics.slo_breaches.inc();
            warn!(mpccontroller = %name, %revision, measured = %message, "SLO breach without rollback");
            ctx.event_about(
                mpc,
                revision_ref(mpc, revision),
                EventType::Warning,
                rollout::LATENCY_SLO_BREACHED,
                "Observe",
                format!(
                    "revision {revision} breaches its latency SLOs ({message}); not rolled back: {why_no_rollback}"
                ),
            )
            .await;
        }
        Effect::Recovered { revision } => {
            info!(mpccontroller = %name, %revision, "SLOs met again");
            ctx.event_about(
                mpc,
                revision_ref(mpc, revision),
                EventType::Normal,
                "SLORecovered",
                "Observe",
                format!("revision {revision} meets its latency SLOs again"),
            )
            .await;
        }
        Effect::StableReady {
            revision,
            seconds_since_breach,
        } => {
            let after = match seconds_since_breach {
                Some(s) => {
                    ctx.metrics.rollback_recovery.observe(*s);
                    format!(" {s:.1}s after the breach began")
                }
                None => String::new(),
            };
            info!(mpccontroller = %name, %revision, recovery_seconds = ?seconds_since_breach, "stable revision ready after rollback");
            ctx.event_about(
                mpc,
                revision_ref(mpc, revision),
                EventType::Normal,
                "StableRestored",
                "Rollback",
                format!("the MPC pod of stable revision {revision} is ready{after}"),
            )
            .await;
        }
    }
}

/// A reference to the ControllerRevision of `hash`, for Events.
fn revision_ref(mpc: &MpcController, hash: &str) -> Option<ObjectReference> {
    Some(ObjectReference {
        api_version: Some("apps/v1".into()),
        kind: Some("ControllerRevision".into()),
        name: Some(revisions::name(mpc, hash)),
        namespace: mpc.namespace(),
        ..ObjectReference::default()
    })
}

/// The ControllerRevisions of an MpcController.
async fn list_history(mpc: &MpcController, api: &Api<ControllerRevision>) -> Result<Vec<ControllerRevision>, Error> {
    let selector = format!("{LABEL_CONTROLLER}={}", mpc.name_any());
    Ok(api
        .list(&ListParams::default().labels(&selector))
        .await?
        .items
        .into_iter()
        .filter(|cr| owned_by(cr, mpc))
        .collect())
}

/// The revision of `hash`: the spec's own, or the one its ControllerRevision holds.
fn revision_for(update: &desired::Revision, history: &[ControllerRevision], hash: &str) -> Option<desired::Revision> {
    if hash == update.hash {
        return Some(update.clone());
    }
    let cr = history.iter().find(|cr| revisions::hash_of(cr) == Some(hash))?;
    match revisions::revision_of(cr) {
        Ok(rev) => Some(rev),
        Err(e) => {
            warn!(error = %e, "unreadable ControllerRevision");
            None
        }
    }
}

/// Makes sure the spec's revision has a ControllerRevision with the highest number.
async fn record_revision(
    mpc: &MpcController,
    api: &Api<ControllerRevision>,
    history: &mut Vec<ControllerRevision>,
    rev: &desired::Revision,
) -> Result<(), Error> {
    let number = revisions::number_for(history, &rev.hash);
    let existing = history
        .iter()
        .position(|cr| revisions::hash_of(cr) == Some(rev.hash.as_str()));
    if existing.is_some_and(|i| history[i].revision == number) {
        return Ok(());
    }
    let cr = revisions::controller_revision(mpc, rev, number);
    let applied = api.patch(&cr.name_any(), &apply_params(), &Patch::Apply(&cr)).await?;
    match existing {
        Some(i) => history[i] = applied,
        None => history.push(applied),
    }
    Ok(())
}

fn owned_by<K: Resource>(child: &K, mpc: &MpcController) -> bool {
    let uid = mpc.uid();
    child
        .meta()
        .owner_references
        .as_ref()
        .is_some_and(|refs| refs.iter().any(|r| Some(&r.uid) == uid.as_ref()))
}

async fn ensure_rosmaster(mpc: &MpcController, ctx: &Context, pods: &Api<Pod>, want: Pod) -> Result<Pod, Error> {
    let name = want.name_any();
    let want_hash = desired::pod_spec_hash(&want).map(str::to_owned);
    match pods.get_opt(&name).await? {
        Some(live) if live.metadata.deletion_timestamp.is_some() => Ok(live),
        Some(live) if desired::pod_spec_hash(&live).map(str::to_owned) != want_hash => {
            pods.delete(&name, &DeleteParams::default()).await?;
            ctx.event_about(
                mpc,
                Some(live.object_ref(&())),
                EventType::Normal,
                "Replacing",
                "Replace",
                format!("replacing ROS master pod {name}: its spec changed"),
            )
            .await;
            Ok(live)
        }
        Some(_) => Ok(pods.patch(&name, &apply_params(), &Patch::Apply(&want)).await?),
        None => {
            let created = pods.patch(&name, &apply_params(), &Patch::Apply(&want)).await?;
            ctx.event_about(
                mpc,
                Some(created.object_ref(&())),
                EventType::Normal,
                "Created",
                "Create",
                format!("created ROS master pod {name}"),
            )
            .await;
            Ok(created)
        }
    }
}

/// Deletes the ConfigMaps of revisions no pod runs any more.
async fn prune_config_maps(mpc: &MpcController, api: &Api<ConfigMap>, keep: &[&str]) -> Result<(), Error> {
    let selector = format!("{LABEL_CONTROLLER}={}", mpc.name_any());
    for cm in api.list(&ListParams::default().labels(&selector)).await? {
        let revision = cm.labels().get(LABEL_REVISION).map(String::as_str);
        if owned_by(&cm, mpc) && revision.is_some_and(|r| !keep.contains(&r)) {
            api.delete(&cm.name_any(), &DeleteParams::default()).await?;
        }
    }
    Ok(())
}

/// What to do after a failed reconcile: count it and try again soon.
pub fn error_policy(mpc: Arc<MpcController>, error: &Error, ctx: Arc<Context>) -> Action {
    warn!(mpccontroller = %mpc.name_any(), error = %error, "reconcile failed");
    ctx.metrics.reconcile_failures.inc();
    Action::requeue(Duration::from_secs(5))
}

/// Runs the controller until `shutdown` resolves.
pub async fn run(ctx: Arc<Context>, shutdown: impl std::future::Future<Output = ()> + Send + Sync + 'static) {
    let owned = watcher::Config::default().labels(desired::LABEL_CONTROLLER);
    Controller::new(ctx.api::<MpcController>(), watcher::Config::default())
        .owns(ctx.api::<Pod>(), owned.clone())
        .owns(ctx.api::<ConfigMap>(), owned)
        .graceful_shutdown_on(shutdown)
        .run(reconcile, error_policy, ctx)
        .for_each(|result| async move {
            match result {
                Ok((obj, _)) => tracing::debug!(mpccontroller = %obj.name, "reconciled"),
                Err(e) => warn!(error = %e, "controller"),
            }
        })
        .await;
    info!("controller stopped");
}
