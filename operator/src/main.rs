//! The edge-mpc operator binary.

use std::net::SocketAddr;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::Ordering;

use clap::Parser;
use edge_mpc_operator::crd::MpcController;
use edge_mpc_operator::http::{Health, router};
use edge_mpc_operator::metrics::Metrics;
use edge_mpc_operator::reconcile::{self, Context};
use kube::api::{Api, ListParams};
use kube::{Client, CustomResourceExt};
use kube_lease_manager::LeaseManagerBuilder;
use tokio::sync::watch;
use tracing::{error, info};

/// Reconciles MpcController resources into a ROS master pod and an MPC pod with host networking.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// Address of the HTTP server (/metrics, /healthz, /readyz).
    #[arg(long, env = "EDGE_MPC_HTTP_ADDR", default_value = "0.0.0.0:8080")]
    http_addr: SocketAddr,
    /// Take part in leader election (a coordination.k8s.io Lease) so only one replica reconciles.
    #[arg(long, env = "EDGE_MPC_LEADER_ELECTION", default_value_t = true, action = clap::ArgAction::Set)]
    leader_election: bool,
    /// Namespace of the leader Lease (in a pod: its own namespace).
    #[arg(long, env = "POD_NAMESPACE", default_value = "default")]
    lease_namespace: String,
    /// Name of the leader Lease.
    #[arg(long, env = "EDGE_MPC_LEASE_NAME", default_value = "edge-mpc-operator")]
    lease_name: String,
    /// Identity of this replica in the Lease (in a pod: its name).
    #[arg(long, env = "POD_NAME")]
    identity: Option<String>,
    /// Reconcile MpcControllers of this namespace only (default: all namespaces).
    #[arg(long, env = "WATCH_NAMESPACE")]
    watch_namespace: Option<String>,
    /// The label (KEY=VALUE) a namespace must carry for the operator to make pods in it;
    /// empty: every namespace.
    #[arg(
        long,
        env = "EDGE_MPC_NAMESPACE_LABEL",
        default_value = "edgempc.io/controllers=enabled"
    )]
    namespace_label: String,
    /// Repositories the MPC and ROS master images may come from, comma-separated; one
    /// ending in / allows every repository below it.
    #[arg(
        long,
        env = "EDGE_MPC_ALLOWED_IMAGES",
        default_value = "localhost/edge-mpc/controller,localhost/edge-mpc/rosmaster"
    )]
    allowed_images: String,
    /// Let MpcControllers tolerate and select control-plane nodes.
    #[arg(long, env = "EDGE_MPC_ALLOW_CONTROL_PLANE", default_value_t = false, action = clap::ArgAction::Set)]
    allow_control_plane: bool,
    /// Log format: text or json. The filter is RUST_LOG (default info).
    #[arg(long, env = "EDGE_MPC_LOG_FORMAT", default_value = "text")]
    log_format: String,
}

fn init_logging(format: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    if format == "json" {
        builder.json().init()
    } else {
        builder.init()
    }
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(s) => s,
            Err(_) => return ctrl_c.await.unwrap_or(()),
        };
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    ctrl_c.await.unwrap_or(());
}

/// Fails with a message that says how to install the CRD when it is missing.
async fn check_crd(client: &Client) -> anyhow::Result<()> {
    let api: Api<MpcController> = Api::all(client.clone());
    match api.list(&ListParams::default().limit(1)).await {
        Ok(_) => Ok(()),
        Err(kube::Error::Api(e)) if e.code == 404 => anyhow::bail!(
            "the MpcController CRD ({}) is not installed; install it with: kubectl apply -f crds/mpccontroller.yaml",
            MpcController::crd_name()
        ),
        Err(e) => Err(e.into()),
    }
}

