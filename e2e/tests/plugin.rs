//! `kubectl mpc` against the real cluster, as an operator of a flying UAV uses it: run by
//! kubectl itself (the binary on PATH as `kubectl-mpc`), with the simulated hummingbird
//! flying all along and its commands checked on the UAV's side at the end.
//!
//! One flight: `status` of the flying controller (text and JSON); `pause` while a spec
//! change waits (no pod made, the Paused condition says what waits), `promote` refused with
//! nothing under way; `resume`, then `promote` ends the pre-flight at once; `abort` of the
//! new revision under analysis hands command back to the stable one; `retry` flies it
//! again and `abort` stops its pre-flight; `history` shows the horizon change; `undo`
//! puts the first revision's configuration back into the spec.
//!
//! The outputs are printed on lines starting with `PLUGIN:` (the README's "Day 2" shows
//! them). The flight needs the node's address to be reachable from this machine;
//! elsewhere it is skipped, or fails when `CI` is set.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use edge_mpc_config::Duration as GoDuration;
use edge_mpc_e2e::*;
use edge_mpc_operator::crd::{MpcController, MpcControllerStatus};
use edge_mpc_operator::desired;
use kube::ResourceExt;

/// The UAV's command-loss failsafe is far above this; the largest gap a handover or the
/// machine's scheduling may leave (README, "Make-before-break rollouts").
const MAX_GAP_MS: f64 = 100.0;
/// The paper's tolerance per axis, m.
const TOLERANCE_M: f64 = 0.4;

/// What `kubectl mpc ARGS` printed, and whether it succeeded.
struct Run {
    ok: bool,
    stdout: String,
    stderr: String,
}

