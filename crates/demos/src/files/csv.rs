//! The CSV folder form: `index.csv` with columns `file,pattern,trial` and optional
//! `split` (learned|unlearned; Table 1 when absent), one file per demonstration with
//! header `t,x,y` for a pen on paper (seconds, metres, any sample rate, any column
//! order) or `t,<channel>,...` for D channels (`t,x,y,z`, `t,q1,...,q7`: every file of
//! a folder has the same channels, in any order), and, for patterns
//! in another vocabulary than the paper's j, q, k, `vocabulary.json` beside the index
//! (`{"symbols": [...], "encoding": "one-hot" | "scalar"}`, one-hot when absent). Loading
//! resamples to 20 Hz. Blank lines and lines starting with `#` are skipped.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use crate::preprocess::resample;
use crate::{Corpus, Demonstration, Error, Positions, Provenance, Split, Vocabulary, PLANAR, SAMPLE_PERIOD};
use tvsyn_files::write_atomically;

pub const INDEX: &str = "index.csv";
pub const VOCABULARY: &str = "vocabulary.json";

/// Reads a vocabulary file (`vocabulary.json`: `{"symbols": [...], "encoding": ...}`).
pub fn read_vocabulary(path: &Path) -> Result<Vocabulary, Error> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let vocabulary: Vocabulary = serde_json::from_str(&text).map_err(|e| Error::Parse {
        path: path.to_path_buf(),
        line: e.line(),
        message: format!("{e} (expected {{\"symbols\": [\"name\", ...], \"encoding\": \"one-hot\" or \"scalar\"}})"),
    })?;
    vocabulary.validate().map_err(|e| e.in_file(path))?;
    Ok(vocabulary)
}

/// Data rows of a CSV file: (line number, fields), after checking the header has
/// `required` columns (and maybe `optional` ones). Returns the column positions.
struct Table {
    columns: Vec<Option<usize>>,
    /// The header's column names and its line.
    names: Vec<String>,
    header_line: usize,
    rows: Vec<(usize, Vec<String>)>,
}

fn read_table(path: &Path, required: &[&str], optional: &[&str]) -> Result<Table, Error> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines =
        text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let Some((header_line, header)) = lines.next() else {
        return Err(Error::file(path, format!("empty file: expected a header with columns {}", required.join(","))));
    };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let position = |name: &str| names.iter().position(|n| n.eq_ignore_ascii_case(name));
    let mut columns = Vec::new();
    for name in required {
        match position(name) {
            Some(i) => columns.push(Some(i)),
            None => {
                return Err(Error::Parse {
                    path: path.into(),
                    line: header_line,
                    message: format!("missing column {name:?} (header is {header:?}, expected {})", required.join(",")),
                })
            }
        }
    }
    columns.extend(optional.iter().map(|name| position(name)));
    let rows = lines
        .map(|(line, l)| {
            let fields: Vec<String> = l.split(',').map(|f| f.trim().to_string()).collect();
            if fields.len() != names.len() {
                return Err(Error::Parse {
                    path: path.into(),
                    line,
                    message: format!("{} fields, but the header has {}", fields.len(), names.len()),
                });
            }
            Ok((line, fields))
        })
        .collect::<Result<_, _>>()?;
    Ok(Table { columns, names: names.iter().map(|n| n.to_string()).collect(), header_line, rows })
}

fn parse_number(path: &Path, line: usize, column: &str, field: &str) -> Result<f64, Error> {
    match field.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(v) => {
            Err(Error::Parse { path: path.into(), line, message: format!("{column} is {v}, expected a finite number") })
        }
        Err(_) => {
            Err(Error::Parse { path: path.into(), line, message: format!("{column} is {field:?}, expected a number") })
        }
    }
}

