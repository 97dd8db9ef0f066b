"""A screenshot of a report page as a reader sees it: a failing cell clicked, its clip playing.

    .venv/bin/python scripts/report_screenshot.py runs/sweep/slip/report/index.html \
        media/report.png [--cell 'wheel_mu_scale = 0.02, torque_limit_scale = 1']

Opens the page in headless Chromium (Debian's ``chromium`` and ``chromium-driver``,
driven by Selenium; nothing is downloaded), clicks the first failing cell (or the
first whose title contains ``--cell``), plays the first clip for a second and saves
the window as a PNG. ``media/report.png`` was made this way from the ``slip_vs_torque``
sweep (the docs' "Robustness sweeps" page gives the command that ran it).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("page", type=Path, help="a report's index.html")
    ap.add_argument("out", type=Path, help="the PNG to write")
    ap.add_argument("--cell", default="", help="click the first failing cell whose title "
                    "contains this text (default: the first failing cell)")
    ap.add_argument("--size", default="1280x1700", help="window WIDTHxHEIGHT in px (the page "
                    "is cut at its end)")
    ap.add_argument("--colors", type=int, default=256, help="palette size of the PNG, 2 to "
                    "256 (a page is flat colour: 256 keeps it legible at a third of the bytes); "
                    "0: full colour")
    args = ap.parse_args(argv)
    chromium, driver_bin = shutil.which("chromium"), shutil.which("chromedriver")
    if not (chromium and driver_bin):
        print("report_screenshot: needs chromium and chromedriver "
              "(apt-get install chromium chromium-driver)", file=sys.stderr)
        return 2
    if not args.page.is_file():
        print(f"report_screenshot: page: no file {args.page}", file=sys.stderr)
        return 2
    try:
        w, h = (int(x) for x in args.size.lower().split("x"))
    except ValueError:
        w = h = 0
    if not (200 <= w <= 8000 and 200 <= h <= 16000):
        print(f"report_screenshot: --size: WIDTHxHEIGHT, 200..8000 x 200..16000 px, got "
              f"{args.size!r}", file=sys.stderr)
        return 2
    if args.colors != 0 and not 2 <= args.colors <= 256:
        print(f"report_screenshot: --colors: 0 or 2..256, got {args.colors}", file=sys.stderr)
        return 2

    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    with tempfile.TemporaryDirectory() as profile:
        opts = webdriver.ChromeOptions()
        opts.binary_location = chromium
        for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run",
                     "--disable-background-networking", "--disable-component-update",
                     "--disable-sync", "--mute-audio", "--hide-scrollbars",
                     "--autoplay-policy=no-user-gesture-required",
                     f"--window-size={w},{h}", f"--user-data-dir={profile}"):
            opts.add_argument(flag)
        driver = webdriver.Chrome(options=opts, service=Service(
            driver_bin, env=dict(os.environ, SE_OFFLINE="true")))
        try:
            driver.set_page_load_timeout(60)
            driver.get(args.page.resolve().as_uri())
            cells = [c for c in driver.find_elements(By.CSS_SELECTOR, "td.cell.failing")
                     if args.cell in (c.get_attribute("title") or "")]
            if not cells:
                print(f"report_screenshot: --cell: no failing cell with {args.cell!r} "
                      "in its title", file=sys.stderr)
                return 2
            cells[0].click()
            WebDriverWait(driver, 20).until(
                lambda d: d.find_elements(By.CSS_SELECTOR, "#runs tr[data-run]"))
            videos = driver.find_elements(By.CSS_SELECTOR, ".clip video")
            if videos:
                driver.execute_script("arguments[0].play();", videos[0])
                WebDriverWait(driver, 30).until(
                    lambda d: d.execute_script("return arguments[0].readyState;",
                                               videos[0]) >= 2)
                time.sleep(1.0)
                driver.execute_script("arguments[0].pause();", videos[0])
            png = driver.get_screenshot_as_png()
        finally:
            driver.quit()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if args.colors:
        import io

        from PIL import Image

        im = Image.open(io.BytesIO(png)).convert("RGB")
        im.quantize(colors=args.colors, method=Image.Quantize.MEDIANCUT,
                    dither=Image.Dither.NONE).save(args.out, optimize=True)
    else:
        args.out.write_bytes(png)
    print(f"report_screenshot: wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