/// `kubectl mpc ARGS` against the suite's cluster with the plugin on PATH, not started.
fn kubectl_mpc_command(plugin: &Path, args: &[&str]) -> anyhow::Result<Command> {
    let dir = plugin.parent().expect("the binary's directory");
    let path = format!("{}:{}", dir.display(), std::env::var("PATH").unwrap_or_default());
    let kubeconfig = kubeconfig_path()?;
    // kubectl takes no flag before a plugin's name: the local cluster's kubectl is run
    // itself, with the kubeconfig in the environment.
    let kubectl = if std::env::var_os("KUBECONFIG").is_some_and(|k| !k.is_empty()) {
        PathBuf::from("kubectl")
    } else {
        let out = Command::new(repo_root().join("e2e/cluster/cluster.sh"))
            .args(["bin", "kubectl"])
            .output()?;
        anyhow::ensure!(
            out.status.success(),
            "cluster.sh bin kubectl: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
    };
    let mut cmd = Command::new(kubectl);
    cmd.arg("mpc")
        .args(args)
        .env("PATH", path)
        .env("KUBECONFIG", kubeconfig)
        .env("NO_COLOR", "1");
    Ok(cmd)
}

/// Runs `kubectl mpc ARGS` against the suite's cluster with the plugin on PATH.
fn kubectl_mpc(plugin: &Path, args: &[&str]) -> anyhow::Result<Run> {
    println!("PLUGIN: $ kubectl mpc {}", args.join(" "));
    let out = kubectl_mpc_command(plugin, args)?.output()?;
    let run = Run {
        ok: out.status.success(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    };
    for line in run.stdout.lines().chain(run.stderr.lines()) {
        println!("PLUGIN: {line}");
    }
    Ok(run)
}

/// `kubectl mpc ARGS`, which must succeed; its output.
fn ok(plugin: &Path, args: &[&str]) -> anyhow::Result<String> {
    let run = kubectl_mpc(plugin, args)?;
    anyhow::ensure!(run.ok, "kubectl mpc {} failed: {}", args.join(" "), run.stderr);
    Ok(run.stdout)
}

/// The circle example with SLOs evaluated every second over a 10 s window and short
/// analysis, pre-flight and keepPrevious periods (as the rollout flight uses).
fn config(master_port: u16, metrics_port: u16) -> anyhow::Result<MpcController> {
    let mut mpc = example("circle", master_port, metrics_port)?;
    let slo = &mut mpc.spec.slo;
    slo.execution_p99 = Some(GoDuration::from_millis(25));
    slo.uplink_p99 = Some(GoDuration::from_millis(50));
    slo.downlink_p99 = Some(GoDuration::from_millis(50));
    slo.deadline_miss_ratio = Some(0.10);
    slo.window = GoDuration::from_secs(10);
    slo.interval = GoDuration::from_secs(1);
    let rollout = &mut mpc.spec.rollout;
    rollout.analysis = GoDuration::from_secs(10);
    // Long enough that only a promote ends it within the test's wait.
    rollout.preflight = Some(GoDuration::from_secs(60));
    rollout.keep_previous = Some(GoDuration::from_secs(60));
    rollout.progress_deadline = GoDuration::from_secs(60);
    Ok(mpc)
}

fn condition_message(st: &MpcControllerStatus, type_: &str) -> String {
    st.conditions
        .iter()
        .find(|c| c.type_ == type_)
        .map(|c| format!("{} {}: {}", c.status, c.reason, c.message))
        .unwrap_or_default()
}

#[tokio::test]
async fn kubectl_mpc_operates_a_flying_controller() -> anyhow::Result<()> {
    let client = client().await?;
    install_crd(&client).await?;
    let Some(node) = reachable_node(&client).await? else {
        return Ok(());
    };
    let plugin = workspace_binary("kubectl-mpc", "kubectl-mpc")?;
    let ns = TestNamespace::new(&client, "plugin").await?;
    let (master_port, metrics_port) = free_ports();
    let _operator = OperatorProcess::start(&ns.name, "plugin")?;
    let first = config(master_port, metrics_port)?;
    let name = first.name_any();
    let n = ns.name.clone();
    let first_rev = desired::revision(&first).hash;

    // Who may run it: the built-in view and edit roles take deploy/rbac.yaml's
    // edge-mpc-view and edge-mpc-edit by aggregation.
    people_may_use_it(&n)?;

    // The first revision commands and becomes stable, the UAV flying.
    apply(&ns, &first).await?;
    let live = wait_condition(&ns, &name, "Ready", "True", Duration::from_secs(180)).await?;
    let uri = live
        .status
        .as_ref()
        .and_then(|st| st.ros_master_uri.clone())
        .unwrap_or_else(|| format!("http://{node}:{master_port}/"));
    let report = flight_report_dir("plugin");
    let mut flight = UavFlight::start(
        &uri,
        SocketAddr::new(node, metrics_port),
        &report,
        &["--trajectory", "circle", "--seed", "11"],
    )?;
    let flight_start = unix_now();
    wait_status(
        &ns,
        &name,
        "the first revision to become stable",
        Duration::from_secs(90),
        |st| st.stable_revision.as_deref() == Some(first_rev.as_str()) && st.current_revision == st.stable_revision,
    )
    .await?;

    // status: one screen of the flying controller.
    let screen = ok(&plugin, &["status", &name, "-n", &n])?;
    for want in [
        format!("MpcController {n}/{name}"),
        format!("commanding  {name}-mpc-{first_rev}"),
        "executionP99".to_owned(),
        "Pass".to_owned(),
        "HandedOver".to_owned(),
    ] {
        assert!(screen.contains(&want), "the screen shows {want:?}:\n{screen}");
    }
    let json: serde_json::Value = serde_json::from_str(&ok(&plugin, &["status", &name, "-n", &n, "-o", "json"])?)?;
    assert_eq!(json["currentRevision"], first_rev.as_str());
    assert_eq!(json["stableRevision"], first_rev.as_str());
    assert_eq!(json["pods"][0]["role"], "commanding");
    assert!(json["objectives"].as_array().is_some_and(|o| !o.is_empty()), "{json}");
    // --watch draws the screen again and again (separated by --- when piped).
    let mut watch = kubectl_mpc_command(&plugin, &["status", &name, "-n", &n, "--watch", "--interval", "1s"])?
        .stdout(std::process::Stdio::piped())
        .spawn()?;
    tokio::time::sleep(Duration::from_secs(4)).await;
    watch.kill()?;
    let watched = String::from_utf8_lossy(&watch.wait_with_output()?.stdout).into_owned();
    let screens = watched.matches("MpcController ").count();
    assert!(
        screens >= 2 && watched.contains("\n---\n"),
        "{screens} screens in 4 s:\n{watched}"
    );
    let refused = kubectl_mpc(&plugin, &["status", "no-such-controller", "-n", &n])?;
    assert!(!refused.ok && refused.stderr.contains("no MpcController no-such-controller"));

    // pause: a spec change waits, no pod is made, the condition says what waits.
    let out = ok(&plugin, &["pause", &name, "-n", &n])?;
    assert!(out.contains("Paused True"), "{out}");
    let pods_before: Vec<String> = mpc_pods(&ns, &name).await?.iter().map(|p| p.name_any()).collect();
    let mut second = first.clone();
    second.spec.mpc.horizon = 80;
    let second_rev = desired::revision(&second).hash;
    apply(&ns, &second).await?;
    let st = wait_status(
        &ns,
        &name,
        "the paused operator to see the new revision",
        Duration::from_secs(30),
        |st| {
            st.update_revision.as_deref() == Some(second_rev.as_str())
                && condition_message(st, "Paused").contains(&format!("start the pre-flight of revision {second_rev}"))
        },
    )
    .await?;
    assert_eq!(st.phase.as_deref(), Some("Paused"), "{st:#?}");
    tokio::time::sleep(Duration::from_secs(6)).await;
    let pods_after: Vec<String> = mpc_pods(&ns, &name).await?.iter().map(|p| p.name_any()).collect();
    assert_eq!(pods_after, pods_before, "no MPC pod made or deleted while paused");
    let st = ns.status(&name).await?;
    assert!(
        st.preflight.is_none() && st.current_revision.as_deref() == Some(first_rev.as_str()),
        "{st:#?}"
    );
    let screen = ok(&plugin, &["status", &name, "-n", &n])?;
    assert!(screen.contains("PAUSED"), "{screen}");

    // promote with nothing under way is refused with the reason, and writes nothing.
    let refused = kubectl_mpc(&plugin, &["promote", &name, "-n", &n])?;
    assert!(!refused.ok, "promote with nothing to promote must fail");
    assert!(refused.stderr.contains("nothing to promote"), "{}", refused.stderr);
    let live: MpcController = ns.api().get(&name).await?;
    assert!(!live.annotations().contains_key("edgempc.io/promote"));

    // resume: the pre-flight starts; promote ends it at once and command is handed over.
    ok(&plugin, &["resume", &name, "-n", &n])?;
    wait_status(
        &ns,
        &name,
        "the pre-flight of the second revision",
        Duration::from_secs(30),
        |st| st.preflight.as_ref().is_some_and(|p| p.revision == second_rev),
    )
    .await?;
    let out = ok(&plugin, &["promote", &name, "-n", &n])?;
    assert!(
        out.contains(&format!("the pre-flight of revision {second_rev} ends as passed")),
        "{out}"
    );
    let st = wait_status(
        &ns,
        &name,
        "command handed to the promoted revision",
        Duration::from_secs(45),
        |st| st.current_revision.as_deref() == Some(second_rev.as_str()),
    )
    .await?;
    let h = st.last_handover.clone().expect("the handover");
    assert_eq!((h.to.as_str(), h.reason.as_str()), (second_rev.as_str(), "Rollout"));
    assert_eq!(ns.operator_event_count("PromotedByHand").await, 1);

    // abort under analysis: command goes back to the stable revision at once.
    let out = ok(&plugin, &["abort", &name, "-n", &n])?;
    assert!(
        out.contains(&format!("rolled back to stable revision {first_rev}")),
        "{out}"
    );
    let st = wait_status(
        &ns,
        &name,
        "command back at the stable revision",
        Duration::from_secs(30),
        |st| st.current_revision.as_deref() == Some(first_rev.as_str()),
    )
    .await?;
    assert_eq!(st.failed_revision.as_deref(), Some(second_rev.as_str()));
    let rb = st.last_rollback.clone().expect("the rollback record");
    assert_eq!(
        (rb.from.as_str(), rb.to.as_str(), rb.reason.as_str()),
        (second_rev.as_str(), first_rev.as_str(), "Aborted")
    );
    assert_eq!(st.last_handover.as_ref().map(|h| h.reason.as_str()), Some("Rollback"));

    // retry: the failed revision flies again; abort stops its pre-flight, the stable one commands on.
    let out = ok(&plugin, &["retry", &name, "-n", &n])?;
    assert!(out.contains(&format!("revision {second_rev} is to fly again")), "{out}");
    wait_status(
        &ns,
        &name,
        "the retried revision's pre-flight",
        Duration::from_secs(30),
        |st| {
            st.failed_revision.is_none()
                && st
                    .preflight
                    .as_ref()
                    .is_some_and(|p| p.revision == second_rev && p.phase != "Failed")
        },
    )
    .await?;
    let out = ok(&plugin, &["abort", &name, "-n", &n])?;
    assert!(
        out.contains(&format!("the pre-flight of revision {second_rev} stops")),
        "{out}"
    );
    let st = wait_status(&ns, &name, "the aborted pre-flight", Duration::from_secs(30), |st| {
        st.failed_revision.as_deref() == Some(second_rev.as_str())
    })
    .await?;
    assert_eq!(st.current_revision.as_deref(), Some(first_rev.as_str()));
    assert!(
        st.preflight
            .as_ref()
            .and_then(|p| p.message.as_deref())
            .is_some_and(|m| m.contains("aborted by hand")),
        "{st:#?}"
    );
    assert_eq!(ns.operator_event_count("RolloutAbortedByHand").await, 1);
    assert_eq!(ns.operator_event_count("PreflightAbortedByHand").await, 1);
    let refused = kubectl_mpc(&plugin, &["abort", &name, "-n", &n])?;
    assert!(
        !refused.ok && refused.stderr.contains("nothing to abort"),
        "{}",
        refused.stderr
    );

    // history: both revisions, the horizon change, which failed.
    let out = ok(&plugin, &["history", &name, "-n", &n])?;
    assert!(out.contains("mpc.horizon: 100 -> 80"), "{out}");
    assert!(
        out.contains(&format!("revision 2 {second_rev}")) && out.contains("failed"),
        "{out}"
    );

    // undo: the first revision's configuration goes back into the spec.
    let out = ok(&plugin, &["undo", &name, "-n", &n])?;
    assert!(out.contains("now asks for revision 1's configuration"), "{out}");
    let live: MpcController = ns.api().get(&name).await?;
    assert_eq!(live.spec.mpc.horizon, 100);
    assert_eq!(desired::revision(&live).hash, first_rev);
    let st = wait_status(
        &ns,
        &name,
        "the undone spec's revision, commanding",
        Duration::from_secs(30),
        |st| {
            st.update_revision.as_deref() == Some(first_rev.as_str())
                && st.current_revision.as_deref() == Some(first_rev.as_str())
                && st.failed_revision.is_none()
                && has_condition(st, "Ready", "True")
        },
    )
    .await?;
    println!("PLUGIN: after the undo: {}", condition_message(&st, "Progressing"));
    let screen = ok(&plugin, &["status", &name, "-n", &n])?;
    assert!(
        screen.contains("Revisions    spec") && screen.contains(&format!("commanding {first_rev}")),
        "{screen}"
    );

    // On the UAV's side: commanded all along, on track.
    flight.check_flying()?;
    let ended = unix_now();
    let summary = flight.stop().await?;
    let g = command_gaps(&report, 1.0, ended - flight_start - 1.0)?;
    let max = num(&g, "max_gap_ms");
    println!(
        "PLUGIN: UAV side over the whole flight: {} commands, max gap {max:.1} ms, seq anomalies {} {} {}; summary {summary}",
        g["arrivals"], g["seq_duplicates"], g["seq_regressions"], g["seq_skips"]
    );
    assert!(
        max.is_finite() && max <= MAX_GAP_MS,
        "largest gap at the UAV {max} ms: {g}"
    );
    for k in ["seq_duplicates", "seq_regressions", "seq_skips"] {
        assert_eq!(g[k].as_u64(), Some(0), "{k}: two commanders? {g}");
    }
    let worst = summary["max_error_axis_m"].as_array().map_or(f64::NAN, |a| {
        a.iter().filter_map(serde_json::Value::as_f64).fold(0.0, f64::max)
    });
    assert_eq!(summary["failsafe_engagements"].as_u64(), Some(0), "{summary}");
    assert!(worst < TOLERANCE_M, "tracking: {summary}");
    ns.delete().await?;
    Ok(())
}

/// Applies deploy/rbac.yaml's roles for people, binds `view` and `edit` to two
/// ServiceAccounts of `ns`, and checks what each may do to MpcControllers.
fn people_may_use_it(ns: &str) -> anyhow::Result<()> {
    let rbac = std::fs::read_to_string(repo_root().join("deploy/rbac.yaml"))?;
    let roles: Vec<&str> = rbac
        .split("\n---\n")
        .filter(|d| d.contains("name: edge-mpc-view") || d.contains("name: edge-mpc-edit"))
        .collect();
    anyhow::ensure!(roles.len() == 2, "deploy/rbac.yaml has the two roles for people");
    let file = std::env::temp_dir().join(format!("edge-mpc-people-{ns}.yaml"));
    std::fs::write(&file, roles.join("\n---\n"))?;
    kubectl(&["apply", "-f", &file.to_string_lossy()])?;
    for (sa, role) in [("viewer", "view"), ("editor", "edit")] {
        kubectl(&["-n", ns, "create", "serviceaccount", sa])?;
        kubectl(&[
            "-n",
            ns,
            "create",
            "rolebinding",
            sa,
            "--clusterrole",
            role,
            &format!("--serviceaccount={ns}:{sa}"),
        ])?;
    }
    let can = |sa: &str, verb: &str| -> anyhow::Result<bool> {
        let who = format!("--as=system:serviceaccount:{ns}:{sa}");
        // `auth can-i` exits 1 for "no".
        Ok(
            kubectl(&["-n", ns, "auth", "can-i", verb, "mpccontrollers.edgempc.io", &who])
                .map(|o| o.trim() == "yes")
                .unwrap_or(false),
        )
    };
    // The aggregation controller fills the built-in roles in within moments.
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        let got = (can("viewer", "get")?, can("viewer", "patch")?, can("editor", "patch")?);
        if got == (true, false, true) {
            return Ok(());
        }
        anyhow::ensure!(
            std::time::Instant::now() < deadline,
            "viewer get, viewer patch, editor patch: want (true, false, true), got {got:?}"
        );
        std::thread::sleep(Duration::from_millis(500));
    }
}
