//! Who may call what: a client token for JobService (submit, watch, export)
//! and a worker token for RolloutService, checked on every call. A worker
//! token cannot submit or read jobs, nor a client token pose as a worker.
//! Without tokens the server serves anyone who can reach it, which is why
//! `irl-server` listens on loopback unless tokens are configured.

use irl_plumbing::auth::token_of;
use tonic::{Request, Status};

/// The server's bearer tokens, one for each role: both set (checked on every
/// call), or neither (an open server). `validate` refuses any other combination
/// before serving.
#[derive(Clone, Debug, Default)]
pub struct Tokens {
    /// The token JobService callers (irl, the web console) must present.
    pub client: Option<String>,
    /// The token RolloutService callers (irl-worker) must present; never the
    /// client token.
    pub worker: Option<String>,
}

/// Tokens that would leave the server open or confuse the roles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum TokenError {
    /// Both roles have the same token, so a worker could submit and read jobs.
    #[error("the client and worker tokens must differ (a worker must not be able to submit jobs)")]
    Same,
    /// A token is shorter than 16 characters.
    #[error("tokens must be at least 16 characters")]
    Short,
    /// One token without the other: the server checks tokens only when it has
    /// both, so this one would guard nothing.
    #[error("set both the client and the worker token, or neither")]
    OnlyOne,
    /// The named role's token (`client` or `worker`) could not travel in an
    /// `authorization` header, so no caller could ever present it.
    #[error("the {0} token: {1}")]
    Unsendable(&'static str, irl_plumbing::auth::TokenError),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Role {
    Client,
    Worker,
}

impl Tokens {
    /// Whether any token is set (after `validate`: both). Without tokens anyone
    /// who reaches the server is admitted, which is why irl-server refuses a
    /// non-loopback `--listen` or `--http-listen` then, and the web console
    /// checks the Host of each request instead.
    pub fn enabled(&self) -> bool {
        self.client.is_some() || self.worker.is_some()
    }

    /// Both or neither: a server with one role open would be open.
    pub fn validate(&self) -> Result<(), TokenError> {
        for (token, role) in [(&self.client, "client"), (&self.worker, "worker")] {
            if let Some(t) = token {
                irl_plumbing::auth::check_token(t).map_err(|e| TokenError::Unsendable(role, e))?;
            }
        }
        match (&self.client, &self.worker) {
            (Some(c), Some(w)) if c == w => Err(TokenError::Same),
            (Some(c), Some(w)) if c.len() < 16 || w.len() < 16 => Err(TokenError::Short),
            (Some(_), None) | (None, Some(_)) => Err(TokenError::OnlyOne),
            _ => Ok(()),
        }
    }

    /// Admits `request` for `role`, or says why not.
    pub(crate) fn check<T>(&self, request: &Request<T>, role: Role) -> Result<(), Status> {
        self.check_token(token_of(request), role)
    }

    /// Admits `token` (as a request carries it, if it does) for `role`.
    pub(crate) fn check_token(&self, token: Option<&str>, role: Role) -> Result<(), Status> {
        let (Some(client), Some(worker)) = (&self.client, &self.worker) else { return Ok(()) };
        let (wanted, other, what) = match role {
            Role::Client => (client, worker, "client"),
            Role::Worker => (worker, client, "worker"),
        };
        match token {
            None => Err(Status::unauthenticated(format!(
                "missing token: this server needs a {what} token (authorization: Bearer <token>; irl --token / IRL_TOKEN, irl-worker --token-file)"
            ))),
            Some(t) if constant_time_eq(t.as_bytes(), wanted.as_bytes()) => Ok(()),
            Some(t) if constant_time_eq(t.as_bytes(), other.as_bytes()) => Err(Status::permission_denied(match role {
                Role::Client => "this is a worker token: it can run rollouts, not submit or read jobs",
                Role::Worker => "this is a client token: workers need the worker token",
            })),
            Some(_) => Err(Status::unauthenticated(format!("invalid {what} token"))),
        }
    }
}

/// Equality whose time does not depend on where the inputs differ.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(token: Option<&str>) -> Request<()> {
        let mut r = Request::new(());
        if let Some(t) = token {
            r.metadata_mut().insert("authorization", format!("Bearer {t}").parse().unwrap());
        }
        r
    }

    #[test]
    fn each_role_needs_its_own_token() {
        let tokens = Tokens { client: Some("client-secret-0123456".into()), worker: Some("worker-secret-0123456".into()) };
        tokens.validate().unwrap();
        assert!(tokens.check(&request(Some("client-secret-0123456")), Role::Client).is_ok());
        assert!(tokens.check(&request(Some("worker-secret-0123456")), Role::Worker).is_ok());
        let code = |t: Option<&str>, role| tokens.check(&request(t), role).unwrap_err().code();
        assert_eq!(code(None, Role::Client), tonic::Code::Unauthenticated);
        assert_eq!(code(Some("nope"), Role::Client), tonic::Code::Unauthenticated);
        assert_eq!(code(Some("worker-secret-0123456"), Role::Client), tonic::Code::PermissionDenied);
        assert_eq!(code(Some("client-secret-0123456"), Role::Worker), tonic::Code::PermissionDenied);
        // No tokens: everyone is admitted (the server then stays on loopback).
        assert!(Tokens::default().check(&request(None), Role::Client).is_ok());
        assert!(Tokens { client: Some("x".repeat(16)), worker: None }.validate().is_err());
        assert!(Tokens { client: Some("x".repeat(16)), worker: Some("x".repeat(16)) }.validate().is_err());
    }
}
