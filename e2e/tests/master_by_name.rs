//! A controller reaches an external ROS master by its cluster DNS name.
//!
//! One MpcController ("hub") runs its managed ROS master; a Service in front of that
//! master pod gives it a name. A second MpcController ("spoke") uses it as an external
//! master: `rosMaster.uri: http://hub-master.NS.svc:PORT`. Its controller pod (host
//! networking, `dnsPolicy: ClusterFirstWithHostNet`) resolves the name through the
//! cluster DNS, with the pod's search domains, and registers: spoke is Ready and the
//! hub's master lists the spoke's node beside the hub's own.

use std::time::Duration;

use edge_mpc_e2e::*;
use k8s_openapi::api::core::v1::Service;
use kube::api::PostParams;

#[tokio::test]
async fn a_controller_registers_with_a_master_named_by_a_service() -> anyhow::Result<()> {
    let client = client().await?;
    install_crd(&client).await?;
    let ns = TestNamespace::new(&client, "byname").await?;
    let _operator = OperatorProcess::start(&ns.name, "byname")?;

    let (master_port, hub_metrics) = free_ports();
    let mut hub = example("circle", master_port, hub_metrics)?;
    hub.metadata.name = Some("hub".into());
    apply(&ns, &hub).await?;
    wait_condition(&ns, "hub", "Ready", "True", Duration::from_secs(180)).await?;

    let service: Service = serde_json::from_value(serde_json::json!({
        "apiVersion": "v1",
        "kind": "Service",
        "metadata": {"name": "hub-master"},
        "spec": {
            "selector": {"edgempc.io/mpccontroller": "hub", "app.kubernetes.io/component": "rosmaster"},
            "ports": [{"name": "ros-master", "port": master_port, "targetPort": master_port}],
        },
    }))?;
    ns.api::<Service>().create(&PostParams::default(), &service).await?;

    let (_, spoke_metrics) = free_ports();
    let mut spoke = example("circle", master_port, spoke_metrics)?;
    spoke.metadata.name = Some("spoke".into());
    spoke.spec.uav.name = "spoke".into();
    spoke.spec.uav.ros_namespace = "/spoke".into();
    spoke.spec.ros_master.managed = false;
    let uri = format!("http://hub-master.{}.svc:{master_port}", ns.name);
    spoke.spec.ros_master.uri = Some(uri.clone());
    apply(&ns, &spoke).await?;
    wait_condition(&ns, "spoke", "Ready", "True", Duration::from_secs(180)).await?;

    let node = node_ip(&client).await?;
    let state = wait_for(
        Duration::from_secs(60),
        || async {
            let s = ros_master_system_state((node, master_port).into()).await?;
            Ok((s.contains("/spoke/") && s.contains("/hummingbird/")).then_some(s))
        },
        || async { "the hub's master to list the spoke's node".to_owned() },
    )
    .await?;
    println!(
        "BYNAME: spoke registered with {uri}; the master lists {} spoke and {} hub entries",
        state.matches("/spoke/").count(),
        state.matches("/hummingbird/").count()
    );
    let status = ns.status("spoke").await?;
    assert!(has_condition(&status, "Ready", "True"), "{status:?}");
    ns.delete().await?;
    Ok(())
}
