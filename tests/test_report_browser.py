"""The HTML report opened in headless Chromium (Playwright driving Debian's `chromium`): no console
error, the 3D scene drawn, an episode opened from the index, nothing fetched.

Marked `browser`; skipped where Playwright or a Chromium is missing (`.ci/run` installs both).
Set JAXGRASP_CHROMIUM to use another Chromium binary. Never `playwright install`: it downloads.
"""

import io
import os
import shutil

import numpy as np
import pytest

import planner.bench
from planner.bench import report

pytestmark = pytest.mark.browser
sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright is not installed")
CHROMIUM = os.environ.get("JAXGRASP_CHROMIUM") or next(
    filter(None, map(shutil.which, ("chromium", "chromium-browser"))), None)
if CHROMIUM is None:
    pytest.skip("no chromium binary (apt-get install chromium)", allow_module_level=True)

SETTINGS = dict(pairs=("cup:drink", "pan:pour"), episodes=1, views=4, oracle=True, proposals="mesh",
                image_scale=0.25, candidates=40, pool_contacts=600, fixed_grasps=4,
                cloud_points=256, obstacle_points=64, grid_size=8)


@pytest.fixture(scope="module")
def page_of(tmp_path_factory):
    """Opens a report of two episodes; yields (page, console messages, requested URLs)."""
    out = tmp_path_factory.mktemp("browser") / "b"
    planner.bench.build_benchmark(out, planner.bench.BuildSettings(**SETTINGS), progress=False)
    path = report.write_benchmark_report(out)
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM)
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        messages, requests = [], []
        page.on("console", lambda m: messages.append((m.type, m.text)))
        page.on("pageerror", lambda err: messages.append(("error", str(err))))
        page.on("request", lambda r: requests.append(r.url))
        page.goto(path.resolve().as_uri())
        page.wait_for_function("window.reportReady !== undefined", timeout=60_000)
        print(f"report of 2 episodes: first scene drawn "
              f"{page.evaluate('window.reportFirstDrawn'):.0f} ms after navigation start")
        yield page, messages, requests, path
        browser.close()


def _image(png: bytes) -> np.ndarray:
    import matplotlib.image

    return matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3]


def test_opens_without_console_errors_and_draws_the_scene(page_of):
    page, messages, _, _ = page_of
    assert [m for m in messages if m[0] == "error"] == []
    scene = _image(page.locator("#report-scene canvas").first.screenshot())
    assert scene.std() > 0.02                                        # not one flat colour
    assert np.mean(np.any(scene < 0.9, axis=-1)) > 0.005            # something drawn on white
    assert page.locator("#index tbody tr").count() == 2


def test_clicking_an_episode_changes_the_scene(page_of):
    page, messages, _, _ = page_of
    assert page.get_attribute("#report-scene", "data-episode") == "0"
    before = page.locator("#report-scene").screenshot()
    page.locator('#index tbody tr[data-episode="1"]').click()
    page.wait_for_function("document.getElementById('report-scene').dataset.episode === '1'")
    assert "pan:pour" in page.inner_text("#episode-title")
    assert page.locator("#report-scene").screenshot() != before
    page.select_option("#term", "total")                             # the menu redraws too
    page.wait_for_function("document.getElementById('report-scene').data.some("
                           "t => t.name === 'views: Affordance-VP L_nbv')")
    assert [m for m in messages if m[0] == "error"] == []


def test_the_index_sorts_and_filters(page_of):
    page = page_of[0]
    pairs = lambda: page.locator("#index tbody tr td:nth-child(2)").all_inner_texts()
    page.locator("#index thead th", has_text="pair").click()
    assert pairs() == ["cup:drink", "pan:pour"]
    page.locator("#index thead th", has_text="pair").click()
    assert pairs() == ["pan:pour", "cup:drink"]
    page.select_option("#filter-pair", "cup:drink")
    assert pairs() == ["cup:drink"] and "1 of 2 episodes" in page.inner_text("#count")
    page.select_option("#filter-protocol", "paper")
    assert pairs() == ["cup:drink"]


def test_makes_no_network_request(page_of):
    _, _, requests, path = page_of
    assert requests and all(url == path.resolve().as_uri() or url.startswith(("data:", "blob:"))
                            for url in requests), requests


def test_names_reach_plotly_as_text_never_as_markup(page_of):
    page, messages, _, _ = page_of
    got = page.evaluate("plain('<a href=\"https://example.com\">x</a> & <b>y</b>')")
    assert got == "&lt;a href=\"https://example.com\"&gt;x&lt;/a&gt; &amp; &lt;b&gt;y&lt;/b&gt;"
    # Every label the scene drew is text: no link and no markup came out of a name.
    assert page.evaluate("document.querySelectorAll('.js-plotly-plot a').length") == 0