/// A client that counts every request it sends to the API server
/// (`edge_mpc_operator_api_requests_total{verb, resource}`).
fn counting_client(config: kube::Config, metrics: &Metrics) -> anyhow::Result<Client> {
    let requests = metrics.api_requests.clone();
    let count = tower::util::MapRequestLayer::new(move |req: http::Request<kube::client::Body>| {
        let labels = edge_mpc_operator::metrics::ApiRequestLabels::of(
            req.method().as_str(),
            req.uri().path(),
            req.uri().query(),
        );
        requests.get_or_create(&labels).inc();
        req
    });
    Ok(kube::client::ClientBuilder::try_from(config)?
        .with_layer(&count)
        .build())
}

#[tokio::main]
async fn main() -> ExitCode {
    let args = Args::parse();
    init_logging(&args.log_format);
    match run(args).await {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            error!("{e:#}");
            eprintln!("edge-mpc-operator: {e:#}");
            ExitCode::FAILURE
        }
    }
}

async fn run(args: Args) -> anyhow::Result<()> {
    let metrics = Arc::new(Metrics::default());
    let client = counting_client(kube::Config::infer().await?, &metrics)?;
    check_crd(&client).await?;

    let health = Arc::new(Health::default());
    let listener = tokio::net::TcpListener::bind(args.http_addr).await?;
    info!(addr = %args.http_addr, "serving /metrics, /healthz, /readyz");
    let app = router(metrics.clone(), health.clone());
    tokio::spawn(async move {
        if let Err(e) = axum::serve(listener, app).await {
            error!(error = %e, "HTTP server stopped");
        }
    });

    let identity = args.identity.clone().unwrap_or_else(|| {
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
        format!("{}-{}", host.trim(), std::process::id())
    });
    let mut ctx = Context::new(
        client.clone(),
        metrics.clone(),
        identity.clone(),
        args.watch_namespace.clone(),
    );
    ctx.policy = edge_mpc_operator::policy::Policy {
        namespace_label: edge_mpc_operator::policy::Policy::parse_namespace_label(&args.namespace_label)
            .map_err(anyhow::Error::msg)?,
        allowed_images: edge_mpc_operator::policy::Policy::parse_images(&args.allowed_images),
        allow_control_plane: args.allow_control_plane,
    };
    info!(policy = ?ctx.policy, "serving");
    let ctx = Arc::new(ctx);

    if !args.leader_election {
        health.ready.store(true, Ordering::Relaxed);
        metrics.leader.set(1);
        reconcile::run(ctx, shutdown_signal()).await;
        return Ok(());
    }

    let manager = LeaseManagerBuilder::new(client, &args.lease_name)
        .with_namespace(&args.lease_namespace)
        .with_identity(&identity)
        .with_duration(15)
        .with_grace(5)
        .build()
        .await?;
    let (mut leader, lease_task) = manager.watch().await;
    health.ready.store(true, Ordering::Relaxed);
    info!(lease = %args.lease_name, namespace = %args.lease_namespace, %identity, "waiting for the leader lease");
    let (signal_tx, mut signal_rx) = watch::channel(false);
    tokio::spawn(async move {
        shutdown_signal().await;
        let _ = signal_tx.send(true);
    });
    loop {
        if *leader.borrow_and_update() {
            break;
        }
        tokio::select! {
            changed = leader.changed() => changed?,
            _ = signal_rx.changed() => return Ok(()),
        }
    }
    info!(%identity, "became leader; reconciling");
    metrics.leader.set(1);

    let (lost_tx, mut lost_rx) = watch::channel(false);
    let mut leader_watch = leader.clone();
    let stop = async move {
        tokio::select! {
            _ = signal_rx.changed() => {}
            _ = async {
                while leader_watch.changed().await.is_ok() {
                    if !*leader_watch.borrow() {
                        break;
                    }
                }
                let _ = lost_tx.send(true);
            } => {}
        }
    };
    reconcile::run(ctx, stop).await;
    metrics.leader.set(0);
    let lost = *lost_rx.borrow_and_update();
    drop(leader);
    // Closing the channel releases the lease, so another replica takes over at once.
    if let Ok(Err(e)) = lease_task.await {
        error!(error = %e, "releasing the lease");
    }
    if lost {
        anyhow::bail!("lost the leader lease; exiting so that only the new leader reconciles");
    }
    Ok(())
}
