use crate::{Error, Result};
use std::path::Path;

/// A row a reader skipped.
#[derive(Clone, Debug, PartialEq)]
pub struct Rejected {
    /// 1-based line number in the file.
    pub line: usize,
    /// Short stable label (`malformed`, `non_finite`, `time_backwards`,
    /// `duplicate_time`, `undistort_failed`).
    pub cause: &'static str,
    /// What was wrong, for the log.
    pub detail: String,
}

/// What a reader got from a file: the usable rows and the ones it skipped.
#[derive(Clone, Debug, PartialEq)]
pub struct Loaded<T> {
    /// The usable rows, in file order.
    pub rows: Vec<T>,
    /// The skipped rows.
    pub rejected: Vec<Rejected>,
}

impl<T> Loaded<T> {
    /// Counts of the rejected rows by cause, for a summary line.
    pub fn rejected_by_cause(&self) -> Vec<(&'static str, usize)> {
        let mut out: Vec<(&'static str, usize)> = Vec::new();
        for r in &self.rejected {
            match out.iter_mut().find(|(c, _)| *c == r.cause) {
                Some((_, n)) => *n += 1,
                None => out.push((r.cause, 1)),
            }
        }
        out
    }

    /// One line for a log or an error about the skipped rows of `path`:
    /// how many, by cause, and the first few with their line and what was
    /// wrong, so that a user can open the file at the line. `None` when
    /// nothing was skipped.
    pub fn rejected_report(&self, path: &Path) -> Option<String> {
        const FIRST: usize = 3;
        if self.rejected.is_empty() {
            return None;
        }
        let causes: Vec<String> = self
            .rejected_by_cause()
            .iter()
            .map(|(c, n)| format!("{n} {c}"))
            .collect();
        let first: Vec<String> = self
            .rejected
            .iter()
            .take(FIRST)
            .map(|r| format!("line {}: {}", r.line, r.detail))
            .collect();
        Some(format!(
            "{}: skipped {} row(s) ({}); {}{}",
            path.display(),
            self.rejected.len(),
            causes.join(", "),
            first.join("; "),
            if self.rejected.len() > FIRST {
                "; …"
            } else {
                ""
            }
        ))
    }
}

/// Reads a text file whole.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    match std::fs::read_to_string(path) {
        Ok(s) => Ok(s),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(Error::Missing {
            path: path.to_owned(),
            what: "file",
        }),
        Err(e) => Err(Error::io(path, e)),
    }
}

/// The data lines of a CSV-ish file: 1-based line number and the fields,
/// split on commas (and, for TUM files, white space). Blank lines and `#`
/// comments are skipped.
pub(crate) fn data_lines(text: &str, whitespace: bool) -> impl Iterator<Item = (usize, Vec<&str>)> {
    text.lines().enumerate().filter_map(move |(i, line)| {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with('%') {
            return None;
        }
        let fields: Vec<&str> = if whitespace {
            line.split(|c: char| c.is_whitespace() || c == ',')
                .filter(|s| !s.is_empty())
                .collect()
        } else {
            line.split(',').map(str::trim).collect()
        };
        Some((i + 1, fields))
    })
}

/// Parses `n` floats from the fields; `Err` says which field failed.
pub(crate) fn floats(fields: &[&str], n: usize) -> std::result::Result<Vec<f64>, String> {
    if fields.len() < n {
        return Err(format!("{} fields, {n} expected", fields.len()));
    }
    fields[..n]
        .iter()
        .enumerate()
        .map(|(i, s)| {
            s.parse::<f64>()
                .map_err(|_| format!("field {} ({s:?}) is not a number", i + 1))
        })
        .collect()
}

/// Parses an integer nanosecond time stamp.
pub(crate) fn stamp(field: &str) -> std::result::Result<i64, String> {
    field
        .trim()
        .parse::<i64>()
        .map_err(|_| format!("time stamp {field:?} is not an integer of nanoseconds"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_names_the_file_the_causes_and_the_first_lines() {
        let ok: Loaded<u8> = Loaded {
            rows: vec![1],
            rejected: Vec::new(),
        };
        assert_eq!(ok.rejected_report(Path::new("a.csv")), None);
        let bad: Loaded<u8> = Loaded {
            rows: Vec::new(),
            rejected: (2..7)
                .map(|line| Rejected {
                    line,
                    cause: if line == 4 { "non_finite" } else { "malformed" },
                    detail: format!("row {line}"),
                })
                .collect(),
        };
        assert_eq!(
            bad.rejected_report(Path::new("dir/imu.csv")).as_deref(),
            Some(
                "dir/imu.csv: skipped 5 row(s) (4 malformed, 1 non_finite); \
                 line 2: row 2; line 3: row 3; line 4: row 4; …"
            )
        );
    }
}
