//! Configuration, layered: built-in defaults < `config/default.toml` (or `--config FILE`)
//! < environment `T2G_*` (nested keys joined by `__`, e.g. `T2G_GRAPH__MERGE_THRESHOLD=0.8`)
//! < command-line flags (merged by the caller with [`Config::merge_cli`]).

use std::path::{Path, PathBuf};

use figment::Figment;
use figment::providers::{Env, Format, Serialized, Toml};
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use crate::caption::ChatConfig;
use crate::graph::GraphError;
pub use crate::place::GraphConfig;
use crate::search::alpha::AlphaStrategy;
pub use crate::search::config::SearchConfig;
pub use crate::service::config::{
    AuthConfig, LimitsConfig, ModelsConfig, ParseConfig, RetentionConfig, ServerConfig, UiConfig,
};
pub use crate::store::StoreConfig;

/// The file read when no `--config` is given, relative to the working directory.
pub const DEFAULT_CONFIG_PATH: &str = "config/default.toml";

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("configuration file {0} does not exist")]
    Missing(PathBuf),
    #[error("invalid configuration: {0}")]
    Invalid(String),
    #[error(transparent)]
    Vocabulary(#[from] GraphError),
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub graph: GraphConfig,
    pub kernel: KernelConfig,
    pub search: SearchConfig,
    pub server: ServerConfig,
    pub limits: LimitsConfig,
    pub models: ModelsConfig,
    pub store: StoreConfig,
    pub auth: AuthConfig,
    pub parse: ParseConfig,
    pub retention: RetentionConfig,
    /// The VLM captioner for image frames (OpenAI-compatible; unset base_url = none).
    pub vlm: ChatConfig,
    /// The LLM scene-graph parser (used when parse.backend = "llm").
    pub llm: ChatConfig,
    /// The browser page at `/`.
    pub ui: UiConfig,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KernelConfig {
    /// Use node labels in shortest-path features (GraKeL `with_labels`).
    pub labelled: bool,
}

impl Default for KernelConfig {
    fn default() -> Self {
        Self { labelled: true }
    }
}

impl Config {
    /// Load defaults < file < environment. An explicit `path` must exist; without one,
    /// `config/default.toml` is read if present.
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        // Every setting lives in a section, so a configuration variable always has a `__`
        // (T2G_GRAPH__MERGE_THRESHOLD). Others (T2G_CONFIG, the file itself; T2G_LOG, the log
        // filter; a script's T2G_PORT) are not configuration and are left alone.
        Self::load_with_env(
            path,
            Env::prefixed("T2G_")
                .filter(|key| key.as_str().contains("__"))
                .split("__"),
        )
    }

    fn load_with_env(path: Option<&Path>, env: Env) -> Result<Self, ConfigError> {
        let mut figment = Figment::from(Serialized::defaults(Config::default()));
        match path {
            Some(p) if !p.exists() => return Err(ConfigError::Missing(p.to_path_buf())),
            Some(p) => figment = figment.merge(Toml::file(p)),
            None => {
                let default = Path::new(DEFAULT_CONFIG_PATH);
                if default.exists() {
                    figment = figment.merge(Toml::file(default));
                }
            }
        }
        let config: Config = figment
            .merge(env)
            .extract()
            .map_err(|e| ConfigError::Invalid(e.to_string()))?;
        config.check()?;
        Ok(config)
    }

    /// Overlay values given on the command line (highest precedence).
    pub fn merge_cli(self, overrides: impl Serialize) -> Result<Self, ConfigError> {
        let config: Config = Figment::from(Serialized::defaults(self))
            .merge(Serialized::defaults(overrides))
            .extract()
            .map_err(|e| ConfigError::Invalid(e.to_string()))?;
        config.check()?;
        Ok(config)
    }

    fn check(&self) -> Result<(), ConfigError> {
        let t = self.graph.merge_threshold;
        if !(0.0..=1.0).contains(&t) {
            return Err(ConfigError::Invalid(format!(
                "graph.merge_threshold must be within [0, 1], got {t}"
            )));
        }
        AlphaStrategy::from_config(&self.search.alpha.strategy, &self.search.alpha)
            .map_err(|e| ConfigError::Invalid(format!("search.alpha: {e}")))?;
        self.search.validate().map_err(ConfigError::Invalid)?;
        self.ui.tile_origin().map_err(ConfigError::Invalid)?;
        Ok(())
    }
}

#[cfg(test)]
// figment's own error type is large; it only appears in these tests.
#[allow(clippy::result_large_err)]
mod tests {
    use super::*;

    #[test]
    fn layers_file_then_environment() {
        figment::Jail::expect_with(|jail| {
            jail.create_file(
                "custom.toml",
                "[graph]\nmerge_threshold = 0.5\n[graph.limits]\nmax_nodes = 10\n",
            )?;
            jail.set_env("T2G_GRAPH__MERGE_THRESHOLD", "0.9");
            let config = Config::load(Some(Path::new("custom.toml"))).expect("config loads");
            assert_eq!(config.graph.merge_threshold, 0.9);
            assert_eq!(config.graph.limits.max_nodes, 10);
            assert_eq!(config.graph.limits.max_edges, 1024);
            Ok(())
        });
    }

    #[test]
    fn cli_overrides_win_and_bad_values_are_refused() {
        let config = Config::default()
            .merge_cli(serde_json::json!({"kernel": {"labelled": false}}))
            .expect("override applies");
        assert!(!config.kernel.labelled);
        let err = Config::default()
            .merge_cli(serde_json::json!({"graph": {"merge_threshold": 2.0}}))
            .unwrap_err();
        assert!(err.to_string().contains("merge_threshold"));
    }

    #[test]
    fn unknown_keys_and_missing_files_are_errors() {
        figment::Jail::expect_with(|jail| {
            jail.create_file("typo.toml", "[graph]\nmerge_treshold = 0.5\n")?;
            let err = Config::load(Some(Path::new("typo.toml"))).unwrap_err();
            assert!(err.to_string().contains("merge_treshold"));
            Ok(())
        });
        assert!(matches!(
            Config::load(Some(Path::new("/nonexistent/t2g.toml"))),
            Err(ConfigError::Missing(_))
        ));
    }

    #[test]
    fn environment_variables_outside_sections_are_not_configuration() {
        figment::Jail::expect_with(|jail| {
            jail.set_env("T2G_PORT", "9000");
            jail.set_env("T2G_LOG", "debug");
            jail.set_env("T2G_SERVER__ADDR", "0.0.0.0:9000");
            let config = Config::load(None).expect("stray T2G_ variables are ignored");
            assert_eq!(config.server.addr, "0.0.0.0:9000");
            jail.set_env("T2G_SERVER__PORT", "9000");
            let err = Config::load(None).unwrap_err();
            assert!(err.to_string().contains("port"), "{err}");
            Ok(())
        });
    }

    #[test]
    fn committed_default_config_matches_builtin_defaults() {
        let text = include_str!("../config/default.toml");
        let from_file: Config = toml::from_str(text).expect("config/default.toml parses");
        assert_eq!(from_file, Config::default());
    }
}
