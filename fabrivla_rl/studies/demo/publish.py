"""Publish a demo's report as a results folder: ``fabrivla-rl demo --publish DIR``.

What the committed ``artifacts/demo`` holds, made by a command instead of by hand: the report
(``report.md`` / ``report.json``), its plots, the compact tables its figures are computed from
(``tables/``), the videos of its replayed top- and bottom-ranked episodes (``videos/``, the
report's links pointed there), and a screenshot of the review page in headless Chromium (``review_page.png``;
skipped, with a line saying why, where Chromium or Selenium is not installed). The review page
itself stays in the demo folder: its video links point into it.

Examples:
    >>> publish_report("runs/demo/report", "artifacts/demo")  # doctest: +SKIP
    ['report.md', 'report.json', 'calibration_report.png', 'stress_report.png', 'tables', 'review_page.png']
"""

from __future__ import annotations

import shutil
from pathlib import Path

#: The report's files that a results folder keeps (the plots are the ``*.png`` beside them).
REPORT_FILES = ("report.md", "report.json")
SCREENSHOT = "review_page.png"
SCREENSHOT_TRIES = 3
VIDEOS = "videos"


def publish_report(report: str | Path, dest: str | Path, say=print, shoot: bool = True) -> list[str]:
    """Copy the demo report folder ``report`` into ``dest`` (replacing what the names there held);
    returns the names written. The folder is assembled beside ``dest`` and renamed into place, so
    an interrupted publish leaves the previous results whole. ``shoot=False`` leaves out the
    screenshot (a comparison with the committed results, where pixels are not compared)."""
    from fabrivla_rl.data.writer_lock import exclusive_writer
    from fabrivla_rl.errors import DataError

    report, dest = Path(report), Path(dest)
    missing = [name for name in REPORT_FILES if not (report / name).exists()]
    if missing:
        raise DataError(f"{report} holds no finished demo report ({', '.join(missing)} missing)")
    with exclusive_writer(dest):  # one writer per results folder (a second one is refused here)
        staging, old = dest.with_name(f".{dest.name}.publishing"), dest.with_name(f".{dest.name}.replaced")
        for leftover in (staging, old):
            shutil.rmtree(leftover, ignore_errors=True)
        staging.mkdir()
        names = []
        for src in [*(report / n for n in REPORT_FILES), *sorted(report.glob("*.png"))]:
            shutil.copy2(src, staging / src.name)
            names.append(src.name)
        if _copy_videos(report, staging):
            names.append(VIDEOS)
        if (report / "tables").is_dir():
            shutil.copytree(report / "tables", staging / "tables")
            names.append("tables")
        if shoot:
            why_not = screenshot(report / "review.html", staging / SCREENSHOT)
            if why_not:
                say(f"{SCREENSHOT} not made: {why_not}")
            else:
                names.append(SCREENSHOT)
        dest.rename(old)  # two renames: an interrupted publish leaves the old folder or the new one whole
        staging.rename(dest)
        shutil.rmtree(old, ignore_errors=True)
    return names


def _copy_videos(report: Path, staging: Path) -> bool:
    """Copy the replayed episodes' videos the report links (paths into the demo folder) into
    ``staging/videos`` and point the report's links there, so that they open from the results folder."""
    import json

    record = json.loads((staging / "report.json").read_text())
    linked = [v for v in record.get("videos", []) if v.get("video")]
    if not linked:
        return False
    markdown = (staging / "report.md").read_text()
    (staging / VIDEOS).mkdir()
    for v in linked:
        src = (report / v["video"]).resolve()
        if not src.exists():
            continue
        published = f"{VIDEOS}/{v['item']:06d}{src.suffix}"
        shutil.copy2(src, staging / published)
        markdown = markdown.replace(f"]({v['video']})", f"]({published})")
        v["video"] = published
    (staging / "report.json").write_text(json.dumps(record, indent=2))
    (staging / "report.md").write_text(markdown)
    return True


def screenshot(page: Path, png: Path, size: tuple[int, int] = (1400, 1000)) -> str | None:
    """Save a headless-Chromium screenshot of the HTML file ``page``; returns why not (``None``: saved)."""
    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if not page.exists():
        return f"{page} does not exist"
    if chromium is None or driver is None:
        return (
            "Debian's chromium and chromium-driver are not installed (sudo apt-get install -y chromium chromium-driver)"
        )
    try:
        from selenium import webdriver
        from selenium.common.exceptions import WebDriverException
    except ImportError:
        return "selenium is not installed (pip install selenium)"
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", f"--window-size={size[0]},{size[1]}"):
        options.add_argument(flag)
    failed = None
    for _ in range(SCREENSHOT_TRIES):  # a loaded machine can time chromedriver out once ("aborted by navigation")
        browser = None
        try:
            browser = webdriver.Chrome(options=options, service=webdriver.ChromeService(driver))
            browser.get(page.resolve().as_uri())
            browser.save_screenshot(str(png))
            return None
        except WebDriverException as err:
            failed = (err.msg or type(err).__name__).splitlines()[0]
        finally:
            if browser is not None:
                browser.quit()
    return f"Chromium failed {SCREENSHOT_TRIES} times ({failed})"
