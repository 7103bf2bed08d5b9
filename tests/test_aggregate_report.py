"""The HTML report, opened from disk by a real headless Chromium (Debian's package)."""

import subprocess
from html.parser import HTMLParser

import numpy as np
from matplotlib.image import imread
from synthetic import write_demo, write_run

from harness.aggregate.cli import main

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]

SCREEN = (1280, 1400)
"""Window size of the screenshot: the curves, the scores and the paper's numbers."""


class Elements(HTMLParser):
    """Collects the tags of a page with their attributes and the text of table cells."""

    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.texts: dict[str, str] = {}
        self._open: str | None = None

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag == "p" and dict(attrs).get("id"):
            self._open = dict(attrs)["id"]

    def handle_data(self, data):
        if self._open:
            self.texts[self._open] = self.texts.get(self._open, "") + data

    def handle_endtag(self, tag):
        if tag == "p":
            self._open = None

    def all(self, tag, **attrs):
        return [
            a for t, a in self.tags if t == tag and all(a.get(k) == v for k, v in attrs.items())
        ]


def test_report_opens_in_chromium_with_its_tables_and_images(tmp_path, capsys):
    store, out = write_demo(tmp_path / "results"), tmp_path / "out"
    argv = ["report", str(store), "--frames", "50k,100000", "--out", str(out), "--reps", "20"]
    assert main(argv) == 0
    assert "failed: drq/dmc/walker-walk/seed_3" in capsys.readouterr().out
    page = out / "report.html"

    dom = subprocess.run(
        [CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom", page.as_uri()],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    found = Elements()
    found.feed(dom)

    assert [a["id"] for a in found.all("table", **{"class": "table2"})] == [
        "table2-50000",
        "table2-100000",
    ]
    assert len(found.all("td", **{"class": "best"})) == 6  # 3 tasks x 2 frame counts
    assert found.all("table", id="compare")
    assert len(found.all("td", **{"class": "flag"})) == 4  # the paper's four impossible means
    images = found.all("img")
    assert len(images) == 10  # Figure 4, five ablations, four statistics figures
    assert all(img["src"].startswith("data:image/png;base64,") for img in images)
    assert all(img.get("data-decoded") == "yes" for img in images)
    assert found.texts["image-check"] == "10 of 10 figures decoded by this browser."
    assert not found.all("link") and not [a for t, a in found.tags if t == "script" and "src" in a]
    assert "truncated: rad/dmc/walker-walk/seed_3" in dom

    # what the runs have comes first: the curves, then our scores, then the paper's numbers
    order = ['id="curves"', 'alt="Figure 4"', 'class="table2"', 'id="compare"', 'id="ablations"']
    positions = [dom.index(mark) for mark in order]
    assert positions == sorted(positions)
    # the paper's numbers beside ours only where we have a cell (3 tasks x 3 algorithms at
    # 100k); its 152 others, the four impossible ones among them, folded away closed
    shown = dom[
        dom.index('<table id="compare">') : dom.index("</table>", dom.index('id="compare"'))
    ]
    assert shown.count("<tr>") == 1 + 9 and "<td>–</td>" not in shown
    (details,) = found.all("details")
    assert details["id"] == "paper-only" and "open" not in details
    folded = dom[dom.index('<details id="paper-only">') : dom.index("</details>")]
    assert folded.count("<tr>") == 1 + 152 and folded.count('class="flag"') == 4

    # and the page draws: a screenshot of it is a real picture, not a blank or error page
    shot = tmp_path / "report.png"
    subprocess.run(
        [
            CHROMIUM,
            *FLAGS,
            f"--user-data-dir={tmp_path / 'profile'}",
            "--hide-scrollbars",
            f"--window-size={SCREEN[0]},{SCREEN[1]}",
            f"--screenshot={shot}",
            page.as_uri(),
        ],
        capture_output=True,
        timeout=120,
        check=True,
    )
    pixels = imread(shot)[..., :3]
    assert pixels.shape[:2] == (SCREEN[1], SCREEN[0])
    ink = (pixels < 0.9).any(axis=-1)  # anything darker than near-white
    assert 0.03 < ink.mean() < 0.6
    assert ink[:, : SCREEN[0] // 2].mean() > 0.02 and ink[SCREEN[1] // 2 :].mean() > 0.02
    colours = np.unique((pixels * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 200  # text, lines and bands of the figures, not a flat page


def test_report_of_short_runs_shows_the_frame_they_share_and_folds_the_paper(tmp_path, capsys):
    store = tmp_path / "results"
    for algo, base in (("drq", 80.0), ("smuco", 90.0)):
        for seed in range(2):
            evaluations = {f: [base + f / 100 + seed] for f in (0, 5000, 10000)}
            write_run(store, algo, "dmc/cartpole-swingup", seed, evaluations)
    assert main(["report", str(store), "--reps", "10"]) == 0
    assert f"wrote {store / 'figures' / 'report.html'}" in capsys.readouterr().out
    page = (store / "figures" / "report.html").read_text()
    found = Elements()
    found.feed(page)
    assert [a["id"] for a in found.all("table", **{"class": "table2"})] == ["table2-10000"]
    assert (
        "Scores at 10k frames, the last evaluation every run reached; the paper reports 100k "
        "and 500k." in page
    )
    assert page.index('id="curves"') < page.index('class="table2"')
    assert not found.all("table", id="compare")
    assert "No run of ours has a score at the paper's frame counts (100k and 500k)" in page
    folded = page[page.index('<details id="paper-only">') : page.index("</details>")]
    assert folded.count("<tr>") == 1 + 161
    assert "statistics at 10000 frames over 1 tasks" in page
