//! The plugin's screens as pure functions, against golden files: an MpcController as the
//! operator writes its status (tests/fixtures), ControllerRevisions made by the operator's
//! own functions, and Events. `UPDATE_GOLDEN=1 cargo test -p kubectl-mpc` rewrites the
//! golden files; review the diff before committing it.

use std::path::PathBuf;

use edge_mpc_operator::crd::MpcController;
use edge_mpc_operator::{desired, revisions};
use k8s_openapi::api::apps::v1::ControllerRevision;
use k8s_openapi::api::core::v1::{Event, ObjectReference};
use k8s_openapi::apimachinery::pkg::apis::meta::v1::{ObjectMeta, Time};
use kubectl_mpc::render::{self, Style};
use kubectl_mpc::{history, view};

const R1: &str = "5f0c2a91d3";
const R2: &str = "8e41b7c0aa";
const R3: &str = "c93d0e55f2";

fn dir(sub: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests").join(sub)
}

fn ts(s: &str) -> jiff::Timestamp {
    s.parse().expect("timestamp")
}

fn golden(name: &str, actual: &str) {
    let path = dir("golden").join(name);
    if std::env::var_os("UPDATE_GOLDEN").is_some() {
        std::fs::write(&path, actual).expect("write golden");
        return;
    }
    let want = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (UPDATE_GOLDEN=1 writes it)", path.display()));
    if want != actual {
        let first = want
            .lines()
            .zip(actual.lines())
            .position(|(a, b)| a != b)
            .unwrap_or(want.lines().count().min(actual.lines().count()));
        panic!(
            "{name} differs from the golden file at line {}:\n--- want\n{}\n--- got\n{}\n(UPDATE_GOLDEN=1 rewrites it)",
            first + 1,
            want.lines().nth(first).unwrap_or("<end>"),
            actual.lines().nth(first).unwrap_or("<end>")
        );
    }
}

fn fixture(name: &str) -> MpcController {
    let text = std::fs::read_to_string(dir("fixtures").join(name)).expect("fixture");
    serde_yaml_ng::from_str(&text).expect("an MpcController")
}

/// The spec of each of the three revisions: the first as the fixture's, then a shorter
/// horizon with more weight on position, then a new image at 50 Hz.
fn spec_of(base: &MpcController, n: u8) -> MpcController {
    let mut m = base.clone();
    m.status = None;
    if n >= 2 {
        m.spec.mpc.horizon = 60;
        m.spec.mpc.weights.state[0] *= 2.0;
        m.spec.mpc.weights.state[1] *= 2.0;
    }
    if n >= 3 {
        m.spec.controller.image = "localhost/edge-mpc/controller:0.2.0".into();
        m.spec.mpc.rate_hz = 50.0;
    }
    m
}

/// The ControllerRevision of revision `n`, made as the operator makes it; named `hash`
/// when given (the golden screens keep fixed hashes), else by its real hash.
fn revision(base: &MpcController, n: u8, hash: Option<&str>) -> ControllerRevision {
    let m = spec_of(base, n);
    let mut rev = desired::revision(&m);
    if let Some(h) = hash {
        rev.hash = h.into();
    }
    let mut cr = revisions::controller_revision(&m, &rev, i64::from(n));
    cr.metadata.creation_timestamp = Some(Time(ts([
        "2026-12-17T09:40:00Z",
        "2026-12-17T09:52:10Z",
        "2026-12-17T10:01:55Z",
    ][usize::from(n - 1)])));
    cr
}

fn history_of(base: &MpcController) -> Vec<ControllerRevision> {
    vec![
        revision(base, 3, Some(R3)),
        revision(base, 1, Some(R1)),
        revision(base, 2, Some(R2)),
    ]
}

fn event(type_: &str, reason: &str, at: &str, message: &str, count: i32) -> Event {
    Event {
        metadata: ObjectMeta {
            name: Some(format!("hummingbird.{reason}")),
            ..ObjectMeta::default()
        },
        involved_object: ObjectReference::default(),
        type_: Some(type_.into()),
        reason: Some(reason.into()),
        message: Some(message.into()),
        last_timestamp: Some(Time(ts(at))),
        count: Some(count),
        ..Event::default()
    }
}

