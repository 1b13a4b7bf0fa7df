"""The app in headless Debian Chromium, driven by Playwright (no browser download)."""

import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from glados.io.ply import read_ply

from helpers.app_server import AFFINE_FEATURES, running_app, showing_log
from helpers.images import textured, write, write_pair

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SCENE_SIDE = 64  # small scenes: software WebGL is slow
BROWSER_SET = ["--set", f"inputs.scene_long_side={SCENE_SIDE}"]
EXAMPLE = Path(__file__).resolve().parents[1] / "static" / "examples" / "tum_office_desk"

pytestmark = [pytest.mark.browser, pytest.mark.slow]
if not Path(CHROMIUM).exists():
    pytestmark.append(pytest.mark.skip(reason="Debian's chromium is not installed (apt-get install chromium)"))


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        yield b
        b.close()


# in the viser iframe only: remember each "loading N splats" notice it shows (viser's notices
# live under Mantine's notifications roots, one per corner)
NOTICES_JS = """(() => { if (!location.search.includes('hideViserLogo')) return;
  window.__gladosSeen = []; window.__gladosSeenAt = [];
  new MutationObserver(() => {
    const text = [...document.querySelectorAll('.mantine-Notifications-root')].map(r => r.textContent).join(' ');
    const m = text.match(/loading [0-9,]+ splats/);
    if (m && !window.__gladosSeen.includes(m[0])) { window.__gladosSeen.push(m[0]); window.__gladosSeenAt.push(Date.now()); }
  }).observe(document, {subtree: true, childList: true, characterData: true}); })();"""


@pytest.fixture(scope="module")
def shared_app(tmp_path_factory):
    """One app for the tests that need nothing special of it, as a booth runs one for
    every visitor (each of its own starts costs seconds of imports); bound to this machine's
    network address where it has one, as a booth's is (the viewer token test needs that)."""
    root = tmp_path_factory.mktemp("shared-app")
    host = _non_loopback_ipv4() or "127.0.0.1"
    with running_app(root / "sessions", BROWSER_SET + AFFINE_FEATURES, host=host) as app:
        yield app


@pytest.fixture(autouse=True)
def _close_pages(request):
    """A failed test's pages (software-WebGL viewers) must not slow the tests after it."""
    yield
    if "browser" in request.fixturenames:
        for ctx in list(request.getfixturevalue("browser").contexts):
            ctx.close()


NO_VIEWER_JS = """document.addEventListener('DOMContentLoaded', () => { const s = document.createElement('style');
  s.textContent = '#viser-frame { display: none !important; }'; document.head.appendChild(s); });"""


# A viewer on screen redraws by software WebGL, which takes about a core of a 2-core machine
# (Chromium's GPU process: 0.85-1.45 cores measured) from the build a test waits for; hidden
# (display: none) it stops drawing and keeps its scene and camera.
HIDE_VIEWER_JS = "document.querySelector('#viser-frame').style.display='none'"
SHOW_VIEWER_JS = "document.querySelector('#viser-frame').style.display=''"


def _page(browser, url, viewer: bool = True, size: tuple[int, int] = (1400, 2600)):
    """A new visitor's page; ``viewer=False`` keeps its 3D view hidden (software WebGL takes
    the CPU that a build under test needs)."""
    ctx = browser.new_context(viewport={"width": size[0], "height": size[1]}, accept_downloads=True)
    ctx.add_init_script(NOTICES_JS)
    if not viewer:
        ctx.add_init_script(NO_VIEWER_JS)
    page = ctx.new_page()
    page.goto(url)
    page.wait_for_selector("#start")
    page.add_style_tag(content=".mantine-Notifications-root{display:none!important}")
    return ctx, page


def _session_of(page) -> str:
    m = re.search(r"session=([A-Za-z0-9_-]{22})", page.url)
    assert m, page.url
    return m.group(1)


EARLY_START = "Upload both photos first"
_TOASTS = "[...document.querySelectorAll('.toast-body')].map(t => t.textContent)"


def _upload(page, a: Path, b: Path):
    page.set_input_files("#view-a input[type=file]", str(a))
    page.locator("#view-a img").first.wait_for(timeout=60_000)  # one upload at a time, each landed
    page.set_input_files("#view-b input[type=file]", str(b))
    page.locator("#view-b img").first.wait_for(timeout=60_000)
    # The preview shows before the component's value reaches the server; a Start pressed in
    # that gap is answered, as a user would see it, "Upload both photos first": press again.
    for _ in range(6):
        page.wait_for_timeout(750)
        early = sum(EARLY_START in t for t in page.evaluate(f"() => {_TOASTS}"))
        page.click("#start")
        try:
            page.wait_for_function(
                f"""() => /session=/.test(location.search)
                    || {_TOASTS}.filter(t => t.includes({EARLY_START!r})).length > {early}""", timeout=60_000)
        except Exception as exc:  # say what the page showed, not just that it timed out
            raise AssertionError(f"no session after Start: status={page.locator('#status').inner_text()!r}, "
                                 f"toasts={page.evaluate(f'() => {_TOASTS}')}") from exc
        if "session=" in page.url:
            return
    raise AssertionError("the uploads never reached the server: Start kept asking for both photos")


NOTHING_PAINTED = "Nothing is painted"


