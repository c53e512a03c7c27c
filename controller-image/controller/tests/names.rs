//! Names in ROS URIs resolve through DNS: a node reaches a real rosmaster at
//! `http://rosmaster.lab.test:PORT/`, a name that only a DNS server knows (a small one in
//! this test, answering over UDP as CoreDNS does in a cluster), and topics flow between
//! two nodes whose URIs carry names. A name nobody knows fails with an error that says so.

mod common;

use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use common::{Master, free_port, rosmaster};
use edge_mpc_ros::msgs::{Header, RollPitchYawrateThrust};
use edge_mpc_ros::{NodeOptions, RosNode, net};

/// Answers A queries for `names` with 127.0.0.1, NXDOMAIN for the rest; counts queries.
fn dns_server(names: &'static [&'static str]) -> (SocketAddr, Arc<AtomicUsize>) {
    let socket = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap_or_else(|e| panic!("{e}"));
    let addr = socket.local_addr().unwrap_or_else(|e| panic!("{e}"));
    let queries = Arc::new(AtomicUsize::new(0));
    let count = queries.clone();
    std::thread::spawn(move || {
        let mut buf = [0u8; 512];
        while let Ok((n, peer)) = socket.recv_from(&mut buf) {
            let q = &buf[..n];
            if n < 12 {
                continue;
            }
            count.fetch_add(1, Ordering::Relaxed);
            // The question: labels up to a zero byte, then type and class.
            let mut i = 12;
            let mut labels = vec![];
            while i < n && q[i] != 0 {
                let len = usize::from(q[i]);
                labels.push(String::from_utf8_lossy(&q[i + 1..(i + 1 + len).min(n)]).to_lowercase());
                i += 1 + len;
            }
            let end = (i + 5).min(n);
            let qtype = u16::from_be_bytes([q[(i + 1).min(n - 1)], q[(i + 2).min(n - 1)]]);
            let name = labels.join(".");
            let known = names.contains(&name.as_str());
            let mut answer = q[..2].to_vec();
            answer.extend_from_slice(&[0x81, if known { 0x80 } else { 0x83 }]);
            let with_a = known && qtype == 1;
            answer.extend_from_slice(&[0, 1, 0, u8::from(with_a), 0, 0, 0, 0]);
            answer.extend_from_slice(&q[12..end]);
            if with_a {
                answer.extend_from_slice(&[0xc0, 12, 0, 1, 0, 1, 0, 0, 0, 60, 0, 4, 127, 0, 0, 1]);
            }
            let _ = socket.send_to(&answer, peer);
        }
    });
    (addr, queries)
}

#[test]
fn nodes_reach_a_master_and_each_other_by_names_only_dns_knows() {
    let Some(bin) = rosmaster() else { return };
    let (dns, queries) = dns_server(&["rosmaster.lab.test", "controller.lab.test"]);
    assert!(
        net::use_nameservers(&[dns]),
        "the resolver was used before the test set it"
    );
    let port = free_port();
    let _master = Master::start(&bin, port);
    let uri = format!("http://rosmaster.lab.test:{port}/");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap_or_else(|e| panic!("{e}"));
    rt.block_on(async {
        let unknown = net::resolve("nobody.lab.test", 1)
            .await
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(unknown.contains("cannot resolve host \"nobody.lab.test\""), "{unknown}");

        // The publisher advertises a name: the subscriber resolves it for its XML-RPC
        // requestTopic and again for the TCPROS address the publisher answers with.
        let uav = RosNode::start(NodeOptions::loopback("/uav", &uri))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let mut ctl = NodeOptions::loopback("/controller", &uri);
        ctl.advertise_host = "controller.lab.test".into();
        let ctl = RosNode::start(ctl).await.unwrap_or_else(|e| panic!("{e}"));
        let got = Arc::new(AtomicUsize::new(0));
        let seen = got.clone();
        uav.subscribe::<RollPitchYawrateThrust>("/cmd", move |m, _| {
            if m.is_ok() {
                seen.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await;
        let cmd = ctl.advertise::<RollPitchYawrateThrust>("/cmd", true).await;
        for seq in 0..200u32 {
            cmd.publish(&RollPitchYawrateThrust {
                header: Header {
                    seq,
                    ..Header::default()
                },
                thrust: [0.0, 0.0, 6.8],
                ..RollPitchYawrateThrust::default()
            });
            if got.load(Ordering::Relaxed) >= 10 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        assert!(uav.is_registered() && ctl.is_registered());
        assert!(ctl.uri().starts_with("http://controller.lab.test:"), "{}", ctl.uri());
        println!(
            "NAMES: master at {uri}, {} commands over a link to a name, {} DNS queries",
            got.load(Ordering::Relaxed),
            queries.load(Ordering::Relaxed)
        );
        assert!(got.load(Ordering::Relaxed) >= 10, "commands did not flow");
        uav.shutdown().await;
        ctl.shutdown().await;
    });
    assert!(queries.load(Ordering::Relaxed) >= 2, "the names went through DNS");
}
