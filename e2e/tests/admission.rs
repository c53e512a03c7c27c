//! The table of valid and invalid MpcControllers (`operator/tests/fixtures/spec-cases.yaml`)
//! sent to the real API server as server-side dry runs: it must accept each valid case and
//! refuse each invalid one with a message that names what to fix. `operator/tests/
//! spec_cases.rs` feeds the same table to the operator's own rules, so the two agree.

use edge_mpc_e2e::*;
use edge_mpc_operator::crd::MpcController;
use kube::Resource;
use kube::api::{Api, DynamicObject, PostParams};
use kube::core::ApiResource;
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

#[tokio::test]
async fn the_api_server_gives_every_case_the_tables_verdict() -> anyhow::Result<()> {
    let client = client().await?;
    install_crd(&client).await?;
    let ns = TestNamespace::new(&client, "admission").await?;
    let root = repo_root();
    let cases: Vec<Case> = serde_yaml_ng::from_str(&std::fs::read_to_string(
        root.join("operator/tests/fixtures/spec-cases.yaml"),
    )?)?;
    let base: serde_json::Value =
        serde_yaml_ng::from_str(&std::fs::read_to_string(root.join("examples/circle.yaml"))?)?;
    let resource = ApiResource::erase::<MpcController>(&());
    let api: Api<DynamicObject> = Api::namespaced_with(client.clone(), &ns.name, &resource);
    let dry_run = PostParams {
        dry_run: true,
        ..PostParams::default()
    };
    let mut wrong = Vec::new();
    for case in &cases {
        let mut doc = base.clone();
        merge(&mut doc, &case.patch);
        doc["metadata"]["namespace"] = ns.name.clone().into();
        let obj: DynamicObject = serde_json::from_value(doc)?;
        let got = api.create(&dry_run, &obj).await;
        let said = match &got {
            Ok(_) => "accepted".to_owned(),
            Err(kube::Error::Api(s)) => format!("refused ({}): {}", s.code, s.message),
            Err(e) => anyhow::bail!("{}: the API server could not be asked: {e}", case.name),
        };
        println!("ADMISSION: {:50} {said}", case.name);
        match (&got, case.valid) {
            (Ok(_), true) => {}
            (Err(kube::Error::Api(s)), false) if s.code == 422 => {
                let says = case.says.as_deref().unwrap_or_default();
                if !s.message.contains(says) {
                    wrong.push(format!(
                        "{}: refused, but the message does not say {says:?}: {}",
                        case.name, s.message
                    ));
                }
            }
            _ => wrong.push(format!(
                "{}: the table says valid={}, the API server {said}",
                case.name, case.valid
            )),
        }
    }
    // The kind of object asked about is the operator's.
    assert_eq!(resource.kind, MpcController::kind(&()));
    ns.delete().await?;
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    Ok(())
}