def _paint_and_fill(page):
    """Stroke across the middle of the editor's picture and press Fill.

    A stroke made before the editor has taken its background can be lost on a slow machine;
    the app then answers "Nothing is painted" as a user would see it, so paint again."""
    canvas = page.locator("#editor canvas").first
    canvas.wait_for()
    for _ in range(4):
        page.wait_for_timeout(1000)
        box = canvas.bounding_box()
        page.mouse.move(box["x"] + box["width"] * 0.44, box["y"] + box["height"] * 0.5)
        page.mouse.down()
        for k in range(12):
            page.mouse.move(box["x"] + box["width"] * (0.44 + 0.01 * k), box["y"] + box["height"] * 0.52, steps=2)
        page.mouse.up()
        toasts = len(page.evaluate(f"() => {_TOASTS}"))
        page.click("#fill")
        try:
            page.wait_for_function(
                f"""() => document.querySelector('#status').textContent.includes('Filled:')
                    || {_TOASTS}.length > {toasts}""", timeout=180_000)
        except Exception as exc:
            raise AssertionError(f"no fill after 180 s: status={page.locator('#status').inner_text()!r}, "
                                 f"toasts={page.evaluate(f'() => {_TOASTS}')}") from exc
        if "Filled:" in page.locator("#status").inner_text():
            return
        new = page.evaluate(f"() => {_TOASTS}")[toasts:]
        if not any(NOTHING_PAINTED in t for t in new):
            raise AssertionError(f"Fill failed: {new}")
    raise AssertionError("the strokes never reached the server: Fill kept saying nothing is painted")


def _bars(page) -> dict[str, float]:
    return page.evaluate("""() => Object.fromEntries([...document.querySelectorAll('#progress .stage-bar')]
        .map(b => [b.dataset.stage, b.querySelector('progress').value]))""")


def _finished(page) -> bool:
    bars = _bars(page)
    return bool(bars) and all(v >= 0.999 for v in bars.values()) and \
        "refine: done" in page.locator("#status").inner_text()


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    """Normalised cross-correlation of two pictures' grey levels, ``a`` resized to ``b``."""
    grey = lambda x: np.asarray(Image.fromarray(np.asarray(x)[..., :3].astype(np.uint8)).convert("L"), float)  # noqa: E731
    ga = np.asarray(Image.fromarray(grey(a).astype(np.uint8)).resize((b.shape[1], b.shape[0]), Image.BILINEAR), float)
    gb = grey(b)
    ga, gb = ga - ga.mean(), gb - gb.mean()
    return float((ga * gb).sum() / (np.sqrt((ga ** 2).sum() * (gb ** 2).sum()) + 1e-9))


def _check_capture_is_the_view(page, session) -> None:
    """"Capture view" renders what the viewer shows: its camera, field of view and aspect
    (the capture's camera, rendered by our renderer, against a screenshot of the canvas),
    at view A and after orbiting."""
    import json

    from glados.camera import Camera
    from glados.export import latest_gaussians_path
    from glados.render import render

    scene = read_ply(latest_gaussians_path(session)[0])
    canvas = page.frame_locator("#viser-frame").locator("canvas").first
    # viser's own notices (its warning about software WebGL) sit over the canvas
    page.locator("#viser-frame").element_handle().content_frame().add_style_tag(
        content=".mantine-Notifications-root{display:none!important}")
    previous = page.locator("#camera-json textarea").input_value()
    for moved in (False, True):
        if moved:  # orbit: drag across the canvas
            box = canvas.bounding_box()
            page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.5)
            page.mouse.down()
            page.mouse.move(box["x"] + box["width"] * 0.53, box["y"] + box["height"] * 0.51, steps=6)
            page.mouse.up()
            page.wait_for_timeout(2500)
        seen = np.asarray(Image.open(__import__("io").BytesIO(canvas.screenshot())))
        page.click("#capture")
        page.wait_for_function(f"() => document.querySelector('#camera-json textarea').value !== {previous!r}",
                               timeout=60_000)
        previous = page.locator("#camera-json textarea").input_value()
        cam = Camera.from_dict(json.loads(previous))
        assert max(cam.width, cam.height) == 512
        assert abs(cam.width / cam.height - seen.shape[1] / seen.shape[0]) < 0.02, (cam.width, cam.height, seen.shape)
        import torch

        with torch.no_grad():
            captured = (render(scene, cam, torch.ones(3)).rgb.clamp(0, 1).numpy() * 255).astype(np.uint8)
        if not moved:  # the viewer opened at view A, with its field of view
            home = session.read_output("coarse", "cameras")["view_0"]
            assert _angle_deg(cam.R, home.R) < 1.0 and np.linalg.norm(cam.center - home.center) < 1e-3
            assert abs(cam.fov_y - home.fov_y) < 0.01 * home.fov_y, (cam.fov_y, home.fov_y)
        ncc = _ncc(captured, seen)
        print(f"capture vs canvas ({'after orbiting' if moved else 'at view A'}): NCC {ncc:.3f}")
        assert ncc >= 0.8, ncc


def _check_layout_gallery(page, thumbs, session) -> int:
    """Every candidate shows a map of its layout and a one-line reading; returns the
    candidate to pick: one that places B by a rotation, not the judge's own pick."""
    from app.layout_map import layout_reading, normalise_layout

    link = session.read_output("bridge", "links")[0]
    layouts, candidates = link.layouts, link.candidates
    assert layouts and len(layouts) == len(candidates) == thumbs.count()
    captions = page.locator("#gallery .caption-label").all_text_contents()
    assert len(captions) == len(layouts), captions
    for i, (cap, lay) in enumerate(zip(captions, layouts)):
        assert re.search("B is turned|B faces|the photos overlap|field-of-view", cap), cap
        assert f"#{i}" in cap and "score" in cap and layout_reading(lay) in cap, (cap, lay)
    # each thumbnail is the candidate with its map beside it: wider than the candidate alone
    widths = thumbs.locator("img").evaluate_all("imgs => imgs.map(i => [i.naturalWidth, i.naturalHeight])")
    for (w, h), cand in zip(widths, candidates):
        assert h == cand.shape[0] and w > cand.shape[1] + 0.5 * cand.shape[0], (w, h, tuple(cand.shape))
    judge = int(link.anchor_index)
    placed = [i for i, lay in enumerate(layouts) if normalise_layout(lay).R_b is not None]
    assert placed, layouts
    return next((i for i in placed if i != judge), placed[0])


