"""Issue 16: the web formats through splat-transform, the tour page with its vendored renderer
(Spark on three.js) in headless Chromium, and that renderer against our own, in both of its
antialiasing conventions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from glados.io.cameras import read_cameras_json
from glados.io.ply import read_ply
from glados.render import render
from glados.stages.common import psnr
from glados.web.formats import FORMATS, SplatTransformMissing, convert, find_splat_transform, to_ply

from helpers.web_page import CHROMIUM, WEBGL_ARGS, canvas_pixels, static_server

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "static" / "examples" / "tum_office_desk"
NODE_MODULES = ROOT / "web" / "node_modules"
NEEDS_TOOL = pytest.mark.skipif(find_splat_transform() is None,
                                reason="splat-transform is not installed (npm ci --prefix web; the README's test command runs it)")
NEEDS_CHROMIUM = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The bundled pair built at the test preset and exported: (export folder, session); its
    photos fitted in both antialiasing conventions at the end, as the cpu preset does (fewer steps)."""
    from glados.settings.config import preset
    from glados.export import export_scene
    from glados.pipeline import Pipeline
    from glados.sessions.store import SessionStore

    root = tmp_path_factory.mktemp("web")
    cfg = preset("test")
    cfg.refine.both_conventions_steps = 20  # the cpu preset: at most 50
    # 64-px scenes after 20 coarse steps sit ~25 dB from their photos, too far for the photo
    # terms of that fit to make the conventions agree: the weight on their difference does
    cfg.refine.both_conventions_agreement = 4.0
    session = SessionStore(root / "sessions").create([EXAMPLE / "view_a.jpg", EXAMPLE / "view_b.jpg"], cfg, seed=0)
    Pipeline(session).run_all()
    export_scene(session, root / "export")
    return root / "export", session


def _ours(scene, cam, mode: str = "classic") -> torch.Tensor:
    with torch.no_grad():
        return render(scene, cam, torch.zeros(3), mode=mode).rgb.clamp(0, 1)


def test_the_vendored_renderer_is_npms_own_copy():
    if not NODE_MODULES.is_dir():
        pytest.skip("web/node_modules is absent (npm ci --prefix web; the README's test command runs it)")
    from glados.web.tour import VENDOR_DIR

    pairs = {
        "spark/spark.module.min.js": "@sparkjsdev/spark/dist/spark.module.min.js",
        "spark/LICENSE": "@sparkjsdev/spark/LICENSE",
        "three/three.module.min.js": "three/build/three.module.min.js",
        "three/three.core.min.js": "three/build/three.core.min.js",
        "three/LICENSE": "three/LICENSE",
        "three/addons/controls/OrbitControls.js": "three/examples/jsm/controls/OrbitControls.js",
        "three/addons/postprocessing/Pass.js": "three/examples/jsm/postprocessing/Pass.js",
    }
    for ours, npm in pairs.items():
        assert (VENDOR_DIR / ours).read_bytes() == (NODE_MODULES / npm).read_bytes(), ours
    pinned = json.loads((ROOT / "web" / "package.json").read_text())["dependencies"]
    assert json.loads((NODE_MODULES / "@sparkjsdev/spark/package.json").read_text())["version"] == pinned["@sparkjsdev/spark"]
    assert json.loads((NODE_MODULES / "three/package.json").read_text())["version"] == pinned["three"]


def test_a_missing_tool_is_said_with_how_to_get_it(tmp_path, monkeypatch):
    monkeypatch.setenv("GLADOS_SPLAT_TRANSFORM", str(tmp_path / "no-such-tool"))
    with pytest.raises(SplatTransformMissing, match="npm ci --prefix web"):
        convert(tmp_path / "scene.ply", tmp_path / "scene.sog", "sog")
    with pytest.raises(ValueError, match="unknown web format"):
        convert(tmp_path / "scene.ply", tmp_path / "scene.xyz", "xyz")


@NEEDS_TOOL
@pytest.mark.slow
def test_each_web_format_is_smaller_and_reads_back_close_to_the_ply(exported, tmp_path):
    """Each format written by splat-transform, read back by splat-transform (its decoder, not
    our writer) as a .ply, rendered by us at view A against the .ply's own render."""
    folder, _ = exported
    ply = folder / "scene.ply"
    scene = read_ply(ply)
    cam_a = read_cameras_json(folder / "cameras.json")[0][1]
    reference = _ours(scene, cam_a)
    scores = {}
    for fmt, ext in FORMATS.items():
        out = convert(ply, tmp_path / f"scene{ext}", fmt)
        got = read_ply(to_ply(out, tmp_path / f"decoded-{fmt}.ply"))
        score = psnr(_ours(got, cam_a), reference)
        print(f"{fmt}: {out.stat().st_size / 1e3:.0f} kB against {ply.stat().st_size / 1e3:.0f} kB; "
              f"{len(got)} of {len(scene)} splats; view A {score:.1f} dB against the .ply")
        assert len(got) == len(scene)
        assert out.stat().st_size < 0.5 * ply.stat().st_size
        scores[fmt] = score
    # quantised formats: 46.0 (spz), 57.5 (sog), 45.4 dB (compressed-ply) measured on this
    # 64-px scene; a turned axis or a misread field scores below 15
    assert min(scores.values()) >= 30.0, scores


