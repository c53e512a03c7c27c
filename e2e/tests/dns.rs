//! Cluster DNS on the real cluster, as the project's pods use it (`dnsPolicy:
//! ClusterFirstWithHostNet`): the kube-dns Service (CoreDNS on the local cluster) answers
//! for Services by name, and forwards names outside the cluster to the node's resolvers.
//!
//! | from | what | must resolve to |
//! |---|---|---|
//! | a hostNetwork pod (ClusterFirstWithHostNet) and a pod on the pod network | `NAME.NS.svc.cluster.local`, `NAME.NS.svc`, `NAME` of a ClusterIP Service | its cluster IP |
//! | both | `NAME.NS.svc.cluster.local` of a headless Service selecting the second pod | that pod's IP |
//! | both | a name the node's resolvers know (`EDGE_MPC_DNS_EXTERNAL_NAME`, default `deb.debian.org`, which CI's apt needs) | an address the node's own nameserver gives for it |
//! | the pod on the pod network, local cluster | the node's name (the node's own `/etc/hosts` says 127.0.0.1) | the node's InternalIP |
//!
//! Both pods must also have the kube-dns Service's address as their nameserver and the
//! namespace's search list. The second test does it all again with both pods on a second
//! node (`cluster.sh add-node` on the local cluster: a kubelet of its own, in its own
//! network namespace; `kind.sh add-node` on kind: another node container), removed after;
//! the node-name records are the local cluster's CoreDNS's, checked there only. Without a kube-dns Service the tests say SKIPPED, or fail
//! when `CI` is set; so do the forwarding checks when the node's nameserver does not answer
//! the external name itself, and the second-node test on a cluster neither `cluster.sh` nor
//! `kind.sh` runs. Prints `DNS:` lines with what was resolved.

use std::collections::BTreeMap;
use std::net::{IpAddr, Ipv4Addr, UdpSocket};
use std::time::Duration;

use anyhow::{Context as _, bail, ensure};
use edge_mpc_e2e::*;
use k8s_openapi::api::core::v1::{Node, Pod, Service};
use kube::api::{Api, DeleteParams, ListParams, PostParams};

/// Resolves each argument with the C library, as a program in the pod would
/// (getaddrinfo: /etc/hosts, then the nameserver with the search list), and prints JSON:
/// the pod's resolv.conf and, per name, its IPv4 addresses or the error.
const RESOLVE: &str = r#"
import json, socket, sys
out = {"resolv.conf": open("/etc/resolv.conf").read()}
for name in sys.argv[1:]:
    try:
        out[name] = sorted({a[4][0] for a in socket.getaddrinfo(name, None, socket.AF_INET)})
    except OSError as e:
        out[name] = "error: " + str(e)
print(json.dumps(out))
"#;

/// A prerequisite is missing: an error when `CI` is set, SKIPPED otherwise.
fn missing(why: &str) -> anyhow::Result<()> {
    if std::env::var_os("CI").is_some() {
        bail!("{why}: CI is set, so this is a failure");
    }
    skipped(why);
    Ok(())
}

/// A pod of the rosmaster image (Debian with python3) that waits to be exec'd into.
fn resolver_pod(name: &str, host_network: bool) -> anyhow::Result<Pod> {
    Ok(serde_json::from_value(serde_json::json!({
        "apiVersion": "v1",
        "kind": "Pod",
        "metadata": {"name": name, "labels": {"app.kubernetes.io/name": name}},
        "spec": {
            "hostNetwork": host_network,
            "dnsPolicy": if host_network { "ClusterFirstWithHostNet" } else { "ClusterFirst" },
            "automountServiceAccountToken": false,
            "terminationGracePeriodSeconds": 2,
            "securityContext": {"runAsNonRoot": true, "runAsUser": 65532, "runAsGroup": 65532},
            "containers": [{
                "name": "resolver",
                "image": "localhost/edge-mpc/rosmaster:0.1.0",
                "imagePullPolicy": "IfNotPresent",
                "command": ["python3", "-c",
                    "import signal, sys; signal.signal(signal.SIGTERM, lambda *_: sys.exit(0)); signal.pause()"],
                "securityContext": {
                    "readOnlyRootFilesystem": true,
                    "allowPrivilegeEscalation": false,
                    "capabilities": {"drop": ["ALL"]},
                },
            }],
        },
    }))?)
}

fn service(name: &str, selects: &str, headless: bool) -> anyhow::Result<Service> {
    let mut spec = serde_json::json!({
        "selector": {"app.kubernetes.io/name": selects},
        "ports": [{"name": "http", "port": 80, "protocol": "TCP"}],
    });
    if headless {
        spec["clusterIP"] = "None".into();
    }
    Ok(serde_json::from_value(serde_json::json!({
        "apiVersion": "v1",
        "kind": "Service",
        "metadata": {"name": name},
        "spec": spec,
    }))?)
}