def _check_fill_is_where_painted(session, before, scene_long_side: int, camera_json: str) -> None:
    """The mask the server recorded is the stroke, on the captured camera; a render from that
    camera after "Fill" changed only there (within three scene pixels of it: a new splat's reach), and
    left no hole in it."""
    import json

    import cv2
    import torch

    from glados.camera import Camera
    from glados.export import latest_gaussians_path
    from glados.render import render

    session.reload()
    _, cam, mask = session.user_masks()[-1]
    assert cam.to_dict() == Camera.from_dict(json.loads(camera_json)).to_dict()  # the capture's camera
    ys, xs = np.nonzero(mask)
    # the stroke ran across the middle of the picture (x 44-55 %, y 50-52 %)
    assert abs(xs.mean() / cam.width - 0.495) < 0.08 and abs(ys.mean() / cam.height - 0.51) < 0.08, \
        (xs.mean() / cam.width, ys.mean() / cam.height)
    after = read_ply(latest_gaussians_path(session)[0])
    with torch.no_grad():
        r0, r1 = render(before, cam), render(after, cam)
    changed = ((r1.rgb - r0.rgb).abs().amax(-1) > 0.05).numpy()
    # a new splat of one scene pixel's size changes the render up to 3 sigma from its centre
    reach = int(np.ceil(3.0 * max(cam.width, cam.height) / scene_long_side))  # capture pixels per scene pixel
    near = cv2.dilate(mask.astype(np.uint8), np.ones((2 * reach + 1, 2 * reach + 1), np.uint8)) > 0
    covered = float((r1.alpha.numpy()[mask] >= 0.5).mean())
    print(f"fill: {int(changed.sum())} pixels changed ({100 * changed[mask].mean():.0f} % of the paint), "
          f"{int((changed & ~near).sum())} of them away from it; {100 * covered:.2f} % of the paint covered")
    # the painted region was drawn anew (34 % of it measured; what showed the photos stays)
    assert changed[mask].mean() > 0.1, changed[mask].mean()
    assert not (changed & ~near).any()                             # and nothing else changed
    # no hole left in it (its rim: capture pixels of scene pixels painted only in part; 98.6 %
    # measured once the viewer orbits around the scene rather than the world origin)
    assert covered >= 0.98, covered


def _check_export_places_b(app, sid, layouts, pick) -> None:
    """The scene built from the picked candidate puts B where its layout says (cameras.json)."""
    from app.layout_map import layout_reading, normalise_layout
    from glados.io.cameras import read_cameras_json
    from glados.sessions.store import SessionStore

    cams = dict(read_cameras_json(app["sessions"] / sid / "exports" / "cameras.json"))
    names = SessionStore(app["sessions"]).open(sid).manifest["inputs"]
    cam_a, cam_b = cams[names["view_0"]["original_name"]], cams[names["view_1"]["original_name"]]
    R_rel = cam_b.world_to_cam[:3, :3] @ cam_a.world_to_cam[:3, :3].T  # B's rotation in A's camera frame
    want = normalise_layout(layouts[pick]).R_b
    err = _angle_deg(R_rel, want)
    others = {i: round(_angle_deg(R_rel, normalise_layout(lay).R_b), 1) for i, lay in enumerate(layouts)
              if i != pick and normalise_layout(lay).R_b is not None}
    print(f"layout {pick} ({layout_reading(layouts[pick])}): export vs layout rotation {err:.2f} deg; "
          f"vs the other layouts {others}")
    assert err < 15.0, (err, others, R_rel.round(3).tolist(), np.round(want, 3).tolist())


def _check_annotation_by_click(page, app, sid) -> None:
    """Issue 42: a label typed in the export panel, then a click on the scene in the 3D view: the
    session keeps the labelled point, where the scene is under the click."""
    from glados.sessions.publishing import annotations
    from glados.sessions.store import SessionStore

    page.locator("#note-label textarea").fill("Desk lamp")
    toasts = len(page.evaluate(f"() => {_TOASTS}"))
    page.click("#add-note")
    canvas = page.frame_locator("#viser-frame").locator("canvas").first
    canvas.scroll_into_view_if_needed()  # (pressing the button may have scrolled the page)
    box = canvas.bounding_box()
    assert 0 <= box["y"] + box["height"] / 2 <= 800, box  # the view's middle on screen: a user clicks what they see
    # the server listens for the click once the request reaches it (seconds on a busy machine):
    # click until it has (a click before then does nothing in the view)
    for _ in range(20):
        page.mouse.click(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.5)
        try:
            page.wait_for_function(f"""() => document.querySelector('#status').textContent.includes('Annotation')
                || {_TOASTS}.length > {toasts}""", timeout=3_000)
            break
        except Exception:
            continue
    said = page.locator("#status").inner_text()
    assert "Annotation" in said, (said, page.evaluate(f"() => {_TOASTS}"))
    items = annotations(SessionStore(app["sessions"]).open(sid))
    assert [a.label for a in items] == ["Desk lamp"] and np.isfinite(items[0].position).all(), items


