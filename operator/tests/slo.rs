//! The SLO evaluation of one reading of the controller's `/status`, and the probe that
//! reads it.

use std::time::{Duration as StdDuration, Instant};

use edge_mpc_api::status::{DelaySummary, StatusReport};
use edge_mpc_config::Duration;
use edge_mpc_operator::crd::{NoDataPolicy, SloMeasurement, SloSpec};
use edge_mpc_operator::probe::{self, StatusProbe};
use edge_mpc_operator::slo::{self, Evaluation, Measurement, Objective, Reading, Verdict};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;

const REV: &str = "3f2a9c0d1e";

fn delay(samples: u64, p99_ms: Option<f64>) -> DelaySummary {
    DelaySummary {
        samples,
        p50_ms: p99_ms.map(|v| v / 2.0),
        p99_ms,
        max_ms: p99_ms.map(|v| v * 2.0),
    }
}

/// A report of `REV` that meets the default objectives (5ms, 30ms, 30ms, 0.01) with 1000
/// samples of each.
fn good_report() -> StatusReport {
    StatusReport {
        revision: REV.into(),
        uav: "hummingbird".into(),
        window_seconds: 10.0,
        uplink: delay(1000, Some(0.48)),
        execution: delay(1000, Some(0.61)),
        downlink: delay(1000, Some(2.5)),
        solve: delay(1000, Some(0.4)),
        steps: 1000,
        deadline_misses: 2,
        deadline_miss_ratio: 0.002,
        ..StatusReport::default()
    }
}

/// The default latency objectives, without the control-quality ones (tested on their own below).
fn timing() -> SloSpec {
    SloSpec {
        tracking_error_p99: None,
        fallback_ratio: None,
        solver_failure_ratio: None,
        ..SloSpec::default()
    }
}

fn reading(report: StatusReport) -> Reading {
    Reading::Report(Box::new(report))
}

fn eval(slo: &SloSpec, report: StatusReport) -> Evaluation {
    slo::evaluate(slo, &reading(report), REV)
}

fn verdicts(e: &Evaluation) -> Vec<(Objective, Verdict)> {
    e.measurements.iter().map(|m| (m.objective, m.verdict)).collect()
}

/// Only the execution objective, with `min_samples`.
fn execution_only(min_samples: u32) -> SloSpec {
    SloSpec {
        execution_p99: Some(Duration::from_millis(5)),
        uplink_p99: None,
        downlink_p99: None,
        deadline_miss_ratio: None,
        min_samples,
        ..timing()
    }
}

// ---------------------------------------------------------------------------------------
// evaluate

#[test]
fn every_objective_met_passes_and_lists_them_all() {
    let e = eval(&timing(), good_report());
    assert_eq!(e.verdict, Verdict::Pass);
    assert_eq!(e.no_reading, None);
    assert_eq!(
        verdicts(&e),
        vec![
            (Objective::ExecutionP99, Verdict::Pass),
            (Objective::UplinkP99, Verdict::Pass),
            (Objective::DownlinkP99, Verdict::Pass),
            (Objective::DeadlineMissRatio, Verdict::Pass),
        ]
    );
    let exec = &e.measurements[0];
    assert_eq!(exec.measured, Some(0.61));
    assert_eq!(exec.threshold, 5.0);
    assert_eq!(exec.samples, 1000);
    let ratio = &e.measurements[3];
    assert_eq!(
        (ratio.measured, ratio.threshold, ratio.samples),
        (Some(0.002), 0.01, 1000)
    );
    assert_eq!(
        e.message(),
        "execution p99 0.61ms <= 5ms (1000 samples), uplink p99 0.48ms <= 30ms (1000 samples), \
         downlink p99 2.5ms <= 30ms (1000 samples), deadline-miss ratio 0.002 <= 0.01 (1000 samples)"
    );
}

#[test]
fn execution_p99_above_its_objective_fails() {
    let mut r = good_report();
    r.execution = delay(812, Some(12.3));
    let e = eval(&timing(), r);
    assert_eq!(e.verdict, Verdict::Fail);
    assert_eq!(e.measurements[0].verdict, Verdict::Fail);
    assert!(e.measurements[1..].iter().all(|m| m.verdict == Verdict::Pass));
    assert_eq!(e.message(), "execution p99 12.3ms > 5ms (812 samples)");
}

