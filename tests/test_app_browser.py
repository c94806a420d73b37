"""The `mgt app` page driven in a real browser: Debian's Chromium, headless, through its chromedriver (selenium),
against a server this module starts (the real worker, the shipped weights). WebGL runs on SwiftShader (software),
as in tests/test_clients.py. Skips, saying why, when selenium, chromium, chromedriver or three.js is missing.

MGT_APP_SCREENSHOT=docs/app_page.png also writes the README's screenshot of the result page.
"""

from __future__ import annotations

import base64
import io
import os
import shutil
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
THREE = ROOT / ".tools" / "node_modules" / "three"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver") or ("/usr/bin/chromedriver" if Path("/usr/bin/chromedriver").is_file() else None)
INSTALL = "run scripts/install_clients.sh (Debian's chromium and chromium-driver, three.js from npm)"

pytest.importorskip("fastapi", reason="the app extra is not installed: pip install 'mgt[app]'")
pytest.importorskip("selenium", reason="the browser extra is not installed: pip install 'mgt[browser]'")
if CHROMIUM is None or DRIVER is None:
    pytest.skip(f"chromium or chromedriver is missing ({INSTALL})", allow_module_level=True)
if not (THREE / "build" / "three.module.js").is_file():
    pytest.skip(f"three.js is missing in .tools/node_modules/three ({INSTALL})", allow_module_level=True)

N_TEMPLATE = 13348
BACKGROUND = np.array([0x20, 0x30, 0x40])


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    """Two people side by side (the astronaut at 256 px and her mirror image), a text file named like a photo, a
    photo of nobody."""
    import cv2
    from skimage import data

    from mgt.io import write_image

    d = tmp_path_factory.mktemp("photos")
    im = cv2.resize(data.astronaut(), (256, 256), interpolation=cv2.INTER_AREA)
    write_image(d / "two people.png", np.ascontiguousarray(np.concatenate([im, im[:, ::-1]], axis=1)))
    (d / "notes.png").write_text("this is not a photo\n")
    write_image(d / "nobody.png", np.full((96, 128, 3), 128, np.uint8))
    return d


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from mgt.app.live import LiveServer
    from mgt.app.server import AppConfig

    with LiveServer(AppConfig(data_dir=tmp_path_factory.mktemp("app-data"), capacity=2, texture_size=512)) as srv:
        srv.wait_ready()
        yield srv


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    opts = Options()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
                "--window-size=1280,1000", "--no-first-run", "--disable-extensions", "--disable-sync",
                "--disable-background-networking", "--disable-component-update", "--disable-dev-shm-usage",
                "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
                f"--user-data-dir={tmp_path_factory.mktemp('profile')}"):
        opts.add_argument(arg)
    if os.geteuid() == 0:
        opts.add_argument("--no-sandbox")  # Chromium's sandbox refuses to run as root
    os.environ.setdefault("SE_AVOID_STATS", "true")
    driver = webdriver.Chrome(service=Service(DRIVER), options=opts)
    driver.set_script_timeout(30)
    try:
        yield driver
    finally:
        driver.quit()


def _wait(predicate, timeout: float, what: str, driver=None):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    page = driver.find_element("tag name", "body").text[-2000:] if driver is not None else ""
    raise AssertionError(f"{what}: not within {timeout} s; the page says:\n{page}")


def _viewer_loaded(driver, job_id: str) -> dict | None:
    v = driver.execute_script("return window.mgtViewer")
    if v and v.get("error"):
        raise AssertionError(f"the viewer failed: {v['error']}")
    return v if v and v.get("loaded") and job_id in v["loaded"] else None


def _canvas(driver) -> np.ndarray:
    from PIL import Image

    url = driver.execute_script("return document.querySelector('#viewer canvas').toDataURL('image/png')")
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))).convert("RGB"))


def _glb_vertices(url: str) -> np.ndarray:
    import trimesh

    with urllib.request.urlopen(url, timeout=60) as resp:
        data = resp.read()
    return np.asarray(trimesh.load(trimesh.util.wrap_as_stream(data), file_type="glb", process=False,
                                   force="mesh").vertices)


def _upload(driver, server, path: Path) -> None:
    driver.get(server.url + "/")
    driver.find_element("id", "file").send_keys(str(path))


def _result_id(driver, before: str | None = None, timeout: float = 300.0) -> str:
    def done():
        res = driver.find_element("id", "result")
        rid = res.get_attribute("data-id")
        err = driver.find_element("id", "error")
        if err.is_displayed() and err.text:
            raise AssertionError(f"the page shows an error: {err.text}")
        return rid if res.is_displayed() and rid and rid != before else None

    return _wait(done, timeout, "the result", driver)


