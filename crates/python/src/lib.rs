//! `import tvsyn`: the workspace's corpora, synergy extraction and success rule on NumPy
//! arrays. A demonstration is a float64 array of shape (T, D); a corpus is a list of them
//! with their patterns and splits.
//!
//! Boundary: conversion only. Every number comes from the same library call the `tvsyn`
//! command line makes (`tvsyn_experiment::extraction::fit`, `tvsyn_eval::score`), so the
//! same seed gives the same bits here and there. The calls that compute release the
//! interpreter (`Python::allow_threads`); an input array is copied once, into the
//! library's own type, when a `Corpus` is made.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use tvsyn_decoder::SynergyDecoder;
use tvsyn_demos::preprocess::{self, DisplacementFilter};
use tvsyn_demos::similarity::TopTwoRule;
use tvsyn_demos::{Demonstration, Positions, Split, TaskEncoding, Vocabulary, PLANAR};
use tvsyn_experiment::extraction::{encode_corpus, fit, ExtractOptions};
use tvsyn_experiment::generation::generate_from_every_start;
use tvsyn_experiment::policy_training::{train_policy, TrainRequest};
use tvsyn_experiment::synergy_file::{read_synergies, write_synergies, SynergyMetadata};
use tvsyn_experiment::{Cancel, PolicyCard, Progress, Quiet, Task, Threads};
use tvsyn_policy::{Model, Stepper, TrainState};
use tvsyn_run::{Experiment, ModelKind, Profile};
use tvsyn_synergy::{Encoding, Synergies};

create_exception!(
    tvsyn,
    TvsynError,
    PyException,
    "A failure of tvsyn: the message is the command line's (the file, the line and what was expected)."
);

fn error(e: impl std::fmt::Display) -> PyErr {
    TvsynError::new_err(e.to_string())
}

/// One of a set of names (a model, a profile, an update, a filter), or a ValueError that lists them.
fn by_name<T: std::str::FromStr>(name: &str) -> PyResult<T>
where
    T::Err: std::fmt::Display,
{
    name.parse().map_err(|e: T::Err| PyValueError::new_err(e.to_string()))
}

/// A serde value as the Python object `json.loads` makes of it (dicts, lists, floats).
fn to_python(py: Python<'_>, value: &impl serde::Serialize) -> PyResult<PyObject> {
    let text = serde_json::to_string(value).map_err(error)?;
    Ok(py.import("json")?.call_method1("loads", (text,))?.unbind())
}

/// Rows of `width` values as a (rows, width) float64 array.
fn matrix<'py>(py: Python<'py>, values: &[f64], width: usize) -> PyResult<Bound<'py, PyAny>> {
    let rows = values.len() / width.max(1);
    Ok(PyArray1::from_slice(py, values).reshape([rows, width])?.into_any())
}

/// Demonstrations: positions (T, D) per demonstration, each with its pattern and split
/// ("learned" or "unlearned"; the paper's split of its words where left out), sampled
/// every `dt` seconds. `channels` names the D position channels (default "x", "y" for
/// D = 2). A pattern is a word of the paper's letters ("jqk") or symbols joined by "-"
/// ("reach-grasp"; a single "reach" is one symbol). The vocabulary is the paper's letters
/// when every pattern is written in them, else the symbols in order of appearance, one-hot
/// (`vocabulary` and `encoding`, "scalar", "one-hot" or "one-hot-length", choose it). Trials
/// are numbered per pattern in the order given.
#[pyclass(module = "tvsyn", name = "Corpus", frozen)]
struct Corpus {
    corpus: tvsyn_demos::Corpus,
    /// Where it was read from, or "<arrays>": the synergy file's `demos`.
    source: String,
}

