//! The run folder shared by `train-radar`, `train-lidar` and `compare-radar-lidar`: file
//! names, creation and refusal, atomic writes, the per-epoch checkpoint sink and resumable
//! metrics.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use radarloc_metric::{
    BatchSource, BoxError, Checkpoint, CheckpointSink, Encoder, EpochRecord, TrainOutcome,
    TrainSet, TrainerConfig,
};

use crate::error::{ExperimentError, Result};

/// File names inside a run folder.
pub const CONFIG_FILE: &str = "config.toml";
/// Metrics, one JSON line per epoch.
pub const METRICS_FILE: &str = "metrics.jsonl";
/// Resumable checkpoint.
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
/// Weights only.
pub const WEIGHTS_FILE: &str = "weights.safetensors";

/// Writes the checkpoint (atomically), the weights and one metrics line per epoch.
struct RunSink {
    dir: PathBuf,
}

/// Writes `bytes` to `path` through a temporary file beside it (`<name>.tmp`, so files
/// differing only in extension never share one) and a rename, durably: the temporary file
/// is fsynced before the rename and the folder after it, so a power loss leaves either the
/// old file or the new one, never a lost or empty one.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let mut file = std::fs::File::create(&tmp).map_err(|e| ExperimentError::io(&tmp, e))?;
    file.write_all(bytes)
        .and_then(|()| file.sync_all())
        .map_err(|e| ExperimentError::io(&tmp, e))?;
    drop(file);
    std::fs::rename(&tmp, path).map_err(|e| ExperimentError::io(path, e))?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    #[cfg(unix)]
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| ExperimentError::io(dir, e))?;
    Ok(())
}

impl RunSink {
    fn save(&self, record: &EpochRecord, ck: &Checkpoint) -> Result<()> {
        write_atomic(&self.dir.join(CHECKPOINT_FILE), &ck.to_bytes()?)?;
        write_atomic(&self.dir.join(WEIGHTS_FILE), &ck.weights_safetensors()?)?;
        let path = self.dir.join(METRICS_FILE);
        let line = serde_json::to_string(record).map_err(|e| ExperimentError::Json {
            path: path.clone(),
            source: e,
        })?;
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| ExperimentError::io(&path, e))?;
        writeln!(f, "{line}").map_err(|e| ExperimentError::io(&path, e))
    }
}

impl CheckpointSink for RunSink {
    fn epoch_end(
        &mut self,
        record: &EpochRecord,
        ck: &Checkpoint,
    ) -> std::result::Result<(), BoxError> {
        self.save(record, ck).map_err(|e| Box::new(e) as BoxError)
    }
}

/// Trains `encoder` with the generic trainer, checkpointing every epoch into `run_dir`
/// (validation only when its set has at least 4 places), and returns the outcome and the
/// number of epochs the model now has. When `resume` already holds every epoch, nothing is
/// trained and the checkpoint's weights are restored into the encoder.
pub(crate) fn train_in_run<E, S>(
    encoder: &E,
    train: TrainSet<'_, S>,
    val: TrainSet<'_, S>,
    config: &TrainerConfig,
    run_dir: &Path,
    resume: Option<&Checkpoint>,
) -> Result<(TrainOutcome, usize)>
where
    E: Encoder,
    S: BatchSource<Batch = E::Batch>,
{
    let mut sink = RunSink {
        dir: run_dir.to_path_buf(),
    };
    let val = (val.tuples.len() >= 4).then_some(val);
    let outcome = radarloc_metric::train(encoder, train, val, config, &mut sink, resume)?;
    let epochs = outcome
        .checkpoint
        .as_ref()
        .map(|c| c.epochs_done)
        .or(resume.map(|c| c.epochs_done))
        .unwrap_or(0);
    if outcome.checkpoint.is_none() {
        if let Some(ck) = resume {
            radarloc_metric::restore_variables(&encoder.variables(), &ck.model)?;
        }
    }
    Ok((outcome, epochs))
}

