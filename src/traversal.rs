//! The traversal JSONL format: one place per line, as in Street360Loc and the service's
//! imports: `{"place", "traversal", "location": {"lat", "lon"}, "frames": [...]}`.

use thiserror::Error;

use crate::geo::Location;
use crate::place::{FrameInput, PlaceError, frames_from_json};

/// One place of a traversal, frames not yet parsed.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaceRecord {
    pub key: String,
    pub traversal: Option<String>,
    pub location: Location,
    pub frames: Vec<FrameInput>,
}

#[derive(Debug, Error)]
pub enum TraversalError {
    #[error("line {line}: not JSON: {detail}")]
    Json { line: usize, detail: String },
    #[error("line {line}: {detail}")]
    Field { line: usize, detail: String },
    #[error("line {line}: {source}")]
    Frame { line: usize, source: PlaceError },
    #[error("cannot read {path}: {detail}")]
    Io { path: String, detail: String },
}

/// Parse one JSONL line (`line` is 1-based, for messages).
pub fn parse_line(line: usize, text: &str) -> Result<PlaceRecord, TraversalError> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| TraversalError::Json {
            line,
            detail: e.to_string(),
        })?;
    let field = |detail: &str| TraversalError::Field {
        line,
        detail: detail.to_string(),
    };
    let key = match value.get("place").or_else(|| value.get("key")) {
        Some(serde_json::Value::String(s)) if !s.trim().is_empty() => s.clone(),
        Some(serde_json::Value::Number(n)) => n.to_string(),
        _ => {
            return Err(field(
                "\"place\" must be a non-empty string naming the place",
            ));
        }
    };
    let traversal = match value.get("traversal") {
        None | Some(serde_json::Value::Null) => None,
        Some(serde_json::Value::String(s)) => Some(s.clone()),
        Some(_) => return Err(field("\"traversal\" must be a string")),
    };
    let location: Location = value
        .get("location")
        .cloned()
        .ok_or_else(|| field("\"location\" {\"lat\", \"lon\"} is required"))
        .and_then(|v| {
            serde_json::from_value(v)
                .map_err(|e| field(&format!("\"location\" must be {{\"lat\", \"lon\"}}: {e}")))
        })?;
    if !location.is_valid() {
        return Err(field(
            "\"location\" is outside lat [-90, 90] / lon [-180, 180]",
        ));
    }
    let frames =
        frames_from_json(value).map_err(|source| TraversalError::Frame { line, source })?;
    Ok(PlaceRecord {
        key,
        traversal,
        location,
        frames,
    })
}

/// Read a whole traversal file; the first bad line is an error (imports record and skip).
pub fn read_file(path: &std::path::Path) -> Result<Vec<PlaceRecord>, TraversalError> {
    let text = std::fs::read_to_string(path).map_err(|e| TraversalError::Io {
        path: path.display().to_string(),
        detail: e.to_string(),
    })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| parse_line(i + 1, l))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_a_street360loc_style_line() {
        let r = parse_line(
            1,
            r#"{"place": "p-1", "traversal": "t", "location": {"lat": 40.7, "lon": -74.0},
                "frames": [{"description": "A tree."}, {"description": "A sign."}]}"#,
        )
        .expect("valid line");
        assert_eq!(r.key, "p-1");
        assert_eq!(r.traversal.as_deref(), Some("t"));
        assert_eq!(
            r.location,
            Location {
                lat: 40.7,
                lon: -74.0
            }
        );
        assert_eq!(r.frames.len(), 2);
    }

    #[test]
    fn names_what_is_wrong() {
        let e = parse_line(3, r#"{"place": "p", "frames": []}"#).unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 3: \"location\" {\"lat\", \"lon\"} is required"
        );
        let e = parse_line(
            4,
            r#"{"place": "p", "location": {"lat": 91, "lon": 0}, "frames": []}"#,
        )
        .unwrap_err();
        assert!(e.to_string().contains("outside"));
        let e = parse_line(5, "{oops").unwrap_err();
        assert!(e.to_string().starts_with("line 5: not JSON"));
        let e = parse_line(
            6,
            r#"{"place": "p", "location": {"lat": 1, "lon": 2}, "frames": [{"description": 1}]}"#,
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 6: frame 0: \"description\" must be a string"
        );
    }
}
