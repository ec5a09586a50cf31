//! Optional API keys: a read key for queries, explanations and GETs, an admin key for
//! writes. Health, readiness, metrics and the API docs stay open.

use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::Method;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use crate::service::config::{ApiKey, AuthConfig};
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

pub async fn require_key(
    State(service): State<Arc<Service>>,
    request: Request,
    next: Next,
) -> Response {
    match allowed(&service.config.auth, &request) {
        Ok(()) => next.run(request).await,
        Err(e) => e.into_response(),
    }
}

fn allowed(auth: &AuthConfig, request: &Request) -> Result<(), ServiceError> {
    let (read_key, admin_key) = (auth.read(), auth.admin());
    let key = presented(request);
    let is = |configured: Option<&ApiKey>| match (configured, key) {
        (Some(c), Some(k)) => c.matches(k),
        _ => false,
    };
    match needs(request.method(), request.uri().path()) {
        Needs::Nothing => Ok(()),
        Needs::Read => match read_key {
            None => Ok(()),
            Some(_) if is(read_key) || is(admin_key) => Ok(()),
            Some(_) => Err(ServiceError::Unauthorized),
        },
        Needs::Admin => match (admin_key, read_key) {
            (None, None) => Ok(()),
            // A read key alone makes the API read-only, rather than leaving writes open.
            (None, Some(_)) => Err(ServiceError::Forbidden(
                "writes need auth.admin_key, and only auth.read_key is configured: the API is \
                 read-only",
            )),
            (Some(_), _) if is(admin_key) => Ok(()),
            (Some(_), _) if is(read_key) => Err(ServiceError::Forbidden(
                "the read key cannot change places or imports: writes need the admin key",
            )),
            (Some(_), _) => Err(ServiceError::Unauthorized),
        },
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
    }

    fn verdict(auth: &AuthConfig, method: Method, path: &str, key: Option<&str>) -> u16 {
        let mut request = Request::builder().method(method).uri(path);
        if let Some(k) = key {
            request = request.header("x-api-key", k);
        }
        let request = request.body(axum::body::Body::empty()).expect("request");
        match allowed(auth, &request) {
            Ok(()) => 200,
            Err(e) => e.status().as_u16(),
        }
    }

    #[test]
    fn a_read_key_alone_makes_the_api_read_only() {
        let auth = AuthConfig {
            read_key: Some(" reader ".into()),
            admin_key: None,
        };
        for key in [None, Some("reader"), Some("other")] {
            assert_eq!(verdict(&auth, Method::POST, "/places", key), 403, "{key:?}");
            assert_eq!(
                verdict(&auth, Method::DELETE, "/places/1", key),
                403,
                "{key:?}"
            );
            assert_eq!(
                verdict(&auth, Method::POST, "/imports", key),
                403,
                "{key:?}"
            );
        }
        assert_eq!(
            verdict(&auth, Method::POST, "/queries", Some("reader")),
            200
        );
        assert_eq!(
            verdict(&auth, Method::GET, "/places", Some("reader\t")),
            200
        );
        assert_eq!(verdict(&auth, Method::GET, "/places", None), 401);
        assert_eq!(verdict(&auth, Method::GET, "/healthz", None), 200);
    }

    #[test]
    fn writes_need_the_admin_key() {
        let auth = AuthConfig {
            read_key: Some("reader".into()),
            admin_key: Some("admin\n".into()),
        };
        assert_eq!(verdict(&auth, Method::POST, "/places", Some("admin")), 200);
        assert_eq!(verdict(&auth, Method::POST, "/places", Some("reader")), 403);
        assert_eq!(verdict(&auth, Method::POST, "/places", Some("admi")), 401);
        assert_eq!(verdict(&auth, Method::POST, "/places", None), 401);
        assert_eq!(verdict(&auth, Method::GET, "/places", Some("admin")), 200);
        let open = AuthConfig::default();
        assert_eq!(verdict(&open, Method::POST, "/places", None), 200);
    }
}
