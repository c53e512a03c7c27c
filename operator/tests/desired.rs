//! The desired children and status of an MpcController, without a cluster.

use std::collections::BTreeMap;
use std::path::Path;

use edge_mpc_config::{ControllerConfig, Duration};
use edge_mpc_operator::crd::{MpcController, MpcControllerSpec};
use edge_mpc_operator::desired::{self, CONFIG_KEY, LABEL_REVISION};
use edge_mpc_operator::status::{self, Observed};
use k8s_openapi::api::core::v1::{
    Container, ContainerStatus, Pod, PodCondition, PodStatus, ResourceRequirements, Toleration,
};
use k8s_openapi::apimachinery::pkg::api::resource::Quantity;
use k8s_openapi::apimachinery::pkg::apis::meta::v1::Time;

fn mk_mpc(spec: MpcControllerSpec) -> MpcController {
    let mut mpc = MpcController::new("hb", spec);
    mpc.metadata.namespace = Some("flight".into());
    mpc.metadata.uid = Some("0b4c9c1e-1111-2222-3333-444455556666".into());
    mpc.metadata.generation = Some(3);
    mpc
}

fn default_mpc() -> MpcController {
    mk_mpc(example_spec("circle"))
}

fn example_spec(name: &str) -> MpcControllerSpec {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../examples")
        .join(format!("{name}.yaml"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let obj: MpcController = serde_yaml_ng::from_str(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
    obj.spec
}

fn container(pod: &Pod) -> &Container {
    &pod.spec.as_ref().expect("pod spec").containers[0]
}

fn env_value(c: &Container, name: &str) -> Option<String> {
    c.env.as_ref()?.iter().find(|e| e.name == name)?.value.clone()
}

fn env_field(c: &Container, name: &str) -> Option<String> {
    let e = c.env.as_ref()?.iter().find(|e| e.name == name)?;
    Some(e.value_from.as_ref()?.field_ref.as_ref()?.field_path.clone())
}

const MASTER: &str = "http://10.0.0.5:11311";

fn place() -> desired::Placement<'static> {
    desired::Placement {
        slot: 0,
        master_uri: MASTER,
        standby: false,
    }
}

#[test]
fn rosmaster_pod_runs_rosmaster_core_on_the_host_network() {
    let mpc = default_mpc();
    let pod = desired::rosmaster_pod(&mpc).expect("managed master");
    let spec = pod.spec.as_ref().expect("spec");
    assert_eq!(spec.host_network, Some(true));
    assert_eq!(spec.dns_policy.as_deref(), Some("ClusterFirstWithHostNet"));
    let c = container(&pod);
    assert_eq!(
        c.command.as_deref(),
        Some(&["rosmaster".to_owned(), "--core".into(), "-p".into(), "11311".into()][..])
    );
    let port = &c.ports.as_ref().expect("ports")[0];
    assert_eq!((port.container_port, port.host_port), (11311, Some(11311)));
    assert_eq!(pod.metadata.name.as_deref(), Some("hb-rosmaster"));
    assert_eq!(pod.metadata.namespace.as_deref(), Some("flight"));
    assert_eq!(c.image_pull_policy.as_deref(), Some("IfNotPresent"));
    // A writable ROS home on an emptyDir, everything else read-only and unprivileged.
    let mount = &c.volume_mounts.as_ref().expect("mounts")[0];
    assert_eq!(mount.mount_path, "/ros-home");
    assert!(spec.volumes.as_ref().expect("volumes")[0].empty_dir.is_some());
    assert_eq!(env_value(c, "ROS_HOME").as_deref(), Some("/ros-home"));
    assert!(c.readiness_probe.as_ref().and_then(|p| p.tcp_socket.as_ref()).is_some());
}

#[test]
fn every_child_is_owned_by_its_mpccontroller() {
    let mpc = default_mpc();
    let rev = desired::revision(&mpc);
    let owners = [
        desired::rosmaster_pod(&mpc).expect("master").metadata.owner_references,
        desired::controller_pod(&mpc, &rev, &place()).metadata.owner_references,
        desired::config_map(&mpc, &rev).metadata.owner_references,
    ];
    for refs in owners {
        let refs = refs.expect("owner references");
        assert_eq!(refs.len(), 1);
        assert_eq!(refs[0].kind, "MpcController");
        assert_eq!(refs[0].api_version, "edgempc.io/v1alpha1");
        assert_eq!(refs[0].name, "hb");
        assert_eq!(refs[0].uid, "0b4c9c1e-1111-2222-3333-444455556666");
        assert_eq!(refs[0].controller, Some(true));
    }
}

#[test]
fn pods_run_unprivileged() {
    let mpc = default_mpc();
    let rev = desired::revision(&mpc);
    for pod in [
        desired::rosmaster_pod(&mpc).expect("master"),
        desired::controller_pod(&mpc, &rev, &place()),
    ] {
        let sc = container(&pod).security_context.clone().expect("security context");
        assert_eq!(sc.run_as_non_root, Some(true));
        assert_eq!(sc.read_only_root_filesystem, Some(true));
        assert_eq!(sc.allow_privilege_escalation, Some(false));
        assert_eq!(sc.capabilities.and_then(|c| c.drop), Some(vec!["ALL".to_owned()]));
        assert_eq!(
            pod.spec.as_ref().and_then(|s| s.automount_service_account_token),
            Some(false)
        );
    }
}

#[test]
fn external_master_means_no_master_pod() {
    let mut spec = example_spec("circle");
    spec.ros_master.managed = false;
    spec.ros_master.uri = Some("http://192.0.2.7:11311".into());
    let mpc = mk_mpc(spec);
    assert!(desired::rosmaster_pod(&mpc).is_none());
    assert_eq!(
        desired::ros_master_uri(&mpc, None).as_deref(),
        Some("http://192.0.2.7:11311")
    );
    assert_eq!(
        desired::ros_master_uri(&mpc, Some("10.1.1.1")).as_deref(),
        Some("http://192.0.2.7:11311")
    );
}

#[test]
fn managed_master_uri_comes_from_its_host_ip() {
    let mpc = default_mpc();
    assert_eq!(desired::ros_master_uri(&mpc, None), None);
    assert_eq!(desired::ros_master_uri(&mpc, Some("10.0.0.5")).as_deref(), Some(MASTER));
    assert_eq!(
        desired::ros_master_uri(&mpc, Some("fd00::5")).as_deref(),
        Some("http://[fd00::5]:11311")
    );
}

#[test]
fn controller_pod_talks_to_the_master_from_the_host_network() {
    let mpc = default_mpc();
    let rev = desired::revision(&mpc);
    let pod = desired::controller_pod(&mpc, &rev, &place());
    let spec = pod.spec.as_ref().expect("spec");
    assert_eq!(spec.host_network, Some(true));
    assert_eq!(spec.dns_policy.as_deref(), Some("ClusterFirstWithHostNet"));
    let c = container(&pod);
    assert_eq!(env_value(c, "ROS_MASTER_URI").as_deref(), Some(MASTER));
    assert_eq!(env_field(c, "ROS_IP").as_deref(), Some("status.hostIP"));
    assert_eq!(env_value(c, "EDGE_MPC_REVISION"), Some(rev.hash.clone()));
    let args: Vec<&str> = c.args.iter().flatten().map(String::as_str).collect();
    let node_name = format!("edge_mpc_controller_{}", rev.hash);
    assert_eq!(
        args,
        [
            "--config",
            "/etc/edge-mpc/controller.yaml",
            "--listen",
            "0.0.0.0:9100",
            "--node-name",
            node_name.as_str(),
            "--role",
            "shadow",
            "--command-record",
            "/run/edge-mpc/command.json"
        ],
        "every pod starts in shadow, with its own port and ROS name"
    );
    // The command record lives on a memory-backed emptyDir: it outlives the container.
    let run = pod
        .spec
        .as_ref()
        .and_then(|s| s.volumes.as_ref())
        .and_then(|v| v.iter().find(|v| v.name == "run"))
        .and_then(|v| v.empty_dir.clone())
        .expect("an emptyDir named run");
    assert_eq!(run.medium.as_deref(), Some("Memory"));
    let mounts = c.volume_mounts.clone().unwrap_or_default();
    assert!(
        mounts
            .iter()
            .any(|m| m.name == "run" && m.mount_path == "/run/edge-mpc"),
        "{mounts:?}"
    );
    assert_eq!(
        pod.metadata.name.as_deref(),
        Some(format!("hb-mpc-{}", rev.hash).as_str())
    );
    let port = &c.ports.as_ref().expect("ports")[0];
    assert_eq!((port.container_port, port.host_port), (9100, Some(9100)));
    let ready = c
        .readiness_probe
        .as_ref()
        .and_then(|p| p.http_get.as_ref())
        .expect("readiness");
    assert_eq!(ready.path.as_deref(), Some("/readyz"));
    let live = c
        .liveness_probe
        .as_ref()
        .and_then(|p| p.http_get.as_ref())
        .expect("liveness");
    assert_eq!(live.path.as_deref(), Some("/healthz"));
    let volume = &spec.volumes.as_ref().expect("volumes")[0];
    assert_eq!(
        volume.config_map.as_ref().map(|c| c.name.clone()),
        Some(format!("hb-mpc-{}", rev.hash))
    );
    assert_eq!(
        pod.metadata.labels.as_ref().and_then(|l| l.get(LABEL_REVISION)),
        Some(&rev.hash)
    );
}

#[test]
fn a_slot_gives_a_pod_its_port_and_probes() {
    let mpc = default_mpc();
    let rev = desired::revision(&mpc);
    let pod = desired::controller_pod(
        &mpc,
        &rev,
        &desired::Placement {
            slot: 2,
            master_uri: "http://10.0.0.6:11311",
            standby: false,
        },
    );
    let c = container(&pod);
    let port = &c.ports.as_ref().expect("ports")[0];
    assert_eq!((port.container_port, port.host_port), (9102, Some(9102)));
    let probe_port = |p: &Option<k8s_openapi::api::core::v1::Probe>| {
        p.as_ref().and_then(|p| p.http_get.as_ref()).map(|h| h.port.clone())
    };
    let want = Some(k8s_openapi::apimachinery::pkg::util::intstr::IntOrString::Int(9102));
    assert_eq!(probe_port(&c.readiness_probe), want);
    assert_eq!(probe_port(&c.liveness_probe), want);
    assert!(c.args.iter().flatten().any(|a| a == "0.0.0.0:9102"));
    assert_eq!(env_value(c, "ROS_MASTER_URI").as_deref(), Some("http://10.0.0.6:11311"));
    assert_eq!(
        pod.metadata
            .labels
            .as_ref()
            .and_then(|l| l.get(desired::LABEL_SLOT))
            .map(String::as_str),
        Some("2")
    );
    assert_eq!(desired::free_slot(&[0, 2]), Some(1));
    assert_eq!(desired::free_slot(&[0, 1, 2]), Some(3));
    assert_eq!(desired::free_slot(&[0, 1, 2, 3, 4, 5]), None);
    // A revision recorded with the master in its pod spec gets the master of now.
    let mut old = rev.clone();
    if let Some(c) = old.pod_spec.containers.first_mut() {
        c.env
            .get_or_insert_with(Vec::new)
            .push(k8s_openapi::api::core::v1::EnvVar {
                name: "ROS_MASTER_URI".into(),
                value: Some("http://10.9.9.9:11311".into()),
                value_from: None,
            });
    }
    let pod = desired::controller_pod(&mpc, &old, &place());
    let envs: Vec<_> = container(&pod)
        .env
        .iter()
        .flatten()
        .filter(|e| e.name == "ROS_MASTER_URI")
        .collect();
    assert_eq!(envs.len(), 1);
    assert_eq!(envs[0].value.as_deref(), Some(MASTER));
}

#[test]
fn a_standby_pod_is_named_for_its_slot_and_kept_off_its_revisions_node() {
    let mut mpc = default_mpc();
    mpc.spec.standby.enabled = true;
    let rev = desired::revision(&mpc);
    let place = desired::Placement {
        slot: 3,
        master_uri: MASTER,
        standby: true,
    };
    let pod = desired::controller_pod(&mpc, &rev, &place);
    let name = mpc.metadata.name.clone().unwrap_or_default();
    assert_eq!(pod.metadata.name, Some(format!("{name}-mpc-{}-s3", rev.hash)));
    assert!(desired::pod_is_standby(&pod));
    let args = container(&pod).args.clone().unwrap_or_default();
    let node = args.iter().skip_while(|a| *a != "--node-name").nth(1).cloned();
    assert_eq!(
        node,
        Some(format!("edge_mpc_controller_{}_s3", rev.hash)),
        "a ROS node name of its own"
    );
    let anti = pod
        .spec
        .as_ref()
        .and_then(|s| s.affinity.as_ref())
        .and_then(|a| a.pod_anti_affinity.as_ref())
        .expect("anti-affinity");
    let preferred = anti
        .preferred_during_scheduling_ignored_during_execution
        .clone()
        .unwrap_or_default();
    assert_eq!(preferred.len(), 1);
    assert_eq!(preferred[0].pod_affinity_term.topology_key, "kubernetes.io/hostname");
    let labels = preferred[0]
        .pod_affinity_term
        .label_selector
        .as_ref()
        .and_then(|l| l.match_labels.clone());
    assert_eq!(
        labels.and_then(|l| l.get("edgempc.io/revision").cloned()),
        Some(rev.hash.clone())
    );
    assert!(anti.required_during_scheduling_ignored_during_execution.is_none());
    // Required, and added to the spec's own affinity.
    mpc.spec.standby.anti_affinity = edge_mpc_operator::crd::AntiAffinity::Required;
    let pod = desired::controller_pod(&mpc, &rev, &place);
    let anti = pod
        .spec
        .and_then(|s| s.affinity)
        .and_then(|a| a.pod_anti_affinity)
        .expect("anti-affinity");
    assert_eq!(
        anti.required_during_scheduling_ignored_during_execution
            .map(|r| r.len()),
        Some(1)
    );
    // The first pod of a revision has none of it, and the revision does not change with it.
    let first = desired::controller_pod(&mpc, &rev, &place_first());
    assert!(!desired::pod_is_standby(&first));
    assert!(first.spec.and_then(|s| s.affinity).is_none());
    mpc.spec.standby.enabled = false;
    assert_eq!(desired::revision(&mpc).hash, rev.hash, "a standby is no new revision");
}

fn place_first() -> desired::Placement<'static> {
    place()
}

#[test]
fn resources_and_placement_come_from_the_spec() {
    let mut spec = example_spec("helix");
    spec.controller.node_selector = Some(BTreeMap::from([("edge".to_owned(), "true".to_owned())]));
    spec.controller.tolerations = Some(vec![Toleration {
        key: Some("edge".into()),
        operator: Some("Exists".into()),
        effect: Some("NoSchedule".into()),
        ..Toleration::default()
    }]);
    let mpc = mk_mpc(spec);
    let pod = desired::controller_pod(&mpc, &desired::revision(&mpc), &place());
    let s = pod.spec.as_ref().expect("spec");
    assert_eq!(
        s.node_selector.as_ref().and_then(|n| n.get("edge")).map(String::as_str),
        Some("true")
    );
    assert_eq!(s.tolerations.as_ref().map(Vec::len), Some(1));
    let resources: &ResourceRequirements = container(&pod).resources.as_ref().expect("resources");
    let cpu = |m: &Option<BTreeMap<String, Quantity>>| m.as_ref().and_then(|m| m.get("cpu")).cloned();
    assert_eq!(cpu(&resources.limits), Some(Quantity("500m".into())));
    assert_eq!(
        cpu(&resources.requests),
        cpu(&resources.limits),
        "Guaranteed QoS needs requests = limits"
    );
    // The master follows the same node selector and tolerations, so both land on the edge node.
    let master = desired::rosmaster_pod(&mpc).expect("master");
    assert_eq!(
        master.spec.as_ref().and_then(|s| s.tolerations.as_ref()).map(Vec::len),
        Some(1)
    );
    // A later change of the MPC pods' placement (a live migration) does not replace it.
    let mut moved = mpc.clone();
    moved.spec.controller.node_selector =
        Some(BTreeMap::from([("kubernetes.io/hostname".to_owned(), "n2".to_owned())]));
    let after = desired::rosmaster_pod(&moved).expect("master");
    assert_eq!(desired::pod_spec_hash(&after), desired::pod_spec_hash(&master));
    let mut new_image = mpc.clone();
    new_image.spec.ros_master.image = "localhost/other:1".into();
    let replaced = desired::rosmaster_pod(&new_image).expect("master");
    assert_ne!(desired::pod_spec_hash(&replaced), desired::pod_spec_hash(&master));
}

#[test]
fn config_map_holds_the_spec_as_a_valid_controller_config() {
    let mpc = mk_mpc(example_spec("spiral"));
    let rev = desired::revision(&mpc);
    let cm = desired::config_map(&mpc, &rev);
    assert_eq!(cm.immutable, Some(true));
    let text = cm.data.as_ref().and_then(|d| d.get(CONFIG_KEY)).expect("config key");
    let config: ControllerConfig = serde_yaml_ng::from_str(text).unwrap_or_else(|e| panic!("{e}\n{text}"));
    config.validate().unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(config.mpc, mpc.spec.mpc);
    assert_eq!(config.uav, mpc.spec.uav);
    // Where the master is belongs to the pod (its ROS_MASTER_URI), not to the revision.
    assert_eq!(
        config.runtime.ros_master_uri,
        edge_mpc_config::RuntimeSettings::default().ros_master_uri
    );
    assert_eq!(config.runtime.metrics_port, 9101);
    assert_eq!(config.mpc.solver.time_budget, Some(Duration::from_millis(8)));
}

#[test]
fn the_revision_hash_follows_what_ends_up_in_the_pod() {
    let base = default_mpc();
    let hash = |m: &MpcController, _uri: &str| desired::revision(m).hash;
    let h0 = hash(&base, MASTER);
    assert_eq!(h0.len(), 10);
    assert_eq!(h0, hash(&base.clone(), MASTER), "same spec, same hash");

    let mut horizon = base.clone();
    horizon.spec.mpc.horizon = 200;
    assert_ne!(hash(&horizon, MASTER), h0, "the horizon is in the config");

    let mut image = base.clone();
    image.spec.controller.image = "registry.example/edge-mpc/controller:0.2.0".into();
    assert_ne!(hash(&image, MASTER), h0, "the image is in the pod");

    assert_eq!(
        hash(&base, "http://10.0.0.6:11311"),
        h0,
        "where the master is is not part of a revision"
    );

    let mut slo = base.clone();
    slo.spec.slo.execution_p99 = Some(Duration::from_millis(2));
    assert_eq!(
        hash(&slo, MASTER),
        h0,
        "a threshold is the operator's business, not the pod's"
    );

    let mut renamed = base.clone();
    renamed.metadata.generation = Some(9);
    assert_eq!(hash(&renamed, MASTER), h0, "metadata does not make a revision");
}

#[test]
fn every_example_renders_a_valid_config() {
    for name in ["circle", "spiral", "helix"] {
        let mpc = mk_mpc(example_spec(name));
        desired::revision(&mpc)
            .config
            .validate()
            .unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

#[test]
fn the_invalid_example_is_invalid() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/invalid.yaml");
    let text = std::fs::read_to_string(path).expect("invalid.yaml");
    // Its state weights have 7 values: the typed spec cannot even hold it.
    let err = serde_yaml_ng::from_str::<MpcController>(&text).expect_err("invalid example parsed");
    assert!(err.to_string().contains("length 8"), "{err}");
}

#[test]
fn crd_in_the_repo_matches_the_rust_types() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../crds/mpccontroller.yaml");
    let checked_in = std::fs::read_to_string(&path).unwrap_or_default();
    let generated = serde_yaml_ng::to_string(&edge_mpc_operator::crd::definition()).expect("crd yaml");
    assert!(
        checked_in == generated,
        "crds/mpccontroller.yaml is out of date with operator/src/crd.rs: run `make crds` and commit the result"
    );
}

#[test]
fn crd_names_and_columns() {
    let crd = edge_mpc_operator::crd::definition();
    assert_eq!(crd.spec.group, "edgempc.io");
    assert_eq!(crd.spec.names.short_names, Some(vec!["mpc".to_owned()]));
    assert_eq!(crd.spec.scope, "Namespaced");
    let version = &crd.spec.versions[0];
    assert!(version.subresources.as_ref().and_then(|s| s.status.as_ref()).is_some());
    let columns: Vec<_> = version
        .additional_printer_columns
        .as_ref()
        .expect("columns")
        .iter()
        .map(|c| c.name.as_str())
        .collect();
    for want in ["Ready", "Horizon", "Rate", "Exec-P99", "Revision", "Age"] {
        assert!(columns.contains(&want), "{columns:?}");
    }
    let schema = serde_json::to_string(&version.schema).expect("schema");
    assert!(
        schema.contains("Number of prediction steps N"),
        "doc comments become kubectl explain text"
    );
}

// ---- status

fn mk_pod(name: &str, phase: &str, ready: bool, revision: Option<&str>, waiting: Option<&str>) -> Pod {
    let mut pod = Pod::default();
    pod.metadata.name = Some(name.into());
    if let Some(r) = revision {
        pod.metadata.labels = Some(BTreeMap::from([(LABEL_REVISION.to_owned(), r.to_owned())]));
    }
    pod.status = Some(PodStatus {
        phase: Some(phase.into()),
        host_ip: Some("10.0.0.5".into()),
        conditions: Some(vec![PodCondition {
            type_: "Ready".into(),
            status: if ready { "True" } else { "False" }.into(),
            ..PodCondition::default()
        }]),
        container_statuses: Some(vec![ContainerStatus {
            name: "c".into(),
            restart_count: if waiting.is_some() { 4 } else { 0 },
            state: waiting.map(|w| k8s_openapi::api::core::v1::ContainerState {
                waiting: Some(k8s_openapi::api::core::v1::ContainerStateWaiting {
                    reason: Some(w.into()),
                    message: None,
                }),
                ..Default::default()
            }),
            ..ContainerStatus::default()
        }]),
        ..PodStatus::default()
    });
    pod
}

fn now(secs: i64) -> Time {
    Time(jiff::Timestamp::from_second(secs).expect("time"))
}

fn cond<'a>(
    s: &'a edge_mpc_operator::crd::MpcControllerStatus,
    t: &str,
) -> &'a k8s_openapi::apimachinery::pkg::apis::meta::v1::Condition {
    status::find(&s.conditions, t).unwrap_or_else(|| panic!("no {t} condition"))
}

