//! MpcControllers the API server accepts but that cannot run, on the real cluster: each
//! must have a status that says why and what to change, with the scheduler's or the API
//! server's own words, instead of "not ready yet". One table, all applied at once to one
//! operator; each case waits for its words in a condition.
//!
//! | case | what stops it | where it must show |
//! |---|---|---|
//! | a nodeSelector no node has | the scheduler: the ROS master pod (it takes the selector) stays Pending | Ready, Degraded |
//! | a ROS master port another MpcController's master holds | the scheduler: no free host port | Ready, Degraded |
//! | a metrics port another MpcController's MPC pod holds | the scheduler: the MPC pod stays Pending | Degraded |
//! | an affinity the API server refuses (operator `Near`) | the API server refuses the MPC pod | Degraded, Ready, an Event CreateRefused |
//! | a toleration the API server refuses (operator `Sometimes`) | the API server refuses the ROS master pod (it takes the tolerations) | Degraded, Ready |

use std::collections::BTreeMap;
use std::time::Duration;

use edge_mpc_e2e::*;
use edge_mpc_operator::crd::MpcController;
use kube::ResourceExt;

struct Case {
    what: &'static str,
    mpc: MpcController,
    /// The condition that must say it, and words it must contain.
    condition: &'static str,
    says: Vec<&'static str>,
}

fn named(mut mpc: MpcController, name: &str) -> MpcController {
    mpc.metadata.name = Some(name.into());
    mpc
}

#[tokio::test]
async fn what_cannot_run_says_why_in_the_status() -> anyhow::Result<()> {
    let client = client().await?;
    install_crd(&client).await?;
    let ns = TestNamespace::new(&client, "refusals").await?;
    let _operator = OperatorProcess::start(&ns.name, "refusals")?;

    // One that runs and holds its ports, for the two clashes.
    let (holder_master, holder_metrics) = free_ports();
    let holder = named(example("circle", holder_master, holder_metrics)?, "holder");
    apply(&ns, &holder).await?;
    wait_condition(&ns, "holder", "Ready", "True", Duration::from_secs(180)).await?;

    let mut cases = Vec::new();
    let (m, c) = free_ports();
    let mut nowhere = named(example("circle", m, c)?, "nowhere");
    nowhere.spec.controller.node_selector = Some(BTreeMap::from([("edgempc.io/no-such-label".into(), "x".into())]));
    cases.push(Case {
        what: "a nodeSelector no node has",
        mpc: nowhere,
        condition: "Degraded",
        says: vec!["ROS master pod", "Unschedulable", "node affinity/selector"],
    });
    let (_, c) = free_ports();
    cases.push(Case {
        what: "the ROS master port of another MpcController",
        mpc: named(example("circle", holder_master, c)?, "master-port-taken"),
        condition: "Degraded",
        says: vec!["Unschedulable", "free ports"],
    });
    let (m, _) = free_ports();
    cases.push(Case {
        what: "the metrics port of another MpcController",
        mpc: named(example("circle", m, holder_metrics)?, "metrics-port-taken"),
        condition: "Degraded",
        says: vec!["MPC pod", "Unschedulable", "free ports"],
    });
    let (m, c) = free_ports();
    let mut refused = named(example("circle", m, c)?, "refused-mpc-pod");
    refused.spec.controller.affinity = Some(serde_json::from_value(serde_json::json!({
        "nodeAffinity": {"requiredDuringSchedulingIgnoredDuringExecution": {"nodeSelectorTerms": [
            {"matchExpressions": [{"key": "kubernetes.io/hostname", "operator": "Near", "values": ["vm"]}]}
        ]}}
    }))?);
    cases.push(Case {
        what: "an affinity the API server refuses",
        mpc: refused,
        condition: "Degraded",
        says: vec!["the API server refused MPC pod", "Near", "fix spec.controller"],
    });
    let (m, c) = free_ports();
    let mut refused = named(example("circle", m, c)?, "refused-master-pod");
    refused.spec.controller.tolerations = Some(vec![serde_json::from_value(serde_json::json!(
        {"key": "edge", "operator": "Sometimes", "effect": "NoSchedule"}
    ))?]);
    cases.push(Case {
        what: "a toleration the API server refuses (the master takes it too)",
        mpc: refused,
        condition: "Degraded",
        says: vec!["the API server refused ROS master pod", "Sometimes"],
    });

    for case in &cases {
        apply(&ns, &case.mpc).await?;
    }
    let mut failures = Vec::new();
    for case in &cases {
        let name = case.mpc.name_any();
        let got = wait_status(&ns, &name, case.what, Duration::from_secs(90), |st| {
            st.conditions
                .iter()
                .any(|c| c.type_ == case.condition && case.says.iter().all(|w| c.message.contains(w)))
        })
        .await;
        match got {
            Ok(st) => {
                let c = st
                    .conditions
                    .iter()
                    .find(|c| c.type_ == case.condition)
                    .expect("the condition");
                println!(
                    "REFUSAL: {}: {} {} {}: {}",
                    case.what, c.type_, c.status, c.reason, c.message
                );
                let ready = st.conditions.iter().find(|c| c.type_ == "Ready").expect("Ready");
                println!(
                    "REFUSAL: {}: Ready {} {}: {}",
                    case.what, ready.status, ready.reason, ready.message
                );
                if ready.status != "False" || !ready.message.contains(case.says[0]) {
                    failures.push(format!(
                        "{}: Ready must be False and say {:?}: {} {}",
                        case.what, case.says[0], ready.status, ready.message
                    ));
                }
            }
            Err(e) => failures.push(format!("{}: {e}", case.what)),
        }
    }
    let refusals = ns.operator_event_count("CreateRefused").await;
    if refusals == 0 {
        failures.push("no CreateRefused Event for the refused pod".into());
    }
    // The one that runs was not disturbed by its neighbours' clashes.
    let st = ns.status("holder").await?;
    if !has_condition(&st, "Ready", "True") {
        failures.push(format!("the holder is not Ready any more: {st:?}"));
    }
    assert!(failures.is_empty(), "{}\n{}", failures.join("\n"), ns.describe().await);
    ns.delete().await?;
    Ok(())
}
