//! The children an `MpcController` should have, as pure functions of its spec.
//!
//! Nothing here talks to the API server: values in, objects out. The reconciler applies
//! them with server-side apply.

use std::collections::BTreeMap;

use edge_mpc_config::{ControllerConfig, RuntimeSettings};
use k8s_openapi::api::core::v1::{
    Affinity, Capabilities, ConfigMap, ConfigMapVolumeSource, Container, ContainerPort, EmptyDirVolumeSource, EnvVar,
    EnvVarSource, HTTPGetAction, ObjectFieldSelector, Pod, PodAffinityTerm, PodAntiAffinity, PodSecurityContext,
    PodSpec, Probe, SeccompProfile, SecurityContext, Volume, VolumeMount, WeightedPodAffinityTerm,
};
use k8s_openapi::apimachinery::pkg::api::resource::Quantity;
use k8s_openapi::apimachinery::pkg::apis::meta::v1::{LabelSelector, ObjectMeta, OwnerReference};
use k8s_openapi::apimachinery::pkg::util::intstr::IntOrString;
use kube::{Resource, ResourceExt};
use sha2::{Digest, Sha256};

use crate::crd::{AntiAffinity, MpcController};

/// Label on every child: the name of its MpcController.
pub const LABEL_CONTROLLER: &str = "edgempc.io/mpccontroller";
/// Label on every child: its role (`rosmaster`, `mpc`).
pub const LABEL_COMPONENT: &str = "app.kubernetes.io/component";
/// Label and annotation on the MPC pod and its ConfigMap: the configuration hash (the revision).
pub const LABEL_REVISION: &str = "edgempc.io/revision";
/// Label on an MPC pod: its slot, which gives it its HTTP port (`metricsPort + slot`).
pub const LABEL_SLOT: &str = "edgempc.io/slot";
/// Slots of MPC pods of one MpcController: the commanding pod and its standby, a shadow
/// under pre-flight (and its standby once it commands), the previous commander kept for a
/// hand-back, and one spare for a pod that is still terminating.
pub const SLOTS: u16 = 6;
/// Annotation on the ROS master pod: hash of its spec, to tell when it must be replaced.
pub const ANNOTATION_SPEC_HASH: &str = "edgempc.io/spec-hash";
/// Key of the controller's config file in its ConfigMap.
pub const CONFIG_KEY: &str = "controller.yaml";
/// Where the MPC pod mounts its config.
pub const CONFIG_DIR: &str = "/etc/edge-mpc";
/// Where the MPC pod keeps the record of its last command: a memory-backed `emptyDir`,
/// which outlives a restart of the container but not the pod (README, the restart path).
pub const RUN_DIR: &str = "/run/edge-mpc";
/// The command record's file in [`RUN_DIR`].
pub const COMMAND_RECORD: &str = "command.json";
/// Annotation for fault-injection tests: pods made while it is set abort at that point of
/// the handover protocol (the controller's `EDGE_MPC_FAILPOINT`, see
/// controller-image/controller/README.md). Only pods created after it is set get it.
pub const FAILPOINT_ANNOTATION: &str = "edgempc.io/failpoint";
/// Numeric non-root user the pods run as.
pub const RUN_AS_USER: i64 = 65532;

const MANAGED_BY: (&str, &str) = ("app.kubernetes.io/managed-by", "edge-mpc-operator");

/// Name of the ROS master pod of an MpcController.
pub fn rosmaster_pod_name(mpc: &MpcController) -> String {
    if mpc.spec.ros_master.shared {
        shared_rosmaster_pod_name(mpc.spec.ros_master.port)
    } else {
        format!("{}-rosmaster", mpc.name_any())
    }
}

/// Name of the ROS master pod shared by a namespace's MpcControllers on `port`.
pub fn shared_rosmaster_pod_name(port: u16) -> String {
    format!("shared-rosmaster-{port}")
}

/// Label of a shared ROS master pod: its port. Such a pod carries an empty
/// [`LABEL_CONTROLLER`] (it is no one controller's) and one owner reference per sharer.
pub const LABEL_SHARED_MASTER: &str = "edgempc.io/shared-master";