#[test]
fn uplink_p99_above_its_objective_fails() {
    let mut r = good_report();
    r.uplink = delay(1000, Some(41.7));
    let e = eval(&timing(), r);
    assert_eq!(e.verdict, Verdict::Fail);
    assert_eq!(e.measurements[1].verdict, Verdict::Fail);
    assert_eq!(e.message(), "uplink p99 41.7ms > 30ms (1000 samples)");
}

#[test]
fn downlink_p99_above_its_objective_fails() {
    let mut r = good_report();
    r.downlink = delay(640, Some(1250.0));
    let e = eval(&timing(), r);
    assert_eq!(e.verdict, Verdict::Fail);
    assert_eq!(e.measurements[2].verdict, Verdict::Fail);
    assert_eq!(e.message(), "downlink p99 1.25s > 30ms (640 samples)");
}

#[test]
fn deadline_miss_ratio_above_its_objective_fails_counting_steps_as_samples() {
    let mut r = good_report();
    r.steps = 1500;
    r.deadline_misses = 32;
    r.deadline_miss_ratio = 0.0213;
    let e = eval(&timing(), r);
    assert_eq!(e.verdict, Verdict::Fail);
    let m = &e.measurements[3];
    assert_eq!((m.verdict, m.samples), (Verdict::Fail, 1500));
    assert_eq!(e.message(), "deadline-miss ratio 0.0213 > 0.01 (1500 samples)");
}

#[test]
fn several_failures_are_all_named_in_order() {
    let mut r = good_report();
    r.execution = delay(1000, Some(7.5));
    r.deadline_miss_ratio = 0.5;
    let e = eval(&timing(), r);
    assert_eq!(e.verdict, Verdict::Fail);
    assert_eq!(
        e.message(),
        "execution p99 7.5ms > 5ms (1000 samples), deadline-miss ratio 0.5 > 0.01 (1000 samples)"
    );
}

#[test]
fn a_measurement_equal_to_its_objective_passes() {
    let mut r = good_report();
    r.execution = delay(1000, Some(5.0));
    r.uplink = delay(1000, Some(30.0));
    r.downlink = delay(1000, Some(30.0));
    r.deadline_miss_ratio = 0.01;
    let e = eval(&timing(), r);
    assert_eq!(e.verdict, Verdict::Pass, "{}", e.message());
    assert_eq!(
        e.message(),
        "execution p99 5ms <= 5ms (1000 samples), uplink p99 30ms <= 30ms (1000 samples), \
         downlink p99 30ms <= 30ms (1000 samples), deadline-miss ratio 0.01 <= 0.01 (1000 samples)"
    );
}

#[test]
fn a_measurement_equal_to_an_awkward_objective_passes() {
    for (objective, measured) in [
        (Duration::from_millis(1001), 1001.0),
        (Duration(StdDuration::from_micros(21)), 0.021),
    ] {
        let slo = SloSpec {
            execution_p99: Some(objective),
            ..execution_only(200)
        };
        let mut r = good_report();
        r.execution = delay(1000, Some(measured));
        let e = eval(&slo, r);
        assert_eq!(e.verdict, Verdict::Pass, "{objective}: {}", e.message());
    }
}

#[test]
fn a_failure_wins_over_an_inconclusive_objective() {
    let mut r = good_report();
    r.execution = delay(1000, Some(12.3));
    r.downlink = delay(0, None);
    let e = eval(&timing(), r);
    assert_eq!(e.verdict, Verdict::Fail);
    assert_eq!(
        verdicts(&e),
        vec![
            (Objective::ExecutionP99, Verdict::Fail),
            (Objective::UplinkP99, Verdict::Pass),
            (Objective::DownlinkP99, Verdict::Inconclusive),
            (Objective::DeadlineMissRatio, Verdict::Pass),
        ]
    );
    // The message names the failure only.
    assert_eq!(e.message(), "execution p99 12.3ms > 5ms (1000 samples)");
}

#[test]
fn fewer_samples_than_min_samples_is_inconclusive() {
    let mut r = good_report();
    // Far above the objective, but too few samples to judge.
    r.execution = delay(199, Some(50.0));
    let e = eval(&timing(), r);
    assert_eq!(e.verdict, Verdict::Inconclusive);
    let m = &e.measurements[0];
    assert_eq!((m.verdict, m.measured, m.samples), (Verdict::Inconclusive, None, 199));
    assert_eq!(e.no_reading, None);
    // Only the objective without data is named.
    assert_eq!(
        e.message(),
        "execution p99 has 199 samples (< minSamples), objective 5ms"
    );
}

