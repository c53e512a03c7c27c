//! `kubectl mpc`: on PATH as `kubectl-mpc`, kubectl runs it for `kubectl mpc ...`.

use std::io::IsTerminal as _;
use std::time::Duration;

use anyhow::{Context as _, bail};
use clap::{Parser, Subcommand, ValueEnum};
use edge_mpc_operator::crd::MpcController;
use edge_mpc_operator::names::{ABORT_ANNOTATION, PAUSED, PAUSED_ANNOTATION, PROMOTE_ANNOTATION, RETRY_ANNOTATION};
use edge_mpc_operator::rollout::RolloutState;
use edge_mpc_operator::{desired, manual};
use k8s_openapi::api::apps::v1::ControllerRevision;
use k8s_openapi::api::core::v1::Event;
use kube::api::{Api, ListParams, Patch, PatchParams};
use kube::{Client, ResourceExt};
use kubectl_mpc::render::{self, Style};
use kubectl_mpc::{history, view};

/// Field manager of the plugin's writes.
const FIELD_MANAGER: &str = "kubectl-mpc";

#[derive(Parser, Debug)]
#[command(
    name = "kubectl mpc",
    bin_name = "kubectl mpc",
    version,
    about = "Operate edge-mpc MpcControllers: one screen for a controller, its history, and the operations of a rollout",
    long_about = "Operate edge-mpc MpcControllers: one screen for a controller, its history, and the operations of a rollout.\n\nThe cluster is the one kubectl uses (KUBECONFIG, the current context); the namespace is the context's unless -n names one."
)]
struct Cli {
    /// Namespace of the MpcController (default: the current context's).
    #[arg(short, long, global = true)]
    namespace: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// One screen: UAV, node, the commanding revision and any shadow or standby, each
    /// objective against its threshold, the last evaluations, the revision history, the
    /// last rollback, handover and failover, the conditions and recent Events.
    Status {
        name: String,
        #[arg(short, long, value_enum, default_value_t = Output::Text)]
        output: Output,
        /// Draw the screen again every --interval until interrupted.
        #[arg(short, long)]
        watch: bool,
        #[arg(long, default_value = "2s", value_parser = parse_duration)]
        interval: Duration,
        #[arg(long, value_enum, default_value_t = Color::Auto)]
        color: Color,
    },
    /// Revisions in order, what changed between each and the one before, which were
    /// stable or failed.
    History {
        name: String,
        #[arg(short, long, value_enum, default_value_t = Output::Text)]
        output: Output,
        #[arg(long, value_enum, default_value_t = Color::Auto)]
        color: Color,
    },
    /// Put an earlier revision's configuration back into the spec (the UAV, the MPC, the
    /// MPC pod and slo.window; the other SLOs, the rollout and the standby settings stay).
    /// The operator then rolls it out like any spec change: pre-flight in shadow, then
    /// handover.
    ///
    /// Under GitOps (Argo CD, Flux) the spec in Git wins: the next sync puts it back and
    /// undoes the undo. Revert the change in Git instead, or suspend the sync first and
    /// commit what `kubectl get mpc NAME -o yaml` shows afterwards.
    Undo {
        name: String,
        /// The revision number to go back to (`kubectl mpc history`); default: the one
        /// before the spec's.
        #[arg(long)]
        to_revision: Option<i64>,
        /// Print the patch and write nothing.
        #[arg(long)]
        dry_run: bool,
        #[command(flatten)]
        wait: Wait,
    },
    /// Run the failed revision the spec asks for again (sets edgempc.io/retry).
    Retry {
        name: String,
        #[command(flatten)]
        wait: Wait,
    },
    /// End the pre-flight under way as passed (the revision takes command as soon as it
    /// stands by), or make the commanding revision under analysis stable now. Refused,
    /// with the reason, when nothing is under way.
    Promote {
        name: String,
        #[command(flatten)]
        wait: Wait,
    },
    /// Stop the rollout: a revision in pre-flight is recorded failed and the commanding
    /// one flies on; one that took command and is not stable yet is rolled back to the
    /// stable revision. Refused, with the reason, when nothing is under way.
    Abort {
        name: String,
        #[command(flatten)]
        wait: Wait,
    },
    /// Hands off, the UAV is flying: the operator creates, deletes and replaces no MPC or
    /// ROS master pod until `resume` (it still reports, and still hands command to a
    /// ready pod when none commands). A spec change waits.
    Pause {
        name: String,
        #[command(flatten)]
        wait: Wait,
    },
    /// Let the operator manage the pods again; what waited goes ahead.
    Resume {
        name: String,
        #[command(flatten)]
        wait: Wait,
    },
}

