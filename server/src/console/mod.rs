//! The web console (`irl-server --http-listen ADDR`): the jobs, a job's
//! curves and reward maps, its artifacts, cancel, submit, and the workers,
//! in a browser. Pages are HTML rendered here with a little JavaScript
//! (`assets/`, compiled into the binary); everything they show comes from
//! JobService's own methods, called in-process (`JobApi`), so the CLI and
//! the Python client can see all of it too.
//!
//! With tokens, every page and call needs the client token: an
//! `authorization: Bearer` header, or the HttpOnly cookie the login form
//! sets. Calls that change something (POST) also need the header
//! `x-irl-console`, which a page of another site cannot send.
//!
//! Without tokens (a loopback console), a request must name this console in
//! its `Host` (127.0.0.1:PORT, localhost:PORT, [::1]:PORT): a page whose
//! name an attacker re-points at 127.0.0.1 (DNS rebinding) sends its own.
//! A POST, and the GET that opens a live session, must besides come from
//! a page of this console (`Origin`, `Sec-Fetch-Site`) when the browser
//! says where it comes from.

mod api;
mod live;
mod pages;

use std::sync::Arc;

use axum::Router;
use axum::extract::{Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Redirect, Response};
use axum::routing::{get, post};
use tokio::net::TcpListener;
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;

use crate::ServerTls;
use crate::auth::{Role, Tokens};
use crate::services::JobApi;

/// The cookie the login form sets.
const TOKEN_COOKIE: &str = "irl_token";

/// Live streams (server-sent events) open at once; one more is 429.
const MAX_STREAMS: usize = 64;

/// What the console's handlers share.
#[derive(Clone)]
pub(crate) struct Console {
    api: JobApi,
    tokens: Tokens,
    /// The cookie is `Secure` when the console is served over TLS.
    secure_cookie: bool,
    streams: Arc<Semaphore>,
    /// Ends every live stream when the server shuts down.
    closing: CancellationToken,
    max_upload_bytes: usize,
    live: live::LiveSessions,
    /// The port the console listens on (set by `serve`): the one port a
    /// tokenless console's `Host` may name.
    port: u16,
}

impl Console {
    pub(crate) fn new(api: JobApi, tokens: Tokens, secure_cookie: bool, closing: CancellationToken, max_upload_bytes: usize) -> Self {
        let streams = Arc::new(Semaphore::new(MAX_STREAMS));
        Self { api, tokens, secure_cookie, streams, closing, max_upload_bytes, live: Default::default(), port: 0 }
    }

    fn router(self) -> Router {
        // The JSON calls' bodies; a submission's is bounded by its handler
        // (api::submit: the page streams its demo file, JSON carries it in base64).
        let body_limit = 1 << 20;
        Router::new()
            .route("/", get(pages::jobs))
            .route("/jobs", get(pages::jobs))
            .route("/jobs/{id}", get(pages::job))
            .route("/jobs/{id}/live", get(pages::live))
            .route("/workers", get(pages::workers))
            .route("/submit", get(pages::submit))
            .route("/login", get(pages::login).post(api::login))
            .route("/assets/console.js", get(|| asset("text/javascript", include_str!("assets/console.js"))))
            .route("/assets/console.css", get(|| asset("text/css", include_str!("assets/console.css"))))
            .route("/api/jobs", get(api::jobs).post(api::submit))
            .route("/api/jobs/{id}", get(api::job))
            .route("/api/jobs/{id}/cancel", post(api::cancel))
            .route("/api/jobs/{id}/metrics", get(api::metrics))
            .route("/api/jobs/{id}/plot/{kind}", get(api::plot))
            .route("/api/jobs/{id}/artifacts", get(api::artifacts))
            .route("/api/jobs/{id}/artifacts/{file}", get(api::artifact))
            .route("/api/jobs/{id}/events", get(api::job_events))
            .route("/api/events", get(api::events))
            .route("/api/jobs/{id}/live", get(live::open))
            .route("/api/live/{key}/control", post(live::control))
            .route("/api/workers", get(api::workers))
            .layer(axum::middleware::from_fn_with_state(self.clone(), authorize))
            .layer(axum::extract::DefaultBodyLimit::max(body_limit))
            .with_state(self)
    }
}

async fn asset(content_type: &'static str, body: &'static str) -> impl IntoResponse {
    ([(header::CONTENT_TYPE, content_type), (header::CACHE_CONTROL, "no-cache")], body)
}

/// Connections open at once; one more is closed at once.
const MAX_CONNECTIONS: usize = 256;

/// A connection that has not sent a request's head within this is closed
/// (and a TLS one that has not finished its handshake).
const HEAD_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

