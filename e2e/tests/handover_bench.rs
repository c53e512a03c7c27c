//! The handover benchmark (`make bench-handover`, not part of `make test`): one flight of
//! the simulated hummingbird on the local cluster through 20 configuration changes
//! (pre-flight, handover) and 10 rollbacks (a revision that passes its pre-flight and
//! breaches once it commands, handed back to the previous one), every command's arrival
//! recorded on the UAV side. Prints the command gap around each handover (p50 and max
//! over the events), the time from a spec change to its handover and from a breach to
//! the hand-back, beside the 1 s an autopilot waits (PX4 `COM_OF_LOSS_T`).
//!
//! Settings: `EDGE_MPC_BENCH_HANDOVERS` (20), `EDGE_MPC_BENCH_ROLLBACKS` (10).

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use edge_mpc_config::Duration as GoDuration;
use edge_mpc_e2e::*;
use edge_mpc_operator::crd::MpcControllerStatus;
use kube::ResourceExt;

/// Seconds either side of a handover over which the command gaps are also summed up.
const AROUND_S: f64 = 1.0;

/// Waits until the last handover is one to a revision other than `from`, completed
/// after `after` handovers; returns the status.
async fn next_handover(ns: &TestNamespace, name: &str, count: u64, what: &str) -> anyhow::Result<MpcControllerStatus> {
    wait_for(
        Duration::from_secs(90),
        || async move {
            let s = ns.status(name).await?;
            Ok((s.handovers > count).then_some(s))
        },
        || async move { format!("{what}\n{}", ns.describe().await) },
    )
    .await
}

/// The instant the incoming controller of the last handover took command, as its own
/// `/status` says (s since the Unix epoch; `lastHandover.completedAt`, whole seconds, when
/// it cannot be read).
async fn switch_instant(
    ns: &TestNamespace,
    name: &str,
    node: std::net::IpAddr,
    metrics_port: u16,
    st: &MpcControllerStatus,
) -> anyhow::Result<f64> {
    let h = st.last_handover.clone().expect("a handover");
    let completed = h
        .completed_at
        .as_ref()
        .map_or(f64::NAN, |t| t.0.as_millisecond() as f64 / 1e3);
    let reports = controller_reports(ns, name, node, metrics_port).await?;
    Ok(reports
        .iter()
        .find(|(pod, _, _)| *pod == h.to_pod)
        .and_then(|(_, _, r)| handover_at(r, "incoming", h.term))
        .unwrap_or(completed))
}

