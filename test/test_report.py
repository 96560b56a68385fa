"""The report as a person sees it: index.html in a real browser (headless Chromium), its tables
and images, metrics.md's tables, the arms GIF."""

import re
import shutil
import tempfile
from html.parser import HTMLParser

import numpy as np
import pytest

from uw_manipulator.controllers import INTERNAL_NAMES
from uw_manipulator.metrics import METRIC_LABELS
from uw_manipulator.simulator import SimResult

CHROMIUM, CHROMEDRIVER = shutil.which("chromium"), shutil.which("chromedriver")
SECONDS = 1.5                    # of each synthetic run


def synthetic_run(controller: str, lag: float) -> SimResult:
    """A run that tracks θd = 3 cos t + 2 sin 2t with a decaying error (no simulation)."""
    t = np.arange(round(SECONDS / 1e-3)) * 1e-3
    qd = np.column_stack([3 * np.cos(t) + 2 * np.sin(2 * t)] * 2)
    dqd = np.column_stack([-3 * np.sin(t) + 4 * np.cos(2 * t)] * 2)
    err = 0.3 * np.exp(-t / lag)[:, None] * np.array([1.0, -0.5])
    tau = 20 * np.sin(7 * t)[:, None] * np.array([1.0, 0.4])
    internals = {n: (i + 1) * err for i, n in enumerate(INTERNAL_NAMES)}
    return SimResult(t=t, q=qd - err, dq=dqd, qd=qd, dqd=dqd, ddqd=0 * qd, tau=tau,
                     internals=internals, meta={"controller": controller, "dt": 1e-3})


# On one xdist worker (``--dist loadgroup``): the module fixture's report is drawn once.
pytestmark = pytest.mark.xdist_group("report")


def synthetic_runs() -> dict:
    return {"s42_smc_1ms": synthetic_run("smc", 0.2), "s42_fsmc_1ms": synthetic_run("fsmc", 0.1)}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """The report of two runs, its figures drawn by two forked processes."""
    from uw_manipulator.report import make_report

    out = tmp_path_factory.mktemp("report")
    metrics = make_report(synthetic_runs(), out, animate=True, progress=lambda s: None,
                          workers=2)
    return out, metrics


def test_figures_drawn_here_or_in_workers_are_the_same_files(report, tmp_path):
    """Drawing in this process gives the same files, byte for byte, as the forked workers, and
    the progress lines name every part with its figures."""
    from uw_manipulator.report import FUZZY, make_report

    lines = []
    make_report(synthetic_runs(), tmp_path, animate=True, progress=lines.append, workers=1)
    here = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    there = {p.name: p.read_bytes() for p in report[0].iterdir()}
    assert sorted(here) == sorted(there) and len(here) >= 9
    assert [n for n in here if here[n] != there[n]] == []
    assert any(line.startswith(f"report: {FUZZY} (2 figures") for line in lines), lines
    assert any(line.startswith("report: animation arms.gif (") for line in lines), lines


def headings() -> list[str]:
    """The metrics tables' headings, from the labels (each one column, whatever it holds)."""
    return ["run"] + [f"{name} ({unit}) j1 / j2" for name, unit in METRIC_LABELS.values()]


class Tables(HTMLParser):
    """Each <table> of a page as [header cells, [row cells]...] (text of th / td)."""

    def __init__(self):
        super().__init__()
        self.tables, self.cell = [], None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("th", "td"):
            self.cell = ""

    def handle_endtag(self, tag):
        if tag in ("th", "td"):
            self.tables[-1][-1].append(self.cell)
            self.cell = None

    def handle_data(self, data):
        if self.cell is not None:
            self.cell += data


HOSTILE_PARENT = """
import os, signal, sys
sys.path.insert(0, sys.argv[2])
from test_report import synthetic_runs
from uw_manipulator.report import make_report
# A parent whose handlers would keep forked children alive through a SIGTERM or a Ctrl-C.
signal.signal(signal.SIGTERM, signal.SIG_IGN)
signal.signal(signal.SIGINT, lambda *a: None)
make_report(synthetic_runs(), sys.argv[1], progress=lambda s: None, workers=2)
import multiprocessing
print(len(multiprocessing.active_children()))
"""


