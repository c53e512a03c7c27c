//! What a node at rest asks its master: `getPid` every check interval (to see a restart),
//! the publishers of its subscriptions and who uses its topics only every refresh
//! interval. A fake master counts the calls by method.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::Router;
use axum::body::Bytes;
use axum::routing::post;
use edge_mpc_ros::msgs::{Odometry, RollPitchYawrateThrust};
use edge_mpc_ros::xmlrpc::{self, Value};
use edge_mpc_ros::{NodeOptions, RosNode};

type Calls = Arc<Mutex<BTreeMap<String, u32>>>;

/// A master that answers every call with success and counts them.
async fn fake_master() -> (String, Calls) {
    let calls: Calls = Arc::default();
    let counted = calls.clone();
    let app = Router::new().route(
        "/",
        post(move |body: Bytes| {
            let calls = counted.clone();
            async move {
                let (method, _) = xmlrpc::parse_call(&String::from_utf8_lossy(&body)).unwrap_or_default();
                *calls
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .entry(method.clone())
                    .or_default() += 1;
                let value = match method.as_str() {
                    "getPid" => Value::Int(4242),
                    "getSystemState" => {
                        Value::Array(vec![Value::Array(vec![]), Value::Array(vec![]), Value::Array(vec![])])
                    }
                    _ => Value::Array(vec![]),
                };
                xmlrpc::method_response(&Value::Array(vec![Value::Int(1), Value::Str(String::new()), value]))
            }
        }),
    );
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let uri = format!("http://{}/", listener.local_addr().unwrap_or_else(|e| panic!("{e}")));
    tokio::spawn(async move {
        let _ = axum::serve(listener, app).await;
    });
    (uri, calls)
}

/// Runs a node with two subscriptions and a publication for `run`, and counts its calls.
async fn calls_at_rest(refresh: Duration, run: Duration) -> BTreeMap<String, u32> {
    let (uri, calls) = fake_master().await;
    let node = RosNode::start(NodeOptions {
        master_check_interval: Duration::from_millis(100),
        refresh_interval: refresh,
        ..NodeOptions::loopback("/uav_0/controller", &uri)
    })
    .await
    .unwrap_or_else(|e| panic!("{e}"));
    node.subscribe::<Odometry>("/uav_0/odometry", |_, _| {}).await;
    node.subscribe::<Odometry>("/uav_0/other", |_, _| {}).await;
    let _command = node.advertise::<RollPitchYawrateThrust>("/uav_0/command", true).await;
    tokio::time::sleep(run).await;
    node.shutdown().await;
    calls.lock().unwrap_or_else(|p| p.into_inner()).clone()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_node_at_rest_asks_for_its_publishers_every_refresh_interval_only() {
    let run = Duration::from_millis(3200);
    let slow = calls_at_rest(Duration::from_secs(1), run).await;
    let get = |m: &BTreeMap<String, u32>, k: &str| m.get(k).copied().unwrap_or(0);
    println!("MASTER-CALLS: refresh 1 s over 3.2 s: {slow:?}");
    // a check every 100 ms: many getPid, whatever the load
    assert!(get(&slow, "getPid") >= 10, "{slow:?}");
    // two subscriptions: once at registration, then at most once a second each
    let subs = get(&slow, "registerSubscriber");
    assert!((2..=2 * 5).contains(&subs), "{subs} registerSubscriber calls: {slow:?}");
    assert!(get(&slow, "getSystemState") <= 5, "{slow:?}");
    assert!(get(&slow, "registerPublisher") >= 1, "{slow:?}");

    // refreshing at every check, as before: the subscriptions follow getPid
    let eager = calls_at_rest(Duration::from_millis(100), run).await;
    println!("MASTER-CALLS: refresh at every check over 3.2 s: {eager:?}");
    assert!(
        get(&eager, "registerSubscriber") >= 2 * (get(&eager, "getPid") / 2),
        "{eager:?}"
    );
    assert!(
        get(&eager, "registerSubscriber") > 2 * subs,
        "refreshing at every check asks more: {eager:?} against {slow:?}"
    );
}