def _browser():
    from playwright.sync_api import sync_playwright

    p = sync_playwright().start()
    return p, p.chromium.launch(executable_path=CHROMIUM, headless=True, args=WEBGL_ARGS)


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian's chromium is not installed")
    p, b = _browser()
    yield b
    b.close()
    p.stop()


def _open(browser, url: str, size: tuple[int, int] = (480, 420)):
    page = browser.new_page(viewport={"width": size[0], "height": size[1]})  # software WebGL: a small window
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    try:
        page.wait_for_function("() => document.body.dataset.ready === '1' || document.body.dataset.error",
                               timeout=120_000)
    except Exception as exc:
        raise AssertionError(f"the page never got ready: {errors}") from exc
    assert not page.evaluate("() => document.body.dataset.error"), (page.evaluate("() => document.body.dataset.error"), errors)
    return page


def _spark_at_views(browser, page_dir: Path, cams, mode: str) -> list[torch.Tensor]:
    """What Spark draws at each of ``cams`` on the tour page in ``page_dir``, its canvas at the
    first camera's size, in ``mode`` (the page's convention)."""
    w, h = cams[0][1].width, cams[0][1].height
    with static_server(page_dir) as url:
        page = _open(browser, f"{url}index.html?mode={mode}&width={w}&height={h}")
        seen = []
        for i in range(len(cams)):
            page.evaluate(f"() => window.glados.view({i})")
            seen.append(torch.from_numpy(canvas_pixels(page).astype(np.float32) / 255))
        page.close()
    return seen


def _tour(folder: Path, out: Path, compress: bool):
    from glados.camera import trajectory
    from glados.web.tour import write_tour_page

    cams = read_cameras_json(folder / "cameras.json")[:2]
    return write_tour_page(out, folder / "scene.ply", cams, trajectory(cams[0][1], cams[1][1], 60), compress=compress)


@NEEDS_CHROMIUM
@pytest.mark.slow
@pytest.mark.browser
def test_the_vendored_renderer_draws_our_export_as_we_do(exported, browser, tmp_path):
    """Spark at view A and B of the exported .ply, its canvas at the camera's own size, against
    our render of the same file: in the classic conventions and in Spark's own default."""
    folder, _ = exported
    page_dir = _tour(folder, tmp_path / "page", compress=False).folder
    scene = read_ply(folder / "scene.ply")
    cams = read_cameras_json(folder / "cameras.json")[:2]
    for mode in ("classic", "antialiased"):
        for (name, cam), seen in zip(cams, _spark_at_views(browser, page_dir, cams, mode)):
            ours_mode = "spark" if mode == "antialiased" else mode  # Spark's default is our "spark" mode
            as_ours, look = psnr(seen, _ours(scene, cam, ours_mode)), psnr(seen, _ours(scene, cam))
            print(f"Spark ({mode}) at {name}: {as_ours:.1f} dB against our {ours_mode} render, "
                  f"{look:.1f} dB against our classic one")
            if mode == "classic":  # the page's own settings: what a visitor of it sees
                assert as_ours >= 40.0, (name, as_ours)  # 48.0 and 47.6 dB measured
            else:
                # Spark's default is our "spark" mode (antialiased, sorted by distance from
                # the camera): 46.1 and 46.8 dB measured; against our classic render, what the
                # issue asks, 38.7 and 36.6, 37.1 and 35.3 since the fit weighs squared errors too
                # (30.0 and 28.3 before it weighed the two conventions' difference: see the fixture)
                assert as_ours >= 40.0 and look >= 35.0, (name, as_ours, look)


@NEEDS_CHROMIUM
@pytest.mark.slow
@pytest.mark.browser
def test_the_vendored_renderer_turns_degree_1_colour_with_the_direction_as_we_do(exported, browser, tmp_path):
    """A tour whose photos overlap is exported with degree-1 colour (the last photo fit gives
    each splat a colour per direction): Spark must turn it as our renderer does. The same
    export with a colour that shifts along each axis of the view direction (a flipped or
    swapped axis in either renderer shows as a wrong tint), classic conventions."""
    from glados.camera import trajectory
    from glados.io.ply import write_ply
    from glados.web.tour import write_tour_page

    folder, _ = exported
    flat = read_ply(folder / "scene.ply")
    scene = flat.with_sh_degree(1)
    scene.sh[:, 1:] = 0.0
    scene.sh[:, 1, 0], scene.sh[:, 2, 1], scene.sh[:, 3, 2] = 0.5, -0.5, 0.5  # (y, z, x) of the direction
    write_ply(tmp_path / "shaded.ply", scene)
    cams = read_cameras_json(folder / "cameras.json")[:2]
    page_dir = write_tour_page(tmp_path / "page", tmp_path / "shaded.ply", cams,
                               trajectory(cams[0][1], cams[1][1], 10), compress=False).folder
    for (name, cam), seen in zip(cams, _spark_at_views(browser, page_dir, cams, "classic")):
        as_ours, as_flat = psnr(seen, _ours(scene, cam)), psnr(seen, _ours(flat, cam))
        print(f"Spark at {name}: {as_ours:.1f} dB against our render with the turning colour, "
              f"{as_flat:.1f} dB against ours without it")
        assert as_flat < 30.0, (name, as_flat)  # the colour does turn visibly...
        assert as_ours >= 40.0, (name, as_ours)  # ...and Spark turns it as we do


