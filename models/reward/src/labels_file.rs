//! The label file `dropj-reward train` reads, written from the feedback broker's store by
//! `dropj feedback export --trainer` (`serve` takes the labels over the bus instead): JSON
//! lines, one label per line, blank lines ignored.
//!
//! - preference: `{"states_a": [[x; D]; k], "states_b": [[x; D]; k], "mu": μ}`, each row the
//!   model's input `[z | c | h | a_scaled]` of one step;
//! - sparse: `{"row": [x; D], "reward": -1 | 0 | 10}`.
//!
//! A line that does not parse or does not fit (μ outside [0, 1] or NaN, rows of another width,
//! segments of another length, non-finite values) is refused with one line naming its line
//! number, counted, and never trained on; the others are read.

use std::path::Path;

use serde::Deserialize;

use crate::{PrefLabels, SparseLabels};

/// Why the file itself could not be read.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {source}")]
pub struct FileError {
    /// The file.
    pub path: String,
    /// The cause.
    pub source: std::io::Error,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PrefLine {
    states_a: Vec<Vec<f32>>,
    states_b: Vec<Vec<f32>>,
    mu: f32,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SparseLine {
    row: Vec<f32>,
    reward: f32,
}

/// What a read kept and what it refused (one line per refused label).
#[derive(Debug)]
pub struct Read<L> {
    /// The labels that fit.
    pub labels: L,
    /// `line N: why` for each refused line.
    pub refused: Vec<String>,
}

fn lines(path: &Path) -> Result<Vec<(usize, String)>, FileError> {
    let text = std::fs::read_to_string(path).map_err(|source| FileError {
        path: path.display().to_string(),
        source,
    })?;
    Ok(text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| (i + 1, l.to_string()))
        .collect())
}

/// Reads preference labels for rows of `dim` values and segments of `k` steps.
pub fn read_pref(path: &Path, dim: usize, k: usize) -> Result<Read<PrefLabels>, FileError> {
    let mut labels = PrefLabels::new(dim, k);
    let mut refused = Vec::new();
    for (n, line) in lines(path)? {
        let parsed: PrefLine = match serde_json::from_str(&line) {
            Ok(p) => p,
            Err(e) => {
                refused.push(format!("line {n}: {e}"));
                continue;
            }
        };
        // μ = NaN cannot be written in JSON; null and strings fail to parse above.
        let a: Vec<f32> = parsed.states_a.concat();
        let b: Vec<f32> = parsed.states_b.concat();
        let ragged = parsed
            .states_a
            .iter()
            .chain(&parsed.states_b)
            .find(|r| r.len() != dim);
        if let Some(r) = ragged {
            refused.push(format!(
                "line {n}: a row has {} values, the model's input size is {dim}",
                r.len()
            ));
            continue;
        }
        if let Err(e) = labels.push(&a, &b, parsed.mu) {
            refused.push(format!("line {n}: {e}"));
        }
    }
    Ok(Read { labels, refused })
}

/// Reads sparse labels for rows of `dim` values.
pub fn read_sparse(path: &Path, dim: usize) -> Result<Read<SparseLabels>, FileError> {
    let mut labels = SparseLabels::new(dim);
    let mut refused = Vec::new();
    for (n, line) in lines(path)? {
        match serde_json::from_str::<SparseLine>(&line) {
            Ok(p) => {
                if let Err(e) = labels.push(&p.row, p.reward) {
                    refused.push(format!("line {n}: {e}"));
                }
            }
            Err(e) => refused.push(format!("line {n}: {e}")),
        }
    }
    Ok(Read { labels, refused })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn good_lines_are_read_and_bad_ones_refused_with_their_line_number() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("labels.jsonl");
        let text = [
            r#"{"states_a": [[1, 2], [3, 4]], "states_b": [[0, 0], [0, 1]], "mu": 0.75}"#,
            "",
            r#"{"states_a": [[1, 2], [3, 4]], "states_b": [[0, 0], [0, 1]], "mu": 1.5}"#,
            r#"{"states_a": [[1, 2, 3], [3, 4, 5]], "states_b": [[0, 0], [0, 1]], "mu": 0.5}"#,
            r#"{"states_a": [[1, 2]], "states_b": [[0, 0]], "mu": 0.5}"#,
            r#"{"states_a": [[1, 2], [3, 4]], "states_b": [[0, 0], [0, 1]], "mu": null}"#,
            "not json",
            r#"{"states_a": [[1, 2], [3, 4]], "states_b": [[0, 0], [0, 1]], "mu": 0}"#,
        ]
        .join("\n");
        std::fs::write(&path, text).expect("write");
        let r = read_pref(&path, 2, 2).expect("read");
        assert_eq!(r.labels.len(), 2);
        assert_eq!(r.labels.mus(), &[0.75, 0.0]);
        assert_eq!(r.refused.len(), 5, "{:#?}", r.refused);
        assert!(
            r.refused[0].starts_with("line 3: label 1: μ = 1.5"),
            "{}",
            r.refused[0]
        );
        assert!(
            r.refused[1].starts_with("line 4: a row has 3 values"),
            "{}",
            r.refused[1]
        );
        assert!(r.refused[2].contains("1 steps, but"), "{}", r.refused[2]);
        assert!(r.refused[3].starts_with("line 6: "), "{}", r.refused[3]);
        assert!(r.refused[4].starts_with("line 7: "), "{}", r.refused[4]);
        assert!(r.refused.iter().all(|l| !l.contains('\n')));

        let spath = dir.path().join("sparse.jsonl");
        std::fs::write(
            &spath,
            "{\"row\": [1, 2], \"reward\": 10}\n{\"row\": [1, 2], \"reward\": 3}\n",
        )
        .expect("write");
        let s = read_sparse(&spath, 2).expect("read");
        assert_eq!((s.labels.len(), s.refused.len()), (1, 1));
        assert!(read_pref(&dir.path().join("missing"), 2, 2).is_err());
    }
}
