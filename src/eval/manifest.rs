//! The manifest of a `t2g eval` run: what was measured, on which files and models, by which
//! build, so that anyone can tell whether two runs are comparable and rerun one.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// One input file, by content.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileDigest {
    pub path: String,
    pub sha256: String,
    pub bytes: u64,
}

impl FileDigest {
    /// The digest of the file at `path` (`None` when it cannot be read).
    pub fn of(path: &Path) -> Option<Self> {
        let bytes = std::fs::read(path).ok()?;
        Some(Self {
            path: path.display().to_string(),
            sha256: hex(&Sha256::digest(&bytes)),
            bytes: bytes.len() as u64,
        })
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// How Recall@K is counted.
    pub recall_definition: String,
    pub radius_m: f64,
    pub ks: Vec<usize>,
    pub queries: usize,
    /// Queries without any database place within the radius: left out of the denominator.
    pub queries_without_positive: usize,
    /// Role ("database", "queries", "gat_weights", "ranker", "encoder_model", ...) → file.
    pub files: BTreeMap<String, FileDigest>,
    /// sha256 of the effective configuration as JSON (file, environment and defaults merged).
    pub config_sha256: String,
    /// The commit the binary was built from ("-dirty" if tracked files had changed).
    pub git_commit: String,
    /// "release" or "debug".
    pub profile: String,
    /// Seeds of what was trained: the GAT's (from its checkpoint), the re-ranker's
    /// (deterministic, none); the evaluation itself draws nothing at random.
    pub seeds: BTreeMap<String, serde_json::Value>,
}

pub const RECALL_DEFINITION: &str = "a query is recognised at K when a database place within \
    radius_m of it (haversine on WGS84, inclusive) is among its first K results; Recall@K is \
    the share of recognised queries, in percent, over the queries that have at least one such \
    place (the others are excluded from the denominator and counted in \
    queries_without_positive)";

impl Manifest {
    /// `files`: role and path; unreadable files are left out.
    pub fn new(
        radius_m: f64,
        ks: &[usize],
        queries: usize,
        queries_without_positive: usize,
        files: &[(&str, &Path)],
        config: &impl Serialize,
        seeds: BTreeMap<String, serde_json::Value>,
    ) -> Self {
        let config_json = serde_json::to_string(config).unwrap_or_default();
        Self {
            recall_definition: RECALL_DEFINITION.into(),
            radius_m,
            ks: ks.to_vec(),
            queries,
            queries_without_positive,
            files: files
                .iter()
                .filter_map(|(role, path)| Some(((*role).to_owned(), FileDigest::of(path)?)))
                .collect(),
            config_sha256: hex(&Sha256::digest(config_json.as_bytes())),
            git_commit: env!("T2G_GIT_COMMIT").to_owned(),
            profile: if cfg!(debug_assertions) {
                "debug".into()
            } else {
                "release".into()
            },
            seeds,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digests_files_and_config() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.jsonl");
        std::fs::write(&path, "abc").unwrap();
        let m = Manifest::new(
            25.0,
            &[1, 5],
            10,
            1,
            &[("database", &path), ("missing", &dir.path().join("none"))],
            &serde_json::json!({"a": 1}),
            BTreeMap::new(),
        );
        let d = &m.files["database"];
        // sha256("abc")
        assert_eq!(
            d.sha256,
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(d.bytes, 3);
        assert!(!m.files.contains_key("missing"));
        assert_eq!(m.config_sha256.len(), 64);
        assert!(!m.git_commit.is_empty());
        assert!(m.recall_definition.contains("inclusive"));
    }
}