def test_photo_to_viewer_download_and_the_second_person(server, browser, photos):
    """Upload a photo of two people: the progress reaches every stage, the avatar renders in the canvas (WebGL,
    non-background pixels), the GLB download has the template's vertices; choosing person 1 reconstructs the other
    person (the one on the other side of the photo)."""
    d = browser
    _upload(d, server, photos / "two people.png")
    first = _result_id(d)
    v = _wait(lambda: _viewer_loaded(d, first), 120, "the 3D viewer", d)
    assert v["meshes"] >= 1 and v["vertices"] >= N_TEMPLATE  # the avatar: seams split for the texture
    stages = [li.get_attribute("data-stage") for li in d.find_elements("css selector", "#stages li.done")]
    assert stages == ["detect", "body fit", "network", "fit", "texture", "files"]
    assert float(d.find_element("id", "progress").get_attribute("value")) == 1.0
    time.sleep(0.3)
    pixels = _canvas(d)
    drawn = np.abs(pixels.astype(int) - BACKGROUND).sum(-1) > 30
    assert pixels.shape[0] > 200 and 0.02 < drawn.mean() < 0.9, drawn.mean()
    rows = np.flatnonzero(drawn.any(1))
    assert rows.max() - rows.min() > 0.3 * pixels.shape[0]  # a person-sized figure, not a speck

    links = {a.get_attribute("data-kind"): a.get_attribute("href")
             for a in d.find_elements("css selector", "#downloads a")}
    assert {"glb", "obj", "ply", "json", "avatar"} <= set(links)
    first_v = _glb_vertices(links["glb"])
    assert first_v.shape == (N_TEMPLATE, 3)
    warnings = d.find_element("id", "warnings").text
    _, state = server.json("GET", f"/api/jobs/{first}")
    assert all(w in warnings for w in state["result"]["warnings"])  # the report's warnings, on the page
    assert "not seen in the image: " in warnings  # the waist-up photo: no feet
    verdict = d.find_element("id", "verdict").text
    assert verdict == f"Result: {state['result']['verdict'].upper()}"

    buttons = d.find_elements("css selector", "#people button")
    assert [b.get_attribute("data-person") for b in buttons] == ["0", "1"]
    assert "chosen" in buttons[0].get_attribute("class")
    buttons[1].click()
    second = _result_id(d, before=first)
    _wait(lambda: _viewer_loaded(d, second), 120, "the second person's viewer", d)
    assert "chosen" in d.find_element("css selector", "#people button[data-person='1']").get_attribute("class")
    _, state = server.json("GET", f"/api/jobs/{second}")
    assert state["options"]["person_index"] == 1 and state["result"]["person_index"] == 1 and state["parent"] == first
    links = {a.get_attribute("data-kind"): a.get_attribute("href")
             for a in d.find_elements("css selector", "#downloads a")}
    second_v = _glb_vertices(links["glb"])
    assert second_v.shape == (N_TEMPLATE, 3)
    # one person on each side of the photo (camera x: right), and the boxes the detector gave say the same
    people = state["result"]["people"]
    sides = [np.sign(first_v[:, 0].mean()), np.sign(second_v[:, 0].mean())]
    box_sides = [np.sign((people[k]["box"][0] + people[k]["box"][2]) / 2 - 0.5) for k in (0, 1)]
    assert sides[0] != sides[1] and sides == box_sides, (sides, box_sides)
    shot = os.environ.get("MGT_APP_SCREENSHOT")
    if shot:
        d.execute_script("document.getElementById('options').open = false; window.scrollTo(0, 0)")
        d.save_screenshot(shot)


def test_a_bad_file_and_a_photo_of_nobody_show_their_errors(server, browser, photos):
    d = browser
    _upload(d, server, photos / "notes.png")
    err = _wait(lambda: d.find_element("id", "error").is_displayed() and d.find_element("id", "error").text, 30,
                "the error", d)
    assert err.startswith("notes.png: not a photo or video this app reads"), err
    assert not d.find_element("id", "result").is_displayed()
    _upload(d, server, photos / "nobody.png")
    err = _wait(lambda: d.find_element("id", "error").is_displayed() and d.find_element("id", "error").text, 60,
                "the error", d)
    assert err.startswith("nobody.png: no person found"), err
    assert "failed" in d.find_element("css selector", "#stages li[data-stage='detect']").get_attribute("class")
