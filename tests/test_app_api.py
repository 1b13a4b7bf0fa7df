"""The app's named API endpoints through gradio_client, against the real server."""

import json
import time

import numpy as np
import pytest
from PIL import Image

from glados.io.ply import read_ply

from helpers.app_server import running_app
from helpers.images import textured, write, write_pair

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    root = tmp_path_factory.mktemp("app")
    uploads = root / "gradio-tmp"  # where Gradio keeps uploads: the tests look inside
    with running_app(root / "sessions", ["--set", "inputs.scene_long_side=64",  # small scenes
                                         "--max-upload-mb", "2"], env={"GRADIO_TEMP_DIR": str(uploads)}) as info:
        yield {**info, "uploads": uploads}


def _client(app):
    from gradio_client import Client

    return Client(app["url"], verbose=False)


def test_the_whole_flow_through_the_api(app, tmp_path):
    from gradio_client import handle_file

    c = _client(app)
    a, b = write_pair(tmp_path, 320, 240, seed=91)
    sid, status, *_ = c.predict(handle_file(str(a)), handle_file(str(b)), [], api_name="/create_session")
    assert len(sid) == 22 and "Session" in status
    gallery, scores, prompt, status = c.predict(sid, "", api_name="/generate_anchors")
    assert len(gallery) == 3 and "score" in gallery[0]["caption"]
    assert "support" in scores and prompt
    table, status = c.predict(sid, 1, api_name="/choose_anchor")
    assert "Anchor 1 picked" in status and "1 **(chosen)**" in table
    job = c.submit(sid, api_name="/build_scene")
    outputs = job.outputs() if job.result(timeout=300) is not None else job.outputs()
    # (bars, preview, status) per update; twice in whole-suite runs gradio_client listed an item
    # of another shape among them, never alone: shown here, the updates checked without it
    odd = [o for o in outputs if not (isinstance(o, (list, tuple)) and len(o) == 3)]
    if odd:
        print(f"gradio_client listed {len(odd)} item(s) that are not an update: {str(odd)[:300]}")
    outputs = [o for o in outputs if isinstance(o, (list, tuple)) and len(o) == 3]
    assert len(outputs) > 3  # progress streamed
    # every status line of the build says whose session it is (a page that follows a build
    # opened from a link would otherwise lose the session id from view until the build ends)
    assert all(sid in out[2] for out in outputs), [out[2] for out in outputs if sid not in out[2]]
    assert "refine: done" in job.result()[2]
    editor, cam_json, _ = c.predict(sid, 0.5, api_name="/capture_view")
    cam = json.loads(cam_json)
    bg = np.asarray(Image.open(editor["background"]))
    assert bg.shape[:2] == (cam["height"], cam["width"])
    layer = np.zeros(bg.shape[:2] + (4,), np.uint8)
    layer[10:30, 20:50] = (255, 0, 80, 255)
    Image.fromarray(layer, "RGBA").save(tmp_path / "layer.png")
    value = {"background": handle_file(editor["background"]), "layers": [handle_file(str(tmp_path / "layer.png"))],
             "composite": handle_file(editor["background"]), "id": None}
    status, after = c.predict(sid, value, cam_json, api_name="/fill")
    assert "Filled:" in status
    files, dl, status = c.predict(sid, api_name="/export")
    ply = [f for f in files if str(f).endswith(".ply")][0]
    assert len(read_ply(ply)) > 100
    session = app["sessions"] / sid
    manifest = json.loads((session / "manifest.json").read_text())
    assert manifest["choices"]["links"][0]["anchor"] == 1 and len(manifest["choices"]["masks"]) == 1
    # the tour page to publish: one zip of a static folder
    import zipfile

    from glados.web.formats import find_splat_transform

    files, status, embed = c.predict(sid, "Living room, Kitchen", api_name="/web_page")
    archive = zipfile.ZipFile(files[0])
    names = set(archive.namelist())
    root = f"glados-tour-{sid}/"
    scene = "scene.sog" if find_splat_transform() else "scene.ply"
    assert {root + n for n in ("index.html", "tour.js", "plan.js", "walk.js", "labels.js", "tour.json", "cameras.json",
                               "path.json", scene, "scene_collider.glb", "poster.jpg",
                               "vendor/spark/LICENSE", "vendor/spark/spark.module.min.js")} <= names, names
    assert scene in status and "the first photo" in status
    tour = json.loads(archive.read(root + "tour.json"))
    assert tour["names"] == ["Living room", "Kitchen"] and tour["collider"] == "scene_collider.glb", tour
    assert embed.startswith("<iframe ") and f"glados-tour-{sid}/index.html" in embed, embed
    # an annotation needs its label, and a scene in this visitor's viewer to click on (none here)
    from gradio_client.exceptions import AppError

    for label, want in (("", "label"), ("Oven", "Build the scene first")):
        with pytest.raises(AppError) as err:
            c.predict(sid, label, api_name="/add_annotation")
        assert want in str(err.value), str(err.value)


