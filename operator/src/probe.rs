//! Reads the controller's JSON status (`GET /status`) for the SLO analysis.

use std::time::Duration;

use edge_mpc_controller::status::StatusReport;
use http_body_util::{BodyExt, Empty};
use hyper::body::Bytes;
use hyper_util::client::legacy::Client;
use hyper_util::client::legacy::connect::HttpConnector;
use hyper_util::rt::TokioExecutor;

use crate::slo::Reading;

/// Largest status document accepted.
const MAX_BODY: usize = 1 << 20;

/// An HTTP client for the controllers' status endpoints.
#[derive(Clone, Debug)]
pub struct StatusProbe {
    client: Client<HttpConnector, Empty<Bytes>>,
}

impl Default for StatusProbe {
    fn default() -> Self {
        let mut connector = HttpConnector::new();
        connector.set_nodelay(true);
        connector.set_connect_timeout(Some(Duration::from_secs(1)));
        Self {
            client: Client::builder(TokioExecutor::new()).build(connector),
        }
    }
}

/// The status URL of a controller listening on `host:port` (an IPv6 host is bracketed).
pub fn status_url(host: &str, port: u16) -> String {
    if host.contains(':') {
        format!("http://[{host}]:{port}/status")
    } else {
        format!("http://{host}:{port}/status")
    }
}

impl StatusProbe {
    /// One reading: the report, or why there is none.
    pub async fn read(&self, url: &str, timeout: Duration) -> Reading {
        match tokio::time::timeout(timeout, self.fetch(url)).await {
            Ok(Ok(report)) => Reading::Report(Box::new(report)),
            Ok(Err(why)) => Reading::Unreachable(format!("{url}: {why}")),
            Err(_) => Reading::Unreachable(format!("{url}: no answer within {timeout:?}")),
        }
    }

    async fn fetch(&self, url: &str) -> Result<StatusReport, String> {
        let uri: hyper::Uri = url.parse().map_err(|e| format!("bad URL: {e}"))?;
        let response = self.client.get(uri).await.map_err(|e| error_chain(&e))?;
        let status = response.status();
        let body = response
            .into_body()
            .collect()
            .await
            .map_err(|e| error_chain(&e))?
            .to_bytes();
        if !status.is_success() {
            return Err(format!("HTTP {status}"));
        }
        if body.len() > MAX_BODY {
            return Err(format!("status document of {} bytes is too large", body.len()));
        }
        serde_json::from_slice(&body).map_err(|e| format!("not a controller status document: {e}"))
    }
}

fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}