/// The signal synergies are extracted from, per demonstration of `corpus` (of `split` only
/// where given): the displacements, smoothed by `filter` ("iir", "lowpass", "none"), in
/// the non-negative form, a (T, 2 D) array (the positive parts of the D channels, then
/// the negated negative parts).
#[pyfunction]
#[pyo3(signature = (corpus, filter = "iir", split = None))]
fn synergy_input<'py>(
    py: Python<'py>,
    corpus: &Corpus,
    filter: &str,
    split: Option<&str>,
) -> PyResult<Vec<Bound<'py, PyAny>>> {
    let filter: DisplacementFilter = by_name(filter)?;
    let split: Option<Split> = split.map(by_name).transpose()?;
    let picked: Vec<&Demonstration> =
        corpus.corpus.demos().iter().filter(|d| split.is_none_or(|s| d.split == s)).collect();
    let signals: Vec<Vec<f64>> =
        py.allow_threads(|| picked.iter().map(|d| preprocess::synergy_input(&d.positions, d.dt, filter)).collect());
    signals.iter().map(|s| matrix(py, s, 2 * corpus.corpus.dims())).collect()
}

/// The vocabulary `patterns` are written in: the given symbols, or the paper's letters, or
/// every symbol in order of appearance.
fn vocabulary_of(patterns: &[String], symbols: Option<Vec<String>>, encoding: Option<&str>) -> PyResult<Vocabulary> {
    let encoding = match encoding {
        None => None,
        Some("scalar") => Some(TaskEncoding::Scalar),
        Some("one-hot") => Some(TaskEncoding::OneHot),
        Some("one-hot-length") => Some(TaskEncoding::OneHotLength),
        Some(other) => {
            return Err(PyValueError::new_err(format!(
                "unknown task encoding {other:?} (scalar, one-hot or one-hot-length)"
            )))
        }
    };
    let paper = Vocabulary::paper();
    let vocabulary = match symbols {
        Some(symbols) => Vocabulary { symbols, encoding: encoding.unwrap_or(TaskEncoding::OneHot) },
        None if patterns.iter().all(|p| paper.parse(p).is_ok()) => {
            Vocabulary { encoding: encoding.unwrap_or(paper.encoding), ..paper }
        }
        None => {
            let mut symbols: Vec<String> = Vec::new();
            for s in patterns
                .iter()
                .flat_map(|p| p.trim().to_ascii_lowercase().split('-').map(str::to_string).collect::<Vec<_>>())
            {
                if !symbols.contains(&s) {
                    symbols.push(s);
                }
            }
            Vocabulary { symbols, encoding: encoding.unwrap_or(TaskEncoding::OneHot) }
        }
    };
    vocabulary.validate().map_err(error)?;
    Ok(vocabulary)
}