/// Name of the MPC pod of one revision of an MpcController.
pub fn controller_pod_name(mpc: &MpcController, revision: &str) -> String {
    format!("{}-mpc-{revision}", mpc.name_any())
}

/// Name of a standby pod of one revision: a second pod of the revision, in `slot`.
pub fn standby_pod_name(mpc: &MpcController, revision: &str, slot: u16) -> String {
    format!("{}-s{slot}", controller_pod_name(mpc, revision))
}

/// ROS node name of the controller of one revision: a second ROS1 node of the same name
/// would shut the first one down.
pub fn controller_node_name(revision: &str) -> String {
    format!("edge_mpc_controller_{revision}")
}

/// ROS node name of a standby pod of one revision.
pub fn standby_node_name(revision: &str, slot: u16) -> String {
    format!("{}_s{slot}", controller_node_name(revision))
}

/// Label on a standby pod (made as the second pod of its revision).
pub const LABEL_STANDBY: &str = "edgempc.io/standby";

/// The HTTP port of the MPC pod in `slot`.
pub fn slot_port(mpc: &MpcController, slot: u16) -> u16 {
    mpc.spec.controller.metrics_port.saturating_add(slot)
}

/// The lowest slot no pod in `used` has, if any is free.
pub fn free_slot(used: &[u16]) -> Option<u16> {
    (0..SLOTS).find(|s| !used.contains(s))
}

/// Name of the ConfigMap that holds one revision's config.
pub fn config_map_name(mpc: &MpcController, revision: &str) -> String {
    format!("{}-mpc-{revision}", mpc.name_any())
}

fn owner_reference(mpc: &MpcController) -> Option<OwnerReference> {
    mpc.controller_owner_ref(&())
}

fn labels(mpc: &MpcController, component: &str) -> BTreeMap<String, String> {
    BTreeMap::from([
        (LABEL_CONTROLLER.to_owned(), mpc.name_any()),
        (LABEL_COMPONENT.to_owned(), component.to_owned()),
        ("app.kubernetes.io/name".to_owned(), "edge-mpc".to_owned()),
        (MANAGED_BY.0.to_owned(), MANAGED_BY.1.to_owned()),
    ])
}

pub(crate) fn metadata(mpc: &MpcController, name: String, component: &str) -> ObjectMeta {
    ObjectMeta {
        name: Some(name),
        namespace: mpc.namespace(),
        labels: Some(labels(mpc, component)),
        owner_references: owner_reference(mpc).map(|o| vec![o]),
        ..ObjectMeta::default()
    }
}

/// Short, stable hash of a serialisable value: the first 10 hex digits of its JSON's SHA-256.
pub fn short_hash<T: serde::Serialize>(value: &T) -> String {
    // serde_json writes struct fields in declaration order and maps sorted (BTreeMap), so
    // the same value always gives the same text.
    let text = serde_json::to_vec(value).unwrap_or_default();
    let digest = Sha256::digest(&text);
    digest.iter().take(5).map(|b| format!("{b:02x}")).collect()
}

/// A container security context that needs no privileges: host networking does not.
fn restricted_security_context() -> SecurityContext {
    SecurityContext {
        allow_privilege_escalation: Some(false),
        read_only_root_filesystem: Some(true),
        run_as_non_root: Some(true),
        run_as_user: Some(RUN_AS_USER),
        run_as_group: Some(RUN_AS_USER),
        capabilities: Some(Capabilities {
            drop: Some(vec!["ALL".into()]),
            add: None,
        }),
        privileged: Some(false),
        ..SecurityContext::default()
    }
}

fn pod_security_context() -> PodSecurityContext {
    PodSecurityContext {
        run_as_non_root: Some(true),
        run_as_user: Some(RUN_AS_USER),
        run_as_group: Some(RUN_AS_USER),
        fs_group: Some(RUN_AS_USER),
        seccomp_profile: Some(SeccompProfile {
            type_: "RuntimeDefault".into(),
            localhost_profile: None,
        }),
        ..PodSecurityContext::default()
    }
}