#[test]
fn status_is_ready_when_both_pods_are_ready_at_the_update_revision() {
    let mpc = default_mpc();
    let master = mk_pod("hb-rosmaster", "Running", true, None, None);
    let ctl = mk_pod("hb-mpc", "Running", true, Some("abc"), None);
    let observed = Observed {
        master: Some(&master),
        controller: Some(&ctl),
        shadow: None,
        master_uri: Some(MASTER.into()),
        update_revision: Some("abc".into()),
        error: None,
        ..Observed::default()
    };
    let s = status::compute(&mpc, &observed, None, now(100));
    assert_eq!(cond(&s, "Ready").status, "True");
    assert_eq!(cond(&s, "Progressing").status, "False");
    assert_eq!(cond(&s, "Degraded").status, "False");
    assert_eq!(cond(&s, "Ready").observed_generation, Some(3));
    assert_eq!(s.observed_generation, Some(3));
    assert_eq!(s.phase.as_deref(), Some("Running"));
    assert_eq!(s.current_revision.as_deref(), Some("abc"));
    assert_eq!(s.ros_master_uri.as_deref(), Some(MASTER));
    assert_eq!(
        s.ros_master.as_ref().and_then(|m| m.host_ip.as_deref()),
        Some("10.0.0.5")
    );
}

