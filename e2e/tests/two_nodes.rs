//! The hot standby on two nodes: the cluster gets a second node for this test and loses
//! it again at the end (`cluster.sh add-node` on the local cluster: its own kubelet and
//! containerd in a network namespace at 10.250.0.2, so its host-network pods really live
//! elsewhere; `kind.sh add-node` on kind: a second node container). One flight of the simulated hummingbird, every command's arrival recorded:
//!
//! 1. `standby.antiAffinity: Required` on one schedulable node: the standby cannot be
//!    placed, and `StandbyReady` says why; with the second node it runs there.
//! 2. A failover across the nodes (the commander killed on the first node).
//! 3. The commander's node lost mid-flight (its network cut off, its kubelet, containerd
//!    and containers killed; on kind its container killed): the standby on the other node takes command within the
//!    failover bound; once Kubernetes calls the node not Ready, the operator makes a new
//!    standby (which, Required, waits for a node).
//! 4. Live migration: the node comes back, and a change of the MPC pods' placement
//!    (`controller.nodeSelector`) is pre-flown on the target node and handed over.
//!
//! Needs the cluster `e2e/cluster/cluster.sh` or `e2e/kind/kind.sh` runs (it adds the
//! node); elsewhere it says SKIPPED, or fails when `CI` is set. `NODES:` lines.

use std::collections::BTreeMap;
use std::net::{IpAddr, SocketAddr};
use std::path::{Path, PathBuf};
use std::time::Duration;

use edge_mpc_config::Duration as GoDuration;
use edge_mpc_e2e::*;
use edge_mpc_operator::crd::{AntiAffinity, MpcController, NoDataPolicy};
use kube::ResourceExt;

const TOLERANCE_M: f64 = 0.4;
/// The standby's silence in this flight: two kubelets and two containerds on two cores
/// delay a command by 30 ms at times, which the default of 3 periods takes for a dead
/// commander (a failover nobody needed: seen once).
const FAILOVER_AFTER_MS: u64 = 50;
/// A failover's gap at the UAV: the silence, the step that sees it, scheduling.
const FAILOVER_GAP_MS: f64 = FAILOVER_AFTER_MS as f64 + 10.0 + 20.0;
const JITTER_GAP_MS: f64 = 100.0;
const HANDOVER_GAP_MS: f64 = 15.0;

/// The second node while the test runs; removed on drop.
struct SecondNode {
    script: PathBuf,
    name: String,
}