@NEEDS_CHROMIUM
@pytest.mark.slow
@pytest.mark.browser
def test_the_tour_page_starts_at_view_a_and_plays_the_path_to_view_b(exported, browser, tmp_path):
    folder, _ = exported
    tour = _tour(folder, tmp_path / "site", compress=find_splat_transform() is not None)
    assert (tour.folder / "vendor" / "spark" / "LICENSE").is_file()
    assert tour.scene.suffix == (".sog" if tour.compressed else ".ply")
    scene = read_ply(folder / "scene.ply")
    cams = read_cameras_json(folder / "cameras.json")
    with static_server(tour.folder) as url:
        page = _open(browser, url)  # as a visitor opens it: index.html, its own size
        w, h = page.evaluate("() => [window.glados.width, window.glados.height]")
        first = canvas_pixels(page)
        at_canvas = cams[0][1].resized(w, h)  # the page scales K as WebGL does (pixel centres at +0.5)
        ours = (_ours(scene, at_canvas).numpy() * 255).astype(np.uint8)
        ncc = _ncc(first, ours)
        score = psnr(torch.from_numpy(first / 255.0).float(), torch.from_numpy(ours / 255.0).float())
        print(f"tour page's first frame ({w} x {h}, {tour.scene.name}): {score:.1f} dB, NCC {ncc:.3f} against our render of view A")
        assert score >= 30.0, (score, ncc)  # 47.5 dB measured at 480 x 360
        page.click("#play")
        page.wait_for_function("() => document.body.dataset.played === '1'", timeout=120_000)
        pose = page.evaluate("() => window.glados.pose()")
        b = cams[1][1]
        assert np.linalg.norm(np.array(pose["position"]) - b.center) < 1e-4, (pose, b.center)
        last = canvas_pixels(page)
        at_b = b.resized(w, h)
        ncc_b = _ncc(last, (_ours(scene, at_b).numpy() * 255).astype(np.uint8))
        print(f"after the path: at view B, NCC {ncc_b:.3f} against our render of view B")
        assert ncc_b >= 0.9, ncc_b
        page.close()


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    ga, gb = a.astype(float).mean(-1), b.astype(float).mean(-1)
    ga, gb = ga - ga.mean(), gb - gb.mean()
    return float((ga * gb).sum() / (np.sqrt((ga ** 2).sum() * (gb ** 2).sum()) + 1e-9))


@NEEDS_TOOL
@pytest.mark.slow
def test_glados_export_writes_the_web_formats_and_the_tour_page(exported, tmp_path, capsys):
    from glados.cli import main

    _, session = exported
    out, web = tmp_path / "out", tmp_path / "site"
    code = main(["--sessions", str(session.path.parent), "export", session.id, "-o", str(out),
                 "--format", "spz", "--format", "compressed-ply", "--web", str(web)])
    assert code == 0, capsys.readouterr().err
    said = capsys.readouterr().out
    assert (out / "scene.spz").stat().st_size > 0 and (out / "scene.compressed.ply").stat().st_size > 0
    tour = json.loads((web / "tour.json").read_text())
    assert tour["scene"] == "scene.sog" and (web / tour["scene"]).is_file()
    assert [n for n, _ in read_cameras_json(web / "cameras.json")] == \
        [session.manifest["inputs"][k]["original_name"] for k in ("view_0", "view_1")]
    path = read_cameras_json(web / "path.json")
    cams = session.read_output("coarse", "cameras")
    assert len(path) == 200 and np.allclose(path[0][1].center, cams["view_0"].center) and \
        np.allclose(path[-1][1].center, cams["view_1"].center)
    assert tour["look_at"] > 0 and f"{web}" in said


def test_without_splat_transform_the_command_says_how_to_get_it(exported, tmp_path, capsys, monkeypatch):
    from glados.cli import main

    _, session = exported
    monkeypatch.setenv("GLADOS_SPLAT_TRANSFORM", str(tmp_path / "not-installed"))
    code = main(["--sessions", str(session.path.parent), "export", session.id, "-o", str(tmp_path / "o"),
                 "--format", "spz"])
    err = capsys.readouterr().err
    assert code == 1 and "npm ci --prefix web" in err and "Traceback" not in err, err
