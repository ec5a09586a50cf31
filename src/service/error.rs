//! Everything a service operation can fail with. The mapping to HTTP statuses and problem
//! JSON lives in one place: [`crate::http::error`].

use thiserror::Error;

#[derive(Debug, Error)]
pub enum ServiceError {
    /// The request body or a parameter is malformed (bad JSON, bad query string).
    #[error("{0}")]
    BadRequest(String),
    #[error("missing or invalid API key")]
    Unauthorized,
    /// The key presented (or the configuration) does not allow this; says why.
    #[error("{0}")]
    Forbidden(&'static str),
    #[error("{0}")]
    NotFound(String),
    #[error("method not allowed on this route")]
    MethodNotAllowed,
    #[error("{0}")]
    Conflict(String),
    /// Over a configured limit; names the limit.
    #[error("{0}")]
    TooLarge(String),
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// An upload stalled past its idle timeout.
    #[error("{0}")]
    UploadIdle(String),
    /// Well-formed but invalid: bad graphs, unknown strategies, out-of-range values.
    #[error("{0}")]
    Invalid(String),
    /// An `image_url` frame names an address clients may not reach (SSRF guard).
    #[error("{0}")]
    ImageUrlForbidden(String),
    /// The models or the index are still loading.
    #[error("the service is starting: {0}")]
    NotReady(String),
    /// The request ran past `server.request_timeout_ms` and was abandoned.
    #[error(
        "the request did not finish within {} ms (server.request_timeout_ms); it was abandoned, retry later",
        .0.as_millis()
    )]
    Timeout(std::time::Duration),
    /// Refused by admission control: too much query work is waiting.
    #[error("{0}")]
    Overloaded(String),
    /// A dependency (VLM, LLM, database) is down or not configured.
    #[error("{0}")]
    Unavailable(String),
    /// A dependency answered with something unusable.
    #[error("{0}")]
    BadGateway(String),
    #[error("internal error: {0}")]
    Internal(String),
}

impl ServiceError {
    pub fn internal(e: impl std::fmt::Display) -> Self {
        Self::Internal(e.to_string())
    }
}

impl From<crate::store::StoreError> for ServiceError {
    fn from(e: crate::store::StoreError) -> Self {
        if e.is_unavailable() {
            // 503 with Retry-After: the database comes back, the request can be repeated.
            Self::Unavailable(format!("database: {e}"))
        } else {
            Self::Internal(format!("database: {e}"))
        }
    }
}

impl From<crate::place::PlaceError> for ServiceError {
    fn from(e: crate::place::PlaceError) -> Self {
        match e {
            crate::place::PlaceError::TextTooLong { .. } => Self::TooLarge(e.to_string()),
            other => Self::Invalid(other.to_string()),
        }
    }
}

impl From<crate::search::EngineError> for ServiceError {
    fn from(e: crate::search::EngineError) -> Self {
        Self::Internal(format!("search: {e}"))
    }
}

impl From<crate::search::alpha::AlphaError> for ServiceError {
    fn from(e: crate::search::alpha::AlphaError) -> Self {
        Self::Invalid(e.to_string())
    }
}

impl From<super::cpu_pool::PoolError> for ServiceError {
    fn from(e: super::cpu_pool::PoolError) -> Self {
        match e {
            super::cpu_pool::PoolError::Stopped => Self::Unavailable("shutting down".into()),
            super::cpu_pool::PoolError::Panicked(_) => Self::Internal(e.to_string()),
            super::cpu_pool::PoolError::Overloaded(why) => Self::Overloaded(why),
        }
    }
}
