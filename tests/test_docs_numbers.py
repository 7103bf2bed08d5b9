"""Every number docs/validation.md quotes is regenerated from the committed reference runs.

The page follows one convention: a ```bash block holding `harness table DIR ...` is followed
by the Markdown table(s) that command writes, and one holding `harness validate DIR ...` by a
```text block of what it prints. This test runs each command on the committed folders
(results/reference/) and compares the page with the output, line for line."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from harness.cli import main

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "validation.md"
FENCE = re.compile(r"```(\w*)\n(.*?)```", re.S)


def commands(text: str) -> list[tuple[list[str], str]]:
    """Each quoted `harness table|validate` command with the page text that follows its block."""
    found = []
    for match in FENCE.finditer(text):
        if match.group(1) != "bash":
            continue
        joined = match.group(2).replace("\\\n", " ")
        for line in joined.splitlines():
            words = shlex.split(line, comments=True)
            if words[:1] == ["harness"] and words[1:2] in (["table"], ["validate"]):
                found.append((words[1:], text[match.end() :]))
    return found


def tables(text: str) -> list[list[str]]:
    """The Markdown tables of `text`, each a list of its lines without outer whitespace."""
    blocks, current = [], []
    for line in text.splitlines():
        if line.strip().startswith("|"):
            current.append(" ".join(line.split()))
        elif current:
            blocks.append(current)
            current = []
    return blocks + ([current] if current else [])


QUOTED = commands(PAGE.read_text())


def test_the_page_quotes_both_kinds_of_command():
    kinds = {words[0] for words, _ in QUOTED}
    assert kinds == {"table", "validate"}, kinds


@pytest.mark.parametrize("words,after", QUOTED, ids=[" ".join(w) for w, _ in QUOTED])
def test_quoted_numbers_equal_the_commands_output(words, after, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    if words[0] == "table":
        assert main([*words, "--out", str(tmp_path)]) == 0
        written = tables((tmp_path / "table2_ours.md").read_text())
        assert tables(after)[: len(written)] == written
    else:
        assert main(words) == 0
        printed = capsys.readouterr().out.strip().splitlines()
        block = FENCE.search(after)
        assert block and block.group(1) == "text", "a validate command needs a ```text block next"
        assert block.group(2).strip().splitlines() == printed


def test_reference_runs_keep_only_their_small_files():
    """results/reference/ holds config.json, eval.csv and train.csv of each run (and the
    random policy's returns): never a checkpoint, a log or a status file."""
    reference = ROOT / "results" / "reference"
    names = {p.name for p in reference.rglob("*") if p.is_file()}
    runs = {p.parent for p in reference.rglob("config.json")}
    assert runs, "no committed reference runs"
    assert {n for n in names if not n.endswith(".csv")} == {"config.json"}
    for run in runs:
        assert {p.name for p in run.iterdir()} == {"config.json", "eval.csv", "train.csv"}, run