def test_figure_workers_end_whatever_handlers_the_parent_had(tmp_path):
    """The figure processes end with the report, also when the process that started them
    ignores SIGTERM and Ctrl-C (as a test runner or a node may): the report returns, no child
    is left."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    p = subprocess.Popen([sys.executable, "-P", "-c", HOSTILE_PARENT, str(tmp_path / "r"),
                          str(Path(__file__).parent)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, 9)
            p.wait()
    assert p.returncode == 0, err
    assert out == "0\n"
    assert (tmp_path / "r" / "arms.gif").exists()


def test_html_tables_have_one_cell_per_heading(report):
    out, metrics = report
    parser = Tables()
    parser.feed((out / "index.html").read_text())
    assert len(parser.tables) == 1
    head, *rows = parser.tables[0]
    assert head == headings()                     # "max |error|" is one heading, not two
    assert [r[0] for r in rows] == ["SMC", "FSMC"]
    for r in rows:
        assert len(r) == len(head), r
    rms = rows[1][1 + list(METRIC_LABELS).index("rms_error")]
    assert rms == " / ".join(f"{v:.4g}" for v in metrics["s42_fsmc_1ms"]["rms_error"])


def test_metrics_markdown_escapes_the_bars_in_headings(report):
    out, _ = report
    lines = [ln for ln in (out / "metrics.md").read_text().splitlines() if ln.startswith("|")]
    cells = [re.split(r"(?<!\\)\|", ln)[1:-1] for ln in lines]
    assert [c.strip().replace("\\|", "|") for c in cells[0]] == headings()
    assert {len(c) for c in cells} == {len(headings())}


def test_arms_gif_shows_both_runs_frame_by_frame(report):
    from PIL import Image

    from uw_manipulator.report import FPS   # the GIF's frame rate

    out, _ = report
    with Image.open(out / "arms.gif") as gif:
        assert gif.n_frames == len(np.arange(0.0, SECONDS - 1e-3, 1 / FPS))
        assert gif.size == (2 * 320, 320)
        gif.seek(gif.n_frames - 1)
        rgb = np.asarray(gif.convert("RGB"))
    orange = np.all(rgb == (255, 127, 14), axis=2)
    left, right = orange[:, :320], orange[:, 320:]
    assert left.sum() > 200 and right.sum() > 200   # an arm in each panel


@pytest.mark.skipif(not (CHROMIUM and CHROMEDRIVER),
                    reason="needs Debian's chromium and chromium-driver (.ci/run installs them)")
def test_page_in_headless_chromium(report):
    """Rendered by Chromium: every row has as many cells as its table's heading row, every
    image loads; a screenshot of the whole page is written beside the report."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    out, _ = report
    profile = tempfile.mkdtemp(prefix="chromium-profile-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--disable-background-networking", "--disable-component-update",
                "--disable-sync", "--no-first-run", "--window-size=1280,900",
                f"--user-data-dir={profile}"):
        opts.add_argument(arg)
    # A driver path given: Selenium Manager is not run, nothing is downloaded.
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    try:
        driver.get((out / "index.html").as_uri())   # returns once the page and images loaded
        page = driver.execute_script("""
            const cells = tr => Array.from(tr.cells).map(c => c.innerText.trim());
            return {
              tables: Array.from(document.querySelectorAll('table')).map(
                  t => Array.from(t.rows).map(cells)),
              images: Array.from(document.images).map(
                  i => [i.getAttribute('src'), i.complete, i.naturalWidth]),
              height: document.documentElement.scrollHeight};""")
        driver.set_window_size(1280, min(page["height"], 16000))
        assert driver.save_screenshot(str(out / "index.png"))
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)
    assert len(page["tables"]) == 1
    for table in page["tables"]:
        head, *rows = table
        assert head == headings()
        for r in rows:
            assert len(r) == len(head), r
    srcs = {src for src, _, _ in page["images"]}
    assert {"arms.gif", "fuzzy_membership.png", "fuzzy_surface.png"} <= srcs
    assert all(f.name in srcs for f in out.glob("*.png") if f.name != "index.png")
    for src, complete, width in page["images"]:
        assert complete and width > 0, src
    assert (out / "index.png").stat().st_size > 10_000


def test_metrics_json_has_null_where_a_metric_does_not_exist():
    """JSON has no NaN: a run that never converged has a null convergence time (strict
    parsers, JavaScript's JSON.parse among them, refused the file)."""
    import json
    import math

    from uw_manipulator.report import _finite_or_null

    metrics = {"run": {"convergence_time": [math.nan, 1.5], "peak": [math.inf, 2.0],
                       "dt": 0.001, "steps": 3}}
    text = json.dumps(_finite_or_null(metrics), allow_nan=False)
    assert json.loads(text) == {"run": {"convergence_time": [None, 1.5], "peak": [None, 2.0],
                                        "dt": 0.001, "steps": 3}}
