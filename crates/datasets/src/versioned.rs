//! Versioned JSON files: `{"kind": .., "version": .., "data_root": .., "params": .., ...}`.
//!
//! The files list readings, whose paths are stored **relative to a data root**;
//! `data_root` is the way from the file's folder to that root (`"../../.."` for a file in
//! `<root>/prepared/<dataset>/<sensor>/`). Loading resolves every path against the root the
//! file is loaded from, so a moved or copied root reads its own files from any working
//! directory.

use std::io::Write;
use std::path::{Component, Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::error::{DatasetError, Result};
use crate::reading::Reading;

/// A derived file's payload whose readings carry paths.
pub(crate) trait WithReadings {
    /// Every reading of the payload.
    fn readings_mut(&mut self) -> Vec<&mut Reading>;
}

/// Writes `value` as pretty JSON with its readings' paths relative to `data_root`,
/// atomically and durably (temporary file in the same folder, fsync, rename, fsync of the
/// folder), creating the parent folder. A file already holding exactly these bytes is left
/// untouched. Returns whether the file was written.
pub(crate) fn save_json<T: Serialize + Clone + WithReadings>(
    path: &Path,
    value: &T,
    data_root: &Path,
) -> Result<bool> {
    let file_dir = parent_dir(path);
    let up = levels_below(&file_dir, data_root).ok_or_else(|| DatasetError::BadStoredPath {
        path: path.to_path_buf(),
        reason: format!(
            "the file must lie inside the data root {} its paths are relative to",
            data_root.display()
        ),
    })?;
    let mut stored = value.clone();
    for r in stored.readings_mut() {
        r.path = relative_to(&r.path, data_root)?;
        r.sequence_dir = relative_to(&r.sequence_dir, data_root)?;
    }
    let json_err = |e| DatasetError::Json {
        path: path.to_path_buf(),
        source: e,
    };
    let mut object = serde_json::to_value(&stored).map_err(json_err)?;
    if let Some(map) = object.as_object_mut() {
        map.insert("data_root".into(), up_path(up).into());
    }
    let mut bytes = serde_json::to_vec_pretty(&object).map_err(json_err)?;
    bytes.push(b'\n');
    if std::fs::read(path).is_ok_and(|old| old == bytes) {
        return Ok(false);
    }
    write_durably(path, &bytes)?;
    Ok(true)
}

/// The deepest folder holding both `path`'s folder and every reading of `value`: the data
/// root of a file written without one (for a file under `<root>/prepared/`, `<root>`).
pub(crate) fn common_root<T: Clone + WithReadings>(path: &Path, value: &T) -> Result<PathBuf> {
    let absolute = |p: &Path| std::path::absolute(p).map_err(|e| DatasetError::io(p, e));
    let mut root = absolute(&parent_dir(path))?;
    let mut copy = value.clone();
    for r in copy.readings_mut() {
        for p in [&r.path, &r.sequence_dir] {
            let p = absolute(p)?;
            while !p.starts_with(&root) {
                if !root.pop() {
                    return Err(DatasetError::BadStoredPath {
                        path: p.clone(),
                        reason: format!("shares no folder with {}", path.display()),
                    });
                }
            }
        }
    }
    Ok(root)
}

/// Writes `bytes` through a temporary file beside `path`, fsyncs it, renames it over
/// `path` and fsyncs the folder, creating the folder first.
pub(crate) fn write_durably(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = parent_dir(path);
    std::fs::create_dir_all(&dir).map_err(|e| DatasetError::io(&dir, e))?;
    let mut tmp_name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    tmp_name.push(format!(".tmp-{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let mut file = std::fs::File::create(&tmp).map_err(|e| DatasetError::io(&tmp, e))?;
    file.write_all(bytes)
        .map_err(|e| DatasetError::io(&tmp, e))?;
    file.sync_all().map_err(|e| DatasetError::io(&tmp, e))?;
    drop(file);
    std::fs::rename(&tmp, path).map_err(|e| DatasetError::io(path, e))?;
    // The rename itself is durable once the folder is flushed (where it opens as a file).
    #[cfg(unix)]
    std::fs::File::open(&dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| DatasetError::io(&dir, e))?;
    Ok(())
}

/// Reads a versioned file: checks `kind` and `version` before decoding the rest, so a
/// file of another version is reported as such rather than as a parse error; resolves the
/// readings' paths against the file's data root.
pub(crate) fn load_json<T: DeserializeOwned + WithReadings>(
    path: &Path,
    kind: &'static str,
    version: u32,
) -> Result<T> {
    let text = crate::text::read_text(path, kind)?;
    parse_json(&text, path, kind, version)
}

/// [`load_json`] on the file's text held in memory; `path` locates the data root.
pub(crate) fn parse_json<T: DeserializeOwned + WithReadings>(
    text: &str,
    path: &Path,
    kind: &'static str,
    version: u32,
) -> Result<T> {
    let json_err = |e| DatasetError::Json {
        path: path.to_path_buf(),
        source: e,
    };
    let mut value: serde_json::Value = serde_json::from_str(text).map_err(json_err)?;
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
    let bad = |reason: String| DatasetError::BadStoredPath {
        path: path.to_path_buf(),
        reason,
    };
    let up = match value.as_object_mut().and_then(|m| m.remove("data_root")) {
        Some(serde_json::Value::String(s)) => parse_up_path(&s)
            .ok_or_else(|| bad(format!("data_root {s:?} is not a path of `..` steps")))?,
        _ => return Err(bad("no data_root string".into())),
    };
    let mut out: T = serde_json::from_value(value).map_err(json_err)?;
    let root = ancestor(&parent_dir(path), up);
    for r in out.readings_mut() {
        for p in [&mut r.path, &mut r.sequence_dir] {
            if !is_plain_relative(p) {
                return Err(bad(format!(
                    "reading path {} is not relative to the data root",
                    p.display()
                )));
            }
            *p = root.join(&*p);
        }
    }
    Ok(out)
}

/// Compares two radii allowing for JSON round-off.
pub(crate) fn same_param(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0)
}

fn parent_dir(path: &Path) -> PathBuf {
    path.parent().map(Path::to_path_buf).unwrap_or_default()
}

/// `p` relative to `root`, which must contain it.
fn relative_to(p: &Path, root: &Path) -> Result<PathBuf> {
    let outside = || DatasetError::BadStoredPath {
        path: p.to_path_buf(),
        reason: format!("does not lie inside the data root {}", root.display()),
    };
    let rel = match p.strip_prefix(root) {
        Ok(rel) => rel.to_path_buf(),
        Err(_) => {
            let abs = |q: &Path| std::path::absolute(q).map_err(|e| DatasetError::io(q, e));
            abs(p)?
                .strip_prefix(abs(root)?)
                .map_err(|_| outside())?
                .to_path_buf()
        }
    };
    if is_plain_relative(&rel) {
        Ok(rel)
    } else {
        Err(outside())
    }
}

/// Only plain folder / file names (and `.`): no root, prefix or `..`.
fn is_plain_relative(p: &Path) -> bool {
    p.components()
        .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

/// How many folders `dir` lies below `root` (`None` when it is not inside it).
fn levels_below(dir: &Path, root: &Path) -> Option<usize> {
    let rel = relative_to(dir, root).ok()?;
    Some(
        rel.components()
            .filter(|c| matches!(c, Component::Normal(_)))
            .count(),
    )
}

fn up_path(levels: usize) -> String {
    if levels == 0 {
        ".".into()
    } else {
        vec![".."; levels].join("/")
    }
}

fn parse_up_path(s: &str) -> Option<usize> {
    let mut n = 0;
    for c in Path::new(s).components() {
        match c {
            Component::ParentDir => n += 1,
            Component::CurDir => {}
            _ => return None,
        }
    }
    Some(n)
}

/// `dir` with `levels` trailing folders removed, lexically where they are plain names, or
/// `dir/../..` otherwise.
fn ancestor(dir: &Path, levels: usize) -> PathBuf {
    let trailing_plain = dir
        .components()
        .rev()
        .take(levels)
        .filter(|c| matches!(c, Component::Normal(_)))
        .count();
    if trailing_plain == levels {
        if let Some(a) = dir.ancestors().nth(levels) {
            return a.to_path_buf();
        }
    }
    (0..levels).fold(dir.to_path_buf(), |p, _| p.join(".."))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn up_paths_round_trip_and_resolve() {
        for n in 0..4 {
            assert_eq!(parse_up_path(&up_path(n)), Some(n));
        }
        assert_eq!(parse_up_path("/etc"), None);
        assert_eq!(parse_up_path("../data"), None);
        assert_eq!(
            ancestor(Path::new("/r/prepared/mulran/radar"), 3),
            PathBuf::from("/r")
        );
        assert_eq!(
            ancestor(Path::new("prepared/mulran/radar"), 3),
            PathBuf::new()
        );
        assert_eq!(ancestor(Path::new(""), 2), PathBuf::from("../.."));
        assert_eq!(ancestor(Path::new("a/.."), 1), PathBuf::from("a/../.."));
        assert_eq!(
            levels_below(Path::new("r/prepared/x"), Path::new("r")),
            Some(2)
        );
        assert_eq!(levels_below(Path::new("/elsewhere"), Path::new("/r")), None);
    }
}
