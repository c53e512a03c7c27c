//! The monitoring of deploy/monitoring against the code, without a cluster: the
//! PrometheusRule and the PodMonitors parsed into typed structs, every PromQL expression
//! of the alerts and of the Grafana dashboard parsed by a PromQL parser (promql-parser,
//! a port of Prometheus' own), and every metric an expression reads looked up in the
//! exposition of the registries the operator and the controller really build. A metric,
//! label, label value, port or pod label renamed in the code and not in the manifests
//! fails here.
//!
//! Then Prometheus' own promtool (scripts/promtool.sh finds it, or unpacks Debian's)
//! checks the rule file, the PrometheusRule's `.spec`, and runs the alerts' unit tests,
//! deploy/monitoring/rules-test.yaml, on it; their input series are checked against the
//! registries too. Without promtool those tests print SKIPPED and pass, unless `CI` is set.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use edge_mpc_controller::telemetry::{StepMarks, Telemetry};
use edge_mpc_operator::crd::{MpcController, MpcControllerStatus};
use edge_mpc_operator::desired;
use edge_mpc_operator::metrics::{Metrics, ReasonLabel, ResultLabel};
use edge_mpc_operator::names;
use edge_mpc_operator::slo::Verdict;
use k8s_openapi::api::apps::v1::Deployment;
use k8s_openapi::api::core::v1::Pod;
use k8s_openapi::apimachinery::pkg::apis::meta::v1::{Condition, LabelSelector, ObjectMeta, Time};
use promql_parser::label::{MatchOp, Matcher};
use promql_parser::parser::value::ValueType;
use promql_parser::parser::{self, Expr, LabelModifier, VectorMatchCardinality, VectorSelector};
use promql_parser::util::{ExprVisitor, walk_expr};
use serde::Deserialize;

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

