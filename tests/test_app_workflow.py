"""app/workflow.py without Gradio: what the panels call, on real session folders."""

from glados.config import preset
from glados.io.ply import read_ply
from glados.pipeline import Pipeline
from glados.session import SessionStore

from app.workflow import SCENE_CACHE_SIZE, Workflow
from helpers.fake_stages import fake_stages
from helpers.images import write_pair


def _built_session(store: SessionStore, tmp_path, seed: int):
    cfg = preset("test")
    cfg.prior_settings.pointmap.affine_features = False  # made-up photos: plain SIFT matches them
    cfg.inputs.working_long_side = 64
    folder = tmp_path / f"photos{seed}"
    folder.mkdir()
    s = store.create(*write_pair(folder, 96, 64, seed=seed), cfg, seed=seed)
    pipe = Pipeline(s, stages=fake_stages(), priors=object())
    pipe.run_all()
    return s, pipe


def test_scene_is_read_once_per_change_of_the_scene(tmp_path):
    store = SessionStore(tmp_path / "sessions")
    s, pipe = _built_session(store, tmp_path, seed=3)
    wf = Workflow(store, preset="test")
    g1, cams = wf.scene(s.id)
    assert wf.scene(s.id)[0] is g1  # a capture asks three times: one read
    on_disk = read_ply(s.output_path("refine", "gaussians"))
    assert len(g1) == len(on_disk) and set(cams) >= {"view_a", "view_b"}
    old_file = s.output_path("refine", "gaussians")
    pipe.run_stage("refine")  # a new run: the next call must see it
    s.reload()
    assert s.output_path("refine", "gaussians") != old_file
    g2, _ = wf.scene(s.id)
    assert g2 is not g1 and wf.scene(s.id)[0] is g2


def test_scene_cache_keeps_only_the_recent_sessions(tmp_path):
    store = SessionStore(tmp_path / "sessions")
    wf = Workflow(store, preset="test")
    ids = []
    for k in range(SCENE_CACHE_SIZE + 2):
        s, _ = _built_session(store, tmp_path, seed=20 + k)
        wf.scene(s.id)
        ids.append(s.id)
    assert list(wf._scenes) == ids[-SCENE_CACHE_SIZE:]