#[pymethods]
impl Corpus {
    #[new]
    #[pyo3(signature = (positions, patterns, splits = None, dt = 0.05, channels = None, vocabulary = None, encoding = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        positions: Vec<PyReadonlyArray2<'_, f64>>,
        patterns: Vec<String>,
        splits: Option<Vec<String>>,
        dt: f64,
        channels: Option<Vec<String>>,
        vocabulary: Option<Vec<String>>,
        encoding: Option<&str>,
    ) -> PyResult<Self> {
        if patterns.len() != positions.len() || splits.as_ref().is_some_and(|s| s.len() != positions.len()) {
            return Err(PyValueError::new_err(format!(
                "{} position arrays, {} patterns and {} splits: give one of each per demonstration",
                positions.len(),
                patterns.len(),
                splits.as_ref().map_or(positions.len(), Vec::len)
            )));
        }
        let vocabulary = vocabulary_of(&patterns, vocabulary, encoding)?;
        let mut demos: Vec<Demonstration> = Vec::with_capacity(positions.len());
        for (i, (array, pattern)) in positions.iter().zip(&patterns).enumerate() {
            let dims = array.shape()[1];
            let channels = match &channels {
                Some(c) => c.clone(),
                None if dims == PLANAR.len() => PLANAR.iter().map(|c| c.to_string()).collect(),
                None => {
                    return Err(PyValueError::new_err(format!(
                        "demonstration {i} has {dims} channels: name them with channels=[...]"
                    )))
                }
            };
            // The one copy: into the library's row-major positions, whatever the layout.
            let values: Vec<f64> = array.as_array().iter().copied().collect();
            let positions = Positions::new(channels, values).map_err(|e| error(format!("demonstration {i}: {e}")))?;
            let pattern = vocabulary.parse(pattern).map_err(|e| error(format!("demonstration {i}: {e}")))?;
            let split = match splits.as_ref().map(|s| s[i].parse::<Split>()) {
                Some(split) => split.map_err(|e| PyValueError::new_err(format!("demonstration {i}: {e}")))?,
                None => pattern.default_split(),
            };
            let trial = 1 + demos.iter().filter(|d| d.pattern == pattern).count() as u32;
            demos.push(Demonstration { pattern, trial, split, dt, positions, provenance: None });
        }
        let corpus = tvsyn_demos::Corpus::with_vocabulary(demos, vocabulary).map_err(error)?;
        Ok(Corpus { corpus, source: "<arrays>".to_string() })
    }

    /// The symbols the patterns are written in.
    #[getter]
    fn vocabulary(&self) -> Vec<String> {
        self.corpus.vocabulary().symbols.clone()
    }

    fn __len__(&self) -> usize {
        self.corpus.len()
    }

    fn __repr__(&self) -> String {
        format!(
            "tvsyn.Corpus({} demonstrations of {} patterns, channels {:?}, dt {} s)",
            self.corpus.len(),
            self.corpus.pattern_set().len(),
            self.corpus.channels(),
            self.corpus.dt()
        )
    }

    /// Each demonstration's positions, a (T, D) float64 array (a copy).
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyAny>>> {
        let dims = self.corpus.dims();
        self.corpus.demos().iter().map(|d| matrix(py, d.positions.values(), dims)).collect()
    }

    #[getter]
    fn patterns(&self) -> Vec<String> {
        self.corpus.demos().iter().map(|d| d.pattern.to_string()).collect()
    }

    #[getter]
    fn splits(&self) -> Vec<String> {
        self.corpus.demos().iter().map(|d| d.split.to_string()).collect()
    }

    #[getter]
    fn trials(&self) -> Vec<u32> {
        self.corpus.demos().iter().map(|d| d.trial).collect()
    }

    #[getter]
    fn channels(&self) -> Vec<String> {
        self.corpus.channels().to_vec()
    }

    #[getter]
    fn dt(&self) -> f64 {
        self.corpus.dt()
    }

    /// Writes the corpus: an MCAP file where `path` ends in ".mcap", else a CSV folder
    /// (index.csv and one file per demonstration), as `tvsyn demos` reads them.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let corpus = &self.corpus;
        py.allow_threads(|| {
            if path.extension().is_some_and(|e| e == "mcap") {
                tvsyn_demos::files::mcap_corpus::write_corpus(corpus, &path)
            } else {
                tvsyn_demos::files::csv::write_corpus(corpus, &path)
            }
        })
        .map_err(error)
    }
}

/// Reads demonstrations: an MCAP file, a CSV folder with index.csv, or a folder with
/// corpus.mcap (what `tvsyn --demos` takes).
#[pyfunction]
fn load_corpus(py: Python<'_>, path: PathBuf) -> PyResult<Corpus> {
    let corpus = py.allow_threads(|| tvsyn_demos::files::load(&path)).map_err(error)?;
    Ok(Corpus { corpus, source: path.display().to_string() })
}

/// Synergies and what they do with the demonstrations: the synergies, the fit's R2, the
/// encoding (onsets and amplitudes) of every demonstration, Table 3.
#[pyclass(module = "tvsyn", name = "Extraction", frozen)]
struct Extraction {
    synergies: Synergies,
    metadata: SynergyMetadata,
    /// Of every demonstration of the corpus, in its order; empty when read from a file.
    encodings: Vec<Encoding>,
    table3: Option<tvsyn_eval::Table3>,
    /// Wall-clock seconds of the library call that made it (0 when read from a file).
    seconds: f64,
}

impl Extraction {
    fn encoding(&self, demo: usize) -> PyResult<&Encoding> {
        self.encodings.get(demo).ok_or_else(|| {
            PyValueError::new_err(format!("no encoding of demonstration {demo} ({} encoded)", self.encodings.len()))
        })
    }
}

/// An encoding's onsets, synergy indices and amplitudes.
type Events<'py> = (Bound<'py, PyArray1<u64>>, Bound<'py, PyArray1<u64>>, Bound<'py, PyArray1<f64>>);

#[pymethods]
impl Extraction {
    fn __repr__(&self) -> String {
        format!(
            "tvsyn.Extraction(N={} K={} C={}, {}, seed {}, R2 {:.4})",
            self.synergies.n(),
            self.synergies.k(),
            self.synergies.channels(),
            self.metadata.algorithm,
            self.metadata.seed,
            self.r2()
        )
    }

