//! End-to-end: the CRD, the operator (as a local process and as the in-cluster
//! Deployment), and real pods on a real node.
//!
//! Run with `make e2e` (the local cluster, images imported) or with `KUBECONFIG` naming
//! a cluster into which the images were loaded (see e2e/README.md).

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::time::Duration;

use edge_mpc_e2e::*;
use edge_mpc_operator::crd::{MpcController, MpcControllerStatus};
use edge_mpc_operator::desired::LABEL_REVISION;
use k8s_openapi::api::apps::v1::Deployment;
use k8s_openapi::api::coordination::v1::Lease;
use k8s_openapi::api::core::v1::{ConfigMap, Pod};
use kube::api::{Api, ApiResource, DeleteParams, DynamicObject, ListParams, Patch, PatchParams};
use kube::{Client, ResourceExt};

const READY_TIMEOUT: Duration = Duration::from_secs(180);
const GONE_TIMEOUT: Duration = Duration::from_secs(90);

async fn setup() -> anyhow::Result<Client> {
    let client = client().await?;
    install_crd(&client).await?;
    Ok(client)
}

fn container_env(pod: &Pod, name: &str) -> Option<(Option<String>, Option<String>)> {
    let c = &pod.spec.as_ref()?.containers[0];
    let e = c.env.as_ref()?.iter().find(|e| e.name == name)?;
    let field = e
        .value_from
        .as_ref()
        .and_then(|v| v.field_ref.as_ref())
        .map(|f| f.field_path.clone());
    Some((e.value.clone(), field))
}

fn host_port(pod: &Pod) -> Option<i32> {
    pod.spec.as_ref()?.containers[0].ports.as_ref()?.first()?.host_port
}

async fn pods_of(ns: &TestNamespace, mpc: &str) -> anyhow::Result<Vec<Pod>> {
    let lp = ListParams::default().labels(&format!("edgempc.io/mpccontroller={mpc}"));
    Ok(ns.api::<Pod>().list(&lp).await?.items)
}

/// Checks both pods of a Ready MpcController on the node, and that the ROS master
/// process really answers on the node's port.
async fn check_running(client: &Client, ns: &TestNamespace, mpc: &MpcController) -> anyhow::Result<()> {
    let name = mpc.name_any();
    let live = ns.api::<MpcController>().get(&name).await?;
    let uid = live.uid().unwrap_or_default();
    let pods = ns.api::<Pod>();
    let master = pods.get(&format!("{name}-rosmaster")).await?;
    let ctl = commanding_pod(ns, &name).await?.ok_or_else(|| {
        anyhow::anyhow!(
            "no MPC pod commands\n{}",
            serde_json::to_string(&live.status).unwrap_or_default()
        )
    })?;
    assert_eq!(
        ctl.name_any(),
        format!(
            "{name}-mpc-{}",
            live.status
                .as_ref()
                .and_then(|s| s.current_revision.clone())
                .unwrap_or_default()
        ),
        "the commanding pod is named by its revision"
    );
    for pod in [&master, &ctl] {
        let status = pod.status.as_ref().expect("pod status");
        assert_eq!(
            status.phase.as_deref(),
            Some("Running"),
            "{} not Running",
            pod.name_any()
        );
        assert_eq!(
            pod.spec.as_ref().and_then(|s| s.host_network),
            Some(true),
            "{} hostNetwork",
            pod.name_any()
        );
        // With host networking the pod's IP is its node's.
        assert_eq!(status.pod_ip, status.host_ip, "{}", pod.name_any());
        let owner = &pod.owner_references()[0];
        assert_eq!(
            (owner.kind.as_str(), owner.uid.as_str()),
            ("MpcController", uid.as_str())
        );
    }
    assert_eq!(host_port(&master), Some(i32::from(mpc.spec.ros_master.port)));
    let slot: u16 = ctl
        .labels()
        .get("edgempc.io/slot")
        .and_then(|s| s.parse().ok())
        .expect("a slot label");
    let ctl_port = mpc.spec.controller.metrics_port + slot;
    assert_eq!(host_port(&ctl), Some(i32::from(ctl_port)));
    let host_ip = master.status.as_ref().and_then(|s| s.host_ip.clone()).expect("host IP");
    let want_uri = format!("http://{host_ip}:{}", mpc.spec.ros_master.port);
    assert_eq!(
        container_env(&ctl, "ROS_MASTER_URI"),
        Some((Some(want_uri.clone()), None))
    );
    assert_eq!(
        container_env(&ctl, "ROS_IP"),
        Some((None, Some("status.hostIP".into())))
    );
    let status = live.status.as_ref().expect("status");
    assert_eq!(status.ros_master_uri.as_deref(), Some(want_uri.as_str()));
    assert_eq!(status.current_revision, status.update_revision);
    assert_eq!(status.observed_generation, live.metadata.generation);

    // The ROS master answers XML-RPC on the node's address.
    let node = node_ip(client).await?;
    if is_local_address(node) {
        let addr = SocketAddr::new(node, mpc.spec.ros_master.port);
        let reply = ros_master_system_state(addr).await?;
        assert!(
            reply.contains("current system state"),
            "unexpected getSystemState reply: {reply}"
        );
        // The controller's status endpoint answers on the node's address too.
        let (code, _) = http(SocketAddr::new(node, ctl_port), "GET", "/readyz", "text/plain", "").await?;
        assert_eq!(code, 200);
        // It is the one that commands.
        let (code, body) = http(SocketAddr::new(node, ctl_port), "GET", "/status", "text/plain", "").await?;
        assert_eq!(code, 200);
        let report: serde_json::Value = serde_json::from_str(&body)?;
        assert_eq!(report["role"], "active", "{body}");
    } else {
        eprintln!("node {node} is not an address of this machine: skipping the direct ROS master call");
    }
    Ok(())
}

