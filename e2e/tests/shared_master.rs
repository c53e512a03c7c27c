//! One ROS master shared by a namespace's MpcControllers (`rosMaster.shared: true`).
//!
//! Two controllers on the same master port get one master pod, `shared-rosmaster-PORT`,
//! owned by both (neither its controller); both are Ready and both UAVs' nodes are on it.
//! A third asking for another master spec on that port is told that the sharers must
//! agree, and the running master is left alone. When a sharer is deleted the master stays,
//! the same pod never restarted, for the other; it goes with the last one.

use std::time::Duration;

use edge_mpc_e2e::*;
use k8s_openapi::api::core::v1::{Pod, ResourceRequirements};
use k8s_openapi::apimachinery::pkg::api::resource::Quantity;
use kube::ResourceExt;
use kube::api::{DeleteParams, ListParams};

const MASTERS: &str = "app.kubernetes.io/component=rosmaster";

#[tokio::test]
async fn controllers_share_one_master_that_lives_while_any_of_them_does() -> anyhow::Result<()> {
    let client = client().await?;
    install_crd(&client).await?;
    let ns = TestNamespace::new(&client, "shared").await?;
    let _operator = OperatorProcess::start(&ns.name, "shared")?;
    let pods = ns.api::<Pod>();
    let (master_port, _) = free_ports();
    let sharer = |name: &str| -> anyhow::Result<_> {
        let (_, metrics) = free_ports();
        let mut mpc = example("circle", master_port, metrics)?;
        mpc.metadata.name = Some(name.into());
        mpc.spec.uav.name = name.replace('-', "_");
        mpc.spec.uav.ros_namespace = format!("/{}", name.replace('-', "_"));
        mpc.spec.ros_master.shared = true;
        Ok(mpc)
    };
    for name in ["uav-a", "uav-b"] {
        apply(&ns, &sharer(name)?).await?;
    }
    for name in ["uav-a", "uav-b"] {
        wait_condition(&ns, name, "Ready", "True", Duration::from_secs(180)).await?;
    }

    // One master pod, owned by both, controlled by neither.
    let masters = pods.list(&ListParams::default().labels(MASTERS)).await?.items;
    let names: Vec<String> = masters.iter().map(|p| p.name_any()).collect();
    assert_eq!(names, vec![format!("shared-rosmaster-{master_port}")], "{names:?}");
    let master = &masters[0];
    let mut owners: Vec<String> = master.owner_references().iter().map(|o| o.name.clone()).collect();
    owners.sort();
    assert_eq!(owners, ["uav-a", "uav-b"]);
    assert!(
        master.owner_references().iter().all(|o| o.controller != Some(true)),
        "{:?}",
        master.owner_references()
    );
    let (a, b) = (ns.status("uav-a").await?, ns.status("uav-b").await?);
    assert!(
        a.ros_master_uri.is_some() && a.ros_master_uri == b.ros_master_uri,
        "{a:?} {b:?}"
    );
    let node = node_ip(&client).await?;
    let state = ros_master_system_state((node, master_port).into()).await?;
    assert!(
        state.contains("/uav_a/") && state.contains("/uav_b/"),
        "the shared master lists both UAVs' topics: {state}"
    );
    let uid = master.uid();

    // A third asks for another master spec on the same port: told, the master untouched.
    let mut odd = sharer("uav-c")?;
    odd.spec.ros_master.resources = Some(ResourceRequirements {
        limits: Some([("cpu".to_owned(), Quantity("300m".into()))].into()),
        ..ResourceRequirements::default()
    });
    apply(&ns, &odd).await?;
    let said = wait_for(
        Duration::from_secs(60),
        || async {
            let s = ns.status("uav-c").await?;
            Ok(s.conditions
                .iter()
                .find(|c| c.message.contains("must agree"))
                .map(|c| c.message.clone()))
        },
        || async { "uav-c's status to say that the sharers must agree".to_owned() },
    )
    .await?;
    println!("SHARED: a sharer asking for another spec is told: {said}");
    let now = pods.get(&format!("shared-rosmaster-{master_port}")).await?;
    assert_eq!(now.uid(), uid);
    assert_eq!(now.owner_references().len(), 2, "{:?}", now.owner_references());
    ns.api::<edge_mpc_operator::crd::MpcController>()
        .delete("uav-c", &DeleteParams::default())
        .await?;

    // uav-a goes: the master stays, the same pod, for uav-b alone.
    ns.api::<edge_mpc_operator::crd::MpcController>()
        .delete("uav-a", &DeleteParams::default())
        .await?;
    let left = wait_for(
        Duration::from_secs(90),
        || async {
            let p = pods.get(&format!("shared-rosmaster-{master_port}")).await?;
            let owners: Vec<String> = p.owner_references().iter().map(|o| o.name.clone()).collect();
            Ok((owners == ["uav-b"]).then_some(p))
        },
        || async { "the shared master to be owned by uav-b alone".to_owned() },
    )
    .await?;
    assert_eq!(left.uid(), uid, "the shared master was made again");
    let restarts: i32 = left
        .status
        .iter()
        .flat_map(|s| s.container_statuses.iter().flatten())
        .map(|c| c.restart_count)
        .sum();
    assert_eq!(restarts, 0);
    wait_condition(&ns, "uav-b", "Ready", "True", Duration::from_secs(30)).await?;
    println!("SHARED: uav-a deleted; master {uid:?} kept for uav-b, 0 restarts");

    // The last sharer goes: so does the master.
    ns.api::<edge_mpc_operator::crd::MpcController>()
        .delete("uav-b", &DeleteParams::default())
        .await?;
    wait_for(
        Duration::from_secs(90),
        || async {
            let masters = pods.list(&ListParams::default().labels(MASTERS)).await?.items;
            Ok(masters.is_empty().then_some(()))
        },
        || async { "the shared master to go with its last sharer".to_owned() },
    )
    .await?;
    println!("SHARED: the last sharer deleted; the master is gone");
    ns.delete().await?;
    Ok(())
}