#[test]
fn status_is_progressing_while_the_master_or_the_new_revision_is_not_ready() {
    let mpc = default_mpc();
    let master_pending = mk_pod("hb-rosmaster", "Pending", false, None, None);
    let s = status::compute(
        &mpc,
        &Observed {
            master: Some(&master_pending),
            ..Observed::default()
        },
        None,
        now(1),
    );
    assert_eq!(cond(&s, "Ready").reason, "WaitingForRosMaster");
    assert_eq!(cond(&s, "Progressing").status, "True");
    assert_eq!(s.phase.as_deref(), Some("Pending"));

    let master = mk_pod("hb-rosmaster", "Running", true, None, None);
    let old = mk_pod("hb-mpc", "Running", true, Some("old"), None);
    let observed = Observed {
        master: Some(&master),
        controller: Some(&old),
        shadow: None,
        master_uri: Some(MASTER.into()),
        update_revision: Some("new".into()),
        error: None,
        ..Observed::default()
    };
    let s = status::compute(&mpc, &observed, None, now(1));
    // The old revision still commands the UAV: the controller is ready.
    assert_eq!(cond(&s, "Ready").status, "True");
    assert!(
        cond(&s, "Ready").message.contains("revision old commands the UAV"),
        "{s:#?}"
    );
    assert_eq!(s.current_revision.as_deref(), Some("old"));
    assert_eq!(s.update_revision.as_deref(), Some("new"));

    // The new revision flies in shadow: Progressing says so, kubectl shows both.
    let shadow = mk_pod("hb-mpc-new", "Running", true, Some("new"), None);
    let rollout = edge_mpc_operator::rollout::RolloutState {
        preflight: Some(edge_mpc_operator::crd::PreflightStatus {
            revision: "new".into(),
            reason: "Rollout".into(),
            phase: "Analyzing".into(),
            ..Default::default()
        }),
        ..Default::default()
    };
    let observed = Observed {
        shadow: Some(&shadow),
        rollout: Some(rollout),
        ..observed
    };
    let s = status::compute(&mpc, &observed, None, now(1));
    assert_eq!(cond(&s, "Ready").status, "True");
    assert!(cond(&s, "Ready").message.contains("flies in shadow"), "{s:#?}");
    assert_eq!(cond(&s, "Progressing").status, "True");
    assert_eq!(cond(&s, "Progressing").reason, "Preflight");
    assert_eq!(s.phase.as_deref(), Some("Preflight"));
    assert_eq!(s.shadow_revision.as_deref(), Some("new"));
    assert_eq!(s.shadow.as_ref().map(|p| p.name.as_str()), Some("hb-mpc-new"));
}