impl SecondNode {
    fn run(script: &Path, what: &str) -> anyhow::Result<()> {
        let out = std::process::Command::new(script).arg(what).output()?;
        anyhow::ensure!(
            out.status.success(),
            "{} {what}: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        Ok(())
    }

    fn add(script: &Path, first: &str) -> anyhow::Result<Self> {
        Self::run(script, "add-node")?;
        Ok(Self {
            script: script.to_owned(),
            name: format!("{first}-n2"),
        })
    }

    fn lose(&self) -> anyhow::Result<()> {
        Self::run(&self.script, "lose-node")
    }

    fn remove(&self) -> anyhow::Result<()> {
        Self::run(&self.script, "remove-node")
    }
}

impl Drop for SecondNode {
    fn drop(&mut self) {
        let _ = self.remove();
    }
}

/// Where each MPC pod of `name` runs: pod -> node.
async fn placement(ns: &TestNamespace, name: &str) -> anyhow::Result<BTreeMap<String, String>> {
    Ok(mpc_pods(ns, name)
        .await?
        .iter()
        .filter(|p| p.metadata.deletion_timestamp.is_none())
        .map(|p| {
            (
                p.name_any(),
                p.spec.as_ref().and_then(|s| s.node_name.clone()).unwrap_or_default(),
            )
        })
        .collect())
}

/// The one pod reporting `active`, named by the status: (pod, node, its report).
async fn commander(
    ns: &TestNamespace,
    name: &str,
    node: IpAddr,
    metrics_port: u16,
) -> anyhow::Result<(String, String, serde_json::Value)> {
    wait_for(
        Duration::from_secs(30),
        || async {
            let st = ns.status(name).await?;
            let reports = controller_reports(ns, name, node, metrics_port).await?;
            let active: Vec<_> = reports.iter().filter(|(_, _, r)| r["role"] == "active").collect();
            let places = placement(ns, name).await?;
            Ok(
                (active.len() == 1 && st.commanding.as_ref().is_some_and(|c| c.pod == active[0].0)).then(|| {
                    let pod = active[0].0.clone();
                    (
                        pod.clone(),
                        places.get(&pod).cloned().unwrap_or_default(),
                        active[0].2.clone(),
                    )
                }),
            )
        },
        || async { format!("exactly one commander\n{}", ns.describe().await) },
    )
    .await
}

fn spec(master_port: u16, metrics_port: u16) -> anyhow::Result<MpcController> {
    let mut mpc = example("circle", master_port, metrics_port)?;
    let slo = &mut mpc.spec.slo;
    slo.execution_p99 = Some(GoDuration::from_millis(50));
    slo.uplink_p99 = Some(GoDuration::from_millis(100));
    slo.downlink_p99 = Some(GoDuration::from_millis(100));
    slo.deadline_miss_ratio = Some(0.25);
    slo.window = GoDuration::from_secs(5);
    slo.interval = GoDuration::from_secs(1);
    slo.min_samples = 100;
    slo.consecutive_breaches = 3;
    slo.no_data = NoDataPolicy::Inconclusive;
    mpc.spec.rollout.auto_rollback = false;
    mpc.spec.rollout.analysis = GoDuration::from_secs(3);
    mpc.spec.rollout.preflight = Some(GoDuration::from_secs(3));
    mpc.spec.rollout.keep_previous = Some(GoDuration::from_secs(3));
    mpc.spec.controller.log_level = "info,edge_mpc_ros=debug".into();
    mpc.spec.standby.enabled = true;
    mpc.spec.standby.anti_affinity = AntiAffinity::Required;
    mpc.spec.standby.failover_after = Some(GoDuration::from_millis(FAILOVER_AFTER_MS));
    Ok(mpc)
}

fn gaps(report: &Path, started: f64, from: f64, to: f64) -> anyhow::Result<serde_json::Value> {
    command_gaps(report, from - started, to - started)
}

#[tokio::test]
async fn a_standby_on_another_node_survives_the_loss_of_the_commanders_node_and_migration_hands_over()
-> anyhow::Result<()> {
    let Some(script) = cluster_script(ADDS_A_NODE)? else {
        return Ok(());
    };
    let client = client().await?;
    install_crd(&client).await?;
    let Some(node) = reachable_node(&client).await? else {
        return Ok(());
    };
    let first = kubectl(&["get", "nodes", "-o", "jsonpath={.items[0].metadata.name}"])?;
    let second = SecondNode::add(&script, first.trim())?;
    let first = first.trim().to_owned();
    let ns = TestNamespace::new(&client, "two-nodes").await?;
    let mut operator = OperatorProcess::start(&ns.name, "two-nodes")?;
    let (master_port, metrics_port) = free_ports();
    let mut mpc = spec(master_port, metrics_port)?;
    let name = mpc.name_any();

    // 1. Only the first node schedulable: the ROS master and the commander go there, and
    //    a Required standby cannot be placed; StandbyReady says why.
    kubectl(&["cordon", &second.name])?;
    apply(&ns, &mpc).await?;
    let live = wait_condition(&ns, &name, "Ready", "True", Duration::from_secs(180)).await?;
    let st = wait_status(
        &ns,
        &name,
        "a standby that cannot be placed",
        Duration::from_secs(60),
        |st| {
            st.conditions
                .iter()
                .any(|c| c.type_ == "StandbyReady" && c.status == "False" && c.message.contains("anti-affinity"))
        },
    )
    .await?;
    let why = st
        .conditions
        .iter()
        .find(|c| c.type_ == "StandbyReady")
        .map(|c| c.message.clone())
        .unwrap_or_default();
    println!("NODES: one schedulable node, Required: StandbyReady False: {why}");
    let uri = live
        .status
        .and_then(|s| s.ros_master_uri)
        .unwrap_or_else(|| format!("http://{node}:{master_port}/"));
    let report = flight_report_dir("two-nodes");
    let _ = std::fs::remove_dir_all(&report);
    let flight = UavFlight::start(
        &uri,
        SocketAddr::new(node, metrics_port),
        &report,
        &["--trajectory", "circle", "--seed", "7"],
    )?;
    // With the second node the standby runs there.
    kubectl(&["uncordon", &second.name])?;
    let st = wait_status(
        &ns,
        &name,
        "the standby armed on the second node",
        Duration::from_secs(90),
        |st| {
            has_condition(st, "StandbyReady", "True")
                && st.standby.as_ref().and_then(|b| b.node.as_deref()) == Some(second.name.as_str())
        },
    )
    .await?;
    let (active, active_node, _) = commander(&ns, &name, node, metrics_port).await?;
    assert_eq!(active_node, first, "the commander stayed on the first node");
    println!(
        "NODES: standby {} on {}, commander {active} on {active_node}",
        st.standby.as_ref().and_then(|b| b.pod.clone()).unwrap_or_default(),
        second.name
    );

    // 2. A failover across the nodes: the commander killed on the first node.
    let slot: u16 = mpc_pods(&ns, &name)
        .await?
        .iter()
        .find(|p| p.name_any() == active)
        .and_then(|p| p.labels().get("edgempc.io/slot").and_then(|v| v.parse().ok()))
        .ok_or_else(|| anyhow::anyhow!("no slot on {active}"))?;
    let pid = listening_pid(metrics_port + slot)?;
    let killed = unix_now();
    let ok = std::process::Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()?;
    anyhow::ensure!(ok.success(), "kill -KILL {pid}");
    wait_status(
        &ns,
        &name,
        "the failover to the second node",
        Duration::from_secs(30),
        |st| st.failovers == 1,
    )
    .await?;
    let (active, active_node, _) = commander(&ns, &name, node, metrics_port).await?;
    assert_eq!(active_node, second.name, "command moved to the second node");
    // The old commander's container restarted on the first node: the next standby.
    wait_status(
        &ns,
        &name,
        "a standby armed on the first node",
        Duration::from_secs(90),
        |st| {
            has_condition(st, "StandbyReady", "True")
                && st.standby.as_ref().and_then(|b| b.node.as_deref()) == Some(first.as_str())
        },
    )
    .await?;
    println!("NODES: failover to {active} on {active_node}; the restarted pod stands by on {first}");

    // 3. The commander's node lost.
    let lost = unix_now();
    second.lose()?;
    let st = wait_status(
        &ns,
        &name,
        "the failover off the lost node",
        Duration::from_secs(30),
        |st| st.failovers == 2,
    )
    .await?;
    let f = st.last_failover.clone().expect("lastFailover");
    let (survivor, survivor_node, _) = commander(&ns, &name, node, metrics_port).await?;
    assert_eq!(survivor_node, first);
    println!(
        "NODES: {} lost; {survivor} on {survivor_node} took command after {:.1} ms of silence (its gap {:?} ms)",
        second.name, f.silence_ms, f.gap_ms
    );
    // Kubernetes calls the node not Ready: the operator makes a new standby, which as
    // Required has no node to go to.
    let st = wait_status(&ns, &name, "a new standby asked for", Duration::from_secs(90), |st| {
        st.standby
            .as_ref()
            .is_some_and(|b| b.pod.is_some() && b.pod.as_deref() != Some(active.as_str()) && b.reason != "NoStatus")
    })
    .await?;
    let given_up = unix_now();
    let b = st.standby.clone().unwrap_or_default();
    println!(
        "NODES: {:.0} s after the loss the operator made standby {} ({}: {})",
        given_up - lost,
        b.pod.unwrap_or_default(),
        b.reason,
        b.message
    );

    // 4. The node back (a new kubelet), and a live migration onto it.
    second.remove()?;
    let second = SecondNode::add(&script, &first)?;
    wait_status(
        &ns,
        &name,
        "the standby armed on the new second node",
        Duration::from_secs(120),
        |st| {
            has_condition(st, "StandbyReady", "True")
                && st.standby.as_ref().and_then(|b| b.node.as_deref()) == Some(second.name.as_str())
        },
    )
    .await?;
    mpc.spec.standby.anti_affinity = AntiAffinity::Preferred;
    mpc.spec.controller.node_selector = Some(BTreeMap::from([(
        "kubernetes.io/hostname".to_owned(),
        second.name.clone(),
    )]));
    let migrated_rev = edge_mpc_operator::desired::revision(&mpc).hash;
    let asked = unix_now();
    apply(&ns, &mpc).await?;
    let st = wait_status(&ns, &name, "the migration's handover", Duration::from_secs(120), |st| {
        st.current_revision.as_deref() == Some(migrated_rev.as_str())
            && st
                .last_handover
                .as_ref()
                .is_some_and(|h| h.to == migrated_rev && h.completed_at.is_some())
    })
    .await?;
    let h = st.last_handover.clone().expect("lastHandover");
    let (moved, moved_node, report_now) = commander(&ns, &name, node, metrics_port).await?;
    assert_eq!(moved_node, second.name, "the commander runs on the target node");
    let switched = handover_at(&report_now, "incoming", h.term).unwrap_or(asked);
    println!(
        "NODES: live migration of {name} to {moved} on {moved_node}: pre-flown there and handed over {:.1} s after the spec change, \
         the controllers' gap {:?} ms",
        switched - asked,
        h.gap_ms
    );
    tokio::time::sleep(Duration::from_secs(3)).await;
    commander(&ns, &name, node, metrics_port).await?;

    let summary = flight.stop().await?;
    operator.terminate()?;
    let started = flight_start(&report)?;
    let arrived = arrivals(&report)?;
    let switch = switch_at(&arrived, switched).ok_or_else(|| anyhow::anyhow!("no switch at the migration"))?;
    for (what, from, to, bound) in [
        ("failover across nodes", killed - 1.0, killed + 3.0, FAILOVER_GAP_MS),
        ("node lost", lost - 1.0, lost + 3.0, FAILOVER_GAP_MS),
        ("node gone to new standby", lost + 3.0, given_up, JITTER_GAP_MS),
        ("migration", switched - 1.0, switched + 3.0, JITTER_GAP_MS),
    ] {
        let g = gaps(&report, started, from, to)?;
        println!(
            "NODES: {what}: at the UAV the largest gap {:.1} ms over {:.1} s, seq regressions {}, duplicates {}",
            num(&g, "max_gap_ms"),
            to - from,
            g["seq_regressions"],
            g["seq_duplicates"]
        );
        assert!(num(&g, "max_gap_ms") <= bound, "{what}: {g}");
        assert_eq!(
            (num(&g, "seq_regressions"), num(&g, "seq_duplicates")),
            (0.0, 0.0),
            "{what}: {g}"
        );
    }
    println!("NODES: migration switch at the UAV: {switch:?}");
    assert!(switch.gap_ms <= HANDOVER_GAP_MS, "migration gap {switch:?}");
    assert_eq!(num(&summary, "failsafe_engagements"), 0.0, "{summary}");
    assert!(num(&summary, "max_error_m") <= TOLERANCE_M, "{summary}");
    drop(second);
    Ok(())
}