async fn delete_and_wait_gone(ns: &TestNamespace, name: &str) -> anyhow::Result<()> {
    ns.api::<MpcController>()
        .delete(name, &DeleteParams::foreground())
        .await?;
    wait_for(
        GONE_TIMEOUT,
        || async {
            let pods = pods_of(ns, name).await?;
            let cms = ns
                .api::<ConfigMap>()
                .list(&ListParams::default().labels(&format!("edgempc.io/mpccontroller={name}")))
                .await?;
            Ok((pods.is_empty() && cms.items.is_empty()).then_some(()))
        },
        || async {
            format!(
                "the children of {name} to be garbage-collected\n{}",
                ns.describe().await
            )
        },
    )
    .await
}

#[tokio::test]
async fn an_invalid_mpccontroller_is_refused_with_what_to_fix() -> anyhow::Result<()> {
    let client = setup().await?;
    let ns = TestNamespace::new(&client, "invalid").await?;
    let ar = ApiResource::erase::<MpcController>(&());
    let api: Api<DynamicObject> = Api::namespaced_with(client.clone(), &ns.name, &ar);
    let text = std::fs::read_to_string(repo_root().join("examples/invalid.yaml"))?;
    let obj: DynamicObject = serde_yaml_ng::from_str(&text)?;
    let err = api
        .patch("invalid", &PatchParams::apply("edge-mpc-e2e"), &Patch::Apply(&obj))
        .await
        .expect_err("the API server accepted examples/invalid.yaml");
    let kube::Error::Api(resp) = err else {
        panic!("not an API error: {err}")
    };
    assert_eq!(resp.code, 422, "{resp:?}");
    for says in [
        "spec.mpc.horizon",
        "2000",
        "spec.mpc.rateHz",
        "spec.mpc.weights.state",
        "8 items",
        "thrust.min must be less than thrust.max",
        "slo.window must be a positive duration",
    ] {
        assert!(
            resp.message.contains(says),
            "the refusal does not mention {says:?}: {}",
            resp.message
        );
    }

    // Cross-field rules: an external master needs its URI; hover must be feasible.
    let mut no_uri: serde_json::Value = serde_json::json!({
        "apiVersion": "edgempc.io/v1alpha1", "kind": "MpcController",
        "metadata": {"name": "no-uri"},
        "spec": {"rosMaster": {"managed": false}},
    });
    let err = api
        .patch("no-uri", &PatchParams::apply("edge-mpc-e2e"), &Patch::Apply(&no_uri))
        .await
        .expect_err("accepted an external master without a URI");
    assert!(
        err.to_string()
            .contains("rosMaster.uri is required when rosMaster.managed is false"),
        "{err}"
    );
    no_uri["metadata"]["name"] = "no-hover".into();
    no_uri["spec"] = serde_json::json!({"mpc": {"constraints": {"thrust": {"min": 3, "max": 9}}}});
    let err = api
        .patch("no-hover", &PatchParams::apply("edge-mpc-e2e"), &Patch::Apply(&no_uri))
        .await
        .expect_err("accepted a thrust range without hover");
    assert!(err.to_string().contains("the UAV could not hover"), "{err}");
    // A standby's failover silence below two control periods (20 ms at 50 Hz is one).
    no_uri["metadata"]["name"] = "short-failover".into();
    no_uri["spec"] = serde_json::json!({"mpc": {"rateHz": 50}, "standby": {"enabled": true, "failoverAfter": "20ms"}});
    let err = api
        .patch(
            "short-failover",
            &PatchParams::apply("edge-mpc-e2e"),
            &Patch::Apply(&no_uri),
        )
        .await
        .expect_err("accepted a failover silence of one period");
    assert!(
        err.to_string()
            .contains("standby.failoverAfter must be at least two control periods"),
        "{err}"
    );
    no_uri["spec"]["standby"]["failoverAfter"] = "40ms".into();
    no_uri["metadata"]["name"] = "two-periods".into();
    api.patch(
        "two-periods",
        &PatchParams::apply("edge-mpc-e2e"),
        &Patch::Apply(&no_uri),
    )
    .await?;
    api.delete("two-periods", &Default::default()).await?;
    assert!(
        api.list(&ListParams::default()).await?.items.is_empty(),
        "nothing invalid was stored"
    );
    ns.delete().await
}