/// Serves the console on `listener` until `closing` is cancelled: HTTP/1.1,
/// over TLS with `tls` (the gRPC port's certificate), at most
/// MAX_CONNECTIONS at once.
pub(crate) async fn serve(listener: TcpListener, mut console: Console, tls: Option<&ServerTls>) -> anyhow::Result<()> {
    console.port = listener.local_addr()?.port();
    let acceptor = tls.map(tls_acceptor).transpose()?;
    let closing = console.closing.clone();
    let app = console.router();
    let open = Arc::new(Semaphore::new(MAX_CONNECTIONS));
    loop {
        let (stream, peer) = tokio::select! {
            _ = closing.cancelled() => return Ok(()),
            accepted = listener.accept() => match accepted {
                Ok(a) => a,
                Err(e) => {
                    tracing::warn!(error = %e, "console: accept failed");
                    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                    continue;
                }
            },
        };
        let Ok(permit) = open.clone().try_acquire_owned() else {
            tracing::warn!(%peer, "console: {MAX_CONNECTIONS} connections open, one more closed");
            continue;
        };
        let (app, acceptor) = (app.clone(), acceptor.clone());
        tokio::spawn(async move {
            let _permit = permit;
            match acceptor {
                Some(acceptor) => {
                    if let Ok(Ok(tls)) = tokio::time::timeout(HEAD_TIMEOUT, acceptor.accept(stream)).await {
                        serve_connection(tls, app).await;
                    }
                }
                None => serve_connection(stream, app).await,
            }
        });
    }
}

async fn serve_connection<S>(stream: S, app: Router)
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
{
    let service = hyper_util::service::TowerToHyperService::new(app);
    let _ = hyper::server::conn::http1::Builder::new()
        .timer(hyper_util::rt::TokioTimer::new())
        .header_read_timeout(HEAD_TIMEOUT)
        .serve_connection(hyper_util::rt::TokioIo::new(stream), service)
        .await;
}

/// The TLS side of the console: the server's certificate and key.
fn tls_acceptor(tls: &ServerTls) -> anyhow::Result<tokio_rustls::TlsAcceptor> {
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::{CertificateDer, PrivateKeyDer};
    let certs = CertificateDer::pem_slice_iter(&tls.cert).collect::<Result<Vec<_>, _>>().map_err(|e| anyhow::anyhow!("--tls-cert: {e}"))?;
    let key = PrivateKeyDer::from_pem_slice(&tls.key).map_err(|e| anyhow::anyhow!("--tls-key: {e}"))?;
    // ring, as the gRPC port's TLS (tonic's tls-ring); rustls deprecates
    // its provider for having no post-quantum key exchange.
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    let config = rustls::ServerConfig::builder_with_provider(Arc::new(provider))
        .with_safe_default_protocol_versions()?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .map_err(|e| anyhow::anyhow!("--tls-cert / --tls-key: {e}"))?;
    Ok(tokio_rustls::TlsAcceptor::from(Arc::new(config)))
}

/// The token a request carries: its bearer header, else the login cookie.
fn token_of(headers: &HeaderMap) -> Option<String> {
    let bearer = headers.get(header::AUTHORIZATION).and_then(|v| v.to_str().ok()).and_then(|v| v.strip_prefix("Bearer "));
    if let Some(token) = bearer {
        return Some(token.trim().to_string());
    }
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == TOKEN_COOKIE)
        .map(|(_, v)| v.to_string())
}

/// Lets a request through if it carries the client token (or the server
/// has none); the login page and the assets are open. A page asked for
/// without one goes to the login form; an API call gets 401.
async fn authorize(State(console): State<Console>, request: Request, next: Next) -> Response {
    let path = request.uri().path().to_string();
    let open = path == "/login" || path.starts_with("/assets/");
    if request.method() == axum::http::Method::POST && path.starts_with("/api/") && !request.headers().contains_key("x-irl-console") {
        return api::error(StatusCode::FORBIDDEN, "this call needs the header x-irl-console: 1 (pages of other sites cannot send it)");
    }
    if !console.tokens.enabled() {
        if let Err(why) = local_request(&request, console.port) {
            return api::error(StatusCode::FORBIDDEN, &why.to_string());
        }
        return next.run(request).await;
    }
    if open {
        return next.run(request).await;
    }
    match console.tokens.check_token(token_of(request.headers()).as_deref(), Role::Client) {
        Ok(()) => next.run(request).await,
        Err(status) if path.starts_with("/api/") => {
            let code = if status.code() == tonic::Code::PermissionDenied { StatusCode::FORBIDDEN } else { StatusCode::UNAUTHORIZED };
            api::error(code, status.message())
        }
        Err(_) => Redirect::to(&format!("/login?next={}", pages::url_encode(&path))).into_response(),
    }
}

/// Whether `authority` (a Host header, or an Origin without its scheme)
/// names this loopback console: a loopback name or address, and `port`.
fn names_this_console(authority: &str, port: u16) -> bool {
    let (host, given_port) = match authority.rsplit_once(':') {
        Some((host, p)) if !host.is_empty() && !p.contains(']') => (host, p.parse::<u16>().ok()),
        _ => (authority, None),
    };
    let port_ok = given_port == Some(port) || (given_port.is_none() && port == 80);
    let loopback = host.eq_ignore_ascii_case("localhost")
        || host.trim_start_matches('[').trim_end_matches(']').parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback());
    port_ok && loopback
}

