"""Issue 16: the web formats through splat-transform, the tour page with its vendored renderer
(Spark on three.js) in headless Chromium, and that renderer against our own, in both of its
antialiasing conventions. Issue 42: the page's plan, walk mode against the scene's collider,
names and annotations, a phone's screen and a listing's iframe (off a local static server,
as `python -m http.server` serves it); the meshes of `glados export --mesh`, read by trimesh
and by three.js's GLTFLoader."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from glados.io.cameras import read_cameras_json
from glados.io.glb import read_glb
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
        "three/addons/loaders/GLTFLoader.js": "three/examples/jsm/loaders/GLTFLoader.js",
        "three/addons/utils/BufferGeometryUtils.js": "three/examples/jsm/utils/BufferGeometryUtils.js",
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
    # quantised formats: 47.0 (spz), 56.4 (sog), 44.4 dB (compressed-ply) measured on this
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
        assert score >= 30.0, (score, ncc)  # 47.5 dB measured at 480 x 360 (splat-transform 2.7.1), 39.4 with 3.13.1's SOG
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


@pytest.fixture(scope="module")
def site(exported, tmp_path_factory):
    """Issue 42: the exported session named and annotated, exported with its meshes and its
    tour page (through the command line, as an author does)."""
    from glados.cli import main

    _, session = exported
    root = tmp_path_factory.mktemp("tour-page")
    cams = session.read_output("coarse", "cameras")
    a = cams["view_0"]
    scene = read_ply(session.output_path("refine", "gaussians"))
    from glados.camera import median_depth

    look = median_depth(scene.means.double().numpy(), a)
    point = a.center + look * a.forward  # what view A looks at, in its middle
    code = main(["--sessions", str(session.path.parent), "export", session.id, "-o", str(root / "out"), "--mesh",
                 "--web", str(root / "site"), "--names", "Office,Desk corner",
                 "--annotation", f"Monitor@{point[0]},{point[1]},{point[2]}"])
    assert code == 0
    return root / "site", root / "out", session


@pytest.mark.slow
def test_the_meshes_read_back_in_trimesh_within_the_budget(site):
    import trimesh

    _, out, session = site
    for name in ("scene_mesh.glb", "scene_collider.glb"):
        mesh = trimesh.load(str(out / name), force="mesh", process=False)
        print(f"{name}: {len(mesh.faces)} triangles, {len(mesh.vertices)} vertices, bounds {np.round(mesh.bounds, 3).tolist()}")
        assert 1000 < len(mesh.faces) <= 200_000
    coloured = trimesh.load(str(out / "scene_mesh.glb"), force="mesh", process=False)
    assert np.ptp(np.asarray(coloured.visual.vertex_colors)[:, :3], axis=0).max() > 50  # the photos' colours
    # in the scene's frame the mesh lies where photo 0's depth map says: its centre pixel
    cams, depths = session.read_output("coarse", "cameras"), session.read_output("coarse", "depths")
    a, depth = cams["view_0"], depths["view_0"]
    tri = read_glb(out / "scene_collider.glb")
    hit = _ray_distance(tri, a.center, a.forward)
    assert abs(hit - depth[a.height // 2, a.width // 2]) < 0.05 * depth[a.height // 2, a.width // 2], hit


def _ray_distance(mesh, origin, direction) -> float:
    """The nearest hit of a ray on ``mesh`` (Moller-Trumbore in numpy: not the page's code)."""
    v = mesh.vertices.astype(np.float64)[mesh.faces]
    o, d = np.asarray(origin, float), np.asarray(direction, float) / np.linalg.norm(direction)
    e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
    p = np.cross(d, e2)
    det = (e1 * p).sum(1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - v[:, 0]
    u = (s * p).sum(1) * inv
    q = np.cross(s, e1)
    w = (q @ d) * inv
    t = (e2 * q).sum(1) * inv
    hit = ok & (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 0)
    return float(t[hit].min()) if hit.any() else float("inf")


@NEEDS_CHROMIUM
@pytest.mark.slow
@pytest.mark.browser
def test_the_plan_flies_to_a_photo_and_walking_stops_at_the_wall(site, browser):
    folder, out, session = site
    tour = json.loads((folder / "tour.json").read_text())
    assert tour["names"] == ["Office", "Desk corner"] and tour["collider"] == "scene_collider.glb"
    scene = read_ply(folder / "scene.ply") if (folder / "scene.ply").exists() else read_ply(out / "scene.ply")
    cams = read_cameras_json(folder / "cameras.json")
    shutil.copyfile(out / "scene_mesh.glb", folder / "scene_mesh.glb")
    with static_server(folder) as url:
        page = _open(browser, url, size=(480, 460))
        api = page.evaluate("() => ({w: window.glados.width, h: window.glados.height, collider: window.glados.collider})")
        assert api["collider"]["triangles"] > 1000, api
        # names on the plan's hotspots; the annotation over what view A looks at
        assert page.locator(".hotspot").all_text_contents() == ["Office", "Desk corner"]
        note = page.locator(".annotation").first
        assert note.text_content() == "Monitor" and note.is_visible()
        box, canvas = note.bounding_box(), page.locator("#scene").bounding_box()
        mid = (box["x"] + box["width"] / 2 - canvas["x"], box["y"] + box["height"] - canvas["y"])
        assert abs(mid[0] / canvas["width"] - 0.5) < 0.1 and abs(mid[1] / canvas["height"] - 0.5) < 0.1, (mid, canvas)
        # a click on photo 2's spot on the plan flies there
        x, y = page.evaluate("() => window.glados.planSpot(1)")
        page.mouse.click(x, y)
        page.wait_for_function("() => document.body.dataset.arrived === '1'", timeout=60_000)
        b = cams[1][1]
        pose = page.evaluate("() => window.glados.pose()")
        assert np.linalg.norm(np.array(pose["position"]) - b.center) < 1e-4
        ncc = _ncc(canvas_pixels(page), (_ours(scene, b.resized(api["w"], api["h"])).numpy() * 255).astype(np.uint8))
        print(f"after the plan's click: NCC {ncc:.3f} against our render at photo 2")
        assert ncc >= 0.95, ncc
        # walk mode from view A: pushed far beyond the wall ahead, the visitor stays on this side
        page.evaluate("() => { document.body.dataset.arrived = ''; }")  # (it says 0 from before)
        page.click("#view-a")
        page.wait_for_function("() => document.body.dataset.arrived === '0'", timeout=60_000)
        page.click("#walk")
        a = cams[0][1]
        wall = _ray_distance(read_glb(folder / "scene_collider.glb"), a.center, a.forward)
        look = tour["look_at"]
        moved = page.evaluate(f"() => window.glados.walk({wall + 5 * look})")
        pose = np.array(page.evaluate("() => window.glados.pose()")["position"])
        ahead = float((pose - a.center) @ a.forward)
        print(f"walked {moved:.3f} of {wall + 5 * look:.3f} asked; the wall {wall:.3f} ahead (a numpy ray cast)")
        assert 0.3 * wall < ahead < wall and abs(ahead - moved) < 1e-3 * look, (ahead, moved, wall)
        # and the keys walk too (W held), still on this side
        page.evaluate("() => { document.body.dataset.arrived = ''; }")  # (it says 0 from before)
        page.click("#view-a")
        page.wait_for_function("() => document.body.dataset.arrived === '0'", timeout=60_000)
        page.keyboard.down("w")
        page.wait_for_timeout(1200)
        page.keyboard.up("w")
        pose = np.array(page.evaluate("() => window.glados.pose()")["position"])
        assert 0 < float((pose - a.center) @ a.forward) < wall
        # three.js's GLTFLoader reads both meshes (the coloured one copied beside the page)
        counts = page.evaluate("""async () => { const { GLTFLoader } = await import('three/addons/loaders/GLTFLoader.js');
            const out = [];
            for (const name of ['scene_collider.glb', 'scene_mesh.glb']) {
              const g = await new GLTFLoader().loadAsync(name); let n = 0, coloured = false;
              g.scene.traverse(o => { if (o.isMesh) { n += o.geometry.index.count / 3; coloured = coloured || Boolean(o.geometry.attributes.color); } });
              out.push([n, coloured]); }
            return out; }""")
        assert counts == [[api["collider"]["triangles"], False], [len(read_glb(out / "scene_mesh.glb")), True]], counts
        page.close()


@NEEDS_CHROMIUM
@pytest.mark.slow
@pytest.mark.browser
def test_the_page_draws_on_a_phone_and_inside_a_listings_iframe(site, browser, tmp_path):
    folder, _, _ = site
    with static_server(folder) as url:
        page = _open(browser, url, size=(375, 667))
        w, h = page.evaluate("() => [window.glados.width, window.glados.height]")
        assert w <= 375 and page.evaluate("() => document.documentElement.scrollWidth") <= 375
        pixels = canvas_pixels(page)
        assert pixels.std() > 10, pixels.std()  # the scene drawn, not a blank canvas
        plan = page.locator("#plan").bounding_box()
        assert plan["x"] + plan["width"] <= 375 and plan["width"] >= 90
        page.close()
        # the embed snippet of the app's export panel, pointing at the page
        from app.ui_handlers import embed_snippet

        snippet = embed_snippet("tour").replace("https://YOUR-SITE/tour/", url)
        (tmp_path / "listing.html").write_text(f"<!doctype html><h1>Flat for sale</h1>{snippet}")
        with static_server(tmp_path) as listing:
            parent = browser.new_page(viewport={"width": 480, "height": 600})
            parent.goto(f"{listing}listing.html")
            frame = parent.frame_locator("iframe")
            frame.locator("body[data-ready='1']").wait_for(timeout=120_000)
            inner = parent.frames[1]
            assert inner.evaluate("() => window.glados.width") > 100
            parent.close()


@pytest.mark.slow
def test_the_supersplat_viewers_own_validator_accepts_settings_json(site, tmp_path):
    """settings.json in the SuperSplat viewer's schema, checked by that viewer's own code
    (npm @playcanvas/supersplat-viewer's validateSettings, with its authoring limits)."""
    import shutil as sh
    import subprocess

    node = sh.which("node")
    if node is None or not (NODE_MODULES / "@playcanvas" / "supersplat-viewer").is_dir():
        pytest.skip("node or web/node_modules is absent (npm ci --prefix web; the README's test command runs it)")
    folder, _, session = site
    check = ("import { validateSettings } from '@playcanvas/supersplat-viewer/settings';"
             "import { readFileSync } from 'node:fs';"
             "validateSettings(JSON.parse(readFileSync(process.argv[1], 'utf8')), { limits: true });"
             "console.log('valid');")
    # run in web/, so that node finds web/node_modules
    done = subprocess.run([node, "--input-type=module", "-e", check, str(folder / "settings.json")],
                          cwd=ROOT / "web", capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "valid" in done.stdout, done.stderr
    settings = json.loads((folder / "settings.json").read_text())
    cams = read_cameras_json(folder / "cameras.json")
    assert np.allclose(settings["cameras"][0]["initial"]["position"], cams[0][1].center)
    assert np.isclose(settings["cameras"][0]["initial"]["fov"], np.degrees(cams[0][1].fov_y))
    track = settings["animTracks"][0]["keyframes"]
    assert len(track["values"]["position"]) == 3 * len(track["times"]) and track["times"][-1] == 199
    assert np.allclose(track["values"]["position"][-3:], cams[1][1].center)  # the path ends at photo 2
    assert [a["title"] for a in settings["annotations"]] == ["Office", "Desk corner", "Monitor"]


@NEEDS_TOOL
@NEEDS_CHROMIUM
@pytest.mark.slow
@pytest.mark.browser
def test_spark_loads_our_spz_and_draws_it_as_the_ply(exported, browser, tmp_path):
    """The .spz splat-transform writes (SPZ version 3, what Spark 2.4 reads) drawn by Spark at
    view A, against our render of the .ply there, and of the .ply turned into SPZ's own axes
    (180 degrees about x: what a reader that did not turn it back would show)."""
    from glados.web.formats import convert

    folder, _ = exported
    page_dir = _tour(folder, tmp_path / "page", compress=False).folder
    convert(folder / "scene.ply", page_dir / "scene.spz", "spz")
    tour = json.loads((page_dir / "tour.json").read_text())
    (page_dir / "tour.json").write_text(json.dumps({**tour, "scene": "scene.spz"}))
    scene = read_ply(folder / "scene.ply")
    cams = read_cameras_json(folder / "cameras.json")[:1]
    seen = _spark_at_views(browser, page_dir, cams, "classic")[0]
    turned = cams[0][1].with_pose(cams[0][1].world_to_cam @ np.diag([1.0, -1.0, -1.0, 1.0]))
    as_is, as_turned = psnr(seen, _ours(scene, cams[0][1])), psnr(seen, _ours(scene, turned))
    print(f"Spark with scene.spz at view A: {as_is:.1f} dB against our render of the .ply, {as_turned:.1f} dB "
          "against it in SPZ's axes")
    assert as_is >= 35.0 and as_turned < 15.0, (as_is, as_turned)  # 44.9 and 6.4 dB measured


@NEEDS_TOOL
def test_splat_transform_reads_our_ply_as_classic_and_keeps_it_in_the_sog(exported, tmp_path):
    """The pinned splat-transform says how our files are meant to be drawn: the .ply's header
    comment (`SplatRenderMode: default`) is the classic model, carried into the .sog; the same
    file saying `mip` reads as antialiased (the comment, not a default, decides)."""
    import gzip
    import struct
    import subprocess

    from glados.web.formats import PINNED, convert, find_splat_transform, splat_model

    folder, _ = exported
    tool = find_splat_transform()
    said = subprocess.run([*tool, "--version"], capture_output=True, text=True)
    assert f"v{PINNED}" in said.stdout + said.stderr, said
    ply = folder / "scene.ply"
    assert splat_model(ply) == "default"
    assert splat_model(convert(ply, tmp_path / "scene.sog", "sog")) == "default"
    mip = tmp_path / "mip.ply"
    mip.write_bytes(ply.read_bytes().replace(b"SplatRenderMode: default", b"SplatRenderMode: mip", 1))
    assert splat_model(mip) == "antialiased"
    spz = convert(ply, tmp_path / "scene.spz", "spz")
    magic, version = struct.unpack("<4sI", gzip.open(spz).read(8))
    assert magic == b"NGSP" and version == 3, (magic, version)  # what Spark 2.4 reads


PLAYCANVAS = NODE_MODULES / "playcanvas" / "build" / "playcanvas.mjs"


def playcanvas_at(browser, ply: Path, cam, folder: Path, **params) -> torch.Tensor:
    """What PlayCanvas's engine (npm playcanvas, WebGL2, its gsplat component) draws of ``ply``
    at ``cam``, on a canvas of the camera's size (tests/helpers/playcanvas_page.html)."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(PLAYCANVAS, folder / "playcanvas.mjs")
    shutil.copyfile(Path(__file__).parent / "helpers" / "playcanvas_page.html", folder / "index.html")
    shutil.copyfile(ply, folder / "scene.ply")
    arg = {"position": cam.center.tolist(), "rotation": cam.R.T.tolist(), "fx": cam.fx, "fy": cam.fy, "height": cam.height}
    query = "&".join([f"w={cam.width}", f"h={cam.height}", f"cam={json.dumps(arg)}", *(f"{k}={v}" for k, v in params.items())])
    with static_server(folder) as url:
        page = browser.new_page(viewport={"width": cam.width + 20, "height": cam.height + 20})
        page.goto(f"{url}index.html?{query}")
        page.wait_for_function("() => document.body.dataset.ready === '1' || document.body.dataset.error", timeout=120_000)
        assert not page.evaluate("() => document.body.dataset.error"), page.evaluate("() => document.body.dataset.error")
        seen = torch.from_numpy(canvas_pixels(page, "#c").astype(np.float32) / 255)
        page.close()
    return seen


@NEEDS_CHROMIUM
@pytest.mark.slow
@pytest.mark.browser
def test_playcanvas_draws_our_export_as_we_do(exported, browser, tmp_path):
    """PlayCanvas's engine culls splats below a minimum pixel size, and ours are mostly smaller
    than a pixel: its default gsplat component at view A against our classic render. (The
    bundled pair at the cpu preset, 512 px: 41.5 / 39.9 dB at views A / B; its unified renderer
    40.6 / 38.5, 40.7 / 38.8 with minPixelSize 0: `python tests/tools/playcanvas_views.py EXPORT`.)"""
    if not PLAYCANVAS.is_file():
        pytest.skip("web/node_modules is absent (npm ci --prefix web; the README's test command runs it)")
    folder, _ = exported
    cam = read_cameras_json(folder / "cameras.json")[0][1]
    seen = playcanvas_at(browser, folder / "scene.ply", cam, tmp_path / "pc")
    score = psnr(seen, _ours(read_ply(folder / "scene.ply"), cam))
    print(f"PlayCanvas at view A: {score:.1f} dB against our classic render")
    assert score >= 32.0, score  # 34.9 dB on this 64-px test-preset scene; turned axes score below 15
