"""The committed references a user's runs are read against (results/reference/).

- `random-policy/<suite>/<task>.csv`: the uniform random policy's episode returns on a task,
  written by `python experiments/random_policy.py --task T --out PATH` (the floor).
- `scripted-policy/<suite>/<task>.csv`: a scripted policy's, which reads the true state and
  solves the task, written by `python experiments/scripted_policy.py` (the ceiling; SAPIEN).
- `validation/` and `demo/`: the run folders (config.json, eval.csv, train.csv) of the
  validation study and the demo as measured for the docs; `harness validate` and
  `harness plot --reference` draw them beside a user's runs.
"""

from __future__ import annotations

import csv
import io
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
    """A reference policy's episode returns on one task: the random policy's band (`edges`), or
    the scripted policy's mean and spread (`load_ceiling`)."""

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


def ceiling_file(root: Path, task: str) -> Path:
    return root / "scripted-policy" / f"{task}.csv"


def write_returns(path: Path, task: str, returns) -> None:
    """One CSV row (task, episode, return) per episode, as `load_band` reads them; written
    whole to a temporary file first, so an interrupted write leaves the old file."""
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(("task", "episode", "return"))
    writer.writerows((task, k, repr(float(v))) for k, v in enumerate(returns))
    path.parent.mkdir(parents=True, exist_ok=True)
    temp = path.with_name(path.name + ".tmp")
    temp.write_text(text.getvalue())
    temp.replace(path)


def load_band(root: Path, task: str, required: bool = True) -> Band | None:
    """The random policy's band on `task`; None when there is no file and not `required`."""
    return _load_returns(band_file(root, task), task, required, "random_policy.py")


def load_ceiling(root: Path, task: str) -> Band | None:
    """The scripted policy's returns on `task` (their mean and spread), or None without a file."""
    return _load_returns(ceiling_file(root, task), task, False, "scripted_policy.py")


def _load_returns(path: Path, task: str, required: bool, script: str) -> Band | None:
    try:
        with open(path, newline="") as f:
            returns = [float(row["return"]) for row in csv.DictReader(f)]
    except FileNotFoundError:
        if not required:
            return None
        raise UserError(
            f"no random-policy returns for {task} at '{path}'; write them with "
            f"python experiments/{script} --task {task} --out {path}"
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


def ceilings_for(tasks, root: Path = REFERENCE_ROOT) -> dict[str, Band]:
    """The scripted policy's returns on each of `tasks` that has them under `root`."""
    found = {task: load_ceiling(root, task) for task in tasks}
    return {task: ceiling for task, ceiling in found.items() if ceiling is not None}