#[test]
fn a_crash_looping_pod_degrades_with_its_reason() {
    let mpc = default_mpc();
    let master = mk_pod("hb-rosmaster", "Running", true, None, None);
    let ctl = mk_pod("hb-mpc", "Running", false, Some("abc"), Some("CrashLoopBackOff"));
    let observed = Observed {
        master: Some(&master),
        controller: Some(&ctl),
        shadow: None,
        master_uri: Some(MASTER.into()),
        update_revision: Some("abc".into()),
        error: None,
        ..Observed::default()
    };
    let s = status::compute(&mpc, &observed, None, now(1));
    let d = cond(&s, "Degraded");
    assert_eq!(d.status, "True");
    assert!(
        d.message.contains("CrashLoopBackOff") && d.message.contains("hb-mpc"),
        "{}",
        d.message
    );
    assert_eq!(cond(&s, "Progressing").reason, "RolloutStalled");
    assert_eq!(s.phase.as_deref(), Some("Degraded"));
    assert_eq!(s.controller.as_ref().map(|c| c.restarts), Some(4));
}

#[test]
fn unchanged_conditions_keep_their_transition_time() {
    let mpc = default_mpc();
    let master = mk_pod("hb-rosmaster", "Running", true, None, None);
    let ctl = mk_pod("hb-mpc", "Running", true, Some("abc"), None);
    let observed = Observed {
        master: Some(&master),
        controller: Some(&ctl),
        shadow: None,
        master_uri: Some(MASTER.into()),
        update_revision: Some("abc".into()),
        error: None,
        ..Observed::default()
    };
    let first = status::compute(&mpc, &observed, None, now(100));
    let second = status::compute(&mpc, &observed, Some(&first), now(200));
    assert_eq!(first, second, "a second pass with nothing new changes nothing");

    let broken = mk_pod("hb-mpc", "Running", false, Some("abc"), Some("CrashLoopBackOff"));
    let third = status::compute(
        &mpc,
        &Observed {
            controller: Some(&broken),
            shadow: None,
            ..observed.clone()
        },
        Some(&second),
        now(300),
    );
    assert_eq!(cond(&third, "Ready").last_transition_time, now(300));
    assert_eq!(cond(&third, "Degraded").last_transition_time, now(300));
}