fn events() -> Vec<Event> {
    vec![
        event(
            "Normal",
            "PreflightStarted",
            "2026-12-17T10:01:55Z",
            "revision c93d0e55f2 flies in shadow (Rollout)",
            1,
        ),
        event(
            "Normal",
            "HandedOver",
            "2026-12-17T10:02:07Z",
            "command handed from revision 8e41b7c0aa to c93d0e55f2 (term 6, Rollout): gap 8.7 ms",
            1,
        ),
        event(
            "Warning",
            "LatencySLOBreached",
            "2026-12-17T10:02:41Z",
            "revision c93d0e55f2 breached its latency SLOs: Fail: executionP99 12.3ms > 5ms (1000 samples); rolled back to 8e41b7c0aa",
            1,
        ),
        event(
            "Normal",
            "HandedOver",
            "2026-12-17T10:02:41Z",
            "command handed from revision c93d0e55f2 to 8e41b7c0aa (term 7, Rollback): gap 9.8 ms",
            1,
        ),
        event(
            "Normal",
            "StandbyArmed",
            "2026-12-17T10:02:50Z",
            "standby hummingbird-mpc-8e41b7c0aa-s3 armed for term 7",
            3,
        ),
    ]
}

const NOW: &str = "2026-12-17T10:05:00Z";

fn rolled_back() -> (MpcController, view::StatusView) {
    let mpc = fixture("rolled-back.yaml");
    let v = view::build(&mpc, R3, &history_of(&mpc), &events(), ts(NOW));
    (mpc, v)
}

/// The same controller a little earlier: the third revision in pre-flight, the operator paused.
fn paused_in_preflight() -> (MpcController, view::StatusView) {
    let mut mpc = fixture("rolled-back.yaml");
    mpc.metadata
        .annotations
        .get_or_insert_with(Default::default)
        .insert("edgempc.io/paused".into(), "true".into());
    let s = mpc.status.as_mut().expect("status");
    s.phase = Some("Paused".into());
    s.failed_revision = None;
    s.last_rollback = None;
    s.shadow_revision = Some(R3.into());
    s.shadow = Some(edge_mpc_operator::crd::PodStatusSummary {
        name: format!("hummingbird-mpc-{R3}-1"),
        phase: Some("Running".into()),
        ready: true,
        host_ip: Some("10.0.0.7".into()),
        node_name: Some("edge-1".into()),
        restarts: 0,
        waiting_reason: None,
    });
    s.preflight = Some(edge_mpc_operator::crd::PreflightStatus {
        revision: R3.into(),
        reason: "Rollout".into(),
        phase: "Passed".into(),
        passed: 5,
        ..Default::default()
    });
    s.conditions
        .retain(|c| !matches!(c.type_.as_str(), "Degraded" | "RolledBack" | "Paused" | "Progressing"));
    s.conditions.push(k8s_openapi::apimachinery::pkg::apis::meta::v1::Condition {
        type_: "Paused".into(),
        status: "True".into(),
        reason: "Paused".into(),
        message: "the edgempc.io/paused annotation is set: the operator creates, deletes and replaces no pod; waiting: hand command to revision c93d0e55f2".into(),
        observed_generation: Some(3),
        last_transition_time: Time(ts("2026-12-17T10:02:00Z")),
    });
    let v = view::build(&mpc, R3, &history_of(&mpc), &events()[..1], ts(NOW));
    (mpc, v)
}

#[test]
fn status_of_a_rolled_back_controller_with_a_standby() {
    let (_, v) = rolled_back();
    golden("status-rolled-back.txt", &render::status(&v, &Style::default()));
}

#[test]
fn status_of_a_paused_controller_in_preflight() {
    let (_, v) = paused_in_preflight();
    assert!(v.paused);
    assert!(v.promote.contains("already passed"), "{}", v.promote);
    assert!(
        v.abort.starts_with("stops the pre-flight of revision c93d0e55f2"),
        "{}",
        v.abort
    );
    golden("status-paused-preflight.txt", &render::status(&v, &Style::default()));
}

