//! JSON documents for TEXT columns, serialised once where they are made.

use serde::Serialize;
use serde_json::Value;

/// A JSON document as a TEXT column holds it. Made straight from the value it describes
/// ([`JsonText::of`]): the match writer used to build a `serde_json::Value` tree of every
/// match and print it again, a visible part of a query's CPU.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JsonText(String);

impl JsonText {
    /// `value` serialised; `null` if it cannot be (a map with non-string keys, a failing
    /// `Serialize` impl), as `serde_json::to_value(..).unwrap_or_default()` gave before.
    pub fn of<T: Serialize + ?Sized>(value: &T) -> Self {
        Self(serde_json::to_string(value).unwrap_or_else(|_| "null".to_owned()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl From<Value> for JsonText {
    fn from(value: Value) -> Self {
        Self(value.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn text_of_a_value_and_of_a_struct_agree() {
        #[derive(Serialize)]
        struct Seed {
            score: f64,
            key: &'static str,
        }
        let seed = Seed {
            score: 0.25,
            key: "k\"1",
        };
        let from_struct = JsonText::of(&seed);
        let from_value = JsonText::from(json!({"score": 0.25, "key": "k\"1"}));
        assert_eq!(
            serde_json::from_str::<Value>(from_struct.as_str()).unwrap(),
            serde_json::from_str::<Value>(from_value.as_str()).unwrap()
        );
        let mut bad = std::collections::HashMap::new();
        bad.insert(vec![1u8], 1);
        assert_eq!(JsonText::of(&bad).as_str(), "null");
    }
}