#[test]
fn exactly_min_samples_is_judged() {
    let mut r = good_report();
    r.execution = delay(200, Some(50.0));
    let e = eval(&timing(), r);
    assert_eq!(e.verdict, Verdict::Fail);
    assert_eq!(e.measurements[0].measured, Some(50.0));
    assert_eq!(e.message(), "execution p99 50ms > 5ms (200 samples)");

    let mut r = good_report();
    r.execution = delay(200, Some(1.0));
    assert_eq!(eval(&timing(), r).verdict, Verdict::Pass);
}

#[test]
fn min_samples_applies_to_the_steps_of_the_deadline_miss_ratio() {
    let slo = SloSpec {
        execution_p99: None,
        uplink_p99: None,
        downlink_p99: None,
        deadline_miss_ratio: Some(0.01),
        min_samples: 500,
        ..timing()
    };
    let mut r = good_report();
    r.steps = 499;
    r.deadline_miss_ratio = 0.9;
    let e = eval(&slo, r.clone());
    assert_eq!(e.verdict, Verdict::Inconclusive);
    assert_eq!(
        e.message(),
        "deadline-miss ratio has 499 samples (< minSamples), objective 0.01"
    );
    r.steps = 500;
    assert_eq!(eval(&slo, r).verdict, Verdict::Fail);
}

#[test]
fn a_missing_or_non_finite_p99_is_inconclusive() {
    for p99 in [None, Some(f64::NAN), Some(f64::INFINITY), Some(f64::NEG_INFINITY)] {
        let mut r = good_report();
        r.uplink = delay(1000, p99);
        let e = eval(&timing(), r);
        assert_eq!(e.verdict, Verdict::Inconclusive, "p99 {p99:?}");
        let m = &e.measurements[1];
        assert_eq!(
            (m.objective, m.verdict, m.measured),
            (Objective::UplinkP99, Verdict::Inconclusive, None)
        );
        assert_eq!(m.record().measured, None);
    }
}

#[test]
fn unset_objectives_are_not_evaluated() {
    let mut r = good_report();
    // Terrible uplink, downlink and misses, but only the execution time is an objective.
    r.uplink = delay(1000, Some(900.0));
    r.downlink = delay(0, None);
    r.deadline_miss_ratio = 0.9;
    let e = eval(&execution_only(200), r);
    assert_eq!(e.verdict, Verdict::Pass);
    assert_eq!(verdicts(&e), vec![(Objective::ExecutionP99, Verdict::Pass)]);
    assert_eq!(e.message(), "execution p99 0.61ms <= 5ms (1000 samples)");
}

#[test]
fn no_objective_at_all_passes_with_a_message_saying_so() {
    let slo = SloSpec {
        execution_p99: None,
        uplink_p99: None,
        downlink_p99: None,
        deadline_miss_ratio: None,
        ..timing()
    };
    let e = eval(
        &slo,
        StatusReport {
            revision: REV.into(),
            ..StatusReport::default()
        },
    );
    assert_eq!(e.verdict, Verdict::Pass);
    assert!(e.measurements.is_empty());
    assert_eq!(e.message(), "no objective is set in spec.slo");
    assert!(e.records().is_empty());
}

#[test]
fn an_unreachable_endpoint_is_inconclusive_without_measurements() {
    let e = slo::evaluate(&timing(), &Reading::Unreachable("connection refused".into()), REV);
    assert_eq!(e.verdict, Verdict::Inconclusive);
    assert!(e.measurements.is_empty());
    assert_eq!(
        e.no_reading.as_deref(),
        Some("status endpoint unreachable: connection refused")
    );
    assert_eq!(e.message(), "status endpoint unreachable: connection refused");
    assert!(e.records().is_empty());
}

