//! The failover benchmark (`make bench-failover`, not part of `make test`): one flight of
//! the simulated hummingbird on the local cluster through the faults of the commanding
//! controller, each `EDGE_MPC_BENCH_RUNS` times (10), first with a hot standby and then
//! without: kill -9 of its process, `kubectl delete pod --grace-period=0 --force`, and
//! SIGSTOP for 2 s then SIGCONT. For each fault it prints the longest time the UAV went
//! without a command (p50 and max over the runs, from every command's arrival on the UAV
//! side) beside the 1 s an autopilot waits (PX4 `COM_OF_LOSS_T`): `BENCH:` lines.
//!
//! Every kill -9 hits a container that has not crashed before (the kubelet delays the
//! restart of one that crashed within 10 minutes, 10 s more each time): with a standby the
//! killed pod, standing by after its restart, is replaced by a new one; without, a
//! configuration change hands command to a new pod first.

use std::net::{IpAddr, SocketAddr};
use std::time::Duration;

use edge_mpc_config::Duration as GoDuration;
use edge_mpc_e2e::*;
use edge_mpc_operator::crd::{MpcController, NoDataPolicy};
use kube::ResourceExt;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Fault {
    Kill,
    ForceDelete,
    Pause,
}

struct Bench {
    ns: TestNamespace,
    name: String,
    node: IpAddr,
    metrics_port: u16,
}

impl Bench {
    /// The one pod that reports `active`, its slot port, once the status names it too.
    async fn commander(&self, standby: bool) -> anyhow::Result<(String, u16)> {
        wait_for(
            Duration::from_secs(120),
            || async {
                let st = self.ns.status(&self.name).await?;
                let reports = controller_reports(&self.ns, &self.name, self.node, self.metrics_port).await?;
                let active: Vec<&(String, String, serde_json::Value)> =
                    reports.iter().filter(|(_, _, r)| r["role"] == "active").collect();
                let armed = st
                    .conditions
                    .iter()
                    .any(|c| c.type_ == "StandbyReady" && c.status == "True");
                let ready = st.conditions.iter().any(|c| c.type_ == "Ready" && c.status == "True");
                let ok = active.len() == 1
                    && ready
                    && (!standby || armed)
                    && (standby || reports.len() == 1)
                    && st.commanding.as_ref().is_some_and(|c| c.pod == active[0].0);
                if !ok {
                    return Ok(None);
                }
                let pods = mpc_pods(&self.ns, &self.name).await?;
                let slot: Option<u16> = pods
                    .iter()
                    .find(|p| p.name_any() == active[0].0)
                    .and_then(|p| p.labels().get("edgempc.io/slot").and_then(|v| v.parse().ok()));
                Ok(slot.map(|s| (active[0].0.clone(), self.metrics_port + s)))
            },
            || async { format!("one commander (standby {standby})\n{}", self.ns.describe().await) },
        )
        .await
    }

    /// Applies `fault` to the commander; returns when it was applied (unix s).
    async fn fault(&self, fault: Fault, pod: &str, port: u16) -> anyhow::Result<f64> {
        let pid = listening_pid(port)?.to_string();
        let at = unix_now();
        let signal = |sig: &str| -> anyhow::Result<()> {
            let ok = std::process::Command::new("kill").args([sig, &pid]).status()?;
            anyhow::ensure!(ok.success(), "kill {sig} {pid}");
            Ok(())
        };
        match fault {
            Fault::Kill => signal("-KILL")?,
            Fault::ForceDelete => {
                kubectl(&["-n", &self.ns.name, "delete", "pod", pod, "--grace-period=0", "--force"])?;
            }
            Fault::Pause => {
                signal("-STOP")?;
                tokio::time::sleep(Duration::from_secs(2)).await;
                signal("-CONT")?;
            }
        }
        Ok(at)
    }
}

fn spec(master_port: u16, metrics_port: u16) -> anyhow::Result<MpcController> {
    let mut mpc = example("circle", master_port, metrics_port)?;
    // Objectives a loaded 2-core machine meets: this is about who commands.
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
    mpc.spec.rollout.keep_previous = Some(GoDuration::from_secs(2));
    mpc.spec.standby.enabled = true;
    Ok(mpc)
}

