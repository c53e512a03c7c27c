//! Who may get a host-network pod: the operator's own check of what
//! `deploy/admission-policy.yaml` refuses at admission (defence in depth: the policy may
//! not be installed), and the namespaces it serves. Pure: the settings, the MpcController
//! and its namespace's labels in, a refusal with what to do out.
//!
//! - A namespace opts in with a label (default `edgempc.io/controllers=enabled`); the
//!   operator makes nothing in another, and says how to opt in.
//! - A namespace that enforces Pod Security `baseline` or `restricted` refuses host
//!   networking: said instead of a loop of refused pods.
//! - Both images must come from an allowed repository (default: the project's own).
//! - Tolerating or selecting control-plane nodes is refused unless allowed.

use std::collections::BTreeMap;

use crate::crd::MpcController;

/// The label a namespace carries to be served, by default.
pub const DEFAULT_NAMESPACE_LABEL: (&str, &str) = ("edgempc.io/controllers", "enabled");
/// The repositories allowed by default: the project's own images.
pub const DEFAULT_ALLOWED_IMAGES: &[&str] = &["localhost/edge-mpc/controller", "localhost/edge-mpc/rosmaster"];
/// Taints (and labels) of control-plane nodes.
pub const CONTROL_PLANE_KEYS: &[&str] = &[
    "node-role.kubernetes.io/control-plane",
    "node-role.kubernetes.io/master",
];
/// The Pod Security label a namespace enforces a level with.
pub const POD_SECURITY_ENFORCE: &str = "pod-security.kubernetes.io/enforce";

/// The operator's settings.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Policy {
    /// The label (key, value) a namespace must carry; `None`: every namespace is served.
    pub namespace_label: Option<(String, String)>,
    /// Allowed repositories; one ending in `/` allows every repository below it.
    pub allowed_images: Vec<String>,
    /// Whether MpcControllers may tolerate or select control-plane nodes.
    pub allow_control_plane: bool,
}

impl Default for Policy {
    fn default() -> Self {
        Self {
            namespace_label: Some((DEFAULT_NAMESPACE_LABEL.0.into(), DEFAULT_NAMESPACE_LABEL.1.into())),
            allowed_images: DEFAULT_ALLOWED_IMAGES.iter().map(|s| (*s).to_owned()).collect(),
            allow_control_plane: false,
        }
    }
}

impl Policy {
    /// Reads `KEY=VALUE` (or empty: every namespace).
    pub fn parse_namespace_label(s: &str) -> Result<Option<(String, String)>, String> {
        let s = s.trim();
        if s.is_empty() {
            return Ok(None);
        }
        match s.split_once('=') {
            Some((k, v)) if !k.trim().is_empty() => Ok(Some((k.trim().to_owned(), v.trim().to_owned()))),
            _ => Err(format!("namespace label {s:?} is not KEY=VALUE")),
        }
    }

    /// Reads a comma-separated list of repositories.
    pub fn parse_images(s: &str) -> Vec<String> {
        s.split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(str::to_owned)
            .collect()
    }
}

/// Why the operator makes nothing of an MpcController: a one-word reason for the
/// conditions, and what to do.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Refusal {
    pub reason: &'static str,
    pub message: String,
}

/// The repository of an image reference: without `@digest`, and without a `:tag` after
/// the last `/` (a `:port` of the registry stays).
pub fn repository(image: &str) -> &str {
    let no_digest = image.split('@').next().unwrap_or(image);
    match (no_digest.rfind(':'), no_digest.rfind('/')) {
        (Some(colon), slash) if slash.is_none_or(|s| colon > s) => &no_digest[..colon],
        _ => no_digest,
    }
}

/// Whether `image` comes from an allowed repository.
pub fn image_allowed(policy: &Policy, image: &str) -> bool {
    let repo = repository(image);
    policy.allowed_images.iter().any(|a| {
        if a.ends_with('/') {
            image.split('@').next().unwrap_or(image).starts_with(a.as_str())
        } else {
            repo == a
        }
    })
}