#[tokio::test]
async fn the_examples_run_as_hostnetwork_pods_and_are_garbage_collected() -> anyhow::Result<()> {
    let client = setup().await?;
    let ns = TestNamespace::new(&client, "examples").await?;
    let _operator = OperatorProcess::start(&ns.name, "examples")?;
    let mut mpcs = Vec::new();
    for name in ["circle", "spiral", "helix"] {
        let (master, metrics) = free_ports();
        let mpc = example(name, master, metrics)?;
        apply(&ns, &mpc).await?;
        mpcs.push(mpc);
    }
    for mpc in &mpcs {
        wait_condition(&ns, &mpc.name_any(), "Ready", "True", READY_TIMEOUT).await?;
        check_running(&client, &ns, mpc).await?;
    }
    let reasons: Vec<String> = ns.operator_events().await.into_iter().map(|(r, _)| r).collect();
    assert!(
        reasons.iter().filter(|r| *r == "Created").count() >= 6,
        "events: {reasons:?}"
    );
    for mpc in &mpcs {
        delete_and_wait_gone(&ns, &mpc.name_any()).await?;
    }
    ns.delete().await
}

#[tokio::test]
async fn reconciling_again_changes_nothing_and_puts_children_back() -> anyhow::Result<()> {
    let client = setup().await?;
    let ns = TestNamespace::new(&client, "repair").await?;
    let operator = OperatorProcess::start(&ns.name, "repair")?;
    let (master_port, metrics_port) = free_ports();
    let mpc = example("circle", master_port, metrics_port)?;
    let name = mpc.name_any();
    apply(&ns, &mpc).await?;
    wait_condition(&ns, &name, "Ready", "True", READY_TIMEOUT).await?;

    // Idempotent: a reconcile triggered by an unrelated change writes nothing.
    let versions = |pods: Vec<Pod>| -> BTreeMap<String, String> {
        pods.into_iter()
            .map(|p| (p.name_any(), p.resource_version().unwrap_or_default()))
            .collect()
    };
    let before = versions(pods_of(&ns, &name).await?);
    // The SLO analysis rewrites its own part (the last evaluation, the live latency and the
    // SLOsMet condition, whose verdict can move from NoData to failing while a fresh
    // controller warms up on a busy node) every slo.interval; everything else must stay as
    // it was.
    let settled = |s: Option<MpcControllerStatus>| {
        s.map(|mut s| {
            s.analysis = None;
            s.latency = None;
            s.conditions.retain(|c| c.type_ != "SLOsMet");
            s
        })
    };
    // The first evaluation comes right after the first pod took command: wait for it, so
    // that what is compared is the settled status.
    wait_for(
        Duration::from_secs(30),
        || async {
            let s = ns.api::<MpcController>().get_status(&name).await?.status;
            Ok(s.and_then(|s| s.analysis)
                .and_then(|a| a.started_at.zip(a.last_evaluation))
                .map(|_| ()))
        },
        || async { format!("the first evaluation\n{}", ns.describe().await) },
    )
    .await?;
    let status_before = settled(ns.api::<MpcController>().get_status(&name).await?.status);
    let before_count = reconcile_count(&operator).await;
    ns.api::<MpcController>()
        .patch(
            &name,
            &PatchParams::apply("e2e-annotator"),
            &Patch::Apply(serde_json::json!({
                "apiVersion": "edgempc.io/v1alpha1", "kind": "MpcController",
                "metadata": {"name": name, "annotations": {"e2e/poke": "1"}},
            })),
        )
        .await?;
    wait_for(
        Duration::from_secs(30),
        || async { Ok((reconcile_count(&operator).await > before_count).then_some(())) },
        || async { format!("a reconcile after the poke\n{}", operator.log_text()) },
    )
    .await?;
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(
        versions(pods_of(&ns, &name).await?),
        before,
        "a reconcile with nothing to do changed a pod"
    );
    assert_eq!(
        settled(ns.api::<MpcController>().get_status(&name).await?.status),
        status_before,
        "it rewrote the status"
    );

    // A child changed by hand is put back.
    let pods = ns.api::<Pod>();
    let mpc_pod = commanding_pod(&ns, &name).await?.expect("a commanding pod").name_any();
    pods.patch(
        &mpc_pod,
        &PatchParams::default(),
        &Patch::Merge(serde_json::json!({"metadata": {"labels": {"app.kubernetes.io/name": "tampered"}}})),
    )
    .await?;
    wait_for(
        Duration::from_secs(30),
        || async {
            let p = pods.get(&mpc_pod).await?;
            Ok((p.labels().get("app.kubernetes.io/name").map(String::as_str) == Some("edge-mpc")).then_some(()))
        },
        || async { format!("the tampered label to be put back\n{}", ns.describe().await) },
    )
    .await?;

    // A deleted child is recreated.
    let old_uid = pods.get(&format!("{name}-rosmaster")).await?.uid();
    pods.delete(&format!("{name}-rosmaster"), &DeleteParams::default())
        .await?;
    wait_for(
        READY_TIMEOUT,
        || async {
            let p = pods.get_opt(&format!("{name}-rosmaster")).await?;
            Ok(
                p.filter(|p| p.uid() != old_uid && edge_mpc_operator::status::is_ready(p))
                    .map(|_| ()),
            )
        },
        || async { format!("the ROS master pod to be recreated\n{}", ns.describe().await) },
    )
    .await?;
    wait_condition(&ns, &name, "Ready", "True", READY_TIMEOUT).await?;
    // The controller registers with the new master at its next check of the master
    // (every 500 ms); its pod's Ready condition can still be the one from before.
    let node = node_ip(&client).await?;
    if is_local_address(node) {
        let slot: u16 = commanding_pod(&ns, &name)
            .await?
            .and_then(|p| p.labels().get("edgempc.io/slot").and_then(|s| s.parse().ok()))
            .unwrap_or(0);
        let addr = SocketAddr::new(node, mpc.spec.controller.metrics_port + slot);
        wait_for(
            Duration::from_secs(30),
            || async { Ok((http(addr, "GET", "/readyz", "text/plain", "").await?.0 == 200).then_some(())) },
            || async { format!("the controller registered with the new master\n{}", ns.describe().await) },
        )
        .await?;
    }
    check_running(&client, &ns, &mpc).await?;

    // A configuration change flies the new revision in shadow and hands command to it.
    // No UAV flies here: nothing measures the links, so no data counts as a pass, and
    // the objectives a controller without a UAV fails (every step a hover) are off.
    let rev_before = ns
        .api::<MpcController>()
        .get(&name)
        .await?
        .status
        .and_then(|s| s.current_revision)
        .expect("revision");
    let mut longer = mpc.clone();
    longer.spec.mpc.horizon = 60;
    longer.spec.slo.no_data = edge_mpc_operator::crd::NoDataPolicy::Pass;
    longer.spec.slo.fallback_ratio = None;
    longer.spec.slo.tracking_error_p99 = None;
    longer.spec.slo.deadline_miss_ratio = None;
    longer.spec.rollout.preflight = Some(edge_mpc_config::Duration::from_secs(3));
    apply(&ns, &longer).await?;
    let replaced = wait_for(
        READY_TIMEOUT,
        || async {
            let m = ns.api::<MpcController>().get(&name).await?;
            let s = m.status.clone().unwrap_or_default();
            let ready = s.conditions.iter().any(|c| c.type_ == "Ready" && c.status == "True");
            Ok((ready
                && s.current_revision.as_deref() != Some(rev_before.as_str())
                && s.current_revision == s.update_revision)
                .then_some(s))
        },
        || async {
            format!(
                "the MPC pod to be replaced after the horizon change\n{}",
                ns.describe().await
            )
        },
    )
    .await?;
    let new_pod = commanding_pod(&ns, &name).await?.expect("a commanding pod");
    assert_eq!(new_pod.labels().get(LABEL_REVISION), replaced.current_revision.as_ref());
    assert_ne!(new_pod.name_any(), mpc_pod, "the new revision has its own pod");
    let cm_name = format!("{name}-mpc-{}", replaced.current_revision.clone().unwrap_or_default());
    let cm = ns.api::<ConfigMap>().get(&cm_name).await?;
    assert!(
        cm.data
            .unwrap_or_default()
            .get("controller.yaml")
            .is_some_and(|c| c.contains("horizon: 60"))
    );
    assert!(
        ns.operator_events()
            .await
            .iter()
            .any(|(r, n)| r == "HandedOver" && n.contains(&rev_before))
    );
    delete_and_wait_gone(&ns, &name).await?;
    ns.delete().await
}

