//! The table of valid and invalid MpcControllers (`operator/tests/fixtures/spec-cases.yaml`)
//! sent to the real API server as server-side dry runs: it must accept each valid case and
//! refuse each invalid one with a message that names what to fix. `operator/tests/
//! spec_cases.rs` feeds the same table to the operator's own rules, so the two agree.

use edge_mpc_e2e::*;
use edge_mpc_operator::crd::MpcController;
use edge_mpc_operator::validation::table;
use kube::Resource;
use kube::api::{Api, DynamicObject, PostParams};
use kube::core::ApiResource;
#[tokio::test]
async fn the_api_server_gives_every_case_the_tables_verdict() -> anyhow::Result<()> {
    let client = client().await?;
    install_crd(&client).await?;
    let ns = TestNamespace::new(&client, "admission").await?;
    let root = repo_root();
    let cases = table::cases(&root).map_err(anyhow::Error::msg)?;
    let resource = ApiResource::erase::<MpcController>(&());
    let api: Api<DynamicObject> = Api::namespaced_with(client.clone(), &ns.name, &resource);
    let dry_run = PostParams {
        dry_run: true,
        ..PostParams::default()
    };
    let mut wrong = Vec::new();
    for case in &cases {
        let mut doc = table::object(&root, case).map_err(anyhow::Error::msg)?;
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
