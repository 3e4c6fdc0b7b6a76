//! The comparison table of an evaluation: methods × metrics (return, grass, chuckhole and car
//! rates, tiles, steps, and any extra column a caller adds), one value per episode. It renders as
//! markdown (mean ± sd and median per method, then the paper's tests: Mann–Whitney U for two
//! methods, Kruskal–Wallis with the Dunn–Holm pairwise table for more), as CSV (one row per
//! episode, a summary, the tests) and as one box plot PNG per metric.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::describe::{Describe, describe};
use crate::error::StatsError;
use crate::kruskal::{Dunn, Kruskal, dunn, kruskal};
use crate::mann_whitney::{MannWhitney, MwuMethod, mann_whitney_u};
use crate::plot::{BoxPlot, box_plot_png};

/// One column of the table: `key` names it in CSV and file names (letters, digits, `_`, `-`),
/// `label` in the markdown and the plots.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Metric {
    pub key: String,
    pub label: String,
}

impl Metric {
    pub fn new(key: impl Into<String>, label: impl Into<String>) -> Self {
        Metric {
            key: key.into(),
            label: label.into(),
        }
    }

    /// The paper's metrics in the order: return, grass rate, chuckhole rate, car rate,
    /// tiles, steps.
    pub fn standard() -> Vec<Metric> {
        [
            ("return", "return"),
            ("grass_rate", "grass rate"),
            ("chuckhole_rate", "chuckhole rate"),
            ("car_rate", "car rate"),
            ("tiles", "tiles"),
            ("steps", "steps"),
        ]
        .into_iter()
        .map(|(k, l)| Metric::new(k, l))
        .collect()
    }

    /// The metric of a CSV column: the standard label for a standard key, otherwise the key with
    /// `_` as spaces.
    pub fn from_key(key: &str) -> Metric {
        Metric::standard()
            .into_iter()
            .find(|m| m.key == key)
            .unwrap_or_else(|| Metric::new(key, key.replace('_', " ")))
    }
}

/// One episode of one method: its seed and one value per metric, in the table's metric order.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    pub seed: u64,
    pub values: Vec<f64>,
}

/// A method's episodes, in the order they were pushed.
#[derive(Debug, Clone, PartialEq)]
pub struct Method {
    pub name: String,
    pub episodes: Vec<Episode>,
}

/// The test of one metric across the methods.
#[derive(Debug, Clone, PartialEq)]
pub enum Test {
    /// Two methods: two-sided Mann–Whitney U of the first method against the second.
    MannWhitney(MannWhitney),
    /// Three or more: Kruskal–Wallis, then Dunn with Holm over every pair.
    KruskalDunn { kruskal: Kruskal, dunn: Dunn },
    /// No test could be computed, and why (one method, all values identical, …).
    Undefined(String),
}

/// The test of one metric (`metric` is the metric's index in [`Report::metrics`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    pub metric: usize,
    pub test: Test,
}

/// One method × metric cell of the summary.
#[derive(Debug, Clone, PartialEq)]
pub struct SummaryRow {
    pub method: String,
    pub metric: String,
    pub stats: Describe,
}

/// The files [`Report::write`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportFiles {
    pub markdown: PathBuf,
    pub episodes_csv: PathBuf,
    pub summary_csv: PathBuf,
    pub tests_csv: PathBuf,
    /// One `box-<metric key>.png` per metric, in metric order.
    pub plots: Vec<PathBuf>,
}

/// The comparison table. Methods appear in the order of their first episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    title: String,
    metrics: Vec<Metric>,
    methods: Vec<Method>,
    /// What each method's rows were made with, where known (e.g. the reward checkpoint's
    /// content hash): rows of one name made with two different models are never pooled.
    models: std::collections::BTreeMap<String, String>,
}

/// The episodes CSV's optional third column, after `method,seed`: [`Method::model`].
pub const MODEL_COLUMN: &str = "model";

