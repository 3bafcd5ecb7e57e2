"""The PyTorch side of `cargo xtask bench`: one training step (forward, loss, backward,
Adam) of the reference models of policy_reference.py, at the benchmark's sizes, timed
as tvsyn's benchmark times its own (the median of repeats after a warm-up). Prints one
JSON object: {"torch": version, "threads": n, "steps": [{"model", "batch", "ms"}]}.

    python3 tests/reference/policy_bench.py [--threads 2] [--samples 190]
"""

import argparse
import json
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from policy_reference import draw  # noqa: E402


def median_ms(step, budget=3.0):
    step()
    times = []
    start = time.perf_counter()
    while len(times) < 3 or (time.perf_counter() - start < budget and len(times) < 25):
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    return 1e3 * sorted(times)[len(times) // 2]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=os.cpu_count())
    parser.add_argument("--samples", type=int, default=190)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = []
    for kind, name in [("proposed", "Proposed"), ("baseline-b", "BaselineB")]:
        for batch in [4, 48]:
            sizes = argparse.Namespace(
                hidden=256, steps=args.samples, batch=batch, n=4, k=25, offset=-6.0, alpha=0.1, lr=1e-4
            )
            model, inputs, targets, anchors, _ = draw(kind, sizes, np.random.default_rng(0), torch.float32)
            optimizer = torch.optim.Adam(model.parameters(), lr=sizes.lr)

            def step():
                optimizer.zero_grad()
                positions, output = model(inputs, anchors)
                model.loss(positions, output, targets).backward()
                optimizer.step()

            results.append({"model": name, "batch": batch, "ms": median_ms(step)})
    print(json.dumps({"torch": torch.__version__, "threads": args.threads, "steps": results}))


if __name__ == "__main__":
    main()
