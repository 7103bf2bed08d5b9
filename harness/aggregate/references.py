"""The committed references a user's runs are read against (results/reference/).

- `random-policy/<suite>/<task>.csv`: the uniform random policy's episode returns on a task,
  written by `python experiments/random_policy.py --task T --out PATH`.
- `validation/` and `demo/`: the run folders (config.json, eval.csv, train.csv) of the
  validation study and the demo as measured for the docs; `harness validate` and
  `harness plot --reference` draw them beside a user's runs.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.errors import UserError

REFERENCE_ROOT = Path(__file__).resolve().parents[2] / "results" / "reference"
"""The committed reference results of the checkout this harness runs from."""
Z95 = 1.96
"""The two-sided 95% normal quantile: the band is the random policy's mean +- Z95 standard
errors of a K-episode mean."""


@dataclass(frozen=True)
class Band:
    """The random policy's episode returns on one task."""

    task: str
    mean: float
    std: float
    episodes: int

    def edges(self, k: int) -> tuple[float, float]:
        """Where the mean of k random-policy episodes falls 95% of the time."""
        half = Z95 * self.std / math.sqrt(k)
        return self.mean - half, self.mean + half

    def line(self) -> str:
        return (
            f"the random policy scores {self.mean:.1f} ± {self.std:.1f} per episode "
            f"({self.episodes} episodes)"
        )


def band_file(root: Path, task: str) -> Path:
    return root / "random-policy" / f"{task}.csv"


def load_band(root: Path, task: str, required: bool = True) -> Band | None:
    """The random policy's band on `task`; None when there is no file and not `required`."""
    path = band_file(root, task)
    try:
        with open(path, newline="") as f:
            returns = [float(row["return"]) for row in csv.DictReader(f)]
    except FileNotFoundError:
        if not required:
            return None
        raise UserError(
            f"no random-policy returns for {task} at '{path}'; write them with "
            f"python experiments/random_policy.py --task {task} --out {path}"
        ) from None
    except OSError as err:
        raise UserError(f"cannot read '{path}': {err.strerror or err}") from None
    except (KeyError, ValueError):
        raise UserError(f"'{path}' is not a CSV with a 'return' column of numbers") from None
    if len(returns) < 2:
        raise UserError(f"'{path}' holds {len(returns)} episodes; the band needs 2 or more")
    r = np.asarray(returns)
    return Band(task, float(r.mean()), float(r.std(ddof=1)), len(r))


def bands_for(tasks, root: Path = REFERENCE_ROOT) -> dict[str, Band]:
    """The random policy's band of each of `tasks` that has one under `root`."""
    found = {task: load_band(root, task, required=False) for task in tasks}
    return {task: band for task, band in found.items() if band is not None}
