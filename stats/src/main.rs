//! `dropj-stats`: the comparison table and box plots of evaluation runs made separately. It reads
//! per-episode CSV files (as `dropj eval` writes them, `method,seed,<metrics…>`), merges them into
//! one table and writes the report: markdown, CSV, the paper's tests and one box plot per metric.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use dropj_stats::report::Report;

const NAME: &str = "dropj-stats";

#[derive(Debug, Parser)]
#[command(
    name = NAME,
    version,
    about = "Comparison tables, significance tests and box plots of dropj evaluations",
    long_about = "Comparison tables, significance tests and box plots of dropj evaluations.\n\n\
        The tests are the paper's: Mann-Whitney U (two-sided) for two methods, Kruskal-Wallis \
        followed by Dunn's test with the Holm adjustment for three or more; their p-values \
        follow scipy's rules exactly (see stats/README.md)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Merge per-episode CSV files into one comparison and write table.md, episodes.csv,
    /// summary.csv, tests.csv and box-<metric>.png into --out.
    Report {
        /// Per-episode CSV files (header method,seed,<metric keys>; every file the same
        /// columns). A method may appear in several files.
        #[arg(required = true)]
        episodes: Vec<PathBuf>,
        /// Directory for the report (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Heading of the markdown table.
        #[arg(long, default_value = "Evaluation")]
        title: String,
    },
}

impl Cli {
    /// What `--check-args` reports: input files that cannot be read or are no episodes CSV.
    fn problems(&self) -> Vec<String> {
        let Command::Report { episodes, .. } = &self.command;
        episodes
            .iter()
            .filter_map(|p| match std::fs::read_to_string(p) {
                Err(e) => Some(format!("{}: {e}", p.display())),
                Ok(text) => Report::from_episodes_csv(&text)
                    .err()
                    .map(|e| format!("{}: {e}", p.display())),
            })
            .collect()
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let Command::Report {
        episodes,
        out,
        title,
    } = cli.command;
    let mut report: Option<Report> = None;
    for path in &episodes {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        match report.as_mut() {
            None => {
                report = Some(
                    Report::from_episodes_csv(&text)
                        .with_context(|| path.display().to_string())?
                        .with_title(title.clone()),
                )
            }
            Some(r) => {
                r.push_episodes_csv(&text)
                    .with_context(|| path.display().to_string())?;
            }
        }
        tracing::info!(file = %path.display(), "read");
    }
    let report = report.context("no episode files")?;
    let files = report.write(&out)?;
    print!("{}", report.markdown());
    println!(
        "\nwrote {}, {}, {}, {} and {} box plots in {}",
        files.markdown.display(),
        files.episodes_csv.display(),
        files.summary_csv.display(),
        files.tests_csv.display(),
        files.plots.len(),
        out.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    let (args, check) = dropj_app::check_args_mode();
    let cli = Cli::parse_from(args);
    if check {
        return dropj_app::check_report(NAME, &cli.problems());
    }
    dropj_app::main_sync(NAME, || run(cli))
}