@pytest.mark.parametrize("kind", ["text", "truncated", "huge"])
def test_malformed_uploads_say_why_and_leave_no_session(app, tmp_path, kind):
    from gradio_client import handle_file
    from gradio_client.exceptions import AppError

    good = write(tmp_path / "good.png", textured(200, 150, seed=93), format="PNG")
    bad = tmp_path / f"bad_{kind}.png"
    if kind == "text":
        bad.write_text("not an image at all")
    elif kind == "truncated":
        raw = (tmp_path / "good.png").read_bytes()
        bad.write_bytes(raw[: len(raw) // 3])
    else:
        import struct
        import zlib

        ihdr = struct.pack(">IIBBBBB", 40000, 40000, 8, 2, 0, 0, 0)
        bad.write_bytes(b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr +
                        struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)))
    before = set(p.name for p in app["sessions"].iterdir())
    with pytest.raises(AppError) as err:
        _client(app).predict(handle_file(str(good)), handle_file(str(bad)), [], api_name="/create_session")
    assert str(err.value)  # a message, not a traceback
    assert any(w in str(err.value) for w in ("not an image", "truncated", "MP", "cannot"))
    assert set(p.name for p in app["sessions"].iterdir()) == before


def test_an_upload_over_the_size_limit_is_refused_and_leaves_no_session(app, tmp_path):
    from gradio_client import handle_file

    good = write(tmp_path / "good.png", textured(200, 150, seed=94), format="PNG")
    big = tmp_path / "big.png"
    big.write_bytes(good.read_bytes() + b"\0" * (3 * 1024 * 1024))  # a valid PNG, 3 MB with its padding
    before = set(p.name for p in app["sessions"].iterdir())
    with pytest.raises(Exception) as err:
        _client(app).predict(handle_file(str(good)), handle_file(str(big)), [], api_name="/create_session")
    assert "size" in str(err.value).lower() or "large" in str(err.value).lower(), str(err.value)
    assert set(p.name for p in app["sessions"].iterdir()) == before
    # nor a temporary file: the upload was refused before it was kept
    files = [p for p in app["uploads"].rglob("*") if p.is_file()]
    assert any(p.name == "good.png" for p in files), "GRADIO_TEMP_DIR is not where the uploads go: nothing to check"
    size = big.stat().st_size  # (the folder also caches what the app returned: exports, galleries)
    kept = [p for p in files if p.name == "big.png" or p.stat().st_size == size]
    assert not kept, kept


def test_two_clients_get_their_own_sessions(app, tmp_path):
    """Two visitors at once, each with other photos: each session's candidates are made
    from its own photos (nothing of one visitor's run reaches the other's)."""
    from gradio_client import handle_file

    from glados.geometry.matching import match, sift, verify
    from glados.io.images import load_image

    c1, c2 = _client(app), _client(app)
    (tmp_path / "one").mkdir()
    (tmp_path / "two").mkdir()
    pairs = [write_pair(tmp_path / "one", 320, 240, seed=31), write_pair(tmp_path / "two", 288, 224, seed=57)]
    sids = [c.predict(handle_file(str(a)), handle_file(str(b)), [], api_name="/create_session")[0]
            for c, (a, b) in zip((c1, c2), pairs)]
    jobs = [c.submit(sid, "", api_name="/generate_anchors") for c, sid in zip((c1, c2), sids)]
    galleries = [job.result(timeout=300)[0] for job in jobs]
    assert sids[0] != sids[1]
    for sid, (a, b), gallery in zip(sids, pairs, galleries):
        original = next((app["sessions"] / sid / "inputs").glob("original_0.*"))
        assert original.read_bytes() == a.read_bytes()
        item = gallery[0]["image"]
        own = sift(np.asarray(Image.open(item["path"] if isinstance(item, dict) else item).convert("RGB")))
        other_a = pairs[1 - sids.index(sid)][0]
        mine = verify(*match(own, sift(load_image(a).rgb))).n_inliers
        theirs = verify(*match(own, sift(load_image(other_a).rgb))).n_inliers
        assert mine >= 30 and theirs < 10, (mine, theirs)