fn env(name: &str, value: impl Into<String>) -> EnvVar {
    EnvVar {
        name: name.into(),
        value: Some(value.into()),
        value_from: None,
    }
}

fn env_from_field(name: &str, field_path: &str) -> EnvVar {
    EnvVar {
        name: name.into(),
        value: None,
        value_from: Some(EnvVarSource {
            field_ref: Some(ObjectFieldSelector {
                field_path: field_path.into(),
                api_version: None,
            }),
            ..EnvVarSource::default()
        }),
    }
}

fn tcp_port(name: &str, port: u16) -> ContainerPort {
    // With host networking the host port must equal the container port; declaring it
    // lets the scheduler refuse a second pod that wants the same port on the node.
    ContainerPort {
        name: Some(name.into()),
        container_port: i32::from(port),
        host_port: Some(i32::from(port)),
        protocol: Some("TCP".into()),
        host_ip: None,
    }
}

/// The ROS master pod, or `None` when the spec names an external master.
pub fn rosmaster_pod(mpc: &MpcController) -> Option<Pod> {
    let spec = &mpc.spec.ros_master;
    if !spec.managed {
        return None;
    }
    let port = spec.port;
    let container = Container {
        name: "rosmaster".into(),
        image: Some(spec.image.clone()),
        image_pull_policy: Some(mpc.spec.controller.image_pull_policy.as_str().into()),
        command: Some(vec!["rosmaster".into(), "--core".into(), "-p".into(), port.to_string()]),
        env: Some(vec![
            env("HOME", "/ros-home"),
            env("ROS_HOME", "/ros-home"),
            env("ROS_LOG_DIR", "/ros-home/log"),
        ]),
        ports: Some(vec![tcp_port("ros-master", port)]),
        readiness_probe: Some(tcp_probe(port, 1, 2)),
        liveness_probe: Some(Probe {
            initial_delay_seconds: Some(10),
            ..tcp_probe(port, 10, 3)
        }),
        resources: spec.resources.clone(),
        security_context: Some(restricted_security_context()),
        volume_mounts: Some(vec![VolumeMount {
            name: "ros-home".into(),
            mount_path: "/ros-home".into(),
            ..VolumeMount::default()
        }]),
        ..Container::default()
    };
    let pod_spec = PodSpec {
        host_network: Some(true),
        dns_policy: Some("ClusterFirstWithHostNet".into()),
        containers: vec![container],
        volumes: Some(vec![Volume {
            name: "ros-home".into(),
            empty_dir: Some(EmptyDirVolumeSource::default()),
            ..Volume::default()
        }]),
        restart_policy: Some("Always".into()),
        security_context: Some(pod_security_context()),
        automount_service_account_token: Some(false),
        enable_service_links: Some(false),
        termination_grace_period_seconds: Some(5),
        node_selector: mpc.spec.controller.node_selector.clone(),
        tolerations: mpc.spec.controller.tolerations.clone(),
        ..PodSpec::default()
    };
    // A running master is replaced when its own spec changes, never because the MPC pods'
    // placement did: every controller holds its master's address from its creation, so a
    // master moved with a live migration of the controller would leave them all without
    // one. (It takes the controller's placement when it is made.)
    let hashed = PodSpec {
        node_selector: None,
        tolerations: None,
        ..pod_spec.clone()
    };
    let mut meta = metadata(mpc, rosmaster_pod_name(mpc), "rosmaster");
    meta.annotations = Some(BTreeMap::from([(ANNOTATION_SPEC_HASH.to_owned(), short_hash(&hashed))]));
    if spec.shared {
        // Everyone's and no one's: each sharer applies its own owner reference (none is
        // the controller), so the pod lives until the last of them is deleted.
        let labels = meta.labels.get_or_insert_default();
        labels.insert(LABEL_CONTROLLER.to_owned(), String::new());
        labels.insert(LABEL_SHARED_MASTER.to_owned(), port.to_string());
        for o in meta.owner_references.iter_mut().flatten() {
            o.controller = Some(false);
        }
    }
    Some(Pod {
        metadata: meta,
        spec: Some(pod_spec),
        status: None,
    })
}