#[test]
fn conditions_of_other_owners_are_kept() {
    let mpc = default_mpc();
    let mut previous = status::compute(&mpc, &Observed::default(), None, now(1));
    previous
        .conditions
        .push(k8s_openapi::apimachinery::pkg::apis::meta::v1::Condition {
            type_: "SLOMet".into(),
            status: "True".into(),
            reason: "WithinObjectives".into(),
            message: "p99 1.2ms <= 5ms".into(),
            observed_generation: Some(3),
            last_transition_time: now(1),
        });
    let next = status::compute(&mpc, &Observed::default(), Some(&previous), now(2));
    assert_eq!(cond(&next, "SLOMet").status, "True");
}

#[test]
fn a_paused_controller_says_so_and_what_waits() {
    let mpc = default_mpc();
    let master = mk_pod("hb-rosmaster", "Running", true, None, None);
    let ctl = mk_pod("hb-mpc", "Running", true, Some("abc"), None);
    let observed = |paused: bool, withheld: Vec<String>| Observed {
        master: Some(&master),
        controller: Some(&ctl),
        master_uri: Some(MASTER.into()),
        update_revision: Some("abc".into()),
        paused,
        withheld,
        ..Observed::default()
    };
    let running = status::compute(&mpc, &observed(false, vec![]), None, now(100));
    assert_eq!(cond(&running, "Paused").status, "False");
    assert_eq!(cond(&running, "Paused").reason, "NotPaused");
    assert_eq!(running.phase.as_deref(), Some("Running"));

    let waiting = vec!["start the pre-flight of revision def (Rollout)".to_owned()];
    let paused = status::compute(&mpc, &observed(true, waiting), Some(&running), now(110));
    let c = cond(&paused, "Paused");
    assert_eq!((c.status.as_str(), c.reason.as_str()), ("True", "Paused"));
    assert!(
        c.message.contains("waiting: start the pre-flight of revision def"),
        "{}",
        c.message
    );
    assert_eq!(c.last_transition_time, now(110));
    assert_eq!(paused.phase.as_deref(), Some("Paused"));
    let p = cond(&paused, "Progressing");
    assert_eq!((p.status.as_str(), p.reason.as_str()), ("False", "Paused"));
    assert!(p.message.contains("waiting: start the pre-flight"), "{}", p.message);
    // Ready is about the pods, not the pause.
    assert_eq!(cond(&paused, "Ready").status, "True");
}

