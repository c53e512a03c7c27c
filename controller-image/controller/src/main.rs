use clap::Parser as _;

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let args = edge_mpc_controller::app::Args::parse();
    if let Err(e) = edge_mpc_controller::app::run(args).await {
        eprintln!("edge-mpc-controller: {e:#}");
        std::process::exit(2);
    }
}
