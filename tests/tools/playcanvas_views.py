"""PlayCanvas's engine (npm playcanvas in web/node_modules) on an export, at every photo:
its gsplat component and its unified renderer, with the default minimum pixel size and with
none, against our classic render. Usage: python tests/tools/playcanvas_views.py EXPORT_DIR
(EXPORT_DIR holds scene.ply and cameras.json, as `glados export` writes them)."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from glados.io.cameras import read_cameras_json  # noqa: E402
from glados.io.ply import read_ply  # noqa: E402
from glados.render import render  # noqa: E402
from glados.stages.common import psnr  # noqa: E402
from helpers.web_page import CHROMIUM, WEBGL_ARGS  # noqa: E402
from test_web_tour import playcanvas_at  # noqa: E402


def main(export: Path) -> None:
    from playwright.sync_api import sync_playwright

    scene = read_ply(export / "scene.ply")
    with sync_playwright() as p, tempfile.TemporaryDirectory() as tmp:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=WEBGL_ARGS)
        for name, cam in read_cameras_json(export / "cameras.json"):
            if name.startswith("anchor"):
                continue
            with torch.no_grad():
                ours = render(scene, cam, torch.zeros(3)).rgb.clamp(0, 1)
            for params in ({}, {"unified": 1}, {"unified": 1, "minpx": 0}):
                seen = playcanvas_at(browser, export / "scene.ply", cam, Path(tmp) / "pc", **params)
                print(f"{name} {params or 'default'}: {psnr(seen, ours):.1f} dB against our classic render")
        browser.close()


if __name__ == "__main__":
    main(Path(sys.argv[1]))
