//! HTTP/1.1 on hyper for the XML-RPC APIs and the controllers' calls to each other.
//!
//! A client call posts to the URI's own path, checks nothing itself but hands back the
//! status, reads at most `limit` bytes of the answer, and is bounded as a whole (name
//! lookup, connect, request, answer) by its timeout. The server side ([`serve`]) runs an
//! axum router with a request-size limit, a deadline for the request head, and one for
//! the whole connection, so a slow or hostile peer holds one task and nothing else.

use std::future::Future;
use std::net::SocketAddr;
use std::time::Duration;

use axum::Router;
use bytes::Bytes;
use http_body_util::{BodyExt, Full, Limited};
use hyper::header::{CONNECTION, CONTENT_TYPE, HOST, USER_AGENT};
use hyper::{Request, Uri};
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::net::{TcpListener, TcpStream};
use tracing::{debug, warn};

use crate::net;

/// The most an answer may carry: `getSystemState` of a large ROS graph is well below it.
pub const MAX_RESPONSE: usize = 16 << 20;
/// The most a request to this node's servers may carry.
pub const MAX_REQUEST: usize = 1 << 20;
/// How long a peer may take to send a request's head.
pub const HEAD_TIMEOUT: Duration = Duration::from_secs(5);
/// How long one connection to this node's servers may stay open.
pub const CONNECTION_TIMEOUT: Duration = Duration::from_secs(30);

/// Why a call failed.
#[derive(Debug, thiserror::Error)]
pub enum HttpError {
    /// The URI is not `http://host[:port][/path]`.
    #[error("not an http:// URI with a host: {0:?}")]
    BadUri(String),
    /// The name did not resolve or the connection was refused.
    #[error("cannot reach {uri}: {source}")]
    Connect {
        /// The URI called.
        uri: String,
        /// Why.
        source: std::io::Error,
    },
    /// The exchange broke: a reset, a malformed answer.
    #[error("{uri}: {source}")]
    Exchange {
        /// The URI called.
        uri: String,
        /// Why.
        source: hyper::Error,
    },
    /// The answer was longer than the limit.
    #[error("{uri} answered more than {limit} bytes")]
    TooLarge {
        /// The URI called.
        uri: String,
        /// The limit.
        limit: usize,
    },
    /// Nothing complete within the timeout.
    #[error("no answer from {uri} within {timeout:?}")]
    Timeout {
        /// The URI called.
        uri: String,
        /// The timeout.
        timeout: Duration,
    },
}

/// Where a URI points.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    /// Host name or IP literal (without brackets).
    pub host: String,
    /// Port, 80 when the URI has none.
    pub port: u16,
    /// Path and query, `/` when the URI has none.
    pub path: String,
}

impl Endpoint {
    /// Parses `http://host[:port][/path]`.
    pub fn parse(uri: &str) -> Result<Self, HttpError> {
        let bad = || HttpError::BadUri(uri.into());
        let u: Uri = uri.parse().map_err(|_| bad())?;
        if u.scheme_str() != Some("http") {
            return Err(bad());
        }
        let host = u.host().filter(|h| !h.is_empty()).ok_or_else(bad)?;
        Ok(Self {
            host: host.trim_start_matches('[').trim_end_matches(']').to_owned(),
            port: u.port_u16().unwrap_or(80),
            path: u.path_and_query().map_or_else(|| "/".into(), |p| p.as_str().to_owned()),
        })
    }

    fn authority(&self) -> String {
        if self.host.contains(':') {
            format!("[{}]:{}", self.host, self.port)
        } else {
            format!("{}:{}", self.host, self.port)
        }
    }
}

/// An answer: its status code and body.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Answer {
    /// HTTP status code.
    pub status: u16,
    /// The body, at most the call's limit.
    pub body: Bytes,
}