fn tcp_probe(port: u16, period: i32, failures: i32) -> Probe {
    Probe {
        tcp_socket: Some(k8s_openapi::api::core::v1::TCPSocketAction {
            port: IntOrString::Int(i32::from(port)),
            host: None,
        }),
        period_seconds: Some(period),
        failure_threshold: Some(failures),
        timeout_seconds: Some(1),
        ..Probe::default()
    }
}

fn http_probe(path: &str, port: u16, period: i32, failures: i32) -> Probe {
    Probe {
        http_get: Some(HTTPGetAction {
            path: Some(path.into()),
            port: IntOrString::Int(i32::from(port)),
            scheme: Some("HTTP".into()),
            ..HTTPGetAction::default()
        }),
        period_seconds: Some(period),
        failure_threshold: Some(failures),
        timeout_seconds: Some(1),
        ..Probe::default()
    }
}

/// The URI of the ROS master the controller must use: the external one, or the managed
/// master pod's host IP (with host networking the pod listens on its node's address).
/// `None` while the managed master has no host IP yet.
pub fn ros_master_uri(mpc: &MpcController, master_host_ip: Option<&str>) -> Option<String> {
    let spec = &mpc.spec.ros_master;
    if !spec.managed {
        return spec.uri.clone();
    }
    master_host_ip.map(|ip| {
        if ip.contains(':') {
            format!("http://[{ip}]:{}", spec.port)
        } else {
            format!("http://{ip}:{}", spec.port)
        }
    })
}

/// The controller's config file, rendered from the spec. Where the ROS master is and which
/// port the pod listens on are not part of it: they are the pod's (`ROS_MASTER_URI`,
/// `--listen`), filled in when a pod is made, so a revision is what the user asked for.
pub fn controller_config(mpc: &MpcController) -> ControllerConfig {
    let spec = &mpc.spec;
    ControllerConfig {
        uav: spec.uav.clone(),
        mpc: spec.mpc.clone(),
        runtime: RuntimeSettings {
            metrics_port: spec.controller.metrics_port,
            stale_state_after: spec.controller.stale_state_after,
            status_window: spec.slo.window,
            ..RuntimeSettings::default()
        },
    }
}

/// One configuration of the MPC pod: everything that ends up in it, and its hash.
#[derive(Clone, Debug, PartialEq)]
pub struct Revision {
    /// Hash of the configuration; names the revision.
    pub hash: String,
    /// The config file.
    pub config: ControllerConfig,
    /// The config file as it is written into the ConfigMap.
    pub config_yaml: String,
    /// The MPC pod's spec (before the revision's ConfigMap name is filled in).
    pub pod_spec: PodSpec,
}

/// The revision the spec asks for.
pub fn revision(mpc: &MpcController) -> Revision {
    let config = controller_config(mpc);
    let config_yaml = serde_yaml_ng::to_string(&config).unwrap_or_default();
    let pod_spec = controller_pod_spec(mpc);
    let hash = short_hash(&(&config, &pod_spec));
    Revision {
        hash,
        config,
        config_yaml,
        pod_spec,
    }
}