#[derive(clap::Args, Debug, Clone, Copy)]
struct Wait {
    /// How long to wait for the operator to act on the change (0: do not wait).
    #[arg(long, default_value = "30s", value_parser = parse_duration)]
    timeout: Duration,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum Output {
    Text,
    Json,
    Yaml,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum Color {
    Auto,
    Always,
    Never,
}

impl Color {
    fn style(self) -> Style {
        let color = match self {
            Self::Always => true,
            Self::Never => false,
            Self::Auto => std::io::stdout().is_terminal() && std::env::var_os("NO_COLOR").is_none(),
        };
        Style { color }
    }
}

fn parse_duration(s: &str) -> Result<Duration, String> {
    s.parse::<edge_mpc_config::Duration>()
        .map(|d| d.0)
        .map_err(|e| e.to_string())
}

struct Target {
    api: Api<MpcController>,
    history: Api<ControllerRevision>,
    events: Api<Event>,
    namespace: String,
}

impl Target {
    async fn get(&self, name: &str) -> anyhow::Result<MpcController> {
        self.api
            .get_opt(name)
            .await?
            .with_context(|| format!("no MpcController {name} in namespace {}", self.namespace))
    }

    async fn revisions(&self, name: &str) -> anyhow::Result<Vec<ControllerRevision>> {
        let lp = ListParams::default().labels(&format!("{}={name}", desired::LABEL_CONTROLLER));
        Ok(self.history.list(&lp).await?.items)
    }

    async fn events(&self, mpc: &MpcController) -> anyhow::Result<Vec<Event>> {
        let mut fields = format!(
            "involvedObject.kind=MpcController,involvedObject.name={}",
            mpc.name_any()
        );
        if let Some(uid) = mpc.uid() {
            fields.push_str(&format!(",involvedObject.uid={uid}"));
        }
        Ok(self.events.list(&ListParams::default().fields(&fields)).await?.items)
    }

    async fn view(&self, name: &str) -> anyhow::Result<view::StatusView> {
        let mpc = self.get(name).await?;
        let history = self.revisions(name).await?;
        let events = self.events(&mpc).await?;
        let update = desired::revision(&mpc).hash;
        Ok(view::build(&mpc, &update, &history, &events, jiff::Timestamp::now()))
    }

    async fn annotate(&self, name: &str, key: &str, value: Option<&str>) -> anyhow::Result<MpcController> {
        let patch = serde_json::json!({"metadata": {"annotations": {key: value}}});
        Ok(self.api.patch(name, &params(), &Patch::Merge(&patch)).await?)
    }

    /// Waits until the operator has acted on a change (`done` holds), prints the condition
    /// that shows its effect, and how to follow it.
    async fn show_effect(
        &self,
        name: &str,
        wait: Wait,
        done: impl Fn(&MpcController) -> bool,
        condition: &str,
    ) -> anyhow::Result<()> {
        if let Some(mpc) = self.wait_for(name, wait, done).await? {
            println!("{}", condition_message(&mpc, condition));
        }
        println!("see: kubectl mpc status {name} -n {}", self.namespace);
        Ok(())
    }

    /// Waits until `done` holds of the MpcController, up to `wait.timeout`.
    async fn wait_for(
        &self,
        name: &str,
        wait: Wait,
        done: impl Fn(&MpcController) -> bool,
    ) -> anyhow::Result<Option<MpcController>> {
        if wait.timeout.is_zero() {
            return Ok(None);
        }
        let deadline = tokio::time::Instant::now() + wait.timeout;
        loop {
            let mpc = self.get(name).await?;
            if done(&mpc) {
                return Ok(Some(mpc));
            }
            if tokio::time::Instant::now() >= deadline {
                bail!(
                    "the operator did not act on it within {:?}: is it running? (kubectl -n edge-mpc-system get pods)",
                    wait.timeout
                );
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    }
}

fn params() -> PatchParams {
    PatchParams {
        field_manager: Some(FIELD_MANAGER.into()),
        ..PatchParams::default()
    }
}

/// A token for an annotation the operator acts on once per value.
fn token() -> String {
    jiff::Timestamp::now().strftime("%Y-%m-%dT%H:%M:%S%.3fZ").to_string()
}

fn condition_message(mpc: &MpcController, type_: &str) -> String {
    mpc.status
        .as_ref()
        .and_then(|s| s.conditions.iter().find(|c| c.type_ == type_))
        .map(|c| format!("{} {} ({}): {}", c.type_, c.status, c.reason, c.message))
        .unwrap_or_default()
}

fn print(output: Output, text: String, value: &impl serde::Serialize) -> anyhow::Result<()> {
    match output {
        Output::Text => print!("{text}"),
        Output::Json => println!("{}", serde_json::to_string_pretty(value)?),
        Output::Yaml => print!("{}", serde_yaml_ng::to_string(value)?),
    }
    Ok(())
}

#[tokio::main(flavor = "current_thread")]
async fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    match run(cli).await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    let client = Client::try_default()
        .await
        .context("no cluster to talk to: set KUBECONFIG or a kubectl context")?;
    let namespace = cli
        .namespace
        .clone()
        .unwrap_or_else(|| client.default_namespace().to_owned());
    let t = Target {
        api: Api::namespaced(client.clone(), &namespace),
        history: Api::namespaced(client.clone(), &namespace),
        events: Api::namespaced(client, &namespace),
        namespace: namespace.clone(),
    };
    match cli.command {
        Command::Status {
            name,
            output,
            watch,
            interval,
            color,
        } => {
            let style = color.style();
            loop {
                let v = t.view(&name).await?;
                if watch && output == Output::Text && std::io::stdout().is_terminal() {
                    print!("\x1b[2J\x1b[H");
                }
                print(output, render::status(&v, &style), &v)?;
                if !watch {
                    return Ok(());
                }
                if output == Output::Text && !std::io::stdout().is_terminal() {
                    println!("---");
                }
                tokio::time::sleep(interval).await;
            }
        }
        Command::History { name, output, color } => {
            let mpc = t.get(&name).await?;
            let update = desired::revision(&mpc).hash;
            let entries = history::build(&mpc, &update, &t.revisions(&name).await?);
            print(output, render::history(&entries, &color.style()), &entries)
        }
        Command::Undo {
            name,
            to_revision,
            dry_run,
            wait,
        } => {
            let mpc = t.get(&name).await?;
            let revisions = t.revisions(&name).await?;
            let (number, hash, spec) =
                history::undo_target(&mpc, &desired::revision(&mpc).hash, &revisions, to_revision)
                    .map_err(anyhow::Error::msg)?;
            let patch = history::undo_patch(&mpc, &spec);
            if dry_run {
                println!("{}", serde_json::to_string_pretty(&patch)?);
                println!("dry run: the spec of {name} would be set to revision {number} ({hash}); nothing written");
                return Ok(());
            }
            let json_patch: json_patch::Patch = serde_json::from_value(patch)?;
            t.api
                .patch(&name, &params().validation_strict(), &Patch::<()>::Json(json_patch))
                .await
                .context("the spec could not be set (changed meanwhile? run the undo again)")?;
            let commanding = mpc.status.as_ref().and_then(|s| s.current_revision.as_deref()) == Some(hash.as_str());
            println!(
                "undo: the spec of {name} now asks for revision {number}'s configuration ({hash}); {}",
                if commanding {
                    "it is the revision that commands, so no pod changes"
                } else {
                    "the operator rolls it out (pre-flight, then handover)"
                }
            );
            let done =
                |m: &MpcController| m.status.as_ref().and_then(|s| s.update_revision.as_deref()) == Some(hash.as_str());
            t.show_effect(&name, wait, done, "Progressing").await
        }
        Command::Retry { name, wait } => {
            let mpc = t.get(&name).await?;
            let Some(failed) = mpc.status.as_ref().and_then(|s| s.failed_revision.clone()) else {
                bail!("nothing to retry: no revision of {name} has failed");
            };
            let value = token();
            t.annotate(&name, RETRY_ANNOTATION, Some(&value)).await?;
            println!(
                "retry: {RETRY_ANNOTATION}={value}: revision {failed} is to fly again (pre-flight, then handover)"
            );
            let done =
                |m: &MpcController| m.status.as_ref().and_then(|s| s.observed_retry.as_deref()) == Some(value.as_str());
            t.show_effect(&name, wait, done, "Progressing").await
        }
        Command::Promote { name, wait } => {
            let mpc = t.get(&name).await?;
            let state = RolloutState::from_status(mpc.status.as_ref());
            let what = manual::promotion(&state).map_err(|why| anyhow::anyhow!("nothing to promote: {why}"))?;
            let value = token();
            t.annotate(&name, PROMOTE_ANNOTATION, Some(&value)).await?;
            match &what {
                manual::Promotion::Preflight { revision } => println!(
                    "promote: {PROMOTE_ANNOTATION}={value}: the pre-flight of revision {revision} ends as passed; it takes command as soon as it stands by"
                ),
                manual::Promotion::Analysis { revision } => {
                    println!("promote: {PROMOTE_ANNOTATION}={value}: revision {revision} becomes stable now")
                }
            }
            let done = |m: &MpcController| {
                m.status.as_ref().and_then(|s| s.observed_promote.as_deref()) == Some(value.as_str())
            };
            t.show_effect(&name, wait, done, "Progressing").await
        }
        Command::Abort { name, wait } => {
            let mpc = t.get(&name).await?;
            let state = RolloutState::from_status(mpc.status.as_ref());
            let update = desired::revision(&mpc).hash;
            let what = manual::abort(&state, &update).map_err(|why| anyhow::anyhow!("nothing to abort: {why}"))?;
            let value = token();
            t.annotate(&name, ABORT_ANNOTATION, Some(&value)).await?;
            match &what {
                manual::Abort::Preflight { revision, commanding } => println!(
                    "abort: {ABORT_ANNOTATION}={value}: the pre-flight of revision {revision} stops; revision {} commands on. The spec still asks for {revision}: change it, undo (kubectl mpc undo {name}) or retry",
                    commanding.as_deref().unwrap_or("none")
                ),
                manual::Abort::Analysis { revision, stable } => println!(
                    "abort: {ABORT_ANNOTATION}={value}: revision {revision} is rolled back to stable revision {stable}. The spec still asks for {revision}: change it, undo (kubectl mpc undo {name}) or retry"
                ),
            }
            let done =
                |m: &MpcController| m.status.as_ref().and_then(|s| s.observed_abort.as_deref()) == Some(value.as_str());
            t.show_effect(&name, wait, done, "Progressing").await
        }
        Command::Pause { name, wait } => {
            t.annotate(&name, PAUSED_ANNOTATION, Some("true")).await?;
            println!(
                "pause: {PAUSED_ANNOTATION}=true: the operator creates, deletes and replaces no pod of {name} until `kubectl mpc resume {name}`"
            );
            t.show_effect(&name, wait, |m| paused_condition(m) == Some(true), PAUSED)
                .await
        }
        Command::Resume { name, wait } => {
            t.annotate(&name, PAUSED_ANNOTATION, None).await?;
            println!("resume: {PAUSED_ANNOTATION} removed: the operator manages the pods of {name} again");
            t.show_effect(&name, wait, |m| paused_condition(m) == Some(false), "Progressing")
                .await
        }
    }
}

fn paused_condition(mpc: &MpcController) -> Option<bool> {
    mpc.status
        .as_ref()?
        .conditions
        .iter()
        .find(|c| c.type_ == PAUSED)
        .map(|c| c.status == "True")
}
