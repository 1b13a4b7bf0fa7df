"""The viewer sends a scene in chunks, the most opaque first, and caps what a browser gets
(app/viewer.py), checked on a recording stand-in for viser's client (the browser tests
check the real one)."""

import numpy as np
import torch

from app.viewer import Viewer
from app.viewer_data import MAX_VIEWER_SPLATS, chunk_slices, splat_arrays
from glados.splats import Gaussians


class _Node:
    def __init__(self, log, name, arrays):
        self.log, self.name, self.n = log, name, len(arrays["centers"])
        self.opacities = arrays["opacities"]
        log.append(("add", name, self.n))

    def set_gaussians(self, **arrays):
        self.n, self.opacities = len(arrays["centers"]), arrays["opacities"]
        self.log.append(("set", self.name, self.n))

    def remove(self):
        self.log.append(("remove", self.name, self.n))


class _Client:
    client_id = 1

    class camera:  # what Viewer.connected and _home_client touch
        @staticmethod
        def on_update(callback):
            pass

    def __init__(self):
        self.log, self.notices = [], []
        client = self

        class Scene:
            def add_gaussian_splats(self, name, scale, **arrays):
                node = _Node(client.log, name, arrays)
                client.nodes.append(node)
                return node

        self.scene, self.nodes = Scene(), []

    def add_notification(self, title, body, **kw):
        self.notices.append(title)
        return type("Notice", (), {"remove": lambda self: None})()


class _Server:
    def __init__(self, client):
        self.client = client

    def get_clients(self):
        return {1: self.client}


def _scene(n: int, seed: int = 0) -> Gaussians:
    rng = np.random.default_rng(seed)
    means = torch.from_numpy(rng.normal(size=(n, 3)).astype(np.float32)) + torch.tensor([0, 0, 5.0])
    scales = torch.full((n, 3), 0.01)
    colours = torch.from_numpy(rng.uniform(size=(n, 3)).astype(np.float32))
    opacity = torch.from_numpy(rng.uniform(0.05, 1.0, size=n).astype(np.float32))
    return Gaussians.from_params(means, scales, colours, opacity)


def test_chunks_cover_the_scene_once_in_order():
    assert chunk_slices(0, 10) == []
    parts = chunk_slices(25, 10)
    assert [(p.start, p.stop) for p in parts] == [(0, 10), (10, 20), (20, 25)]


def test_a_scene_goes_in_chunks_the_most_opaque_first_and_a_smaller_one_drops_the_rest():
    client = _Client()
    viewer = Viewer(server=_Server(client), port=0, chunk_splats=1000)
    viewer.show(_scene(2500))
    assert [e[:3] for e in client.log] == [("add", "/scene/splats/0", 1000), ("add", "/scene/splats/1", 1000),
                                           ("add", "/scene/splats/2", 500)]
    first, last = client.nodes[0].opacities, client.nodes[2].opacities
    assert first.min() >= last.max()  # the first chunk holds the most opaque splats
    assert client.notices == ["loading 2,500 splats…"]
    client.log.clear()
    viewer.show(_scene(1200, seed=1))
    assert client.log == [("set", "/scene/splats/0", 1000), ("set", "/scene/splats/1", 200),
                          ("remove", "/scene/splats/2", 500)]


def test_past_the_cap_only_the_most_opaque_go_and_the_notice_says_so():
    g = _scene(3000)
    arrays = splat_arrays(g, max_splats=1000)
    assert len(arrays["centers"]) == 1000
    kept = np.sort(arrays["opacities"][:, 0])
    assert np.allclose(kept, np.sort(g.opacities().numpy())[-1000:])
    client = _Client()
    viewer = Viewer(server=_Server(client), port=0, chunk_splats=400)
    import app.viewer_data as viewer_module

    cap, viewer_module.MAX_VIEWER_SPLATS = viewer_module.MAX_VIEWER_SPLATS, 1000
    try:
        viewer.show(g)
    finally:
        viewer_module.MAX_VIEWER_SPLATS = cap
    assert sum(n.n for n in client.nodes) == 1000 and len(client.nodes) == 3
    assert client.notices == ["loading 1,000 splats… (the most opaque of 3,000)"]


def test_a_million_splats_fit_the_cap_and_each_chunk_fits_a_websocket_message():
    n = 1_000_000
    assert n <= MAX_VIEWER_SPLATS
    arrays = splat_arrays(_scene(n))
    assert len(arrays["centers"]) == n
    parts = chunk_slices(n)
    assert len(parts) == 4
    # what one chunk weighs as float32 arrays (viser sends less: fp16 covariances, uint8 colours)
    bytes_per_splat = sum(v[:1].nbytes for v in arrays.values())
    assert bytes_per_splat * (parts[0].stop - parts[0].start) < 50 * 1024 * 1024  # viser's message limit


def test_a_browser_that_connects_before_any_scene_gets_an_invisible_splat_until_the_first():
    client = _Client()
    viewer = Viewer(server=_Server(client), port=0, chunk_splats=400)
    viewer.connected(client)
    assert client.log == [("add", "/scene/warmup", 1)]
    assert float(client.nodes[0].opacities.max()) == 0.0  # drawn as nothing
    viewer.show(_scene(500))
    # the scene's chunks are added first, then the warm-up goes: the browser never has no splats
    assert client.log[1:] == [("add", "/scene/splats/0", 400), ("add", "/scene/splats/1", 100),
                              ("remove", "/scene/warmup", 1)]
    viewer.show(_scene(300, seed=1))
    assert ("remove", "/scene/warmup", 1) == client.log[3] and client.log.count(("remove", "/scene/warmup", 1)) == 1