/// Whether a namespace with `labels` is served.
pub fn namespace_served(policy: &Policy, labels: &BTreeMap<String, String>) -> Result<(), Refusal> {
    if let Some((k, v)) = &policy.namespace_label
        && labels.get(k) != Some(v)
    {
        return Err(Refusal {
            reason: "NamespaceNotEnabled",
            message: format!(
                "this namespace does not serve MpcControllers: the operator runs host-network pods only in namespaces labelled {k}={v}; a cluster admin opts it in with `kubectl label namespace NAMESPACE {k}={v}`"
            ),
        });
    }
    match labels.get(POD_SECURITY_ENFORCE).map(String::as_str) {
        Some(level @ ("baseline" | "restricted")) => Err(Refusal {
            reason: "PodSecurityForbids",
            message: format!(
                "this namespace enforces Pod Security {level} ({POD_SECURITY_ENFORCE}={level}), which refuses host networking: the ROS master and MPC pods need it (ROS1 peers reach each other on the node's address); run MpcControllers in a namespace at privileged, or label this one {POD_SECURITY_ENFORCE}=privileged"
            ),
        }),
        _ => Ok(()),
    }
}

/// Checks the images, tolerations and placement of an MpcController.
pub fn check(policy: &Policy, mpc: &MpcController) -> Result<(), Refusal> {
    for (field, image) in [
        ("spec.controller.image", &mpc.spec.controller.image),
        ("spec.rosMaster.image", &mpc.spec.ros_master.image),
    ] {
        if !image_allowed(policy, image) {
            return Err(Refusal {
                reason: "ImageNotAllowed",
                message: format!(
                    "{field} {image} is not allowed: the operator runs only the repositories {} (its --allowed-images, set by a cluster admin)",
                    policy.allowed_images.join(", ")
                ),
            });
        }
    }
    if policy.allow_control_plane {
        return Ok(());
    }
    let c = &mpc.spec.controller;
    let tolerates = c.tolerations.iter().flatten().any(|t| {
        let key = t.key.as_deref().unwrap_or("");
        CONTROL_PLANE_KEYS.contains(&key) || (t.operator.as_deref() == Some("Exists") && key.is_empty())
    });
    if tolerates {
        return Err(Refusal {
            reason: "ControlPlaneNotAllowed",
            message: "spec.controller.tolerations must not tolerate the control-plane taints (node-role.kubernetes.io/control-plane, or operator Exists without a key, which tolerates every taint): MpcController pods run on edge nodes (the operator's --allow-control-plane allows it)".into(),
        });
    }
    let selects = c
        .node_selector
        .iter()
        .flatten()
        .any(|(k, _)| CONTROL_PLANE_KEYS.contains(&k.as_str()))
        || c.affinity
            .as_ref()
            .and_then(|a| a.node_affinity.as_ref())
            .and_then(|n| n.required_during_scheduling_ignored_during_execution.as_ref())
            .is_some_and(|r| {
                r.node_selector_terms.iter().any(|term| {
                    term.match_expressions
                        .iter()
                        .flatten()
                        .any(|e| CONTROL_PLANE_KEYS.contains(&e.key.as_str()))
                })
            });
    if selects {
        return Err(Refusal {
            reason: "ControlPlaneNotAllowed",
            message: "spec.controller.nodeSelector and affinity must not select control-plane nodes (node-role.kubernetes.io/control-plane): MpcController pods run on edge nodes (the operator's --allow-control-plane allows it)".into(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mpc() -> MpcController {
        serde_json::from_value(serde_json::json!({
            "apiVersion": "edgempc.io/v1alpha1",
            "kind": "MpcController",
            "metadata": {"name": "m", "namespace": "lab"},
            "spec": {},
        }))
        .expect("an MpcController of defaults")
    }

    #[test]
    fn repositories_drop_the_tag_and_the_digest_but_keep_a_registry_port() {
        for (image, repo) in [
            ("localhost/edge-mpc/controller:0.1.0", "localhost/edge-mpc/controller"),
            ("localhost/edge-mpc/controller", "localhost/edge-mpc/controller"),
            ("registry:5000/edge/controller:1", "registry:5000/edge/controller"),
            ("registry:5000/edge/controller", "registry:5000/edge/controller"),
            ("example.org/c@sha256:abcd", "example.org/c"),
            ("example.org/c:1@sha256:abcd", "example.org/c"),
        ] {
            assert_eq!(repository(image), repo, "{image}");
        }
    }

    #[test]
    fn only_allowed_repositories_run() {
        let p = Policy::default();
        assert!(check(&p, &mpc()).is_ok(), "the defaults are the project's own images");
        let mut m = mpc();
        m.spec.controller.image = "docker.io/evil/miner:latest".into();
        let r = check(&p, &m).unwrap_err();
        assert_eq!(r.reason, "ImageNotAllowed");
        assert!(
            r.message.contains("spec.controller.image docker.io/evil/miner:latest"),
            "{}",
            r.message
        );
        let mut m = mpc();
        m.spec.ros_master.image = "localhost/edge-mpc/controller-evil:0.1.0".into();
        assert!(check(&p, &m).is_err(), "a repository is matched whole, not as a prefix");
        let p = Policy {
            allowed_images: Policy::parse_images("registry.example/edge/ , localhost/edge-mpc/rosmaster"),
            ..Policy::default()
        };
        let mut m = mpc();
        m.spec.controller.image = "registry.example/edge/controller:2".into();
        assert!(check(&p, &m).is_ok(), "a trailing / allows what is below it");
    }

    #[test]
    fn control_plane_tolerations_and_selectors_are_refused_unless_allowed() {
        let p = Policy::default();
        let tolerate = |key: Option<&str>, op: &str| {
            let mut m = mpc();
            m.spec.controller.tolerations = Some(vec![k8s_openapi::api::core::v1::Toleration {
                key: key.map(str::to_owned),
                operator: Some(op.into()),
                effect: Some("NoSchedule".into()),
                ..Default::default()
            }]);
            m
        };
        assert!(check(&p, &tolerate(Some("node-role.kubernetes.io/control-plane"), "Exists")).is_err());
        assert!(check(&p, &tolerate(None, "Exists")).is_err(), "tolerates every taint");
        assert!(check(&p, &tolerate(Some("edge"), "Exists")).is_ok());
        let mut m = mpc();
        m.spec.controller.node_selector = Some(BTreeMap::from([(CONTROL_PLANE_KEYS[0].into(), String::new())]));
        assert_eq!(check(&p, &m).unwrap_err().reason, "ControlPlaneNotAllowed");
        let allowed = Policy {
            allow_control_plane: true,
            ..Policy::default()
        };
        assert!(check(&allowed, &m).is_ok());
        assert!(check(&allowed, &tolerate(None, "Exists")).is_ok());
    }

    #[test]
    fn namespaces_opt_in_and_pod_security_is_said() {
        let p = Policy::default();
        let labels = |pairs: &[(&str, &str)]| {
            pairs
                .iter()
                .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
                .collect::<BTreeMap<_, _>>()
        };
        let r = namespace_served(&p, &labels(&[])).unwrap_err();
        assert_eq!(r.reason, "NamespaceNotEnabled");
        assert!(
            r.message
                .contains("kubectl label namespace NAMESPACE edgempc.io/controllers=enabled")
        );
        assert!(namespace_served(&p, &labels(&[("edgempc.io/controllers", "enabled")])).is_ok());
        let r = namespace_served(
            &p,
            &labels(&[
                ("edgempc.io/controllers", "enabled"),
                (POD_SECURITY_ENFORCE, "baseline"),
            ]),
        )
        .unwrap_err();
        assert_eq!(r.reason, "PodSecurityForbids");
        assert!(
            namespace_served(
                &p,
                &labels(&[
                    ("edgempc.io/controllers", "enabled"),
                    (POD_SECURITY_ENFORCE, "privileged")
                ])
            )
            .is_ok()
        );
        let every = Policy {
            namespace_label: Policy::parse_namespace_label("").unwrap(),
            ..Policy::default()
        };
        assert!(namespace_served(&every, &labels(&[])).is_ok());
        assert!(Policy::parse_namespace_label("novalue").is_err());
    }
}
