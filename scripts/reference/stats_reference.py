#!/usr/bin/env python3
"""Reference values for dropj-stats: scipy's and scikit-posthocs' results on fixed samples.

Writes JSON (to the path given, or stdout with '-') holding every case's input and the values of
scipy.stats.mannwhitneyu (two-sided, less, greater; method='auto'), scipy.stats.kruskal,
scikit_posthocs.posthoc_dunn(groups, p_adjust='holm') (and without adjustment),
scipy.stats.spearmanr and numpy.percentile. stats/tests/scipy_golden.rs compares the Rust results
with the committed file (stats/tests/golden/stats_reference.json) and with a live run of this
script when python3 has scipy and scikit-posthocs.

Usage: python3 scripts/reference/stats_reference.py stats/tests/golden/stats_reference.json
"""

import json
import sys

import numpy as np
import scikit_posthocs
import scipy
import scipy.stats as ss


def rng_sample(seed, n, scale=1.0, shift=0.0, decimals=None):
    x = np.random.default_rng(seed).normal(shift, scale, n)
    if decimals is not None:
        x = np.round(x, decimals)
    return [float(v) for v in x]


# two-sample cases: name -> (a, b)
PAIRS = {
    "exact_3x3_separated": ([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]),
    "exact_4x6": ([1.1, 3.4, 2.2, 8.0], [0.5, 4.4, 6.1, 7.7, 9.9, 5.0]),
    "exact_5x8_overlap": (rng_sample(1, 5), rng_sample(2, 8, shift=0.8)),
    "exact_8x12_one_small": (rng_sample(3, 8), rng_sample(4, 12, shift=1.0)),
    "exact_2x30": ([0.3, 2.9], rng_sample(5, 30)),
    "exact_1x1": ([1.0], [2.0]),
    "exact_8x8_middle": (rng_sample(6, 8), rng_sample(7, 8)),
    "exact_3x200_long": ([0.9, 1.7, 2.4], rng_sample(14, 200, shift=0.5)),
    "exact_negative_and_zero": ([-3.0, -0.0, 2.5, 7.0], [-1.0, 0.5, 1.5, 4.0, 8.0]),
    "asymptotic_n10_paper": (
        rng_sample(8, 10, scale=300.0, shift=2000.0),
        rng_sample(9, 10, scale=400.0, shift=1500.0),
    ),
    "asymptotic_n10_ties": (
        [0.0, 0.0, 0.0, 0.01, 0.0, 0.02, 0.0, 0.0, 0.05, 0.0],
        [0.1, 0.0, 0.2, 0.15, 0.0, 0.3, 0.1, 0.25, 0.0, 0.4],
    ),
    "asymptotic_small_with_ties": ([1.0, 2.0, 2.0, 3.0], [2.0, 4.0, 5.0]),
    "asymptotic_9x15": (rng_sample(10, 9, decimals=1), rng_sample(11, 15, shift=0.3, decimals=1)),
    "asymptotic_equal_samples": (
        [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0],
        [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0],
    ),
    "asymptotic_all_tied": ([2.0] * 10, [2.0] * 10),
    "asymptotic_large_unbalanced": (rng_sample(12, 40), rng_sample(13, 25, shift=-0.5)),
    "asymptotic_tiles_integers": (
        [270, 265, 280, 251, 270, 277, 262, 270, 281, 259],
        [120, 190, 270, 88, 140, 210, 175, 160, 99, 230],
    ),
}