/// The first nameserver of this machine's /etc/resolv.conf (the node's, on the local cluster).
fn host_nameserver() -> anyhow::Result<IpAddr> {
    let text = std::fs::read_to_string("/etc/resolv.conf")?;
    text.lines()
        .filter_map(|l| l.strip_prefix("nameserver"))
        .find_map(|ip| ip.trim().parse().ok())
        .context("no nameserver in /etc/resolv.conf")
}

/// The IPv4 addresses `server` answers for `name`: one A query over UDP, as a stub
/// resolver sends it (no search list, no /etc/hosts).
fn query_a(server: IpAddr, name: &str) -> anyhow::Result<Vec<Ipv4Addr>> {
    let id = (std::process::id() as u16) ^ 0x5a5a;
    let mut query = Vec::with_capacity(64);
    query.extend_from_slice(&id.to_be_bytes());
    query.extend_from_slice(&[0x01, 0x00, 0, 1, 0, 0, 0, 0, 0, 0]); // recursion desired, one question
    for label in name.trim_end_matches('.').split('.') {
        query.push(u8::try_from(label.len())?);
        query.extend_from_slice(label.as_bytes());
    }
    query.extend_from_slice(&[0, 0, 1, 0, 1]); // the root, type A, class IN
    let socket = UdpSocket::bind(("0.0.0.0", 0))?;
    socket.set_read_timeout(Some(Duration::from_secs(3)))?;
    socket.send_to(&query, (server, 53))?;
    let mut buf = [0u8; 1500];
    let (n, _) = socket.recv_from(&mut buf)?;
    let r = &buf[..n];
    ensure!(
        n >= 12 && r[..2] == id.to_be_bytes(),
        "{server} sent no answer to the query for {name}"
    );
    let rcode = r[3] & 0x0f;
    ensure!(rcode == 0, "{server} answered {name} with response code {rcode}");
    let count = |at: usize| usize::from(u16::from_be_bytes([r[at], r[at + 1]]));
    let skip_name = |mut at: usize| -> anyhow::Result<usize> {
        loop {
            let len = *r.get(at).context("truncated answer")?;
            if len == 0 {
                return Ok(at + 1);
            }
            if len & 0xc0 == 0xc0 {
                return Ok(at + 2);
            }
            at += usize::from(len) + 1;
        }
    };
    let mut at = 12;
    for _ in 0..count(4) {
        at = skip_name(at)? + 4;
    }
    let mut addrs = Vec::new();
    for _ in 0..count(6) {
        at = skip_name(at)?;
        let head = r.get(at..at + 10).context("truncated answer")?;
        let kind = u16::from_be_bytes([head[0], head[1]]);
        let len = usize::from(u16::from_be_bytes([head[8], head[9]]));
        at += 10;
        let data = r.get(at..at + len).context("truncated answer")?;
        if kind == 1 && len == 4 {
            addrs.push(Ipv4Addr::new(data[0], data[1], data[2], data[3]));
        }
        at += len;
    }
    Ok(addrs)
}

/// The InternalIP of node `name`.
async fn internal_ip(client: &kube::Client, name: &str) -> anyhow::Result<String> {
    let node = Api::<Node>::all(client.clone()).get(name).await?;
    node.status
        .and_then(|s| s.addresses)
        .unwrap_or_default()
        .into_iter()
        .find(|a| a.type_ == "InternalIP")
        .map(|a| a.address)
        .with_context(|| format!("node {name} has no InternalIP"))
}

/// What the pod's C library makes of each name (see [`RESOLVE`]).
fn resolve_in(ns: &str, pod: &str, names: &[String]) -> anyhow::Result<serde_json::Value> {
    let mut args = vec!["-n", ns, "exec", pod, "--", "python3", "-c", RESOLVE];
    args.extend(names.iter().map(String::as_str));
    Ok(serde_json::from_str(&kubectl(&args)?)?)
}

/// The cluster's DNS as the node sees it: the kube-dns Service's address, and what this
/// machine's own nameserver answers for a name outside the cluster (`None`, after saying
/// so, when it answers nothing: forwarding is then not checked).
struct ClusterDns {
    ip: String,
    external: String,
    upstream: Option<Vec<Ipv4Addr>>,
}

