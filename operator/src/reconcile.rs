//! The reconciler: applies the desired children with server-side apply and writes status.

use std::sync::Arc;
use std::time::{Duration, Instant};

use futures::StreamExt;
use k8s_openapi::api::core::v1::{ConfigMap, Pod};
use k8s_openapi::apimachinery::pkg::apis::meta::v1::Time;
use kube::api::{Api, DeleteParams, ListParams, Patch, PatchParams};
use kube::runtime::controller::{Action, Controller};
use kube::runtime::events::{Event, EventType, Recorder, Reporter};
use kube::runtime::watcher;
use kube::{Client, Resource, ResourceExt};
use serde_json::json;
use tracing::{info, warn};

use crate::crd::MpcController;
use crate::desired::{self, LABEL_CONTROLLER, LABEL_REVISION};
use crate::metrics::Metrics;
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
        let event = Event {
            type_,
            reason: reason.into(),
            note: Some(note),
            action: action.into(),
            secondary: None,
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

async fn reconcile_inner(mpc: &MpcController, ctx: &Context) -> Result<Action, Error> {
    let ns = mpc.namespace().ok_or(Error::NoNamespace)?;
    let pods: Api<Pod> = Api::namespaced(ctx.client.clone(), &ns);
    let config_maps: Api<ConfigMap> = Api::namespaced(ctx.client.clone(), &ns);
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

    // 2. The MPC pod of the revision the spec asks for, once the master is up.
    let mut controller = pods.get_opt(&desired::controller_pod_name(mpc)).await?;
    let mut update_revision = None;
    if let (Some(uri), true) = (&master_uri, master_ready) {
        let rev = desired::revision(mpc, uri);
        update_revision = Some(rev.hash.clone());
        let cm = desired::config_map(mpc, &rev);
        config_maps
            .patch(&cm.name_any(), &apply_params(), &Patch::Apply(&cm))
            .await?;
        let want = desired::controller_pod(mpc, &rev);
        controller = match controller {
            Some(live) if live.metadata.deletion_timestamp.is_some() => Some(live),
            Some(live) if desired::pod_revision(&live) != Some(rev.hash.as_str()) => {
                let from = desired::pod_revision(&live).unwrap_or("none").to_owned();
                pods.delete(&live.name_any(), &DeleteParams::default()).await?;
                ctx.event(
                    mpc,
                    EventType::Normal,
                    "Replacing",
                    "Replace",
                    format!("replacing MPC pod: revision {from} -> {}", rev.hash),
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
                ctx.event(
                    mpc,
                    EventType::Normal,
                    "Created",
                    "Create",
                    format!("created MPC pod {} at revision {}", want.name_any(), rev.hash),
                )
                .await;
                Some(created)
            }
        };
        prune_config_maps(mpc, &config_maps, &rev.hash).await?;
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
    };
    let previous = mpc.status.as_ref();
    let now = Time(jiff::Timestamp::now());
    let new_status = status::compute(mpc, &observed, previous, now);
    let degraded_before = previous
        .and_then(|s| status::find(&s.conditions, status::DEGRADED))
        .map(|c| c.status == "True");
    let degraded_now = status::find(&new_status.conditions, status::DEGRADED).filter(|c| c.status == "True");
    if let (Some(c), Some(false) | None) = (degraded_now, degraded_before) {
        ctx.event(mpc, EventType::Warning, &c.reason, "Observe", c.message.clone())
            .await;
    }
    if previous != Some(&new_status) {
        let api: Api<MpcController> = Api::namespaced(ctx.client.clone(), &ns);
        let patch = json!({
            "apiVersion": "edgempc.io/v1alpha1",
            "kind": "MpcController",
            "status": new_status,
        });
        api.patch_status(&mpc.name_any(), &apply_params(), &Patch::Apply(&patch))
            .await?;
    }

    // Pods and ConfigMaps are watched; the requeue is a safety net.
    let ready = status::find(&new_status.conditions, status::READY).is_some_and(|c| c.status == "True");
    Ok(Action::requeue(if ready {
        Duration::from_secs(300)
    } else {
        Duration::from_secs(5)
    }))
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
            ctx.event(
                mpc,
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
            ctx.event(
                mpc,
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
async fn prune_config_maps(mpc: &MpcController, api: &Api<ConfigMap>, keep: &str) -> Result<(), Error> {
    let selector = format!("{LABEL_CONTROLLER}={},{LABEL_REVISION}!={keep}", mpc.name_any());
    for cm in api.list(&ListParams::default().labels(&selector)).await? {
        if owned_by(&cm, mpc) {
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