fn read(path: &str) -> String {
    let p = repo(path);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

// ---------------------------------------------------------------------------------------
// The manifests, typed. The prometheus-operator's schemas are closed: an unknown field
// (a typo such as `anotations`) is an error, as the API server would make it.

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct PrometheusRule {
    api_version: String,
    kind: String,
    metadata: ObjectMeta,
    spec: PrometheusRuleSpec,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PrometheusRuleSpec {
    groups: Vec<RuleGroup>,
}

/// monitoring.coreos.com/v1 RuleGroup (its field names are Prometheus' own).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RuleGroup {
    name: String,
    interval: Option<String>,
    query_offset: Option<String>,
    limit: Option<u32>,
    partial_response_strategy: Option<String>,
    labels: Option<BTreeMap<String, String>>,
    rules: Vec<Rule>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Rule {
    alert: Option<String>,
    record: Option<String>,
    expr: String,
    #[serde(rename = "for")]
    for_: Option<String>,
    keep_firing_for: Option<String>,
    #[serde(default)]
    labels: BTreeMap<String, String>,
    #[serde(default)]
    annotations: BTreeMap<String, String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct PodMonitor {
    api_version: String,
    kind: String,
    metadata: ObjectMeta,
    spec: PodMonitorSpec,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct PodMonitorSpec {
    selector: LabelSelector,
    namespace_selector: Option<NamespaceSelector>,
    pod_metrics_endpoints: Vec<PodMetricsEndpoint>,
    job_label: Option<String>,
    pod_target_labels: Option<Vec<String>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct NamespaceSelector {
    any: Option<bool>,
    match_names: Option<Vec<String>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct PodMetricsEndpoint {
    port: String,
    path: String,
    interval: Option<String>,
    scrape_timeout: Option<String>,
    honor_labels: Option<bool>,
    #[serde(default)]
    relabelings: Vec<Relabeling>,
    #[serde(default)]
    metric_relabelings: Vec<Relabeling>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct Relabeling {
    #[serde(default)]
    source_labels: Vec<String>,
    target_label: Option<String>,
    replacement: Option<String>,
    regex: Option<String>,
    separator: Option<String>,
    action: Option<String>,
}

/// The parts of a Grafana dashboard that are checked; Grafana's own schema is open.
#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct Dashboard {
    uid: String,
    title: String,
    schema_version: u32,
    templating: Templating,
    panels: Vec<Panel>,
}

#[derive(Debug, Deserialize)]
struct Templating {
    list: Vec<Variable>,
}

#[derive(Debug, Deserialize)]
struct Variable {
    name: String,
    #[serde(rename = "type")]
    kind: String,
    query: Option<serde_json::Value>,
    definition: Option<String>,
    datasource: Option<DataSourceRef>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct Panel {
    id: u64,
    #[serde(rename = "type")]
    kind: String,
    title: String,
    datasource: Option<DataSourceRef>,
    grid_pos: GridPos,
    #[serde(default)]
    targets: Vec<Target>,
    /// A collapsed row's panels.
    #[serde(default)]
    panels: Vec<Panel>,
}

#[derive(Debug, Deserialize)]
struct DataSourceRef {
    #[serde(rename = "type")]
    kind: Option<String>,
    uid: String,
}

#[derive(Debug, Deserialize, Clone, Copy)]
struct GridPos {
    h: u32,
    w: u32,
    x: u32,
    y: u32,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct Target {
    ref_id: Option<String>,
    expr: Option<String>,
    datasource: Option<DataSourceRef>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct Kustomization {
    api_version: String,
    kind: String,
    #[serde(default)]
    resources: Vec<String>,
    #[serde(default)]
    config_map_generator: Vec<ConfigMapGenerator>,
}

#[derive(Debug, Deserialize)]
struct ConfigMapGenerator {
    name: String,
    #[serde(default)]
    files: Vec<String>,
}

fn prometheus_rule() -> PrometheusRule {
    serde_yaml_ng::from_str(&read("deploy/monitoring/prometheusrule.yaml"))
        .unwrap_or_else(|e| panic!("prometheusrule.yaml: {e}"))
}

fn pod_monitors() -> Vec<PodMonitor> {
    let text = read("deploy/monitoring/podmonitor.yaml");
    serde_yaml_ng::Deserializer::from_str(&text)
        .map(|doc| PodMonitor::deserialize(doc).unwrap_or_else(|e| panic!("podmonitor.yaml: {e}")))
        .collect()
}

fn dashboard() -> Dashboard {
    serde_json::from_str(&read("deploy/monitoring/grafana-dashboard.json"))
        .unwrap_or_else(|e| panic!("grafana-dashboard.json: {e}"))
}

// ---------------------------------------------------------------------------------------
// What the code exposes.

/// The series of a text exposition: each sample's name and the label names it carries.
#[derive(Debug, Default)]
struct Exposition {
    series: BTreeMap<String, BTreeSet<String>>,
}

impl Exposition {
    fn parse(text: &str) -> Self {
        let mut families = BTreeMap::new();
        let mut series: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for line in text.lines() {
            if let Some(rest) = line.strip_prefix("# TYPE ") {
                let mut words = rest.split_whitespace();
                if let (Some(name), Some(kind)) = (words.next(), words.next()) {
                    families.insert(name.to_owned(), kind.to_owned());
                }
                continue;
            }
            if line.starts_with('#') || line.trim().is_empty() {
                continue;
            }
            let end = line.find(['{', ' ']).unwrap_or(line.len());
            let labels = match line[end..].strip_prefix('{') {
                Some(rest) => label_names(rest),
                None => Vec::new(),
            };
            series.entry(line[..end].to_owned()).or_default().extend(labels);
        }
        // Every family shows at least one sample: a labelled family nobody touched would
        // show only its HELP and TYPE, and its names could not be checked.
        for (family, kind) in &families {
            let names: Vec<String> = match kind.as_str() {
                "counter" => vec![format!("{family}_total")],
                "histogram" => ["_bucket", "_sum", "_count"]
                    .iter()
                    .map(|s| format!("{family}{s}"))
                    .collect(),
                _ => vec![family.clone()],
            };
            for n in names {
                assert!(
                    series.contains_key(&n),
                    "family {family} ({kind}) has no sample {n}: touch it in this test's exposition"
                );
            }
        }
        assert!(!series.is_empty(), "an empty exposition");
        Self { series }
    }
}

/// The label names of `a="x",b="y\"z"}`.
fn label_names(mut s: &str) -> Vec<String> {
    let mut names = Vec::new();
    while let Some(eq) = s.find("=\"") {
        names.push(s[..eq].trim_start_matches(',').trim().to_owned());
        // Skip the quoted value.
        let bytes = s.as_bytes();
        let mut i = eq + 2;
        while i < bytes.len() && bytes[i] != b'"' {
            i += if bytes[i] == b'\\' { 2 } else { 1 };
        }
        s = &s[(i + 1).min(s.len())..];
        if s.starts_with('}') {
            break;
        }
    }
    names
}

fn condition(type_: &str, status: &str, reason: &str) -> Condition {
    Condition {
        type_: type_.into(),
        status: status.into(),
        reason: reason.into(),
        message: String::new(),
        observed_generation: Some(1),
        last_transition_time: Time(jiff::Timestamp::UNIX_EPOCH),
    }
}

/// The operator's registry, every labelled family touched once.
fn operator_exposition() -> Exposition {
    let m = Metrics::default();
    m.observe_reconcile(Duration::from_millis(2), Some("api"));
    m.observe_evaluation(Verdict::Fail.as_str());
    m.handovers
        .get_or_create(&ReasonLabel {
            reason: names::REASON_ROLLOUT.into(),
        })
        .inc();
    m.preflights
        .get_or_create(&ResultLabel {
            result: "passed".into(),
        })
        .inc();
    let status = MpcControllerStatus {
        conditions: vec![condition(names::SLOS_MET, "False", names::LATENCY_SLO_BREACHED)],
        ..MpcControllerStatus::default()
    };
    m.observe_status(&circle(), &status);
    Exposition::parse(&m.encode())
}

/// The controller's registry, every labelled family touched once.
fn controller_exposition() -> Exposition {
    let t = Telemetry::new(Duration::from_secs(10));
    t.step(Instant::now(), 0.001, StepMarks::default(), Some((0.0005, 3, "solved")));
    t.malformed("/odometry");
    t.non_finite("/odometry");
    Exposition::parse(&t.prometheus_text())
}

// ---------------------------------------------------------------------------------------
// The scrape: which job reads which registry, and the labels Prometheus adds.

/// Labels the prometheus-operator puts on every target of a PodMonitor.
const POD_MONITOR_TARGET_LABELS: &[&str] = &["job", "instance", "namespace", "pod", "container", "endpoint"];

#[derive(Debug)]
struct Job {
    exposition: Exposition,
    target_labels: BTreeSet<String>,
}

/// The metrics world the expressions run in: the jobs of podmonitor.yaml, each with the
/// registry its pods serve.
struct World {
    jobs: BTreeMap<String, Job>,
}

fn job_of(monitor: &PodMonitor) -> String {
    let endpoint = &monitor.spec.pod_metrics_endpoints[0];
    endpoint
        .relabelings
        .iter()
        .find(|r| r.target_label.as_deref() == Some("job"))
        .and_then(|r| r.replacement.clone())
        .unwrap_or_else(|| panic!("PodMonitor {:?} must set its job", monitor.metadata.name))
}

fn world() -> World {
    let mut jobs = BTreeMap::new();
    for m in pod_monitors() {
        let job = job_of(&m);
        let exposition = match job.as_str() {
            "edge-mpc-operator" => operator_exposition(),
            "edge-mpc-controller" => controller_exposition(),
            other => panic!("PodMonitor job {other}: which registry does it scrape?"),
        };
        let mut target_labels: BTreeSet<String> = POD_MONITOR_TARGET_LABELS.iter().map(|s| s.to_string()).collect();
        for e in &m.spec.pod_metrics_endpoints {
            target_labels.extend(e.relabelings.iter().filter_map(|r| r.target_label.clone()));
        }
        target_labels.retain(|l| !l.starts_with("__"));
        jobs.insert(
            job,
            Job {
                exposition,
                target_labels,
            },
        );
    }
    assert_eq!(
        jobs.keys().map(String::as_str).collect::<Vec<_>>(),
        ["edge-mpc-controller", "edge-mpc-operator"]
    );
    World { jobs }
}

/// Known values of the labels the expressions match on, from the code's own words.
fn known_values(label: &str) -> Option<Vec<String>> {
    let words: Vec<&str> = match label {
        "condition" => vec![
            names::READY,
            names::PROGRESSING,
            names::DEGRADED,
            names::ROLLED_BACK,
            names::SLOS_MET,
            names::STANDBY_READY,
        ],
        "status" => vec!["True", "False", "Unknown"],
        "reason" => vec![names::LATENCY_SLO_BREACHED],
        "verdict" => vec![
            Verdict::Pass.as_str(),
            Verdict::Fail.as_str(),
            Verdict::Inconclusive.as_str(),
        ],
        // Metrics::observe_reconcile's word for a pass without an error.
        "result" => vec!["ok"],
        _ => return None,
    };
    Some(words.into_iter().map(str::to_owned).collect())
}

// ---------------------------------------------------------------------------------------
// PromQL.

/// Every selector of an expression, and every label named in a `by`, `without`, `on`,
/// `ignoring` or `group_*` clause.
#[derive(Default)]
struct Walk {
    selectors: Vec<VectorSelector>,
    clause_labels: BTreeSet<String>,
}

impl ExprVisitor for Walk {
    type Error = String;
    fn pre_visit(&mut self, e: &Expr) -> Result<bool, String> {
        match e {
            Expr::VectorSelector(vs) => self.selectors.push(vs.clone()),
            Expr::MatrixSelector(ms) => self.selectors.push(ms.vs.clone()),
            Expr::Aggregate(a) => {
                if let Some(m) = &a.modifier {
                    self.clause_labels.extend(m.labels().labels.iter().cloned());
                }
            }
            Expr::Binary(b) => {
                if let Some(m) = &b.modifier {
                    if let Some(matching) = &m.matching {
                        self.clause_labels.extend(matching.labels().labels.iter().cloned());
                    }
                    if let Some(group) = m.card.labels() {
                        self.clause_labels.extend(group.labels.iter().cloned());
                    }
                }
            }
            _ => {}
        }
        Ok(true)
    }
}

fn all_matchers(vs: &VectorSelector) -> Vec<&Matcher> {
    vs.matchers
        .matchers
        .iter()
        .chain(vs.matchers.or_matchers.iter().flatten())
        .collect()
}

fn equal_matcher<'a>(vs: &'a VectorSelector, label: &str) -> Option<&'a str> {
    all_matchers(vs)
        .into_iter()
        .find(|m| m.name == label && matches!(m.op, MatchOp::Equal))
        .map(|m| m.value.as_str())
}

/// The metric name a selector reads: its name, or its `__name__` matcher.
fn metric_name(vs: &VectorSelector) -> Result<String, String> {
    if let Some(n) = &vs.name {
        return Ok(n.clone());
    }
    match all_matchers(vs).into_iter().find(|m| m.name == "__name__") {
        Some(m) if matches!(m.op, MatchOp::Equal) => Ok(m.value.clone()),
        Some(m) => Err(format!("selector {vs}: name it, not by a {} matcher", m.op)),
        None => Err(format!("selector {vs} names no metric")),
    }
}

impl World {
    /// The job a selector reads, and the labels its series carry once scraped.
    fn selector(&self, vs: &VectorSelector) -> Result<(&str, BTreeSet<String>), String> {
        let name = metric_name(vs)?;
        let job = equal_matcher(vs, "job").ok_or_else(|| format!("selector {vs}: no job=\"...\" matcher"))?;
        let (job, j) = self
            .jobs
            .get_key_value(job)
            .ok_or_else(|| format!("selector {vs}: no PodMonitor sets job {job}"))?;
        let mut labels = j.target_labels.clone();
        if name == "up" {
            // A series Prometheus makes for each target.
        } else {
            let own = j
                .exposition
                .series
                .get(&name)
                .ok_or_else(|| format!("metric {name} (job {job}) is not in the exposition of its registry"))?;
            labels.extend(own.iter().cloned());
        }
        Ok((job.as_str(), labels))
    }

    /// Parses one expression and checks every selector and clause in it. Returns the
    /// selectors.
    fn check(&self, what: &str, expr: &str) -> Result<Vec<VectorSelector>, String> {
        let ast = parser::parse(expr).map_err(|e| format!("{what}: PromQL does not parse: {e}\n{expr}"))?;
        let mut walk = Walk::default();
        walk_expr(&mut walk, &ast)?;
        if walk.selectors.is_empty() {
            return Err(format!("{what}: reads no metric"));
        }
        let mut all_labels = BTreeSet::from(["le".to_owned()]);
        for vs in &walk.selectors {
            let (_, labels) = self.selector(vs).map_err(|e| format!("{what}: {e}"))?;
            for m in all_matchers(vs) {
                if m.name == "__name__" {
                    continue;
                }
                if !labels.contains(&m.name) {
                    return Err(format!(
                        "{what}: selector {vs} matches on label {}, which its series do not carry ({labels:?})",
                        m.name
                    ));
                }
                if let (Some(known), MatchOp::Equal | MatchOp::NotEqual) = (known_values(&m.name), &m.op)
                    && !known.contains(&m.value)
                {
                    return Err(format!(
                        "{what}: selector {vs}: {}={:?} is none of the values the code writes, {known:?}",
                        m.name, m.value
                    ));
                }
            }
            all_labels.extend(labels);
        }
        if let Some(l) = walk.clause_labels.iter().find(|l| !all_labels.contains(*l)) {
            return Err(format!(
                "{what}: groups or matches on label {l}, which no series of it carries"
            ));
        }
        Ok(walk.selectors)
    }

    /// The labels of the series an expression returns, where this can tell (None: it cannot).
    fn output_labels(&self, e: &Expr) -> Option<BTreeSet<String>> {
        match e {
            Expr::VectorSelector(vs) => self.selector(vs).ok().map(|(_, l)| l),
            Expr::MatrixSelector(ms) => self.selector(&ms.vs).ok().map(|(_, l)| l),
            Expr::Paren(p) => self.output_labels(&p.expr),
            Expr::Unary(u) => self.output_labels(&u.expr),
            Expr::Subquery(s) => self.output_labels(&s.expr),
            Expr::NumberLiteral(_) | Expr::StringLiteral(_) => Some(BTreeSet::new()),
            Expr::Aggregate(a) => match (a.op.to_string().as_str(), &a.modifier) {
                ("topk" | "bottomk" | "limitk" | "limit_ratio", _) => self.output_labels(&a.expr),
                ("count_values", _) => None,
                (_, Some(LabelModifier::Include(by))) => Some(by.labels.iter().cloned().collect()),
                (_, Some(LabelModifier::Exclude(without))) => self
                    .output_labels(&a.expr)
                    .map(|l| l.into_iter().filter(|x| !without.labels.contains(x)).collect()),
                (_, None) => Some(BTreeSet::new()),
            },
            Expr::Call(c) => {
                let args: Vec<&Expr> = c.args.args.iter().map(|a| a.as_ref()).collect();
                match c.func.name {
                    // absent() keeps the equality matchers of a plain selector only.
                    "absent" | "absent_over_time" => Some(match args.first() {
                        Some(Expr::VectorSelector(vs)) => equal_labels(vs),
                        Some(Expr::MatrixSelector(ms)) => equal_labels(&ms.vs),
                        _ => BTreeSet::new(),
                    }),
                    "histogram_quantile" => self.output_labels(args.get(1)?).map(|mut l| {
                        l.remove("le");
                        l
                    }),
                    "label_replace" | "label_join" => None,
                    _ => match args
                        .iter()
                        .find(|a| matches!(a.value_type(), ValueType::Vector | ValueType::Matrix))
                    {
                        Some(a) => self.output_labels(a),
                        None => Some(BTreeSet::new()),
                    },
                }
            }
            Expr::Binary(b) => {
                let (lt, rt) = (b.lhs.value_type(), b.rhs.value_type());
                if lt == ValueType::Scalar {
                    return self.output_labels(&b.rhs);
                }
                if rt == ValueType::Scalar {
                    return self.output_labels(&b.lhs);
                }
                let lhs = self.output_labels(&b.lhs)?;
                match b.op.to_string().as_str() {
                    "and" | "unless" => Some(lhs),
                    "or" => Some(lhs.union(&self.output_labels(&b.rhs)?).cloned().collect()),
                    _ => match &b.modifier {
                        None => Some(lhs),
                        Some(m) => match (&m.card, &m.matching) {
                            (VectorMatchCardinality::OneToOne, Some(LabelModifier::Include(on))) => {
                                Some(on.labels.iter().cloned().collect())
                            }
                            (VectorMatchCardinality::OneToOne, Some(LabelModifier::Exclude(ignoring))) => {
                                Some(lhs.into_iter().filter(|l| !ignoring.labels.contains(l)).collect())
                            }
                            (VectorMatchCardinality::OneToOne, None) => Some(lhs),
                            _ => None,
                        },
                    },
                }
            }
            Expr::Extension(_) => None,
        }
    }
}

fn equal_labels(vs: &VectorSelector) -> BTreeSet<String> {
    all_matchers(vs)
        .into_iter()
        .filter(|m| matches!(m.op, MatchOp::Equal) && m.name != "__name__")
        .map(|m| m.name.clone())
        .collect()
}

/// A Prometheus duration (`1m`, `1h30m`, `0s`; units y w d h m s ms, each once, largest first).
fn prometheus_duration(s: &str) -> Option<Duration> {
    const UNITS: &[(&str, u64)] = &[
        ("y", 365 * 86_400_000),
        ("w", 7 * 86_400_000),
        ("d", 86_400_000),
        ("h", 3_600_000),
        ("m", 60_000),
        ("s", 1000),
        ("ms", 1),
    ];
    if s == "0" {
        return Some(Duration::ZERO);
    }
    let mut rest = s;
    let mut next_unit = 0;
    let mut ms = 0u64;
    while !rest.is_empty() {
        let digits = rest.find(|c: char| !c.is_ascii_digit()).unwrap_or(rest.len());
        if digits == 0 {
            return None;
        }
        let n: u64 = rest[..digits].parse().ok()?;
        rest = &rest[digits..];
        let letters = rest.find(|c: char| c.is_ascii_digit()).unwrap_or(rest.len());
        let i = UNITS.iter().position(|(u, _)| *u == &rest[..letters])?;
        if i < next_unit {
            return None;
        }
        next_unit = i + 1;
        ms = ms.checked_add(n.checked_mul(UNITS[i].1)?)?;
        rest = &rest[letters..];
    }
    (!s.is_empty()).then_some(Duration::from_millis(ms))
}

/// The `{{ ... }}` actions of a Go template.
fn template_actions(text: &str) -> Vec<&str> {
    text.split("{{")
        .skip(1)
        .filter_map(|a| a.split_once("}}").map(|(inner, _)| inner))
        .collect()
}

/// The `$labels.X` a Go template of an alert reads.
fn template_labels(text: &str) -> BTreeSet<String> {
    text.match_indices("$labels.")
        .map(|(i, m)| {
            text[i + m.len()..]
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect()
        })
        .collect()
}

// ---------------------------------------------------------------------------------------
// The tests.

#[test]
fn durations_parse_as_prometheus_does() {
    assert_eq!(prometheus_duration("1m"), Some(Duration::from_secs(60)));
    assert_eq!(prometheus_duration("1h30m"), Some(Duration::from_secs(5400)));
    assert_eq!(prometheus_duration("0s"), Some(Duration::ZERO));
    assert_eq!(prometheus_duration("250ms"), Some(Duration::from_millis(250)));
    for bad in ["", "5", "1x", "m", "30m1h", "1m1m", "1.5m", "-1m"] {
        assert_eq!(prometheus_duration(bad), None, "{bad}");
    }
    // The PromQL parser agrees on the valid ones.
    assert_eq!(
        promql_parser::util::parse_duration("1h30m"),
        Ok(Duration::from_secs(5400))
    );
}

#[test]
fn exposition_reads_names_and_labels() {
    let e = Exposition::parse(
        "# TYPE a counter\na_total{x=\"1\",y=\"q\\\"u,o=te\"} 3\n# TYPE b histogram\nb_bucket{le=\"+Inf\"} 1\nb_sum 1\nb_count 1\n# EOF\n",
    );
    assert_eq!(e.series["a_total"], BTreeSet::from(["x".into(), "y".into()]));
    assert_eq!(e.series["b_bucket"], BTreeSet::from(["le".into()]));
    assert!(e.series["b_sum"].is_empty());
}

#[test]
fn alerts_are_complete_and_read_real_metrics() {
    let rule = prometheus_rule();
    assert_eq!(rule.api_version, "monitoring.coreos.com/v1");
    assert_eq!(rule.kind, "PrometheusRule");
    let labels = rule.metadata.labels.clone().unwrap_or_default();
    assert!(
        labels.contains_key("release"),
        "kube-prometheus-stack selects PrometheusRules by their release label"
    );
    let world = world();
    let mut names = BTreeSet::new();
    let mut alerts = Vec::new();
    let mut errors = Vec::new();
    assert!(!rule.spec.groups.is_empty());
    for g in &rule.spec.groups {
        assert!(!g.rules.is_empty(), "group {} has no rules", g.name);
        if let Some(i) = &g.interval {
            assert!(prometheus_duration(i).is_some(), "group {}: interval {i:?}", g.name);
        }
        assert!(g.query_offset.is_none() && g.limit.is_none() && g.partial_response_strategy.is_none());
        assert!(g.labels.is_none());
        for r in &g.rules {
            let name = r
                .alert
                .clone()
                .unwrap_or_else(|| panic!("group {}: only alerts here, not {:?}", g.name, r.record));
            assert!(r.record.is_none(), "{name}");
            assert!(names.insert(name.clone()), "alert {name} twice");
            assert!(
                name.chars().all(|c| c.is_ascii_alphanumeric()) && name.starts_with("EdgeMpc"),
                "alert name {name}"
            );
            let what = format!("alert {name}");
            let for_ = r.for_.as_deref().unwrap_or_else(|| panic!("{what}: no `for`"));
            assert!(prometheus_duration(for_).is_some(), "{what}: for {for_:?}");
            if let Some(k) = &r.keep_firing_for {
                assert!(prometheus_duration(k).is_some(), "{what}: keep_firing_for {k:?}");
            }
            let severity = r.labels.get("severity").map(String::as_str);
            assert!(
                matches!(severity, Some("critical" | "warning" | "info")),
                "{what}: severity {severity:?}"
            );
            for key in ["summary", "description", "runbook"] {
                let text = r.annotations.get(key).map(|s| s.trim()).unwrap_or_default();
                assert!(!text.is_empty(), "{what}: annotation {key} missing");
                assert_eq!(
                    text.matches("{{").count(),
                    text.matches("}}").count(),
                    "{what}: {key}: unbalanced template braces"
                );
            }
            assert!(!r.annotations["summary"].contains('\n'), "{what}: summary on one line");
            // The description says which series and how much: {{ $labels.* }}, {{ $value }}
            // (or a query of its own, for an alert on absent series).
            let description = &r.annotations["description"];
            assert!(
                ["{{ $labels.", "{{ $value", "query `"]
                    .iter()
                    .any(|t| description.contains(t)),
                "{what}: the description names no label, value or query"
            );
            // The PromQL of the templates' own queries (`...` raw strings in a {{ }} action,
            // %s for a label).
            for (key, text) in &r.annotations {
                for (n, q) in template_actions(text)
                    .iter()
                    .flat_map(|a| a.split('`').skip(1).step_by(2))
                    .enumerate()
                {
                    if let Err(e) = world.check(&format!("{what}: {key} query {n}"), &q.replace("%s", "x")) {
                        errors.push(e);
                    }
                }
            }
            assert!(
                r.annotations["runbook"].contains("kubectl "),
                "{what}: the runbook says what to run"
            );
            match world.check(&what, &r.expr) {
                Ok(_) => alerts.push((what, r)),
                Err(e) => errors.push(e),
            }
        }
    }
    assert!(errors.is_empty(), "{}", errors.join("\n"));
    // Each alert's templates read only labels its expression returns.
    for (what, r) in alerts {
        let ast = parser::parse(&r.expr).expect("parsed above");
        let out = world
            .output_labels(&ast)
            .unwrap_or_else(|| panic!("{what}: cannot tell the labels of its result"));
        for (key, text) in &r.annotations {
            for l in template_labels(text) {
                assert!(
                    out.contains(&l),
                    "{what}: {key} reads $labels.{l}, but its expression returns only {out:?}"
                );
            }
        }
    }
    // The alerts the operator's documentation promises.
    for want in [
        "EdgeMpcLatencySLOBreached",
        "EdgeMpcRolledBack",
        "EdgeMpcCommanderSilent",
        "EdgeMpcStandbyNotReady",
        "EdgeMpcOperatorNotLeading",
    ] {
        assert!(names.contains(want), "alert {want} missing");
    }
}

/// The user variables of the dashboard and the values the expressions are tried with.
fn variable_value(name: &str) -> Option<&'static str> {
    Some(match name {
        "namespace" => "flight",
        "mpccontroller" => "hb",
        // Grafana's own.
        "__rate_interval" => "1m",
        "__interval" => "30s",
        "__range" => "1h",
        _ => return None,
    })
}

/// Replaces `$name`, `${name}`, `${name:format}` and `[[name]]` by their values.
fn substitute(expr: &str, defined: &BTreeSet<String>) -> Result<String, String> {
    let value = |name: &str| -> Result<&'static str, String> {
        if !name.starts_with("__") && !defined.contains(name) {
            return Err(format!("${name} is no variable of the dashboard"));
        }
        variable_value(name).ok_or_else(|| format!("${name}: give it a value in this test"))
    };
    let mut out = String::new();
    let mut rest = expr;
    while let Some(i) = rest.find(['$', '[']) {
        out.push_str(&rest[..i]);
        let tail = &rest[i..];
        let (name, len) = if let Some(t) = tail.strip_prefix("${") {
            let end = t.find('}').ok_or_else(|| format!("unclosed ${{ in {expr}"))?;
            (t[..end].split(':').next().unwrap_or_default(), end + 3)
        } else if let Some(t) = tail.strip_prefix("[[") {
            match t.find("]]") {
                Some(end) if t[..end].chars().all(|c| c.is_ascii_alphanumeric() || c == '_') => (&t[..end], end + 4),
                _ => {
                    out.push('[');
                    rest = &tail[1..];
                    continue;
                }
            }
        } else if let Some(t) = tail.strip_prefix('$') {
            let end = t
                .find(|c: char| !c.is_ascii_alphanumeric() && c != '_')
                .unwrap_or(t.len());
            (&t[..end], end + 1)
        } else {
            out.push('[');
            rest = &tail[1..];
            continue;
        };
        out.push_str(value(name)?);
        rest = &tail[len..];
    }
    out.push_str(rest);
    Ok(out)
}

fn flatten(panels: &[Panel]) -> Vec<&Panel> {
    panels
        .iter()
        .flat_map(|p| std::iter::once(p).chain(flatten(&p.panels)))
        .collect()
}

fn uses_datasource_variable(ds: Option<&DataSourceRef>, var: &str) -> bool {
    ds.is_some_and(|d| {
        d.kind.as_deref().is_none_or(|k| k == "prometheus")
            && (d.uid == format!("${{{var}}}") || d.uid == format!("${var}"))
    })
}

#[test]
fn dashboard_panels_read_real_metrics() {
    let d = dashboard();
    assert_eq!(d.uid, "edge-mpc");
    assert!(!d.title.is_empty());
    assert!(
        (36..=41).contains(&d.schema_version),
        "schemaVersion {}",
        d.schema_version
    );
    let world = world();
    let mut errors = Vec::new();

    // Variables: a Prometheus data source, then namespace and mpccontroller from it.
    let vars = &d.templating.list;
    let ds = vars
        .iter()
        .find(|v| v.kind == "datasource")
        .expect("a data source variable");
    assert_eq!(ds.query.as_ref().and_then(|q| q.as_str()), Some("prometheus"), "{ds:?}");
    let defined: BTreeSet<String> = vars.iter().map(|v| v.name.clone()).collect();
    for want in ["namespace", "mpccontroller"] {
        assert!(defined.contains(want), "variable {want} missing");
    }
    for v in vars.iter().filter(|v| v.kind == "query") {
        assert!(
            uses_datasource_variable(v.datasource.as_ref(), &ds.name),
            "variable {}: datasource {:?}",
            v.name,
            v.datasource
        );
        let query = match &v.query {
            Some(serde_json::Value::String(s)) => s.clone(),
            Some(q) => q["query"].as_str().unwrap_or_default().to_owned(),
            None => String::new(),
        };
        assert_eq!(Some(&query), v.definition.as_ref(), "variable {}", v.name);
        // label_values(SELECTOR, LABEL): the selector is PromQL, the label one of its series'.
        let inner = query
            .strip_prefix("label_values(")
            .and_then(|q| q.strip_suffix(')'))
            .unwrap_or_else(|| panic!("variable {}: {query}", v.name));
        let (selector, label) = inner.rsplit_once(',').expect("label_values(selector, label)");
        let what = format!("variable {}", v.name);
        match substitute(selector, &defined)
            .map_err(|e| format!("{what}: {e}"))
            .and_then(|s| world.check(&what, &s))
        {
            Ok(selectors) => {
                let (_, labels) = world.selector(&selectors[0]).expect("checked");
                assert!(
                    labels.contains(label.trim()),
                    "{what}: its series have no label {label}"
                );
            }
            Err(e) => errors.push(e),
        }
    }

    // Panels.
    let panels = flatten(&d.panels);
    let mut ids = BTreeSet::new();
    let mut boxes: Vec<(&str, GridPos)> = Vec::new();
    let mut targets = 0;
    for p in &panels {
        assert!(ids.insert(p.id), "panel id {} twice", p.id);
        assert!(!p.title.is_empty(), "panel {} has no title", p.id);
        let g = p.grid_pos;
        assert!(
            g.w > 0 && g.h > 0 && g.x + g.w <= 24,
            "panel {:?}: gridPos {g:?}",
            p.title
        );
        for (other, o) in &boxes {
            let overlap = g.x < o.x + o.w && o.x < g.x + g.w && g.y < o.y + o.h && o.y < g.y + g.h;
            assert!(!overlap, "panels {:?} and {other:?} overlap", p.title);
        }
        boxes.push((&p.title, g));
        if p.kind == "row" {
            assert!(p.targets.is_empty(), "row {:?} has targets", p.title);
            continue;
        }
        let what = format!("panel {} {:?}", p.id, p.title);
        assert!(
            uses_datasource_variable(p.datasource.as_ref(), &ds.name),
            "{what}: datasource {:?} is not ${{{}}}",
            p.datasource,
            ds.name
        );
        assert!(!p.targets.is_empty(), "{what}: no targets");
        let mut ref_ids = BTreeSet::new();
        for t in &p.targets {
            targets += 1;
            let ref_id = t.ref_id.as_deref().unwrap_or_default();
            assert!(!ref_id.is_empty(), "{what}: a target without refId");
            assert!(ref_ids.insert(ref_id), "{what}: refId {ref_id} twice");
            if let Some(tds) = &t.datasource {
                assert!(
                    uses_datasource_variable(Some(tds), &ds.name),
                    "{what} {ref_id}: datasource {tds:?}"
                );
            }
            let expr = t.expr.as_deref().unwrap_or_default();
            assert!(!expr.trim().is_empty(), "{what} {ref_id}: no expr");
            let what = format!("{what} {ref_id}");
            match substitute(expr, &defined)
                .map_err(|e| format!("{what}: {e}"))
                .and_then(|e| world.check(&what, &e))
            {
                Ok(selectors) => {
                    // The controller's panels show the MpcController the variables name.
                    for vs in selectors.iter().filter(|vs| {
                        equal_matcher(vs, "job") == Some("edge-mpc-controller")
                            || metric_name(vs).is_ok_and(|n| n == "edge_mpc_operator_condition")
                    }) {
                        for (label, value) in [("namespace", "flight"), ("mpccontroller", "hb")] {
                            if equal_matcher(vs, label) != Some(value) {
                                errors.push(format!("{what}: selector {vs} is not filtered by {label}=\"${label}\""));
                            }
                        }
                    }
                }
                Err(e) => errors.push(e),
            }
        }
    }
    assert!(errors.is_empty(), "{}", errors.join("\n"));
    assert!(targets >= 30, "only {targets} targets");

    // Every family of the controller and of the operator that matters is on a panel.
    let mut read = BTreeSet::new();
    for p in &panels {
        for t in &p.targets {
            let e = substitute(t.expr.as_deref().unwrap_or_default(), &defined).expect("substituted above");
            let mut walk = Walk::default();
            walk_expr(&mut walk, &parser::parse(&e).expect("parsed above")).expect("walked");
            read.extend(walk.selectors.iter().filter_map(|vs| metric_name(vs).ok()));
        }
    }
    for want in [
        "edge_mpc_uplink_delay_seconds_bucket",
        "edge_mpc_execution_time_seconds_bucket",
        "edge_mpc_downlink_delay_seconds_bucket",
        "edge_mpc_deadline_misses_total",
        "edge_mpc_solver_status_total",
        "edge_mpc_solver_iterations_bucket",
        "edge_mpc_fallbacks_total",
        "edge_mpc_takeovers_total",
        "edge_mpc_failovers_total",
        "edge_mpc_role",
        "edge_mpc_operator_slo_evaluations_total",
        "edge_mpc_operator_rollbacks_total",
        "edge_mpc_operator_handovers_total",
        "edge_mpc_operator_handover_gap_seconds_bucket",
        "edge_mpc_operator_failovers_total",
        "edge_mpc_operator_failover_gap_seconds_bucket",
        "edge_mpc_operator_reconciles_total",
        "edge_mpc_operator_reconcile_failures_total",
        "edge_mpc_operator_reconcile_duration_seconds_bucket",
        "edge_mpc_operator_leader",
    ] {
        assert!(read.contains(want), "no panel reads {want}");
    }
}

/// The circle example, in namespace `flight`.
fn circle() -> MpcController {
    let mut mpc: MpcController = serde_yaml_ng::from_str(&read("examples/circle.yaml")).expect("circle.yaml");
    mpc.metadata.namespace = Some("flight".into());
    mpc
}

/// An MPC pod and the ROS master pod the operator makes for the circle example.
fn operator_pods() -> (Pod, Pod) {
    let mpc = circle();
    let rev = desired::revision(&mpc);
    let place = desired::Placement {
        slot: 1,
        master_uri: "http://192.0.2.2:11311",
        standby: true,
    };
    let pod = desired::controller_pod(&mpc, &rev, &place);
    let master = desired::rosmaster_pod(&mpc).expect("a managed ROS master");
    (pod, master)
}

fn selects(selector: &LabelSelector, labels: &BTreeMap<String, String>) -> bool {
    assert!(selector.match_expressions.is_none(), "matchLabels only");
    selector
        .match_labels
        .as_ref()
        .expect("matchLabels")
        .iter()
        .all(|(k, v)| labels.get(k) == Some(v))
}

fn port_names(pod: &k8s_openapi::api::core::v1::PodSpec) -> BTreeSet<String> {
    pod.containers
        .iter()
        .flat_map(|c| c.ports.iter().flatten())
        .filter_map(|p| p.name.clone())
        .collect()
}

/// The meta label Prometheus' Kubernetes discovery gives a pod label.
fn meta_label(pod_label: &str) -> String {
    let clean: String = pod_label
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    format!("__meta_kubernetes_pod_label_{clean}")
}

#[test]
fn pod_monitors_scrape_the_pods_the_operator_makes() {
    let monitors = pod_monitors();
    let (mpc_pod, master_pod) = operator_pods();
    let deployment: Deployment = serde_yaml_ng::from_str(&read("deploy/operator.yaml")).expect("operator.yaml");
    let template = deployment.spec.as_ref().expect("spec").template.clone();
    let operator_labels = template
        .metadata
        .as_ref()
        .and_then(|m| m.labels.clone())
        .unwrap_or_default();
    let operator_spec = template.spec.expect("pod spec");
    let world = world();
    for m in &monitors {
        assert_eq!(m.api_version, "monitoring.coreos.com/v1");
        assert_eq!(m.kind, "PodMonitor");
        assert!(m.metadata.namespace.is_none(), "applied in the namespace -n gives");
        assert!(
            m.metadata.labels.as_ref().is_some_and(|l| l.contains_key("release")),
            "kube-prometheus-stack selects PodMonitors by their release label"
        );
        assert!(m.spec.job_label.is_none() && m.spec.pod_target_labels.is_none());
        let job = job_of(m);
        assert_eq!(m.spec.pod_metrics_endpoints.len(), 1);
        let e = &m.spec.pod_metrics_endpoints[0];
        assert_eq!(e.path, "/metrics", "both serve /metrics");
        for d in [&e.interval, &e.scrape_timeout].into_iter().flatten() {
            assert!(prometheus_duration(d).is_some(), "{job}: {d:?}");
        }
        assert!(e.metric_relabelings.is_empty());
        // A series that carries a label the scrape also sets (the MpcController's
        // namespace) keeps its own only with honorLabels.
        let clash = world.jobs[&job]
            .exposition
            .series
            .values()
            .flatten()
            .any(|l| POD_MONITOR_TARGET_LABELS.contains(&l.as_str()));
        assert_eq!(e.honor_labels.unwrap_or(false), clash, "{job}: honorLabels");
        let (labels, spec, namespaces_ok) = match job.as_str() {
            "edge-mpc-controller" => {
                // Every MPC pod in every namespace, and not the ROS master.
                let labels = mpc_pod.metadata.labels.clone().unwrap_or_default();
                let master_labels = master_pod.metadata.labels.clone().unwrap_or_default();
                assert!(
                    !selects(&m.spec.selector, &master_labels),
                    "{job} selects the ROS master pod"
                );
                let any = m.spec.namespace_selector.as_ref().and_then(|n| n.any) == Some(true);
                (labels, mpc_pod.spec.clone().expect("pod spec"), any)
            }
            "edge-mpc-operator" => {
                let ns = deployment.metadata.namespace.clone().expect("the operator's namespace");
                let names = m
                    .spec
                    .namespace_selector
                    .as_ref()
                    .and_then(|n| n.match_names.clone())
                    .unwrap_or_default();
                (operator_labels.clone(), operator_spec.clone(), names.contains(&ns))
            }
            other => panic!("job {other}"),
        };
        assert!(
            namespaces_ok,
            "{job}: namespaceSelector {:?}",
            m.spec.namespace_selector
        );
        assert!(
            selects(&m.spec.selector, &labels),
            "{job}: selector {:?} does not select the pod's labels {labels:?}",
            m.spec.selector
        );
        assert!(
            port_names(&spec).contains(&e.port),
            "{job}: port {} is not a named port of the pod: {:?}",
            e.port,
            port_names(&spec)
        );
        // The relabelings read labels the pods have.
        let meta: BTreeSet<String> = labels.keys().map(|k| meta_label(k)).collect();
        for r in &e.relabelings {
            for s in &r.source_labels {
                if s.starts_with("__meta_kubernetes_pod_label_") {
                    assert!(
                        meta.contains(s),
                        "{job}: relabeling reads {s}, a label its pods do not have"
                    );
                }
            }
            assert!(r.action.is_none() && r.regex.is_none() && r.separator.is_none());
        }
    }
    // The rules and the dashboard group the controller's series by MpcController.
    let controller = &world.jobs["edge-mpc-controller"];
    for l in ["mpccontroller", "revision", "node", "namespace", "pod"] {
        assert!(controller.target_labels.contains(l), "target label {l}");
    }
    assert!(
        mpc_pod
            .metadata
            .labels
            .as_ref()
            .is_some_and(|l| l.contains_key(desired::LABEL_CONTROLLER) && l.contains_key(desired::LABEL_STANDBY))
    );
}

#[test]
fn kustomization_ships_every_file() {
    let k: Kustomization =
        serde_yaml_ng::from_str(&read("deploy/monitoring/kustomization.yaml")).expect("kustomization");
    assert_eq!(k.api_version, "kustomize.config.k8s.io/v1beta1");
    assert_eq!(k.kind, "Kustomization");
    let mut files: Vec<String> = k.resources.clone();
    for g in &k.config_map_generator {
        assert!(!g.name.is_empty());
        files.extend(g.files.iter().cloned());
    }
    for f in &files {
        assert!(repo(&format!("deploy/monitoring/{f}")).is_file(), "{f}");
    }
    for want in ["podmonitor.yaml", "prometheusrule.yaml", "grafana-dashboard.json"] {
        assert!(files.iter().any(|f| f == want), "{want} not in the kustomization");
    }
}

// ---------------------------------------------------------------------------------------
// The alerts run: Prometheus' own promtool checks the rule file and runs the alerts' unit
// tests, deploy/monitoring/rules-test.yaml, on it.

/// The file rules-test.yaml reads the rules from, next to it: the PrometheusRule's `.spec`.
const RULE_FILE: &str = "edge-mpc-rules.yaml";

/// deploy/monitoring/rules-test.yaml, typed as promtool reads it (it refuses unknown fields too).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RuleTests {
    rule_files: Vec<String>,
    evaluation_interval: Option<String>,
    #[serde(default)]
    group_eval_order: Vec<String>,
    tests: Vec<RuleTestGroup>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RuleTestGroup {
    name: String,
    interval: Option<String>,
    #[serde(default)]
    input_series: Vec<InputSeries>,
    #[serde(default)]
    alert_rule_test: Vec<AlertRuleTest>,
    #[serde(default)]
    promql_expr_test: Vec<serde_yaml_ng::Value>,
    external_labels: Option<BTreeMap<String, String>>,
    external_url: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct InputSeries {
    series: String,
    values: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AlertRuleTest {
    eval_time: String,
    alertname: String,
    #[serde(default)]
    exp_alerts: Vec<ExpAlert>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ExpAlert {
    #[serde(default)]
    exp_labels: BTreeMap<String, String>,
    #[serde(default)]
    exp_annotations: BTreeMap<String, String>,
}

fn rule_tests() -> RuleTests {
    serde_yaml_ng::from_str(&read("deploy/monitoring/rules-test.yaml"))
        .unwrap_or_else(|e| panic!("rules-test.yaml: {e}"))
}

/// The PrometheusRule's `.spec`, a plain Prometheus rule file, as a YAML value.
fn rule_file_spec() -> serde_yaml_ng::Value {
    let rule: serde_yaml_ng::Value =
        serde_yaml_ng::from_str(&read("deploy/monitoring/prometheusrule.yaml")).expect("prometheusrule.yaml");
    rule.get("spec").cloned().expect("prometheusrule.yaml has a spec")
}

/// The rule named `alert` of a rule file.
fn rule_mut<'a>(spec: &'a mut serde_yaml_ng::Value, alert: &str) -> &'a mut serde_yaml_ng::Value {
    spec["groups"]
        .as_sequence_mut()
        .expect("groups")
        .iter_mut()
        .flat_map(|g| g["rules"].as_sequence_mut().expect("rules").iter_mut())
        .find(|r| r["alert"].as_str() == Some(alert))
        .unwrap_or_else(|| panic!("no alert {alert}"))
}

/// Replaces `from` by `to` in the field `field` of the rule `alert`.
fn break_rule(spec: &mut serde_yaml_ng::Value, alert: &str, field: &str, from: &str, to: &str) {
    let r = rule_mut(spec, alert);
    let text = r[field]
        .as_str()
        .unwrap_or_else(|| panic!("{alert}: no {field}"))
        .to_owned();
    assert!(text.contains(from), "{alert}: {field} {text:?} has no {from:?}");
    r[field] = serde_yaml_ng::Value::String(text.replace(from, to));
}

/// A directory of its own under the temporary directory, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("edge-mpc-monitoring-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        Self(dir)
    }

    fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.0.join(name);
        std::fs::write(&p, text).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        p
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The path of promtool, from scripts/promtool.sh (which fetches and caches Debian's on a
/// miss). Without one the test prints SKIPPED and the caller returns, unless `CI` is set:
/// then it fails.
fn promtool() -> Option<PathBuf> {
    static FOUND: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let found = FOUND.get_or_init(|| {
        let script = repo("scripts/promtool.sh");
        let out = Command::new(&script)
            .output()
            .map_err(|e| format!("cannot run {}: {e}", script.display()))?;
        let path = String::from_utf8_lossy(&out.stdout).trim().to_owned();
        if out.status.success() && !path.is_empty() {
            Ok(PathBuf::from(path))
        } else {
            Err(format!(
                "scripts/promtool.sh found no promtool ({}): {}",
                out.status,
                String::from_utf8_lossy(&out.stderr).trim()
            ))
        }
    });
    match found {
        Ok(p) => Some(p.clone()),
        Err(why) => {
            assert!(
                std::env::var_os("CI").is_none(),
                "{why}: CI is set, so this is a failure"
            );
            let _ = std::io::Write::write_fmt(&mut std::io::stderr(), format_args!("SKIPPED: {why}\n"));
            None
        }
    }
}

/// Runs promtool with `args` in `dir`; whether it succeeded, and its stdout and stderr.
fn run_promtool(promtool: &Path, dir: &Path, args: &[&str]) -> (bool, String) {
    let out = Command::new(promtool)
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap_or_else(|e| panic!("{}: {e}", promtool.display()));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    println!("$ promtool {}\n{text}", args.join(" "));
    (out.status.success(), text)
}

/// A temporary directory with the rule file `spec` and a copy of rules-test.yaml.
fn rules_dir(name: &str, spec: &serde_yaml_ng::Value) -> TempDir {
    let dir = TempDir::new(name);
    dir.write(
        RULE_FILE,
        &serde_yaml_ng::to_string(spec).expect("the rule file as YAML"),
    );
    dir.write("rules-test.yaml", &read("deploy/monitoring/rules-test.yaml"));
    dir
}

#[test]
fn rules_test_covers_every_alert() {
    let rule = prometheus_rule();
    let tests = rule_tests();
    assert_eq!(
        tests.rule_files,
        [RULE_FILE],
        "rules-test.yaml reads the rule file the tests write"
    );
    assert!(tests.group_eval_order.is_empty());
    // promtool evaluates every group at each evaluation_interval, whatever the group's own
    // interval: the two agree, so that the tests see the timing Prometheus has.
    let interval = tests.evaluation_interval.as_deref().expect("evaluation_interval");
    for g in &rule.spec.groups {
        assert_eq!(
            g.interval.as_deref(),
            Some(interval),
            "group {}: its interval is not rules-test.yaml's evaluation_interval",
            g.name
        );
    }
    let alerts: BTreeMap<&str, &Rule> = rule
        .spec
        .groups
        .iter()
        .flat_map(|g| &g.rules)
        .filter_map(|r| r.alert.as_deref().map(|a| (a, r)))
        .collect();
    let mut fires: BTreeMap<&str, usize> = alerts.keys().map(|a| (*a, 0)).collect();
    let mut quiet = fires.clone();
    let mut names = BTreeSet::new();
    for g in &tests.tests {
        assert!(names.insert(g.name.as_str()), "test {:?} twice", g.name);
        assert!(
            g.interval.as_deref().is_some_and(|i| prometheus_duration(i).is_some()),
            "{}: interval",
            g.name
        );
        assert!(g.promql_expr_test.is_empty() && g.external_labels.is_none() && g.external_url.is_none());
        assert!(!g.alert_rule_test.is_empty(), "test {:?} tests no alert", g.name);
        for t in &g.alert_rule_test {
            let what = format!("test {:?}, {} at {}", g.name, t.alertname, t.eval_time);
            assert!(prometheus_duration(&t.eval_time).is_some(), "{what}: eval_time");
            let r = alerts
                .get(t.alertname.as_str())
                .unwrap_or_else(|| panic!("{what}: no such alert in prometheusrule.yaml"));
            let cases = if t.exp_alerts.is_empty() {
                &mut quiet
            } else {
                &mut fires
            };
            *cases.get_mut(t.alertname.as_str()).expect("an alert") += 1;
            for a in &t.exp_alerts {
                // promtool compares the labels and the annotations whole.
                for (k, v) in &r.labels {
                    assert_eq!(a.exp_labels.get(k), Some(v), "{what}: label {k}");
                }
                assert_eq!(
                    a.exp_annotations.keys().collect::<Vec<_>>(),
                    r.annotations.keys().collect::<Vec<_>>(),
                    "{what}: the annotations"
                );
            }
        }
    }
    for (alert, n) in &fires {
        assert!(*n > 0, "rules-test.yaml has no case where {alert} fires");
        assert!(
            quiet[alert] > 0,
            "rules-test.yaml has no case where {alert} must not fire"
        );
    }
    println!(
        "rules-test.yaml: {} test groups, {} alerts; cases that fire / that do not: {}",
        tests.tests.len(),
        alerts.len(),
        fires
            .iter()
            .map(|(a, n)| format!("{a} {n}/{}", quiet[a]))
            .collect::<Vec<_>>()
            .join(", ")
    );
}

/// The values the input series may give the labels the code fills from its own words.
fn series_values(label: &str) -> Option<Vec<String>> {
    use edge_mpc_operator::standby;
    match label {
        "condition" | "status" => known_values(label),
        "reason" => Some(
            [
                names::LATENCY_SLO_BREACHED,
                // status.rs's reason of SLOsMet False after a failed evaluation.
                "SLOFailing",
                standby::ARMED,
                standby::ARMING,
                standby::NO_COMMANDER,
                standby::CREATING,
                standby::STARTING,
                standby::NO_STATUS,
                standby::UNABLE,
                standby::SLOS_FAILING,
                standby::HELD,
            ]
            .into_iter()
            .map(str::to_owned)
            .collect(),
        ),
        _ => None,
    }
}

#[test]
fn rules_test_series_are_the_ones_the_code_exports() {
    let world = world();
    let mut errors = Vec::new();
    let mut n = 0;
    for g in &rule_tests().tests {
        for s in &g.input_series {
            n += 1;
            let what = format!("test {:?}: series {}", g.name, s.series);
            assert!(!s.values.trim().is_empty(), "{what}: no values");
            let vs = match parser::parse(&s.series) {
                Ok(Expr::VectorSelector(vs)) => vs,
                other => {
                    errors.push(format!("{what}: not a series ({other:?})"));
                    continue;
                }
            };
            let labels = match world.selector(&vs) {
                Ok((_, labels)) => labels,
                Err(e) => {
                    errors.push(format!("{what}: {e}"));
                    continue;
                }
            };
            // Exactly the labels the series has once scraped.
            let given: BTreeSet<String> = all_matchers(&vs)
                .into_iter()
                .filter(|m| m.name != "__name__")
                .map(|m| m.name.clone())
                .collect();
            if given != labels {
                errors.push(format!(
                    "{what}: labels {given:?}, but the scraped series has {labels:?}"
                ));
            }
            for m in all_matchers(&vs) {
                if let Some(known) = series_values(&m.name)
                    && !known.contains(&m.value)
                {
                    errors.push(format!(
                        "{what}: {}={:?} is none of the code's {known:?}",
                        m.name, m.value
                    ));
                }
            }
        }
    }
    assert!(errors.is_empty(), "{}", errors.join("\n"));
    assert!(n >= 13, "only {n} input series");
}

#[test]
fn promtool_checks_the_rule_file() {
    let Some(promtool) = promtool() else { return };
    let dir = TempDir::new("check");
    dir.write(RULE_FILE, &serde_yaml_ng::to_string(&rule_file_spec()).expect("YAML"));
    let (ok, out) = run_promtool(&promtool, &dir.0, &["check", "rules", RULE_FILE]);
    assert!(ok, "promtool check rules failed (its output above)");
    let alerts: usize = prometheus_rule().spec.groups.iter().map(|g| g.rules.len()).sum();
    assert!(out.contains(&format!("SUCCESS: {alerts} rules found")), "{out}");
}

#[test]
fn promtool_check_rules_fails_on_a_broken_rule() {
    let Some(promtool) = promtool() else { return };
    // A PromQL syntax error, and a duration Prometheus does not read.
    for (alert, field, from, to, says) in [
        (
            "EdgeMpcRolledBack",
            "expr",
            "[10m]))",
            "[10m])",
            "unclosed left parenthesis",
        ),
        (
            "EdgeMpcControllerDown",
            "for",
            "2m",
            "2 minutes",
            "not a valid duration string",
        ),
    ] {
        let mut spec = rule_file_spec();
        break_rule(&mut spec, alert, field, from, to);
        let dir = TempDir::new(&format!("broken-{field}"));
        dir.write(RULE_FILE, &serde_yaml_ng::to_string(&spec).expect("YAML"));
        let (ok, out) = run_promtool(&promtool, &dir.0, &["check", "rules", RULE_FILE]);
        assert!(!ok, "promtool check rules passed a broken {field} of {alert}");
        assert!(
            out.contains(says),
            "broken {field} of {alert}: promtool does not say {says:?} (its output above)"
        );
    }
}

#[test]
fn promtool_runs_the_alert_unit_tests() {
    let Some(promtool) = promtool() else { return };
    let dir = rules_dir("test", &rule_file_spec());
    let (ok, out) = run_promtool(&promtool, &dir.0, &["test", "rules", "rules-test.yaml"]);
    assert!(ok, "promtool test rules failed (its output above)");
    assert!(out.contains("SUCCESS"), "{out}");
}

#[test]
fn promtool_unit_tests_catch_a_changed_alert() {
    let Some(promtool) = promtool() else { return };
    // Each change is caught by a case of rules-test.yaml: one that must not fire, or one
    // that fires with other labels.
    for (alert, field, from, to, caught_by) in [
        (
            "EdgeMpcHandoverRefused",
            "expr",
            "> 3",
            ">= 3",
            "EdgeMpcHandoverRefused does not fire on 3 refusals in 15m",
        ),
        (
            "EdgeMpcStandbyNotReady",
            "for",
            "5m",
            "4m",
            "EdgeMpcStandbyNotReady fires after 5m, across a change of reason",
        ),
        (
            "EdgeMpcCommanderSilent",
            "expr",
            "and on (namespace, pod)",
            "or on (namespace, pod)",
            "EdgeMpcCommanderSilent fires for the commander, not for its standby",
        ),
        (
            "EdgeMpcNoCommander",
            "expr",
            "max by (namespace, mpccontroller)",
            "max by (namespace, mpccontroller, pod)",
            "EdgeMpcNoCommander fires when every pod is shadow for 1m",
        ),
    ] {
        let mut spec = rule_file_spec();
        break_rule(&mut spec, alert, field, from, to);
        let dir = rules_dir(&format!("mutant-{alert}"), &spec);
        let (ok, out) = run_promtool(&promtool, &dir.0, &["test", "rules", "rules-test.yaml"]);
        assert!(
            !ok,
            "{alert} with {field} {from:?} -> {to:?} passes rules-test.yaml (promtool's output above)"
        );
        assert!(
            out.contains(&format!("name: {caught_by},")),
            "{alert} with {field} {from:?} -> {to:?}: not caught by {caught_by:?} (promtool's output above)"
        );
    }
}