    /// The synergies, an (N, K, C) float64 array over the non-negative channels
    /// (C = 2 D: the positive and negative parts of each displacement).
    #[getter]
    fn synergies<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let s = &self.synergies;
        Ok(PyArray1::from_slice(py, s.as_slice()).reshape([s.n(), s.k(), s.channels()])?.into_any())
    }

    /// R2 of the fit at its last iteration (the grand-mean definition the extraction stops by).
    #[getter]
    fn r2(&self) -> f64 {
        self.metadata.r2_grand_mean_history.last().copied().unwrap_or(f64::NAN)
    }

    /// R2 of the fit at its last iteration by the paper's eq. 17.
    #[getter]
    fn r2_paper(&self) -> f64 {
        self.metadata.r2_paper_history.last().copied().unwrap_or(f64::NAN)
    }

    #[getter]
    fn r2_history(&self) -> Vec<f64> {
        self.metadata.r2_grand_mean_history.clone()
    }

    /// Wall-clock seconds of the library call, without the conversions to and from Python.
    #[getter]
    fn seconds(&self) -> f64 {
        self.seconds
    }

    #[getter]
    fn iterations(&self) -> usize {
        self.metadata.iterations
    }

    #[getter]
    fn converged(&self) -> bool {
        self.metadata.converged
    }

    /// The seed of the extraction kept among the restarts.
    #[getter]
    fn seed(&self) -> u64 {
        self.metadata.seed
    }

    /// The synergy update, "+refit" when amplitudes were refitted.
    #[getter]
    fn algorithm(&self) -> String {
        self.metadata.algorithm.to_string()
    }

    /// Everything the synergy file records, as a dict.
    #[getter]
    fn metadata(&self, py: Python<'_>) -> PyResult<PyObject> {
        to_python(py, &self.metadata)
    }

    /// The paper's Table 3 (R2 per pattern, mean and sd over learned and unlearned), a dict;
    /// None for synergies read from a file.
    #[getter]
    fn table3(&self, py: Python<'_>) -> PyResult<PyObject> {
        match &self.table3 {
            Some(t) => to_python(py, t),
            None => Ok(py.None()),
        }
    }

    /// Demonstration `demo`'s activity: a (T, N) array, the amplitude at each onset of each synergy.
    fn activity<'py>(&self, py: Python<'py>, demo: usize) -> PyResult<Bound<'py, PyAny>> {
        let n = self.synergies.n();
        matrix(py, &self.encoding(demo)?.activity(n), n)
    }

    /// Demonstration `demo`'s events: (onsets, synergy indices, amplitudes), three arrays.
    fn events<'py>(&self, py: Python<'py>, demo: usize) -> PyResult<Events<'py>> {
        let events = &self.encoding(demo)?.events;
        Ok((
            PyArray1::from_iter(py, events.iter().map(|e| e.onset as u64)),
            PyArray1::from_iter(py, events.iter().map(|e| e.synergy as u64)),
            PyArray1::from_iter(py, events.iter().map(|e| e.amplitude)),
        ))
    }

    /// Writes the synergies and their metadata as `tvsyn synergy extract --out` does (the
    /// file `train(model="proposed", synergies=...)` decodes with).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        py.allow_threads(|| write_synergies(&path, &self.synergies, &self.metadata)).map_err(error)
    }

    /// Encodes every demonstration of `corpus` with these synergies held fixed, as the
    /// extraction that made them would (`tvsyn synergy encode`): an Extraction of the same
    /// synergies whose encodings, activities and Table 3 are `corpus`'s.
    fn encode(&self, py: Python<'_>, corpus: &Corpus) -> PyResult<Extraction> {
        let demos = &corpus.corpus;
        let started = Instant::now();
        let (encodings, table3) = py
            .allow_threads(|| {
                let (signals, encodings) = encode_corpus(&self.synergies, &self.metadata, demos)?;
                let table3 = tvsyn_eval::table3(demos, &signals, &encodings, &self.synergies);
                Ok::<_, tvsyn_experiment::Error>((encodings, table3))
            })
            .map_err(error)?;
        Ok(Extraction {
            synergies: self.synergies.clone(),
            metadata: self.metadata.clone(),
            encodings,
            table3: Some(table3),
            seconds: started.elapsed().as_secs_f64(),
        })
    }

    /// Decodes an activity series `activity` (T, N) from the position `start` (D values)
    /// through these synergies, as the proposed policy's fixed decoder does: the T positions
    /// after the start, (T, D).
    fn decode<'py>(
        &self,
        py: Python<'py>,
        activity: PyReadonlyArray2<'py, f64>,
        start: Vec<f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (n, m) = (self.synergies.n(), self.synergies.channels() / 2);
        if activity.shape()[1] != n || start.len() != m {
            return Err(PyValueError::new_err(format!(
                "an activity of shape {:?} from a start of {} values: these synergies decode (T, {n}) from {m}",
                activity.shape(),
                start.len()
            )));
        }
        let gamma: Vec<f64> = activity.as_array().iter().copied().collect();
        let decoder = SynergyDecoder::new(self.synergies.clone()).map_err(error)?;
        let positions = py.allow_threads(|| decoder.decode(&gamma, &start));
        matrix(py, &positions, m)
    }

    /// Demonstration `demo`'s non-negative signal as the synergies rebuild it: (T, C).
    fn reconstruct<'py>(&self, py: Python<'py>, demo: usize) -> PyResult<Bound<'py, PyAny>> {
        matrix(py, &self.encoding(demo)?.reconstruct(&self.synergies), self.synergies.channels())
    }
}