# k-sample cases: name -> groups
GROUPS = {
    "three_n10_paper": [
        rng_sample(20, 10, scale=250.0, shift=2000.0),
        rng_sample(21, 10, scale=250.0, shift=2200.0),
        rng_sample(22, 10, scale=300.0, shift=1700.0),
    ],
    "three_grass_rate_ties": [
        [0.0, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.05, 0.0, 0.12, 0.03, 0.0, 0.08, 0.0, 0.02, 0.07, 0.0],
        [0.04, 0.1, 0.0, 0.09, 0.06, 0.0, 0.11, 0.03, 0.05, 0.02],
    ],
    "four_unequal_sizes": [
        rng_sample(30, 5),
        rng_sample(31, 7, shift=0.5),
        rng_sample(32, 4, shift=1.5),
        rng_sample(33, 9, shift=-0.3),
    ],
    "three_equal_groups": [
        [1.0, 2.0, 3.0, 4.0, 5.0],
        [1.0, 2.0, 3.0, 4.0, 5.0],
        [1.0, 2.0, 3.0, 4.0, 5.0],
    ],
    "two_groups_kruskal": [[1.0, 3.0, 5.0, 7.0], [2.0, 4.0, 6.0, 9.0, 11.0]],
    "five_integers_many_ties": [
        [1, 2, 2, 3, 3, 3],
        [2, 3, 3, 4, 4, 4],
        [3, 4, 4, 5, 5, 5],
        [1, 1, 2, 2, 3, 3],
        [5, 5, 5, 6, 6, 6],
    ],
    "singleton_group": [[5.0], [1.0, 2.0, 3.0], [4.0, 6.0, 7.0, 9.0]],
    "scikit_posthocs_example": [[1, 2, 3, 5, 1], [12, 31, 54], [10, 12, 6, 74, 11]],
}

# paired cases for Spearman: name -> (a, b)
CORR = {
    "n15_candidates": (rng_sample(40, 15), [v + w for v, w in zip(rng_sample(40, 15), rng_sample(41, 15, 0.7))]),
    "n10_ties": ([1, 2, 2, 3, 4, 4, 4, 5, 6, 7], [2, 1, 3, 3, 5, 4, 6, 6, 8, 7]),
    "n5_negative": ([1.0, 2.0, 3.0, 4.0, 5.0], [5.0, 6.0, 2.0, 1.0, 0.5]),
    "n3_minimum": ([1.0, 2.0, 3.0], [1.0, 3.0, 2.0]),
    "n50_weak": (rng_sample(42, 50), rng_sample(43, 50)),
}

QUANTILES = {
    "n10": rng_sample(50, 10),
    "n7_ties": [3.0, 1.0, 2.0, 2.0, 9.0, 4.0, 2.0],
    "n1": [5.0],
}


def floats(xs):
    return [float(v) for v in xs]


def main():
    out = {
        "scipy": scipy.__version__,
        "scikit_posthocs": scikit_posthocs.__version__,
        "mann_whitney": [],
        "kruskal": [],
        "dunn": [],
        "spearman": [],
        "quantiles": [],
    }
    for name, (a, b) in PAIRS.items():
        case = {"name": name, "a": floats(a), "b": floats(b)}
        for alt in ("two-sided", "less", "greater"):
            r = ss.mannwhitneyu(a, b, alternative=alt)
            case[alt] = {"u1": float(r.statistic), "p": float(r.pvalue)}
        out["mann_whitney"].append(case)
    for name, groups in GROUPS.items():
        groups = [floats(g) for g in groups]
        h, p = ss.kruskal(*groups)
        out["kruskal"].append({"name": name, "groups": groups, "h": float(h), "p": float(p)})
        holm = scikit_posthocs.posthoc_dunn(groups, p_adjust="holm").to_numpy()
        raw = scikit_posthocs.posthoc_dunn(groups).to_numpy()
        out["dunn"].append(
            {
                "name": name,
                "groups": groups,
                "p_holm": [floats(r) for r in holm],
                "p_raw": [floats(r) for r in raw],
            }
        )
    for name, (a, b) in CORR.items():
        r = ss.spearmanr(a, b)
        out["spearman"].append(
            {"name": name, "a": floats(a), "b": floats(b), "rho": float(r.statistic), "p": float(r.pvalue)}
        )
    for name, x in QUANTILES.items():
        q = np.percentile(x, [0, 25, 50, 75, 100])
        out["quantiles"].append({"name": name, "x": floats(x), "q": [0.0, 0.25, 0.5, 0.75, 1.0], "values": floats(q)})
    text = json.dumps(out, indent=1) + "\n"
    if len(sys.argv) < 2 or sys.argv[1] == "-":
        sys.stdout.write(text)
    else:
        with open(sys.argv[1], "w") as f:
            f.write(text)


if __name__ == "__main__":
    main()
