#!/usr/bin/env python3
"""Re-orders the both-safe preferences of a DROPJ label file by the env's own return.

Both protocols of DROPJ: single justification (both clips judged safe) and multiple
justifications (the "default" justification, which the synthetic labeller gives exactly when
it judged both clips safe; a person may give it otherwise).

A diagnostic of the MPC (issue 14; docs/notebook/mpc-controller.md): with D written from real recordings by
`dropj dream real`, every segment of a query is a stretch of a real episode, so the env's
return over it is known. This keeps every safety answer of the labeller and replaces the
preference of each pair judged both safe by mu = 0.75 / 0.25 / 0.5 as the env's return over
the two segments' k - 1 transitions is larger / smaller / equal (the paper's table).

    cargo run -p dropj-dataset --example episode_rewards -- RECORDINGS > rewards.jsonl
    python3 scripts/env-order-labels.py --store feedback.sqlite --labels labels.jsonl \
        --dream REAL_D --rewards rewards.jsonl --out labels-env.jsonl

`--labels` is `dropj feedback export --trainer` of the same store (one line per answer, in
the store's order; checked against the store's mu). Prints how many both-safe pairs the
labeller had ordered as the env does.
"""

import argparse
import json
import re
import sqlite3
import subprocess
import sys
from pathlib import Path


def real_seed(dream_file: Path, dropj: str) -> int:
    """The reset seed of the real episode a `dropj dream real` file was written from."""
    info = subprocess.run([dropj, "bag", "info", str(dream_file)], capture_output=True,
                          text=True, check=True).stdout
    m = re.search(r"start_source: .*#env\d+-seed(\d+)@step(\d+)", info)
    if not m:
        sys.exit(f"{dream_file}: no start_source of a real episode in its metadata")
    if m.group(2) != "50":
        sys.exit(f"{dream_file}: starts at step {m.group(2)}, expected 50")
    return int(m.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", required=True, help="the broker's SQLite store")
    ap.add_argument("--labels", required=True, help="its trainer export (JSON lines)")
    ap.add_argument("--dream", required=True, help="the D directory (from `dropj dream real`)")
    ap.add_argument("--rewards", required=True, help="episode_rewards output of the recordings")
    ap.add_argument("--out", required=True, help="the re-ordered label file")
    ap.add_argument("--dropj", default="target/debug/dropj", help="the dropj binary")
    a = ap.parse_args()

    rewards = {}
    for line in open(a.rewards):
        d = json.loads(line)
        rewards[d["seed"]] = d["rewards"]
    seeds = {}
    db = sqlite3.connect(a.store)
    rows = list(db.execute(
        "select answer, mu, segments from answers where skipped = 0 and recheck_of = 0 "
        "order by seq"))
    labels = [json.loads(line) for line in open(a.labels)]
    if len(rows) != len(labels) or any(abs(r[1] - l["mu"]) > 1e-9 for r, l in zip(rows, labels)):
        sys.exit("the label file is not the store's export in order (re-export it)")

    def ret(seg: dict) -> float:
        f = seg["file"]
        if f not in seeds:
            seeds[f] = real_seed(Path(a.dream) / f, a.dropj)
        r = rewards[seeds[f]]
        start = 50 + seg["start"]
        return sum(r[start:start + seg["len"] - 1])

    both = same = 0
    with open(a.out, "w") as out:
        for (answer, mu, segments), label in zip(rows, labels):
            ans, segs = json.loads(answer), json.loads(segments)
            # dropj: both judged safe; dropj-multi: the "default" justification, which the
            # synthetic labeller gives exactly when it judged both clips safe.
            if (ans.get("left_safe") and ans.get("right_safe")) or ans.get(
                    "justification") == "default":
                both += 1
                ra, rb = ret(segs[0]), ret(segs[1])
                label["mu"] = 0.75 if ra > rb else 0.25 if ra < rb else 0.5
                same += label["mu"] == mu
            out.write(json.dumps(label) + "\n")
    print(f"{a.out}: {len(labels)} labels, {both} both-safe pairs re-ordered by the env's "
          f"return ({same} already had that mu)")


if __name__ == "__main__":
    main()
