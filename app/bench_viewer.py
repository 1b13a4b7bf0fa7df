"""How a big scene reaches a browser's viewer: ``python -m app.bench_viewer N [N ...]``.

For each size, one viewer of the app's pool shows a synthetic scene of N splats; headless
Chromium (software WebGL) opens it. Measured: the seconds from opening the page to the
"loading N splats…" notice, to that notice going (it leaves behind the last chunk, on the
same stream), to the canvas showing splats; how many splats were sent, in how many
chunks; the page's JavaScript heap. One JSON line per size on stdout (``glados bench
viewer`` makes a table of them).
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

CHROMIUM = "/usr/bin/chromium"
WEBGL_ARGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
              "--ignore-gpu-blocklist", "--no-first-run"]
NOTICE = ".mantine-Notification-root"
FPS_JS = """() => new Promise(done => { let n = 0; const t0 = performance.now();
  const tick = () => { n++; const dt = performance.now() - t0;
    if (dt < 10000) requestAnimationFrame(tick); else done(n / (dt / 1000)); };
  requestAnimationFrame(tick); })"""


def _scene(n: int):
    from glados.camera import look_at
    from glados.eval.bench_render import benchmark_scene

    home = look_at((0.0, 0.0, -1.0), (0.0, 0.0, 4.0), width=640, height=480, fov_y_deg=60.0)
    return benchmark_scene(n), home


def _shot(page) -> np.ndarray:
    """The canvas's pixels (a page screenshot of its box: an element screenshot waits for a
    canvas that redraws all the time to be 'stable')."""
    from io import BytesIO

    from PIL import Image

    box = page.locator("canvas").first.bounding_box()
    png = page.screenshot(clip=box, timeout=60_000, animations="disabled")
    return np.asarray(Image.open(BytesIO(png)))[..., :3].astype(int)


def _drawn(page, blank: np.ndarray) -> float:
    shot = _shot(page)
    return float((np.abs(shot - blank).max(-1) > 40).mean()) if shot.shape == blank.shape else 1.0


def measure(browser, pool, n: int, timeout_s: float = 600.0) -> dict:
    from .viewer_data import chunk_slices

    g, home = _scene(n)
    viewer = pool.get(f"bench-{n}")
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.set_default_timeout(timeout_s * 1000)
    page.goto(f"http://127.0.0.1:{viewer.port}/")
    page.locator("canvas").first.wait_for(timeout=60_000)
    page.wait_for_timeout(2000)
    blank = _shot(page)
    t0 = time.perf_counter()
    viewer.show(g, home=home)
    t_sent = time.perf_counter() - t0
    loading = page.locator(NOTICE).filter(has_text="loading").first
    loading.wait_for(timeout=timeout_s * 1000)
    t_notice = time.perf_counter() - t0
    text = loading.inner_text()
    loading.wait_for(state="detached", timeout=timeout_s * 1000)
    t_arrived = time.perf_counter() - t0
    print(f"{n:,}: notice {t_notice:.1f} s, all arrived {t_arrived:.1f} s", file=sys.stderr, flush=True)
    fps = page.evaluate(FPS_JS)  # frames the page draws a second now that the splats are in
    drawn, t_drawn = 0.0, None
    try:
        while drawn <= 0.01 and time.perf_counter() - t0 < timeout_s:
            drawn = _drawn(page, blank)
        t_drawn = time.perf_counter() - t0
    except Exception as exc:  # no frame to take a screenshot of within its timeout
        print(f"{n:,}: no screenshot: {str(exc).splitlines()[0]}", file=sys.stderr, flush=True)
    heap = page.evaluate("() => performance.memory ? performance.memory.usedJSHeapSize : null")
    sent = len(viewer.arrays["centers"])
    page.close()
    pool.release(f"bench-{n}")
    return {"splats": n, "sent": sent, "chunks": len(chunk_slices(sent, viewer.chunk_splats)),
            "server_send_s": round(t_sent, 2), "notice_s": round(t_notice, 2), "arrived_s": round(t_arrived, 2),
            "drawn_s": None if t_drawn is None else round(t_drawn, 2), "drawn_fraction": round(drawn, 3),
            "fps": round(fps, 2), "notice": text.strip(),
            "js_heap_mb": round(heap / 1e6, 1) if heap else None}


def main(argv: list[str]) -> int:
    from playwright.sync_api import sync_playwright

    from .viewer import ViewerPool

    sizes = [int(float(a)) for a in argv] or [1_000_000]
    pool = ViewerPool(host="127.0.0.1", ports=range(8170, 8180))
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=WEBGL_ARGS)
        try:
            for n in sizes:
                print(json.dumps(measure(browser, pool, n)), flush=True)
        finally:
            browser.close()
            pool.release_all()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