/// Reads one `t,<channel>,...` file and resamples it onto the 20 Hz grid starting at its
/// first time. The channels are the header's other columns, in its order (a pen's `x`
/// and `y` always as x, y), or in the order of `expected`, which the header must hold
/// exactly (the channels of a folder's first file).
pub fn read_trajectory(path: &Path, expected: Option<&[String]>) -> Result<(Positions, Option<f64>), Error> {
    let table = read_table(path, &["t"], &[])?;
    let ct = table.columns[0].unwrap();
    let mut channels: Vec<(usize, String)> =
        table.names.iter().cloned().enumerate().filter(|&(c, _)| c != ct).collect();
    if channels.len() == 2 && PLANAR.iter().all(|p| channels.iter().any(|(_, c)| c.eq_ignore_ascii_case(p))) {
        channels.sort_by_key(|(_, c)| c.to_ascii_lowercase());
    }
    for (_, c) in channels.iter_mut() {
        *c = c.to_ascii_lowercase();
    }
    let header_error = |message: String| Error::Parse { path: path.into(), line: table.header_line, message };
    if let Some(expected) = expected {
        let place = |c: &String| expected.iter().position(|e| e == c);
        if channels.len() != expected.len() || channels.iter().any(|(_, c)| place(c).is_none()) {
            let names: Vec<&str> = channels.iter().map(|(_, c)| c.as_str()).collect();
            return Err(header_error(format!(
                "channels {} differ from the folder's first file's {}: every demonstration of a corpus has the same channels",
                names.join(","),
                expected.join(",")
            )));
        }
        channels.sort_by_key(|(_, c)| place(c));
    }
    let names: Vec<String> = channels.iter().map(|(_, c)| c.clone()).collect();
    crate::check_channels(&names)
        .map_err(|e| header_error(format!("{e} (expected a header t,x,y or t,<channel>,...)")))?;
    let mut times: Vec<f64> = Vec::with_capacity(table.rows.len());
    let mut values = Vec::with_capacity(table.rows.len() * names.len());
    for (line, fields) in &table.rows {
        let t = parse_number(path, *line, "t", &fields[ct])?;
        if let Some(&prev) = times.last() {
            if t <= prev {
                return Err(Error::Parse {
                    path: path.into(),
                    line: *line,
                    message: format!("time {t} does not increase (previous {prev})"),
                });
            }
        }
        times.push(t);
        for (c, name) in &channels {
            values.push(parse_number(path, *line, name, &fields[*c])?);
        }
    }
    if times.len() < crate::MIN_SAMPLES {
        return Err(Error::file(
            path,
            format!("{} samples, fewer than the {} a demonstration needs", times.len(), crate::MIN_SAMPLES),
        ));
    }
    let rate = (times.len() - 1) as f64 / (times[times.len() - 1] - times[0]);
    let resampled = resample(&times, &values, names.len(), SAMPLE_PERIOD).map_err(|e| e.in_file(path))?;
    let positions = Positions::new(names, resampled).map_err(|e| e.in_file(path))?;
    Ok((positions, Some(rate)))
}

/// Reads a CSV folder.
pub fn read_corpus(dir: &Path) -> Result<Corpus, Error> {
    let index = dir.join(INDEX);
    // The folder's vocabulary file, or the paper's letters.
    let vocabulary_file = dir.join(VOCABULARY);
    let vocabulary = if vocabulary_file.exists() { read_vocabulary(&vocabulary_file)? } else { Vocabulary::paper() };
    let table = read_table(&index, &["file", "pattern", "trial"], &["split"])?;
    let mut demos: Vec<Demonstration> = Vec::with_capacity(table.rows.len());
    for (line, fields) in &table.rows {
        let at = |message: String| Error::Parse { path: index.clone(), line: *line, message };
        let file = &fields[table.columns[0].unwrap()];
        let pattern = vocabulary.parse(&fields[table.columns[1].unwrap()]).map_err(|e| at(e.to_string()))?;
        let trial_text = &fields[table.columns[2].unwrap()];
        let trial: u32 =
            trial_text.parse().map_err(|_| at(format!("trial is {trial_text:?}, expected a whole number")))?;
        let split = match table.columns[3].map(|c| fields[c].as_str()).filter(|s| !s.is_empty()) {
            Some(s) => s.parse::<Split>().map_err(|e| at(e.to_string()))?,
            None => pattern.default_split(),
        };
        let path = dir.join(file);
        if !path.is_file() {
            return Err(at(format!("file {file:?} does not exist in {}", dir.display())));
        }
        let (positions, capture_hz) = read_trajectory(&path, demos.first().map(|d| d.positions.channels()))?;
        demos.push(Demonstration {
            pattern,
            trial,
            split,
            dt: SAMPLE_PERIOD,
            positions,
            provenance: Some(Provenance { source: path.display().to_string(), capture_hz, ..Provenance::default() }),
        });
    }
    Corpus::with_vocabulary(demos, vocabulary).map_err(|e| e.in_file(&index))
}

/// The file name a demonstration gets in a CSV folder: `jqk_2.csv`.
pub fn demo_file_name(d: &Demonstration) -> PathBuf {
    PathBuf::from(format!("{}_{}.csv", d.pattern, d.trial))
}

/// Writes a corpus as a CSV folder. Each file is written atomically and `index.csv`
/// last, so an interrupted export never looks like a complete corpus.
pub fn write_corpus(corpus: &Corpus, dir: &Path) -> Result<(), Error> {
    let mut index = String::from("file,pattern,trial,split\n");
    for d in corpus.demos() {
        let name = demo_file_name(d);
        let mut text = String::with_capacity(d.len() * 48);
        let _ = writeln!(text, "t,{}", d.positions.channels().join(","));
        for (k, p) in d.positions.iter().enumerate() {
            // `{}` prints the shortest decimal that reads back to the same f64.
            let _ = write!(text, "{}", k as f64 * d.dt);
            for v in p {
                let _ = write!(text, ",{v}");
            }
            text.push('\n');
        }
        let path = dir.join(&name);
        write_atomically(&path, |w| w.write_all(text.as_bytes()).map_err(|e| Error::io(&path, e)))?;
        let _ = writeln!(index, "{},{},{},{}", name.display(), d.pattern, d.trial, d.split);
    }
    if !corpus.vocabulary().is_paper() {
        let text = serde_json::to_string_pretty(corpus.vocabulary()).expect("a vocabulary serialises") + "\n";
        tvsyn_files::write_bytes(&dir.join(VOCABULARY), text.as_bytes())?;
    }
    let path = dir.join(INDEX);
    write_atomically(&path, |w| w.write_all(index.as_bytes()).map_err(|e| Error::io(&path, e)))
}