def test_the_whole_workflow_in_a_browser(browser, shared_app, tmp_path):
    # Upload, candidates with their layouts ("where is view B?"), pick a layout, build with the
    # 3D view on screen (first splats in time), capture, paint, fill, export (B placed as the
    # picked layout says), download, the viewer's cameras and path (issue 15), reload.
    # The bundled example's photos: a built place, so the layouts are vanishing-point turns;
    # also the picture of the viewer in docs/method.md. One build for all of it: each costs a minute.
    from glados.sessions.store import SessionStore

    lap = _laps()
    a, b = EXAMPLE / "view_a.jpg", EXAMPLE / "view_b.jpg"
    with showing_log(shared_app) as app:
        ctx, page = _page(browser, app["url"])
        _upload(page, a, b)
        sid = _session_of(page)
        page.click("#generate")
        thumbs = page.locator("#gallery button.thumbnail-item")
        thumbs.first.wait_for(timeout=180_000)
        lap("uploaded, candidates shown")
        assert thumbs.count() == 3
        page.locator("#scores").filter(has_text="support").wait_for()
        session = SessionStore(app["sessions"]).open(sid)
        pick = _check_layout_gallery(page, thumbs, session)
        layouts = session.read_output("bridge", "links")[0].layouts
        thumbs.nth(pick).click()
        page.locator("#status").filter(has_text=f"Anchor {pick} picked").wait_for(timeout=30_000)
        page.set_viewport_size({"width": 1280, "height": 800})  # a laptop's window for the build
        _build_watching_the_viewer(page)
        lap("built")
        _check_capture_is_the_view(page, SessionStore(app["sessions"]).open(sid))
        lap("capture checked")
        # paint on the capture, fill (one live WebGL view at a time: the viewer hidden)
        page.evaluate(HIDE_VIEWER_JS)
        page.set_viewport_size({"width": 1400, "height": 2600})
        page.locator("#status").filter(has_text="Paint over").wait_for(timeout=60_000)
        from glados.export import latest_gaussians_path

        session = SessionStore(app["sessions"]).open(sid)
        before_fill = read_ply(latest_gaussians_path(session)[0])
        _paint_and_fill(page)
        _check_fill_is_where_painted(session, before_fill, SCENE_SIDE, page.locator("#camera-json textarea").input_value())
        lap("filled")
        # export and download
        page.click("#export")
        page.wait_for_selector("#download-ply:not([disabled])", timeout=60_000)
        with page.expect_download(timeout=60_000) as dl:
            page.click("#download-ply")
        path = tmp_path / "downloaded.ply"
        dl.value.save_as(path)
        assert len(read_ply(path)) > 100
        _check_export_places_b(app, sid, layouts, pick)
        manifest = (app["sessions"] / sid / "manifest.json").read_text()
        assert f'"anchor": {pick}' in manifest and '"masks": [' in manifest and "choices/m0_" in manifest
        lap("exported")
        # the viewer: at view A as cameras.json says, View B, the path, the frusta
        page.set_viewport_size({"width": 1280, "height": 800})
        page.evaluate(SHOW_VIEWER_JS)
        _check_viewer_cameras_and_path(page, app, sid, lap)
        lap("viewer checked")
        _check_annotation_by_click(page, app, sid)
        lap("annotated")
        # a reload with the session id resumes where it was
        page.reload()
        page.locator("#status").filter(has_text=sid).wait_for(timeout=60_000)
        page.locator("#status").filter(has_text="refine: done").wait_for()
        assert page.locator("#gallery button.thumbnail-item").count() == 3
        assert all(v >= 0.999 for v in _bars(page).values()), _bars(page)  # finished stages at 100 %
        # the reopened viewer says it is loading the scene until its splats arrive
        n = len(read_ply(latest_gaussians_path(SessionStore(app["sessions"]).open(sid))[0]))
        viser = page.locator("#viser-frame").element_handle(timeout=60_000).content_frame()
        viser.wait_for_function("() => (window.__gladosSeen || []).length > 0", timeout=60_000)
        seen = viser.evaluate("() => window.__gladosSeen")
        assert f"loading {n:,} splats" in seen, (n, seen)
        lap("reloaded")
        ctx.close()


