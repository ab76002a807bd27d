//! Experiment configs as TOML: one overlay mechanism for every experiment (a file overrides
//! the experiment's defaults key by key, nested tables included), the resolved config a run
//! writes, and the shipped default config files.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::error::{ExperimentError, Result};

/// The default config of `train-radar` on the synthetic world.
pub const RADARLOC_SYNTHETIC: &str = "configs/radarloc-synthetic.toml";
/// The default config of `train-radar --model vgg16-netvlad` on the synthetic world.
pub const VGG_SYNTHETIC: &str = "configs/vgg16-netvlad-synthetic.toml";
/// The default config of `train-lidar` on the synthetic world.
pub const MINKLOC_SYNTHETIC: &str = "configs/minkloc-synthetic.toml";
/// The default config of `compare-radar-lidar` on the synthetic world.
pub const COMPARE_SYNTHETIC: &str = "configs/compare-synthetic.toml";
/// The paper's settings of `compare-radar-lidar`.
pub const COMPARE_PAPER: &str = "configs/compare.toml";

/// Deep-merges `over` into `base` (tables key by key, other values replaced). A table that
/// changes the `kind` tag and brings keys the base table lacks is another variant of an
/// internally tagged enum (the quantiser: `kind = "cartesian"` with `step_m`), whose fields
/// differ, so it replaces the base table whole; a `kind` change alone (the loss, a struct
/// whose other fields apply to every kind) still merges key by key.
pub fn merge_toml(base: &mut toml::Value, over: toml::Value) {
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o))
            if o.get("kind").is_some_and(|k| b.get("kind") != Some(k))
                && o.keys().any(|key| !b.contains_key(key)) =>
        {
            *b = o;
        }
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(existing) => merge_toml(existing, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, o) => *b = o,
    }
}

/// Parses `text` as overrides of `defaults` (key by key, nested tables included), so that a
/// partial section keeps the defaults' values, not its type's own `Default`. `path` names
/// the source in errors.
pub fn overlay_toml<T>(defaults: &T, text: &str, path: &Path) -> Result<T>
where
    T: Serialize + DeserializeOwned,
{
    let config_err = |message: String| ExperimentError::Config {
        path: path.to_path_buf(),
        message,
    };
    let mut base = toml::Value::try_from(defaults).map_err(|e| config_err(e.to_string()))?;
    let over: toml::Table = toml::from_str(text).map_err(|e| config_err(e.to_string()))?;
    merge_toml(&mut base, toml::Value::Table(over));
    base.try_into()
        .map_err(|e: toml::de::Error| config_err(e.to_string()))
}

/// An experiment config: its defaults (the paper's values) and the overlay of files on them.
pub trait ExperimentConfig: Serialize + DeserializeOwned + Default {
    /// Reads `path` as overrides of [`Default::default`].
    fn from_toml(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| ExperimentError::io(path, e))?;
        overlay_toml(&Self::default(), &text, path)
    }
}

/// Reads `path` as overrides of `T`'s defaults, or returns the defaults when `path` is
/// `None`.
pub fn load_toml_or_default<T: ExperimentConfig>(path: Option<&Path>) -> Result<T> {
    match path {
        Some(p) => T::from_toml(p),
        None => Ok(T::default()),
    }
}

/// Writes `value` as TOML to `path` (the resolved config of a run).
pub fn write_toml<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = toml::to_string_pretty(value).map_err(|e| ExperimentError::Config {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    crate::run_dir::write_atomic(path, text.as_bytes())
}

/// Which config file a command starts from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ConfigSource {
    /// A resumed run's own `config.toml`.
    Run(PathBuf),
    /// A file given with `--config`.
    File(PathBuf),
    /// The shipped synthetic default (relative to the repository root).
    Shipped(&'static str),
    /// The paper's defaults (real data without `--config`).
    Paper,
}

impl ConfigSource {
    /// The usual choice: a resumed run's config, else `--config`, else the synthetic default
    /// when no data root is given, else the paper's values.
    pub fn choose(
        resume: Option<&Path>,
        config: Option<&Path>,
        has_data_root: bool,
        shipped: &'static str,
    ) -> Self {
        match (resume, config) {
            (Some(dir), _) => ConfigSource::Run(dir.join(crate::run_dir::CONFIG_FILE)),
            (None, Some(c)) => ConfigSource::File(c.to_path_buf()),
            (None, None) if !has_data_root => ConfigSource::Shipped(shipped),
            (None, None) => ConfigSource::Paper,
        }
    }

    /// Loads it (shipped files relative to `repo_root`).
    pub fn load<T: ExperimentConfig>(&self, repo_root: &Path) -> Result<T> {
        match self {
            ConfigSource::Run(p) | ConfigSource::File(p) => T::from_toml(p),
            ConfigSource::Shipped(rel) => T::from_toml(&repo_root.join(rel)),
            ConfigSource::Paper => Ok(T::default()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Inner {
        a: u32,
        b: u32,
    }
    impl Default for Inner {
        fn default() -> Self {
            Self { a: 1, b: 2 }
        }
    }
    #[derive(Debug, PartialEq, Default, Serialize, serde::Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Outer {
        inner: Inner,
        name: String,
    }
    impl ExperimentConfig for Outer {}

    #[test]
    fn a_partial_section_keeps_the_defaults_it_does_not_name() {
        let defaults = Outer {
            inner: Inner { a: 10, b: 20 },
            name: "x".into(),
        };
        let o: Outer = overlay_toml(&defaults, "[inner]\nb = 5\n", Path::new("t.toml")).unwrap();
        // `a` keeps the experiment's default (10), not `Inner::default()` (1).
        assert_eq!(o.inner, Inner { a: 10, b: 5 });
        assert_eq!(o.name, "x");
    }

    #[test]
    fn unknown_keys_and_bad_files_name_the_file() {
        let e = overlay_toml(&Outer::default(), "[inner]\nc = 1\n", Path::new("bad.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad.toml") && e.contains('c'), "{e}");
        let e = Outer::from_toml(Path::new("/nowhere/missing.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing.toml"), "{e}");
    }

    #[test]
    fn config_sources_are_chosen_in_order() {
        let run = Path::new("runs/a");
        let file = Path::new("c.toml");
        assert_eq!(
            ConfigSource::choose(Some(run), Some(file), true, RADARLOC_SYNTHETIC),
            ConfigSource::Run(run.join("config.toml"))
        );
        assert_eq!(
            ConfigSource::choose(None, Some(file), false, RADARLOC_SYNTHETIC),
            ConfigSource::File(file.into())
        );
        assert_eq!(
            ConfigSource::choose(None, None, false, RADARLOC_SYNTHETIC),
            ConfigSource::Shipped(RADARLOC_SYNTHETIC)
        );
        assert_eq!(
            ConfigSource::choose(None, None, true, RADARLOC_SYNTHETIC),
            ConfigSource::Paper
        );
    }
}