#[test]
fn an_invalid_spec_is_said_and_the_rest_of_the_status_stays() {
    let mpc = default_mpc();
    let master = mk_pod("hb-rosmaster", "Running", true, None, None);
    let ctl = mk_pod("hb-mpc", "Running", true, Some("abc"), None);
    let running = status::compute(
        &mpc,
        &Observed {
            master: Some(&master),
            controller: Some(&ctl),
            master_uri: Some(MASTER.into()),
            update_revision: Some("abc".into()),
            ..Observed::default()
        },
        None,
        now(100),
    );
    let message = "the spec is invalid: spec.mpc.model.tau[0]: must be a number from 0.001 to 10, got 0".to_owned();
    let s = status::compute(
        &mpc,
        &Observed {
            refused: Some(edge_mpc_operator::policy::Refusal {
                reason: "InvalidSpec",
                message: message.clone(),
            }),
            ..Observed::default()
        },
        Some(&running),
        now(110),
    );
    for t in ["Ready", "Progressing"] {
        assert_eq!(
            (cond(&s, t).status.as_str(), cond(&s, t).reason.as_str()),
            ("False", "InvalidSpec")
        );
    }
    assert_eq!(cond(&s, "Degraded").status, "True");
    assert_eq!(cond(&s, "Degraded").message, message);
    assert_eq!(s.current_revision.as_deref(), Some("abc"), "what runs is still said");
    assert_eq!(s.controller, running.controller);
    assert_eq!(s.phase.as_deref(), Some("Degraded"));
}