#[test]
fn a_report_of_another_revision_is_inconclusive_without_measurements() {
    let mut r = good_report();
    // Even a report that would fail does not count against the wrong revision.
    r.execution = delay(1000, Some(99.0));
    r.revision = "0000000000".into();
    let e = eval(&timing(), r);
    assert_eq!(e.verdict, Verdict::Inconclusive);
    assert!(e.measurements.is_empty());
    assert_eq!(
        e.message(),
        format!("status endpoint reports revision \"0000000000\", not \"{REV}\"")
    );

    // A pod without EDGE_MPC_REVISION reports "".
    let mut r = good_report();
    r.revision = String::new();
    let e = eval(&timing(), r);
    assert_eq!(e.verdict, Verdict::Inconclusive);
    assert_eq!(
        e.no_reading,
        Some(format!("status endpoint reports revision \"\", not \"{REV}\""))
    );
}

// ---------------------------------------------------------------------------------------
// noData

#[test]
fn no_data_policy_maps_only_inconclusive_verdicts() {
    use NoDataPolicy::{Breach, Inconclusive, Pass};
    assert_eq!(
        slo::counted_as(Verdict::Inconclusive, Inconclusive),
        Verdict::Inconclusive
    );
    assert_eq!(slo::counted_as(Verdict::Inconclusive, Breach), Verdict::Fail);
    assert_eq!(slo::counted_as(Verdict::Inconclusive, Pass), Verdict::Pass);
    for policy in [Inconclusive, Breach, Pass] {
        assert_eq!(slo::counted_as(Verdict::Pass, policy), Verdict::Pass, "{policy:?}");
        assert_eq!(slo::counted_as(Verdict::Fail, policy), Verdict::Fail, "{policy:?}");
    }
}

#[test]
fn no_data_policy_defaults_to_inconclusive_and_reads_its_words() {
    assert_eq!(NoDataPolicy::default(), NoDataPolicy::Inconclusive);
    assert_eq!(SloSpec::default().no_data, NoDataPolicy::Inconclusive);
    for (word, policy) in [
        ("Inconclusive", NoDataPolicy::Inconclusive),
        ("Breach", NoDataPolicy::Breach),
        ("Pass", NoDataPolicy::Pass),
    ] {
        let slo: SloSpec = serde_json::from_value(serde_json::json!({ "noData": word })).expect(word);
        assert_eq!(slo.no_data, policy);
    }
}

#[test]
fn verdict_words_round_trip() {
    for v in [Verdict::Pass, Verdict::Fail, Verdict::Inconclusive] {
        assert_eq!(Verdict::parse(v.as_str()), Some(v));
        assert_eq!(v.to_string(), v.as_str());
    }
    assert_eq!(Verdict::Inconclusive.as_str(), "Inconclusive");
    assert_eq!(Verdict::parse("pass"), None);
    assert_eq!(Verdict::parse(""), None);
}

// ---------------------------------------------------------------------------------------
// Formatting

#[test]
fn format_ms_writes_three_significant_digits_as_a_go_duration() {
    for (ms, text) in [
        (0.482, "0.482ms"),
        (0.61, "0.61ms"),
        (0.0004, "0ms"),
        (0.0, "0ms"),
        (1.0, "1ms"),
        (2.5, "2.5ms"),
        (5.0, "5ms"),
        (9.876, "9.88ms"),
        (12.3, "12.3ms"),
        (12.34, "12.3ms"),
        (30.0, "30ms"),
        (99.99, "100ms"),
        (123.4, "123ms"),
        (1000.0, "1s"),
        (1250.0, "1.25s"),
        (12_345.0, "12.3s"),
        (-1.0, "-1ms"),
        (f64::NAN, "NaNms"),
        (f64::INFINITY, "infms"),
    ] {
        assert_eq!(slo::format_ms(ms), text, "{ms}");
    }
}

#[test]
fn format_ms_rounding_up_to_a_second_writes_seconds() {
    assert_eq!(slo::format_ms(999.6), "1s");
}

#[test]
fn format_ratio_writes_four_decimals_without_trailing_zeros() {
    for (ratio, text) in [
        (0.0213, "0.0213"),
        (0.01, "0.01"),
        (0.002, "0.002"),
        (0.5, "0.5"),
        (0.0, "0"),
        (1.0, "1"),
        (0.00004, "0"),
        (0.12344, "0.1234"),
    ] {
        assert_eq!(slo::format_ratio(ratio), text, "{ratio}");
    }
}

