"""tvsyn: time-varying synergies and synergy-based imitation learning on NumPy arrays.

A demonstration is a float64 array of shape (T, D); a corpus is a list of them with their
patterns and splits. The numbers are the `tvsyn` command line's, bit for bit.
"""

from os import PathLike
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

class TvsynError(Exception):
    """A failure of tvsyn: the message is the command line's (file, line, what was expected)."""

class Corpus:
    """Demonstrations with their patterns ("jqk", "reach", "reach-grasp") and splits.

    The vocabulary is the paper's letters when every pattern is written in them, else the
    symbols in order of appearance with the one-hot task signal; `vocabulary` and
    `encoding` ("scalar", "one-hot", "one-hot-length") choose it."""

    def __init__(
        self,
        positions: Sequence[npt.NDArray[np.float64]],
        patterns: Sequence[str],
        splits: Optional[Sequence[str]] = None,
        dt: float = 0.05,
        channels: Optional[Sequence[str]] = None,
        vocabulary: Optional[Sequence[str]] = None,
        encoding: Optional[str] = None,
    ) -> None: ...
    @property
    def vocabulary(self) -> List[str]: ...
    def __len__(self) -> int: ...
    @property
    def positions(self) -> List[npt.NDArray[np.float64]]:
        """Each demonstration's (T, D) positions (a copy)."""
    @property
    def patterns(self) -> List[str]: ...
    @property
    def splits(self) -> List[str]:
        """"learned" or "unlearned" per demonstration."""
    @property
    def trials(self) -> List[int]: ...
    @property
    def channels(self) -> List[str]: ...
    @property
    def dt(self) -> float: ...
    def save(self, path: Union[str, PathLike]) -> None:
        """An MCAP file where the path ends in .mcap, else a CSV folder."""

class Extraction:
    """Synergies, the fit's R2, every demonstration's encoding and Table 3."""

    @property
    def synergies(self) -> npt.NDArray[np.float64]:
        """(N, K, C), C = 2 D non-negative channels."""
    @property
    def r2(self) -> float: ...
    @property
    def r2_paper(self) -> float: ...
    @property
    def r2_history(self) -> List[float]: ...
    @property
    def seconds(self) -> float:
        """Wall-clock seconds of the library call, without the conversions."""
    @property
    def iterations(self) -> int: ...
    @property
    def converged(self) -> bool: ...
    @property
    def seed(self) -> int: ...
    @property
    def algorithm(self) -> str: ...
    @property
    def metadata(self) -> Dict[str, Any]: ...
    @property
    def table3(self) -> Optional[Dict[str, Any]]: ...
    def activity(self, demo: int) -> npt.NDArray[np.float64]:
        """(T, N): the amplitude at each onset of each synergy."""
    def events(
        self, demo: int
    ) -> Tuple[npt.NDArray[np.uint64], npt.NDArray[np.uint64], npt.NDArray[np.float64]]:
        """(onsets, synergy indices, amplitudes)."""
    def reconstruct(self, demo: int) -> npt.NDArray[np.float64]:
        """(T, C): the non-negative signal the synergies rebuild."""
    def encode(self, corpus: Corpus) -> "Extraction":
        """`corpus` encoded with these synergies held fixed (`tvsyn synergy encode`)."""
    def decode(self, activity: npt.NDArray[np.float64], start: Sequence[float]) -> npt.NDArray[np.float64]:
        """(T, N) activities from `start` through the synergies: the T positions after it, (T, D)."""
    def save(self, path: Union[str, PathLike]) -> None:
        """The synergy file `tvsyn synergy extract --out` writes (what `train` decodes with)."""

class Policy:
    """A trained policy with its card (what it was trained on, how to feed it)."""

    @property
    def card(self) -> Dict[str, Any]: ...
    @property
    def state(self) -> Dict[str, Any]:
        """Epochs done and every epoch's losses."""
    def generate(self, corpus: Corpus) -> Corpus:
        """A word from every demonstration's start, as `tvsyn generate` writes them."""
    def stepper(self, pattern: str, start: Sequence[float]) -> "Stepper":
        """The policy for a real-time loop writing `pattern` from `start`."""

class Stepper:
    """A policy stepped one tick at a time, as `tvsyn serve` answers an arm's controller."""

    def step(self, measured: Sequence[float]) -> npt.NDArray[np.float64]:
        """The measured position in, the next position command out."""
    @property
    def output(self) -> List[float]:
        """The network's last output: activities (proposed) or displacements (baselines)."""

def load_corpus(path: Union[str, PathLike]) -> Corpus:
    """An MCAP file, a CSV folder with index.csv, or a folder with corpus.mcap."""

def synergy_input(
    corpus: Corpus, filter: str = "iir", split: Optional[str] = None
) -> List[npt.NDArray[np.float64]]:
    """Per demonstration: the displacements smoothed by `filter` ("iir", "lowpass", "none")
    in the non-negative form, (T, 2 D)."""

def extract(
    corpus: Corpus,
    n: int,
    k: int,
    seed: int = 0,
    restarts: int = 1,
    update: str = "scaled-gradient",
    refit: bool = False,
    filter: str = "iir",
    threads: int = 2,
) -> Extraction:
    """`tvsyn synergy extract`: N synergies of K samples from the learned demonstrations."""

def load_synergies(path: Union[str, PathLike]) -> Extraction:
    """A synergy file written by `tvsyn synergy extract --out FILE`."""

def success_rates(generated: Corpus, demos: Corpus, rule: str = "at-least-one") -> Dict[str, float]:
    """The paper's top-two rule: "at-least-one" (the paper's reading) or "both"."""

def train(
    corpus: Corpus,
    out: Union[str, PathLike],
    model: str,
    synergies: Optional[Union[str, PathLike]] = None,
    seed: Optional[int] = None,
    epochs: Optional[int] = None,
    lr: Optional[float] = None,
    batch: Optional[int] = None,
    layers: Optional[int] = None,
    hidden: Optional[int] = None,
    offset: Optional[float] = None,
    alpha: Optional[float] = None,
    lr_final: Optional[float] = None,
    mask_padding: bool = False,
    padding: Optional[str] = None,
    checkpoint_every: Optional[int] = None,
    keep_lowest_every: Optional[int] = None,
    validation_every: Optional[int] = None,
    units: Optional[str] = None,
    resume: bool = False,
    threads: Optional[int] = None,
    progress: Optional[Callable[[str, Optional[int], Optional[int], str], None]] = None,
) -> Dict[str, Any]:
    """`tvsyn train` ("proposed" with a synergy file, "baseline-a", "baseline-b"); None keeps
    the command's default. Ctrl-C saves a checkpoint; resume=True goes on exactly."""

def load_policy(path: Union[str, PathLike]) -> Policy: ...

def run_experiment(
    demos: Union[str, PathLike],
    out: Union[str, PathLike],
    profile: str = "quick",
    seeds: Optional[int] = None,
    paper: bool = False,
    jobs: Optional[int] = None,
    progress: Optional[Callable[[str, Optional[int], Optional[int], str], None]] = None,
) -> Dict[str, Any]:
    """`tvsyn experiment` (or `tvsyn reproduce-paper` with paper=True); report.json as a dict."""
