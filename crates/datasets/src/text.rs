//! Small helpers for the line-based text formats (CSV, `radar.timestamps`): each parse
//! error names the file, the 1-based line and the field.

use std::path::Path;

use crate::error::{DatasetError, Result};

/// Reads a whole text file, mapping a missing file to [`DatasetError::MissingFile`] and
/// one that is not UTF-8 to [`DatasetError::NotText`].
pub(crate) fn read_text(path: &Path, what: &'static str) -> Result<String> {
    match std::fs::read(path) {
        Ok(bytes) => String::from_utf8(bytes).map_err(|_| DatasetError::NotText {
            path: path.to_path_buf(),
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(DatasetError::MissingFile {
            path: path.to_path_buf(),
            what,
        }),
        Err(e) => Err(DatasetError::io(path, e)),
    }
}

/// Non-empty lines with their 1-based line numbers (trailing `\r` and spaces removed).
pub(crate) fn numbered_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty())
}

/// Non-empty lines with their 1-based line numbers, as [`numbered_lines`], but a blank line
/// followed by a data line is a [`DatasetError::BlankLine`] (blank lines at the end of the
/// file are ignored): for files where every line stands for a scan.
pub(crate) fn dense_lines<'a>(
    text: &'a str,
    path: &'a Path,
) -> impl Iterator<Item = Result<(usize, &'a str)>> + 'a {
    let mut blank = None;
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter_map(move |(n, line)| {
            if line.is_empty() {
                blank = blank.or(Some(n));
                return None;
            }
            Some(match blank {
                Some(line) => Err(DatasetError::BlankLine {
                    path: path.to_path_buf(),
                    line,
                }),
                None => Ok((n, line)),
            })
        })
}

/// Splits a line on `sep` and checks the field count.
pub(crate) fn fields<'a>(
    line: &'a str,
    sep: Option<char>,
    expected: usize,
    path: &Path,
    lineno: usize,
) -> Result<Vec<&'a str>> {
    let parts: Vec<&str> = match sep {
        Some(c) => line.split(c).map(str::trim).collect(),
        None => line.split_whitespace().collect(),
    };
    if parts.len() != expected {
        return Err(DatasetError::FieldCount {
            path: path.to_path_buf(),
            line: lineno,
            expected,
            found: parts.len(),
        });
    }
    Ok(parts)
}

/// Parses an integer field (leading zeros allowed: RobotCar's gps.csv pads to 19 digits).
pub(crate) fn int(value: &str, field: &'static str, path: &Path, line: usize) -> Result<i64> {
    value.parse::<i64>().map_err(|_| DatasetError::NotANumber {
        path: path.to_path_buf(),
        line,
        field,
        kind: "integer",
        value: value.to_string(),
    })
}

/// Parses a finite floating-point field.
pub(crate) fn finite(value: &str, field: &'static str, path: &Path, line: usize) -> Result<f64> {
    let v = value.parse::<f64>().map_err(|_| DatasetError::NotANumber {
        path: path.to_path_buf(),
        line,
        field,
        kind: "number",
        value: value.to_string(),
    })?;
    if !v.is_finite() {
        return Err(DatasetError::NonFinite {
            path: path.to_path_buf(),
            line,
            field,
            value: value.to_string(),
        });
    }
    Ok(v)
}

/// Checks that timestamps never decrease (`strict`: never repeat either).
pub(crate) struct OrderCheck {
    previous: Option<i64>,
    strict: bool,
}

impl OrderCheck {
    pub(crate) fn new(strict: bool) -> Self {
        OrderCheck {
            previous: None,
            strict,
        }
    }

    pub(crate) fn check(&mut self, t: i64, path: &Path, line: usize) -> Result<()> {
        if let Some(prev) = self.previous {
            let bad = if self.strict { t <= prev } else { t < prev };
            if bad {
                return Err(DatasetError::OutOfOrder {
                    path: path.to_path_buf(),
                    line,
                    previous: prev,
                    found: t,
                });
            }
        }
        self.previous = Some(t);
        Ok(())
    }
}