fn controller_pod_spec(mpc: &MpcController) -> PodSpec {
    let c = &mpc.spec.controller;
    let port = c.metrics_port;
    let container = Container {
        name: "mpc".into(),
        image: Some(c.image.clone()),
        image_pull_policy: Some(c.image_pull_policy.as_str().into()),
        args: Some(vec!["--config".into(), format!("{CONFIG_DIR}/{CONFIG_KEY}")]),
        env: Some(vec![
            env_from_field("ROS_IP", "status.hostIP"),
            env("RUST_LOG", c.log_level.clone()),
            env_from_field("EDGE_MPC_POD_NAME", "metadata.name"),
        ]),
        ports: Some(vec![tcp_port("http", port)]),
        readiness_probe: Some(http_probe("/readyz", port, 1, 3)),
        liveness_probe: Some(Probe {
            initial_delay_seconds: Some(5),
            ..http_probe("/healthz", port, 5, 3)
        }),
        resources: c.resources.clone(),
        security_context: Some(restricted_security_context()),
        volume_mounts: Some(vec![VolumeMount {
            name: "config".into(),
            mount_path: CONFIG_DIR.into(),
            read_only: Some(true),
            ..VolumeMount::default()
        }]),
        termination_message_policy: Some("FallbackToLogsOnError".into()),
        ..Container::default()
    };
    PodSpec {
        host_network: Some(true),
        dns_policy: Some("ClusterFirstWithHostNet".into()),
        containers: vec![container],
        restart_policy: Some("Always".into()),
        security_context: Some(pod_security_context()),
        automount_service_account_token: Some(false),
        enable_service_links: Some(false),
        termination_grace_period_seconds: Some(5),
        node_selector: c.node_selector.clone(),
        tolerations: c.tolerations.clone(),
        affinity: c.affinity.clone(),
        ..PodSpec::default()
    }
}

/// The ConfigMap of one revision. Immutable: a new configuration is a new ConfigMap,
/// so a pod never sees its config change under it.
pub fn config_map(mpc: &MpcController, rev: &Revision) -> ConfigMap {
    let mut meta = metadata(mpc, config_map_name(mpc, &rev.hash), "mpc");
    meta.labels
        .get_or_insert_with(BTreeMap::new)
        .insert(LABEL_REVISION.into(), rev.hash.clone());
    ConfigMap {
        metadata: meta,
        data: Some(BTreeMap::from([(CONFIG_KEY.to_owned(), rev.config_yaml.clone())])),
        immutable: Some(true),
        ..ConfigMap::default()
    }
}

/// Where and how one MPC pod runs, beyond its revision.
#[derive(Clone, Debug, PartialEq)]
pub struct Placement<'a> {
    /// Its slot (see [`slot_port`]).
    pub slot: u16,
    /// The ROS master's URI now.
    pub master_uri: &'a str,
    /// A standby pod: named for its slot, and kept off the nodes of its revision's other
    /// pods (`standby.antiAffinity`).
    pub standby: bool,
}

/// The MPC pod of one revision in one slot. It starts in shadow: it runs every control
/// step and publishes nothing until the operator hands it command (README, "Handover
/// protocol"), also when its container restarts.
pub fn controller_pod(mpc: &MpcController, rev: &Revision, place: &Placement<'_>) -> Pod {
    let mut spec = rev.pod_spec.clone();
    let port = slot_port(mpc, place.slot);
    spec.volumes = Some(vec![
        Volume {
            name: "config".into(),
            config_map: Some(ConfigMapVolumeSource {
                name: config_map_name(mpc, &rev.hash),
                ..ConfigMapVolumeSource::default()
            }),
            ..Volume::default()
        },
        Volume {
            name: "run".into(),
            empty_dir: Some(EmptyDirVolumeSource {
                medium: Some("Memory".into()),
                size_limit: Some(Quantity("1Mi".into())),
            }),
            ..Volume::default()
        },
    ]);
    if let Some(container) = spec.containers.first_mut() {
        let envs = container.env.get_or_insert_with(Vec::new);
        // A revision recorded before the master's URI left it still carries one: the
        // master's URI is the pod's, now.
        envs.retain(|e| e.name != "ROS_MASTER_URI" && e.name != "EDGE_MPC_REVISION");
        envs.insert(0, env("ROS_MASTER_URI", place.master_uri));
        envs.push(env("EDGE_MPC_REVISION", rev.hash.clone()));
        if let Some(point) = mpc.annotations().get(FAILPOINT_ANNOTATION).filter(|p| !p.is_empty()) {
            envs.push(env("EDGE_MPC_FAILPOINT", point.clone()));
        }
        container.args = Some(vec![
            "--config".into(),
            format!("{CONFIG_DIR}/{CONFIG_KEY}"),
            "--listen".into(),
            format!("0.0.0.0:{port}"),
            "--node-name".into(),
            if place.standby {
                standby_node_name(&rev.hash, place.slot)
            } else {
                controller_node_name(&rev.hash)
            },
            "--role".into(),
            "shadow".into(),
            "--command-record".into(),
            format!("{RUN_DIR}/{COMMAND_RECORD}"),
        ]);
        container.volume_mounts.get_or_insert_with(Vec::new).push(VolumeMount {
            name: "run".into(),
            mount_path: RUN_DIR.into(),
            ..VolumeMount::default()
        });
        container.ports = Some(vec![tcp_port("http", port)]);
        container.readiness_probe = Some(http_probe("/readyz", port, 1, 3));
        container.liveness_probe = Some(Probe {
            initial_delay_seconds: Some(5),
            ..http_probe("/healthz", port, 5, 3)
        });
    }
    let name = if place.standby {
        standby_pod_name(mpc, &rev.hash, place.slot)
    } else {
        controller_pod_name(mpc, &rev.hash)
    };
    let mut meta = metadata(mpc, name, "mpc");
    let labels = meta.labels.get_or_insert_with(BTreeMap::new);
    labels.insert(LABEL_REVISION.into(), rev.hash.clone());
    labels.insert(LABEL_SLOT.into(), place.slot.to_string());
    if place.standby {
        labels.insert(LABEL_STANDBY.into(), "true".into());
        add_anti_affinity(&mut spec, mpc, &rev.hash);
    }
    Pod {
        metadata: meta,
        spec: Some(spec),
        status: None,
    }
}

