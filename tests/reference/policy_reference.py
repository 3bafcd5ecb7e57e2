"""An independent reference for tvsyn's policies, written in PyTorch from the paper and
method.md section 4 (not from tvsyn's code): the proposed model (LSTM -> Linear ->
softplus(. + offset) -> fixed synergy decoder -> positions) and both baselines
(LSTM -> Linear -> displacements -> positions).

For each model it draws weights and a batch, and writes into one safetensors file:
the weights (named and laid out as tvsyn names them), the batch, and what PyTorch
computes from them: the teacher-forced positions and loss, the gradient of every
parameter, the parameters after one Adam step, and an autoregressive rollout. tvsyn's
test `tests/torch_reference.rs` (crate tvsyn-policy) loads the file and must give the
same numbers.

Run by `cargo xtask torch-reference` (at the paper's sizes), or by hand:
    python3 tests/reference/policy_reference.py --out FILE [--hidden 256 --steps 262 --batch 4]
"""

import argparse
import hashlib
import json

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import save_file


def softplus(x):
    # relu(x) + log(1 + e^-|x|): exact for every x (torch's own switches to x above 20).
    return torch.relu(x) + torch.log1p(torch.exp(-torch.abs(x)))


class Policy(torch.nn.Module):
    """kind: 'proposed', 'baseline-a' or 'baseline-b'. Positions are in model units."""

    def __init__(self, kind, inputs, hidden, layers, m, synergies=None, offset=-6.0, alpha=0.0):
        super().__init__()
        self.kind, self.m, self.offset, self.alpha = kind, m, offset, alpha
        self.lstm = torch.nn.LSTM(inputs, hidden, layers, batch_first=True)
        out = synergies.shape[0] if kind == "proposed" else m
        self.head = torch.nn.Linear(hidden, out)
        if kind == "proposed":
            # The learnable initial state of the paper's implementation (one layer).
            self.h0 = torch.nn.Parameter(torch.zeros(hidden))
            self.c0 = torch.nn.Parameter(torch.zeros(hidden))
            self.register_buffer("synergies", synergies)  # N x K x 2M, fixed

    def initial_state(self, batch):
        layers, hidden = self.lstm.num_layers, self.lstm.hidden_size
        if self.kind == "proposed":
            h = self.h0.expand(layers, batch, hidden).contiguous()
            c = self.c0.expand(layers, batch, hidden).contiguous()
        else:
            h = torch.zeros(layers, batch, hidden, dtype=self.head.weight.dtype)
            c = torch.zeros_like(h)
        return h, c

    def output(self, features):
        y = self.head(features)
        return softplus(y + self.offset) if self.kind == "proposed" else y

    def displacement(self, output):
        """(B, T, out) -> (B, T, M): the causal synergy convolution and phi^-1, or the
        displacement itself."""
        if self.kind != "proposed":
            return output
        n, k, c = self.synergies.shape
        # x~[t] = sum_n sum_tau W_n[tau] gamma_n[t - tau]: conv1d correlates, so the
        # kernel is the synergies reversed in time, with K - 1 zeros of history.
        kernel = self.synergies.flip(1).permute(2, 0, 1)  # (C, N, K)
        x = F.conv1d(output.transpose(1, 2), kernel, padding=k - 1)[:, :, : output.shape[1]]
        x = x.transpose(1, 2)
        return x[..., : self.m] - x[..., self.m :]

    def forward(self, inputs, anchors):
        """Teacher-forced: positions p^[1..=T] from p^[t+1] = p[0] + sum_{tau<=t} dp[tau]."""
        features, _ = self.lstm(inputs, self.initial_state(inputs.shape[0]))
        output = self.output(features)
        positions = anchors[:, None, :] + torch.cumsum(self.displacement(output), dim=1)
        return positions, output

    def loss(self, positions, output, targets):
        loss = torch.mean((positions - targets) ** 2)
        if self.kind == "proposed" and self.alpha != 0.0:
            loss = loss + self.alpha * torch.mean(output)
        return loss

    @torch.no_grad()
    def rollout(self, starts, tasks, steps):
        """Autoregressive: feed back the model's own positions for `steps` steps."""
        batch = starts.shape[0]
        state = self.initial_state(batch)
        p = starts.clone()
        trajectory = [p.clone()]
        history = []  # the activities so far, newest last
        for _ in range(steps):
            x = torch.cat([p, tasks], dim=1)[:, None, :]
            features, state = self.lstm(x, state)
            out = self.output(features[:, 0, :])
            if self.kind == "proposed":
                history.append(out)
                n, k, c = self.synergies.shape
                xt = torch.zeros(batch, c, dtype=p.dtype)
                for tau, gamma in enumerate(reversed(history[-k:])):
                    xt = xt + gamma @ self.synergies[:, tau, :]
                p = p + xt[:, : self.m] - xt[:, self.m :]
            else:
                p = p + out
            trajectory.append(p.clone())
        return torch.stack(trajectory, dim=1)

    def tvsyn_parameters(self):
        """(name, parameter, to tvsyn's layout): tvsyn stores weights as (in x out)."""
        out = []
        for l in range(self.lstm.num_layers):
            t = lambda p: p.t()
            out += [
                (f"lstm.{l}.w_ih", getattr(self.lstm, f"weight_ih_l{l}"), t),
                (f"lstm.{l}.w_hh", getattr(self.lstm, f"weight_hh_l{l}"), t),
                (f"lstm.{l}.b_ih", getattr(self.lstm, f"bias_ih_l{l}"), lambda p: p),
                (f"lstm.{l}.b_hh", getattr(self.lstm, f"bias_hh_l{l}"), lambda p: p),
            ]
            if self.kind == "proposed":
                out += [(f"lstm.{l}.h0", self.h0, lambda p: p), (f"lstm.{l}.c0", self.c0, lambda p: p)]
        out += [("head.weight", self.head.weight, lambda p: p.t()), ("head.bias", self.head.bias, lambda p: p)]
        return out


