"""Sessions written before tours (manifest version 1) open, resume and export as two-photo tours."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from glados.settings.config import preset
from glados.export import export_scene
from glados.io.cameras import read_cameras_json
from glados.pipeline import Pipeline
from glados.sessions.store import SessionStore
from glados.sessions.migrate import migrate_manifest

from helpers.images import write_pair
from helpers.v1_session import to_v1_layout

V1_MANIFEST = Path(__file__).parent / "data" / "manifest_v1.json"


def _keys(d: dict) -> set[str]:
    return set(d)


def test_the_rewrite_has_the_shape_the_version_1_code_wrote(tmp_path):
    ref = json.loads(V1_MANIFEST.read_text())
    a, b = write_pair(tmp_path, 96, 64, seed=7)
    s = SessionStore(tmp_path / "s").create([a, b], preset("test"), seed=3)
    Pipeline(s).run_all(until="coarse")
    m = to_v1_layout(s.path)
    assert ref["version"] == m["version"] == 1
    assert _keys(m) == _keys(ref) and _keys(m["inputs"]) == _keys(ref["inputs"]) == {"view_a", "view_b"}
    assert _keys(m["inputs"]["view_a"]) == _keys(ref["inputs"]["view_a"])
    assert _keys(m["choices"]) == _keys(ref["choices"])
    for stage in ("bridge", "coarse"):
        assert _keys(m["stages"][stage]["outputs"]) == _keys(ref["stages"][stage]["outputs"])
        for field, entry in m["stages"][stage]["outputs"].items():
            assert entry["kind"] == ref["stages"][stage]["outputs"][field]["kind"]
    cams = json.loads((s.path / "stages" / "coarse" / m["stages"]["coarse"]["run"] / "cameras.json").read_text())
    assert set(cams) == {"view_a", "view_b", "anchor"}
    assert (s.path / "inputs" / "view_a.png").is_file() and (s.path / "inputs" / "original_b.png").is_file()


def test_a_version_1_session_opens_resumes_and_exports_as_its_twin(tmp_path):
    a, b = write_pair(tmp_path, 96, 64, seed=7)
    s = SessionStore(tmp_path / "new").create([a, b], preset("test"), seed=3)
    pipe = Pipeline(s)
    pipe.run_stage("bridge")
    with s.locked():
        s.set_choice("anchor", 1)
    pipe.run_stage("coarse")
    shutil.copytree(s.path, tmp_path / "old" / s.id)
    to_v1_layout(tmp_path / "old" / s.id)

    old = SessionStore(tmp_path / "old").open(s.id)
    assert old.photo_keys == ["view_0", "view_1"] and old.link_choice(0, "anchor") == 1
    assert old.summary()["inputs"] == ["a.png", "b.png"]
    got, want = Pipeline(old).final_state(), pipe.final_state()
    for x, y in zip(got.photos, want.photos):
        assert torch.equal(x, y)
    assert got.links[0].anchor_index == 1 and got.links[0].prompt == want.links[0].prompt
    assert all(torch.equal(x, y) for x, y in zip(got.links[0].candidates, want.links[0].candidates))
    assert got.links[0].layouts == want.links[0].layouts
    assert set(got.cameras) == set(want.cameras) == {"view_0", "view_1", "anchor_0"}
    for k in want.cameras:
        np.testing.assert_array_equal(got.cameras[k].world_to_cam, want.cameras[k].world_to_cam)
    assert set(got.depths) == set(want.depths)

    # resumed: the stages left run on the migrated session give the twin's scene
    assert Pipeline(old).run_all() == ["expand", "mcs", "refine"]
    pipe.run_all()
    g_old, g_new = Pipeline(old).final_state().gaussians, pipe.final_state().gaussians
    assert len(g_old) == len(g_new) and torch.equal(g_old.means, g_new.means)

    # written back as the current version (the stage folders stay as they were)
    on_disk = json.loads((old.path / "manifest.json").read_text())
    assert on_disk["version"] == 2 and on_disk["migrated_from"] == 1 and "view_0" in on_disk["inputs"]
    assert on_disk["stages"]["bridge"]["outputs"]["links"]["kind"] == "links_v1"
    reopened = SessionStore(tmp_path / "old").open(s.id)
    assert Pipeline(reopened).final_state().links[0].anchor_index == 1

    # its export as another program reads it, and a new choice on it
    paths = export_scene(reopened, tmp_path / "export")
    names = [name for name, _ in read_cameras_json(paths["cameras"])]
    assert names[:2] == ["a.png", "b.png"] and "anchor_0.png" in names
    with reopened.locked():
        reopened.set_choice("anchor", 0)
        with pytest.raises(Exception, match="anchor must be an index from 0 to 2"):
            reopened.set_choice("anchor", 3)
    assert reopened.status("coarse") == "stale"


def test_a_manifest_from_a_newer_version_is_refused():
    with pytest.raises(ValueError, match="newer GLADOS"):
        migrate_manifest({"version": 3})
