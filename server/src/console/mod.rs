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
}

impl Console {
    pub(crate) fn new(api: JobApi, tokens: Tokens, secure_cookie: bool, closing: CancellationToken, max_upload_bytes: usize) -> Self {
        let streams = Arc::new(Semaphore::new(MAX_STREAMS));
        Self { api, tokens, secure_cookie, streams, closing, max_upload_bytes, live: Default::default() }
    }

    fn router(self) -> Router {
        // A demo file travels base64-encoded in the submit call's JSON.
        let body_limit = self.max_upload_bytes / 3 * 4 + (1 << 20);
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
pub(crate) async fn serve(listener: TcpListener, console: Console, tls: Option<&ServerTls>) -> anyhow::Result<()> {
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
    if open || !console.tokens.enabled() {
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
