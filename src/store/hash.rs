//! Content hashes of places: what makes a re-import of the same data a no-op.

use serde_json::{Map, Value};
use sha2::{Digest, Sha256};

/// SHA-256 (hex) of the canonical JSON text of `value`.
pub(super) fn content_hash(value: &Value) -> String {
    let digest = Sha256::digest(canonical(value).to_string().as_bytes());
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// A copy of `value` whose objects have their keys in sorted order at every depth. With
/// serde_json's default map this is already so, but the `preserve_order` feature (which any
/// crate in the build may switch on) would make the text, and so the hash, depend on the
/// order in which a client happened to write the keys.
fn canonical(value: &Value) -> Value {
    match value {
        Value::Object(map) => {
            let mut keys: Vec<&String> = map.keys().collect();
            keys.sort();
            let mut out = Map::new();
            for key in keys {
                if let Some(v) = map.get(key) {
                    out.insert(key.clone(), canonical(v));
                }
            }
            Value::Object(out)
        }
        Value::Array(items) => Value::Array(items.iter().map(canonical).collect()),
        other => other.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn key_order_does_not_matter() {
        let a: Value =
            serde_json::from_str(r#"{"b": 1, "a": {"y": [1, {"q": 2, "p": 3}], "x": null}}"#)
                .unwrap();
        let b: Value =
            serde_json::from_str(r#"{"a": {"x": null, "y": [1, {"p": 3, "q": 2}]}, "b": 1}"#)
                .unwrap();
        assert_eq!(content_hash(&a), content_hash(&b));
    }

    #[test]
    fn array_order_matters() {
        assert_ne!(content_hash(&json!([1, 2])), content_hash(&json!([2, 1])));
    }

    #[test]
    fn is_hex_sha256() {
        let h = content_hash(&json!({}));
        assert_eq!(h.len(), 64);
        // sha256("{}")
        assert_eq!(
            h,
            "44136fa355b3678a1146ad16f7e8649e94fb4fc21fe77e8310c060f61caaff8a"
        );
    }
}
