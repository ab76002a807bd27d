//! Versioned JSON files: `{"kind": .., "version": .., "params": .., ...payload}`.

use std::io::Write;
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::error::{DatasetError, Result};

/// Writes `value` as pretty JSON, atomically (temporary file in the same folder, then
/// rename), creating the parent folder.
pub(crate) fn save_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(dir) = parent {
        std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))?;
    }
    let mut tmp_name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    tmp_name.push(format!(".tmp-{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let bytes = serde_json::to_vec_pretty(value).map_err(|e| DatasetError::Json {
        path: path.to_path_buf(),
        source: e,
    })?;
    let mut file = std::fs::File::create(&tmp).map_err(|e| DatasetError::io(&tmp, e))?;
    file.write_all(&bytes)
        .map_err(|e| DatasetError::io(&tmp, e))?;
    file.sync_all().map_err(|e| DatasetError::io(&tmp, e))?;
    drop(file);
    std::fs::rename(&tmp, path).map_err(|e| DatasetError::io(path, e))
}

/// Reads a versioned file: checks `kind` and `version` before decoding the rest, so a
/// file of another version is reported as such rather than as a parse error.
pub(crate) fn load_json<T: DeserializeOwned>(
    path: &Path,
    kind: &'static str,
    version: u32,
) -> Result<T> {
    let text = crate::text::read_text(path, kind)?;
    let json_err = |e| DatasetError::Json {
        path: path.to_path_buf(),
        source: e,
    };
    let value: serde_json::Value = serde_json::from_str(&text).map_err(json_err)?;
    let found_kind = value
        .get("kind")
        .and_then(|k| k.as_str())
        .unwrap_or("<none>");
    if found_kind != kind {
        return Err(DatasetError::WrongFileKind {
            path: path.to_path_buf(),
            expected: kind,
            found: found_kind.to_string(),
        });
    }
    match value.get("version") {
        Some(v) if v.as_u64() == Some(u64::from(version)) => {}
        other => {
            return Err(DatasetError::VersionMismatch {
                path: path.to_path_buf(),
                expected: version,
                found: other.map_or_else(|| "<none>".to_string(), |v| v.to_string()),
            })
        }
    }
    serde_json::from_value(value).map_err(json_err)
}

/// Compares two radii allowing for JSON round-off.
pub(crate) fn same_param(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0)
}
