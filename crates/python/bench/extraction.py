"""N4 K25 synergy extraction on the committed corpus, three ways in one run:

- tvsyn from Python: the wall time of `tvsyn.extract` against the time of the library call
  inside it (`Extraction.seconds`): the cost of the binding (conversions, the interpreter);
- the authors' extraction (kyo-kutsuzawa/synergy-based-imitation-learning,
  src/synergy_extraction/timevarying.py, imported unmodified from --authors) on the same
  non-negative signals, in centimetres as their code takes them, with their absolute
  amplitude threshold and step (1e-3): its matching pursuit, R2 and synergy update per
  iteration, beside tvsyn's paper gradient (`update="gradient"`, the same algorithm).

    python crates/python/bench/extraction.py --authors PATH/src/synergy_extraction
"""

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import tvsyn

ROOT = Path(__file__).resolve().parents[3]


def binding_overhead(corpus, runs):
    walls, inside = [], []
    for _ in range(runs):
        started = time.perf_counter()
        ex = tvsyn.extract(corpus, 4, 25, seed=0)
        walls.append(time.perf_counter() - started)
        inside.append(ex.seconds)
    wall, rust = statistics.median(walls), statistics.median(inside)
    print(f"tvsyn.extract N4 K25 (median of {runs}): {wall * 1e3:.1f} ms from Python, {rust * 1e3:.1f} ms in the "
          f"library call: the binding adds {100 * (wall - rust) / rust:.2f} %")


def authors_iterations(timevarying, signals, iterations):
    """Their extraction loop (extract.py's main), on `signals`, for `iterations` iterations."""
    rng = np.random.default_rng(0)
    synergies = rng.uniform(0.0, 1.0, (4, 25, signals[0].shape[1]))
    seconds = []
    for _ in range(iterations):
        started = time.perf_counter()
        delays, amplitude = timevarying.match_synergies(signals, synergies, 70, int(25 * 0.5))
        r2 = timevarying.compute_R2(signals, synergies, amplitude, delays)
        synergies = timevarying.update_synergies(signals, synergies, amplitude, delays, 0.001)
        seconds.append(time.perf_counter() - started)
    return seconds, r2


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--demos", default=ROOT / "datasets" / "jqk-synthetic", type=Path)
    parser.add_argument("--authors", type=Path, help="their src/synergy_extraction folder")
    parser.add_argument("--runs", default=5, type=int)
    parser.add_argument("--authors-iterations", default=2, type=int)
    args = parser.parse_args()
    corpus = tvsyn.load_corpus(args.demos)
    binding_overhead(corpus, args.runs)
    if args.authors is None:
        return
    sys.path.insert(0, str(args.authors))
    import timevarying

    ours = tvsyn.extract(corpus, 4, 25, seed=0, update="gradient", threads=1)
    per_iteration = ours.metadata["seconds"] / ours.iterations
    signals = [100.0 * s for s in tvsyn.synergy_input(corpus, split="learned")]
    seconds, r2 = authors_iterations(timevarying, signals, args.authors_iterations)
    theirs = statistics.median(seconds)
    print(f"one extraction iteration on the {len(signals)} learned demonstrations: tvsyn (paper gradient, one "
          f"thread) {per_iteration * 1e3:.2f} ms ({ours.iterations} iterations to converge, "
          f"{ours.metadata['seconds']:.2f} s); the authors' timevarying.py {theirs:.2f} s "
          f"(median of {len(seconds)}; R2 {r2:.3f} after them): {theirs / per_iteration:.0f} x")


if __name__ == "__main__":
    main()
