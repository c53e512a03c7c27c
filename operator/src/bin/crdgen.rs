//! Prints the MpcController CustomResourceDefinition as YAML (`make crds` writes it to crds/).

fn main() -> anyhow::Result<()> {
    print!("{}", serde_yaml_ng::to_string(&edge_mpc_operator::crd::definition())?);
    Ok(())
}