#[tokio::test]
#[ignore = "a benchmark: make bench-handover"]
async fn handovers_and_rollbacks_measured_at_the_uav() -> anyhow::Result<()> {
    let handovers = setting("EDGE_MPC_BENCH_HANDOVERS", 20);
    let rollbacks = setting("EDGE_MPC_BENCH_ROLLBACKS", 10);
    let client = client().await?;
    install_crd(&client).await?;
    let Some(node) = reachable_node(&client).await? else {
        anyhow::bail!("the benchmark flies the simulator against the node's address: the node must be this machine");
    };
    let ns = TestNamespace::new(&client, "handover-bench").await?;
    let operator = OperatorProcess::start(&ns.name, "bench")?;
    let (master_port, metrics_port) = free_ports();
    let mut mpc = example("circle", master_port, metrics_port)?;
    let name = mpc.name_any();
    // Short periods so the benchmark fits; objectives a loaded 2-core node meets, and a
    // downlink objective the injected 30 ms downlink delay keeps (loose) or breaks (tight).
    let slo = &mut mpc.spec.slo;
    // (10 ms failed a shadow's pre-flight at 12.9 ms on this machine: as in rollback.rs.)
    slo.execution_p99 = Some(GoDuration::from_millis(25));
    slo.uplink_p99 = Some(GoDuration::from_millis(50));
    slo.downlink_p99 = Some(GoDuration::from_millis(100));
    slo.deadline_miss_ratio = Some(0.10);
    slo.window = GoDuration::from_secs(3);
    slo.interval = GoDuration::from_secs(1);
    slo.min_samples = 150;
    slo.consecutive_breaches = 2;
    mpc.spec.rollout.analysis = GoDuration::from_secs(3);
    mpc.spec.rollout.preflight = Some(GoDuration::from_secs(3));
    mpc.spec.rollout.keep_previous = Some(GoDuration::from_secs(60));
    apply(&ns, &mpc).await?;
    let live = wait_condition(&ns, &name, "Ready", "True", Duration::from_secs(180)).await?;
    let uri = live
        .status
        .and_then(|s| s.ros_master_uri)
        .unwrap_or_else(|| format!("http://{node}:{master_port}/"));
    let report = flight_report_dir("handover-bench");
    let _ = std::fs::remove_dir_all(&report);
    let seconds = (30 + handovers * 8 + rollbacks * 14).to_string();
    let flight = {
        let (uri, dir, seconds) = (uri.clone(), report.clone(), seconds.clone());
        let controller = SocketAddr::new(node, metrics_port);
        tokio::spawn(async move {
            fly_uav_sim(
                &uri,
                controller,
                &dir,
                &[
                    "--trajectory",
                    "circle",
                    "--duration",
                    &seconds,
                    "--seed",
                    "7",
                    "--downlink-delay",
                    "fixed:30ms",
                ],
            )
            .await
        })
    };
    wait_for(
        Duration::from_secs(120),
        || async {
            let s = ns.status(&name).await?;
            Ok((s.stable_revision.is_some() && s.stable_revision == s.current_revision).then_some(()))
        },
        || async { format!("the first revision to become stable\n{}", ns.describe().await) },
    )
    .await?;

    // Configuration changes: the horizon alternates between 90 and 100.
    let mut changes = Vec::new(); // (spec change, handover completed), unix seconds
    for i in 0..handovers {
        let before = ns.status(&name).await?.handovers;
        mpc.spec.mpc.horizon = if i % 2 == 0 { 90 } else { 100 };
        let asked = unix_now();
        let started = Instant::now();
        apply(&ns, &mpc).await?;
        let s = next_handover(&ns, &name, before, &format!("handover {i}")).await?;
        let done = asked + started.elapsed().as_secs_f64();
        let h = s.last_handover.clone().expect("a handover");
        let at = switch_instant(&ns, &name, node, metrics_port, &s).await?;
        let at = if at.is_finite() { at } else { done };
        println!(
            "handover {i}: {} -> {} gap (incoming) {:?} ms after {:.1} s",
            h.from.unwrap_or_default(),
            h.to,
            h.gap_ms,
            at - asked
        );
        changes.push((asked, at));
        // Let the new revision settle (its analysis) before the next change.
        tokio::time::sleep(Duration::from_secs(1)).await;
    }

    // Rollbacks: a revision that passes its pre-flight (a shadow has no downlink) and
    // breaches the tightened downlink objective once it commands.
    let stable = wait_for(
        Duration::from_secs(60),
        || async {
            let s = ns.status(&name).await?;
            Ok(s.stable_revision
                .clone()
                .filter(|st| s.current_revision.as_ref() == Some(st)))
        },
        || async { format!("the last revision to become stable\n{}", ns.describe().await) },
    )
    .await?;
    let mut backs = Vec::new(); // (breach began, handed back), unix seconds
    for j in 0..rollbacks {
        let before = ns.status(&name).await?;
        let mut bad = mpc.clone();
        bad.spec.mpc.horizon = 80 + j as u32;
        bad.spec.slo.downlink_p99 = Some(GoDuration::from_millis(20));
        apply(&ns, &bad).await?;
        let s = wait_for(
            Duration::from_secs(120),
            || async {
                let s = ns.status(&name).await?;
                let back = s.handovers >= before.handovers + 2
                    && s.current_revision.as_deref() == Some(stable.as_str())
                    && s.last_rollback
                        .as_ref()
                        .is_some_and(|r| Some(&r.time) != before.last_rollback.as_ref().map(|r| &r.time));
                Ok(back.then_some(s))
            },
            || async { format!("rollback {j}\n{}", ns.describe().await) },
        )
        .await?;
        let rb = s.last_rollback.clone().expect("a rollback");
        let h = s.last_handover.clone().expect("the hand-back");
        let t = |t: &k8s_openapi::apimachinery::pkg::apis::meta::v1::Time| {
            t.0.as_second() as f64 + f64::from(t.0.subsec_nanosecond()) * 1e-9
        };
        let breach = rb.breach_started_at.as_ref().map_or(t(&rb.time), t);
        let back = switch_instant(&ns, &name, node, metrics_port, &s).await?;
        let back = if back.is_finite() { back } else { t(&rb.time) };
        println!(
            "rollback {j}: {} -> {} ({}), gap (incoming) {:?} ms, {:.1} s after the breach began",
            rb.from,
            rb.to,
            rb.message,
            h.gap_ms,
            back - breach
        );
        backs.push((back, back - breach));
        // The spec goes back to the stable revision's, so the next bad one is a change.
        apply(&ns, &mpc).await?;
        tokio::time::sleep(Duration::from_secs(2)).await;
    }

    let summary = flight.await??;
    let started = flight_start(&report)?;
    let arr = arrivals(&report)?;
    anyhow::ensure!(arr.len() > 1000, "the UAV got {} commands", arr.len());
    // At each switch: the gap the UAV saw there, the seq continuing by one, and the
    // command gaps of the two seconds around it.
    let at_switch = |at_unix: f64| -> anyhow::Result<(Option<Switch>, serde_json::Value)> {
        let around = command_gaps(&report, at_unix - started - AROUND_S, at_unix - started + AROUND_S)?;
        Ok((switch_at(&arr, at_unix), around))
    };
    let handover_sw = changes
        .iter()
        .map(|&(_, at)| at_switch(at))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let rollback_sw = backs
        .iter()
        .map(|&(at, _)| at_switch(at))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let gap = |v: &[(Option<Switch>, serde_json::Value)]| -> Vec<f64> {
        v.iter().map(|(s, _)| s.map_or(f64::INFINITY, |s| s.gap_ms)).collect()
    };
    let around_max = |v: &[(Option<Switch>, serde_json::Value)]| -> Vec<f64> {
        v.iter()
            .map(|(_, g)| g["max_gap_ms"].as_f64().unwrap_or(f64::INFINITY))
            .collect()
    };
    let (g50, gmax) = quantiles(gap(&handover_sw));
    let (a50, amax) = quantiles(around_max(&handover_sw));
    let (t50, tmax) = quantiles(changes.iter().map(|&(a, b)| b - a).collect());
    let (r50, rmax) = quantiles(gap(&rollback_sw));
    let (ra50, ramax) = quantiles(around_max(&rollback_sw));
    let (b50, bmax) = quantiles(backs.iter().map(|&(_, d)| d).collect());
    let whole = command_gaps(&report, 0.0, f64::MAX)?;
    println!(
        "BENCH: | | events | gap at the switch, p50 / max (ms) | largest gap within 1 s of it, p50 / max (ms) | time, p50 / max (s) |"
    );
    println!("BENCH: |---|---|---|---|---|");
    println!(
        "BENCH: | handover after a spec change | {} | {g50:.1} / {gmax:.1} | {a50:.1} / {amax:.1} | spec change to handover {t50:.1} / {tmax:.1} |",
        changes.len()
    );
    println!(
        "BENCH: | rollback (hand-back) | {} | {r50:.1} / {rmax:.1} | {ra50:.1} / {ramax:.1} | breach to handed back {b50:.1} / {bmax:.1} |",
        backs.len()
    );
    println!(
        "BENCH: whole flight: {} commands, gap p50 {} / p99 {} / max {} ms, doubled {}, seq duplicates {} regressions {} skips {}; an autopilot gives up after 1000 ms; flight {summary}",
        whole["arrivals"],
        whole["p50_gap_ms"],
        whole["p99_gap_ms"],
        whole["max_gap_ms"],
        whole["doubled"],
        whole["seq_duplicates"],
        whole["seq_regressions"],
        whole["seq_skips"],
    );
    let broken: Vec<String> = handover_sw
        .iter()
        .chain(&rollback_sw)
        .filter(|(s, g)| {
            s.is_none_or(|s| s.seq_after != s.seq_before + 1)
                || ["doubled", "seq_duplicates", "seq_regressions", "seq_skips"]
                    .iter()
                    .any(|k| g[*k].as_u64() != Some(0))
        })
        .map(|(s, g)| format!("{s:?} {g}"))
        .collect();
    anyhow::ensure!(
        broken.is_empty(),
        "a switch not found, two commands in one period or a seq anomaly around a handover: {broken:?}"
    );
    anyhow::ensure!(
        gmax.max(rmax).max(amax).max(ramax) < 1000.0,
        "a handover left the UAV without a command for {} ms",
        gmax.max(rmax).max(amax).max(ramax)
    );
    drop(operator);
    ns.delete().await
}
