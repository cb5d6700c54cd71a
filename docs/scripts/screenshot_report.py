"""A screenshot of a store's report in headless Chromium, for the docs (docs/report-quick.png).

    aoa-compare run quick --out /tmp/quick && aoa-compare report /tmp/quick
    python docs/scripts/screenshot_report.py /tmp/quick/report.html docs/report-quick.png --height 2600

The whole page by default, its first screen with --first-screen (1280 x 900 CSS
pixels), or its top --height PX high.  Needs Chromium (Debian: apt-get install chromium; or name the program in
AOA_CHROMIUM) and Playwright for Python (pip install 'aoa-pathopt[browser]'); it
fails, saying why, if the page logs an error, fetches anything or shows a broken image.
"""

import argparse
import sys

from compare.report.browser import open_page
from models import InputError


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("page", help="an HTML file, e.g. DIR/report.html of aoa-compare report DIR")
    parser.add_argument("png", help="where to write the screenshot")
    parser.add_argument("--first-screen", action="store_true", help="only the first screen, not the whole page")
    parser.add_argument("--height", type=int, default=None, help="only the page's top, this many CSS pixels high")
    args = parser.parse_args(argv)
    try:
        check = open_page(args.page, screenshot=args.png, full_page=not args.first_screen, height_px=args.height)
    except InputError as exc:
        print(f"screenshot_report: {exc}", file=sys.stderr)
        return 2
    broken = [i["src"] for i in check.images if not (i["complete"] and i["width"] and i["height"])]
    problems = ([f"console: {e}" for e in check.console_errors] + [f"fetched: {r}" for r in check.requests]
                + [f"broken image: {b}..." for b in broken])
    for line in problems:
        print(f"screenshot_report: {args.page}: {line}", file=sys.stderr)
    print(f"wrote {args.png} ({len(check.images)} images, {len(problems)} problems)")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