async fn reconcile_count(op: &OperatorProcess) -> u64 {
    let text = op.metrics().await.unwrap_or_default();
    text.lines()
        .filter(|l| l.starts_with("edge_mpc_operator_reconciles_total"))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
        .sum()
}

#[tokio::test]
async fn only_the_leader_reconciles_and_a_standby_takes_over() -> anyhow::Result<()> {
    let client = setup().await?;
    let ns = TestNamespace::new(&client, "leader").await?;
    let leases: Api<Lease> = ns.api();
    let holder = || async {
        leases
            .get_opt("edge-mpc-operator")
            .await
            .ok()
            .flatten()
            .and_then(|l| l.spec?.holder_identity)
    };
    let mut first = OperatorProcess::start(&ns.name, "first")?;
    wait_for(
        Duration::from_secs(30),
        || async { Ok(holder().await.filter(|h| h == "first")) },
        || async { format!("first to hold the lease\n{}", first.log_text()) },
    )
    .await?;
    let mut second = OperatorProcess::start(&ns.name, "second")?;
    wait_for(
        Duration::from_secs(30),
        || async { Ok(second.metrics().await.ok()) },
        || async { format!("second to serve metrics\n{}", second.log_text()) },
    )
    .await?;

    let (master_port, metrics_port) = free_ports();
    let mpc = example("circle", master_port, metrics_port)?;
    apply(&ns, &mpc).await?;
    wait_condition(&ns, &mpc.name_any(), "Ready", "True", READY_TIMEOUT).await?;
    assert!(reconcile_count(&first).await > 0, "the leader did not reconcile");
    assert_eq!(reconcile_count(&second).await, 0, "the standby reconciled");
    assert!(second.metrics().await?.contains("edge_mpc_operator_leader 0"));
    assert_eq!(holder().await.as_deref(), Some("first"));

    // The leader stops cleanly and releases the lease; the standby takes over at once.
    assert!(
        first.terminate()?,
        "the leader did not exit cleanly on SIGTERM:\n{}",
        first.log_text()
    );
    wait_for(
        Duration::from_secs(30),
        || async { Ok(holder().await.filter(|h| h == "second")) },
        || async { format!("second to take the lease\n{}", second.log_text()) },
    )
    .await?;
    // ... and reconciles: a deleted child comes back.
    let pods = ns.api::<Pod>();
    let master = format!("{}-rosmaster", mpc.name_any());
    let old_uid = pods.get(&master).await?.uid();
    pods.delete(&master, &DeleteParams::default()).await?;
    wait_for(
        READY_TIMEOUT,
        || async {
            let p = pods.get_opt(&master).await?;
            Ok(
                p.filter(|p| p.uid() != old_uid && edge_mpc_operator::status::is_ready(p))
                    .map(|_| ()),
            )
        },
        || async {
            format!(
                "the new leader to recreate the ROS master pod\n{}\n{}",
                ns.describe().await,
                second.log_text()
            )
        },
    )
    .await?;
    wait_condition(&ns, &mpc.name_any(), "Ready", "True", READY_TIMEOUT).await?;
    assert!(reconcile_count(&second).await > 0, "the new leader did not reconcile");
    assert!(second.running());
    delete_and_wait_gone(&ns, &mpc.name_any()).await?;
    ns.delete().await
}