/// Aborts the connection's task when the call ends, however it ends.
struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// Posts `body` to `uri` (its own path) on a fresh connection: the answer's status and
/// body. The whole call, name lookup included, is bounded by `timeout`.
pub async fn post(
    uri: &str,
    content_type: &str,
    body: Vec<u8>,
    timeout: Duration,
    limit: usize,
) -> Result<Answer, HttpError> {
    let ep = Endpoint::parse(uri)?;
    let connect = |source| HttpError::Connect {
        uri: uri.into(),
        source,
    };
    let exchange_err = |source| HttpError::Exchange {
        uri: uri.into(),
        source,
    };
    let exchange = async {
        let addr = net::resolve(&ep.host, ep.port).await.map_err(connect)?;
        let stream = TcpStream::connect(addr).await.map_err(connect)?;
        stream.set_nodelay(true).map_err(connect)?;
        let (mut sender, conn) = hyper::client::conn::http1::handshake(TokioIo::new(stream))
            .await
            .map_err(exchange_err)?;
        let _conn = AbortOnDrop(tokio::spawn(async move {
            if let Err(e) = conn.await {
                debug!(error = %e, "HTTP connection ended");
            }
        }));
        let request = Request::post(ep.path.as_str())
            .header(HOST, ep.authority())
            .header(USER_AGENT, "edge-mpc")
            .header(CONTENT_TYPE, content_type)
            .header(CONNECTION, "close")
            .body(Full::new(Bytes::from(body)))
            .map_err(|_| HttpError::BadUri(uri.into()))?;
        let response = sender.send_request(request).await.map_err(exchange_err)?;
        let status = response.status().as_u16();
        let body = Limited::new(response.into_body(), limit)
            .collect()
            .await
            .map_err(|e| match e.downcast::<hyper::Error>() {
                Ok(e) => exchange_err(*e),
                Err(_) => HttpError::TooLarge { uri: uri.into(), limit },
            })?
            .to_bytes();
        Ok(Answer { status, body })
    };
    tokio::time::timeout(timeout, exchange)
        .await
        .map_err(|_| HttpError::Timeout {
            uri: uri.into(),
            timeout,
        })?
}

/// Serves `router` on `listener` until `shutdown` completes: HTTP/1.1, one task per
/// connection, each bounded by [`HEAD_TIMEOUT`] for its head and [`CONNECTION_TIMEOUT`]
/// in all. Request bodies are limited by the router (`axum::extract::DefaultBodyLimit`).
pub async fn serve(listener: TcpListener, router: Router, shutdown: impl Future<Output = ()>) {
    tokio::pin!(shutdown);
    loop {
        let (stream, peer): (TcpStream, SocketAddr) = tokio::select! {
            r = listener.accept() => match r {
                Ok(s) => s,
                Err(e) => {
                    warn!(error = %e, "HTTP accept failed");
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                }
            },
            () = &mut shutdown => return,
        };
        let _ = stream.set_nodelay(true);
        let service = TowerToHyperService::new(router.clone());
        tokio::spawn(async move {
            let conn = hyper::server::conn::http1::Builder::new()
                .timer(TokioTimer::new())
                .header_read_timeout(HEAD_TIMEOUT)
                .keep_alive(true)
                .serve_connection(TokioIo::new(stream), service);
            match tokio::time::timeout(CONNECTION_TIMEOUT, conn).await {
                Ok(Ok(())) => {}
                Ok(Err(e)) => debug!(%peer, error = %e, "HTTP connection failed"),
                Err(_) => debug!(%peer, "HTTP connection closed after {CONNECTION_TIMEOUT:?}"),
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uris_split_into_host_port_and_path() {
        let e = |u: &str| Endpoint::parse(u).ok();
        assert_eq!(
            e("http://10.0.0.2:11311/"),
            Some(Endpoint {
                host: "10.0.0.2".into(),
                port: 11311,
                path: "/".into()
            })
        );
        assert_eq!(e("http://master.lab.svc:11311").map(|e| e.path), Some("/".into()));
        assert_eq!(e("http://h/RPC2").map(|e| (e.port, e.path)), Some((80, "/RPC2".into())));
        assert_eq!(
            e("http://[::1]:5/x?y=1").map(|e| (e.host, e.path)),
            Some(("::1".into(), "/x?y=1".into()))
        );
        for bad in ["https://h:1/", "h:1", "http://:1/", "http//h", ""] {
            assert!(Endpoint::parse(bad).is_err(), "{bad}");
        }
    }
}