/// Extracts N synergies of K samples (20 Hz) from the learned demonstrations of `corpus`
/// and encodes every demonstration with them: `tvsyn synergy extract` with the same
/// options gives the same bits. `update` is one of "gradient" (the paper's),
/// "scaled-gradient" (default), "multiplicative", "least-squares"; `filter` one of "iir"
/// (default), "lowpass", "none"; `restarts` extractions from seeds seed, seed+1, ... keep
/// the one whose encodings write the learned demonstrations closest. Releases the
/// interpreter while it runs.
#[pyfunction]
#[pyo3(signature = (corpus, n, k, seed = 0, restarts = 1, update = "scaled-gradient", refit = false, filter = "iir", threads = 2))]
#[allow(clippy::too_many_arguments)]
fn extract(
    py: Python<'_>,
    corpus: &Corpus,
    n: usize,
    k: usize,
    seed: u64,
    restarts: u64,
    update: &str,
    refit: bool,
    filter: &str,
    threads: usize,
) -> PyResult<Extraction> {
    let mut options = ExtractOptions { restarts, ..ExtractOptions::new(n, k, seed) };
    options.algorithm.update = by_name(update)?;
    options.algorithm.filter = by_name(filter)?;
    options.algorithm.refit = refit;
    options.algorithm.threads = threads;
    let (demos, source) = (&corpus.corpus, corpus.source.as_str());
    let (fitted, seconds) = py.allow_threads(|| {
        let started = Instant::now();
        (fit(demos, source, &options, &Quiet), started.elapsed().as_secs_f64())
    });
    let fitted = fitted.map_err(error)?;
    Ok(Extraction {
        synergies: fitted.synergies,
        metadata: fitted.metadata,
        encodings: fitted.encodings,
        table3: Some(fitted.table3),
        seconds,
    })
}

/// Reads a synergy file (`tvsyn synergy extract --out FILE`): its synergies and metadata
/// (no encodings: `Extraction.activity` needs an extraction made here).
#[pyfunction]
fn load_synergies(py: Python<'_>, path: PathBuf) -> PyResult<Extraction> {
    let (synergies, metadata) = py.allow_threads(|| read_synergies(&path)).map_err(error)?;
    Ok(Extraction { synergies, metadata, encodings: Vec::new(), table3: None, seconds: 0.0 })
}