#[test]
fn measurement_records_are_the_status_strings() {
    let mut r = good_report();
    r.execution = delay(812, Some(12.3));
    r.downlink = delay(3, Some(2.0));
    r.deadline_miss_ratio = 0.0213;
    let e = eval(&timing(), r);
    assert_eq!(
        e.records(),
        vec![
            SloMeasurement {
                slo: "executionP99".into(),
                measured: Some("12.3ms".into()),
                threshold: "5ms".into(),
                samples: 812,
                verdict: "Fail".into(),
            },
            SloMeasurement {
                slo: "uplinkP99".into(),
                measured: Some("0.48ms".into()),
                threshold: "30ms".into(),
                samples: 1000,
                verdict: "Pass".into(),
            },
            SloMeasurement {
                slo: "downlinkP99".into(),
                measured: None,
                threshold: "30ms".into(),
                samples: 3,
                verdict: "Inconclusive".into(),
            },
            SloMeasurement {
                slo: "deadlineMissRatio".into(),
                measured: Some("0.0213".into()),
                threshold: "0.01".into(),
                samples: 1000,
                verdict: "Fail".into(),
            },
        ]
    );
}

#[test]
fn measurement_display_and_record_of_a_hand_made_measurement() {
    let m = Measurement {
        objective: Objective::DownlinkP99,
        measured: Some(1.5),
        threshold: 0.25,
        samples: 7,
        verdict: Verdict::Fail,
    };
    assert_eq!(m.to_string(), "downlink p99 1.5ms > 0.25ms (7 samples)");
    let rec = m.record();
    assert_eq!(rec.slo, "downlinkP99");
    assert_eq!(rec.measured.as_deref(), Some("1.5ms"));
    assert_eq!(rec.threshold, "0.25ms");
    assert_eq!((rec.samples, rec.verdict.as_str()), (7, "Fail"));
    // The record is what the CRD stores, in camelCase.
    assert_eq!(
        serde_json::to_value(&rec).expect("json"),
        serde_json::json!({"slo": "downlinkP99", "measured": "1.5ms", "threshold": "0.25ms", "samples": 7, "verdict": "Fail"})
    );
}

#[test]
fn objective_fields_and_labels() {
    let fields: Vec<&str> = Objective::ALL.iter().map(|o| o.field()).collect();
    assert_eq!(
        fields,
        [
            "executionP99",
            "uplinkP99",
            "downlinkP99",
            "deadlineMissRatio",
            "trackingErrorP99",
            "fallbackRatio",
            "solverFailureRatio"
        ]
    );
    let labels: Vec<&str> = Objective::ALL.iter().map(|o| o.label()).collect();
    assert_eq!(
        labels,
        [
            "execution p99",
            "uplink p99",
            "downlink p99",
            "deadline-miss ratio",
            "tracking error p99",
            "fallback ratio",
            "solver-failure ratio"
        ]
    );
}

// ---------------------------------------------------------------------------------------
// The probe

/// Reads one HTTP request head (a GET has no body) and returns it.
async fn read_request(sock: &mut tokio::net::TcpStream) -> String {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 1024];
    while !buf.windows(4).any(|w| w == b"\r\n\r\n") {
        let n = sock.read(&mut chunk).await.expect("read request");
        if n == 0 {
            break;
        }
        buf.extend_from_slice(&chunk[..n]);
    }
    String::from_utf8_lossy(&buf).into_owned()
}

/// A server on 127.0.0.1 that answers one request with `response` and closes; returns the
/// status URL and the request it got.
async fn serve_once(response: Vec<u8>) -> (String, tokio::task::JoinHandle<String>) {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let port = listener.local_addr().expect("addr").port();
    let server = tokio::spawn(async move {
        let (mut sock, _) = listener.accept().await.expect("accept");
        let request = read_request(&mut sock).await;
        sock.write_all(&response).await.expect("write response");
        sock.shutdown().await.ok();
        request
    });
    (probe::status_url("127.0.0.1", port), server)
}

fn http_response(status: &str, content_type: &str, body: &[u8]) -> Vec<u8> {
    let mut r = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    )
    .into_bytes();
    r.extend_from_slice(body);
    r
}

const TIMEOUT: StdDuration = StdDuration::from_secs(5);

