//! The registrations of the peers this node is connected to, as the master had them, so
//! that they can be restored when the master restarts.
//!
//! A ROS1 master keeps its registry in memory: after a restart it knows no node, and
//! roscpp and rospy nodes never register again. A UAV's odometry publisher and command
//! subscriber would be unknown to the new master for good, and a controller started after
//! it would never meet the UAV. This node keeps, while the master lives, who publishes
//! and subscribes its topics and at which XML-RPC URI ([`PeerBook`]); when the master
//! comes back it registers again, on their behalf, the peers it still has a live TCPROS
//! link with ([`restorations`]): a master does not check who registers a caller id, as
//! `rosnode` and `rostopic` rely on. Peers that are gone have no link and are not
//! brought back. Pure: the node does the calls.

use std::collections::{BTreeMap, BTreeSet};

use super::xmlrpc::Value;

/// Who uses each of this node's topics, and where their slave APIs are.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PeerBook {
    /// Topic -> publisher caller ids.
    pub publishers: BTreeMap<String, BTreeSet<String>>,
    /// Topic -> subscriber caller ids.
    pub subscribers: BTreeMap<String, BTreeSet<String>>,
    /// Caller id -> XML-RPC URI.
    pub uris: BTreeMap<String, String>,
}

impl PeerBook {
    /// Takes the publishers and subscribers of `topics` from a `getSystemState` answer
    /// (`[publishers, subscribers, services]`, each `[[topic, [caller ids]], ...]`),
    /// keeping the URIs already known.
    pub fn update_from_system_state(&mut self, state: &Value, topics: &BTreeSet<String>) {
        let lists = state.as_array().unwrap_or_default();
        let read = |i: usize| -> BTreeMap<String, BTreeSet<String>> {
            lists
                .get(i)
                .and_then(Value::as_array)
                .unwrap_or_default()
                .iter()
                .filter_map(|entry| {
                    let e = entry.as_array()?;
                    let topic = e.first()?.as_str()?;
                    topics.contains(topic).then(|| {
                        let nodes = e.get(1).and_then(Value::as_array).unwrap_or_default();
                        (
                            topic.to_owned(),
                            nodes.iter().filter_map(|n| n.as_str().map(str::to_owned)).collect(),
                        )
                    })
                })
                .collect()
        };
        self.publishers = read(0);
        self.subscribers = read(1);
        let named: BTreeSet<&String> = self
            .publishers
            .values()
            .chain(self.subscribers.values())
            .flatten()
            .collect();
        self.uris.retain(|n, _| named.contains(n));
    }

    /// Caller ids on these topics whose URI is not known yet (to ask `lookupNode`).
    pub fn unknown(&self) -> Vec<String> {
        let mut names: BTreeSet<&String> = self
            .publishers
            .values()
            .chain(self.subscribers.values())
            .flatten()
            .collect();
        names.retain(|n| !self.uris.contains_key(*n));
        names.into_iter().cloned().collect()
    }

    fn name_of(&self, uri: &str) -> Option<&str> {
        self.uris
            .iter()
            .find(|(_, u)| same_uri(u, uri))
            .map(|(n, _)| n.as_str())
    }
}

/// Two XML-RPC URIs of one slave API (a trailing slash or not).
fn same_uri(a: &str, b: &str) -> bool {
    a.trim_end_matches('/') == b.trim_end_matches('/')
}

/// A registration to make on a peer's behalf.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Restoration {
    /// `registerPublisher` or `registerSubscriber`.
    pub method: &'static str,
    pub caller_id: String,
    pub topic: String,
    pub msg_type: String,
    pub caller_api: String,
}

