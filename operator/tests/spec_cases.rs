//! The table of valid and invalid MpcControllers (`tests/fixtures/spec-cases.yaml`)
//! against the operator's own rules (`validation::validate`); the e2e suite sends the same
//! table to the API server. Both must agree with the table, case by case.

use std::path::Path;

use edge_mpc_operator::crd::MpcController;
use edge_mpc_operator::validation::{self, table};

/// What the operator says of a case: Ok, or why not (a spec the typed struct cannot hold
/// counts as refused).
fn verdict(root: &Path, case: &table::Case) -> Result<(), String> {
    let doc = table::object(root, case)?;
    let mpc: MpcController = serde_json::from_value(doc).map_err(|e| format!("does not parse: {e}"))?;
    validation::validate(&mpc).map_err(|e| e.to_string())
}

#[test]
fn the_operator_gives_every_case_the_tables_verdict() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let cases = table::cases(&root).expect("the table");
    assert!(cases.len() > 40 && cases.iter().any(|c| c.valid) && cases.iter().any(|c| !c.valid));
    let mut wrong = Vec::new();
    for case in &cases {
        let got = verdict(&root, case);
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