/// The paper's success rule: each generated word (its commanded pattern and split in
/// `generated`) against every demonstration of `demos` by mean squared position error;
/// a success when its own pattern is among the two nearest ("at-least-one", the paper's
/// reading) or both nearest are its own ("both"). Returns the rates in percent with the
/// counts they are out of, a dict.
#[pyfunction]
#[pyo3(signature = (generated, demos, rule = "at-least-one"))]
fn success_rates(py: Python<'_>, generated: &Corpus, demos: &Corpus, rule: &str) -> PyResult<PyObject> {
    let rule = match rule {
        "at-least-one" => TopTwoRule::AtLeastOne,
        "both" => TopTwoRule::Both,
        other => return Err(PyValueError::new_err(format!("unknown rule {other:?} (at-least-one or both)"))),
    };
    let (generated, demos) = (&generated.corpus, &demos.corpus);
    let rates = py.allow_threads(|| tvsyn_eval::success_rates(&tvsyn_eval::score(generated, demos), rule));
    to_python(py, &rates)
}

/// Progress for a Python callable `progress(task, position, total, message)` (`total`
/// None where unknown; a plain message comes as task "message"), and Ctrl-C: at every
/// report on the main thread the interpreter's signals are checked, and a
/// KeyboardInterrupt cancels the work, to be raised when the call returns.
struct Reporter<'a> {
    callback: Option<Py<PyAny>>,
    cancel: &'a AtomicBool,
    raised: Mutex<Option<PyErr>>,
}

struct ReporterTask<'r, 'a> {
    reporter: &'r Reporter<'a>,
    name: String,
    len: Option<u64>,
}

impl<'a> Reporter<'a> {
    fn new(callback: Option<Py<PyAny>>, cancel: &'a AtomicBool) -> Self {
        Reporter { callback, cancel, raised: Mutex::new(None) }
    }

    fn report(&self, task: &str, position: Option<u64>, total: Option<u64>, message: &str) {
        Python::with_gil(|py| {
            let answer = py.check_signals().and_then(|()| match &self.callback {
                Some(callback) => callback.call1(py, (task, position, total, message)).map(drop),
                None => Ok(()),
            });
            if let Err(e) = answer {
                self.cancel.store(true, Ordering::SeqCst);
                self.raised.lock().unwrap_or_else(|p| p.into_inner()).get_or_insert(e);
            }
        });
    }

    /// The exception a callback or Ctrl-C raised during the work, if any.
    fn raised(self) -> Option<PyErr> {
        self.raised.into_inner().unwrap_or_else(|p| p.into_inner())
    }
}

impl Progress for Reporter<'_> {
    fn message(&self, line: &str) {
        self.report("message", None, None, line);
    }

    fn task(&self, name: &str, len: Option<u64>) -> Box<dyn Task + '_> {
        Box::new(ReporterTask { reporter: self, name: name.to_string(), len })
    }
}

impl Task for ReporterTask<'_, '_> {
    fn set(&self, position: u64, message: &str) {
        self.reporter.report(&self.name, Some(position), self.len, message);
    }
}

/// Runs `work` without the interpreter, its progress to `progress` and Ctrl-C cancelling it;
/// an exception the callable or Ctrl-C raised meanwhile comes before the work's own error.
fn reported<T, E: std::fmt::Display + Send>(
    py: Python<'_>,
    progress: Option<Py<PyAny>>,
    work: impl FnOnce(&Reporter<'_>, Cancel<'_>) -> Result<T, E> + Send,
) -> PyResult<T>
where
    T: Send,
{
    let cancel = AtomicBool::new(false);
    let reporter = Reporter::new(progress, &cancel);
    let done = py.allow_threads(|| work(&reporter, Cancel::new(&cancel)));
    if let Some(raised) = reporter.raised() {
        return Err(raised);
    }
    done.map_err(error)
}