/// The registrations to restore after a master restart: every publisher of a topic this
/// node subscribes that it still has a link to (`in_links`: topic, type, publisher URI),
/// and every subscriber of a topic it publishes that is still connected (`out_links`:
/// topic, type, subscriber caller id), as the book knows them; never this node itself.
pub fn restorations(
    book: &PeerBook,
    me: &str,
    in_links: &[(String, String, String)],
    out_links: &[(String, String, String)],
) -> Vec<Restoration> {
    let mut out = Vec::new();
    for (topic, msg_type, uri) in in_links {
        let Some(name) = book.name_of(uri).filter(|n| *n != me) else {
            continue;
        };
        if book.publishers.get(topic).is_some_and(|p| p.contains(name)) {
            out.push(Restoration {
                method: "registerPublisher",
                caller_id: name.to_owned(),
                topic: topic.clone(),
                msg_type: msg_type.clone(),
                caller_api: uri.clone(),
            });
        }
    }
    for (topic, msg_type, name) in out_links {
        if name == me || !book.subscribers.get(topic).is_some_and(|s| s.contains(name)) {
            continue;
        }
        if let Some(uri) = book.uris.get(name) {
            out.push(Restoration {
                method: "registerSubscriber",
                caller_id: name.clone(),
                topic: topic.clone(),
                msg_type: msg_type.clone(),
                caller_api: uri.clone(),
            });
        }
    }
    out.sort_by(|a, b| (a.method, &a.topic, &a.caller_id).cmp(&(b.method, &b.topic, &b.caller_id)));
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &str) -> Value {
        Value::Str(v.into())
    }

    fn entry(topic: &str, nodes: &[&str]) -> Value {
        Value::Array(vec![s(topic), Value::Array(nodes.iter().map(|n| s(n)).collect())])
    }

    const ODOM: &str = "/hb/odometry";
    const CMD: &str = "/hb/command";

    fn book() -> PeerBook {
        let state = Value::Array(vec![
            Value::Array(vec![
                entry(ODOM, &["/uav"]),
                entry(CMD, &["/ctl_a"]),
                entry("/other", &["/x"]),
            ]),
            Value::Array(vec![
                entry(ODOM, &["/ctl_a", "/ctl_b"]),
                entry(CMD, &["/uav", "/ctl_b"]),
            ]),
            Value::Array(vec![]),
        ]);
        let topics: BTreeSet<String> = [ODOM, CMD].into_iter().map(str::to_owned).collect();
        let mut b = PeerBook::default();
        b.update_from_system_state(&state, &topics);
        assert_eq!(
            b.unknown(),
            ["/ctl_a", "/ctl_b", "/uav"],
            "only the nodes of these topics"
        );
        b.uris.insert("/uav".into(), "http://10.0.0.9:40000/".into());
        b.uris.insert("/ctl_b".into(), "http://10.0.0.7:41000/".into());
        b
    }

    #[test]
    fn the_uavs_publisher_and_subscriber_are_restored_from_the_links_still_up() {
        let b = book();
        let in_links = vec![(ODOM.into(), "nav_msgs/Odometry".into(), "http://10.0.0.9:40000".into())];
        let out_links = vec![
            (CMD.into(), "mav_msgs/RollPitchYawrateThrust".into(), "/uav".into()),
            (CMD.into(), "mav_msgs/RollPitchYawrateThrust".into(), "/ctl_b".into()),
        ];
        let r = restorations(&b, "/ctl_a", &in_links, &out_links);
        let got: Vec<(&str, &str, &str, &str)> = r
            .iter()
            .map(|r| (r.method, r.caller_id.as_str(), r.topic.as_str(), r.caller_api.as_str()))
            .collect();
        assert_eq!(
            got,
            [
                ("registerPublisher", "/uav", ODOM, "http://10.0.0.9:40000"),
                ("registerSubscriber", "/ctl_b", CMD, "http://10.0.0.7:41000/"),
                ("registerSubscriber", "/uav", CMD, "http://10.0.0.9:40000/"),
            ]
        );
    }

    #[test]
    fn peers_without_a_link_unknown_uris_and_this_node_are_not_restored() {
        let b = book();
        // No links: nothing, however much the book knows.
        assert!(restorations(&b, "/ctl_a", &[], &[]).is_empty());
        let out_links = vec![
            (CMD.into(), "t".into(), "/ctl_a".into()),
            // connected, but the master never listed it as a subscriber of the topic
            (ODOM.into(), "t".into(), "/uav".into()),
        ];
        let in_links = vec![(ODOM.into(), "t".into(), "http://10.9.9.9:1/".into())];
        assert!(restorations(&b, "/ctl_a", &in_links, &out_links).is_empty());
        // A node that left the master's lists is forgotten with its URI.
        let mut b2 = b.clone();
        let topics: BTreeSet<String> = [ODOM.to_owned()].into();
        b2.update_from_system_state(
            &Value::Array(vec![Value::Array(vec![]), Value::Array(vec![]), Value::Array(vec![])]),
            &topics,
        );
        assert!(b2.uris.is_empty() && b2.publishers.is_empty());
    }
}
