//! Helpers for the end-to-end tests: a real cluster, fresh namespaces, the operator as a
//! process, and waits that explain themselves when they time out.
//!
//! The cluster is the one `KUBECONFIG` names (kind, microk8s, a real edge cluster) or,
//! when it is unset, the single-node cluster of `e2e/cluster`, brought up on first use.

pub mod uav_side;
pub use uav_side::*;

use std::net::{IpAddr, SocketAddr};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU16, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail, ensure};
use edge_mpc_operator::crd::{MpcController, MpcControllerStatus};
use k8s_openapi::api::core::v1::{Event, Namespace, Node, Pod};
use k8s_openapi::apiextensions_apiserver::pkg::apis::apiextensions::v1::CustomResourceDefinition;
use kube::api::{Api, DeleteParams, ListParams, Patch, PatchParams, PostParams};
use kube::config::{KubeConfigOptions, Kubeconfig};
use kube::{Client, Config, CustomResourceExt, ResourceExt};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Label on every namespace the suite creates.
pub const E2E_LABEL: &str = "edgempc.io/e2e";
const FIELD_MANAGER: &str = "edge-mpc-e2e";

/// The repository's root directory.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .unwrap_or_else(|_| PathBuf::from(".."))
}

/// The kubeconfig the suite uses: `KUBECONFIG`, or the local cluster's (started if needed).
pub fn kubeconfig_path() -> anyhow::Result<PathBuf> {
    static PATH: std::sync::OnceLock<Result<PathBuf, String>> = std::sync::OnceLock::new();
    PATH.get_or_init(|| {
        if let Some(path) = std::env::var_os("KUBECONFIG").filter(|p| !p.is_empty()) {
            return Ok(PathBuf::from(path));
        }
        let script = repo_root().join("e2e/cluster/cluster.sh");
        eprintln!(
            "KUBECONFIG is not set: bringing up the local cluster with {}",
            script.display()
        );
        let status = Command::new(&script)
            .arg("up")
            .stdout(Stdio::inherit())
            .stderr(Stdio::inherit())
            .status();
        match status {
            Ok(s) if s.success() => {}
            Ok(s) => return Err(format!("{} up exited with {s}", script.display())),
            Err(e) => return Err(format!("{}: {e}", script.display())),
        }
        let out = Command::new(&script)
            .arg("kubeconfig")
            .output()
            .map_err(|e| e.to_string())?;
        Ok(PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()))
    })
    .clone()
    .map_err(anyhow::Error::msg)
}

/// A client for the suite's cluster.
pub async fn client() -> anyhow::Result<Client> {
    let path = kubeconfig_path()?;
    let kubeconfig = Kubeconfig::read_from(&path).with_context(|| format!("reading {}", path.display()))?;
    let config = Config::from_custom_kubeconfig(kubeconfig, &KubeConfigOptions::default()).await?;
    Ok(Client::try_from(config)?)
}

/// Installs (server-side applies) the checked-in CRD and waits until it is Established.
pub async fn install_crd(client: &Client) -> anyhow::Result<()> {
    let path = repo_root().join("crds/mpccontroller.yaml");
    let crd: CustomResourceDefinition = serde_yaml_ng::from_str(&std::fs::read_to_string(&path)?)?;
    let api: Api<CustomResourceDefinition> = Api::all(client.clone());
    api.patch(
        &crd.name_any(),
        &PatchParams::apply(FIELD_MANAGER).force(),
        &Patch::Apply(&crd),
    )
    .await?;
    wait_for(
        Duration::from_secs(30),
        || async {
            let crd = api.get(MpcController::crd_name()).await?;
            let established = crd
                .status
                .and_then(|s| s.conditions)
                .is_some_and(|cs| cs.iter().any(|c| c.type_ == "Established" && c.status == "True"));
            Ok(established.then_some(()))
        },
        || async { "the MpcController CRD to be Established".to_owned() },
    )
    .await
}

/// A fresh namespace, labelled for the suite; deleted by [`TestNamespace::delete`].
#[derive(Clone)]
pub struct TestNamespace {
    pub name: String,
    pub client: Client,
    deleted: bool,
}

/// A test's namespace is deleted however the test ends (a failed assertion too): one left
/// behind keeps its controllers stepping at 100 Hz, and they load the machine for every
/// later test. `EDGE_MPC_E2E_KEEP=1` keeps it for a look after the test.
impl Drop for TestNamespace {
    fn drop(&mut self) {
        if self.deleted || std::env::var_os("EDGE_MPC_E2E_KEEP").is_some_and(|v| v == "1") {
            return;
        }
        let _ = kubectl(&["delete", "namespace", &self.name, "--wait=false"]);
    }
}