/// Trains the proposed policy (`model="proposed"`, with a synergy file) or a baseline
/// (`"baseline-a"`, `"baseline-b"`) on the learned demonstrations of `corpus`, validating on
/// the unlearned ones, into the folder `out` (checkpoint.safetensors, log.csv, loss.png):
/// `tvsyn train`, whose defaults every argument left as None keeps. `progress`, a callable,
/// gets `(task, position, total, message)` at every epoch. Ctrl-C (KeyboardInterrupt)
/// saves a checkpoint and is raised; `resume=True` then goes on exactly where it stopped.
/// Returns the training's state (epochs done, every epoch's losses) and where it is.
#[pyfunction]
#[pyo3(signature = (
    corpus, out, model, synergies = None, seed = None, epochs = None, lr = None, batch = None, layers = None,
    hidden = None, offset = None, alpha = None, lr_final = None, mask_padding = false, padding = None,
    checkpoint_every = None, keep_lowest_every = None, validation_every = None, units = None, resume = false,
    threads = None, progress = None
))]
#[allow(clippy::too_many_arguments)]
fn train(
    py: Python<'_>,
    corpus: &Corpus,
    out: PathBuf,
    model: &str,
    synergies: Option<PathBuf>,
    seed: Option<u64>,
    epochs: Option<usize>,
    lr: Option<f64>,
    batch: Option<usize>,
    layers: Option<usize>,
    hidden: Option<usize>,
    offset: Option<f64>,
    alpha: Option<f64>,
    lr_final: Option<f64>,
    mask_padding: bool,
    padding: Option<&str>,
    checkpoint_every: Option<usize>,
    keep_lowest_every: Option<usize>,
    validation_every: Option<usize>,
    units: Option<String>,
    resume: bool,
    threads: Option<usize>,
    progress: Option<Py<PyAny>>,
) -> PyResult<PyObject> {
    let kind: ModelKind = by_name(model)?;
    let d = TrainRequest::new(kind, out);
    let request = TrainRequest {
        synergies,
        seed: seed.unwrap_or(d.seed),
        epochs,
        lr,
        batch,
        layers,
        hidden,
        offset: offset.unwrap_or(d.offset),
        alpha: alpha.unwrap_or(d.alpha),
        lr_final,
        mask_padding,
        padding: match padding {
            Some(p) => by_name(p)?,
            None => d.padding,
        },
        checkpoint_every: checkpoint_every.unwrap_or(d.checkpoint_every),
        keep_lowest_every: keep_lowest_every.unwrap_or(d.keep_lowest_every),
        validation_every: validation_every.unwrap_or(d.validation_every),
        units: units.unwrap_or(d.units.clone()),
        resume,
        ..d
    };
    let (demos, source) = (&corpus.corpus, corpus.source.as_str());
    let outcome = reported(py, progress, |reporter, cancel| {
        let run = || train_policy(&request, demos, source, reporter, cancel);
        match threads {
            Some(n) => tvsyn_policy::ThreadBudget::new(n).enter(run),
            None => run(),
        }
    })?;
    let dict = PyDict::new(py);
    dict.set_item("state", to_python(py, &outcome.state)?)?;
    dict.set_item("epochs", outcome.epochs)?;
    dict.set_item("stopped", outcome.stopped)?;
    dict.set_item("ms_per_step", outcome.ms_per_step)?;
    dict.set_item("checkpoint", outcome.checkpoint)?;
    dict.set_item("log", outcome.log)?;
    Ok(dict.into_any().unbind())
}

/// A trained policy read from its folder (or checkpoint file), with its card: what it was
/// trained on and how to feed it.
#[pyclass(module = "tvsyn", name = "Policy", frozen)]
struct Policy {
    model: Arc<Model>,
    card: PolicyCard,
    state: TrainState,
}

#[pymethods]
impl Policy {
    fn __repr__(&self) -> String {
        let c = &self.model.config;
        format!(
            "tvsyn.Policy({:?}, {} x {} LSTM, {} epochs trained)",
            c.kind, c.layers, c.hidden, self.state.epochs_done
        )
    }

    /// The policy's card, a dict: its model, task vocabulary, channels, units, synergies.
    #[getter]
    fn card(&self, py: Python<'_>) -> PyResult<PyObject> {
        to_python(py, &self.card)
    }

    /// Its training's state: epochs done and every epoch's losses.
    #[getter]
    fn state(&self, py: Python<'_>) -> PyResult<PyObject> {
        to_python(py, &self.state)
    }

    /// Writes a word from the start of every demonstration of `corpus` (the policy's
    /// autoregressive rollout, as `tvsyn generate` does), each as long as the longest
    /// demonstration: a Corpus of the words, each with its commanded pattern and split.
    fn generate(&self, py: Python<'_>, corpus: &Corpus) -> PyResult<Corpus> {
        let (model, card, demos) = (&*self.model, &self.card, &corpus.corpus);
        let words = py
            .allow_threads(|| {
                card.check_corpus(demos, &corpus.source)?;
                generate_from_every_start(model, card, demos)
            })
            .map_err(error)?;
        Ok(Corpus { corpus: words, source: "<generated>".to_string() })
    }