/// Keeps the standby off the nodes of its revision's other MPC pods: preferred (weight
/// 100) or required, per `standby.antiAffinity`, added to any affinity the spec sets.
fn add_anti_affinity(spec: &mut PodSpec, mpc: &MpcController, revision: &str) {
    let term = PodAffinityTerm {
        label_selector: Some(LabelSelector {
            match_labels: Some(BTreeMap::from([
                (LABEL_CONTROLLER.to_owned(), mpc.name_any()),
                (LABEL_COMPONENT.to_owned(), "mpc".to_owned()),
                (LABEL_REVISION.to_owned(), revision.to_owned()),
            ])),
            ..LabelSelector::default()
        }),
        topology_key: "kubernetes.io/hostname".into(),
        ..PodAffinityTerm::default()
    };
    let affinity = spec.affinity.get_or_insert_with(Affinity::default);
    let anti = affinity.pod_anti_affinity.get_or_insert_with(PodAntiAffinity::default);
    match mpc.spec.standby.anti_affinity {
        AntiAffinity::Required => anti
            .required_during_scheduling_ignored_during_execution
            .get_or_insert_with(Vec::new)
            .push(term),
        AntiAffinity::Preferred => anti
            .preferred_during_scheduling_ignored_during_execution
            .get_or_insert_with(Vec::new)
            .push(WeightedPodAffinityTerm {
                weight: 100,
                pod_affinity_term: term,
            }),
    }
}

/// Whether a live MPC pod was made as a standby, from its label.
pub fn pod_is_standby(pod: &Pod) -> bool {
    pod.metadata
        .labels
        .as_ref()
        .and_then(|l| l.get(LABEL_STANDBY))
        .is_some_and(|v| v == "true")
}

/// The revision a live MPC pod runs, from its label.
pub fn pod_revision(pod: &Pod) -> Option<&str> {
    pod.metadata.labels.as_ref()?.get(LABEL_REVISION).map(String::as_str)
}

/// The slot of a live MPC pod, from its label.
pub fn pod_slot(pod: &Pod) -> Option<u16> {
    pod.metadata.labels.as_ref()?.get(LABEL_SLOT)?.parse().ok()
}

/// The spec hash a live ROS master pod was made from.
pub fn pod_spec_hash(pod: &Pod) -> Option<&str> {
    pod.metadata
        .annotations
        .as_ref()?
        .get(ANNOTATION_SPEC_HASH)
        .map(String::as_str)
}
