#!/usr/bin/env python3
"""PyTorch reference of the reward-trainer bench (`cargo bench -p dropj-reward-trainer --bench
reward`): the preference ensemble of the original DROPJ code (reward_model_pref.py
RewardModelPref with gen_net(activation='tanh'), adapted there from BPref/PEBBLE), timed on the
CPU for the same two operations the bench times on this crate's engine and on burn:

- one training step: 128 pairs x 2 segments x 20 steps of 547 values, each of the 3 members
  with its own permutation of the pairs, R = sum of the member's tanh rewards over the segment,
  loss = sum over members of BCEWithLogits(R1 - R2, mu) averaged over the minibatch, one Adam
  step (lr 3e-4, PyTorch's defaults) over all members' parameters;
  (the repository's train_soft_reward_gui also computes two equivalent losses and an assert
  per member; they are left out here, which can only make PyTorch faster);
- inference of 225 rows (MPC's 15 candidates x 15 steps): the mean of the members' outputs,
  under torch.no_grad().

Every number is the median wall time (time.perf_counter) over --reps repetitions after
--warmup warm-up calls, with torch.set_num_threads(--threads). Needs torch + numpy
(`make bench-deps` installs them into .venv-torch); without torch it prints "not measured"
and exits 0, and --json then records why.

Usage:
    .venv-torch/bin/python scripts/reference/torch_reward.py --threads 2 --json out.json
"""

import argparse
import json
import platform
import statistics
import sys
import time

PAIRS, K, D, ROWS_MPC, MEMBERS, WIDTH = 128, 20, 547, 225, 3, 256


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--json", help="write the figures to this file")
    args = ap.parse_args()

    def out(result):
        if args.json:
            with open(args.json, "w") as f:
                json.dump(result, f, indent=1)

    try:
        import numpy as np
        import torch
        import torch.nn as nn
    except ImportError as e:
        why = f"torch and numpy cannot be imported ({e}); `make bench-deps` installs them"
        print(f"PyTorch: not measured: {why}")
        out({"measured": False, "why": why})
        return 0

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)

    def gen_net(in_size=D, out_size=1, H=WIDTH, n_layers=3):
        # reward_model_pref.gen_net with activation='tanh'
        net = []
        for _ in range(n_layers):
            net.append(nn.Linear(in_size, H))
            net.append(nn.LeakyReLU())
            in_size = H
        net.append(nn.Linear(in_size, out_size))
        net.append(nn.Tanh())
        return nn.Sequential(*net)

    ensemble = [gen_net() for _ in range(MEMBERS)]
    params = [p for m in ensemble for p in m.parameters()]
    opt = torch.optim.Adam(params, lr=3e-4)
    seg1 = rng.uniform(-1, 1, size=(PAIRS, K, D)).astype(np.float32)
    seg2 = rng.uniform(-1, 1, size=(PAIRS, K, D)).astype(np.float32)
    mu = rng.choice([0.0, 0.25, 0.5, 0.75, 1.0], size=PAIRS).astype(np.float32)
    perms = [rng.permutation(PAIRS) for _ in range(MEMBERS)]
    bce = nn.BCEWithLogitsLoss()

    def train_step():
        # RewardModelPref.train_soft_reward: per member, its permutation's minibatch, summed loss
        opt.zero_grad()
        loss = 0.0
        for m, net in enumerate(ensemble):
            idx = perms[m][:PAIRS]
            x1 = torch.from_numpy(seg1[idx])
            x2 = torch.from_numpy(seg2[idx])
            y = torch.from_numpy(mu[idx])
            r1 = net(x1).sum(axis=1)
            r2 = net(x2).sum(axis=1)
            logits = (r1 - r2).reshape(-1)
            loss = loss + bce(logits, y)
        loss.backward()
        opt.step()
        return float(loss.detach())

    rows = torch.from_numpy(rng.uniform(-1, 1, size=(ROWS_MPC, D)).astype(np.float32))

    def infer():
        # RewardModelPref.r_hat_batch: the mean of the members' outputs
        with torch.no_grad():
            r = torch.stack([net(rows) for net in ensemble]).mean(0)
        return r

    def bench(fn, reps):
        for _ in range(args.warmup):
            fn()
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            ts.append((time.perf_counter() - t0) * 1e3)
        return statistics.median(ts)

    step_ms = bench(train_step, args.reps)
    infer_ms = bench(infer, args.reps * 5)
    result = {
        "measured": True,
        "train_step_ms": step_ms,
        "inference_225_ms": infer_ms,
        "threads": args.threads,
        "reps": args.reps,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    print(f"PyTorch {torch.__version__}, {args.threads} threads, median of {args.reps}:")
    print(f"  training step, 128 pairs x 2 x 20: {step_ms:.1f} ms")
    print(f"  inference, 225 rows: {infer_ms:.2f} ms")
    out(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
