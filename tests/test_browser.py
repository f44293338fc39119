"""The reports in a real browser: headless Chromium (Debian's chromium and chromium-driver,
driven by selenium) opens the study report, the campaign report and an FMU's
documentation/index.html, each from the files racfmu wrote.

Each page must load with no console error, every image must have loaded (naturalWidth > 0),
the stylesheet must apply (a computed style of racfmu.css) and the page's tables must be
there with their rows: the verdict table of the study with every claim. A screenshot of each
goes to build/screenshots/ for a person to look at.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHOTS = ROOT / "build" / "screenshots"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver") or (
    "/usr/bin/chromedriver" if Path("/usr/bin/chromedriver").is_file() else None)

pytestmark = pytest.mark.skipif(CHROMIUM is None or DRIVER is None,
                                reason="chromium and chromium-driver: make tools")


@pytest.fixture(scope="module")
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--window-size=1280,1000", "--allow-file-access-from-files"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    drv = webdriver.Chrome(service=Service(DRIVER), options=opts)
    yield drv
    drv.quit()


def open_page(drv, page: Path, shot: str) -> dict:
    """Load ``page``; return its console errors, images and tables; write a screenshot."""
    drv.get(page.resolve().as_uri())
    drv.execute_script("return document.readyState")  # (get() waits for the load event)
    errors = [e for e in drv.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]
    images = drv.execute_script(
        "return Array.from(document.images).map(i => [i.getAttribute('src'), i.complete, "
        "i.naturalWidth])")
    tables = drv.execute_script(
        "const o = {}; document.querySelectorAll('table[id]').forEach(t => "
        "o[t.id] = Array.from(t.rows).slice(1).map(r => Array.from(r.cells).map("
        "c => c.innerText))); return o")
    width = drv.execute_script("return document.documentElement.scrollWidth")
    th_background = drv.execute_script(
        "const th = document.querySelector('th'); return th ? "
        "getComputedStyle(th).backgroundColor : null")
    SHOTS.mkdir(parents=True, exist_ok=True)
    height = drv.execute_script("return document.body.scrollHeight")
    drv.set_window_size(1280, min(max(int(height), 600), 12000))
    drv.save_screenshot(str(SHOTS / f"{shot}.png"))
    drv.set_window_size(1280, 1000)
    return {"errors": errors, "images": images, "tables": tables, "th": th_background,
            "width": width}


def assert_clean(got: dict, min_images: int) -> None:
    assert got["errors"] == [], got["errors"]
    assert len(got["images"]) >= min_images
    bad = [src for src, complete, width in got["images"] if not (complete and width > 0)]
    assert bad == [], f"images that did not load: {bad}"
    assert got["th"] == "rgb(238, 238, 238)", "racfmu.css did not apply"
    assert got["width"] <= 1280, f"the page scrolls sideways in a 1280 px window: {got['width']}"


def test_study_report_in_chromium(browser, built, tmp_path):
    """``racfmu reproduce`` (native engine, the paper's runs, 3 s): the report loads clean,
    its figures load, the verdict table has one row per claim with a verdict, and the
    metrics table one row per paper run."""
    out = tmp_path / "report"
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "reproduce",
                          str(built / "native" / "ClosedLoop.ssp"), "--no-sweeps",
                          "--stop-time", "3", "--out", str(out), "--quiet", "--workers", "2"],
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-2000:]
    from racfmu.design import run_design
    from racfmu.model import load_model
    from racfmu.study.claims import judge_claims
    from racfmu.study.reproduce import SCENARIOS

    got = open_page(browser, out / "index.html", "study_report")
    assert_clean(got, min_images=5)
    metrics = json.loads((out / "metrics.json").read_text())
    metrics["beyond"] = json.loads((out / "beyond.json").read_text())
    claims = judge_claims(metrics, run_design(load_model()))
    verdicts = got["tables"]["verdicts"]
    assert [(row[0], row[3]) for row in verdicts] == [(c.text, c.verdict) for c in claims]
    assert len(got["tables"]["metrics"]) == sum(len(m) for m in SCENARIOS.values())


def test_campaign_report_in_chromium(browser, built, tmp_path):
    """A 12-case campaign (native engine): its report loads clean with the envelope and the
    scatter plots, the violation table has a row per mode and requirement, the worst cases
    their re-run commands."""
    spec = tmp_path / "spec.toml"
    spec.write_text('samples = 12\nseed = 3\nstop_time = 3.0\nstep_size = 0.001\n'
                    'sampling = "random"\n\n[dispersions]\n'
                    '"plant.Lambda" = {uniform = [0.5, 1.0]}\n'
                    '"plant.alpha0" = {uniform = [-0.03, 0.03]}\n\n'
                    '[requirements]\nrms_e = 0.05\nmax_u = 0.35\n')
    out = tmp_path / "c"
    res = subprocess.run([sys.executable, "-m", "racfmu.cli", "campaign", str(spec), "--out",
                          str(out), "--build-dir", str(built), "--workers", "2", "--quiet"],
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-2000:]
    got = open_page(browser, out / "index.html", "campaign_report")
    assert_clean(got, min_images=2)
    assert len(got["tables"]["violations"]) >= 3
    assert got["tables"]["worst"] and any("racfmu simulate" in " ".join(r)
                                          for r in got["tables"]["worst"])


def test_fmu_documentation_in_chromium(browser, built, tmp_path):
    """The controller FMU's documentation/ (index.html and racfmu.css, from the FMU): every
    variable in the variables table, the step limits of its design."""
    with zipfile.ZipFile(built / "RobustAdaptiveController.fmu") as z:
        z.extractall(tmp_path / "fmu", [n for n in z.namelist()
                                        if n.startswith("documentation/")])
        md = z.read("modelDescription.xml").decode()
    got = open_page(browser, tmp_path / "fmu" / "documentation" / "index.html",
                    "fmu_RobustAdaptiveController")
    assert_clean(got, min_images=0)
    assert len(got["tables"]["variables"]) == md.count("<ScalarVariable")