    /// The policy for a real-time loop writing `pattern` (in the card's vocabulary) from
    /// `start` (D values, in the card's units): each `step` takes the measured position
    /// and returns the next command, as `tvsyn serve` answers an arm's controller.
    fn stepper(&self, pattern: &str, start: Vec<f64>) -> PyResult<PolicyStepper> {
        let pattern = self.card.pattern(pattern).map_err(error)?;
        let stepper = Stepper::new(self.model.clone(), &start, self.card.task_signal(&pattern)).map_err(error)?;
        Ok(PolicyStepper(Mutex::new(stepper)))
    }
}

/// A policy stepped one tick at a time (`Policy.stepper`).
#[pyclass(module = "tvsyn", name = "Stepper", frozen)]
struct PolicyStepper(Mutex<Stepper<Arc<Model>>>);

#[pymethods]
impl PolicyStepper {
    /// Takes the measured position (D values) and returns the next position command.
    fn step<'py>(&self, py: Python<'py>, measured: Vec<f64>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let command = py.allow_threads(|| self.0.lock().unwrap_or_else(|p| p.into_inner()).step(&measured));
        Ok(PyArray1::from_vec(py, command.map_err(error)?))
    }

    /// The last output of the network: synergy activities (proposed) or displacements in
    /// the model's units (baselines).
    #[getter]
    fn output(&self) -> Vec<f64> {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).output().to_vec()
    }
}

/// Reads a trained policy: a folder `tvsyn train --out` or the pipeline wrote, or its checkpoint.
#[pyfunction]
fn load_policy(py: Python<'_>, path: PathBuf) -> PyResult<Policy> {
    let loaded = py.allow_threads(|| tvsyn_experiment::load_policy(&path)).map_err(error)?;
    Ok(Policy { model: Arc::new(loaded.model), card: loaded.card, state: loaded.state })
}

/// The whole pipeline on the demonstrations at `demos` (`tvsyn experiment`): synergies,
/// the models of the profile ("smoke", "regression", "quick", "long", "paper"), their
/// autoregressive evaluation, the robot's where the positions are pen paths, report.md and
/// report.json in `out`. `paper=True` is `tvsyn reproduce-paper`: the paper's words, its
/// numbers beside ours. Cached and resumable like the command; `jobs` trainings side by
/// side (the command's default where None); `progress` and Ctrl-C as in `train`. Returns
/// the report, a dict (report.json's content).
#[pyfunction]
#[pyo3(signature = (demos, out, profile = "quick", seeds = None, paper = false, jobs = None, progress = None))]
#[allow(clippy::too_many_arguments)]
fn run_experiment(
    py: Python<'_>,
    demos: PathBuf,
    out: PathBuf,
    profile: &str,
    seeds: Option<usize>,
    paper: bool,
    jobs: Option<usize>,
    progress: Option<Py<PyAny>>,
) -> PyResult<PyObject> {
    let profile: Profile = by_name(profile)?;
    let experiment = Experiment { seeds, out: Some(out), paper_task: paper, ..Experiment::new(profile, demos) };
    let threads = Threads::from_env(jobs);
    let report =
        reported(py, progress, |reporter, cancel| tvsyn_experiment::run(&experiment, &threads, reporter, cancel))?;
    to_python(py, &report)
}

#[pymodule]
fn tvsyn(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("TvsynError", m.py().get_type::<TvsynError>())?;
    m.add_class::<Corpus>()?;
    m.add_class::<Extraction>()?;
    m.add_function(wrap_pyfunction!(load_corpus, m)?)?;
    m.add_function(wrap_pyfunction!(synergy_input, m)?)?;
    m.add_function(wrap_pyfunction!(extract, m)?)?;
    m.add_function(wrap_pyfunction!(load_synergies, m)?)?;
    m.add_function(wrap_pyfunction!(success_rates, m)?)?;
    m.add_class::<Policy>()?;
    m.add_class::<PolicyStepper>()?;
    m.add_function(wrap_pyfunction!(train, m)?)?;
    m.add_function(wrap_pyfunction!(load_policy, m)?)?;
    m.add_function(wrap_pyfunction!(run_experiment, m)?)?;
    Ok(())
}
