//! Loading experiment configs: a TOML file overrides the paper defaults partially.

use std::path::Path;

use serde::de::DeserializeOwned;

use crate::error::{ExperimentError, Result};

/// Reads `path` as TOML into `T` (whose `#[serde(default)]` fills what the file omits), or
/// returns `T::default()` when `path` is `None`.
pub fn load_toml_or_default<T: DeserializeOwned + Default>(path: Option<&Path>) -> Result<T> {
    let Some(path) = path else {
        return Ok(T::default());
    };
    let text = std::fs::read_to_string(path).map_err(|e| ExperimentError::io(path, e))?;
    toml::from_str(&text).map_err(|e| ExperimentError::Config {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Writes `value` as TOML to `path` (the resolved config of a run).
pub fn write_toml<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = toml::to_string_pretty(value).map_err(|e| ExperimentError::Config {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    std::fs::write(path, text).map_err(|e| ExperimentError::io(path, e))
}