#[tokio::test]
#[ignore = "a benchmark: make bench-failover"]
async fn failovers_and_restarts_measured_at_the_uav() -> anyhow::Result<()> {
    let runs = setting("EDGE_MPC_BENCH_RUNS", 10);
    let client = client().await?;
    install_crd(&client).await?;
    let Some(node) = reachable_node(&client).await? else {
        anyhow::bail!("the benchmark flies the simulator against the node's address: the node must be this machine");
    };
    let ns = TestNamespace::new(&client, "failover-bench").await?;
    let _operator = OperatorProcess::start(&ns.name, "bench")?;
    let (master_port, metrics_port) = free_ports();
    let mut mpc = spec(master_port, metrics_port)?;
    let name = mpc.name_any();
    apply(&ns, &mpc).await?;
    let live = wait_condition(&ns, &name, "Ready", "True", Duration::from_secs(180)).await?;
    let uri = live
        .status
        .and_then(|s| s.ros_master_uri)
        .unwrap_or_else(|| format!("http://{node}:{master_port}/"));
    let report = flight_report_dir("failover-bench");
    let _ = std::fs::remove_dir_all(&report);
    let flight = UavFlight::start(
        &uri,
        SocketAddr::new(node, metrics_port),
        &report,
        &["--trajectory", "circle", "--seed", "7"],
    )?;
    let b = Bench {
        ns,
        name: name.clone(),
        node,
        metrics_port,
    };
    let faults = [Fault::Kill, Fault::ForceDelete, Fault::Pause];
    let mut events: Vec<(bool, Fault, f64)> = Vec::new();
    let mut horizon = 100;
    for standby in [true, false] {
        if !standby {
            mpc.spec.standby.enabled = false;
            apply(&b.ns, &mpc).await?;
        }
        for fault in faults {
            for i in 0..runs {
                if fault == Fault::Kill && !standby {
                    // A new pod commands: a configuration change, pre-flown and handed over.
                    let before = b.ns.status(&b.name).await?.handovers;
                    horizon = if horizon == 100 { 90 } else { 100 };
                    mpc.spec.mpc.horizon = horizon;
                    apply(&b.ns, &mpc).await?;
                    wait_for(
                        Duration::from_secs(120),
                        || async { Ok((b.ns.status(&b.name).await?.handovers > before).then_some(())) },
                        || async { format!("a handover to a new pod\n{}", b.ns.describe().await) },
                    )
                    .await?;
                }
                let (pod, port) = b.commander(standby).await?;
                // A second of steady flight between faults.
                tokio::time::sleep(Duration::from_secs(1)).await;
                let at = b.fault(fault, &pod, port).await?;
                println!("fault {i}: {fault:?} of {pod} (standby {standby})");
                events.push((standby, fault, at));
                if fault == Fault::Kill && standby {
                    // The killed pod stands by once restarted: a new pod takes its place.
                    let (next, _) = b.commander(true).await?;
                    anyhow::ensure!(next != pod, "{pod} still commands after its kill");
                    kubectl(&["-n", &b.ns.name, "delete", "pod", &pod, "--wait=false"])?;
                    wait_for(
                        Duration::from_secs(120),
                        || async {
                            let st = b.ns.status(&b.name).await?;
                            let armed = st
                                .standby
                                .as_ref()
                                .is_some_and(|s| s.armed && s.pod.as_deref() != Some(pod.as_str()));
                            let ready = st
                                .conditions
                                .iter()
                                .any(|c| c.type_ == "StandbyReady" && c.status == "True");
                            Ok((armed && ready).then_some(()))
                        },
                        || async { format!("a new standby armed in place of {pod}\n{}", b.ns.describe().await) },
                    )
                    .await?;
                }
            }
        }
    }
    b.commander(false).await?;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let summary = flight.stop().await?;
    let started = flight_start(&report)?;
    println!(
        "BENCH: {} faults of the commanding controller in one flight of {:.0} s, N = 100 at 100 Hz, RotorS plant",
        events.len(),
        num(&summary, "duration_s")
    );
    println!("BENCH: | fault | standby | runs | longest gap at the UAV, p50 / max | seq back or twice |");
    // Each fault's window ends where the next begins.
    let ends: Vec<f64> = events.iter().skip(1).map(|e| e.2).chain([unix_now()]).collect();
    for standby in [true, false] {
        for fault in faults {
            let mut gaps = Vec::new();
            let mut anomalies = 0.0;
            for (k, (_, _, at)) in events
                .iter()
                .enumerate()
                .filter(|(_, (s, f, _))| *s == standby && *f == fault)
            {
                let from = at - started;
                let to = (ends[k] - started).min(from + 20.0);
                let g = command_gaps(&report, from, to)?;
                gaps.push(num(&g, "max_gap_ms"));
                anomalies += num(&g, "seq_regressions") + num(&g, "seq_duplicates");
            }
            let (p50, max) = quantiles(gaps.clone());
            println!(
                "BENCH: | {fault:?} | {} | {} | {p50:.0} / {max:.0} ms | {anomalies} |",
                if standby { "yes" } else { "no" },
                gaps.len()
            );
        }
    }
    println!("BENCH: | an autopilot's budget (PX4 COM_OF_LOSS_T) | | | 1000 ms | |");
    println!(
        "BENCH: failsafe engagements {}, tracking error max {} m",
        summary["failsafe_engagements"], summary["max_error_m"]
    );
    Ok(())
}