impl std::fmt::Debug for TestNamespace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TestNamespace")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl TestNamespace {
    pub async fn new(client: &Client, prefix: &str) -> anyhow::Result<Self> {
        let suffix: u32 = std::process::id() ^ (Instant::now().elapsed().subsec_nanos()) ^ rand_u32();
        let name = format!("e2e-{prefix}-{:06x}", suffix & 0xff_ffff);
        let ns: Namespace = serde_json::from_value(serde_json::json!({
            "apiVersion": "v1",
            "kind": "Namespace",
            "metadata": {"name": name, "labels": {E2E_LABEL: "true", "edgempc.io/controllers": "enabled"}},
        }))?;
        Api::<Namespace>::all(client.clone())
            .create(&PostParams::default(), &ns)
            .await?;
        let sa: Api<k8s_openapi::api::core::v1::ServiceAccount> = Api::namespaced(client.clone(), &name);
        // Pods are refused until the controller-manager has made the default ServiceAccount.
        wait_for(
            Duration::from_secs(60),
            || async { Ok(sa.get_opt("default").await?.map(|_| ())) },
            || async { format!("the default ServiceAccount of {name}") },
        )
        .await?;
        Ok(Self {
            name,
            client: client.clone(),
            deleted: false,
        })
    }

    pub fn api<K>(&self) -> Api<K>
    where
        K: kube::Resource<Scope = kube::core::NamespaceResourceScope, DynamicType = ()>,
    {
        Api::namespaced(self.client.clone(), &self.name)
    }

    /// The status of MpcController `name` (empty before the operator first wrote it).
    pub async fn status(&self, name: &str) -> anyhow::Result<MpcControllerStatus> {
        Ok(self
            .api::<MpcController>()
            .get_status(name)
            .await?
            .status
            .unwrap_or_default())
    }

    /// Deletes the namespace (and with it everything in it).
    pub async fn delete(mut self) -> anyhow::Result<()> {
        Api::<Namespace>::all(self.client.clone())
            .delete(&self.name, &DeleteParams::default())
            .await?;
        self.deleted = true;
        Ok(())
    }

    /// How many Events of this operator with `reason` the namespace holds.
    pub async fn operator_event_count(&self, reason: &str) -> usize {
        self.operator_events().await.iter().filter(|(r, _)| r == reason).count()
    }

    /// The namespace's events, oldest first, one line each.
    pub async fn events(&self) -> Vec<String> {
        let api: Api<Event> = self.api();
        let mut lines: Vec<(String, String)> = match api.list(&ListParams::default()).await {
            Ok(list) => list
                .items
                .into_iter()
                .map(|e| {
                    let when = e.last_timestamp.as_ref().map(|t| t.0.to_string()).unwrap_or_default();
                    let obj = format!(
                        "{}/{}",
                        e.involved_object.kind.unwrap_or_default(),
                        e.involved_object.name.unwrap_or_default()
                    );
                    (
                        when.clone(),
                        format!(
                            "{when} {} {obj} {}: {}",
                            e.type_.unwrap_or_default(),
                            e.reason.unwrap_or_default(),
                            e.message.unwrap_or_default()
                        ),
                    )
                })
                .collect(),
            Err(e) => vec![(String::new(), format!("(events unavailable: {e})"))],
        };
        lines.sort();
        lines.into_iter().map(|(_, l)| l).collect()
    }

    /// Events of `events.k8s.io/v1`, as the operator records them: (reason, note).
    pub async fn operator_events(&self) -> Vec<(String, String)> {
        let api: Api<k8s_openapi::api::events::v1::Event> = self.api();
        api.list(&ListParams::default())
            .await
            .map(|l| {
                l.items
                    .into_iter()
                    .map(|e| (e.reason.unwrap_or_default(), e.note.unwrap_or_default()))
                    .collect()
            })
            .unwrap_or_default()
    }

    /// What a failing wait prints: the MpcControllers' status, the pods and the events.
    pub async fn describe(&self) -> String {
        let mut out = format!("--- namespace {}\n", self.name);
        if let Ok(list) = self.api::<MpcController>().list(&ListParams::default()).await {
            for m in list {
                out += &format!(
                    "MpcController {} status: {}\n",
                    m.name_any(),
                    serde_json::to_string_pretty(&m.status).unwrap_or_default()
                );
            }
        }
        if let Ok(list) = self.api::<Pod>().list(&ListParams::default()).await {
            for p in list {
                let status = p.status.as_ref();
                out += &format!(
                    "Pod {} phase={:?} containers={}\n",
                    p.name_any(),
                    status.and_then(|s| s.phase.clone()),
                    serde_json::to_string(&status.and_then(|s| s.container_statuses.clone())).unwrap_or_default()
                );
            }
        }
        for line in self.events().await {
            out += &format!("event: {line}\n");
        }
        // The last lines of each MPC pod's log: its ROS links and what its loop saw.
        let pods = self.api::<Pod>();
        if let Ok(list) = pods
            .list(&ListParams::default().labels("app.kubernetes.io/component=mpc"))
            .await
        {
            for p in list {
                let params = kube::api::LogParams {
                    tail_lines: Some(40),
                    ..Default::default()
                };
                if let Ok(text) = pods.logs(&p.name_any(), &params).await {
                    out += &format!("--- log of pod {} (last 40 lines)\n{text}\n", p.name_any());
                }
            }
        }
        out
    }
}

fn rand_u32() -> u32 {
    let mut buf = [0u8; 4];
    if let Ok(mut f) = std::fs::File::open("/dev/urandom") {
        use std::io::Read;
        let _ = f.read_exact(&mut buf);
    }
    u32::from_le_bytes(buf)
}