/// `None` (SKIPPED, or an error with `CI` set) when the cluster has no kube-dns Service.
async fn cluster_dns(client: &kube::Client) -> anyhow::Result<Option<ClusterDns>> {
    let services: Api<Service> = Api::namespaced(client.clone(), "kube-system");
    let Some(kube_dns) = services.get_opt("kube-dns").await? else {
        missing("the cluster has no kube-dns Service in kube-system (no cluster DNS)")?;
        return Ok(None);
    };
    let ip = kube_dns
        .spec
        .and_then(|s| s.cluster_ip)
        .context("kube-dns has no cluster IP")?;
    println!("DNS: kube-dns Service at {ip}");
    // What the node's own nameserver says of a name outside the cluster, asked directly.
    let external = std::env::var("EDGE_MPC_DNS_EXTERNAL_NAME").unwrap_or_else(|_| "deb.debian.org".into());
    let upstream = match host_nameserver().and_then(|server| Ok((server, query_a(server, &external)?))) {
        Ok((server, addrs)) if !addrs.is_empty() => {
            println!("DNS: this machine's nameserver {server}: {external} -> {addrs:?}");
            Some(addrs)
        }
        other => {
            let why = match other {
                Ok((server, _)) => format!("{server} has no address for {external}"),
                Err(e) => format!("{e:#}"),
            };
            missing(&format!(
                "forwarding is not checked: this machine's nameserver does not resolve {external} \
                 ({why}; EDGE_MPC_DNS_EXTERNAL_NAME names another)"
            ))?;
            None
        }
    };
    Ok(Some(ClusterDns { ip, external, upstream }))
}

/// In a fresh namespace: a hostNetwork pod (ClusterFirstWithHostNet) and a pod on the pod
/// network (on `node` if given), a ClusterIP and a headless Service selecting the second;
/// what each pod resolves, printed as `DNS:` lines headed `what`. Returns what is wrong.
async fn resolve_from_both_pods(
    client: &kube::Client,
    dns: &ClusterDns,
    node: Option<&str>,
    node_names: bool,
    what: &str,
) -> anyhow::Result<Vec<String>> {
    let ns = TestNamespace::new(client, "dns").await?;
    let pods: Api<Pod> = ns.api();
    for (name, host_network) in [("host-net", true), ("pod-net", false)] {
        let mut pod = resolver_pod(name, host_network)?;
        if let Some(spec) = pod.spec.as_mut() {
            spec.node_name = node.map(str::to_owned);
        }
        pods.create(&PostParams::default(), &pod).await?;
    }
    let svc: Api<Service> = ns.api();
    let target = svc
        .create(&PostParams::default(), &service("target", "pod-net", false)?)
        .await?;
    svc.create(&PostParams::default(), &service("target-headless", "pod-net", true)?)
        .await?;
    let target_ip = target
        .spec
        .and_then(|s| s.cluster_ip)
        .context("Service target has no cluster IP")?;

    let mut placed = BTreeMap::new();
    for name in ["host-net", "pod-net"] {
        let pod = wait_for(
            Duration::from_secs(120),
            || async {
                let p = pods.get(name).await?;
                let ready = p
                    .status
                    .as_ref()
                    .and_then(|s| s.conditions.as_ref())
                    .is_some_and(|cs| cs.iter().any(|c| c.type_ == "Ready" && c.status == "True"));
                Ok(ready.then_some(p))
            },
            || async { format!("pod {name} Ready\n{}", ns.describe().await) },
        )
        .await?;
        let status = pod.status.unwrap_or_default();
        placed.insert(
            name,
            (
                status.pod_ip.unwrap_or_default(),
                pod.spec.unwrap_or_default().node_name,
            ),
        );
    }
    let pod_net_ip = placed["pod-net"].0.clone();

    let expected: Vec<(String, Vec<String>)> = vec![
        (format!("target.{}.svc.cluster.local", ns.name), vec![target_ip.clone()]),
        (format!("target.{}.svc", ns.name), vec![target_ip.clone()]),
        ("target".into(), vec![target_ip.clone()]),
        (
            format!("target-headless.{}.svc.cluster.local", ns.name),
            vec![pod_net_ip],
        ),
    ];
    let search = format!("search {}.svc.cluster.local svc.cluster.local cluster.local", ns.name);

    let mut failures = Vec::new();
    for pod in ["host-net", "pod-net"] {
        let mut names: Vec<String> = expected.iter().map(|(n, _)| n.clone()).collect();
        names.push(dns.external.clone());
        let node_name = placed[pod].1.clone().unwrap_or_default();
        let node_ip = if node_names && pod == "pod-net" {
            names.push(node_name.clone());
            Some(internal_ip(client, &node_name).await?)
        } else {
            None
        };
        // A Service's records come with CoreDNS's next watch event, the headless one once
        // its EndpointSlice has the pod, a node's name once CoreDNS has reread its hosts
        // file: poll until every one is answered.
        let got = wait_for(
            Duration::from_secs(60),
            || async {
                let got = resolve_in(&ns.name, pod, &names)?;
                let all = expected
                    .iter()
                    .all(|(n, want)| got[n.as_str()] == serde_json::json!(want))
                    && node_ip
                        .as_ref()
                        .is_none_or(|ip| got[node_name.as_str()] == serde_json::json!([ip]));
                Ok(all.then_some(got))
            },
            || async {
                format!(
                    "the Service names to resolve in pod {pod}: {:?}",
                    resolve_in(&ns.name, pod, &names)
                )
            },
        )
        .await;
        let got = match got {
            Ok(got) => got,
            Err(e) => {
                failures.push(format!("{what}{pod}: {e:#}"));
                resolve_in(&ns.name, pod, &names).unwrap_or_default()
            }
        };
        let conf = got["resolv.conf"].as_str().unwrap_or_default();
        let conf_lines: Vec<&str> = conf.lines().filter(|l| !l.starts_with('#')).collect();
        println!(
            "DNS: {what}{pod} ({} on {node_name}) resolv.conf: {}",
            placed[pod].0,
            conf_lines.join("; ")
        );
        if !conf_lines.contains(&format!("nameserver {}", dns.ip).as_str()) || !conf.contains(&search) {
            failures.push(format!(
                "{what}{pod}: resolv.conf must name {} and say {search:?}: {conf:?}",
                dns.ip
            ));
        }
        for (name, want) in &expected {
            let answer = &got[name.as_str()];
            println!("DNS: {what}{pod}: {name} -> {answer}");
            if *answer != serde_json::json!(want) {
                failures.push(format!("{what}{pod}: {name} must resolve to {want:?}: {answer}"));
            }
        }
        if let Some(addrs) = &dns.upstream {
            let answer = &got[dns.external.as_str()];
            println!("DNS: {what}{pod}: {} -> {answer} (forwarded)", dns.external);
            let same = answer.as_array().is_some_and(|a| {
                a.iter()
                    .any(|ip| addrs.iter().any(|u| ip.as_str() == Some(&u.to_string())))
            });
            if !same {
                failures.push(format!(
                    "{what}{pod}: {} must resolve as this machine's nameserver does ({addrs:?}): {answer}",
                    dns.external
                ));
            }
        }
        if let Some(ip) = node_ip {
            let answer = &got[node_name.as_str()];
            println!("DNS: {what}{pod}: {node_name} -> {answer} (the node's name)");
            if *answer != serde_json::json!([ip]) {
                failures.push(format!(
                    "{what}{pod}: the node's name {node_name} must resolve to its InternalIP {ip}: {answer}"
                ));
            }
        }
    }
    if failures.is_empty() {
        // The pods go before the namespace, while their node (maybe the second) is there.
        pods.delete_collection(&DeleteParams::default(), &ListParams::default())
            .await?;
        wait_for(
            Duration::from_secs(60),
            || async { Ok(pods.list(&ListParams::default()).await?.items.is_empty().then_some(())) },
            || async { format!("the pods of {} to be gone", ns.name) },
        )
        .await?;
        ns.delete().await?;
    } else {
        failures.push(ns.describe().await);
    }
    Ok(failures)
}

