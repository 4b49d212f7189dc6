"""The HTML pages as a person sees them: rendered in headless Chromium, every image must
load and the page must log no console error. ``.ci/run`` installs Chromium when missing and
sets MTS_BROWSER_TEST=1, which makes a missing browser a failure instead of a skip."""

import os
import shutil
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from mts_eval.cli import main

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
REQUIRED = os.environ.get("MTS_BROWSER_TEST") == "1"
pytestmark = pytest.mark.slow


def _browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    if CHROMIUM and sync_playwright:
        return sync_playwright
    if REQUIRED:
        pytest.fail("MTS_BROWSER_TEST=1 but Chromium or playwright is missing")
    pytest.skip("headless Chromium (Debian package chromium) not installed")


@pytest.fixture(scope="module")
def browser():
    """One headless Chromium for the module's pages (starting one takes a second)."""
    sync_playwright = _browser()
    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield chromium
        chromium.close()


def render(browser, page_path: Path, screenshot: Path | None = None) -> tuple[list, list[str]]:
    """(images as [src, loaded], console errors) of ``page_path`` opened in Chromium."""
    page = browser.new_page(viewport={"width": 1300, "height": 900})
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(page_path.resolve().as_uri(), wait_until="load")
    images = page.evaluate(
        "Array.from(document.images).map(i => [i.getAttribute('src'),"
        " i.complete && i.naturalWidth > 0])"
    )
    if screenshot is not None:
        page.screenshot(path=str(screenshot), full_page=True)
    page.close()
    return images, errors


def run(*args):
    res = CliRunner().invoke(main, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res


@pytest.fixture(scope="module")
def pages(tmp_path_factory, small_dataset):
    _browser()
    root = tmp_path_factory.mktemp("pages")
    data = small_dataset
    run(
        "report",
        data,
        "--by",
        "theta",
        "--segmenter",
        "ground-truth",
        "--rerun",
        "--out",
        root / "r",
    )
    run("sweep", data, "--segmenter", "logged", "--grid", "w1=1,0.8", "--grid", "p_max=0.3,0.4",
        "--out", root / "s")  # fmt: skip
    run("tune", data, "--segmenter", "logged", "--space", "eps=0.5:3", "--n-trials", "6",
        "--out", root / "t")  # fmt: skip
    return {"table": root / "r" / "table.html", "sweep": root / "s" / "sweep.html",
            "tune": root / "t" / "tune.html"}  # fmt: skip


@pytest.mark.parametrize("name", ["table", "sweep", "tune"])
def test_every_image_loads_and_nothing_errs(browser, pages, name, tmp_path):
    images, errors = render(browser, pages[name], tmp_path / f"{name}.png")
    assert images and all(ok for _, ok in images), [src for src, ok in images if not ok]
    assert errors == []
    assert (tmp_path / f"{name}.png").stat().st_size > 10_000  # a page was drawn
    if name == "table":  # the figures, the thumbnails of both views, and links to .rrd files
        srcs = [src for src, _ in images]
        assert any(s.startswith("summary_by_theta") for s in srcs)
        n_trials = len(pd.read_csv(pages[name].parent / "trials.csv"))
        assert sum(s.startswith("thumbs/") for s in srcs) == 2 * n_trials  # of both views
        html = pages[name].read_text()
        assert html.count("href='rrd/") == n_trials
        for href in html.split("href='")[1:]:
            assert (pages[name].parent / href.split("'")[0]).is_file()


def test_a_missing_image_is_seen(browser, pages, tmp_path):
    """The check itself can fail: the same page with one figure deleted."""
    copy = tmp_path / "r"
    shutil.copytree(pages["table"].parent, copy)
    (copy / "overlay_by_theta.png").unlink()
    images, _ = render(browser, copy / "table.html")
    assert [src for src, ok in images if not ok] == ["overlay_by_theta.png"]
