"""The published SLAC curves of one task at the frames the validation study reads, from a
checkout of the authors' repository (its `data/slac/*.csv`; nothing of it is committed here).

python experiments/slac_published_curve.py --reference PATH [--task cartpole_swingup]
    [--frames 80000,90000,100000] [--bar 213]

PATH is a clone of github.com/alexlee-gk/slac (08fb13a or later). Each published trial is a
row: its action repeat, decoder variance and trial id, then `AverageReturnEvalPolicy` at each
of `--frames` (the CSV's `OriginalEnvironmentSteps`, environment frames). A summary line per
decoder variance gives the lowest and the median trial at each frame, and how many trials have
every one of the frames' two last evaluations above `--bar` (the validation study's bar).
"""

from __future__ import annotations

import argparse
import csv
import statistics
from collections import defaultdict
from pathlib import Path


def read_curves(path: Path) -> dict[tuple[str, str, str], dict[int, float]]:
    """(action repeat, decoder variance, trial id) -> {frames: evaluation return}."""
    curves: dict[tuple[str, str, str], dict[int, float]] = defaultdict(dict)
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            key = (row["action_repeat"], row["decoder_var"], row["trial_id"])
            frames = int(float(row["OriginalEnvironmentSteps"]))
            curves[key][frames] = float(row["AverageReturnEvalPolicy"])
    return curves


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reference", type=Path, required=True)
    parser.add_argument("--task", default="cartpole_swingup")
    parser.add_argument("--frames", default="80000,90000,100000")
    parser.add_argument("--bar", type=float, default=213.0)
    args = parser.parse_args()
    path = args.reference / "data" / "slac" / f"dm_control_{args.task}_slac.csv"
    if not path.is_file():
        raise SystemExit(f"--reference {args.reference}: no {path.relative_to(args.reference)}")
    frames = [int(x) for x in args.frames.split(",")]
    curves = read_curves(path)
    print(f"{path.name}: {len(curves)} trials; AverageReturnEvalPolicy at frames")
    print("repeat  variance  trial  " + "  ".join(f"{f // 1000:>5}k" for f in frames))
    groups: dict[tuple[str, str], list[dict[int, float]]] = defaultdict(list)
    for (repeat, var, trial), curve in sorted(curves.items(), key=lambda kv: kv[0]):
        if not all(f in curve for f in frames):
            continue
        groups[(repeat, var)].append(curve)
        cells = "  ".join(f"{curve[f]:6.0f}" for f in frames)
        print(f"{float(repeat):6g}  {float(var):8g}  {trial:>5}  {cells}")
    last_two = frames[-2:]
    for (repeat, var), group in groups.items():
        lows = " ".join(f"{min(c[f] for c in group):.0f}" for f in frames)
        medians = " ".join(f"{statistics.median(c[f] for c in group):.0f}" for f in frames)
        above = sum(all(c[f] > args.bar for f in last_two) for c in group)
        print(
            f"repeat {float(repeat):g}, variance {float(var):g}: {len(group)} trials; lowest "
            f"{lows}; median {medians}; {above} of {len(group)} above {args.bar:g} at "
            f"{' and '.join(f'{f // 1000}k' for f in last_two)}"
        )


if __name__ == "__main__":
    main()
