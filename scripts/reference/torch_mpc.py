#!/usr/bin/env python3
"""PyTorch reference of the MPC bench (`cargo bench -p dropj-mpc-controller --bench planner`):
the CPU timings of the original DROPJ planner (mpc.py's MPCAgent) that the bench prints beside
its own. Needs torch + numpy (`make bench-deps` installs them into `.venv-torch`).

The models and the planner's control flow are the ones of torch_world_model.py in this
directory (same layer shapes, same per-candidate loop with batch 1 as the original, and a
batched variant); this file only times the planning path:

* one replan, 15 sequences x H = 15, one sequence at a time as the original (incl. scoring);
* the same replan with all sequences batched and the ensemble on all rows at once;
* one frame's encode, one next_obs step at batch 1 (the real-state tracking of every env step);
* deployment compute per env step = encode + next_obs + replan / 4 (R = 4), for both replans.

Every number is the median wall time over --reps repetitions (torch.set_num_threads(--threads)),
measured with torch_world_model.bench (blocks disturbed by other processes are retried).

Usage:
    .venv-torch/bin/python scripts/reference/torch_mpc.py --threads 2 --json out.json
"""

import argparse
import json
import os
import platform
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import torch_world_model as twm  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--max-wait", type=float, default=120.0,
                    help="seconds to wait for undisturbed timing blocks before using disturbed ones")
    ap.add_argument("--max-others", type=float, default=0.2,
                    help="CPU cores other processes may use during a kept block")
    ap.add_argument("--json", help="write the results here")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    twm.CFG["max_wait"] = a.max_wait
    twm.CFG["max_others"] = a.max_others
    torch.manual_seed(0)
    np.random.seed(0)

    mdn = twm.MDNRNN()
    vae = twm.VAE84().eval()
    ens = [twm.gen_net(twm.NOBS + twm.NA) for _ in range(3)]
    frame = np.random.randint(0, 256, (84, 84, 3), dtype=np.uint8)
    init_obs = np.concatenate((np.random.randn(twm.NZ) * 0.5, np.tanh(np.random.randn(2 * twm.RNN))))
    cs = (init_obs[twm.NZ:twm.NZ + twm.RNN][None], init_obs[-twm.RNN:][None])
    act = np.array([[0.0, 0.2, 0.0]])
    R, W = a.reps, a.warmup
    res = {}
    with torch.no_grad():
        # the two replans agree on the same sequences
        np.random.seed(1)
        (_, _), rets_seq, seqs = twm.mpc_replan_repo(mdn, ens, init_obs)
        bi, rets_b = twm.mpc_replan_batched(mdn, ens, init_obs, seqs)
        assert np.allclose(np.array(rets_seq), rets_b.numpy(), atol=1e-4)
        assert bi == int(np.argmax(rets_seq))
        res["replan_sequential"] = twm.bench(lambda: twm.mpc_replan_repo(mdn, ens, init_obs), R, W)
        res["replan_batched"] = twm.bench(
            lambda: twm.mpc_replan_batched(mdn, ens, init_obs, twm.make_act_seqs(15)), R, W)
        res["encode_frame"] = twm.bench(lambda: twm.encode_frame_repo(vae, frame), R, W)
        res["next_obs"] = twm.bench(
            lambda: twm.next_obs_sample_repo(mdn, init_obs[:twm.NZ][None], act, cs, 0.1), R, W)
    per_step = res["encode_frame"]["median_ms"] + res["next_obs"]["median_ms"]
    derived = {
        "deploy_ms_per_env_step_sequential": per_step + res["replan_sequential"]["median_ms"] / 4,
        "deploy_ms_per_env_step_batched": per_step + res["replan_batched"]["median_ms"] / 4,
    }
    out = {
        "torch": torch.__version__,
        "threads": a.threads,
        "machine": platform.machine(),
        "results": res,
        "derived": derived,
    }
    for k, v in res.items():
        print(f"{k:20s} {v['median_ms']:9.3f} ms (median of {v['reps']})")
    for k, v in derived.items():
        print(f"{k:36s} {v:9.3f} ms")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
