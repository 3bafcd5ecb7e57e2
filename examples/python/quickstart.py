"""From demonstrations to a written word in a minute: extract synergies, train the proposed
policy briefly, generate every word, score them and (with matplotlib) draw them.

    python examples/python/quickstart.py [--epochs 150] [--out target/quickstart]

A minute of training writes above chance, not the paper's rates: `tvsyn reproduce-paper`
(or tvsyn.run_experiment) runs the schedules that reach them."""

import argparse
from pathlib import Path

import tvsyn

ROOT = Path(__file__).resolve().parents[2]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--demos", default=ROOT / "datasets" / "jqk-synthetic", type=Path)
    parser.add_argument("--epochs", default=150, type=int)
    parser.add_argument("--out", default=ROOT / "target" / "quickstart", type=Path)
    args = parser.parse_args()

    corpus = tvsyn.load_corpus(args.demos)
    print(corpus)
    extraction = tvsyn.extract(corpus, n=4, k=25, seed=0)
    print(extraction, "Table 3 learned:", extraction.table3["learned_paper"])
    args.out.mkdir(parents=True, exist_ok=True)
    synergies = args.out / "n4k25.safetensors"
    extraction.save(synergies)

    def progress(task, position, total, message):
        if task != "message" and total and position % 25 == 0:
            print(f"  {task}: epoch {position} of {total}: {message}")

    # A second run goes on from the first one's checkpoint (nothing to do at the same epochs).
    resume = (args.out / "policy" / "checkpoint.safetensors").exists()
    outcome = tvsyn.train(
        corpus, args.out / "policy", "proposed", synergies=synergies, epochs=args.epochs, lr=1e-3, alpha=0.01,
        resume=resume, progress=progress,
    )
    print(f"trained {outcome['state']['epochs_done']} epochs, {outcome['ms_per_step']:.1f} ms a step")
    words = tvsyn.load_policy(args.out / "policy").generate(corpus)
    rates = tvsyn.success_rates(words, corpus)
    chance = 100 * 2 / len(set(corpus.patterns))
    print(f"success: learned {rates['learned']:.1f} %, unlearned {rates['unlearned']:.1f} %, "
          f"total {rates['total']:.1f} % (chance about {chance:.1f} %)")

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no figure")
        return
    figure, axes = plt.subplots(3, 9, figsize=(18, 6), sharex=True, sharey=True)
    seen = []
    for demo, word, pattern in zip(corpus.positions, words.positions, corpus.patterns):
        if pattern in seen:
            continue
        ax = axes.flat[len(seen)]
        seen.append(pattern)
        ax.plot(demo[:, 0], demo[:, 1], color="0.7")
        ax.plot(word[:, 0], word[:, 1], color="C0")
        ax.set_title(pattern)
        ax.set_aspect("equal")
    figure.savefig(args.out / "words.png", dpi=80)
    print("wrote", args.out / "words.png")


if __name__ == "__main__":
    main()