def test_a_full_queue_says_so(tmp_path):
    """One worker, room for one waiting job: a third visitor is told the queue is full."""
    # small photos: the test is about the queue, not the candidates
    queue = ["--queue-size", "1", "--set", "inputs.working_long_side=128"]
    with running_app(tmp_path / "sessions", extra=queue) as small:
        clients = [_client(small) for _ in range(3)]
        sids = [c.predict([], api_name="/use_example")[0] for c in clients]
        # the first visitor's build must be running before the others ask: submitted at once,
        # the three arrive in any order, and two may find the one waiting place taken
        first = clients[0].submit(sids[0], "", api_name="/generate_anchors")
        deadline = time.monotonic() + 120
        while first.status().code.value not in ("PROCESSING", "PROGRESS", "ITERATING", "FINISHED") \
                and time.monotonic() < deadline:
            time.sleep(0.1)
        jobs = [first] + [c.submit(sid, "", api_name="/generate_anchors") for c, sid in zip(clients[1:], sids[1:])]
        outcomes = []
        for job in jobs:
            try:
                job.result(timeout=300)
                outcomes.append("done")
            except Exception as exc:  # gradio_client raises its own error types
                outcomes.append(str(exc))
    assert outcomes.count("done") >= 2, outcomes
    assert any("full" in o.lower() for o in outcomes if o != "done"), outcomes


# a session's id in the right shape that no session has (the store's ids are random)
UNKNOWN_ID = "Zz0_unknown-session-id"


def test_a_made_up_camera_for_fill_is_refused_with_what_was_wrong(app, tmp_path):
    """/fill checks the captured camera a client sends before anything is sized by it: a made-up
    one is answered with what the camera must be and what to do, not a bare KeyError ('K')."""
    from gradio_client import handle_file
    from gradio_client.exceptions import AppError

    c = _client(app)
    a, b = write_pair(tmp_path, 160, 120, seed=95)
    sid = c.predict(handle_file(str(a)), handle_file(str(b)), [], api_name="/create_session")[0]
    for camera in ('{"K": 1}', "{}", "not json", '{"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "world_to_cam": '
                   '[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "width": 100000, "height": 1}'):
        with pytest.raises(AppError) as err:
            c.predict(sid, None, camera, api_name="/fill")
        said = str(err.value)
        assert said.strip() not in ("'K'", "K", "") and "KeyError" not in said, said
        assert "camera" in said and "Capture view" in said, said  # what was wrong, and what to do


def test_an_unknown_session_id_is_refused_without_the_servers_paths(app):
    """Every endpoint that takes a session id answers an unknown one with what was wrong and what
    to do, and names none of the server's folders."""
    from gradio_client.exceptions import AppError

    c = _client(app)
    calls = {"/generate_anchors": (UNKNOWN_ID, ""), "/choose_anchor": (UNKNOWN_ID, 0), "/build_scene": (UNKNOWN_ID,),
             "/capture_view": (UNKNOWN_ID, 0.5), "/fill": (UNKNOWN_ID, None, "{}"), "/export": (UNKNOWN_ID,),
             "/web_page": (UNKNOWN_ID, ""), "/add_annotation": (UNKNOWN_ID, "Oven")}
    root = str(app["sessions"])
    for api_name, args in calls.items():
        with pytest.raises(AppError) as err:
            c.predict(*args, api_name=api_name)
        said = str(err.value)
        assert UNKNOWN_ID in said and "no session" in said.lower(), (api_name, said)
        assert "start a new session" in said, (api_name, said)  # what to do
        assert root not in said and str(app["sessions"].parent) not in said and "/tmp" not in said, (api_name, said)
    assert not (app["sessions"] / UNKNOWN_ID).exists()  # and nothing made for it