#[test]
fn status_url_brackets_ipv6_hosts() {
    assert_eq!(probe::status_url("10.0.0.5", 9100), "http://10.0.0.5:9100/status");
    assert_eq!(probe::status_url("fd00::5", 9100), "http://[fd00::5]:9100/status");
}

#[tokio::test]
async fn probe_reads_a_status_report() {
    let mut report = good_report();
    report.counters.steps_total = 123_456;
    report.ros.node = "/hummingbird/edge_mpc_controller".into();
    report.solver.last_status = "solved".into();
    let body = serde_json::to_vec(&report).expect("json");
    let (url, server) = serve_once(http_response("200 OK", "application/json", &body)).await;
    let reading = StatusProbe::default().read(&url, TIMEOUT).await;
    assert_eq!(reading, Reading::Report(Box::new(report)));
    let request = server.await.expect("server");
    assert!(request.starts_with("GET /status HTTP/1.1\r\n"), "{request}");
}

#[tokio::test]
async fn probe_reading_feeds_the_evaluation() {
    let mut report = good_report();
    report.execution = delay(1000, Some(12.3));
    let body = serde_json::to_vec(&report).expect("json");
    let (url, _server) = serve_once(http_response("200 OK", "application/json", &body)).await;
    let reading = StatusProbe::default().read(&url, TIMEOUT).await;
    let e = slo::evaluate(&timing(), &reading, REV);
    assert_eq!(e.verdict, Verdict::Fail);
    assert_eq!(e.message(), "execution p99 12.3ms > 5ms (1000 samples)");
}

fn unreachable_reason(reading: &Reading) -> &str {
    match reading {
        Reading::Unreachable(why) => why,
        Reading::Report(r) => panic!("expected Unreachable, got a report {r:?}"),
    }
}

#[tokio::test]
async fn probe_an_http_error_is_unreachable() {
    let (url, _server) = serve_once(http_response("503 Service Unavailable", "text/plain", b"not ready")).await;
    let reading = StatusProbe::default().read(&url, TIMEOUT).await;
    let why = unreachable_reason(&reading);
    assert!(why.starts_with(&url), "{why}");
    assert!(why.contains("503"), "{why}");
}

#[tokio::test]
async fn probe_a_document_that_is_not_json_is_unreachable() {
    let (url, _server) = serve_once(http_response("200 OK", "text/plain", b"hello, world")).await;
    let reading = StatusProbe::default().read(&url, TIMEOUT).await;
    let why = unreachable_reason(&reading);
    assert!(why.starts_with(&url), "{why}");
    assert!(why.contains("not a controller status document"), "{why}");
}

