//! `tvsyn demos ...`

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use tvsyn_demos::files::{self, csv, mcap_corpus};
use tvsyn_demos::stats::CorpusStats;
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
        DemosCommand::Generate { task, seed, trials, out, force } => {
            let corpus = match task {
                Task::Handwriting => {
                    let d = SynthConfig::default();
                    let trials_per_pattern = trials.unwrap_or(d.trials_per_pattern);
                    let config = SynthConfig { seed: seed.unwrap_or(d.seed), trials_per_pattern, ..d };
                    let corpus = synth::generate_corpus(&config)?;
                    files::write_generated(&corpus, &config, &out, force).map(|()| corpus)
                }
                Task::ToolPaths if trials.is_some() => {
                    bail!("--trials sets the handwriting's trials; the tool paths draw 2 to 4 trials per pattern")
                }
                Task::ToolPaths => {
                    let config =
                        ToolConfig { seed: seed.unwrap_or(ToolConfig::default().seed), ..ToolConfig::default() };
                    let corpus = synth::tool::generate_corpus(&config)?;
                    files::write_generated(&corpus, &config, &out, force).map(|()| corpus)
                }
            }?;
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
                print!("{}", tvsyn_experiment::summary::stats_table(&stats, corpus.vocabulary().is_paper()));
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