/// Polls `check` every 250 ms until it returns `Some`, or fails after `timeout` with the
/// text of `explain` (the objects' status, the pods' events).
pub async fn wait_for<T, F, Fut, E, EFut>(timeout: Duration, mut check: F, explain: E) -> anyhow::Result<T>
where
    F: FnMut() -> Fut,
    Fut: Future<Output = anyhow::Result<Option<T>>>,
    E: FnOnce() -> EFut,
    EFut: Future<Output = String>,
{
    let deadline = Instant::now() + timeout;
    let mut last_error = None;
    loop {
        match check().await {
            Ok(Some(v)) => return Ok(v),
            Ok(None) => {}
            Err(e) => last_error = Some(e),
        }
        if Instant::now() > deadline {
            let why = explain().await;
            let err = last_error.map(|e| format!("\nlast error: {e:#}")).unwrap_or_default();
            bail!("timed out after {timeout:?} waiting for {why}{err}");
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

/// Waits until an MpcController has a condition of the given type and status.
pub async fn wait_condition(
    ns: &TestNamespace,
    name: &str,
    type_: &str,
    status: &str,
    timeout: Duration,
) -> anyhow::Result<MpcController> {
    let api = ns.api::<MpcController>();
    wait_for(
        timeout,
        || async {
            let mpc = api.get(name).await?;
            let ok = mpc
                .status
                .as_ref()
                .is_some_and(|s| s.conditions.iter().any(|c| c.type_ == type_ && c.status == status));
            Ok(ok.then_some(mpc))
        },
        || async { format!("MpcController {name} {type_}={status}\n{}", ns.describe().await) },
    )
    .await
}

/// Reads an example MpcController and gives it other ports, so tests can share a node.
pub fn example(name: &str, master_port: u16, metrics_port: u16) -> anyhow::Result<MpcController> {
    let path = repo_root().join("examples").join(format!("{name}.yaml"));
    let mut mpc: MpcController = serde_yaml_ng::from_str(&std::fs::read_to_string(&path)?)?;
    mpc.spec.ros_master.port = master_port;
    mpc.spec.controller.metrics_port = metrics_port;
    Ok(mpc)
}

/// Server-side applies an MpcController into a namespace.
pub async fn apply(ns: &TestNamespace, mpc: &MpcController) -> Result<MpcController, kube::Error> {
    let mut mpc = mpc.clone();
    mpc.metadata.namespace = Some(ns.name.clone());
    ns.api::<MpcController>()
        .patch(
            &mpc.name_any(),
            &PatchParams::apply(FIELD_MANAGER).force(),
            &Patch::Apply(&mpc),
        )
        .await
}

/// Port pairs (master, metrics) no other test of this run uses, in this test binary or in
/// another. The metrics port is the first of the MPC pods' slots (`metricsPort + slot`):
/// every one of them is free.
///
/// Each binary starting from the same port would hand the next binary's first test the
/// ports of the last one's, whose pods may still be terminating: a controller of a deleted
/// namespace then registers again with the new ROS master on its old port, under the same
/// node name, and the master drops the new controller's registrations.
pub fn free_ports() -> (u16, u16) {
    let slots = edge_mpc_operator::desired::SLOTS;
    loop {
        let i = next_port_index();
        let pair = (21311 + i, 29100 + i * slots);
        let free = |p: u16| std::net::TcpListener::bind(("0.0.0.0", p)).is_ok();
        if free(pair.0) && (0..slots).all(|s| free(pair.1 + s)) {
            return pair;
        }
    }
}

/// How many port pairs [`free_ports`] cycles through: master ports 21311-21710, metrics
/// ports 29100-31499 (6 slots each), below the ephemeral range (32768 on).
const PORT_PAIRS: u16 = 400;

/// The next index of this machine's port sequence: a counter in a file that every test
/// binary (and the next run) shares, under a file lock; without the file, this process's
/// own counter from an offset of its pid.
fn next_port_index() -> u16 {
    static LOCAL: AtomicU16 = AtomicU16::new(0);
    let shared = || -> std::io::Result<u16> {
        use std::io::{Read as _, Seek as _, Write as _};
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(std::env::temp_dir().join("edge-mpc-e2e-ports"))?;
        file.lock()?;
        let mut text = String::new();
        file.read_to_string(&mut text)?;
        let i = text.trim().parse::<u16>().unwrap_or(0) % PORT_PAIRS;
        file.set_len(0)?;
        file.rewind()?;
        write!(file, "{}", (i + 1) % PORT_PAIRS)?;
        Ok(i)
    };
    shared().unwrap_or_else(|_| {
        let start = (std::process::id() % u32::from(PORT_PAIRS)) as u16;
        (start + LOCAL.fetch_add(1, Ordering::Relaxed)) % PORT_PAIRS
    })
}

/// The MPC pods of an MpcController.
pub async fn mpc_pods(ns: &TestNamespace, name: &str) -> anyhow::Result<Vec<k8s_openapi::api::core::v1::Pod>> {
    let lp = kube::api::ListParams::default().labels(&format!(
        "edgempc.io/mpccontroller={name},app.kubernetes.io/component=mpc"
    ));
    Ok(ns.api::<k8s_openapi::api::core::v1::Pod>().list(&lp).await?.items)
}

/// The MPC pod that commands, as the status names it.
pub async fn commanding_pod(ns: &TestNamespace, name: &str) -> anyhow::Result<Option<k8s_openapi::api::core::v1::Pod>> {
    let mpc = ns.api::<edge_mpc_operator::crd::MpcController>().get(name).await?;
    let Some(pod) = mpc.status.and_then(|s| s.commanding).map(|c| c.pod) else {
        return Ok(None);
    };
    Ok(ns.api::<k8s_openapi::api::core::v1::Pod>().get_opt(&pod).await?)
}

/// The node's address when the simulator run here can reach hostNetwork pods on it: one of
/// this machine's (the local cluster), or one routed to from here (a kind node container on
/// this machine's podman network, a node on the same LAN), shown by connecting to the
/// kubelet's port on it. `None`, after printing why the caller skips, when it is neither.
/// With the environment variable `CI` set, an unreachable node is an error instead.
pub async fn reachable_node(client: &Client) -> anyhow::Result<Option<IpAddr>> {
    let node = node_ip(client).await?;
    if is_local_address(node) {
        return Ok(Some(node));
    }
    let kubelet = SocketAddr::new(node, KUBELET_PORT);
    let reached = tokio::time::timeout(Duration::from_secs(3), tokio::net::TcpStream::connect(kubelet)).await;
    let why = match reached {
        Ok(Ok(_)) => return Ok(Some(node)),
        Ok(Err(e)) => {
            format!("the node's address {node} cannot be reached from here (kubelet port {KUBELET_PORT}: {e})")
        }
        Err(_) => format!(
            "the node's address {node} cannot be reached from here (kubelet port {KUBELET_PORT}: no answer in 3 s)"
        ),
    };
    let why = format!("{why}, so the simulator cannot reach its hostNetwork pods");
    if std::env::var_os("CI").is_some() {
        bail!("{why}: CI is set, so this is a failure");
    }
    skipped(&why);
    Ok(None)
}

/// This machine's address on the route to `node` (found without sending anything): what a
/// ROS node run here advertises so that pods on that node reach it back (the node's own
/// address on the local cluster; the podman bridge's on kind).
pub fn address_towards(node: IpAddr) -> anyhow::Result<IpAddr> {
    let probe = std::net::UdpSocket::bind(SocketAddr::new(
        if node.is_ipv4() {
            std::net::Ipv4Addr::UNSPECIFIED.into()
        } else {
            std::net::Ipv6Addr::UNSPECIFIED.into()
        },
        0,
    ))?;
    probe.connect(SocketAddr::new(node, KUBELET_PORT))?;
    Ok(probe.local_addr()?.ip())
}

/// The port every kubelet serves its API on (the node's address, TLS).
const KUBELET_PORT: u16 = 10250;

/// Says SKIPPED where a person sees it: on the terminal's stderr itself, which the test
/// harness does not capture (it captures `println!` and `eprintln!` of passing tests).
pub fn skipped(why: &str) {
    let _ = std::io::Write::write_fmt(&mut std::io::stderr(), format_args!("SKIPPED: {why}\n"));
}

/// The kind cluster's script (`e2e/kind/kind.sh`) when the suite uses the kind cluster it
/// runs on this machine.
pub fn kind_cluster() -> Option<PathBuf> {
    let script = repo_root().join("e2e/kind/kind.sh");
    uses_cluster_of(&script).then_some(script)
}

/// Whether the suite runs on the cluster `e2e/cluster/cluster.sh` manages (no SKIPPED
/// line, no failure: for checks that only that cluster's set-up makes possible).
pub fn is_local_cluster() -> bool {
    uses_cluster_of(&repo_root().join("e2e/cluster/cluster.sh"))
}

/// Whether the kubeconfig `SCRIPT kubeconfig` prints is the suite's.
fn uses_cluster_of(script: &Path) -> bool {
    let Some(ours) = Command::new(script)
        .arg("kubeconfig")
        .stderr(std::process::Stdio::null())
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| {
            PathBuf::from(String::from_utf8_lossy(&o.stdout).trim())
                .canonicalize()
                .ok()
        })
    else {
        return false;
    };
    kubeconfig_path().ok().and_then(|p| p.canonicalize().ok()) == Some(ours)
}

/// The script that manages the suite's cluster's nodes: `SCRIPT restart containerd|kubelet`
/// (the containers left running) and `SCRIPT add-node|lose-node|remove-node` (a second
/// node, `<first node>-n2`): the local cluster's `cluster.sh`, or `e2e/kind/kind.sh` on the
/// kind cluster it runs here. `None`, after printing why the caller skips (the test
/// `needs` what), on any other cluster; with `CI` set, that is an error.
pub fn cluster_script(needs: &str) -> anyhow::Result<Option<PathBuf>> {
    if is_local_cluster() {
        return Ok(Some(repo_root().join("e2e/cluster/cluster.sh")));
    }
    if let Some(kind) = kind_cluster() {
        return Ok(Some(kind));
    }
    let why = format!(
        "the suite's cluster ({}) is neither the one e2e/cluster/cluster.sh nor the kind cluster e2e/kind/kind.sh runs, and this test {needs}",
        kubeconfig_path()?.display()
    );
    if std::env::var_os("CI").is_some() {
        bail!("{why}: CI is set, so this is a failure");
    }
    skipped(&why);
    Ok(None)
}

/// What [`cluster_script`] is for in the tests that add a node.
pub const ADDS_A_NODE: &str = "adds a second node to the running cluster and takes it away";

/// Where a flight named `name` writes its report: under `EDGE_MPC_FLIGHT_REPORTS`, or the
/// temporary directory.
pub fn flight_report_dir(name: &str) -> PathBuf {
    std::env::var_os("EDGE_MPC_FLIGHT_REPORTS")
        .map(PathBuf::from)
        .unwrap_or_else(std::env::temp_dir)
        .join(format!("edge-mpc-flight-{name}"))
}

/// Whether an address is one of this machine's (so a hostNetwork pod on that node is reachable on it).
pub fn is_local_address(ip: IpAddr) -> bool {
    std::net::TcpListener::bind(SocketAddr::new(ip, 0)).is_ok()
}

/// The InternalIP of the first node.
pub async fn node_ip(client: &Client) -> anyhow::Result<IpAddr> {
    let nodes = Api::<Node>::all(client.clone()).list(&ListParams::default()).await?;
    let addr = nodes
        .items
        .iter()
        .flat_map(|n| n.status.as_ref().and_then(|s| s.addresses.clone()).unwrap_or_default())
        .find(|a| a.type_ == "InternalIP")
        .context("no node has an InternalIP")?;
    Ok(addr.address.parse()?)
}

/// One HTTP/1.1 request; returns (status, body).
pub async fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    content_type: &str,
    body: &str,
) -> anyhow::Result<(u16, String)> {
    let mut stream = tokio::time::timeout(Duration::from_secs(3), tokio::net::TcpStream::connect(addr)).await??;
    let request = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(request.as_bytes()).await?;
    let mut response = Vec::new();
    tokio::time::timeout(Duration::from_secs(5), stream.read_to_end(&mut response)).await??;
    let text = String::from_utf8_lossy(&response).into_owned();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .context("no HTTP status")?;
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_owned())
        .unwrap_or_default();
    Ok((status, body))
}

