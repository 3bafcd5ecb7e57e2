//! `tvsyn demos ...`

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use tvsyn_demos::files::{self, csv, mcap_corpus};
use tvsyn_demos::stats::{CorpusStats, Spread};
use tvsyn_demos::synth::tool::ToolConfig;
use tvsyn_demos::synth::{self, SynthConfig};
use tvsyn_demos::{Corpus, Pattern};

use tvsyn_figures::{self as figures, CorpusFigure, StrokesFigure};

#[derive(Subcommand, Debug)]
pub enum DemosCommand {
    /// Synthesise a corpus and write it as DIR/corpus.mcap and DIR/csv/, with the
    /// generator's configuration in DIR/synth.json: the paper's 27-pattern x 3-trial
    /// cursive corpus (sigma-lognormal handwriting, a 30 Hz capture, the paper's
    /// preprocessing), or a second task of 3-D tool paths (`--task tool-paths`).
    Generate {
        #[arg(long, value_enum, default_value_t = Task::Handwriting)]
        task: Task,
        /// Seed of every random choice; the same seed gives the same files, byte for byte
        /// (default: the committed corpus's seed of the task).
        #[arg(long)]
        seed: Option<u64>,
        /// Trials per pattern of the handwriting [default: 3] (the tool paths draw 2 to 4
        /// per pattern).
        #[arg(long)]
        trials: Option<u32>,
        #[arg(long)]
        out: PathBuf,
        /// Replace the files of an earlier corpus in DIR.
        #[arg(long)]
        force: bool,
    },
    /// Read a CSV folder (index.csv + one t,x,y file per demonstration, or t,<channel>,...
    /// for positions of other channels, any sample rate) and write it as one MCAP file.
    Import {
        #[arg(long)]
        csv: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Write demonstrations (MCAP or a folder) as a CSV folder.
    Export {
        #[command(flatten)]
        demos: DemosArg,
        #[arg(long)]
        csv: PathBuf,
    },
    /// Counts, durations, sizes, speeds and readability by the paper's success rule.
    Stats {
        #[command(flatten)]
        demos: DemosArg,
        /// Print the figures as JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Draw every pattern's trials, like the paper's Fig. 4 (FILE.png and FILE.svg).
    Plot {
        #[command(flatten)]
        demos: DemosArg,
        #[arg(long)]
        out: PathBuf,
    },
    /// Draw one synthetic word with its speed profile and the lognormal strokes
    /// that make it (FILE.png and FILE.svg).
    Strokes {
        #[arg(long, default_value_t = SynthConfig::default().seed)]
        seed: u64,
        #[arg(long, default_value = "jqk")]
        pattern: String,
        #[arg(long, default_value_t = 1)]
        trial: u32,
        #[arg(long)]
        out: PathBuf,
    },
}

/// Which synthetic corpus `demos generate` makes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Task {
    /// The paper's task: cursive words of three letters j, q, k, pen positions x, y.
    Handwriting,
    /// 3-D tool paths (x, y, z) of six motion primitives, patterns of two and of four,
    /// uneven trials and split (`tvsyn_demos::synth::tool`).
    ToolPaths,
}

/// Where demonstrations come from: an MCAP file, a CSV folder, or a folder holding corpus.mcap.
#[derive(Args, Debug, Clone)]
pub struct DemosArg {
    /// Demonstrations: FILE.mcap, a CSV folder with index.csv, or a folder with corpus.mcap.
    #[arg(long = "demos", value_name = "PATH")]
    pub path: PathBuf,
}

impl DemosArg {
    pub fn load(&self) -> Result<Corpus> {
        files::load(&self.path).with_context(|| format!("reading demonstrations from {}", self.path.display()))
    }
}

pub fn run(command: DemosCommand) -> Result<()> {
    match command {
        DemosCommand::Generate { task: Task::Handwriting, seed, trials, out, force } => {
            let defaults = SynthConfig::default();
            let config = SynthConfig {
                seed: seed.unwrap_or(defaults.seed),
                trials_per_pattern: trials.unwrap_or(defaults.trials_per_pattern),
                ..defaults
            };
            let corpus = write_synthetic_corpus(&config, &out, force)?;
            println!("wrote {} demonstrations to {} (corpus.mcap, csv/, synth.json)", corpus.len(), out.display());
            Ok(())
        }
        DemosCommand::Generate { task: Task::ToolPaths, seed, trials, out, force } => {
            if trials.is_some() {
                bail!("--trials sets the handwriting's trials; the tool paths draw 2 to 4 trials per pattern");
            }
            let defaults = ToolConfig::default();
            let config = ToolConfig { seed: seed.unwrap_or(defaults.seed), ..defaults };
            let corpus = write_tool_corpus(&config, &out, force)?;
            println!("wrote {} demonstrations to {} (corpus.mcap, csv/, synth.json)", corpus.len(), out.display());
            Ok(())
        }
        DemosCommand::Import { csv: dir, out } => {
            let corpus = csv::read_corpus(&dir).with_context(|| format!("importing {}", dir.display()))?;
            mcap_corpus::write_corpus(&corpus, &out)?;
            println!("imported {} demonstrations into {}", corpus.len(), out.display());
            Ok(())
        }
        DemosCommand::Export { demos, csv: dir } => {
            let corpus = demos.load()?;
            csv::write_corpus(&corpus, &dir)?;
            println!("exported {} demonstrations to {}", corpus.len(), dir.display());
            Ok(())
        }
        DemosCommand::Stats { demos, json } => {
            let corpus = demos.load()?;
            let stats = CorpusStats::of(&corpus);
            if json {
                println!("{}", serde_json::to_string_pretty(&stats)?);
            } else {
                print!("{}", stats_table(&stats, corpus.vocabulary().is_paper()));
            }
            Ok(())
        }
        DemosCommand::Plot { demos, out } => {
            let corpus = demos.load()?;
            let title =
                format!("{} ({} demonstrations; blue learned, orange unlearned)", demos.path.display(), corpus.len());
            let (png, svg) = figures::save(&CorpusFigure { corpus: &corpus, background: None, title }, &out)?;
            println!("wrote {} and {}", png.display(), svg.display());
            Ok(())
        }
        DemosCommand::Strokes { seed, pattern, trial, out } => {
            let pattern: Pattern = pattern.parse()?;
            let config = SynthConfig { seed, ..SynthConfig::default() };
            let (demo, plan) = synth::generate_demo(&pattern, trial, &config)?;
            let (png, svg) = figures::save(&StrokesFigure { demo: &demo, plan: &plan }, &out)?;
            println!("wrote {} and {}", png.display(), svg.display());
            Ok(())
        }
    }
}

/// Generates the synthetic handwriting corpus into `dir`: corpus.mcap, csv/ and
/// synth.json. Refuses to replace an earlier corpus unless `force`.
pub fn write_synthetic_corpus(config: &SynthConfig, dir: &Path, force: bool) -> Result<Corpus> {
    refuse_to_replace(dir, force)?;
    write_corpus_folder(synth::generate_corpus(config)?, config, dir)
}

/// Generates the tool-path corpus into `dir`, as [`write_synthetic_corpus`] does.
pub fn write_tool_corpus(config: &ToolConfig, dir: &Path, force: bool) -> Result<Corpus> {
    refuse_to_replace(dir, force)?;
    write_corpus_folder(synth::tool::generate_corpus(config)?, config, dir)
}

fn refuse_to_replace(dir: &Path, force: bool) -> Result<()> {
    if !force && (dir.join(mcap_corpus::CORPUS_FILE).exists() || dir.join("csv").exists()) {
        bail!("{} already holds a corpus; pass --force to replace it", dir.display());
    }
    Ok(())
}

fn write_corpus_folder(corpus: Corpus, config: &impl serde::Serialize, dir: &Path) -> Result<Corpus> {
    let mcap = dir.join(mcap_corpus::CORPUS_FILE);
    let config_json = serde_json::to_string_pretty(config)? + "\n";
    tvsyn_files::write_bytes(&dir.join("synth.json"), config_json.as_bytes())?;
    mcap_corpus::write_corpus(&corpus, &mcap)?;
    csv::write_corpus(&corpus, &dir.join("csv"))?;
    Ok(corpus)
}

fn row(name: &str, m: &Spread, scale: f64, unit: &str) -> String {
    format!(
        "{name:<24} {:>9.2} {:>9.2} {:>9.2} {:>9.2}  {unit}\n",
        m.mean_sd.mean * scale,
        m.mean_sd.sd * scale,
        m.min * scale,
        m.max * scale
    )
}

/// The human-readable form of [`CorpusStats`], with the paper's figures beside ours for a
/// corpus of the paper's words.
pub fn stats_table(s: &CorpusStats, paper_words: bool) -> String {
    let paper = |figure: &str| if paper_words { format!(" (paper: {figure})") } else { String::new() };
    let mut t = format!(
        "{} demonstrations of {} patterns ({} learned, {} unlearned), {} Hz\n\n",
        s.demos, s.patterns, s.learned, s.unlearned, s.sample_hz
    );
    t += &format!("{:<24} {:>9} {:>9} {:>9} {:>9}\n", "", "mean", "sd", "min", "max");
    t += &row("duration", &s.duration_s, 1.0, &format!("s  {}", paper("9.57 +- 1.69")));
    t += &row("samples", &s.samples, 1.0, "");
    let channels: Vec<&str> = s.extents.iter().map(|e| e.channel.as_str()).collect();
    if channels == tvsyn_demos::PLANAR {
        t += &row("word width", &s.extents[0].extent, 100.0, &format!("cm {}", paper("10-15")));
        t += &row("word height", &s.extents[1].extent, 100.0, "cm  (ascender to descender)");
        t += &row("peak pen speed", &s.peak_speed_m_s, 1000.0, "mm/s");
    } else {
        // Channels of unknown units: the values as they are.
        for e in &s.extents {
            t += &row(&format!("extent of {}", e.channel), &e.extent, 1.0, "");
        }
        t += &row("peak speed", &s.peak_speed_m_s, 1.0, "per s");
    }
    t += &format!(
        "\ntrial-to-trial rms distance {:.1} mm within a pattern, {:.1} mm between patterns\n",
        s.rms_same_pattern_m * 1000.0,
        s.rms_other_pattern_m * 1000.0
    );
    t += "\nreadability by the success rule (top 2 of all demos by start-aligned truncated MSE)\n";
    t += &format!("{:<40} {:>14} {:>8}\n", "", "at least one", "both");
    t += &format!(
        "{:<40} {:>13.1}% {:>7.1}%\n",
        "ceiling: pattern mean from each start",
        s.ceiling.at_least_one * 100.0,
        s.ceiling.both * 100.0
    );
    t += &format!(
        "{:<40} {:>13.1}% {:>7.1}%\n",
        "leave-one-out: each demo vs the others",
        s.leave_one_out.at_least_one * 100.0,
        s.leave_one_out.both * 100.0
    );
    t
}
