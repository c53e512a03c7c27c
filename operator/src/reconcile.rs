//! The reconciler: applies the desired children with server-side apply and writes status.

use std::sync::Arc;
use std::time::{Duration, Instant};

use futures::{FutureExt, StreamExt};
use k8s_openapi::api::apps::v1::ControllerRevision;
use k8s_openapi::api::core::v1::{ConfigMap, Namespace, Node, ObjectReference, Pod};
use k8s_openapi::apimachinery::pkg::apis::meta::v1::Time;
use kube::api::{Api, DeleteParams, ListParams, Patch, PatchParams};
use kube::runtime::controller::{Action, Controller};
use kube::runtime::events::{Event, EventType, Recorder, Reporter};
use kube::runtime::reflector::{self, ObjectRef, Store};
use kube::runtime::{Predicate, PredicateConfig, WatchStreamExt, predicates, watcher};
use kube::{Client, Resource, ResourceExt};
use serde_json::json;
use tracing::{debug, info, warn};

use crate::crd::{MpcController, MpcControllerStatus};
use crate::desired::{self, LABEL_COMPONENT, LABEL_CONTROLLER, LABEL_REVISION};
use crate::freshness::{Expectations, Kind, Written};
use crate::metrics::Metrics;
use crate::probe::{self, StatusProbe};
use crate::revisions;
use crate::rollout::{self, RolloutState};
use crate::status::{self, Observed};
use crate::{manual, plan, pods, slo};
use edge_mpc_api::handover::TakeoverRequest;
use edge_mpc_api::standby::{ArmRequest, DEFAULT_HOLD_MS, HoldRequest};
use std::collections::BTreeMap;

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
    /// Who may get a host-network pod: the namespaces served, the images allowed.
    pub policy: crate::policy::Policy,
    /// Watch caches of what a reconcile reads and may read a moment late: set once every
    /// one has listed; until then (and in tests) reconciles ask the API server.
    pub caches: Arc<std::sync::OnceLock<Caches>>,
    /// This operator's writes the caches have not shown yet: until they do, what they
    /// touched is read fresh.
    pub expectations: Arc<Expectations>,
}

/// Reflector stores, filled by their own watches. A namespace's labels (a refusal is
/// confirmed by a fresh read), the nodes' readiness and the ConfigMaps to prune (one
/// already gone is skipped) are read from them as they are. The MpcController, its pods
/// and its ControllerRevisions are read from them only when they show this operator's own
/// last writes (see [`crate::freshness`]); otherwise fresh: the plan must never act on a
/// view older than what it did itself.
#[derive(Clone)]
pub struct Caches {
    pub namespaces: Store<Namespace>,
    pub nodes: Store<Node>,
    pub config_maps: Store<ConfigMap>,
    pub mpc_controllers: Store<MpcController>,
    pub pods: Store<Pod>,
    pub revisions: Store<ControllerRevision>,
}

impl std::fmt::Debug for Caches {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Caches")
            .field("namespaces", &self.namespaces.state().len())
            .field("nodes", &self.nodes.state().len())
            .field("config_maps", &self.config_maps.state().len())
            .field("mpc_controllers", &self.mpc_controllers.state().len())
            .field("pods", &self.pods.state().len())
            .field("revisions", &self.revisions.state().len())
            .finish()
    }
}