/// The second node exists while one test of this binary runs (the other's pods could
/// land on it and lose it).
static NODES: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// The local cluster's second node while the test runs; removed on drop.
struct SecondNode(std::path::PathBuf);

impl Drop for SecondNode {
    fn drop(&mut self) {
        let _ = std::process::Command::new(&self.0).arg("remove-node").output();
    }
}

#[tokio::test]
async fn services_resolve_by_name_from_host_network_and_pod_network_pods_and_other_names_are_forwarded()
-> anyhow::Result<()> {
    let _nodes = NODES.lock().await;
    let client = client().await?;
    let Some(dns) = cluster_dns(&client).await? else {
        return Ok(());
    };
    // The node-name records are the local cluster's (its CoreDNS's node-hosts).
    let node_names = is_local_cluster();
    let failures = resolve_from_both_pods(&client, &dns, None, node_names, "").await?;
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    Ok(())
}

#[tokio::test]
async fn pods_on_a_second_node_resolve_through_the_same_kube_dns() -> anyhow::Result<()> {
    let _nodes = NODES.lock().await;
    let Some(script) = cluster_script(ADDS_A_NODE)? else {
        return Ok(());
    };
    let client = client().await?;
    let Some(dns) = cluster_dns(&client).await? else {
        return Ok(());
    };
    let first = kubectl(&["get", "nodes", "-o", "jsonpath={.items[0].metadata.name}"])?;
    let out = std::process::Command::new(&script).arg("add-node").output()?;
    let _second = SecondNode(script.clone());
    ensure!(
        out.status.success(),
        "{} add-node: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let n2 = format!("{}-n2", first.trim());
    let node_names = is_local_cluster();
    let failures = resolve_from_both_pods(&client, &dns, Some(&n2), node_names, "second node: ").await?;
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    Ok(())
}
