//! Reads the controller's JSON status (`GET /status`) for the SLO analysis, asks a
//! controller to take command (`POST /v1/takeover`, README "Handover protocol"), and
//! arms, holds and disarms a standby (`/v1/standby`, README "Hot standby").

use std::time::Duration;

use edge_mpc_api::handover::{Refusal, TAKEOVER_PATH, TakeoverRequest, TakeoverResponse};
use edge_mpc_api::standby::{ArmRequest, HOLD_PATH, HoldRequest, STANDBY_PATH, StandbyState};
use edge_mpc_api::status::StatusReport;
use http_body_util::{BodyExt, Empty, Full};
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
    post: Client<HttpConnector, Full<Bytes>>,
}

impl Default for StatusProbe {
    fn default() -> Self {
        let mut connector = HttpConnector::new();
        connector.set_nodelay(true);
        connector.set_connect_timeout(Some(Duration::from_secs(1)));
        Self {
            client: Client::builder(TokioExecutor::new()).build(connector.clone()),
            post: Client::builder(TokioExecutor::new()).build(connector),
        }
    }
}

/// The base URL of a controller listening on `host:port` (an IPv6 host is bracketed).
pub fn base_url(host: &str, port: u16) -> String {
    if host.contains(':') {
        format!("http://[{host}]:{port}")
    } else {
        format!("http://{host}:{port}")
    }
}

/// The status URL of a controller listening on `host:port` (an IPv6 host is bracketed).
pub fn status_url(host: &str, port: u16) -> String {
    format!("{}/status", base_url(host, port))
}

/// Sends `req` and reads the whole answer: its status and body.
async fn exchange<B>(
    client: &Client<HttpConnector, B>,
    req: hyper::Request<B>,
) -> Result<(hyper::StatusCode, Bytes), String>
where
    B: hyper::body::Body + Send + Unpin + 'static,
    B::Data: Send,
    B::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
{
    let response = client.request(req).await.map_err(|e| error_chain(&e))?;
    let status = response.status();
    let body = response
        .into_body()
        .collect()
        .await
        .map_err(|e| error_chain(&e))?
        .to_bytes();
    Ok((status, body))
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

    /// Asks the controller at `base` to take command; the answer comes after its first
    /// command (or its refusal, in words).
    pub async fn takeover(
        &self,
        base: &str,
        request: &TakeoverRequest,
        timeout: Duration,
    ) -> Result<TakeoverResponse, String> {
        let url = format!("{base}{TAKEOVER_PATH}");
        self.call(hyper::Method::POST, &url, Some(request), "a takeover answer", timeout)
            .await
    }

    /// Arms the controller at `base` as the standby.
    pub async fn arm(&self, base: &str, request: &ArmRequest, timeout: Duration) -> Result<StandbyState, String> {
        let url = format!("{base}{STANDBY_PATH}");
        self.call(hyper::Method::POST, &url, Some(request), "a standby state", timeout)
            .await
    }

    /// Holds the standby at `base`.
    pub async fn hold(&self, base: &str, request: &HoldRequest, timeout: Duration) -> Result<StandbyState, String> {
        let url = format!("{base}{HOLD_PATH}");
        self.call(hyper::Method::POST, &url, Some(request), "a standby state", timeout)
            .await
    }

    /// Disarms the standby at `base`.
    pub async fn disarm(&self, base: &str, timeout: Duration) -> Result<StandbyState, String> {
        let url = format!("{base}{STANDBY_PATH}");
        self.call::<(), _>(hyper::Method::DELETE, &url, None, "a standby state", timeout)
            .await
    }

    /// One JSON call to a controller: its answer as `A`, or its refusal (or what went
    /// wrong) in words, prefixed with the URL.
    async fn call<T: serde::Serialize, A: serde::de::DeserializeOwned>(
        &self,
        method: hyper::Method,
        url: &str,
        body: Option<&T>,
        what: &str,
        timeout: Duration,
    ) -> Result<A, String> {
        let call = async {
            let bytes = match body {
                Some(b) => serde_json::to_vec(b).map_err(|e| e.to_string())?,
                None => Vec::new(),
            };
            let req = hyper::Request::builder()
                .method(method)
                .uri(url)
                .header(hyper::header::CONTENT_TYPE, "application/json")
                .body(Full::new(Bytes::from(bytes)))
                .map_err(|e| e.to_string())?;
            let (status, body) = exchange(&self.post, req).await?;
            if status.is_success() {
                serde_json::from_slice::<A>(&body).map_err(|e| format!("not {what}: {e}"))
            } else {
                let why = serde_json::from_slice::<Refusal>(&body)
                    .map(|r| r.error)
                    .unwrap_or_else(|_| String::from_utf8_lossy(&body).into_owned());
                Err(format!("HTTP {status}: {why}"))
            }
        };
        match tokio::time::timeout(timeout, call).await {
            Ok(r) => r.map_err(|e| format!("{url}: {e}")),
            Err(_) => Err(format!("{url}: no answer within {timeout:?}")),
        }
    }

    async fn fetch(&self, url: &str) -> Result<StatusReport, String> {
        let req = hyper::Request::get(url)
            .body(Empty::new())
            .map_err(|e| format!("bad URL: {e}"))?;
        let (status, body) = exchange(&self.client, req).await?;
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