#[tokio::test]
async fn probe_json_that_is_not_a_status_report_is_unreachable() {
    let (url, _server) = serve_once(http_response("200 OK", "application/json", br#"{"revision": 3}"#)).await;
    let reading = StatusProbe::default().read(&url, TIMEOUT).await;
    assert!(unreachable_reason(&reading).contains("not a controller status document"));
}

#[tokio::test]
async fn probe_a_closed_port_is_unreachable() {
    let port = {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        listener.local_addr().expect("addr").port()
    };
    let url = probe::status_url("127.0.0.1", port);
    let started = Instant::now();
    let reading = StatusProbe::default().read(&url, TIMEOUT).await;
    let why = unreachable_reason(&reading);
    assert!(why.starts_with(&url), "{why}");
    // Refused at once, not timed out.
    assert!(!why.contains("no answer within"), "{why}");
    assert!(started.elapsed() < StdDuration::from_secs(3), "{:?}", started.elapsed());
}

#[tokio::test]
async fn probe_a_server_that_never_answers_is_unreachable_within_the_timeout() {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let port = listener.local_addr().expect("addr").port();
    let server = tokio::spawn(async move {
        let (mut sock, _) = listener.accept().await.expect("accept");
        let _ = read_request(&mut sock).await;
        // Hold the connection open without answering.
        tokio::time::sleep(StdDuration::from_secs(30)).await;
        drop(sock);
    });
    let url = probe::status_url("127.0.0.1", port);
    let timeout = StdDuration::from_millis(300);
    let started = Instant::now();
    let reading = StatusProbe::default().read(&url, timeout).await;
    let elapsed = started.elapsed();
    let why = unreachable_reason(&reading);
    assert_eq!(why, format!("{url}: no answer within 300ms"));
    assert!(elapsed >= StdDuration::from_millis(290), "{elapsed:?}");
    assert!(elapsed < StdDuration::from_secs(2), "{elapsed:?}");
    server.abort();
}

// ---------------------------------------------------------------------------------------
// Control quality, and what a shadow is judged on

fn with_quality(mut r: StatusReport, tracking_p99: Option<f64>, fallbacks: f64, failures: f64) -> StatusReport {
    r.quality = edge_mpc_api::status::Quality {
        steps_with_state: 1000,
        tracking_error: edge_mpc_api::status::DistanceSummary {
            samples: if tracking_p99.is_some() { 1000 } else { 0 },
            p50_m: tracking_p99.map(|v| v / 3.0),
            p99_m: tracking_p99,
            max_m: tracking_p99.map(|v| v * 1.5),
        },
        fallbacks: (fallbacks * 1000.0) as u64,
        fallback_ratio: fallbacks,
        solver_failures: (failures * 1000.0) as u64,
        solver_failure_ratio: failures,
    };
    r
}

#[test]
fn the_default_objectives_include_control_quality_that_good_flights_meet() {
    let slo = SloSpec::default();
    let e = eval(&slo, with_quality(good_report(), Some(0.012), 0.0, 0.0));
    assert_eq!(e.verdict, Verdict::Pass, "{}", e.message());
    // Every objective is measured by default (their names are pinned above).
    let measured: Vec<Objective> = e.measurements.iter().map(|m| m.objective).collect();
    assert_eq!(measured, Objective::ALL);
}

#[test]
fn fast_but_useless_fails_on_fallbacks_and_solver_failures() {
    // Every solve hits its time limit: every step sends a fallback, the timing is fine.
    let slo = SloSpec::default();
    let e = eval(&slo, with_quality(good_report(), Some(0.03), 1.0, 1.0));
    assert_eq!(e.verdict, Verdict::Fail);
    assert_eq!(
        e.message(),
        "fallback ratio 1 > 0.05 (1000 samples), solver-failure ratio 1 > 0.05 (1000 samples)"
    );
    let e = eval(&slo, with_quality(good_report(), Some(2.5), 0.0, 0.0));
    assert_eq!(e.message(), "tracking error p99 2.5m > 0.5m (1000 samples)");
}

#[test]
fn a_shadow_is_not_judged_on_what_it_cannot_measure() {
    let slo = SloSpec::default();
    // Nothing on the downlink (it sends nothing), the tracking error of another's flight.
    let mut r = with_quality(good_report(), Some(3.0), 0.0, 0.0);
    r.downlink = delay(0, None);
    let commanding = slo::evaluate_as(&slo, &reading(r.clone()), REV, slo::Mode::Commanding);
    assert_eq!(commanding.verdict, Verdict::Fail);
    let shadow = slo::evaluate_as(&slo, &reading(r), REV, slo::Mode::Shadow);
    assert_eq!(shadow.verdict, Verdict::Pass, "{}", shadow.message());
    let not_measured: Vec<&str> = shadow
        .measurements
        .iter()
        .filter(|m| m.verdict == Verdict::NotMeasured)
        .map(|m| m.objective.field())
        .collect();
    assert_eq!(not_measured, ["downlinkP99", "trackingErrorP99"]);
    let record = shadow.records();
    let downlink = record.iter().find(|m| m.slo == "downlinkP99").expect("downlink record");
    assert_eq!(
        (downlink.verdict.as_str(), downlink.measured.as_ref()),
        ("NotMeasured", None)
    );
    assert!(
        shadow.message().contains("downlink p99 not measured in shadow"),
        "{}",
        shadow.message()
    );
}

#[test]
fn a_partial_slo_block_keeps_the_control_quality_objectives() {
    // The e2e's and the examples' slo blocks set only timing objectives: the quality
    // objectives stay on at their defaults (a ratio of 1 turns one off).
    let slo: SloSpec = serde_json::from_value(serde_json::json!({"executionP99": "5ms", "window": "10s"}))
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        (slo.tracking_error_p99, slo.fallback_ratio, slo.solver_failure_ratio),
        (Some(0.5), Some(0.05), Some(0.05))
    );
    let off: SloSpec =
        serde_json::from_value(serde_json::json!({"fallbackRatio": 1.0})).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(off.fallback_ratio, Some(1.0));
}
