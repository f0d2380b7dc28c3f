"""The trial viewer: page data and size caps, and the page itself in a real headless Chromium."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from _trial_views import localised_route

from evaluation.dense.viewer import TrialView, page_data, render_trial_html, write_trial_html
from maps.basemap import Basemap
from maps.errors import DataError
from maps.synthetic import CityParams, synthetic_buildings, synthetic_city, synthetic_roads


@pytest.fixture(scope="module")
def city():
    rng = np.random.default_rng(4)
    roads = synthetic_roads(CityParams(), rng)
    buildings = synthetic_buildings(roads, CityParams(), rng)
    graph = synthetic_city(seed=4)
    return graph, Basemap.from_roads(roads, buildings)


@pytest.fixture(scope="module")
def route(city):
    return localised_route(city[0], length=30, seed=1)


def _embedded(html: str) -> dict:
    m = re.search(r'<script id="trial-data" type="application/json">(.*?)</script>', html, re.DOTALL)
    assert m is not None
    return json.loads(m.group(1))


def test_page_is_self_contained_and_capped(city, route) -> None:
    _, base = city
    view, _ = route
    html = render_trial_html(view, base, max_posterior=50)
    assert not re.search(r"(https?:)?//[a-z0-9.-]+\.[a-z]{2,}/", html, re.IGNORECASE)  # no URL to fetch anything from
    assert "<link" not in html and "src=" not in html and "@import" not in html
    data = _embedded(html)  # "</script>" in the info was escaped: the JSON still parses whole
    assert data["info"]["note"] == "</script> is escaped"
    assert data["n"] == 30 and all(len(p) == 3 * 50 for p in data["posterior"])
    assert data["posterior"][5][2] == 1000  # heaviest first, weights in ‰ of the step's maximum
    assert data["posterior_mass"][5] == pytest.approx(np.sort(view.posterior_weight[5])[::-1][:50].sum(), abs=1e-6)
    # coordinates round-trip to 0.1 m
    lat = data["origin"][0] + np.array(data["estimate"][1::2]) * data["q"]
    lon = data["origin"][1] + np.array(data["estimate"][0::2]) * data["q"]
    assert np.allclose(np.column_stack([lat, lon]), view.estimate_latlon, atol=1e-6)
    assert data["observed_bits"][3] == "".join(map(str, view.observed_bits[3]))
    assert len(html) < 600_000


def test_base_map_is_cropped_to_the_route(city) -> None:
    graph, base = city
    corner = graph.latlon[np.argmin(graph.latlon.sum(axis=1))]
    view = TrialView(estimate_latlon=np.vstack([corner, corner]))
    data = page_data(view, base, crop_margin_m=60.0)
    assert 0 < len(data["buildings"]) < len(base.buildings) / 4
    assert 0 < len(data["roads"]) < len(base.roads)


@pytest.mark.parametrize(("field", "value", "message"), [
    ("estimate_latlon", np.zeros((0, 2)), "at least one step"),
    ("truth_latlon", np.zeros((2, 2)), "truth_latlon"),
    ("observed_bits", np.full((3, 4), 2), "observed_bits"),
    ("error_m", np.zeros(4), "error_m"),
    ("posterior_latlon", [np.zeros((1, 2))] * 3, "together"),
])
def test_view_validation(tmp_path: Path, field: str, value, message: str) -> None:
    kwargs = {"estimate_latlon": np.zeros((3, 2)), field: value}
    with pytest.raises(DataError, match=message):
        write_trial_html(tmp_path / "v.html", TrialView(**kwargs))
    assert not (tmp_path / "v.html").exists()


def test_posterior_shapes_are_checked() -> None:
    view = TrialView(estimate_latlon=np.zeros((2, 2)), posterior_latlon=[np.zeros((2, 2)), np.zeros((1, 2))],
                     posterior_weight=[np.ones(2), np.ones(3)])
    with pytest.raises(DataError, match=r"posterior_weight\[1\]"):
        view.validate()


# ------------------------------------------------------------------ real browser
def _browser():
    """A headless Chromium driven by selenium, or skip with the reason."""
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium not installed (pip install selenium)")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    driver_bin = shutil.which("chromedriver")
    if chromium is None or driver_bin is None:
        pytest.skip("no Chromium + chromedriver on PATH (Debian: apt-get install -y chromium chromium-driver)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1280,800", "--force-device-scale-factor=1"):
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    try:
        return webdriver.Chrome(options=opts, service=webdriver.ChromeService(executable_path=driver_bin))
    except Exception as exc:  # noqa: BLE001 - any failure to start the browser means "cannot test here"
        pytest.skip(f"Chromium would not start headless: {exc}")


@pytest.fixture(scope="module")
def browser():
    driver = _browser()
    yield driver
    driver.quit()


def _open(browser, path: Path) -> None:
    from selenium.webdriver.support.ui import WebDriverWait

    browser.get(path.resolve().as_uri())
    WebDriverWait(browser, 20).until(lambda d: d.execute_script("return document.body.dataset.ready") == "1")


def _severe(browser) -> list[str]:
    return [e["message"] for e in browser.get_log("browser") if e["level"] == "SEVERE"]


def _marker(browser, element_id: str) -> dict:
    el = browser.find_element("id", element_id)
    return {k: el.get_attribute(k) for k in ("cx", "cy", "data-lat", "data-lon", "data-step", "visibility")}


def test_page_in_headless_chromium(tmp_path: Path, browser, city, route) -> None:
    from PIL import Image
    from selenium.webdriver.common.keys import Keys

    _, base = city
    view, _ = route
    page = tmp_path / "trial.html"
    write_trial_html(page, view, base)
    _open(browser, page)
    first = _marker(browser, "estimate-marker")
    assert first["data-step"] == "0" and first["visibility"] == "visible"
    slider = browser.find_element("id", "step")
    assert slider.get_attribute("max") == "29"
    # move the slider as a script would, then with the keyboard as a person would
    browser.execute_script("const s = document.getElementById('step'); s.value = '20';"
                           "s.dispatchEvent(new Event('input', {bubbles: true}));")
    slider.send_keys(Keys.ARROW_LEFT)
    now = _marker(browser, "estimate-marker")
    assert now["data-step"] == "19"
    assert (now["cx"], now["cy"]) != (first["cx"], first["cy"])  # the estimate marker moved
    assert float(now["data-lat"]) == pytest.approx(view.estimate_latlon[19, 0], abs=2e-6)
    assert float(now["data-lon"]) == pytest.approx(view.estimate_latlon[19, 1], abs=2e-6)
    truth = _marker(browser, "truth-marker")
    assert float(truth["data-lat"]) == pytest.approx(view.truth_latlon[19, 0], abs=2e-6)
    text = browser.find_element("id", "error-now").text
    assert float(text.split()[0]) == pytest.approx(view.error_m[19], abs=0.051 if view.error_m[19] < 10 else 0.51)
    cells = browser.find_elements("css selector", "#bits-observed td")
    assert "".join(c.text for c in cells) == "".join(map(str, view.observed_bits[19]))
    cells = browser.find_elements("css selector", "#bits-map td")
    assert "".join(c.text for c in cells) == "".join(map(str, view.map_bits[19]))
    # nothing was fetched and nothing failed
    assert browser.execute_script("return performance.getEntriesByType('resource').length") == 0
    assert browser.execute_script("return document.body.dataset.jsErrors") == "0"
    assert _severe(browser) == []
    shot = tmp_path / "trial.png"
    assert browser.save_screenshot(str(shot))
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape[:2] == (800, 1280) or img.shape[0] > 500
    red = (img[..., 0] > 180) & (img[..., 1] < 90) & (img[..., 2] < 80)  # estimate marker / heat
    green = (img[..., 1] > 120) & (img[..., 0] < 60) & (img[..., 2] < 110)  # truth
    assert red.sum() > 50 and green.sum() > 30
    assert len(np.unique(img.reshape(-1, 3)[::97], axis=0)) > 50  # a drawn map, not a blank page


def test_minimal_page_without_truth_or_posterior(tmp_path: Path, browser, city) -> None:
    graph, _ = city
    est = graph.latlon[:5]
    page = tmp_path / "bare.html"
    write_trial_html(page, TrialView(estimate_latlon=est), Basemap.from_graph(graph))
    _open(browser, page)
    browser.execute_script("const s = document.getElementById('step'); s.value = '4';"
                           "s.dispatchEvent(new Event('input', {bubbles: true}));")
    assert _marker(browser, "estimate-marker")["data-step"] == "4"
    assert _marker(browser, "truth-marker")["visibility"] == "hidden"
    assert browser.find_element("id", "error-now").text == "no truth"
    assert browser.execute_script("return document.body.dataset.jsErrors") == "0"
    assert _severe(browser) == []


@pytest.mark.slow
def test_real_map_page_is_small_and_loads(tmp_path: Path, browser) -> None:
    """A wallstreet5k test route (as a sequence file) over the lower-Manhattan OSM map, with 1,000-point posteriors."""
    from conftest import shared_path

    from evaluation.dense.sequence_files import read_sequence, streetlearn_to_sequences
    from maps.osm import read_osm
    from maps.streetlearn import StreetLearnArea

    osm = read_osm(shared_path("osm", "manhattan_lower_financial_district.osm.pbf"))
    area = StreetLearnArea(shared_path("streetlearn", "wallstreet5k"))
    seq = read_sequence(streetlearn_to_sequences(area, "bsd:resnet18", tmp_path, routes=[5])[0])
    rng = np.random.default_rng(0)
    n = seq.n_steps
    post = [seq.truth_latlon[i] + rng.normal(0.0, 2e-4, (1000, 2)) for i in range(n)]
    weights = [rng.dirichlet(np.full(1000, 0.3)) for _ in range(n)]
    view = TrialView(estimate_latlon=seq.truth_latlon, truth_latlon=seq.truth_latlon, posterior_latlon=post,
                     posterior_weight=weights, observed_bits=seq.bits, map_bits=seq.bits, error_m=np.zeros(n),
                     time_s=seq.time_s, title=seq.name)
    page = tmp_path / "real.html"
    write_trial_html(page, view, Basemap.from_osm(osm))
    data = _embedded(page.read_text())
    assert 50 < len(data["buildings"]) < len(osm.buildings) / 5  # cropped to the route's surroundings
    assert page.stat().st_size < 1_000_000
    _open(browser, page)
    browser.execute_script("const s = document.getElementById('step'); s.value = '39';"
                           "s.dispatchEvent(new Event('input', {bubbles: true}));")
    assert _marker(browser, "estimate-marker")["data-step"] == "39"
    assert browser.execute_script("return document.body.dataset.jsErrors") == "0" and _severe(browser) == []
