"""Screenshot a review page in headless Chromium: ``python scripts/screenshot_review_page.py REVIEW.html OUT.png``.

How ``artifacts/demo/review_page.png`` is made from ``runs/demo/report/review.html``.
"""

import shutil
import sys
from pathlib import Path

from selenium import webdriver


def main(page: str, out: str) -> None:
    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,1000"):
        options.add_argument(flag)
    browser = webdriver.Chrome(options=options, service=webdriver.ChromeService(shutil.which("chromedriver")))
    try:
        browser.get(Path(page).resolve().as_uri())
        browser.save_screenshot(out)
    finally:
        browser.quit()


if __name__ == "__main__":
    main(*sys.argv[1:3])