def draw(kind, args, rng, dtype):
    """A model with weights drawn from `rng` and a batch of smooth trajectories (model
    units, centimetres) with their task signals."""
    layers = 3 if kind == "baseline-b" else 1
    m, task = 2, 3
    synergies = None
    if kind == "proposed":
        w = rng.uniform(0.0, 1.0, (args.n, args.k, 2 * m))
        w /= np.sqrt((w**2).sum(axis=(1, 2), keepdims=True))  # unit norm, as tvsyn's
        synergies = torch.tensor(w, dtype=dtype)
    model = Policy(kind, m + task, args.hidden, layers, m, synergies, args.offset, args.alpha).to(dtype)
    bound = 1.0 / np.sqrt(args.hidden)
    with torch.no_grad():
        for _, p, _ in model.tvsyn_parameters():
            p.copy_(torch.tensor(rng.uniform(-bound, bound, tuple(p.shape)), dtype=dtype))
    b, t = args.batch, args.steps
    time = np.arange(t + 1)[None, :, None] / 20.0
    phase = rng.uniform(0, 6, (b, 1, 2))
    positions = 2.0 * np.sin(0.7 * time + phase) + 0.5 * time * np.array([1.0, 0.1])
    tasks = rng.choice([-1.0, 0.0, 1.0], (b, task))
    p = torch.tensor(positions, dtype=dtype)
    z = torch.tensor(tasks, dtype=dtype)
    inputs = torch.cat([p[:, :-1, :], z[:, None, :].expand(b, t, task)], dim=2)
    return model, inputs, p[:, 1:, :].contiguous(), p[:, 0, :].contiguous(), z


def reference(kind, args, dtype, seed):
    rng = np.random.default_rng(seed)
    model, inputs, targets, anchors, tasks = draw(kind, args, rng, dtype)
    prefix = f"{kind}/{str(dtype).removeprefix('torch.')}"
    named = model.tvsyn_parameters()
    out = {f"{prefix}/weights/{name}": to(p).detach().clone() for name, p, to in named}
    if kind == "proposed":
        out[f"{prefix}/synergies"] = model.synergies.clone()
    out.update({f"{prefix}/inputs": inputs, f"{prefix}/targets": targets, f"{prefix}/anchors": anchors})
    optimizer = torch.optim.Adam([p for _, p, _ in named], lr=args.lr)
    positions, output = model(inputs, anchors)
    loss = model.loss(positions, output, targets)
    loss.backward()
    out[f"{prefix}/positions"] = positions.detach()
    out[f"{prefix}/output"] = output.detach()
    out[f"{prefix}/loss"] = loss.detach().reshape(1)
    for name, p, to in named:
        out[f"{prefix}/grad/{name}"] = to(p.grad).detach().clone()
    optimizer.step()
    for name, p, to in named:
        out[f"{prefix}/adam/{name}"] = to(p).detach().clone()
    # The rollout from the parameters after the step, from the batch's start positions.
    out[f"{prefix}/rollout"] = model.rollout(anchors, tasks, args.rollout_steps)
    out[f"{prefix}/tasks"] = tasks
    return {k: v.contiguous() for k, v in out.items()}


# What a model is drawn with, as opposed to what PyTorch computes from it.
DRAWN = ("weights", "synergies", "inputs", "targets", "anchors", "tasks")


def inputs_sha256(tensors):
    """SHA-256 over the drawn tensors in name order: each name, then its little-endian bytes."""
    h = hashlib.sha256()
    for name in sorted(n for n in tensors if n.split("/")[2] in DRAWN):
        h.update(name.encode())
        values = tensors[name].numpy()
        h.update(values.astype(values.dtype.newbyteorder("<")).tobytes())
    return h.hexdigest()


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--steps", type=int, default=262)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--rollout-steps", type=int, default=262)
    parser.add_argument("--n", type=int, default=4)
    parser.add_argument("--k", type=int, default=25)
    parser.add_argument("--offset", type=float, default=-6.0)
    parser.add_argument("--alpha", type=float, default=0.01)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    tensors = {}
    for i, kind in enumerate(["proposed", "baseline-a", "baseline-b"]):
        for dtype in [torch.float64, torch.float32]:
            tensors.update(reference(kind, args, dtype, args.seed + i))
    metadata = {
        "tvsyn": json.dumps(
            {
                "format": "tvsyn-torch-reference/1",
                "torch": torch.__version__,
                # Provenance: this script's bytes and the drawn weights and batch (tvsyn's
                # test recomputes both, so a fixture left behind by an edited script fails).
                "script_sha256": hashlib.sha256(open(__file__, "rb").read()).hexdigest(),
                "inputs_sha256": inputs_sha256(tensors),
                "seed": args.seed,
                "hidden": args.hidden,
                "steps": args.steps,
                "batch": args.batch,
                "rollout_steps": args.rollout_steps,
                "n": args.n,
                "k": args.k,
                "offset": args.offset,
                "alpha": args.alpha,
                "lr": args.lr,
            }
        )
    }
    save_file(tensors, args.out, metadata=metadata)
    print(f"wrote {args.out}: {len(tensors)} tensors (torch {torch.__version__})")


if __name__ == "__main__":
    main()