#[test]
fn history_shows_each_revision_and_what_changed() {
    let (mpc, _) = rolled_back();
    let entries = history::build(&mpc, R3, &history_of(&mpc));
    assert_eq!(entries.iter().map(|e| e.number).collect::<Vec<_>>(), vec![1, 2, 3]);
    let changes = entries[1].changes.as_ref().expect("changes from revision 1");
    assert!(
        changes
            .iter()
            .any(|c| c.path == "mpc.horizon" && c.from == "100" && c.to == "60"),
        "{changes:?}"
    );
    assert_eq!(entries[2].marks, vec!["spec", "failed"]);
    assert_eq!(entries[1].marks, vec!["commanding", "stable"]);
    golden("history.txt", &render::history(&entries, &Style::default()));
}

#[test]
fn colour_is_only_paint_over_the_plain_screen() {
    let (_, v) = rolled_back();
    let plain = render::status(&v, &Style { color: false });
    let painted = render::status(&v, &Style { color: true });
    assert!(!plain.contains('\x1b'));
    assert!(painted.contains("\x1b[31mfailed\x1b[0m") || painted.contains("\x1b[31mc93d0e55f2\x1b[0m"));
    assert!(painted.contains("\x1b[32mPass\x1b[0m"));
    // Without the escapes, the painted screen is the plain one, column for column.
    let mut stripped = String::new();
    let mut chars = painted.chars();
    while let Some(c) = chars.next() {
        if c == '\x1b' {
            for d in chars.by_ref() {
                if d == 'm' {
                    break;
                }
            }
        } else {
            stripped.push(c);
        }
    }
    assert_eq!(stripped, plain);
}

#[test]
fn json_output_carries_the_whole_view() {
    let (_, v) = rolled_back();
    let json: serde_json::Value = serde_json::to_value(&v).expect("json");
    assert_eq!(json["currentRevision"], R2);
    assert_eq!(json["failedRevision"], R3);
    assert_eq!(json["pods"][0]["role"], "commanding");
    assert_eq!(json["pods"][1]["role"], "standby");
    assert_eq!(json["objectives"][0]["slo"], "executionP99");
    assert_eq!(json["lastRollback"]["from"], R3);
    assert_eq!(json["events"][0]["reason"], "StandbyArmed");
    assert_eq!(json["events"][0]["ageSeconds"], 130);
}

#[test]
fn long_evaluation_messages_are_cut_on_the_screen_only() {
    let (_, v) = rolled_back();
    let screen = render::status(&v, &Style::default());
    let long = &v.evaluations[0].message;
    assert!(long.chars().count() > render::EVALUATION_CHARS);
    assert!(!screen.contains(long.as_str()));
    assert!(screen.contains(&render::shorten(long, render::EVALUATION_CHARS)));
    assert_eq!(render::shorten("abc", 3), "abc");
    assert_eq!(render::shorten("abcd", 3), "ab…");
}

#[test]
fn ages_read_like_kubectl() {
    assert_eq!(render::age(5), "5s");
    assert_eq!(render::age(130), "2m10s");
    assert_eq!(render::age(7500), "2h5m");
    assert_eq!(render::age(90000), "1d1h");
}

// ---------------------------------------------------------------------------------------
// Undo: with the revisions' real hashes, so the spec it writes can be checked to make
// the very revision it names.

fn real_history(base: &MpcController) -> Vec<ControllerRevision> {
    (1..=3).map(|n| revision(base, n, None)).collect()
}

/// The MpcController after the undo's JSON patch, as the API server would apply it.
fn patched(mpc: &MpcController, patch: serde_json::Value) -> MpcController {
    let mut doc = serde_json::to_value(mpc).expect("json");
    let patch: json_patch::Patch = serde_json::from_value(patch).expect("a JSON patch");
    json_patch::patch(&mut doc, &patch).expect("the patch applies");
    serde_json::from_value(doc).expect("still an MpcController")
}