#[test]
fn a_ros_master_pod_that_carries_its_desired_state_needs_no_apply() {
    use edge_mpc_operator::pods::carries;
    let mpc = default_mpc();
    let want = desired::rosmaster_pod(&mpc).expect("a managed master");
    // the live pod as the API server returns it: what was applied, plus its own fields
    let mut live = want.clone();
    live.metadata.uid = Some("pod-uid".into());
    live.metadata.resource_version = Some("42".into());
    live.metadata
        .labels
        .get_or_insert_with(BTreeMap::new)
        .insert("someone/else".into(), "x".into());
    live.status = Some(PodStatus::default());
    assert!(carries(&live, &want));

    let mut relabelled = live.clone();
    relabelled
        .metadata
        .labels
        .as_mut()
        .map(|l| l.insert("app.kubernetes.io/name".into(), "tampered".into()));
    assert!(!carries(&relabelled, &want), "a label changed by hand is applied back");
    let mut reimaged = live.clone();
    if let Some(s) = reimaged.spec.as_mut() {
        s.containers[0].image = Some("elsewhere/rosmaster:1".into());
    }
    assert!(!carries(&reimaged, &want), "an image changed by hand is applied back");
    let mut orphan = live.clone();
    orphan.metadata.owner_references = None;
    assert!(!carries(&orphan, &want), "an owner reference removed is applied back");
    let mut unhashed = live.clone();
    unhashed.metadata.annotations = None;
    assert!(!carries(&unhashed, &want));
    // another spec is another hash
    let mut spec = example_spec("circle");
    spec.ros_master.port += 1;
    let other = desired::rosmaster_pod(&mk_mpc(spec)).expect("a managed master");
    assert!(!carries(&live, &other));
}