/// The run folder of a request: the resumed one, else the one asked for, else
/// `runs/<UTC time><suffix>` under the repository root.
pub(crate) fn choose_run_dir(
    resume: Option<&Path>,
    run_dir: Option<&Path>,
    repo_root: &Path,
    suffix: &str,
) -> PathBuf {
    match (resume, run_dir) {
        (Some(r), _) => r.to_path_buf(),
        (None, Some(d)) => d.to_path_buf(),
        (None, None) => repo_root
            .join("runs")
            .join(format!("{}{suffix}", utc_stamp())),
    }
}

/// `Some(dir)` when `dir` holds a checkpoint: an interrupted (or finished) run to resume.
pub(crate) fn resumable(dir: &Path) -> Option<PathBuf> {
    dir.join(CHECKPOINT_FILE)
        .is_file()
        .then(|| dir.to_path_buf())
}

/// Makes `dir` ready for a fresh run (created; refused when it already holds a checkpoint)
/// or checks it for a resumed one; `what` names the run in the refusal.
pub(crate) fn open_run_dir(dir: &Path, resuming: bool, what: &'static str) -> Result<()> {
    if resuming {
        if !dir.join(CHECKPOINT_FILE).is_file() {
            return Err(ExperimentError::bad_run(
                dir.join(CHECKPOINT_FILE),
                "no checkpoint to resume from",
            ));
        }
        return Ok(());
    }
    if dir.join(CHECKPOINT_FILE).exists() {
        return Err(ExperimentError::RunExists {
            dir: dir.to_path_buf(),
            what,
            hint: format!("pass --resume {} to continue it", dir.display()),
        });
    }
    std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))
}

/// Reads a `checkpoint.safetensors`.
pub fn load_checkpoint(path: &Path) -> Result<Checkpoint> {
    let bytes = std::fs::read(path).map_err(|e| ExperimentError::io(path, e))?;
    Checkpoint::from_bytes(&bytes).map_err(|e| ExperimentError::bad_run(path, e))
}

/// The checkpoint of the run in `dir`, with metrics lines past it dropped (for a resume).
pub(crate) fn read_checkpoint(dir: &Path) -> Result<Checkpoint> {
    let ck = load_checkpoint(&dir.join(CHECKPOINT_FILE))?;
    truncate_metrics(&dir.join(METRICS_FILE), ck.epochs_done)?;
    Ok(ck)
}

/// Drops metrics lines of epochs not in the checkpoint (a crash between the two writes).
pub(crate) fn truncate_metrics(path: &Path, epochs_done: usize) -> Result<()> {
    if !path.is_file() {
        return Ok(());
    }
    let text = std::fs::read_to_string(path).map_err(|e| ExperimentError::io(path, e))?;
    let mut kept = String::new();
    for (n, line) in text.lines().enumerate() {
        let rec: EpochRecord = serde_json::from_str(line)
            .map_err(|e| ExperimentError::bad_run(path, format!("line {}: {e}", n + 1)))?;
        if rec.epoch < epochs_done {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    write_atomic(path, kept.as_bytes())
}

/// A set name as a file-name part (`Sejong (subsampled)` → `sejong_subsampled`).
pub fn file_stem(set: &str) -> String {
    let mut s: String = set
        .to_lowercase()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    while s.contains("__") {
        s = s.replace("__", "_");
    }
    s.trim_matches('_').to_string()
}

/// `YYYYMMDD-HHMMSS` in UTC.
pub fn utc_stamp() -> String {
    let secs = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        (rem % 3600) / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_stamp_has_the_layout() {
        let s = utc_stamp();
        assert_eq!(s.len(), 15, "{s}");
        assert_eq!(&s[8..9], "-");
        assert!(s[..4].parse::<u32>().unwrap() >= 2024);
    }

    #[test]
    fn file_stems() {
        assert_eq!(file_stem("Sejong (subsampled)"), "sejong_subsampled");
        assert_eq!(file_stem("KAIST"), "kaist");
    }
}