#[test]
fn undo_puts_back_the_revision_before_the_spec_by_default() {
    let base = fixture("rolled-back.yaml");
    let history = real_history(&base);
    let mut mpc = spec_of(&base, 3);
    mpc.metadata.resource_version = Some("4711".into());
    mpc.spec.slo.execution_p99 = Some(edge_mpc_config::Duration::from_millis(7));
    let update = desired::revision(&mpc).hash;
    assert_eq!(Some(update.as_str()), revisions::hash_of(&history[2]));

    let (number, hash, spec) = history::undo_target(&mpc, &update, &history, None).expect("a target");
    assert_eq!((number, Some(hash.as_str())), (2, revisions::hash_of(&history[1])));
    let after = patched(&mpc, history::undo_patch(&mpc, &spec));
    assert_eq!(
        desired::revision(&after).hash,
        hash,
        "the undone spec makes revision 2 again"
    );
    assert_eq!(after.spec.mpc.horizon, 60);
    // What is not part of a revision stays.
    assert_eq!(after.spec.slo.execution_p99, mpc.spec.slo.execution_p99);
    assert!(after.spec.standby.enabled);

    let (number, hash, spec) = history::undo_target(&mpc, &update, &history, Some(1)).expect("revision 1");
    assert_eq!(number, 1);
    assert_eq!(
        desired::revision(&patched(&mpc, history::undo_patch(&mpc, &spec))).hash,
        hash
    );
}

#[test]
fn undo_guards_against_a_spec_changed_meanwhile() {
    let base = fixture("rolled-back.yaml");
    let history = real_history(&base);
    let mut mpc = spec_of(&base, 3);
    mpc.metadata.resource_version = Some("4711".into());
    mpc.metadata.generation = Some(7);
    let update = desired::revision(&mpc).hash;
    let (_, _, spec) = history::undo_target(&mpc, &update, &history, None).expect("a target");
    let patch: json_patch::Patch = serde_json::from_value(history::undo_patch(&mpc, &spec)).expect("a JSON patch");
    // The operator wrote the status meanwhile: a new resourceVersion, the same spec.
    let mut status_written = mpc.clone();
    status_written.metadata.resource_version = Some("4712".into());
    let mut doc = serde_json::to_value(&status_written).expect("json");
    assert!(
        json_patch::patch(&mut doc, &patch).is_ok(),
        "a status write is no reason to refuse"
    );
    // Someone changed the spec meanwhile: a new generation.
    let mut newer = mpc.clone();
    newer.metadata.resource_version = Some("4713".into());
    newer.metadata.generation = Some(8);
    let mut doc = serde_json::to_value(&newer).expect("json");
    assert!(
        json_patch::patch(&mut doc, &patch).is_err(),
        "the test op refuses a newer spec"
    );
}

#[test]
fn undo_refuses_what_it_cannot_do_with_the_reason() {
    let base = fixture("rolled-back.yaml");
    let history = real_history(&base);
    let mpc = spec_of(&base, 3);
    let update = desired::revision(&mpc).hash;
    let err = history::undo_target(&mpc, &update, &history, Some(3)).unwrap_err();
    assert!(err.contains("is the one the spec asks for already"), "{err}");
    let err = history::undo_target(&mpc, &update, &history, Some(9)).unwrap_err();
    assert!(err.contains("there is no revision 9"), "{err}");
    let first = spec_of(&base, 1);
    let err = history::undo_target(&first, &desired::revision(&first).hash, &history[..1], None).unwrap_err();
    assert!(err.contains("no revision before"), "{err}");
    // A revision recorded before revisions kept their spec.
    let mut old = history.clone();
    let mut data = revisions::data_of(&old[1]).expect("data");
    data.spec = None;
    old[1].data = Some(k8s_openapi::apimachinery::pkg::runtime::RawExtension(
        serde_json::to_value(&data).expect("json"),
    ));
    let err = history::undo_target(&mpc, &update, &old, None).unwrap_err();
    assert!(err.contains("recorded before revisions kept the spec"), "{err}");
}
