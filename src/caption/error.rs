//! What can go wrong talking to a model server, and how the service should report it.

use thiserror::Error;

/// How a failure should surface to the service's own clients. The split matters because
/// the remedies differ: a dependency that is down or unconfigured is retried later (503),
/// while output the model got wrong will not get better by waiting (502), and input the
/// caller got wrong must be fixed by the caller (422).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorClass {
    /// The model server is unreachable, overloaded, too slow or not configured.
    DependencyDown,
    /// The model server answered, but not with something usable.
    BadModelOutput,
    /// The request itself was unusable (an empty image, a graph the caller must fix).
    BadInput,
}

impl ErrorClass {
    /// The HTTP status the service maps this class to.
    pub fn http_status(self) -> u16 {
        match self {
            ErrorClass::DependencyDown => 503,
            ErrorClass::BadModelOutput => 502,
            ErrorClass::BadInput => 422,
        }
    }
}

/// A failed chat-completion call. Messages never contain the API key.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ChatError {
    /// A required setting is empty; `setting` is its config path, e.g. `vlm.base_url`.
    #[error("{setting} is not configured")]
    NotConfigured { setting: String },
    /// A setting is present but unusable (e.g. a base URL that does not parse).
    #[error("{setting} is invalid: {detail}")]
    InvalidConfig { setting: String, detail: String },
    /// No complete answer within `timeout_ms`.
    #[error("model server did not answer within {timeout_ms} ms")]
    Timeout { timeout_ms: u64 },
    /// The server answered with a non-success status; `body` is the start of its answer.
    #[error("model server answered HTTP {status}: {body}")]
    Status { status: u16, body: String },
    /// Every attempt failed with a retryable error; `last` is the final one.
    #[error("model server failed {attempts} attempts; last error: {last}")]
    RetriesExhausted { attempts: u32, last: Box<ChatError> },
    /// The server answered 200 but the answer is not a usable completion.
    #[error("malformed model output: {detail}")]
    Malformed { detail: String },
    /// Connecting, sending or receiving failed below HTTP.
    #[error("cannot reach model server: {detail}")]
    Transport { detail: String },
}

impl ChatError {
    /// Whether another attempt may succeed: 429, 5xx, timeouts and transport failures.
    /// Other 4xx mean the request itself is refused, so repeating it only costs money.
    pub fn is_retryable(&self) -> bool {
        match self {
            ChatError::Timeout { .. } | ChatError::Transport { .. } => true,
            ChatError::Status { status, .. } => *status == 429 || (500..=599).contains(status),
            _ => false,
        }
    }

    /// The error that ended the call: the last attempt's error for `RetriesExhausted`.
    pub fn root(&self) -> &ChatError {
        match self {
            ChatError::RetriesExhausted { last, .. } => last.root(),
            other => other,
        }
    }

    /// Whether this is a dependency-down condition (503) rather than bad model output.
    pub fn is_dependency_down(&self) -> bool {
        self.class() == ErrorClass::DependencyDown
    }

    /// How the service should report this error. A non-retryable 4xx from the model
    /// server (bad key, image refused, unknown model) is a bad gateway, not an outage.
    pub fn class(&self) -> ErrorClass {
        match self {
            ChatError::RetriesExhausted { last, .. } => last.class(),
            ChatError::Malformed { .. } => ErrorClass::BadModelOutput,
            ChatError::Status { .. } if !self.is_retryable() => ErrorClass::BadModelOutput,
            _ => ErrorClass::DependencyDown,
        }
    }
}

/// At most `max_chars` characters of `text`, cut on a character boundary, marked when cut.
pub(crate) fn excerpt(text: &str, max_chars: usize) -> String {
    let text = text.trim();
    match text.char_indices().nth(max_chars) {
        Some((cut, _)) => format!("{}…", &text[..cut]),
        None => text.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_follow_the_remedy() {
        let down = ChatError::RetriesExhausted {
            attempts: 4,
            last: Box::new(ChatError::Status {
                status: 503,
                body: String::new(),
            }),
        };
        assert!(down.is_dependency_down());
        assert_eq!(down.class().http_status(), 503);
        assert!(ChatError::Timeout { timeout_ms: 1 }.is_dependency_down());
        let refused = ChatError::Status {
            status: 400,
            body: "bad image".into(),
        };
        assert!(!refused.is_retryable());
        assert_eq!(refused.class(), ErrorClass::BadModelOutput);
        let malformed = ChatError::Malformed {
            detail: "empty".into(),
        };
        assert_eq!(malformed.class().http_status(), 502);
        assert!(
            ChatError::NotConfigured {
                setting: "vlm.base_url".into()
            }
            .is_dependency_down()
        );
    }

    #[test]
    fn retryable_statuses() {
        let status = |status| ChatError::Status {
            status,
            body: String::new(),
        };
        assert!(status(429).is_retryable());
        assert!(status(500).is_retryable());
        assert!(status(599).is_retryable());
        assert!(!status(404).is_retryable());
        assert!(!status(401).is_retryable());
    }

    #[test]
    fn excerpts_cut_on_char_boundaries() {
        assert_eq!(excerpt("  short  ", 10), "short");
        assert_eq!(excerpt("ééééé", 2), "éé…");
    }
}