/// Why a tokenless console refuses a request: it is not addressed to this
/// console, or it comes from a page of another site.
#[derive(Debug, thiserror::Error)]
enum NotLocal {
    #[error(
        "Host '{host}' is not this console (a console without tokens answers only to 127.0.0.1:{port}, localhost:{port} or [::1]:{port})"
    )]
    Host { host: String, port: u16 },
    #[error("Origin '{0}' is not this console: only its own pages may call this")]
    Origin(String),
    #[error("a request from another site (Sec-Fetch-Site: {0}): only this console's own pages may call this")]
    Site(String),
}

/// Checks a request to a tokenless console: its Host names this console,
/// and a request with a side effect comes from one of its pages when the
/// browser says where it comes from. Why not, otherwise.
fn local_request(request: &Request, port: u16) -> Result<(), NotLocal> {
    let headers = request.headers();
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok()).unwrap_or_default();
    if !names_this_console(host, port) {
        return Err(NotLocal::Host { host: host.to_string(), port });
    }
    let path = request.uri().path();
    let opens_a_session = path.starts_with("/api/jobs/") && path.ends_with("/live");
    let changes_something = request.method() != axum::http::Method::GET && request.method() != axum::http::Method::HEAD;
    if !(changes_something || opens_a_session) {
        return Ok(());
    }
    if let Some(origin) = headers.get(header::ORIGIN) {
        let origin = origin.to_str().unwrap_or_default();
        let authority = origin.strip_prefix("http://").or_else(|| origin.strip_prefix("https://"));
        if !authority.is_some_and(|a| a.eq_ignore_ascii_case(host)) {
            return Err(NotLocal::Origin(origin.to_string()));
        }
    }
    let site = headers.get("sec-fetch-site").and_then(|v| v.to_str().ok());
    if let Some(site) = site.filter(|s| !matches!(*s, "same-origin" | "none")) {
        return Err(NotLocal::Site(site.to_string()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tokenless_console_answers_to_its_loopback_names_and_port_only() {
        for ours in ["127.0.0.1:8080", "localhost:8080", "LOCALHOST:8080", "[::1]:8080", "127.0.0.2:8080"] {
            assert!(names_this_console(ours, 8080), "{ours}");
        }
        for theirs in [
            "evil.example:8080",
            "evil.example",
            "127.0.0.1:8081",
            "127.0.0.1",
            "",
            "[::1]",
            "localhost.evil.example:8080",
            "10.0.0.1:8080",
        ] {
            assert!(!names_this_console(theirs, 8080), "{theirs}");
        }
        assert!(names_this_console("localhost", 80));
    }

    fn request(method: &str, path: &str, headers: &[(&str, &str)]) -> Request {
        let mut builder = axum::http::Request::builder().method(method).uri(path);
        for (k, v) in headers {
            builder = builder.header(*k, *v);
        }
        builder.body(axum::body::Body::empty()).unwrap()
    }

    #[test]
    fn side_effects_need_a_page_of_this_console_when_the_browser_names_one() {
        let ok = |method, path, headers: &[(&str, &str)]| local_request(&request(method, path, headers), 8080);
        let host = ("host", "127.0.0.1:8080");
        assert!(ok("GET", "/api/jobs", &[host]).is_ok());
        assert!(ok("GET", "/api/jobs", &[("host", "evil.example")]).unwrap_err().to_string().contains("Host 'evil.example'"));
        assert!(ok("GET", "/api/jobs", &[]).is_err(), "no Host at all");
        // A plain GET from another site may read nothing it could use; one
        // that opens a live session may not.
        assert!(ok("GET", "/jobs", &[host, ("sec-fetch-site", "cross-site")]).is_ok());
        assert!(ok("GET", "/api/jobs/job-1/live", &[host, ("sec-fetch-site", "cross-site")]).is_err());
        assert!(ok("GET", "/api/jobs/job-1/live", &[host, ("origin", "http://evil.example")]).is_err());
        assert!(ok("GET", "/api/jobs/job-1/live", &[host, ("origin", "http://127.0.0.1:8080"), ("sec-fetch-site", "same-origin")]).is_ok());
        assert!(ok("POST", "/api/jobs/job-1/cancel", &[host, ("origin", "http://evil.example")]).is_err());
        assert!(ok("POST", "/api/jobs/job-1/cancel", &[host, ("origin", "null")]).is_err());
        assert!(ok("POST", "/api/jobs/job-1/cancel", &[host, ("origin", "http://127.0.0.1:8080")]).is_ok());
        assert!(ok("POST", "/api/jobs/job-1/cancel", &[host]).is_ok(), "a script (curl) sends no Origin");
    }
}
