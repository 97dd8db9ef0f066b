"""``rendezvous report``: the page of a sweep, tested in a real browser, and its clips.

A small kinematic sweep whose robots start gathered near p*: without noise every run
gathers, with 0.2 m of position noise none does, so two of its four cells fail. The
report's page is loaded in headless Chromium (Debian's ``chromium`` and
``chromium-driver``, driven by Selenium; nothing is downloaded): no console error, a
click on a failing cell lists that cell's runs, and its clip's video element loads and
plays. Without Chromium the browser test is skipped, saying so (``.ci/run`` installs
it). The clips are reproducible bit for bit and cached.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from pathlib import Path

import pytest

from rendezvous.cli import main
from rendezvous.errors import OwnershipError, ScenarioError
from rendezvous.viz.report import write_report

SPEC = """
name = "gathered"
scenario = "paper"
backend = "kinematic"
seeds = [0, 1]
set = ["duration_s=15", "robots=[{name='leader', x_m=-0.5, y_m=0.0, informed=true, k_v=60.0}, \
{name='f1', x_m=-0.75, y_m=0.0}, {name='f2', x_m=-0.625, y_m=0.25}, \
{name='f3', x_m=-0.625, y_m=-0.25}, {name='f4', x_m=-0.875, y_m=0.25}, \
{name='f5', x_m=-0.875, y_m=-0.25}]"]

[parameters]
"perturbations.sensing.position_noise_m" = [0.0, 0.2]
"perturbations.sensing.dropout_probability" = [0.0, 0.5]
"""
CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")


def _tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("report")
    spec = tmp / "gathered.toml"
    spec.write_text(SPEC)
    out = tmp / "sweep"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    return spec, out


@pytest.fixture(scope="module")
def report(sweep) -> Path:
    spec, out = sweep
    assert main(["report", str(out), "--spec", str(spec), "--quiet"]) == 0
    return out / "report" / "index.html"


def test_the_page_holds_every_cell_and_a_clip_per_failing_cell(report):
    page = report.read_text()
    assert "http://" not in page and "https://" not in page  # nothing fetched
    data = json.loads(page.split('id="report-data">')[1].split("</script>")[0])
    cells = data["cells"].values()
    assert sorted((c["k"], c["n"]) for c in cells) == [(0, 2), (0, 2), (2, 2), (2, 2)]
    for c in cells:
        clips = [it["clip"] for it in c["items"] if it["clip"]]
        assert len(clips) == (1 if c["k"] < c["n"] else 0), c["label"]
        for clip in clips:
            assert (report.parent / clip).stat().st_size > 2000
    # the worst first: both failing runs broke at 15 s (convergence): seed 0 first
    failing = [it for c in cells for it in c["items"] if it["clip"]]
    assert all(it["seed"] == 0 and it["broken"] == "convergence" for it in failing)


def test_clips_are_cached_and_reproducible_bit_for_bit(sweep, report, tmp_path):
    spec, out = sweep
    before = _tree(report.parent)
    t0 = time.perf_counter()
    write_report(out, spec=str(spec), progress=False)  # every clip from the cache
    cached_s = time.perf_counter() - t0
    assert _tree(report.parent) == before
    fresh = tmp_path / "fresh"  # the same clips rendered anew
    write_report(out, spec=str(spec), out=fresh, progress=False)
    again = _tree(fresh)
    assert {k: v for k, v in again.items() if k.startswith("clip-")} == \
        {k: v for k, v in before.items() if k.startswith("clip-")}
    assert cached_s < 20.0


def test_the_report_folder_follows_the_ownership_rule(sweep, report, tmp_path, capsys):
    from test_ownership import forged_manifest, refused, user_folder

    spec, out = sweep
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("my notes")
    with pytest.raises(OwnershipError, match="notes.txt"):
        write_report(out, spec=str(spec), out=mine, progress=False)
    assert (mine / "notes.txt").read_text() == "my notes" and len(list(mine.iterdir())) == 1
    # the command, on user files, a link to a user folder and forged markers: exit 2, one
    # line, every byte under tmp_path unchanged (the sweep folder lives elsewhere)
    base = ["report", str(out), "--spec", str(spec), "--quiet", "--out"]
    refused(capsys, tmp_path, [*base, str(mine)], "notes.txt")
    u = user_folder(tmp_path / "u", **{"index.html": "<p>my page</p>", "clips.json": "{}"})
    refused(capsys, tmp_path, [*base, str(u)], "clips.json")
    (tmp_path / "link").symlink_to(u, target_is_directory=True)
    refused(capsys, tmp_path, [*base, str(tmp_path / "link")], "symbolic link")
    forged = user_folder(tmp_path / "forged", **{"index.html": "<p>mine</p>"})
    forged_manifest(forged, "report", [])  # a valid manifest that does not list the page
    refused(capsys, tmp_path, [*base, str(forged)], "index.html")
    capsys.readouterr()
    with pytest.raises(ScenarioError, match="--clips: must be an integer in \\[0, 100\\]"):
        write_report(out, spec=str(spec), clips=-1, progress=False)
    assert main(["report", str(tmp_path / "nothing-here"), "--quiet"]) == 2


@pytest.mark.skipif(not (CHROMIUM and DRIVER), reason="Chromium or chromedriver not installed "
                    "(apt install chromium chromium-driver; .ci/run installs them)")
def test_the_page_in_a_browser_lists_a_failing_cell_and_plays_its_clip(report):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--mute-audio",
                 "--autoplay-policy=no-user-gesture-required",
                 f"--user-data-dir={report.parent.parent / '.chromium-profile'}"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    env = dict(os.environ, SE_OFFLINE="true")
    driver = webdriver.Chrome(options=opts, service=Service(DRIVER, env=env))
    try:
        driver.set_page_load_timeout(60)
        driver.get(report.as_uri())
        cell = driver.find_element(By.CSS_SELECTOR, "td.cell.failing")
        cell.click()
        WebDriverWait(driver, 20).until(
            lambda d: len(d.find_elements(By.CSS_SELECTOR, "#runs tr[data-run]")) == 2)
        rows = driver.find_elements(By.CSS_SELECTOR, "#runs tr[data-run]")
        assert all(r.get_attribute("class") == "fail" for r in rows)
        video = driver.find_element(By.CSS_SELECTOR, ".clip video")
        driver.execute_script("arguments[0].play();", video)
        WebDriverWait(driver, 30).until(
            lambda d: d.execute_script("return arguments[0].readyState;", video) >= 2)
        t0 = driver.execute_script("return arguments[0].currentTime;", video)
        WebDriverWait(driver, 30).until(
            lambda d: d.execute_script("return arguments[0].currentTime;", video) > t0 + 0.2)
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert not errors, errors
    finally:
        driver.quit()
