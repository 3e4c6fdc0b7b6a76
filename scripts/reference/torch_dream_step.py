#!/usr/bin/env python3
"""PyTorch reference of one dream-play step, for `cargo bench -p dropj-dream-play --bench dream`.

The original's dream play (`user_extract_dream.py`) takes one step per frame: `next_obs` with
`sample=True` at temperature 1 (batch 1, the LSTM cell and the MDN head) and `decode_latent`
of the new z (the 84x84 VAE decoder), on the CPU with fresh weights: the same functions, models
and timing loop as `torch_world_model.py` (imported from beside this file), only that row.
Prints one JSON object (median/min/p90 ms, reps) on stdout, or writes it to --json.
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import numpy as np  # noqa: E402
import torch  # noqa: E402

import torch_world_model as ref  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--max-wait", type=float, default=60.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    ref.CFG.update(max_wait=args.max_wait)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    np.random.seed(0)
    vae84, mdn = ref.VAE84(), ref.MDNRNN()
    vae84.eval()
    mdn.eval()
    init_obs = np.concatenate((np.random.randn(ref.NZ) * 0.5, np.tanh(np.random.randn(2 * ref.RNN))))
    cs = (init_obs[ref.NZ:ref.NZ + ref.RNN][None], init_obs[-ref.RNN:][None])
    act = np.array([[-1.0, 1.0, 0.0]])

    def dream_step():
        nxt, _ = ref.next_obs_sample_repo(mdn, init_obs[:ref.NZ][None], act, cs, 1.0)
        return ref.decode_latent_repo(vae84, nxt[0, :ref.NZ])

    with torch.no_grad():   # as the reference's inference rows
        res = ref.bench(dream_step, args.reps, args.warmup)
    res["desc"] = "dream play step: next_obs(sample, T=1.0) + decode_latent, batch 1 (CR, 84x84)"
    res["torch"] = torch.__version__
    res["threads"] = torch.get_num_threads()
    out = json.dumps(res)
    if args.json:
        with open(args.json, "w") as f:
            f.write(out)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