/// A store of `api`'s objects kept by a watch in its own task, and that task.
fn cache<K>(api: Api<K>, config: watcher::Config) -> (Store<K>, tokio::task::JoinHandle<()>)
where
    K: Resource<DynamicType = ()> + Clone + serde::de::DeserializeOwned + std::fmt::Debug + Send + Sync + 'static,
{
    let (reader, writer) = reflector::store();
    let stream = reflector::reflector(writer, watcher(api, config)).default_backoff();
    let task = tokio::spawn(async move {
        stream
            .for_each(|event| async move {
                if let Err(e) = event {
                    debug!(error = %e, "a cache's watch failed; it starts again");
                }
            })
            .await;
    });
    (reader, task)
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
            policy: crate::policy::Policy::default(),
            caches: Arc::default(),
            expectations: Arc::default(),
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

/// What the API server said when it refused an object for its content (invalid, too
/// long, forbidden): said in the status, instead of a reconcile failing over and over
/// with nothing in the status. `None` for errors that may pass on a retry.
fn refusal(e: &kube::Error) -> Option<String> {
    match e {
        kube::Error::Api(s) if (400..500).contains(&s.code) && ![404, 409, 429].contains(&s.code) => {
            Some(s.message.clone())
        }
        // A request body the API server cannot even convert (a quantity it cannot parse,
        // say) comes back as a 500, every time.
        kube::Error::Api(s) if s.code == 500 && s.message.starts_with("failed to convert new object") => {
            Some(s.message.clone())
        }
        _ => None,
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
    let Some(mpc) = current_mpc(cached, ctx, &api).await? else {
        ctx.expectations.forget(&ns, &cached.name_any());
        return Ok(Action::await_change());
    };
    if mpc.metadata.deletion_timestamp.is_some() {
        return Ok(Action::await_change());
    }
    let mpc = &mpc;
    // A spec that got past an older or missing CRD: said, and nothing is made of it (the
    // pods that run stay as they are).
    let judge = |labels: &BTreeMap<String, String>| {
        crate::validation::validate(mpc)
            .map_err(|e| crate::policy::Refusal {
                reason: "InvalidSpec",
                message: format!("the spec is invalid: {e}; the operator makes nothing of it until it is fixed"),
            })
            .and_then(|()| crate::policy::namespace_served(&ctx.policy, labels))
            .and_then(|()| crate::policy::check(&ctx.policy, mpc))
    };
    let fresh_labels = || async {
        let namespace = Api::<Namespace>::all(ctx.client.clone()).get_opt(&ns).await?;
        Ok::<_, Error>(
            namespace
                .map(|n| n.metadata.labels.unwrap_or_default())
                .unwrap_or_default(),
        )
    };
    // The namespace's labels from the cache; a refusal is confirmed by a fresh read (a
    // namespace opted in a moment ago may not be in the cache yet).
    let cached_labels = ctx
        .caches
        .get()
        .and_then(|c| c.namespaces.get(&ObjectRef::new(&ns)))
        .map(|n| n.metadata.labels.clone().unwrap_or_default());
    let refused = match cached_labels {
        Some(labels) => match judge(&labels) {
            Ok(()) => Ok(()),
            Err(_) => judge(&fresh_labels().await?),
        },
        None => judge(&fresh_labels().await?),
    };
    if let Err(refusal) = refused {
        warn!(mpccontroller = %mpc.name_any(), reason = refusal.reason, message = %refusal.message, "refused");
        let observed = Observed {
            refused: Some(refusal),
            ..Observed::default()
        };
        write_status(mpc, ctx, &api, &observed).await?;
        // A namespace labelled later is seen by the namespace watch.
        return Ok(Action::await_change());
    }
    let pods: Api<Pod> = Api::namespaced(ctx.client.clone(), &ns);
    let config_maps: Api<ConfigMap> = Api::namespaced(ctx.client.clone(), &ns);
    let history_api: Api<ControllerRevision> = Api::namespaced(ctx.client.clone(), &ns);
    let mut observed_error = None;
    // Hands off (`kubectl mpc pause`): no pod is created, deleted or replaced.
    let paused = manual::paused(mpc.annotations());
    let mut withheld = Vec::new();
    let children = read_pods(mpc, ctx, &pods).await?;
    let shared = mpc.spec.ros_master.managed && mpc.spec.ros_master.shared;
    let master_name = desired::rosmaster_pod_name(mpc);
    let live_master = if shared {
        read_pod(ctx, &pods, &ns, &master_name).await?
    } else {
        children
            .iter()
            .find(|p| p.metadata.name.as_deref() == Some(master_name.as_str()))
            .cloned()
    };
    // The masters this controller used and uses no more: its own when it shares one or
    // none, a shared one it left (deleted with its last sharer).
    let keep_master = desired::rosmaster_pod(mpc).map(|p| p.name_any());
    for left in masters_left(mpc, ctx, &pods, &children, keep_master.as_deref()).await? {
        let name = left.name_any();
        if paused {
            withheld.push(format!(
                "let go of ROS master pod {name}: spec.rosMaster no longer uses it"
            ));
        } else {
            leave_master(mpc, ctx, &pods, &left).await?;
        }
    }

    // 1. The ROS master, and from it the URI the controller must use.
    let master = match desired::rosmaster_pod(mpc) {
        Some(want) if paused => {
            let live = live_master;
            match &live {
                None => withheld.push(format!("create ROS master pod {}", want.name_any())),
                Some(l) if desired::pod_spec_hash(l) != desired::pod_spec_hash(&want) => {
                    withheld.push(format!("replace ROS master pod {}: its spec changed", want.name_any()));
                }
                Some(_) => {}
            }
            live
        }
        Some(want) => {
            let ensured = if shared {
                ensure_shared_master(mpc, ctx, &pods, live_master, want.clone()).await
            } else {
                ensure_rosmaster(mpc, ctx, &pods, live_master, want.clone())
                    .await
                    .map(|p| (Some(p), None))
            };
            match ensured {
                Ok((p, note)) => {
                    observed_error = note;
                    p
                }
                Err(Error::Kube(e)) if let Some(why) = refusal(&e) => {
                    let note = format!(
                        "the API server refused {}ROS master pod {}: {why}; fix spec.rosMaster or spec.controller (placement)",
                        if shared { "shared " } else { "" },
                        want.name_any()
                    );
                    ctx.event(mpc, EventType::Warning, "CreateRefused", "Create", note.clone())
                        .await;
                    observed_error = Some(note);
                    pods.get_opt(&want.name_any()).await?
                }
                Err(e) => return Err(e),
            }
        }
        None => None,
    };
    let master_ready = master.as_ref().is_none_or(status::is_ready);
    let master_ip = master.as_ref().and_then(|p| p.status.as_ref()?.host_ip.clone());
    let master_uri = desired::ros_master_uri(mpc, master_ip.as_deref());

    // 2. The revision the spec asks for, the MPC pods, what each says it does, the plan.
    let mut target_revision = None;
    let mut rollout_state = None;
    let mut latency = None;
    let mut commander_pod = None;
    let mut shadow_pod = None;
    let mut soon = false;
    let mut next_evaluation = None;
    let mut probing = false;
    let update = desired::revision(mpc);
    let update_revision = Some(update.hash.clone());
    let mut history = list_history(mpc, ctx, &history_api).await?;
    record_revision(mpc, ctx, &history_api, &mut history, &update).await?;
    let live_pods: Vec<Pod> = children
        .into_iter()
        .filter(|p| p.labels().get(LABEL_COMPONENT).map(String::as_str) == Some("mpc"))
        .collect();
    if let (Some(uri), true) = (&master_uri, master_ready) {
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
        let now = jiff::Timestamp::now();

        // Promote and abort, asked for by hand.
        let (by_hand_state, by_hand) = manual::apply(
            &state,
            &manual::Asked::from_annotations(mpc.annotations()),
            &update.hash,
            now,
        );
        state = by_hand_state;
        for effect in &by_hand {
            report_by_hand(mpc, ctx, effect).await;
        }

        // What every MPC pod says it does, and the evaluations due this pass.
        let (observed, readings) = observe_mpc_pods(mpc, ctx, &live_pods).await;
        let (evaluations, read_latency) = evaluate_due(mpc, ctx, &state, &observed, &readings, now);
        latency = read_latency;
        let evaluated = !evaluations.is_empty();

        let world = plan::World {
            update: &update.hash,
            retry,
            pods: &observed,
            evaluations: &evaluations,
            can_create: true,
            now,
            standby: &mpc.spec.standby,
            rate_hz: mpc.spec.mpc.rate_hz,
            paused,
        };
        let mut planned = plan::plan(&state, &world, slo_spec, &mpc.spec.rollout);
        // Record the decision before acting on it: an operator that stops between the
        // two finds it in the status (a takeover's term, a rollback) and carries on.
        withheld.extend(planned.withheld.iter().cloned());
        let decisive = planned.takeover.is_some()
            || !by_hand.is_empty()
            || planned
                .effects
                .iter()
                .any(|e| matches!(e, plan::Effect::Rollout(rollout::Effect::RolledBack(_))));
        if decisive {
            let (commander, shadow) = named_pods(&live_pods, &planned);
            let observed = Observed {
                master: master.as_ref(),
                controller: commander,
                shadow,
                master_uri: master_uri.clone(),
                update_revision: update_revision.clone(),
                error: None,
                target_revision: Some(planned.target.clone()),
                rollout: Some(planned.state.clone()),
                latency: latency.clone(),
                paused,
                withheld: withheld.clone(),
                refused: None,
            };
            write_status(mpc, ctx, &api, &observed).await?;
            if planned.takeover.is_some() {
                failpoint("handover-recorded");
            }
        }
        for effect in &planned.effects {
            report_effect(mpc, ctx, effect).await;
        }

        // New pods, each with its revision's ConfigMap.
        let mut keep_configs: Vec<String> = live_pods
            .iter()
            .filter_map(|p| desired::pod_revision(p).map(str::to_owned))
            .collect();
        let made = create_pods(mpc, ctx, &planned.create, &update, &history, uri).await?;
        repair_pods(mpc, ctx, &pods, &live_pods, &update, &history).await?;
        observed_error = observed_error.or(made.error);
        keep_configs.extend(made.revisions);

        // The takeover: the armed standbys are held first (the planned silence must not
        // look like a dead commander); the incoming controller yields the outgoing one
        // and answers after its first command.
        hold_standbys(mpc, ctx, &planned.standby).await;
        if planned.takeover.is_some() {
            hand_over(mpc, ctx, &mut planned).await;
            soon = true;
        }
        arm_standby(mpc, ctx, &planned.standby).await;

        delete_pods(mpc, ctx, &pods, &planned.delete).await?;

        // Nothing commands and the pod that should cannot run: say why (the scheduler's
        // or the kubelet's reason), not only that none commands yet.
        if planned.commander.is_none()
            && let Some(p) = observed.iter().find(|p| !p.terminating && p.failure.is_some())
        {
            observed_error = observed_error.or_else(|| {
                Some(format!(
                    "MPC pod {}: {}",
                    p.name,
                    p.failure.as_deref().unwrap_or_default()
                ))
            });
        }
        let (commander, shadow) = named_pods(&live_pods, &planned);
        commander_pod = commander.cloned();
        shadow_pod = shadow.cloned();
        target_revision = Some(planned.target.clone());
        let mut keep: Vec<&str> = vec![&update.hash, &planned.target];
        keep.extend(planned.state.stable.as_deref());
        keep.extend(live_pods.iter().filter_map(desired::pod_revision));
        keep.extend(planned.create.iter().map(|n| n.revision.as_str()));
        let keep_configs: Vec<&str> = keep_configs.iter().map(String::as_str).collect();
        prune_config_maps(mpc, ctx, &config_maps, &keep_configs).await?;
        for old in revisions::to_prune(&history, &keep, mpc.spec.rollout.revision_history_limit) {
            delete_child(mpc, ctx, Kind::ControllerRevision, &history_api, &old.name_any()).await?;
        }
        soon |= planned.soon;
        next_evaluation =
            plan::next_evaluation_in(&planned.state, slo_spec, jiff::Timestamp::now()).map(Duration::from_secs_f64);
        // An evaluation due with no pod to evaluate (none made, none ready) waits for one:
        // the pod watch brings the pass that can make it, not a timer every 50 ms.
        if !evaluated && !live_pods.iter().any(pods::is_ready) {
            next_evaluation = None;
        }
        // Nothing is evaluated yet and a pod runs: its status endpoint is read again soon
        // (it may report ready before its pod does).
        probing = live_pods.iter().any(|p| {
            p.metadata.deletion_timestamp.is_none()
                && p.status.as_ref().and_then(|s| s.phase.as_deref()) == Some("Running")
        });
        rollout_state = Some(planned.state);
    } else if master_uri.is_none() && !mpc.spec.ros_master.managed {
        observed_error = Some("rosMaster.uri is not set".to_owned());
    }

    // What is in flight waits only on pods that do not run yet (unschedulable, pulling):
    // their watch brings the next pass, no 1 s poll.
    let on_pod_events = !probing
        && rollout_state
            .as_ref()
            .is_none_or(|s| s.preflight.is_none() && s.handover.is_none());

    // 3. Status.
    let observed = Observed {
        master: master.as_ref(),
        controller: commander_pod.as_ref(),
        shadow: shadow_pod.as_ref(),
        master_uri,
        update_revision,
        error: observed_error,
        target_revision,
        rollout: rollout_state,
        latency,
        paused,
        withheld,
        refused: None,
    };
    let new_status = write_status(mpc, ctx, &api, &observed).await?;

    // Pods and ConfigMaps are watched; the SLOs are evaluated on a timer.
    let ready = status::find(&new_status.conditions, status::READY).is_some_and(|c| c.status == "True");
    let fallback = if (soon && !on_pod_events) || (probing && next_evaluation.is_none()) {
        Duration::from_secs(1)
    } else if ready {
        Duration::from_secs(300)
    } else {
        Duration::from_secs(5)
    };
    let again = next_evaluation.map_or(fallback, |d| d.min(fallback));
    debug!(mpccontroller = %mpc.name_any(), again = ?again, "next pass");
    Ok(Action::requeue(again))
}

/// An Event for what was asked by hand, and what came of it.
async fn report_by_hand(mpc: &MpcController, ctx: &Context, effect: &manual::Effect) {
    let name = mpc.name_any();
    match effect {
        manual::Effect::Promoted(p) => {
            let note = match p {
                manual::Promotion::Preflight { revision } => format!(
                    "promoted by hand: the pre-flight of revision {revision} ends as passed; it takes command once it stands by"
                ),
                manual::Promotion::Analysis { revision } => {
                    ctx.metrics.promotions.inc();
                    format!("promoted by hand: revision {revision} is stable now")
                }
            };
            info!(mpccontroller = %name, %note, "promoted");
            ctx.event(mpc, EventType::Normal, "PromotedByHand", "Promote", note)
                .await;
        }
        manual::Effect::Aborted(a) => {
            // Two reasons: Events of one reason are aggregated and keep the first note.
            let reason = match a {
                manual::Abort::Preflight { .. } => "PreflightAbortedByHand",
                manual::Abort::Analysis { .. } => "RolloutAbortedByHand",
            };
            let note = match a {
                manual::Abort::Preflight { revision, commanding } => format!(
                    "aborted by hand: the pre-flight of revision {revision} is stopped; revision {} commands on",
                    commanding.as_deref().unwrap_or("none")
                ),
                manual::Abort::Analysis { revision, stable } => {
                    format!("aborted by hand: revision {revision} is rolled back to stable revision {stable}")
                }
            };
            info!(mpccontroller = %name, %note, "aborted");
            ctx.event(mpc, EventType::Normal, reason, "Abort", note).await;
        }
        manual::Effect::Refused { ask, reason } => {
            warn!(mpccontroller = %name, ask, %reason, "nothing to act on");
            let reason_word = if *ask == "promote" {
                "NothingToPromote"
            } else {
                "NothingToAbort"
            };
            ctx.event(
                mpc,
                EventType::Warning,
                reason_word,
                "Refuse",
                format!("{ask} asked for: {reason}"),
            )
            .await;
        }
    }
}

/// Each MPC pod as the plan sees it, with what its `/status` said (read from every
/// running pod that has a host IP), and the readings by pod name.
async fn observe_mpc_pods(
    mpc: &MpcController,
    ctx: &Context,
    live_pods: &[Pod],
) -> (Vec<plan::MpcPod>, BTreeMap<String, slo::Reading>) {
    let timeout = mpc.spec.slo.interval.std().min(Duration::from_secs(2));
    let mut observed = Vec::with_capacity(live_pods.len());
    let mut readings = BTreeMap::new();
    let lost = lost_nodes(ctx).await;
    for pod in live_pods {
        let (mut view, url) = pod_facts(mpc, pod);
        view.node_lost = view.node.as_ref().is_some_and(|n| lost.contains(n));
        if url.is_some() && pod.status.as_ref().and_then(|s| s.phase.as_deref()) == Some("Running") {
            let reading = ctx
                .probe
                .read(&format!("{}/status", url.as_deref().unwrap_or_default()), timeout)
                .await;
            if let slo::Reading::Report(r) = &reading {
                view.report = Some(plan::RoleReport {
                    role: r.role,
                    term: r.term,
                    revision: r.revision.clone(),
                    last_handover: r.last_handover.clone(),
                    standby: r.standby.clone(),
                    last_failover: r.last_failover.clone(),
                    state_arriving: r.uav_link.state_arriving,
                });
            }
            readings.insert(view.name.clone(), reading);
        }
        observed.push(view);
    }
    (observed, readings)
}

/// The nodes that are not Ready (unreachable, their kubelet silent): a pod on one is no
/// standby. Nodes that cannot be read count as Ready.
async fn lost_nodes(ctx: &Context) -> std::collections::BTreeSet<String> {
    if let Some(c) = ctx.caches.get() {
        return not_ready(c.nodes.state().iter().map(|n| n.as_ref()));
    }
    let nodes: Api<Node> = Api::all(ctx.client.clone());
    match nodes.list(&ListParams::default()).await {
        Ok(list) => not_ready(list.items.iter()),
        Err(e) => {
            debug!(error = %e, "cannot list nodes: every node counts as Ready");
            Default::default()
        }
    }
}

/// The names of the nodes whose Ready condition is not True.
fn not_ready<'a>(nodes: impl Iterator<Item = &'a Node>) -> std::collections::BTreeSet<String> {
    nodes
        .filter(|n| {
            !n.status
                .as_ref()
                .and_then(|s| s.conditions.as_ref())
                .is_some_and(|cs| cs.iter().any(|c| c.type_ == "Ready" && c.status == "True"))
        })
        .map(|n| n.name_any())
        .collect()
}

/// The evaluations due this pass (the commander's as commanding, a pre-flight shadow's
/// in shadow mode), by pod name, and the commander's latency summary for the status.
fn evaluate_due(
    mpc: &MpcController,
    ctx: &Context,
    state: &RolloutState,
    observed: &[plan::MpcPod],
    readings: &BTreeMap<String, slo::Reading>,
    now: jiff::Timestamp,
) -> (BTreeMap<String, slo::Evaluation>, Option<crate::crd::LatencySummary>) {
    let slo_spec = &mpc.spec.slo;
    let mut evaluations = BTreeMap::new();
    let mut latency = None;
    for (name, mode) in plan::evaluations_due(state, observed, slo_spec, now) {
        let Some(pod) = observed.iter().find(|p| p.name == name) else {
            continue;
        };
        let reading = match readings.get(&name) {
            _ if !pod.ready => slo::Reading::Unreachable(format!("MPC pod {name} is not ready")),
            Some(r) => r.clone(),
            None => slo::Reading::Unreachable(format!("MPC pod {name} has no status endpoint yet")),
        };
        let e = slo::evaluate_as(slo_spec, &reading, &pod.revision, mode);
        ctx.metrics.observe_evaluation(e.verdict.as_str());
        debug!(mpccontroller = %mpc.name_any(), pod = %name, ?mode, verdict = %e.verdict, measured = %e.message(), "SLO evaluation");
        if mode == slo::Mode::Commanding {
            latency = status::latency_summary(&reading, &pod.revision);
        }
        evaluations.insert(name, e);
    }
    (evaluations, latency)
}

/// Asks the plan's takeover and records its outcome in the plan.
async fn hand_over(mpc: &MpcController, ctx: &Context, planned: &mut plan::Plan) {
    let Some(order) = planned.takeover.clone() else {
        return;
    };
    let request = TakeoverRequest {
        term: order.term,
        from: order.from_url.clone(),
        from_revision: order.from_revision.clone(),
        silence_periods: 0,
    };
    info!(mpccontroller = %mpc.name_any(), to = %order.pod, from = ?order.from_pod, term = order.term, reason = order.reason, "asking for a takeover");
    let started = Instant::now();
    if failpoint_is("takeover-sent") {
        // The call goes out and the operator dies before it hears the answer.
        let probe = ctx.probe.clone();
        let (url, request) = (order.url.clone(), request.clone());
        tokio::spawn(async move { probe.takeover(&url, &request, TAKEOVER_TIMEOUT).await });
        tokio::time::sleep(Duration::from_millis(2)).await;
        failpoint("takeover-sent");
    }
    let result = ctx.probe.takeover(&order.url, &request, TAKEOVER_TIMEOUT).await;
    debug!(mpccontroller = %mpc.name_any(), elapsed = ?started.elapsed(), ?result, "takeover answered");
    let (state, effects) = plan::record_takeover(
        &planned.state,
        &order,
        result,
        &mpc.spec.rollout,
        jiff::Timestamp::now(),
    );
    planned.state = state;
    if planned.state.commanding.as_ref().is_some_and(|c| c.pod == order.pod) {
        planned.commander = Some(order.pod.clone());
        planned.shadow = order.from_pod.clone();
    }
    for effect in &effects {
        report_effect(mpc, ctx, effect).await;
    }
}

/// Deletes the MPC pods the plan lets go (each reports shadow or does not run).
async fn delete_pods(mpc: &MpcController, ctx: &Context, pods: &Api<Pod>, names: &[String]) -> Result<(), Error> {
    for name in names {
        info!(mpccontroller = %mpc.name_any(), pod = %name, "deleting an MPC pod in shadow");
        delete_child(mpc, ctx, Kind::Pod, pods, name).await?;
        ctx.event(
            mpc,
            EventType::Normal,
            "Deleted",
            "Delete",
            format!("deleted MPC pod {name}: it commands nothing and is not needed"),
        )
        .await;
    }
    Ok(())
}

/// What [`create_pods`] made.
struct Made {
    revisions: Vec<String>,
    error: Option<String>,
}

/// Creates the plan's new MPC pods, each with its revision's ConfigMap, in shadow.
async fn create_pods(
    mpc: &MpcController,
    ctx: &Context,
    new: &[plan::NewPod],
    update: &desired::Revision,
    history: &[ControllerRevision],
    master_uri: &str,
) -> Result<Made, Error> {
    let ns = mpc.namespace().ok_or(Error::NoNamespace)?;
    let pods: Api<Pod> = Api::namespaced(ctx.client.clone(), &ns);
    let config_maps: Api<ConfigMap> = Api::namespaced(ctx.client.clone(), &ns);
    let mut made = Made {
        revisions: Vec::new(),
        error: None,
    };
    for new in new {
        let Some(rev) = revision_for(update, history, &new.revision) else {
            made.error = Some(format!(
                "the ControllerRevision of revision {} cannot be read",
                new.revision
            ));
            continue;
        };
        let cm = desired::config_map(mpc, &rev);
        let place = desired::Placement {
            slot: new.slot,
            master_uri,
            standby: new.standby,
        };
        let want = desired::controller_pod(mpc, &rev, &place);
        let applied = match config_maps
            .patch(&cm.name_any(), &apply_params(), &Patch::Apply(&cm))
            .await
        {
            Ok(_) => pods
                .patch(&want.name_any(), &apply_params(), &Patch::Apply(&want))
                .await
                .inspect(|p| ctx.expectations.wrote_object(Kind::Pod, &mpc.name_any(), p)),
            Err(e) => Err(e),
        };
        let created = match applied {
            Ok(p) => p,
            Err(e) if let Some(why) = refusal(&e) => {
                let note = format!(
                    "the API server refused MPC pod {} of revision {}: {why}; fix spec.controller",
                    want.name_any(),
                    rev.hash
                );
                ctx.event(mpc, EventType::Warning, "CreateRefused", "Create", note.clone())
                    .await;
                made.error = Some(note);
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        made.revisions.push(rev.hash.clone());
        ctx.event_about(
            mpc,
            Some(created.object_ref(&())),
            EventType::Normal,
            "Created",
            "Create",
            format!(
                "created MPC pod {} at revision {} (slot {}, port {}), in shadow{}",
                want.name_any(),
                rev.hash,
                new.slot,
                desired::slot_port(mpc, new.slot),
                if new.standby { ", as the standby" } else { "" }
            ),
        )
        .await;
    }
    Ok(made)
}

/// Puts back what was changed by hand in the running MPC pods (labels, annotations): each
/// is applied again as it was made. Its environment is taken from the live pod (a pod's
/// containers cannot change; where the master was when it was made is the pod's own).
async fn repair_pods(
    mpc: &MpcController,
    ctx: &Context,
    pods: &Api<Pod>,
    live: &[Pod],
    update: &desired::Revision,
    history: &[ControllerRevision],
) -> Result<(), Error> {
    for pod in live.iter().filter(|p| p.metadata.deletion_timestamp.is_none()) {
        let (Some(hash), Some(slot)) = (desired::pod_revision(pod), desired::pod_slot(pod)) else {
            continue;
        };
        let Some(rev) = revision_for(update, history, hash) else {
            continue;
        };
        let live_env = pod
            .spec
            .as_ref()
            .and_then(|s| s.containers.first())
            .and_then(|c| c.env.clone());
        let master_uri = live_env
            .iter()
            .flatten()
            .find(|e| e.name == "ROS_MASTER_URI")
            .and_then(|e| e.value.clone())
            .unwrap_or_default();
        let mut want = desired::controller_pod(
            mpc,
            &rev,
            &desired::Placement {
                slot,
                master_uri: &master_uri,
                standby: desired::pod_is_standby(pod),
            },
        );
        if let Some(c) = want.spec.as_mut().and_then(|s| s.containers.first_mut()) {
            c.env = live_env;
        }
        let drifted = want
            .metadata
            .labels
            .iter()
            .flatten()
            .any(|(k, v)| pod.labels().get(k) != Some(v));
        if drifted {
            let applied = pods
                .patch(&want.name_any(), &apply_params(), &Patch::Apply(&want))
                .await?;
            ctx.expectations.wrote_object(Kind::Pod, &mpc.name_any(), &applied);
        }
    }
    Ok(())
}

/// `EDGE_MPC_OPERATOR_FAILPOINT`: the point of a handover at which the operator aborts
/// (like SIGKILL: no cleanup), for the crash-safety tests: `handover-recorded` (the
/// takeover's term is in the status, the call not made), `takeover-sent` (the call is
/// made, its answer never read).
fn failpoint_is(name: &str) -> bool {
    std::env::var("EDGE_MPC_OPERATOR_FAILPOINT").is_ok_and(|v| v == name)
}

fn failpoint(name: &str) {
    if failpoint_is(name) {
        warn!(failpoint = name, "failpoint: aborting");
        std::process::abort();
    }
}

/// How long the operator waits for a takeover's answer: the incoming controller's yield
/// call, its first command, and slack.
const TAKEOVER_TIMEOUT: Duration = Duration::from_secs(3);

/// The commanding and the shadow pod the plan names.
fn named_pods<'a>(live: &'a [Pod], planned: &plan::Plan) -> (Option<&'a Pod>, Option<&'a Pod>) {
    let find = |name: &Option<String>| {
        name.as_ref()
            .and_then(|n| live.iter().find(|p| p.metadata.name.as_ref() == Some(n)))
    };
    (find(&planned.commander), find(&planned.shadow))
}

/// What the plan needs of one MPC pod, and its base URL.
fn pod_facts(mpc: &MpcController, pod: &Pod) -> (plan::MpcPod, Option<String>) {
    let slot = desired::pod_slot(pod);
    let port = match slot {
        Some(s) => desired::slot_port(mpc, s),
        None => mpc.spec.controller.metrics_port,
    };
    let url = pod
        .status
        .as_ref()
        .and_then(|s| s.host_ip.as_deref())
        .map(|h| probe::base_url(h, port));
    let view = plan::MpcPod {
        name: pod.name_any(),
        revision: desired::pod_revision(pod).unwrap_or_default().to_owned(),
        slot,
        terminating: pod.metadata.deletion_timestamp.is_some(),
        ready: pods::is_ready(pod),
        ready_since: pods::ready_since(pod),
        failure: pods::failure(pod).or_else(|| crashed(pod)),
        report: None,
        url: url.clone(),
        node: pod.spec.as_ref().and_then(|s| s.node_name.clone()),
        node_lost: false,
    };
    (view, url)
}

/// A container that exited with an error and was restarted, between the waiting states
/// [`pods::failure`] names (a crash loop seen while its container runs again, or just
/// exited): what it last exited with. Without it a pre-flight that ends on
/// `rollout.progressDeadline` at such a moment would say only that the pod is not ready.
fn crashed(pod: &Pod) -> Option<String> {
    let containers = pod.status.as_ref()?.container_statuses.as_deref()?;
    containers.iter().find_map(|c| {
        let now = c.state.as_ref().and_then(|s| s.terminated.as_ref());
        let last = c.last_state.as_ref().and_then(|s| s.terminated.as_ref());
        let t = now.or(last).filter(|t| t.exit_code != 0)?;
        let msg = t.message.as_deref().unwrap_or("").trim();
        let msg = msg.lines().last().unwrap_or("");
        Some(format!(
            "the container keeps exiting ({} restarts; last exit code {}{})",
            c.restart_count,
            t.exit_code,
            if msg.is_empty() {
                String::new()
            } else {
                format!(": {msg}")
            }
        ))
    })
}

/// The MpcController as this pass must see it: the cached copy when it shows this
/// operator's last write of it (its status), else read fresh. `None`: it is gone.
async fn current_mpc(
    cached: &MpcController,
    ctx: &Context,
    api: &Api<MpcController>,
) -> Result<Option<MpcController>, Error> {
    let (ns, name) = (cached.namespace().unwrap_or_default(), cached.name_any());
    let version = cached.resource_version();
    if ctx.caches.get().is_some()
        && ctx
            .expectations
            .cache_shows(Kind::MpcController, &ns, &name, |_| version.clone())
    {
        ctx.metrics.observe_read("mpccontrollers", true);
        return Ok(Some(cached.clone()));
    }
    ctx.metrics.observe_read("mpccontrollers", false);
    Ok(api.get_opt(&name).await?)
}

/// The pods of an MpcController (its ROS master and its MPC pods): from the cache when it
/// shows every write of this controller's reconciles, else listed fresh.
async fn read_pods(mpc: &MpcController, ctx: &Context, api: &Api<Pod>) -> Result<Vec<Pod>, Error> {
    let (ns, name) = (mpc.namespace().unwrap_or_default(), mpc.name_any());
    if let Some(c) = ctx.caches.get()
        && ctx.expectations.cache_shows(Kind::Pod, &ns, &name, |pod| {
            c.pods
                .get(&ObjectRef::new(pod).within(&ns))
                .and_then(|p| p.resource_version())
        })
    {
        ctx.metrics.observe_read("pods", true);
        return Ok(from_cache(&c.pods, mpc));
    }
    ctx.metrics.observe_read("pods", false);
    list_owned(mpc, api, &format!("{LABEL_CONTROLLER}={name}")).await
}

/// The objects of `store` that `mpc` owns and that carry its label.
fn from_cache<K>(store: &Store<K>, mpc: &MpcController) -> Vec<K>
where
    K: Resource<DynamicType = ()> + Clone,
{
    let name = mpc.name_any();
    store
        .state()
        .iter()
        .filter(|o| {
            o.meta().namespace == mpc.namespace()
                && o.meta().labels.as_ref().and_then(|l| l.get(LABEL_CONTROLLER)) == Some(&name)
                && owned_by(o.as_ref(), mpc)
        })
        .map(|o| o.as_ref().clone())
        .collect()
}

/// Deletes a child of `mpc` (gone already counts) and remembers what the deletion left.
async fn delete_child<K>(mpc: &MpcController, ctx: &Context, kind: Kind, api: &Api<K>, name: &str) -> Result<(), Error>
where
    K: Resource + Clone + serde::de::DeserializeOwned + std::fmt::Debug,
{
    let ns = mpc.namespace().unwrap_or_default();
    let left = match api.delete(name, &DeleteParams::default()).await {
        // Deleting gracefully: the object stays, with its deletion timestamp, at a version.
        Ok(either::Either::Left(obj)) => obj.resource_version().map_or(Written::Gone, Written::At),
        Ok(either::Either::Right(_)) => Written::Gone,
        Err(kube::Error::Api(e)) if e.code == 404 => Written::Gone,
        Err(e) => return Err(e.into()),
    };
    ctx.expectations.wrote(kind, &ns, &mpc.name_any(), name, left);
    Ok(())
}

/// The objects `selector` finds that `mpc` owns.
async fn list_owned<K>(mpc: &MpcController, api: &Api<K>, selector: &str) -> Result<Vec<K>, Error>
where
    K: Resource + Clone + serde::de::DeserializeOwned + std::fmt::Debug,
{
    Ok(api
        .list(&ListParams::default().labels(selector))
        .await?
        .items
        .into_iter()
        .filter(|o| owned_by(o, mpc))
        .collect())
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
        let written = api
            .patch_status(&mpc.name_any(), &apply_params(), &Patch::Apply(&patch))
            .await?;
        ctx.expectations
            .wrote_object(Kind::MpcController, &mpc.name_any(), &written);
    }
    ctx.metrics.observe_status(mpc, &new_status);
    Ok(new_status)
}

/// Events, metrics and logs of what the plan did.
async fn report_effect(mpc: &MpcController, ctx: &Context, effect: &plan::Effect) {
    use plan::Effect;
    let name = mpc.name_any();
    match effect {
        Effect::Rollout(e) => report_rollout_effect(mpc, ctx, e).await,
        Effect::PreflightStarted { revision, reason } => {
            info!(mpccontroller = %name, %revision, %reason, "pre-flight started");
            ctx.event_about(
                mpc,
                revision_ref(mpc, revision),
                EventType::Normal,
                "PreflightStarted",
                "Preflight",
                format!("revision {revision} flies in shadow before it may take command ({reason})"),
            )
            .await;
        }
        Effect::PreflightPassed {
            revision,
            seconds,
            message,
        } => {
            ctx.metrics
                .preflights
                .get_or_create(&crate::metrics::ResultLabel {
                    result: "passed".into(),
                })
                .inc();
            info!(mpccontroller = %name, %revision, seconds, "pre-flight passed");
            ctx.event_about(
                mpc,
                revision_ref(mpc, revision),
                EventType::Normal,
                "PreflightPassed",
                "Preflight",
                format!(
                    "revision {revision} met its SLOs in shadow for {seconds:.0}s ({message}); handing command to it"
                ),
            )
            .await;
        }
        Effect::PreflightFailed { revision, message } => {
            ctx.metrics
                .preflights
                .get_or_create(&crate::metrics::ResultLabel {
                    result: "failed".into(),
                })
                .inc();
            warn!(mpccontroller = %name, %revision, %message, "pre-flight failed");
            ctx.event_about(
                mpc,
                revision_ref(mpc, revision),
                EventType::Warning,
                crate::names::PREFLIGHT_FAILED,
                "Preflight",
                format!("{message}; it never commanded, the commanding revision flies on"),
            )
            .await;
        }
        Effect::HandedOver(h) => {
            ctx.metrics
                .handovers
                .get_or_create(&crate::metrics::ReasonLabel {
                    reason: h.reason.clone(),
                })
                .inc();
            if let Some(gap) = h.gap_ms {
                ctx.metrics.handover_gap.observe(gap / 1e3);
            }
            let gap = h.gap_ms.map_or_else(|| "unknown".to_owned(), |g| format!("{g:.1}ms"));
            info!(mpccontroller = %name, from = ?h.from, to = %h.to, term = h.term, %gap, "handed over");
            ctx.event_about(
                mpc,
                revision_ref(mpc, &h.to),
                EventType::Normal,
                "HandedOver",
                "Handover",
                format!(
                    "command handed from revision {} to {} (term {}, {}, {}): gap between their commands {gap}",
                    h.from.as_deref().unwrap_or("none"),
                    h.to,
                    h.term,
                    h.reason,
                    h.how.as_deref().unwrap_or("yielded"),
                ),
            )
            .await;
        }
        Effect::HandoverRefused { to, error } => {
            ctx.metrics.handover_refusals.inc();
            warn!(mpccontroller = %name, %to, %error, "takeover refused; asked again");
            ctx.event_about(
                mpc,
                revision_ref(mpc, to),
                EventType::Warning,
                "HandoverRefused",
                "Handover",
                format!("revision {to} did not take command: {error}; the commanding controller flies on"),
            )
            .await;
        }
        Effect::CommanderChanged { from, to } => {
            info!(mpccontroller = %name, ?from, %to, "commanding controller observed");
        }
        Effect::Resumed { pod, term } => {
            ctx.metrics.resumes.inc();
            warn!(mpccontroller = %name, %pod, term, "the commanding controller restarted and took command back by itself");
            ctx.event(
                mpc,
                EventType::Warning,
                "Resumed",
                "Restart",
                format!(
                    "the container of the commanding pod {pod} restarted; nobody commanded meanwhile, so it took command back by itself (term {term})"
                ),
            )
            .await;
        }
        Effect::FailedOver(f) => {
            ctx.metrics.failovers.inc();
            if let Some(gap) = f.gap_ms {
                ctx.metrics.failover_gap.observe(gap / 1e3);
            }
            let gap = f.gap_ms.map_or_else(|| "unknown".to_owned(), |g| format!("{g:.1}ms"));
            warn!(mpccontroller = %name, from = ?f.from_pod, to = %f.to_pod, term = f.term, %gap, "failed over");
            ctx.event_about(
                mpc,
                revision_ref(mpc, &f.revision),
                EventType::Warning,
                "FailedOver",
                "Failover",
                format!(
                    "the commander {} fell silent; standby {} took command by itself (term {}) after {:.1}ms of silence: gap between their commands {gap}",
                    f.from_pod.as_deref().unwrap_or("unknown"),
                    f.to_pod,
                    f.term,
                    f.silence_ms
                ),
            )
            .await;
        }
    }
}

/// How long the operator waits for an answer of a standby call.
const STANDBY_CALL_TIMEOUT: Duration = Duration::from_secs(1);

/// Holds every armed standby before a planned handover (README, "Hot standby").
async fn hold_standbys(mpc: &MpcController, ctx: &Context, plan: &crate::standby::StandbyPlan) {
    for h in &plan.hold {
        let request = HoldRequest {
            term: h.term,
            for_ms: DEFAULT_HOLD_MS,
        };
        if let Err(e) = ctx.probe.hold(&h.call.url, &request, STANDBY_CALL_TIMEOUT).await {
            ctx.metrics.standby_calls_failed.inc();
            warn!(mpccontroller = %mpc.name_any(), pod = %h.call.pod, error = %e, "could not hold the standby");
        }
    }
}

/// Disarms the pods the plan says, and arms the standby.
async fn arm_standby(mpc: &MpcController, ctx: &Context, plan: &crate::standby::StandbyPlan) {
    let name = mpc.name_any();
    for d in &plan.disarm {
        match ctx.probe.disarm(&d.url, STANDBY_CALL_TIMEOUT).await {
            Ok(_) => info!(mpccontroller = %name, pod = %d.pod, "standby disarmed"),
            Err(e) => {
                ctx.metrics.standby_calls_failed.inc();
                warn!(mpccontroller = %name, pod = %d.pod, error = %e, "could not disarm");
            }
        }
    }
    let Some(a) = &plan.arm else { return };
    let request = ArmRequest {
        term: a.term,
        failover_after_ms: a.failover_after_ms,
        active_pod: Some(a.active_pod.clone()),
    };
    match ctx.probe.arm(&a.call.url, &request, STANDBY_CALL_TIMEOUT).await {
        Ok(_) => {
            info!(mpccontroller = %name, pod = %a.call.pod, term = a.term, failover_after_ms = a.failover_after_ms, "standby armed");
            ctx.event(
                mpc,
                EventType::Normal,
                "StandbyArmed",
                "Standby",
                format!(
                    "{} stands by for {} (term {}): it takes command after {:.0}ms without a command",
                    a.call.pod, a.active_pod, a.term, a.failover_after_ms
                ),
            )
            .await;
        }
        Err(e) => {
            ctx.metrics.standby_calls_failed.inc();
            warn!(mpccontroller = %name, pod = %a.call.pod, error = %e, "could not arm the standby");
        }
    }
}

/// Events, metrics and logs of what the rollout machine did.
async fn report_rollout_effect(mpc: &MpcController, ctx: &Context, effect: &rollout::Effect) {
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
                    "revision {} breached its SLOs ({}); command goes back to stable revision {}",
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

/// The ControllerRevisions of an MpcController: from the cache when it shows every write
/// of this controller's reconciles, else listed fresh.
async fn list_history(
    mpc: &MpcController,
    ctx: &Context,
    api: &Api<ControllerRevision>,
) -> Result<Vec<ControllerRevision>, Error> {
    let (ns, name) = (mpc.namespace().unwrap_or_default(), mpc.name_any());
    if let Some(c) = ctx.caches.get()
        && ctx
            .expectations
            .cache_shows(Kind::ControllerRevision, &ns, &name, |cr| {
                c.revisions
                    .get(&ObjectRef::new(cr).within(&ns))
                    .and_then(|r| r.resource_version())
            })
    {
        ctx.metrics.observe_read("controllerrevisions", true);
        return Ok(from_cache(&c.revisions, mpc));
    }
    ctx.metrics.observe_read("controllerrevisions", false);
    list_owned(mpc, api, &format!("{LABEL_CONTROLLER}={name}")).await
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
    ctx: &Context,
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
    ctx.expectations
        .wrote_object(Kind::ControllerRevision, &mpc.name_any(), &applied);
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

async fn ensure_rosmaster(
    mpc: &MpcController,
    ctx: &Context,
    pods: &Api<Pod>,
    live: Option<Pod>,
    want: Pod,
) -> Result<Pod, Error> {
    let name = want.name_any();
    let want_hash = desired::pod_spec_hash(&want).map(str::to_owned);
    let owner = mpc.name_any();
    match live {
        Some(live) if live.metadata.deletion_timestamp.is_some() => Ok(live),
        Some(live) if desired::pod_spec_hash(&live).map(str::to_owned) != want_hash => {
            delete_child(mpc, ctx, Kind::Pod, pods, &name).await?;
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
        Some(live) => {
            // Its placement is the one it was made with (see desired::rosmaster_pod).
            let mut want = want;
            if let (Some(w), Some(l)) = (want.spec.as_mut(), live.spec.as_ref()) {
                w.node_selector = l.node_selector.clone();
                w.tolerations = l.tolerations.clone();
            }
            // The same spec (hash), labels, annotations and owner: nothing to apply.
            if pods::carries(&live, &want) {
                return Ok(live);
            }
            let applied = pods.patch(&name, &apply_params(), &Patch::Apply(&want)).await?;
            ctx.expectations.wrote_object(Kind::Pod, &owner, &applied);
            Ok(applied)
        }
        None => {
            let created = pods.patch(&name, &apply_params(), &Patch::Apply(&want)).await?;
            ctx.expectations.wrote_object(Kind::Pod, &owner, &created);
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

/// One pod by name: from the cache when there is one (used for a shared ROS master, which
/// no one controller's writes can vouch for: a lagging view costs only an apply that
/// changes nothing), else read fresh.
async fn read_pod(ctx: &Context, pods: &Api<Pod>, ns: &str, name: &str) -> Result<Option<Pod>, Error> {
    match ctx.caches.get() {
        Some(c) => Ok(c.pods.get(&ObjectRef::new(name).within(ns)).map(|p| p.as_ref().clone())),
        None => Ok(pods.get_opt(name).await?),
    }
}

/// The ROS master pods `mpc` has a part in but no longer uses: its own dedicated one
/// (among `children`) and shared ones that list it as an owner.
async fn masters_left(
    mpc: &MpcController,
    ctx: &Context,
    pods: &Api<Pod>,
    children: &[Pod],
    keep: Option<&str>,
) -> Result<Vec<Pod>, Error> {
    let kept = |p: &Pod| keep.is_some_and(|k| p.metadata.name.as_deref() == Some(k));
    let mut left: Vec<Pod> = children
        .iter()
        .filter(|p| p.labels().get(LABEL_COMPONENT).map(String::as_str) == Some("rosmaster") && !kept(p))
        .cloned()
        .collect();
    let shared: Vec<Pod> = match ctx.caches.get() {
        Some(c) => c
            .pods
            .state()
            .iter()
            .filter(|p| p.namespace() == mpc.namespace() && p.labels().contains_key(desired::LABEL_SHARED_MASTER))
            .map(|p| p.as_ref().clone())
            .collect(),
        None => {
            pods.list(&ListParams::default().labels(desired::LABEL_SHARED_MASTER))
                .await?
                .items
        }
    };
    left.extend(shared.into_iter().filter(|p| owned_by(p, mpc) && !kept(p)));
    Ok(left)
}

/// Lets go of a ROS master pod: deletes it when `mpc` is its only owner, else takes back
/// `mpc`'s part of a shared one (its owner reference, with an empty apply by its field
/// manager) and leaves it to the others.
async fn leave_master(mpc: &MpcController, ctx: &Context, pods: &Api<Pod>, master: &Pod) -> Result<(), Error> {
    let name = master.name_any();
    let others = master
        .owner_references()
        .iter()
        .filter(|o| Some(&o.uid) != mpc.uid().as_ref())
        .count();
    if others == 0 {
        info!(mpccontroller = %mpc.name_any(), pod = %name, "deleting a ROS master pod it no longer uses");
        return delete_child(mpc, ctx, Kind::Pod, pods, &name).await;
    }
    info!(mpccontroller = %mpc.name_any(), pod = %name, others, "leaving a shared ROS master pod");
    let nothing = json!({"apiVersion": "v1", "kind": "Pod", "metadata": {"name": name}});
    match pods.patch(&name, &sharer_params(mpc), &Patch::Apply(&nothing)).await {
        Ok(_) => Ok(()),
        Err(kube::Error::Api(e)) if e.code == 404 => Ok(()),
        Err(e) => Err(e.into()),
    }
}

/// The field manager of one sharer of a shared ROS master: each owns its own owner
/// reference, all of them the spec they agree on. Never forced: a sharer asking for
/// another spec gets a conflict, not the master of the others restarted.
fn sharer_params(mpc: &MpcController) -> PatchParams {
    PatchParams::apply(&format!("{FIELD_MANAGER}/{}", mpc.name_any()))
}

/// Makes sure the shared ROS master `want` runs and lists `mpc` among its owners. A
/// master whose spec this controller no longer agrees with is replaced only when it is the
/// only sharer; otherwise it stays, and the second value says why.
async fn ensure_shared_master(
    mpc: &MpcController,
    ctx: &Context,
    pods: &Api<Pod>,
    live: Option<Pod>,
    mut want: Pod,
) -> Result<(Option<Pod>, Option<String>), Error> {
    let name = want.name_any();
    let owner = mpc.name_any();
    let port = mpc.spec.ros_master.port;
    let disagree = |why: String| {
        format!(
            "shared ROS master pod {name} runs another spec than this MpcController asks for ({why}); the MpcControllers sharing port {port} must agree on rosMaster.image, rosMaster.resources and the placement: change them together, or give this one another port"
        )
    };
    if let Some(live) = &live {
        if live.metadata.deletion_timestamp.is_some() {
            return Ok((Some(live.clone()), None));
        }
        if desired::pod_spec_hash(live) != desired::pod_spec_hash(&want) {
            let others = live
                .owner_references()
                .iter()
                .any(|o| Some(&o.uid) != mpc.uid().as_ref());
            if others {
                return Ok((Some(live.clone()), Some(disagree("its spec hash differs".into()))));
            }
            delete_child(mpc, ctx, Kind::Pod, pods, &name).await?;
            ctx.event_about(
                mpc,
                Some(live.object_ref(&())),
                EventType::Normal,
                "Replacing",
                "Replace",
                format!(
                    "replacing shared ROS master pod {name}: its spec changed and no other MpcController shares it"
                ),
            )
            .await;
            return Ok((Some(live.clone()), None));
        }
        // Its placement is the one it was made with.
        if let (Some(w), Some(l)) = (want.spec.as_mut(), live.spec.as_ref()) {
            w.node_selector = l.node_selector.clone();
            w.tolerations = l.tolerations.clone();
        }
        let listed = live
            .owner_references()
            .iter()
            .any(|o| Some(&o.uid) == mpc.uid().as_ref());
        let labelled = want.labels().iter().all(|(k, v)| live.labels().get(k) == Some(v));
        if listed && labelled {
            return Ok((Some(live.clone()), None));
        }
    }
    match pods.patch(&name, &sharer_params(mpc), &Patch::Apply(&want)).await {
        Ok(applied) => {
            ctx.expectations.wrote_object(Kind::Pod, &owner, &applied);
            if live.is_none() {
                ctx.event_about(
                    mpc,
                    Some(applied.object_ref(&())),
                    EventType::Normal,
                    "SharingMaster",
                    "Share",
                    format!("shares ROS master pod {name} (port {port})"),
                )
                .await;
            }
            Ok((Some(applied), None))
        }
        Err(kube::Error::Api(e)) if e.code == 409 => {
            let live = match live {
                Some(l) => Some(l),
                None => pods.get_opt(&name).await?,
            };
            let note = Some(disagree(e.message.clone()));
            Ok((live, note))
        }
        Err(e) => Err(e.into()),
    }
}

/// Deletes the ConfigMaps of revisions no pod runs any more.
/// The candidates come from the cache when there is one (a ConfigMap made a moment ago
/// and not in it yet waits for a later pass; one already deleted is skipped).
async fn prune_config_maps(
    mpc: &MpcController,
    ctx: &Context,
    api: &Api<ConfigMap>,
    keep: &[&str],
) -> Result<(), Error> {
    let name = mpc.name_any();
    let candidates: Vec<ConfigMap> = match ctx.caches.get() {
        Some(c) => c
            .config_maps
            .state()
            .iter()
            .filter(|cm| cm.namespace() == mpc.namespace() && cm.labels().get(LABEL_CONTROLLER) == Some(&name))
            .map(|cm| cm.as_ref().clone())
            .collect(),
        None => {
            let selector = format!("{LABEL_CONTROLLER}={name}");
            api.list(&ListParams::default().labels(&selector)).await?.items
        }
    };
    for cm in candidates {
        let revision = cm.labels().get(LABEL_REVISION).map(String::as_str);
        if owned_by(&cm, mpc) && revision.is_some_and(|r| !keep.contains(&r)) {
            match api.delete(&cm.name_any(), &DeleteParams::default()).await {
                Ok(_) => {}
                Err(kube::Error::Api(e)) if e.code == 404 => {}
                Err(e) => return Err(e.into()),
            }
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

/// Waits until `store` has listed its objects once.
async fn filled<K>(name: &'static str, store: &Store<K>) -> Result<(), reflector::store::WriterDropped>
where
    K: Resource + Clone + 'static,
    K::DynamicType: Eq + std::hash::Hash + Clone,
{
    let ready = store.wait_until_ready().await;
    debug!(cache = name, filled = ready.is_ok(), "a watch cache has listed");
    ready
}

/// Runs the controller until `shutdown` resolves.
///
/// An MpcController is reconciled when its spec, labels or annotations change (a spec
/// edit, `kubectl mpc promote`, pause), when one of its pods or ConfigMaps changes, when
/// its namespace does, and on the timer its last pass asked for (the next SLO evaluation,
/// or a check soon while something is in flight). A status write, this operator's own
/// every other second, is no reason to reconcile again.
pub async fn run(ctx: Arc<Context>, shutdown: impl std::future::Future<Output = ()> + Send + Sync + 'static) {
    let owned = watcher::Config::default().labels(desired::LABEL_CONTROLLER);
    let namespace_watch = match &ctx.namespace {
        Some(ns) => watcher::Config::default().fields(&format!("metadata.name={ns}")),
        None => watcher::Config::default(),
    };
    let (namespaces, ns_task) = cache(Api::<Namespace>::all(ctx.client.clone()), namespace_watch);
    let (nodes, nodes_task) = cache(Api::<Node>::all(ctx.client.clone()), watcher::Config::default());
    let (config_maps, cm_task) = cache(ctx.api::<ConfigMap>(), owned.clone());
    let (revisions, cr_task) = cache(ctx.api::<ControllerRevision>(), owned.clone());
    // The pods and MpcControllers are watched once: the watch that triggers reconciles
    // also fills the store a reconcile reads.
    let (pods, pod_writer) = reflector::store();
    let pod_stream = watcher(ctx.api::<Pod>(), owned.clone())
        .default_backoff()
        .reflect(pod_writer)
        .touched_objects();
    let (mpc_controllers, mpc_writer) = reflector::store();
    let changes = predicates::generation
        .combine(predicates::annotations)
        .combine(predicates::labels);
    let mpc_stream = watcher(ctx.api::<MpcController>(), watcher::Config::default())
        .default_backoff()
        .reflect(mpc_writer)
        .applied_objects()
        .predicate_filter(changes, PredicateConfig::default());
    let caches = Caches {
        namespaces,
        nodes,
        config_maps,
        mpc_controllers: mpc_controllers.clone(),
        pods,
        revisions,
    };
    let filling = {
        let ctx = ctx.clone();
        tokio::spawn(async move {
            let ready = futures::future::try_join_all([
                filled("namespaces", &caches.namespaces).boxed(),
                filled("nodes", &caches.nodes).boxed(),
                filled("configmaps", &caches.config_maps).boxed(),
                filled("controllerrevisions", &caches.revisions).boxed(),
                filled("pods", &caches.pods).boxed(),
                // Not the MpcController store: the controller waits on it before its first
                // pass (no pass runs on an unlisted one), and a store's readiness wakes
                // only the last task that waits on it; a second waiter here would leave
                // one of the two asleep.
            ])
            .await;
            match ready {
                Ok(_) => {
                    info!(
                        "watch caches filled: MpcControllers, pods, ControllerRevisions, ConfigMaps, namespaces and nodes are read from them"
                    );
                    let _ = ctx.caches.set(caches);
                }
                Err(e) => warn!(error = %e, "a watch cache was dropped before it filled"),
            }
        })
    };
    let controller = Controller::for_stream(mpc_stream, mpc_controllers);
    // A namespace labelled (or unlabelled) later: its MpcControllers are reconciled again.
    let store = controller.store();
    let namespaces = match &ctx.namespace {
        Some(ns) => watcher::Config::default().fields(&format!("metadata.name={ns}")),
        None => watcher::Config::default(),
    };
    controller
        .owns_stream(pod_stream)
        .owns(ctx.api::<ConfigMap>(), owned)
        .watches(
            Api::<Namespace>::all(ctx.client.clone()),
            namespaces,
            move |ns: Namespace| {
                let name = ns.name_any();
                store
                    .state()
                    .into_iter()
                    .filter(|m| m.namespace().as_deref() == Some(name.as_str()))
                    .map(|m| kube::runtime::reflector::ObjectRef::from_obj(&*m))
                    .collect::<Vec<_>>()
            },
        )
        .graceful_shutdown_on(shutdown)
        .run(reconcile, error_policy, ctx)
        .for_each(|result| async move {
            match result {
                Ok((obj, _)) => tracing::debug!(mpccontroller = %obj.name, "reconciled"),
                Err(e) => warn!(error = %e, "controller"),
            }
        })
        .await;
    for task in [ns_task, nodes_task, cm_task, cr_task, filling] {
        task.abort();
    }
    info!("controller stopped");
}
