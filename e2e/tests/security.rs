//! Who may get a host-network pod, on the real cluster: namespaces opt in, images come
//! from allowed repositories, control-plane nodes are off limits; checked by the operator
//! (without the admission policy) and at admission by `deploy/admission-policy.yaml`,
//! acting as a ServiceAccount with only MpcController rights (`kubectl --as`).
//!
//! | case | who refuses | how it shows |
//! |---|---|---|
//! | a namespace that did not opt in | the operator | `NamespaceNotEnabled`, no pod; labelled, the pods come |
//! | a namespace enforcing Pod Security baseline | the operator | `PodSecurityForbids`, no pod |
//! | a foreign image, no policy installed | the operator | `ImageNotAllowed`, no pod |
//! | a control-plane toleration, no policy installed | the operator | `ControlPlaneNotAllowed`, no pod |
//! | a foreign image, as the namespace's editor | the admission policy | refused, with the allowed repositories |
//! | a control-plane toleration or node selector, as the editor | the admission policy | refused |
//! | the project's examples, as the editor | nobody | accepted |

use std::time::Duration;

use edge_mpc_e2e::*;
use edge_mpc_operator::crd::MpcController;
use k8s_openapi::api::core::v1::Namespace;
use kube::ResourceExt;
use kube::api::{Api, Patch, PatchParams};

/// The admission policy installed for the test, taken away however it ends.
struct PolicyInstalled;

impl Drop for PolicyInstalled {
    fn drop(&mut self) {
        let file = repo_root().join("deploy/admission-policy.yaml");
        let _ = kubectl(&["delete", "--ignore-not-found", "-f", &file.to_string_lossy()]);
    }
}

async fn label(client: &kube::Client, ns: &str, key: &str, value: Option<&str>) -> anyhow::Result<()> {
    let api: Api<Namespace> = Api::all(client.clone());
    let patch = serde_json::json!({"metadata": {"labels": {key: value}}});
    api.patch(ns, &PatchParams::default(), &Patch::Merge(&patch)).await?;
    Ok(())
}

/// Waits until the MpcController's Ready condition has `reason`, and checks no pod of it exists.
async fn refused_with(ns: &TestNamespace, name: &str, reason: &str, says: &str) -> anyhow::Result<()> {
    let st = wait_status(ns, name, reason, Duration::from_secs(60), |st| {
        st.conditions.iter().any(|c| c.type_ == "Ready" && c.reason == reason)
    })
    .await?;
    let c = st.conditions.iter().find(|c| c.type_ == "Degraded").expect("Degraded");
    println!("SECURITY: {name}: Degraded {} {}: {}", c.status, c.reason, c.message);
    anyhow::ensure!(c.status == "True" && c.message.contains(says), "{name}: {c:?}");
    // It stays that way: nothing is made.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let pods: Api<k8s_openapi::api::core::v1::Pod> = ns.api();
    let made: Vec<String> = pods
        .list(&Default::default())
        .await?
        .items
        .iter()
        .map(|p| p.name_any())
        .filter(|p| p.starts_with(name))
        .collect();
    anyhow::ensure!(made.is_empty(), "{name}: pods were made: {made:?}");
    Ok(())
}

fn renamed(mut mpc: MpcController, name: &str) -> MpcController {
    mpc.metadata.name = Some(name.into());
    mpc
}

/// `kubectl --as=SERVICEACCOUNT apply --dry-run=server -f` of an MpcController: what the
/// API server said, and whether it accepted it.
fn apply_as(ns: &str, sa: &str, mpc: &MpcController) -> anyhow::Result<(bool, String)> {
    let mut mpc = mpc.clone();
    mpc.metadata.namespace = Some(ns.into());
    let file = std::env::temp_dir().join(format!("edge-mpc-security-{ns}-{}.yaml", mpc.name_any()));
    std::fs::write(&file, serde_yaml_ng::to_string(&mpc)?)?;
    let who = format!("--as=system:serviceaccount:{ns}:{sa}");
    match kubectl(&["apply", "--dry-run=server", &who, "-f", &file.to_string_lossy()]) {
        Ok(out) => Ok((true, out)),
        Err(e) => Ok((false, e.to_string())),
    }
}

