//! `store.url`: a PostgreSQL connection URL, whose password must never reach a log line, an
//! error message or a `Debug` dump of the configuration.

use std::fmt;

use serde::{Deserialize, Serialize};

/// A database URL as configured (`postgres://user:password@host:port/db?…`). It serialises
/// as written, so that configuration layers merge it; `Debug` and `Display` show it with
/// the password replaced by `***`.
#[derive(Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct DatabaseUrl(String);

impl DatabaseUrl {
    pub fn new(url: impl Into<String>) -> Self {
        Self(url.into())
    }

    /// The URL with its password, for the driver only.
    pub fn expose(&self) -> &str {
        &self.0
    }

    /// Whether it names PostgreSQL (the one backend a URL selects).
    pub fn is_postgres(&self) -> bool {
        self.0.starts_with("postgres://") || self.0.starts_with("postgresql://")
    }

    /// The URL with the password (and any `password=` parameter) replaced by `***`.
    pub fn redacted(&self) -> String {
        let url = &self.0;
        let mut out = match url.find("://") {
            Some(scheme_end) => {
                let rest = &url[scheme_end + 3..];
                // The authority ends at the first '/', '?' or '#'; the userinfo at its last '@'.
                let authority_end = rest.find(['/', '?', '#']).unwrap_or(rest.len());
                let authority = &rest[..authority_end];
                match authority.rfind('@') {
                    Some(at) => {
                        let userinfo = &authority[..at];
                        let user = match userinfo.find(':') {
                            Some(colon) => format!("{}:***", &userinfo[..colon]),
                            None => userinfo.to_owned(),
                        };
                        format!("{}{user}{}", &url[..scheme_end + 3], &rest[at..])
                    }
                    None => url.clone(),
                }
            }
            None => url.clone(),
        };
        // libpq also takes the password as a query parameter.
        if let Some(q) = out.find('?') {
            let (head, query) = out.split_at(q + 1);
            let query: Vec<String> = query
                .split('&')
                .map(|kv| match kv.split_once('=') {
                    Some((k, _)) if k.eq_ignore_ascii_case("password") => format!("{k}=***"),
                    _ => kv.to_owned(),
                })
                .collect();
            out = format!("{head}{}", query.join("&"));
        }
        out
    }
}

impl fmt::Debug for DatabaseUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "DatabaseUrl({:?})", self.redacted())
    }
}

impl fmt::Display for DatabaseUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.redacted())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_password_never_shows() {
        let url = DatabaseUrl::new("postgres://t2g:s3cr%40t@db.example:5432/t2g?sslmode=disable");
        assert_eq!(
            url.redacted(),
            "postgres://t2g:***@db.example:5432/t2g?sslmode=disable"
        );
        for shown in [format!("{url}"), format!("{url:?}")] {
            assert!(!shown.contains("s3cr"), "{shown}");
            assert!(shown.contains("db.example:5432/t2g"), "{shown}");
        }
        let query = DatabaseUrl::new("postgresql://t2g@h/db?password=hunter2&application_name=x");
        assert_eq!(
            query.redacted(),
            "postgresql://t2g@h/db?password=***&application_name=x"
        );
        // No password: shown as is; an '@' in the path is not userinfo.
        let plain = DatabaseUrl::new("postgres://h:5432/db@x");
        assert_eq!(plain.redacted(), "postgres://h:5432/db@x");
        assert!(plain.is_postgres() && !DatabaseUrl::new("mysql://h/db").is_postgres());
        // The configuration keeps the real URL.
        assert_eq!(
            serde_json::to_string(&url).expect("json"),
            "\"postgres://t2g:s3cr%40t@db.example:5432/t2g?sslmode=disable\""
        );
        assert_eq!(
            url.expose(),
            "postgres://t2g:s3cr%40t@db.example:5432/t2g?sslmode=disable"
        );
    }
}
