"""A static file server and a WebGL-capable headless Chromium, for the tour page's tests."""

from __future__ import annotations

import base64
import io
import threading
from contextlib import contextmanager
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Iterator

import numpy as np
from PIL import Image

CHROMIUM = "/usr/bin/chromium"
# Software WebGL (SwiftShader): Chromium refuses it without these on a machine with no GPU.
WEBGL_ARGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
              "--ignore-gpu-blocklist", "--disable-background-networking", "--no-first-run"]


class _Quiet(SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:  # the test's output is for what failed
        pass


@contextmanager
def static_server(folder: Path) -> Iterator[str]:
    """``python -m http.server`` on ``folder``, in a thread: yields its URL."""
    server = ThreadingHTTPServer(("127.0.0.1", 0), partial(_Quiet, directory=str(folder)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()


def canvas_pixels(page, selector: str = "#scene") -> np.ndarray:
    """The canvas's own pixels (its drawing buffer, not a screenshot of the page), RGB uint8."""
    url = page.evaluate(f"() => document.querySelector({selector!r}).toDataURL('image/png')")
    data = base64.b64decode(url.split(",", 1)[1])
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
