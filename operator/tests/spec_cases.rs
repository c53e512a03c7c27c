//! The table of valid and invalid MpcControllers (`tests/fixtures/spec-cases.yaml`)
//! against the operator's own rules (`validation::validate`); the e2e suite sends the same
//! table to the API server. Both must agree with the table, case by case.

use std::path::Path;

use edge_mpc_operator::crd::MpcController;
use edge_mpc_operator::validation;
use serde::Deserialize;

#[derive(Debug, Deserialize)]
struct Case {
    name: String,
    patch: serde_json::Value,
    valid: bool,
    #[serde(default)]
    says: Option<String>,
}

fn merge(base: &mut serde_json::Value, patch: &serde_json::Value) {
    match (base, patch) {
        (serde_json::Value::Object(b), serde_json::Value::Object(p)) => {
            for (k, v) in p {
                match b.get_mut(k) {
                    Some(slot) if slot.is_object() && v.is_object() => merge(slot, v),
                    _ => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (b, p) => *b = p.clone(),
    }
}

/// What the operator says of a case: Ok, or why not (a spec the typed struct cannot hold
/// counts as refused).
fn verdict(case: &Case) -> Result<(), String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let text = std::fs::read_to_string(root.join("examples/circle.yaml")).expect("examples/circle.yaml");
    let mut doc: serde_json::Value = serde_yaml_ng::from_str(&text).expect("yaml");
    merge(&mut doc, &case.patch);
    let mpc: MpcController = serde_json::from_value(doc).map_err(|e| format!("does not parse: {e}"))?;
    validation::validate(&mpc).map_err(|e| e.to_string())
}

#[test]
fn the_operator_gives_every_case_the_tables_verdict() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/spec-cases.yaml");
    let cases: Vec<Case> =
        serde_yaml_ng::from_str(&std::fs::read_to_string(path).expect("cases")).expect("cases parse");
    assert!(cases.len() > 40 && cases.iter().any(|c| c.valid) && cases.iter().any(|c| !c.valid));
    let mut wrong = Vec::new();
    for case in &cases {
        let got = verdict(case);
        println!(
            "{:50} {}",
            case.name,
            got.as_ref().err().map_or("valid", String::as_str)
        );
        if got.is_ok() != case.valid {
            wrong.push(format!(
                "{}: the table says valid={}, the operator says {got:?}",
                case.name, case.valid
            ));
        }
        if !case.valid && case.says.is_none() {
            wrong.push(format!(
                "{}: a refused case must say what the API server's message contains",
                case.name
            ));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}
