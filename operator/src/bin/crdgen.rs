//! Prints the MpcController CustomResourceDefinition as YAML (`make crds` writes it to crds/).

use edge_mpc_operator::crd::MpcController;
use kube::CustomResourceExt;

fn main() -> anyhow::Result<()> {
    print!("{}", serde_yaml_ng::to_string(&MpcController::crd())?);
    Ok(())
}
