"""Open pages of the built site in headless Chromium and check that they work offline.

    python docs/check_browser.py out/docs/html [--screenshots out/docs/screenshots]

Serves the site on 127.0.0.1, blocks every request to any other host, and for each page
checks: no failed request (blocked, unreachable or HTTP >= 400), no console error and no
uncaught exception, every image loaded, every equation typeset by MathJax (no raw TeX left,
no MathJax error), and the page's minimum numbers of equations and figures. Saves a full-page
screenshot of each page. Exit status 0 when every page passes; 2 when Chromium is missing.
"""

from __future__ import annotations

import argparse
import functools
import http.server
import shutil
import sys
import threading
from pathlib import Path

# page -> (minimum equations, minimum figures)
PAGES = {
    "index.html": (0, 1),
    "model.html": (40, 0),
    "tutorials/faults_benchmark.html": (1, 1),
}
CHROMIUM = ("chromium", "chromium-browser", "google-chrome")

PAGE_STATE = """() => {
  const math = [...document.querySelectorAll('.math')];
  const raw = math.filter(e => !e.querySelector('mjx-container'));
  const imgs = [...document.querySelectorAll('article img')];
  return {
    math: math.length,
    typeset: document.querySelectorAll('mjx-container').length,
    untypeset: raw.slice(0, 3).map(e => e.textContent.slice(0, 80)),
    merror: [...document.querySelectorAll('mjx-merror')].map(
      e => (e.getAttribute('data-mjx-error') || '') + ': ' + e.textContent.slice(0, 60)),
    images: imgs.length,
    broken: imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.src),
    title: document.title,
  };
}"""


def find_chromium() -> str | None:
    for name in CHROMIUM:
        path = shutil.which(name)
        if path:
            return path
    return None


def serve(root: Path) -> tuple[http.server.ThreadingHTTPServer, str]:
    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args) -> None:
            pass

    handler = functools.partial(Quiet, directory=str(root))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}/"


def check(site: Path, shots: Path, chromium: str) -> list[str]:
    from playwright.sync_api import sync_playwright

    shots.mkdir(parents=True, exist_ok=True)
    server, base = serve(site)
    problems: list[str] = []
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
            for page_path, (min_math, min_images) in PAGES.items():
                page = browser.new_page(viewport={"width": 1280, "height": 900})
                errors: list[str] = []

                def route(r, errors=errors):
                    if r.request.url.startswith(base):
                        return r.continue_()
                    errors.append(f"request outside the site: {r.request.url}")
                    return r.abort()

                page.route("**/*", route)
                page.on("requestfailed", lambda r, e=errors: e.append(f"failed: {r.url}"))
                page.on(
                    "response",
                    lambda r, e=errors: r.status >= 400 and e.append(f"HTTP {r.status}: {r.url}"),
                )
                page.on(
                    "console",
                    lambda m, e=errors: m.type == "error" and e.append(f"console: {m.text}"),
                )
                page.on("pageerror", lambda exc, e=errors: e.append(f"exception: {exc}"))
                page.goto(base + page_path, wait_until="load")
                page.wait_for_function(
                    "() => !document.querySelector('.math') || "
                    "(window.MathJax && MathJax.startup && MathJax.startup.promise)",
                    timeout=30_000,
                )
                page.evaluate(
                    "() => window.MathJax && MathJax.startup ? MathJax.startup.promise : null"
                )
                state = page.evaluate(PAGE_STATE)
                page.screenshot(path=str(shots / (page_path.replace("/", "_") + ".png")),
                                full_page=True)  # fmt: skip
                page.close()
                mine = list(errors)
                if state["math"] < min_math:
                    mine.append(f"{state['math']} equations, expected at least {min_math}")
                if state["untypeset"]:
                    mine.append(f"equations not typeset: {state['untypeset']}")
                if state["merror"]:
                    mine.append(f"MathJax errors: {state['merror']}")
                if state["images"] < min_images:
                    mine.append(f"{state['images']} figures, expected at least {min_images}")
                if state["broken"]:
                    mine.append(f"images not loaded: {state['broken']}")
                status = "ok" if not mine else "FAILED"
                print(
                    f"{page_path}: {status} ({state['typeset']} equations typeset, "
                    f"{state['images']} figures) - {state['title']}"
                )
                problems += [f"{page_path}: {p}" for p in mine]
            browser.close()
    finally:
        server.shutdown()
    return problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("site", type=Path, help="the built HTML site (out/docs/html)")
    p.add_argument("--screenshots", type=Path, default=Path("out/docs/screenshots"))
    args = p.parse_args(argv)
    chromium = find_chromium()
    if chromium is None:
        print("check_browser: no Chromium found (make docs-deps installs Debian's chromium)")
        return 2
    problems = check(args.site, args.screenshots, chromium)
    for line in problems:
        print("  " + line)
    print(f"screenshots in {args.screenshots}/")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