fn valid_key(key: &str) -> bool {
    key != MODEL_COLUMN
        && !key.is_empty()
        && key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

impl Report {
    /// A table with these columns. Keys must be unique, non-empty and made of letters, digits,
    /// `_` and `-`.
    pub fn new(metrics: Vec<Metric>) -> Result<Self, StatsError> {
        let mut r = Report {
            title: "Evaluation".into(),
            metrics: Vec::with_capacity(metrics.len()),
            methods: Vec::new(),
            models: Default::default(),
        };
        for m in metrics {
            r.add_metric(m)?;
        }
        if r.metrics.is_empty() {
            return Err(StatsError::Report(
                "a report needs at least one metric".into(),
            ));
        }
        Ok(r)
    }

    /// Sets the markdown's heading (default "Evaluation").
    pub fn with_title(mut self, title: impl Into<String>) -> Self {
        self.title = title.into();
        self
    }

    /// Adds a column; only before the first episode.
    pub fn add_metric(&mut self, metric: Metric) -> Result<(), StatsError> {
        if !self.methods.is_empty() {
            return Err(StatsError::Report(format!(
                "metric {}: columns must be added before the first episode",
                metric.key
            )));
        }
        if !valid_key(&metric.key) {
            return Err(StatsError::Report(format!(
                "metric key {:?}: use letters, digits, '_' and '-'",
                metric.key
            )));
        }
        if self.metrics.iter().any(|m| m.key == metric.key) {
            return Err(StatsError::Report(format!(
                "metric {} is listed twice",
                metric.key
            )));
        }
        self.metrics.push(metric);
        Ok(())
    }

    /// Says what `method`'s rows are made with (e.g. a reward checkpoint's content hash);
    /// refused when the method already has rows of another model: two models under one name
    /// would pool into one sample. Give them different method names instead.
    pub fn set_model(&mut self, method: &str, model: &str) -> Result<(), StatsError> {
        if method.trim().is_empty() {
            return Err(StatsError::Report("a method needs a name".into()));
        }
        match self.models.get(method) {
            Some(old) if old != model => Err(StatsError::Report(format!(
                "method {method}: its rows so far are of model {old}, these of {model}; two \
                 models under one name would be pooled into one sample (name them apart, e.g. \
                 `dropj eval --name`)"
            ))),
            _ => {
                self.models.insert(method.to_string(), model.to_string());
                Ok(())
            }
        }
    }

    /// Records one episode of `method`: one finite value per metric, in metric order.
    pub fn push(&mut self, method: &str, seed: u64, values: &[f64]) -> Result<(), StatsError> {
        if method.trim().is_empty() {
            return Err(StatsError::Report("a method needs a name".into()));
        }
        if values.len() != self.metrics.len() {
            return Err(StatsError::Report(format!(
                "{method} seed {seed}: {} values for {} metrics ({})",
                values.len(),
                self.metrics.len(),
                self.metrics
                    .iter()
                    .map(|m| m.key.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        if let Some((m, v)) = self
            .metrics
            .iter()
            .zip(values)
            .find(|(_, v)| !v.is_finite())
        {
            return Err(StatsError::Report(format!(
                "{method} seed {seed}: {} is {v}, not a finite number",
                m.key
            )));
        }
        let episode = Episode {
            seed,
            values: values.to_vec(),
        };
        match self.methods.iter_mut().find(|m| m.name == method) {
            Some(m) => m.episodes.push(episode),
            None => self.methods.push(Method {
                name: method.to_string(),
                episodes: vec![episode],
            }),
        }
        Ok(())
    }

    /// A report from [`Report::episodes_csv`] text: the columns from its header (labels by
    /// [`Metric::from_key`]), then its rows.
    pub fn from_episodes_csv(text: &str) -> Result<Self, StatsError> {
        let header = crate::csv_read::records(text)?
            .into_iter()
            .next()
            .ok_or_else(|| StatsError::Report("episodes CSV: empty".into()))?;
        if header.len() < 3 || header[0] != "method" || header[1] != "seed" {
            return Err(StatsError::Report(format!(
                "episodes CSV: the header must start with method,seed and name a metric, got {}",
                header.join(",")
            )));
        }
        let first_metric = if header[2] == MODEL_COLUMN { 3 } else { 2 };
        let mut r = Report::new(
            header[first_metric..]
                .iter()
                .map(|k| Metric::from_key(k))
                .collect(),
        )?;
        r.push_episodes_csv(text)?;
        Ok(r)
    }

    /// Adds the rows of [`Report::episodes_csv`] text whose header names this report's metrics
    /// in the same order; returns the number of episodes added. A bad row is refused with its
    /// line number, and then nothing of the text is added; so is a method whose `model`
    /// differs from the one its rows already have ([`Report::set_model`]).
    pub fn push_episodes_csv(&mut self, text: &str) -> Result<usize, StatsError> {
        let rows = crate::csv_read::records(text)?;
        let Some((header, body)) = rows.split_first() else {
            return Err(StatsError::Report("episodes CSV: empty".into()));
        };
        let with_model = header.get(2).map(String::as_str) == Some(MODEL_COLUMN);
        let lead: &[&str] = if with_model {
            &["method", "seed", MODEL_COLUMN]
        } else {
            &["method", "seed"]
        };
        let want: Vec<&str> = lead
            .iter()
            .copied()
            .chain(self.metrics.iter().map(|m| m.key.as_str()))
            .collect();
        if *header != want {
            return Err(StatsError::Report(format!(
                "episodes CSV: header {} differs from this table's {}",
                header.join(","),
                want.join(",")
            )));
        }
        let mut staged = self.clone();
        for (i, row) in body.iter().enumerate() {
            let line = i + 2;
            if row.len() != want.len() {
                return Err(StatsError::Report(format!(
                    "episodes CSV row {line}: {} fields, the header has {}",
                    row.len(),
                    want.len()
                )));
            }
            let seed: u64 = row[1].trim().parse().map_err(|_| {
                StatsError::Report(format!(
                    "episodes CSV row {line}: seed {:?} is no whole number",
                    row[1]
                ))
            })?;
            if with_model && !row[2].trim().is_empty() {
                staged
                    .set_model(&row[0], row[2].trim())
                    .map_err(|e| StatsError::Report(format!("episodes CSV row {line}: {e}")))?;
            }
            let n = lead.len();
            let mut values = Vec::with_capacity(row.len() - n);
            for (key, field) in want[n..].iter().zip(&row[n..]) {
                let v: f64 = field.trim().parse().map_err(|_| {
                    StatsError::Report(format!(
                        "episodes CSV row {line}: {key} {field:?} is no number"
                    ))
                })?;
                values.push(v);
            }
            staged
                .push(&row[0], seed, &values)
                .map_err(|e| StatsError::Report(format!("episodes CSV row {line}: {e}")))?;
        }
        *self = staged;
        Ok(body.len())
    }

    /// What `method`'s rows were made with, if said ([`Report::set_model`]).
    pub fn model(&self, method: &str) -> Option<&str> {
        self.models.get(method).map(String::as_str)
    }

    pub fn metrics(&self) -> &[Metric] {
        &self.metrics
    }

    pub fn methods(&self) -> &[Method] {
        &self.methods
    }

    /// The values of metric `metric` (index) for method `method` (index), in episode order.
    pub fn values(&self, method: usize, metric: usize) -> Vec<f64> {
        self.methods
            .get(method)
            .map(|m| m.episodes.iter().map(|e| e.values[metric]).collect())
            .unwrap_or_default()
    }

    fn columns(&self, metric: usize) -> Vec<Vec<f64>> {
        (0..self.methods.len())
            .map(|i| self.values(i, metric))
            .collect()
    }

    /// Every method × metric summary, methods outer.
    pub fn summary(&self) -> Vec<SummaryRow> {
        let mut out = Vec::new();
        for (i, method) in self.methods.iter().enumerate() {
            for (j, metric) in self.metrics.iter().enumerate() {
                // a method exists only with episodes, and values are finite: describe succeeds
                if let Ok(stats) = describe(&self.values(i, j)) {
                    out.push(SummaryRow {
                        method: method.name.clone(),
                        metric: metric.key.clone(),
                        stats,
                    });
                }
            }
        }
        out
    }

    /// The test of every metric: Mann–Whitney U for two methods, Kruskal–Wallis + Dunn–Holm for
    /// more.
    pub fn comparisons(&self) -> Vec<Comparison> {
        (0..self.metrics.len())
            .map(|metric| {
                let cols = self.columns(metric);
                let test = match cols.len() {
                    0 | 1 => Test::Undefined("needs two methods".into()),
                    2 => match mann_whitney_u(&cols[0], &cols[1]) {
                        Ok(r) => Test::MannWhitney(r),
                        Err(e) => Test::Undefined(e.to_string()),
                    },
                    _ => match (kruskal(&cols), dunn(&cols)) {
                        (Ok(kruskal), Ok(dunn)) => Test::KruskalDunn { kruskal, dunn },
                        (Err(e), _) | (_, Err(e)) => Test::Undefined(e.to_string()),
                    },
                };
                Comparison { metric, test }
            })
            .collect()
    }

    /// The table as markdown: the summary, then the tests.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "# {}\n", self.title);
        let _ = writeln!(
            s,
            "mean ± sd (median) over each method's episodes; sd with n − 1.\n"
        );
        let _ = write!(s, "| method | n |");
        for m in &self.metrics {
            let _ = write!(s, " {} |", cell(&m.label));
        }
        let _ = write!(s, "\n|---|---:|");
        for _ in &self.metrics {
            let _ = write!(s, "---:|");
        }
        s.push('\n');
        for (i, method) in self.methods.iter().enumerate() {
            let _ = write!(s, "| {} | {} |", cell(&method.name), method.episodes.len());
            for j in 0..self.metrics.len() {
                match describe(&self.values(i, j)) {
                    Ok(d) => {
                        let _ = write!(s, " {} ± {} ({}) |", num(d.mean), num(d.sd), num(d.median));
                    }
                    Err(_) => s.push_str(" – |"),
                }
            }
            s.push('\n');
        }
        let comparisons = self.comparisons();
        match self.methods.len() {
            0 | 1 => {
                let _ = writeln!(s, "\nNo tests: they need at least two methods.");
            }
            2 => {
                let _ = writeln!(
                    s,
                    "\n## Mann–Whitney U, two-sided: {} vs {}\n\n| metric | U ({}) | p | distribution |\n|---|---:|---:|---|",
                    cell(&self.methods[0].name),
                    cell(&self.methods[1].name),
                    cell(&self.methods[0].name)
                );
                for c in &comparisons {
                    let label = cell(&self.metrics[c.metric].label);
                    match &c.test {
                        Test::MannWhitney(r) => {
                            let method = match r.method {
                                MwuMethod::Exact => "exact",
                                MwuMethod::Asymptotic => "normal, tie-corrected",
                            };
                            let _ = writeln!(
                                s,
                                "| {label} | {} | {} | {method} |",
                                num(r.u1),
                                pval(r.p)
                            );
                        }
                        other => {
                            let _ = writeln!(s, "| {label} | – | – | {} |", undefined(other));
                        }
                    }
                }
            }
            _ => {
                let _ = writeln!(
                    s,
                    "\n## Kruskal–Wallis\n\n| metric | H | df | p |\n|---|---:|---:|---:|"
                );
                for c in &comparisons {
                    let label = cell(&self.metrics[c.metric].label);
                    match &c.test {
                        Test::KruskalDunn { kruskal, .. } => {
                            let _ = writeln!(
                                s,
                                "| {label} | {} | {} | {} |",
                                num(kruskal.h),
                                kruskal.df,
                                pval(kruskal.p)
                            );
                        }
                        other => {
                            let _ = writeln!(s, "| {label} | – | – | {} |", undefined(other));
                        }
                    }
                }
                for c in &comparisons {
                    if let Test::KruskalDunn { dunn, .. } = &c.test {
                        let _ = write!(
                            s,
                            "\n### Dunn's test, Holm-adjusted p: {}\n\n| |",
                            cell(&self.metrics[c.metric].label)
                        );
                        for m in &self.methods {
                            let _ = write!(s, " {} |", cell(&m.name));
                        }
                        let _ = write!(s, "\n|---|");
                        for _ in &self.methods {
                            s.push_str("---:|");
                        }
                        s.push('\n');
                        for (i, m) in self.methods.iter().enumerate() {
                            let _ = write!(s, "| {} |", cell(&m.name));
                            for j in 0..self.methods.len() {
                                if i == j {
                                    s.push_str(" – |");
                                } else {
                                    let _ = write!(s, " {} |", pval(dunn.p_holm[i][j]));
                                }
                            }
                            s.push('\n');
                        }
                    }
                }
            }
        }
        if self.methods.len() >= 2 {
            let _ = writeln!(s, "\n\\* p < 0.05, \\*\\* p < 0.01.");
        }
        s
    }

    /// One row per episode: `method,seed,<metric keys…>`, with a `model` column after `seed`
    /// when any method says what it was made with ([`Report::set_model`]).
    pub fn episodes_csv(&self) -> String {
        let with_model = !self.models.is_empty();
        let mut s = String::from("method,seed");
        if with_model {
            let _ = write!(s, ",{MODEL_COLUMN}");
        }
        for m in &self.metrics {
            let _ = write!(s, ",{}", csv(&m.key));
        }
        s.push('\n');
        for method in &self.methods {
            for e in &method.episodes {
                let _ = write!(s, "{},{}", csv(&method.name), e.seed);
                if with_model {
                    let _ = write!(
                        s,
                        ",{}",
                        csv(self.models.get(&method.name).map_or("", String::as_str))
                    );
                }
                for v in &e.values {
                    let _ = write!(s, ",{v}");
                }
                s.push('\n');
            }
        }
        s
    }

    /// One row per method × metric: `method,metric,n,mean,sd,median,q1,q3,min,max`.
    pub fn summary_csv(&self) -> String {
        let mut s = String::from("method,metric,n,mean,sd,median,q1,q3,min,max\n");
        for r in self.summary() {
            let d = r.stats;
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{},{},{}",
                csv(&r.method),
                csv(&r.metric),
                d.n,
                d.mean,
                d.sd,
                d.median,
                d.q1,
                d.q3,
                d.min,
                d.max
            );
        }
        s
    }

    /// The tests as rows: `metric,test,a,b,statistic,p` (Mann–Whitney: U of a; Kruskal–Wallis:
    /// H over all methods, a and b empty; Dunn: z and the Holm-adjusted p of every pair).
    pub fn tests_csv(&self) -> String {
        let mut s = String::from("metric,test,a,b,statistic,p\n");
        for c in self.comparisons() {
            let key = csv(&self.metrics[c.metric].key);
            match &c.test {
                Test::MannWhitney(r) => {
                    let _ = writeln!(
                        s,
                        "{key},mann-whitney-u,{},{},{},{}",
                        csv(&self.methods[0].name),
                        csv(&self.methods[1].name),
                        r.u1,
                        r.p
                    );
                }
                Test::KruskalDunn { kruskal, dunn } => {
                    let _ = writeln!(s, "{key},kruskal-wallis,,,{},{}", kruskal.h, kruskal.p);
                    for i in 0..self.methods.len() {
                        for j in i + 1..self.methods.len() {
                            let _ = writeln!(
                                s,
                                "{key},dunn-holm,{},{},{},{}",
                                csv(&self.methods[i].name),
                                csv(&self.methods[j].name),
                                dunn.z[i][j],
                                dunn.p_holm[i][j]
                            );
                        }
                    }
                }
                Test::Undefined(why) => {
                    let _ = writeln!(s, "{key},undefined,,,,{}", csv(why));
                }
            }
        }
        s
    }

    /// The box plot of metric `metric` (index) as PNG.
    pub fn box_plot(&self, metric: usize) -> Result<Vec<u8>, StatsError> {
        let m = self
            .metrics
            .get(metric)
            .ok_or_else(|| StatsError::Report(format!("no metric {metric}")))?;
        box_plot_png(&BoxPlot {
            title: format!("{} per episode", m.label),
            y_label: m.label.clone(),
            groups: self
                .methods
                .iter()
                .enumerate()
                .map(|(i, method)| (method.name.clone(), self.values(i, metric)))
                .collect(),
        })
    }

    /// Writes `table.md`, `episodes.csv`, `summary.csv`, `tests.csv` and one
    /// `box-<metric key>.png` per metric into `dir` (created if missing).
    pub fn write(&self, dir: &Path) -> Result<ReportFiles, StatsError> {
        if self.methods.is_empty() {
            return Err(StatsError::Report("the report has no episodes".into()));
        }
        std::fs::create_dir_all(dir).map_err(|e| io_error(dir, &e))?;
        let put = |name: &str, bytes: &[u8]| -> Result<PathBuf, StatsError> {
            let path = dir.join(name);
            std::fs::write(&path, bytes).map_err(|e| io_error(&path, &e))?;
            Ok(path)
        };
        let markdown = put("table.md", self.markdown().as_bytes())?;
        let episodes_csv = put("episodes.csv", self.episodes_csv().as_bytes())?;
        let summary_csv = put("summary.csv", self.summary_csv().as_bytes())?;
        let tests_csv = put("tests.csv", self.tests_csv().as_bytes())?;
        let mut plots = Vec::with_capacity(self.metrics.len());
        for (j, m) in self.metrics.iter().enumerate() {
            plots.push(put(&format!("box-{}.png", m.key), &self.box_plot(j)?)?);
        }
        Ok(ReportFiles {
            markdown,
            episodes_csv,
            summary_csv,
            tests_csv,
            plots,
        })
    }
}

fn io_error(path: &Path, e: &std::io::Error) -> StatsError {
    StatsError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

fn undefined(t: &Test) -> String {
    match t {
        Test::Undefined(why) => cell(why),
        _ => String::new(),
    }
}

/// A value for people: 1 decimal from 100 up, 2 from 1, else 4 significant digits.
fn num(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 {
        "0".into()
    } else if a >= 100.0 {
        format!("{v:.1}")
    } else if a >= 1.0 {
        format!("{v:.2}")
    } else if a >= 1e-4 {
        format!("{v:.4}")
    } else {
        format!("{v:.2e}")
    }
}

/// A p-value with its significance stars.
fn pval(p: f64) -> String {
    let stars = if p < 0.01 {
        " \\*\\*"
    } else if p < 0.05 {
        " \\*"
    } else {
        ""
    };
    if p < 1e-4 {
        format!("{p:.2e}{stars}")
    } else {
        format!("{p:.4}{stars}")
    }
}

/// Text safe inside a markdown table cell.
fn cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// A CSV field, quoted when it holds a comma, a quote or a line break.
fn csv(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_and_fields_are_formatted_for_people() {
        assert_eq!(num(2011.34), "2011.3");
        assert_eq!(num(3.456), "3.46");
        assert_eq!(num(0.01234), "0.0123");
        assert_eq!(num(0.0), "0");
        assert_eq!(pval(0.003), "0.0030 \\*\\*");
        assert_eq!(pval(0.2), "0.2000");
        assert_eq!(csv("a,b"), "\"a,b\"");
        assert_eq!(csv("say \"hi\""), "\"say \"\"hi\"\"\"");
        assert_eq!(cell("a|b"), "a\\|b");
    }
}