def test_a_three_photo_tour_in_a_browser(browser, shared_app, tmp_path):
    """Issue 18: upload three photos out of order, put them in order with the arrows, pick an
    anchor for the second link, build, fly to each photo's frustum (where cameras.json puts
    it), export."""
    from glados.io.cameras import read_cameras_json
    from glados.sessions.store import SessionStore

    photos = [write(tmp_path / f"room_{i}.png", textured(160, 120, seed=90 + i), format="PNG") for i in range(3)]
    with showing_log(shared_app) as app:
        ctx, page = _page(browser, app["url"])
        page.locator("#tour-panel").get_by_text("A tour").click()
        page.set_input_files("#tour-upload input[type=file]", [str(photos[i]) for i in (2, 0, 1)])
        captions = page.locator("#tour-order .caption-label")
        captions.nth(2).wait_for(timeout=60_000)
        assert captions.all_text_contents() == ["1 · room_2.png", "2 · room_0.png", "3 · room_1.png"]
        page.locator("#tour-order button.thumbnail-item").nth(0).click()  # room_2: to the end, a place at a time
        for _ in range(2):
            page.wait_for_timeout(1000)
            page.click("#tour-later")
        page.wait_for_function("""() => [...document.querySelectorAll('#tour-order .caption-label')]
            .map(c => c.textContent).join('|') === '1 · room_0.png|2 · room_1.png|3 · room_2.png'""", timeout=30_000)
        page.click("#start-tour")
        page.wait_for_function("() => /session=/.test(location.search)", timeout=60_000)
        sid = _session_of(page)
        session = SessionStore(app["sessions"]).open(sid)
        assert session.summary()["inputs"] == ["room_0.png", "room_1.png", "room_2.png"]
        page.click("#generate")
        thumbs = page.locator("#gallery button.thumbnail-item")
        thumbs.first.wait_for(timeout=240_000)
        page.locator("#status").filter(has_text="bridge: done").wait_for(timeout=60_000)
        # the second link's candidates, and one of them picked
        page.locator("#link input").click()
        page.get_by_role("option", name="photo 2 → photo 3").click()
        page.locator("#status").filter(has_text="bridge: done").wait_for()
        page.wait_for_timeout(1500)
        links = SessionStore(app["sessions"]).open(sid).read_output("bridge", "links")
        pick = (links[1].anchor_index + 1) % len(links[1].candidates)
        thumbs.nth(pick).click()
        page.locator("#status").filter(has_text=f"Anchor {pick} picked").filter(
            has_text="for photo 2 → photo 3").wait_for(timeout=30_000)
        session = SessionStore(app["sessions"]).open(sid)
        assert session.link_choice(1, "anchor") == pick and session.link_choice(0, "anchor") is None
        page.evaluate(HIDE_VIEWER_JS)  # until the frusta are looked at (see HIDE_VIEWER_JS)
        page.click("#build")
        page.locator("#status").filter(has_text="refine: done").wait_for(timeout=480_000)
        page.click("#export")
        page.wait_for_selector("#download-ply:not([disabled])", timeout=60_000)
        page.evaluate(SHOW_VIEWER_JS)
        cams = read_cameras_json(app["sessions"] / sid / "exports" / "cameras.json")
        assert [name for name, _ in cams[:3]] == ["room_0.png", "room_1.png", "room_2.png"]
        # three photos' frusta: "Next photo" flies to each in turn, where cameras.json puts it
        frame = page.frame_locator("#viser-frame")
        canvas = frame.locator("canvas").first
        canvas.wait_for(timeout=60_000)
        _open_panel(frame, canvas)
        for i in (1, 2, 0):
            frame.get_by_role("button", name="Next photo").click()
            page.wait_for_timeout(1500)
            at = _capture_camera(page)
            want = cams[i][1]
            assert np.linalg.norm(at.center - want.center) < 1e-3 and _angle_deg(at.R, want.R) < 0.5, (i, at.center)
        ctx.close()


def _laps():
    """``lap(what)`` prints the seconds since the test began (where a slow test spends them)."""
    t0 = time.perf_counter()
    return lambda what: print(f"[{time.perf_counter() - t0:6.1f} s] {what}")


def test_two_visitors_never_share_a_session(browser, shared_app, tmp_path):
    pairs = []
    for k in (0, 1):
        pairs.append((write(tmp_path / f"a{k}.png", textured(320, 240, seed=110 + 2 * k), format="PNG"),
                      write(tmp_path / f"b{k}.png", textured(320, 240, seed=111 + 2 * k), format="PNG")))
    with showing_log(shared_app) as app:
        # their viewers hidden: two software-WebGL views drawing at once took most of the test's 48 s
        (c1, p1), (c2, p2) = _page(browser, app["url"], viewer=False), _page(browser, app["url"], viewer=False)
        _upload(p1, *pairs[0])
        _upload(p2, *pairs[1])
        s1, s2 = _session_of(p1), _session_of(p2)
        assert s1 != s2
        assert s2 not in p1.locator("#status").inner_text() and s1 not in p2.locator("#status").inner_text()
        src1 = p1.locator("#viser-frame").get_attribute("src")
        src2 = p2.locator("#viser-frame").get_attribute("src")
        assert src1 != src2  # one viewer each
        # their working copies are their own photos
        inputs1 = (app["sessions"] / s1 / "inputs" / "original_0.png").read_bytes()
        assert inputs1 == pairs[0][0].read_bytes()
        assert (app["sessions"] / s2 / "inputs" / "original_0.png").read_bytes() == pairs[1][0].read_bytes()
        c1.close()
        c2.close()


def test_photos_uploaded_while_the_page_still_loads_are_kept(browser, tmp_path):
    # The page-load handler starts this tab's viewer; it must not clear what was uploaded meanwhile.
    a, b = write_pair(tmp_path, 320, 240, seed=141)
    with running_app(tmp_path / "sessions", BROWSER_SET, module="helpers.slow_viewer_app") as app:
        ctx, page = _page(browser, app["url"])
        page.set_input_files("#view-a input[type=file]", str(a))
        page.locator("#view-a img").first.wait_for(timeout=30_000)
        page.set_input_files("#view-b input[type=file]", str(b))
        page.locator("#view-b img").first.wait_for(timeout=30_000)
        assert page.locator("#viser-frame").count() == 0, "the load finished before the uploads: no race tested"
        page.wait_for_selector("#viser-frame", timeout=60_000)
        page.wait_for_timeout(1000)
        assert page.locator("#view-a img").count() == 1 and page.locator("#view-b img").count() == 1
        page.click("#start")
        page.wait_for_function("() => /session=/.test(location.search)", timeout=30_000)
        sid = _session_of(page)
        assert (app["sessions"] / sid / "inputs" / "original_0.png").read_bytes() == a.read_bytes()
        ctx.close()


