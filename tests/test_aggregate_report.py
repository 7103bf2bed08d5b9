"""The HTML report, opened from disk by a real headless Chromium (Debian's package)."""

import subprocess
from html.parser import HTMLParser

from synthetic import write_demo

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