/// A pass that starts an analysis names its start in Progressing; the next pass makes the
/// message from the start as the API server stored it (whole seconds). Both must read the
/// same, or a pass with nothing to do rewrites the status (seen on kind, where the next
/// pass came before the first evaluation was written again).
#[test]
fn the_analysis_message_reads_the_same_from_the_stored_start() {
    let mpc = default_mpc();
    let master = mk_pod("hb-rosmaster", "Running", true, None, None);
    let ctl = mk_pod("hb-mpc", "Running", true, Some("abc"), None);
    let started = Time(jiff::Timestamp::new(1_800_000_046, 606_511_990).expect("time"));
    let stored: Time = serde_json::from_value(serde_json::to_value(&started).expect("to json")).expect("from json");
    assert_ne!(started, stored, "the API server keeps whole seconds");
    let progressing = |started_at: &Time| {
        let rollout = edge_mpc_operator::rollout::RolloutState {
            analysis: Some(edge_mpc_operator::crd::AnalysisStatus {
                revision: "abc".into(),
                phase: edge_mpc_operator::rollout::ANALYZING.into(),
                started_at: Some(started_at.clone()),
                ..Default::default()
            }),
            ..Default::default()
        };
        let observed = Observed {
            master: Some(&master),
            controller: Some(&ctl),
            master_uri: Some(MASTER.into()),
            update_revision: Some("abc".into()),
            rollout: Some(rollout),
            ..Observed::default()
        };
        let s = status::compute(&mpc, &observed, None, now(1_800_000_050));
        let c = cond(&s, "Progressing").clone();
        assert_eq!(c.reason, "Analyzing", "{s:#?}");
        c.message
    };
    let first = progressing(&started);
    assert!(first.contains("since 2027-01-15T08:00:46Z:"), "{first}");
    assert_eq!(first, progressing(&stored));
}