#[tokio::test]
async fn the_operator_deployment_from_the_manifests_reconciles() -> anyhow::Result<()> {
    let client = setup().await?;
    kubectl(&["apply", "-k", &repo_root().join("deploy").to_string_lossy()])?;
    let deployments: Api<Deployment> = Api::namespaced(client.clone(), "edge-mpc-system");
    wait_for(
        READY_TIMEOUT,
        || async {
            let d = deployments.get("edge-mpc-operator").await?;
            let available = d.status.as_ref().and_then(|s| s.available_replicas).unwrap_or(0);
            Ok((available >= 1).then_some(()))
        },
        || async {
            format!(
                "the operator Deployment to be available\n{}",
                kubectl(&["-n", "edge-mpc-system", "describe", "pods"]).unwrap_or_default()
            )
        },
    )
    .await?;

    let ns = TestNamespace::new(&client, "incluster").await?;
    let (master_port, metrics_port) = free_ports();
    let mpc = example("helix", master_port, metrics_port)?;
    apply(&ns, &mpc).await?;
    wait_condition(&ns, &mpc.name_any(), "Ready", "True", READY_TIMEOUT).await?;
    check_running(&client, &ns, &mpc).await?;
    delete_and_wait_gone(&ns, &mpc.name_any()).await?;
    ns.delete().await?;
    deployments
        .delete("edge-mpc-operator", &DeleteParams::default())
        .await?;
    Ok(())
}