/// Calls the ROS master's `getSystemState` over XML-RPC, as every ROS node does.
pub async fn ros_master_system_state(addr: SocketAddr) -> anyhow::Result<String> {
    let body = "<?xml version=\"1.0\"?><methodCall><methodName>getSystemState</methodName>\
                <params><param><value><string>/edge_mpc_e2e</string></value></param></params></methodCall>";
    let (status, body) = http(addr, "POST", "/RPC2", "text/xml", body).await?;
    if status != 200 {
        bail!("ROS master answered HTTP {status}: {body}");
    }
    Ok(body)
}

/// A binary of this workspace, built if needed: the debug profile, or the release one with
/// `EDGE_MPC_E2E_RELEASE=1`.
pub fn workspace_binary(package: &str, bin: &str) -> anyhow::Result<PathBuf> {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("target"));
    // Benchmarks (`make scale`) measure the optimised build: EDGE_MPC_E2E_RELEASE=1.
    let release = std::env::var("EDGE_MPC_E2E_RELEASE").is_ok_and(|v| v == "1");
    let path = target.join(if release { "release" } else { "debug" }).join(bin);
    let mut args = vec!["build", "-q", "-p", package, "--bin", bin];
    if release {
        args.push("--release");
    }
    let mut cargo = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    // What cargo sets for this test binary (its package's manifest, name, version) must not
    // reach the nested build: build scripts that track those variables (ring's) would
    // rebuild there, and again in the next top-level build.
    for (k, _) in std::env::vars_os().filter(|(k, _)| k.to_str().is_some_and(is_set_by_cargo_for_the_test)) {
        cargo.env_remove(k);
    }
    let status = cargo.args(&args).current_dir(repo_root()).status()?;
    if !status.success() || !path.exists() {
        bail!("could not build {}", path.display());
    }
    Ok(path)
}