#[tokio::test]
async fn only_opted_in_namespaces_allowed_images_and_edge_nodes() -> anyhow::Result<()> {
    let client = client().await?;
    install_crd(&client).await?;
    let ns = TestNamespace::new(&client, "security").await?;
    let _operator = OperatorProcess::start(&ns.name, "security")?;
    let n = ns.name.clone();

    // The operator's own checks, with no admission policy installed.
    let (m, c) = free_ports();
    let mut foreign = renamed(example("circle", m, c)?, "foreign-image");
    foreign.spec.controller.image = "docker.io/someone/miner:latest".into();
    apply(&ns, &foreign).await?;
    refused_with(
        &ns,
        "foreign-image",
        "ImageNotAllowed",
        "docker.io/someone/miner:latest is not allowed",
    )
    .await?;
    let (m, c) = free_ports();
    let mut control_plane = renamed(example("circle", m, c)?, "control-plane");
    control_plane.spec.controller.tolerations = Some(vec![serde_json::from_value(serde_json::json!(
        {"key": "node-role.kubernetes.io/control-plane", "operator": "Exists", "effect": "NoSchedule"}
    ))?]);
    apply(&ns, &control_plane).await?;
    refused_with(&ns, "control-plane", "ControlPlaneNotAllowed", "control-plane taints").await?;

    // A namespace that did not opt in: nothing; labelled, the pods come.
    let other = TestNamespace::new(&client, "not-opted-in").await?;
    label(&client, &other.name, "edgempc.io/controllers", None).await?;
    let _other_operator = OperatorProcess::start(&other.name, "security-other")?;
    let (m, c) = free_ports();
    let example_mpc = example("circle", m, c)?;
    let name = example_mpc.name_any();
    apply(&other, &example_mpc).await?;
    refused_with(&other, &name, "NamespaceNotEnabled", "kubectl label namespace").await?;
    label(&client, &other.name, "edgempc.io/controllers", Some("enabled")).await?;
    wait_condition(&other, &name, "Ready", "True", Duration::from_secs(120)).await?;
    println!(
        "SECURITY: {}: labelled edgempc.io/controllers=enabled, Ready",
        other.name
    );
    other.delete().await?;

    // A namespace that enforces Pod Security baseline.
    let baseline = TestNamespace::new(&client, "baseline").await?;
    label(
        &client,
        &baseline.name,
        "pod-security.kubernetes.io/enforce",
        Some("baseline"),
    )
    .await?;
    let _baseline_operator = OperatorProcess::start(&baseline.name, "security-baseline")?;
    let (m, c) = free_ports();
    let mpc = example("circle", m, c)?;
    apply(&baseline, &mpc).await?;
    refused_with(
        &baseline,
        &mpc.name_any(),
        "PodSecurityForbids",
        "refuses host networking",
    )
    .await?;
    baseline.delete().await?;

    // At admission, as a ServiceAccount that may edit the namespace and nothing else.
    let rbac = std::fs::read_to_string(repo_root().join("deploy/rbac.yaml"))?;
    let roles: Vec<&str> = rbac
        .split("\n---\n")
        .filter(|d| d.contains("name: edge-mpc-edit"))
        .collect();
    let roles_file = std::env::temp_dir().join(format!("edge-mpc-security-roles-{n}.yaml"));
    std::fs::write(&roles_file, roles.join("\n---\n"))?;
    kubectl(&["apply", "-f", &roles_file.to_string_lossy()])?;
    kubectl(&["-n", &n, "create", "serviceaccount", "editor"])?;
    kubectl(&[
        "-n",
        &n,
        "create",
        "rolebinding",
        "editor",
        "--clusterrole",
        "edit",
        &format!("--serviceaccount={n}:editor"),
    ])?;
    kubectl(&[
        "create",
        "namespace",
        "edge-mpc-system",
        "--dry-run=client",
        "-o",
        "yaml",
    ])
    .and_then(|y| {
        let f = std::env::temp_dir().join("edge-mpc-system-ns.yaml");
        std::fs::write(&f, y)?;
        kubectl(&["apply", "-f", &f.to_string_lossy()])
    })?;
    let _policy = PolicyInstalled;
    kubectl(&[
        "apply",
        "-f",
        &repo_root().join("deploy/admission-policy.yaml").to_string_lossy(),
    ])?;

    // The examples go through (once the policy is in force: it compiles in a moment).
    let mut failures = Vec::new();
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    let (m, c) = free_ports();
    let mut refused_foreign = example("circle", m, c)?;
    refused_foreign.spec.controller.image = "docker.io/someone/miner:latest".into();
    loop {
        let (accepted, said) = apply_as(&n, "editor", &refused_foreign)?;
        if !accepted && said.contains("is not allowed") {
            println!("SECURITY: a foreign image as the editor: {}", said.trim());
            break;
        }
        if std::time::Instant::now() > deadline {
            // An upstream kube-apiserver bug (kubernetes/kubernetes#133827): once the
            // policy, its binding and its ConfigMap were deleted and created again
            // together, the API server finds no params until it restarts.
            let known = if said.contains("no params found") {
                " (kubernetes/kubernetes#133827: this API server had the policy installed and deleted before, and resolves its ConfigMap params again only after a restart; run on a fresh cluster, as make e2e-kind does)"
            } else {
                ""
            };
            failures.push(format!(
                "a foreign image as the editor was not refused by the policy: {said}{known}"
            ));
            break;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    for example_name in ["circle", "spiral", "helix"] {
        let (m, c) = free_ports();
        let (accepted, said) = apply_as(&n, "editor", &example(example_name, m, c)?)?;
        println!("SECURITY: examples/{example_name}.yaml as the editor: {}", said.trim());
        if !accepted {
            failures.push(format!("examples/{example_name}.yaml refused: {said}"));
        }
    }
    let mut master_image = example("circle", m, c)?;
    master_image.spec.ros_master.image = "docker.io/library/python:3".into();
    let mut tolerates_all = example("circle", m, c)?;
    tolerates_all.spec.controller.tolerations =
        Some(vec![serde_json::from_value(serde_json::json!({"operator": "Exists"}))?]);
    let mut selects_control_plane = example("circle", m, c)?;
    selects_control_plane.spec.controller.node_selector =
        Some([("node-role.kubernetes.io/control-plane".to_owned(), String::new())].into());
    for (what, mpc, says) in [
        ("a foreign ROS master image", &master_image, "is not allowed"),
        (
            "a toleration of every taint",
            &tolerates_all,
            "must not tolerate the control-plane taints",
        ),
        (
            "a control-plane node selector",
            &selects_control_plane,
            "must not select control-plane nodes",
        ),
        (
            "a control-plane toleration",
            &control_plane,
            "must not tolerate the control-plane taints",
        ),
    ] {
        let (accepted, said) = apply_as(&n, "editor", mpc)?;
        println!("SECURITY: {what} as the editor: {}", said.trim());
        if accepted || !said.contains(says) {
            failures.push(format!("{what}: want refused saying {says:?}, got {said}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    ns.delete().await?;
    Ok(())
}
