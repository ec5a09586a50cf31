//! Optional API keys: a read key for queries, explanations and GETs, an admin key for
//! writes. Health, readiness, metrics and the API docs stay open.

use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::Method;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use crate::service::{Service, ServiceError};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Needs {
    Nothing,
    Read,
    Admin,
}

fn needs(method: &Method, path: &str) -> Needs {
    let open = ["/healthz", "/readyz", "/metrics", "/openapi.json"];
    if open.contains(&path) || path == "/docs" || path.starts_with("/docs/") {
        return Needs::Nothing;
    }
    let is_read = *method == Method::GET || *method == Method::HEAD || path == "/queries";
    if is_read { Needs::Read } else { Needs::Admin }
}

fn presented(request: &Request) -> Option<&str> {
    let headers = request.headers();
    if let Some(v) = headers.get("x-api-key").and_then(|v| v.to_str().ok()) {
        return Some(v.trim());
    }
    headers
        .get(axum::http::header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(str::trim)
}

/// Constant-time comparison, so a key cannot be guessed byte by byte from timings.
fn same(a: &str, b: &str) -> bool {
    a.len() == b.len()
        && a.bytes()
            .zip(b.bytes())
            .fold(0u8, |acc, (x, y)| acc | (x ^ y))
            == 0
}

pub async fn require_key(
    State(service): State<Arc<Service>>,
    request: Request,
    next: Next,
) -> Response {
    // An empty key (e.g. `T2G_AUTH__ADMIN_KEY=` in a compose file) means no key.
    let configured = |k: &Option<String>| k.clone().filter(|k| !k.trim().is_empty());
    let (read_key, admin_key) = (
        configured(&service.config.auth.read_key),
        configured(&service.config.auth.admin_key),
    );
    let key = presented(&request);
    let is = |configured: &Option<String>| match (configured, key) {
        (Some(c), Some(k)) => same(c, k),
        _ => false,
    };
    let allowed = match needs(request.method(), request.uri().path()) {
        Needs::Nothing => Ok(()),
        Needs::Read => match &read_key {
            None => Ok(()),
            Some(_) if is(&read_key) || is(&admin_key) => Ok(()),
            Some(_) => Err(ServiceError::Unauthorized),
        },
        Needs::Admin => match &admin_key {
            None => Ok(()),
            Some(_) if is(&admin_key) => Ok(()),
            Some(_) if key.is_some() && is(&read_key) => Err(ServiceError::Forbidden(
                "write: the read key cannot change places or imports",
            )),
            Some(_) => Err(ServiceError::Unauthorized),
        },
    };
    match allowed {
        Ok(()) => next.run(request).await,
        Err(e) => e.into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn routes_need_the_right_key() {
        assert_eq!(needs(&Method::GET, "/healthz"), Needs::Nothing);
        assert_eq!(needs(&Method::GET, "/docs/index.html"), Needs::Nothing);
        assert_eq!(needs(&Method::GET, "/places/1"), Needs::Read);
        assert_eq!(needs(&Method::POST, "/queries"), Needs::Read);
        assert_eq!(needs(&Method::POST, "/places"), Needs::Admin);
        assert_eq!(needs(&Method::DELETE, "/imports/x"), Needs::Admin);
        assert!(same("abc", "abc"));
        assert!(!same("abc", "abd"));
        assert!(!same("abc", "abcd"));
    }
}