/// An environment variable cargo sets for the test binary it runs (not one of cargo's
/// own settings, such as `CARGO_TARGET_DIR` or `CARGO_HOME`).
fn is_set_by_cargo_for_the_test(name: &str) -> bool {
    matches!(
        name,
        "CARGO_MANIFEST_DIR"
            | "CARGO_MANIFEST_PATH"
            | "CARGO_CRATE_NAME"
            | "CARGO_PRIMARY_PACKAGE"
            | "CARGO_TARGET_TMPDIR"
    ) || name.starts_with("CARGO_PKG_")
        || name.starts_with("CARGO_BIN_")
}

/// The operator binary of this workspace, built if needed.
pub fn operator_binary() -> anyhow::Result<PathBuf> {
    workspace_binary("edge-mpc-operator", "edge-mpc-operator")
}

/// The operator, run as a local process against the suite's cluster.
#[derive(Debug)]
pub struct OperatorProcess {
    child: Child,
    pub http: SocketAddr,
    pub log: PathBuf,
}

impl OperatorProcess {
    /// Starts an operator that reconciles one namespace and holds its lease there.
    pub fn start(ns: &str, identity: &str) -> anyhow::Result<Self> {
        Self::start_with_env(ns, identity, &[])
    }

    /// As [`OperatorProcess::start`], with extra environment variables (for example
    /// `EDGE_MPC_OPERATOR_FAILPOINT`).
    pub fn start_with_env(ns: &str, identity: &str, env: &[(&str, &str)]) -> anyhow::Result<Self> {
        let bin = operator_binary()?;
        let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        let http: SocketAddr = ([127, 0, 0, 1], port).into();
        let started = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis())
            .unwrap_or_default();
        let log = std::env::temp_dir().join(format!("edge-mpc-operator-{ns}-{identity}-{started}.log"));
        let file = std::fs::File::create(&log)?;
        let child = Command::new(bin)
            .args([
                "--http-addr",
                &http.to_string(),
                "--watch-namespace",
                ns,
                "--lease-namespace",
                ns,
                "--identity",
                identity,
            ])
            .env("KUBECONFIG", kubeconfig_path()?)
            .env("RUST_LOG", "info,edge_mpc_operator=debug")
            .envs(env.iter().copied())
            .stdout(file.try_clone()?)
            .stderr(file)
            .spawn()?;
        Ok(Self { child, http, log })
    }

    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The process's metrics text, or an error while it is not serving.
    pub async fn metrics(&self) -> anyhow::Result<String> {
        Ok(http(self.http, "GET", "/metrics", "text/plain", "").await?.1)
    }

    /// SIGTERM, then wait for exit; returns whether it exited cleanly.
    pub fn terminate(&mut self) -> anyhow::Result<bool> {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let deadline = Instant::now() + Duration::from_secs(15);
        while Instant::now() < deadline {
            if let Some(status) = self.child.try_wait()? {
                return Ok(status.success());
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        self.child.kill()?;
        Ok(false)
    }

    /// SIGKILL, as a crash or an evicted node would: no lease release, no cleanup.
    pub fn kill(&mut self) -> anyhow::Result<()> {
        self.child.kill()?;
        self.child.wait()?;
        Ok(())
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Waits up to `timeout` for the process to exit by itself; its exit status, if it did.
    pub async fn wait_exit(&mut self, timeout: Duration) -> anyhow::Result<Option<std::process::ExitStatus>> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait()? {
                return Ok(Some(status));
            }
            if Instant::now() > deadline {
                return Ok(None);
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for OperatorProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs kubectl against the suite's cluster (the local cluster's own kubectl when
/// `KUBECONFIG` is unset); returns its standard output.
pub fn kubectl(args: &[&str]) -> anyhow::Result<String> {
    let kubeconfig = kubeconfig_path()?;
    let mut cmd = if std::env::var_os("KUBECONFIG").is_some_and(|k| !k.is_empty()) {
        Command::new("kubectl")
    } else {
        let mut c = Command::new(repo_root().join("e2e/cluster/cluster.sh"));
        c.arg("kubectl");
        c
    };
    let out = cmd.args(args).env("KUBECONFIG", kubeconfig).output()?;
    if !out.status.success() {
        bail!("kubectl {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The pid of the process of this machine listening on TCP `port` (a host-network pod's
/// process is one of this machine's), from `ss -ltnpH`: in this machine's network
/// namespace (the local cluster's node), else in each kind node container's (entered with
/// `nsenter -n`, so the pid is this machine's and can be signalled from here).
pub fn listening_pid(port: u16) -> anyhow::Result<u32> {
    let mut seen = ss_listener(&[], port)?;
    if let Some(pid) = seen.0 {
        return Ok(pid);
    }
    if let Some(kind) = kind_cluster() {
        let out = Command::new(&kind).arg("node-pids").output()?;
        ensure!(
            out.status.success(),
            "{} node-pids: {}",
            kind.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        for node in String::from_utf8_lossy(&out.stdout).split_whitespace() {
            let (pid, text) = ss_listener(&["nsenter", "-t", node, "-n", "--"], port)?;
            if let Some(pid) = pid {
                return Ok(pid);
            }
            seen.1.push_str(&text);
        }
    }
    bail!("no process listens on port {port}: {}", seen.1)
}

/// TCP ports held open on the first node, where the suite's host-network pods listen, for
/// as long as this lives: bound by this process when the node is this machine, by a
/// process in the kind node container's network namespace (`nsenter -n`) on kind.
#[derive(Debug)]
pub enum HeldPorts {
    Here(Vec<std::net::TcpListener>),
    InNode(std::process::Child),
}

impl Drop for HeldPorts {
    fn drop(&mut self) {
        if let HeldPorts::InNode(child) = self {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Holds `ports` (those that can be bound) on the first node; see [`HeldPorts`].
pub fn hold_node_ports(ports: &[u16]) -> anyhow::Result<HeldPorts> {
    let Some(kind) = kind_cluster() else {
        return Ok(HeldPorts::Here(
            ports
                .iter()
                .filter_map(|p| std::net::TcpListener::bind(("0.0.0.0", *p)).ok())
                .collect(),
        ));
    };
    let out = Command::new(&kind).arg("node-pid").output()?;
    ensure!(out.status.success(), "{} node-pid failed", kind.display());
    let pid = String::from_utf8_lossy(&out.stdout).trim().to_owned();
    let list = ports.iter().map(|p| p.to_string()).collect::<Vec<_>>().join(",");
    let script = format!(
        "import socket, sys\nheld = []\nfor p in [{list}]:\n    s = socket.socket()\n    try:\n        s.bind(('0.0.0.0', p)); s.listen(1); held.append(s)\n    except OSError:\n        pass\nprint(len(held), flush=True)\nsys.stdin.read()\n"
    );
    let mut child = Command::new("nsenter")
        .args(["-t", &pid, "-n", "--", "python3", "-c", &script])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .context("nsenter (util-linux) and python3 hold the ports in the kind node")?;
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().context("the holder's stdout")?),
        &mut line,
    )?;
    ensure!(
        !line.trim().is_empty(),
        "the port holder in the kind node did not start"
    );
    Ok(HeldPorts::InNode(child))
}

/// `PREFIX... ss -ltnpH sport = :PORT`: the listener's pid if there is one, and what ss said.
fn ss_listener(prefix: &[&str], port: u16) -> anyhow::Result<(Option<u32>, String)> {
    let mut args: Vec<String> = prefix.iter().map(|s| s.to_string()).collect();
    args.extend(["ss".into(), "-ltnpH".into(), format!("sport = :{port}")]);
    let out = Command::new(&args[0])
        .args(&args[1..])
        .output()
        .with_context(|| format!("{} (iproute2, util-linux) is needed to find a pod's process", args[0]))?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let pid = text
        .split("pid=")
        .nth(1)
        .and_then(|rest| rest.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|pid| pid.parse().ok());
    Ok((pid, text))
}

/// The UAV simulator binary of this workspace (`examples/uav-sim`), built if needed.
pub fn uav_sim_binary() -> anyhow::Result<PathBuf> {
    workspace_binary("edge-mpc-uav-sim", "edge-mpc-uav-sim")
}

/// Flies the simulated UAV on this machine against a Ready MpcController's ROS master
/// (`edge-mpc-uav-sim fly ARGS --master-uri ... --controller-http ... --report DIR`) and
/// returns the report's `summary.json`. The simulator's output goes to `DIR/uav-sim.log`.
pub async fn fly_uav_sim(
    master_uri: &str,
    controller_http: SocketAddr,
    report: &Path,
    args: &[&str],
) -> anyhow::Result<serde_json::Value> {
    let bin = uav_sim_binary()?;
    std::fs::create_dir_all(report)?;
    let log = report.join("uav-sim.log");
    let mut cmd = uav_sim_command(&bin, master_uri, controller_http, report, args)?;
    let status = tokio::task::spawn_blocking(move || cmd.status()).await??;
    if !status.success() {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        bail!("edge-mpc-uav-sim exited with {status}:\n{text}");
    }
    let summary = std::fs::read_to_string(report.join("summary.json")).context("summary.json")?;
    Ok(serde_json::from_str(&summary)?)
}

/// `edge-mpc-uav-sim fly ARGS` against `master_uri`, its output into `report/uav-sim.log`.
fn uav_sim_command(
    bin: &Path,
    master_uri: &str,
    controller_http: SocketAddr,
    report: &Path,
    args: &[&str],
) -> anyhow::Result<Command> {
    let file = std::fs::File::create(report.join("uav-sim.log"))?;
    let mut cmd = Command::new(bin);
    cmd.arg("fly")
        .args(args)
        .args([
            "--master-uri",
            master_uri,
            "--controller-http",
            &controller_http.to_string(),
            "--connect-timeout",
            "30",
            "--quiet",
        ])
        .arg("--report")
        .arg(report)
        // The ROS client's link events (connected, refused, failed with why) go into the
        // log, so a flight whose links do not come up says which step failed.
        .env(
            "RUST_LOG",
            std::env::var("RUST_LOG").unwrap_or_else(|_| "warn,edge_mpc_ros=debug".into()),
        )
        .stdout(file.try_clone()?)
        .stderr(file);
    Ok(cmd)
}

/// The simulated UAV flying in the background until [`UavFlight::stop`]
/// (`edge-mpc-uav-sim fly --duration 0 ARGS`): a test changes the cluster while it flies
/// and ends the flight when it is done.
#[derive(Debug)]
pub struct UavFlight {
    child: Child,
    /// The report directory.
    pub report: PathBuf,
    /// When the process was started, s since the Unix epoch (the flight's t = 0 is later:
    /// the simulator first connects).
    pub spawned_unix_s: f64,
}

/// Now, s since the Unix epoch.
pub fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl UavFlight {
    /// Starts the simulator against a Ready MpcController's ROS master; its output goes to
    /// `report/uav-sim.log`.
    pub fn start(master_uri: &str, controller_http: SocketAddr, report: &Path, args: &[&str]) -> anyhow::Result<Self> {
        let bin = uav_sim_binary()?;
        let _ = std::fs::remove_dir_all(report);
        std::fs::create_dir_all(report)?;
        let args: Vec<&str> = args.iter().copied().chain(["--duration", "0"]).collect();
        let child = uav_sim_command(&bin, master_uri, controller_http, report, &args)?.spawn()?;
        Ok(Self {
            child,
            report: report.to_owned(),
            spawned_unix_s: unix_now(),
        })
    }

    /// The simulator's output so far.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(self.report.join("uav-sim.log")).unwrap_or_default()
    }

    /// An error with the simulator's output if it has exited (it should fly until stopped).
    pub fn check_flying(&mut self) -> anyhow::Result<()> {
        if let Some(status) = self.child.try_wait()? {
            bail!("edge-mpc-uav-sim exited with {status} mid-flight:\n{}", self.log_text());
        }
        Ok(())
    }

    /// An upper bound of the flight time now, s (from the process's start).
    pub fn flight_time_at_most(&self) -> f64 {
        unix_now() - self.spawned_unix_s
    }

    /// Ends the flight (SIGTERM: the simulator lands nothing, it writes its report) and
    /// returns the report's `summary.json`.
    pub async fn stop(mut self) -> anyhow::Result<serde_json::Value> {
        self.check_flying()?;
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let deadline = Instant::now() + Duration::from_secs(60);
        let status = loop {
            if let Some(s) = self.child.try_wait()? {
                break s;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                bail!("edge-mpc-uav-sim did not exit after SIGTERM:\n{}", self.log_text());
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        if !status.success() {
            bail!("edge-mpc-uav-sim exited with {status}:\n{}", self.log_text());
        }
        let summary = std::fs::read_to_string(self.report.join("summary.json")).context("summary.json")?;
        Ok(serde_json::from_str(&summary)?)
    }
}

impl Drop for UavFlight {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// How the commands arrived on the UAV in the window `[from, to]` of a recorded flight
/// (flight time, s): `edge-mpc-uav-sim gaps REPORT --from FROM --to TO`, its JSON.
pub fn command_gaps(report: &Path, from: f64, to: f64) -> anyhow::Result<serde_json::Value> {
    let out = Command::new(uav_sim_binary()?)
        .arg("gaps")
        .arg(report)
        // A window that begins before the flight's t = 0 (an event right as it started)
        // begins at 0: nothing arrived before.
        .args([
            format!("--from={:.3}", from.max(0.0)),
            format!("--to={:.3}", to.max(0.0)),
        ])
        .output()?;
    if !out.status.success() {
        bail!(
            "edge-mpc-uav-sim gaps {}: {}",
            report.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(serde_json::from_slice(&out.stdout)?)
}

/// Whether the status has condition `type_` with status `value`.
pub fn has_condition(status: &MpcControllerStatus, type_: &str, value: &str) -> bool {
    status.conditions.iter().any(|c| c.type_ == type_ && c.status == value)
}

/// Waits until the status of MpcController `name` satisfies `check`; the namespace's
/// description with `what` when it does not within `timeout`.
pub async fn wait_status(
    ns: &TestNamespace,
    name: &str,
    what: &str,
    timeout: Duration,
    check: impl Fn(&MpcControllerStatus) -> bool,
) -> anyhow::Result<MpcControllerStatus> {
    let check = &check;
    wait_for(
        timeout,
        || async move {
            let s = ns.status(name).await?;
            Ok(check(&s).then_some(s))
        },
        || async move { format!("{what}\n{}", ns.describe().await) },
    )
    .await
}

/// A number of a JSON object (NaN when missing), as the simulator's reports have them.
pub fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or(f64::NAN)
}

/// A benchmark's setting from the environment, or `default`.
pub fn setting(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// The median and the maximum (NaN for none).
pub fn quantiles(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    (v[(v.len() - 1) / 2], v[v.len() - 1])
}

#[cfg(test)]
mod tests {
    use super::is_set_by_cargo_for_the_test;

    #[test]
    fn the_test_packages_variables_leave_nested_builds_and_cargos_settings_stay() {
        // cargo runs this test with its package's variables, which a nested build must not see.
        assert!(std::env::var_os("CARGO_MANIFEST_DIR").is_some());
        for name in [
            "CARGO_MANIFEST_DIR",
            "CARGO_MANIFEST_PATH",
            "CARGO_PKG_NAME",
            "CARGO_PKG_VERSION",
            "CARGO_CRATE_NAME",
        ] {
            assert!(is_set_by_cargo_for_the_test(name), "{name}");
        }
        for name in [
            "CARGO",
            "CARGO_TARGET_DIR",
            "CARGO_HOME",
            "CARGO_BUILD_JOBS",
            "CARGO_PROFILE_DEV_DEBUG",
            "PATH",
        ] {
            assert!(!is_set_by_cargo_for_the_test(name), "{name}");
        }
    }
}