def test_a_bad_upload_shows_a_message_and_leaves_no_session(browser, shared_app, tmp_path):
    good = write(tmp_path / "good.png", textured(200, 150, seed=120), format="PNG")
    bad = tmp_path / "broken.png"
    raw = good.read_bytes()
    bad.write_bytes(raw[: len(raw) // 4])
    with showing_log(shared_app) as app:
        before = set(app["sessions"].iterdir())
        ctx, page = _page(browser, app["url"])
        page.set_input_files("#view-a input[type=file]", str(good))
        page.locator("#view-a img").first.wait_for(timeout=30_000)
        page.set_input_files("#view-b input[type=file]", str(bad))
        page.locator("#view-b img").first.wait_for(timeout=30_000)
        page.wait_for_timeout(1500)
        page.click("#start")
        toast = page.locator(".toast-body").filter(has_text=re.compile("broken.png: is truncated or corrupt"))
        toast.first.wait_for(timeout=30_000)
        assert "Traceback" not in toast.first.inner_text()
        assert "session=" not in page.url
        assert set(app["sessions"].iterdir()) == before
        ctx.close()


def test_killing_the_server_mid_build_keeps_the_finished_stages_and_a_restart_ends_the_build(browser, tmp_path):
    a, b = write_pair(tmp_path, 320, 240, seed=131)
    sessions = tmp_path / "sessions"
    # the expansion waits at a gate that never opens: the server is killed while it waits;
    # in the resumed build MCS waits at a gate the test opens once a second page is up
    gated = lambda gates: {"module": "helpers.slow_stages_app",  # noqa: E731
                           "env": {"GLADOS_TEST_STAGE_GATES": ",".join(f"{k}={v}" for k, v in gates.items())}}
    release = tmp_path / "open-mcs"
    with running_app(sessions, BROWSER_SET, **gated({"expand": tmp_path / "never"})) as app:
        ctx, page = _page(browser, app["url"], viewer=False)
        _upload(page, a, b)
        sid = _session_of(page)
        page.click("#generate")
        page.locator("#gallery button.thumbnail-item").first.wait_for(timeout=120_000)
        page.click("#build")
        manifest = sessions / sid / "manifest.json"
        deadline = time.time() + 180
        while time.time() < deadline and '"expand": {\n      "status": "running"' not in manifest.read_text():
            time.sleep(0.2)
        app["proc"].send_signal(signal.SIGKILL)
        app["proc"].wait()
        ctx.close()
    import json

    m = json.loads(manifest.read_text())
    assert m["stages"]["coarse"]["status"] == "done" and m["stages"]["expand"]["status"] == "running"
    assert (sessions / sid / "build-requested").is_file()  # the build the server had taken on
    with running_app(sessions, BROWSER_SET, **gated({"mcs": release})) as app:
        t_up = time.time()
        url = app["url"] + f"?session={sid}"
        ctx, page = _page(browser, url, viewer=False)
        # the restarted server took the build on again by itself (held at the MCS gate, it
        # cannot end): a page opened on the session follows it, the session named
        page.locator("#status").filter(has_text=f"{sid} — building:").wait_for(timeout=60_000)
        bars = _bars(page)
        assert bars["coarse"] >= 0.999 and bars["refine"] == 0, bars  # what is done shows as done
        stages = lambda: json.loads(manifest.read_text())["stages"]  # noqa: E731
        # a second visitor opens the session while it builds: that page follows the build too
        ctx2, page2 = _page(browser, url, viewer=False)
        page2.locator("#status").filter(has_text=f"{sid} — building:").wait_for(timeout=60_000)
        opened_mid_build = stages()["refine"]["status"] != "done"
        release.touch()  # the build goes on
        print(f"second page up {time.time() - t_up:.1f} s after the restart; stages "
              f"{ {k: st['status'] for k, st in stages().items()} }")
        done_at: dict[str, float] = {}
        deadline = time.time() + 300
        while len(done_at) < 2 and time.time() < deadline:
            for name, p in (("first", page), ("second", page2)):
                if name not in done_at and _finished(p):
                    done_at[name] = time.time()
            time.sleep(0.25)
        print(f"opened mid-build: {opened_mid_build}; finished at {done_at}")
        assert opened_mid_build
        assert set(done_at) == {"first", "second"}, (done_at, _bars(page2), page2.locator("#status").inner_text())
        assert abs(done_at["second"] - done_at["first"]) < 5.0, done_at
        assert all(st["status"] == "done" for st in stages().values())
        assert not (sessions / sid / "build-requested").exists()  # built: nothing to take on at the next start
        ctx2.close()
        ctx.close()


def _angle_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    c = (np.trace(np.asarray(R1) @ np.asarray(R2).T) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _non_loopback_ipv4() -> str | None:
    import socket
    import subprocess

    try:
        words = subprocess.run(["hostname", "-I"], capture_output=True, text=True, timeout=5).stdout.split()
    except (OSError, subprocess.SubprocessError):
        words = []
    for word in words:
        try:
            socket.inet_aton(word)
        except OSError:
            continue  # IPv6
        if not word.startswith("127."):
            return word
    return None


WS_PROBE_JS = """url => new Promise(done => { const ws = new WebSocket(url, ['viser-v1']);
  ws.onopen = () => { done('open'); ws.close(); }; ws.onerror = () => done('refused');
  ws.onclose = () => done('refused'); setTimeout(() => done('timeout'), 10000); })"""


def test_a_viewer_opens_only_through_the_app_and_only_with_its_own_token(browser, shared_app):
    """The booth case: the app bound to a non-loopback address of this machine. Each page's
    viewer comes through the app's one port under the page's token; another visitor (a second
    browser context, on the same page and session) gets its own, cannot open the first's with a
    token it guesses, and cannot reach a viser port directly from the network."""
    import socket
    import urllib.error
    import urllib.request

    ip = shared_app["url"].split("//")[1].split(":")[0]
    if ip.startswith("127."):
        pytest.skip("this machine has no non-loopback IPv4 address to bind the app to")
    with showing_log(shared_app) as app:
        log_start = len(app["log_path"].read_text())  # the viewers of this test's pages start after it
        c1, p1 = _page(browser, app["url"])
        src1 = p1.locator("#viser-frame").get_attribute("src")
        assert src1.startswith("/viewer/"), src1  # the app's own origin, not a viser port
        frame = p1.frame_locator("#viser-frame")
        # viser's GUI over the relayed websocket: the folded controls, and what they hold
        frame.get_by_role("button", name="Expand column").click(timeout=90_000)
        frame.get_by_text("First photo").first.wait_for(timeout=30_000)
        token1 = src1.split("/")[2]
        assert len(token1) >= 32

        c2, p2 = _page(browser, app["url"])
        src2 = p2.locator("#viser-frame").get_attribute("src")
        token2 = src2.split("/")[2]
        assert token2 != token1
        guessed = token1[:-1] + ("A" if token1[-1] != "A" else "B")
        for bad in (guessed, "", "x" * 32):
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(f"{app['url']}viewer/{bad}/", timeout=10)
            assert err.value.code == 404
        ws_base = app["url"].replace("http://", "ws://")
        assert p2.evaluate(WS_PROBE_JS, f"{ws_base}viewer/{guessed}") == "refused"
        assert p2.evaluate(WS_PROBE_JS, f"{ws_base}viewer/{token2}") == "open"  # its own opens

        # the viser servers listen on loopback only: from the network address, nothing answers
        app["log"].flush()
        ours = app["log_path"].read_text()[log_start:]
        ports = [int(p) for p in re.findall(r"HTTP\s+\S\s+http://127\.0\.0\.1:(\d+)", ours)]
        assert len(ports) >= 2, app["log_path"].read_text()[-1500:]
        for port in ports:
            with pytest.raises(OSError):
                socket.create_connection((ip, port), timeout=5).close()
            socket.create_connection(("127.0.0.1", port), timeout=5).close()  # they are there

        # a closed tab's token dies with its viewer
        c1.close()
        deadline = time.time() + 30
        while time.time() < deadline:
            try:
                urllib.request.urlopen(f"{app['url']}viewer/{token1}/", timeout=10)
            except urllib.error.HTTPError as exc:
                assert exc.code == 404
                break
            time.sleep(0.5)
        else:
            raise AssertionError("the closed tab's viewer still answers")
        c2.close()


def _capture_camera(page):
    """The viewer's camera as the app reads it back from viser (the "Capture view" button)."""
    import json

    from glados.camera import Camera

    previous = page.locator("#camera-json textarea").input_value()
    page.click("#capture")
    page.wait_for_function(f"() => document.querySelector('#camera-json textarea').value !== {previous!r}",
                           timeout=60_000)
    return Camera.from_dict(json.loads(page.locator("#camera-json textarea").input_value()))


def _canvas_shot(canvas) -> np.ndarray:
    return np.asarray(Image.open(__import__("io").BytesIO(canvas.screenshot())))[..., :3]


def _check_panel_folded(frame, canvas) -> None:
    """Issue 15 item 5: the viewer's own controls start folded into a rail, the 3D view
    takes the frame's width."""
    frame.get_by_role("button", name="Expand column").wait_for(timeout=30_000)
    assert not frame.get_by_role("button", name="First photo").is_visible()
    view, whole = canvas.bounding_box(), frame.locator("body").bounding_box()
    print(f"3D view {view['width']:.0f} of the viewer's {whole['width']:.0f} px with the controls folded")
    assert view["width"] >= whole["width"] - 60, (view, whole)


def _open_panel(frame, canvas) -> None:
    """Open the folded controls; they stay narrow (PANEL_WIDTH) beside the 3D view."""
    from app.viewer import PANEL_WIDTH

    if not frame.get_by_role("button", name="First photo").is_visible():
        frame.get_by_role("button", name="Expand column").click()
    frame.get_by_role("button", name="First photo").wait_for(timeout=10_000)
    view, whole = canvas.bounding_box(), frame.locator("body").bounding_box()
    print(f"controls opened: {whole['width'] - view['width']:.0f} px of {whole['width']:.0f}")
    assert whole["width"] - view["width"] <= PANEL_WIDTH + 30, (view, whole)


def _build_watching_the_viewer(page) -> None:
    """Build scene with the 3D view on a laptop-sized screen: the view is on screen without
    scrolling, and the first splats show within 30 s of the click (issue 15 asks 20 s)."""
    frame = page.frame_locator("#viser-frame")
    canvas = frame.locator("canvas").first
    canvas.wait_for(timeout=60_000)
    page.locator("#viser-frame").element_handle().content_frame().add_style_tag(
        content=".mantine-Notifications-root{display:none!important}")
    page.wait_for_timeout(3000)  # the empty viewer, drawn
    _check_panel_folded(frame, canvas)
    blank = _canvas_shot(canvas)
    viser = page.locator("#viser-frame").element_handle().content_frame()
    t0 = time.perf_counter()
    clicked_ms = page.evaluate("() => Date.now()")
    page.click("#build")
    page.wait_for_timeout(500)
    view = page.locator("#viser-frame").bounding_box()  # the whole 3D view on screen, no scrolling
    assert view["y"] >= 0 and view["y"] + view["height"] <= 800, view
    drawn = 0.0
    while time.perf_counter() - t0 < 90 and drawn <= 0.01:
        # (a screenshot of a software-WebGL canvas beside a build takes seconds: the page's
        # own clock says when the splats came, the screenshots that they were drawn)
        drawn = float((np.abs(_canvas_shot(canvas).astype(int) - blank).max(-1) > 40).mean())
        page.wait_for_timeout(250)
    arrived = viser.evaluate("() => window.__gladosSeenAt || []")
    first = (arrived[0] - clicked_ms) / 1000 if arrived else None
    print(f"first splats in the viewer {first:.1f} s after Build scene; drawn over {100 * drawn:.0f} % of "
          f"it {time.perf_counter() - t0:.1f} s after, by the screenshots" if first else "no splats came")
    assert drawn > 0.01, "the viewer drew no splats in 90 s"
    # 0.2 s of the build's own time (its first look); 8-14 s measured by screenshots alone,
    # 21.9 s once in a whole suite run: the 20 s, with room for a loaded CI machine
    assert first is not None and first <= 20.0, first
    page.evaluate(HIDE_VIEWER_JS)  # the rest of the build (see HIDE_VIEWER_JS)
    page.wait_for_function(
        "() => [...document.querySelectorAll('#progress progress')].every(p => p.value >= 0.999)", timeout=240_000)
    page.locator("#status").filter(has_text="refine: done").wait_for(timeout=60_000)
    page.evaluate(SHOW_VIEWER_JS)
    # the build's own preview of the scene may still be on its way: the viewer shows the splats
    shot = None
    for _ in range(20):
        shot = _canvas_shot(canvas)
        if shot.std() > 8:
            break
        page.wait_for_timeout(1500)
    assert shot is not None and shot.std() > 8, "the viewer stayed blank"


def _check_viewer_cameras_and_path(page, app, sid, lap=lambda what: None) -> None:
    """Issue 15 on an exported session: View A puts the camera at view A's pose as another
    program reads cameras.json, showing our render of it; View B; the path slider's middle
    is the path's middle pose; the frusta and the path show, and the Cameras toggle hides them."""
    import os
    import torch

    from glados.camera import trajectory
    from glados.export import latest_gaussians_path
    from glados.io.cameras import read_cameras_json
    from glados.render import render
    from glados.sessions.store import SessionStore

    frame = page.frame_locator("#viser-frame")
    canvas = frame.locator("canvas").first
    canvas.wait_for(timeout=60_000)
    by_name = dict(read_cameras_json(app["sessions"] / sid / "exports" / "cameras.json"))
    inputs = SessionStore(app["sessions"]).open(sid).manifest["inputs"]  # cameras.json names the photos' files
    exported = {k: by_name[inputs[k]["original_name"]] for k in ("view_0", "view_1")}

    lap("viewer shown")
    _open_panel(frame, canvas)
    frame.get_by_role("button", name="First photo").click()
    page.wait_for_timeout(2000)
    home = _capture_camera(page)
    lap("home captured")
    want = exported["view_0"]
    assert np.linalg.norm(home.center - want.center) < 1e-3 and _angle_deg(home.R, want.R) < 0.5, \
        (home.center, want.center, _angle_deg(home.R, want.R))
    scene = read_ply(latest_gaussians_path(SessionStore(app["sessions"]).open(sid))[0])  # what the viewer shows
    with torch.no_grad():
        ours = (render(scene, home, torch.ones(3)).rgb.clamp(0, 1).numpy() * 255).astype(np.uint8)
    ncc = _ncc(ours, _canvas_shot(canvas))
    print(f"viewer at home vs our render of view A: NCC {ncc:.3f}")
    assert ncc >= 0.8, ncc  # the issue asks 0.6; 0.99 measured (frusta at the camera hide)

    # View B, then the path's middle pose from the slider
    lap("home checked")
    frame.get_by_role("button", name="Next photo").click()
    page.wait_for_timeout(1500)
    at_b = _capture_camera(page)
    assert np.linalg.norm(at_b.center - exported["view_1"].center) < 1e-3 and \
        _angle_deg(at_b.R, exported["view_1"].R) < 0.5
    # the middle of the path: a click at the middle of the slider (whatever the panel's width;
    # 50 presses of the arrow key took 177 s, each one waiting on a software-WebGL frame)
    track = frame.locator(".mantine-Slider-root").first
    box = track.bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.wait_for_timeout(1500)
    thumb = frame.get_by_role("slider").first
    clicked = float(thumb.get_attribute("aria-valuenow"))
    assert abs(clicked - 0.5) <= 0.05, clicked  # 0.48 measured: the track sits inside padding
    for _ in range(round(abs(0.5 - clicked) / 0.01)):  # the rest from the keyboard (steps of 0.01)
        thumb.press("ArrowRight" if clicked < 0.5 else "ArrowLeft")
    page.wait_for_timeout(1500)
    t = float(thumb.get_attribute("aria-valuenow"))
    assert abs(t - 0.5) <= 0.005, (clicked, t)
    middle = _capture_camera(page)
    cams = SessionStore(app["sessions"]).open(sid).read_output("coarse", "cameras")
    pose = trajectory(cams["view_0"], cams["view_1"], 200)[int(round(t * 199))]
    assert np.linalg.norm(middle.center - pose.center) < 1e-3 and _angle_deg(middle.R, pose.R) < 0.5, \
        (middle.center, pose.center)

    # the cameras and the path, seen from further back, and the clean look without them
    lap("B and the path checked")
    frame.get_by_role("button", name="First photo").click()
    page.wait_for_timeout(1000)
    box = canvas.bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    for _ in range(6):
        page.mouse.wheel(0, 400)  # dolly out: the rig comes into view
        page.wait_for_timeout(200)
    page.wait_for_timeout(1500)
    with_rig = _canvas_shot(canvas)
    frame.get_by_role("checkbox", name="Cameras").uncheck()
    page.wait_for_timeout(1500)
    clean = _canvas_shot(canvas)
    changed = float((np.abs(with_rig.astype(int) - clean).max(-1) > 60).mean())
    print(f"pixels the frusta and the path take: {100 * changed:.2f} %")
    assert changed > 0.001, changed
    if os.environ.get("GLADOS_UPDATE_SCREENSHOTS"):  # the picture of the viewer in docs/method.md
        Image.fromarray(with_rig).save(Path(__file__).resolve().parents[1] / "docs" / "images" / "viewer.png")
