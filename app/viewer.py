"""The 3D viewer: one viser server per browser tab, fed with a session's Gaussians.

viser's GUI is shared by every browser connected to a server, so a demo booth gets
one server per tab, from a pool of ports, stopped when the tab closes. Splats are
sent scaled up (fp16 covariances lose tiny splats) under a node scaled back down, so
camera poses read from the browser are in the scene's own coordinates.
"""

from __future__ import annotations

import importlib
import secrets
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from glados.camera import Camera
from glados.splats import Gaussians

from .viewer_data import (CHUNK_SPLATS, DATA_SCALE, FRUSTUM_RGB, frustum_rgb, NOTICE_MIN_S, WARMUP_SPLAT, _R_to_wxyz, _thumbnail,
                          camera_from_viser, chunk_slices, long_side_size, median_depth, splat_arrays)

__all__ = ["ViewerPool", "Viewer", "PANEL_WIDTH"]

PANEL_WIDTH = 240  # px of the viewer's controls when opened; folded into a rail at first


@dataclass
class Viewer:
    """One viser server and the splats it shows.

    Splats go to each browser on its own ordered stream (not viser's shared scene), behind
    a "loading N splats…" notice that the same stream takes down after them (and not
    within NOTICE_MIN_S): the notice shows until the splats have arrived, also for a
    browser that connects late."""

    server: object
    port: int
    token: str = ""  # the page reaches this viewer at /viewer/<token>/ on the app's origin
    home: Camera | None = None
    handles: dict = field(default_factory=dict)   # client id -> that browser's splat chunks (nodes)
    warmups: dict = field(default_factory=dict)   # client id -> its invisible splat until the first scene
    n_scene: int = 0              # splats in the scene (more than sent past MAX_VIEWER_SPLATS)
    chunk_splats: int = CHUNK_SPLATS
    last: Gaussians | None = None
    arrays: dict | None = None
    by_provenance: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)
    rig: object = None            # app.workflow.CameraRig: what the frusta show
    rig_handles: list = field(default_factory=list)
    cameras_shown: bool = True
    frusta: dict = field(default_factory=dict)  # name -> (its camera, its frustum)
    frustum_size: float = 0.0
    _inside: set | None = None
    target_distance: float = 1.0  # how far in front of a camera the viewer orbits
    _rig_key: tuple | None = None

    def show(self, g: Gaussians, home: Camera | None = None) -> None:
        with self.lock:
            self.last = g
            if home is not None:
                self.home = home
                if self.rig is None:  # orbit around the scene in front of view A from the first splats
                    self.target_distance = median_depth(g, home)
            self.arrays = splat_arrays(g, self.by_provenance)
            self.n_scene = len(g)
            for client in list(self.server.get_clients().values()):
                self._send(client)
                self._home_client(client)

    def connected(self, client) -> None:
        """A browser opened the viewer: the scene so far, from view A; before any scene, one
        invisible splat, so the browser has its splat shaders and sorter ready when the first
        splats come (under software WebGL on a busy machine, that took seconds of the wait)."""
        client.camera.on_update(lambda cam: self._camera_moved(cam))
        with self.lock:
            if self.arrays is not None:
                self._send(client)
            else:
                self.warmups[client.client_id] = client.scene.add_gaussian_splats(
                    "/scene/warmup", scale=1.0 / DATA_SCALE, **WARMUP_SPLAT)
            self._home_client(client)

    def disconnected(self, client) -> None:
        with self.lock:
            self.handles.pop(client.client_id, None)
            self.warmups.pop(client.client_id, None)

    def _send(self, client) -> None:
        n = len(self.arrays["centers"])
        text = f"loading {n:,} splats…" if n == self.n_scene else \
            f"loading {n:,} splats… (the most opaque of {self.n_scene:,})"
        notice = client.add_notification(text, "", loading=True, with_close_button=False)
        handles = self.handles.setdefault(client.client_id, [])
        parts = chunk_slices(n, self.chunk_splats)
        for i, part in enumerate(parts):
            arrays = {k: v[part] for k, v in self.arrays.items()}
            if i < len(handles):
                handles[i].set_gaussians(**arrays)
            else:
                handles.append(client.scene.add_gaussian_splats(f"/scene/splats/{i}", scale=1.0 / DATA_SCALE,
                                                                **arrays))
        for handle in handles[len(parts):]:  # a smaller scene than before: its last chunks go
            handle.remove()
        del handles[len(parts):]
        warmup = self.warmups.pop(client.client_id, None)
        if warmup is not None:  # after the scene is there: the browser keeps its splat renderer
            warmup.remove()
        # taken down behind the splats on the same stream, and not before it has been seen:
        # a notice added and removed in one batch of messages is never drawn
        threading.Timer(NOTICE_MIN_S, notice.remove).start()

    def colour_by_provenance(self, on: bool) -> None:
        self.by_provenance = bool(on)
        if self.last is not None:
            self.show(self.last)

    def _home_client(self, client) -> None:
        if self.home is None or getattr(client, "_glados_homed", False):
            return
        self.fly(client, self.home)
        client._glados_homed = True

    def fly(self, client, cam: Camera) -> None:
        """Put ``client``'s camera at ``cam``: its pose and vertical field of view, orbiting
        around the point the scene's depth puts in front of it (not the world origin)."""
        view = client.camera
        target = cam.center + cam.forward * self.target_distance
        with client.atomic():
            view.fov = float(cam.fov_y)
            view.look_at = tuple(float(v) for v in target)
            view.wxyz = _R_to_wxyz(cam.cam_to_world[:3, :3])
            view.position = tuple(float(v) for v in cam.center)

    def go_home(self, client) -> None:
        """Put this client's camera back at the first photo (the "First photo" button)."""
        if client is not None:
            client._glados_homed = False
            client._glados_at = "view_0"
            self._home_client(client)

    def fly_to(self, name: str, client) -> None:
        """A click on a frustum, and the "Next photo" / "Next anchor" buttons."""
        if client is not None and self.rig is not None and name in self.rig.main:
            self.fly(client, self.rig.main[name][0])
            client._glados_at = name

    def fly_next(self, kind: str, client) -> None:
        """The "Next photo" / "Next anchor" buttons: the next ``kind`` ("view" or "anchor")
        after the one this client was last flown to, round the tour."""
        if client is None or self.rig is None:
            return
        names = [k for k in self.rig.main if k.startswith(kind)]
        if not names:
            return
        at = getattr(client, "_glados_at", None)
        following = names[(names.index(at) + 1) % len(names)] if at in names else \
            names[1 % len(names)] if kind == "view" else names[0]
        self.fly_to(following, client)

    def walk_path(self, t: float, clients=None) -> None:
        """The path slider: the camera ``t`` of the way along the path through the photos."""
        if self.rig is None or not self.rig.path:
            return
        cam = self.rig.path[int(round(float(np.clip(t, 0, 1)) * (len(self.rig.path) - 1)))]
        for client in clients if clients is not None else list(self.server.get_clients().values()):
            self.fly(client, cam)

    def show_cameras(self, rig) -> None:
        """Frusta for the photos and the anchor (with their images), small ones for the
        expansion views, the A -> B path as a line; once per change of the rig."""
        key = (tuple((k, tuple(np.round(c.center, 6))) for k, (c, _) in rig.main.items()), len(rig.views))
        with self.lock:
            self.rig = rig
            self.target_distance = rig.target_distance
            if key == self._rig_key:
                return
            self._rig_key = key
            for handle in self.rig_handles:
                handle.remove()
            self.rig_handles, self.frusta, self._inside = [], {}, None
            scene = self.server.scene
            size = self.frustum_size = 0.15 * rig.target_distance  # a seventh of the scene's depth
            for name, (cam, image) in rig.main.items():
                frustum = scene.add_camera_frustum(
                    f"/cameras/{name}", fov=float(cam.fov_y), aspect=cam.width / cam.height, scale=size,
                    color=frustum_rgb(name), image=_thumbnail(image), wxyz=_R_to_wxyz(cam.cam_to_world[:3, :3]),
                    position=tuple(cam.center), visible=self.cameras_shown, thickness=2.0, thickness_units="screen")
                frustum.on_click(lambda event, name=name: self.fly_to(name, event.client))
                self.rig_handles.append(frustum)
                self.frusta[name] = (cam, frustum)
            for i, cam in enumerate(rig.views):
                self.frusta[f"expansion_{i}"] = (cam, scene.add_camera_frustum(
                    f"/cameras/expansion_{i}", fov=float(cam.fov_y), aspect=cam.width / cam.height, scale=0.5 * size,
                    color=FRUSTUM_RGB["expansion"], wxyz=_R_to_wxyz(cam.cam_to_world[:3, :3]),
                    position=tuple(cam.center), visible=self.cameras_shown, thickness=1.5, thickness_units="screen"))
                self.rig_handles.append(self.frusta[f"expansion_{i}"][1])
            centres = np.array([c.center for c in rig.path], np.float32)
            if len(centres) >= 2:
                segments = np.stack([centres[:-1], centres[1:]], axis=1)
                self.rig_handles.append(scene.add_line_segments(
                    "/cameras/path", segments, FRUSTUM_RGB["path"], thickness=2.0, thickness_units="screen",
                    visible=self.cameras_shown))
        self._camera_moved(None)

    def play_path(self, client, slider=None, seconds: float = 8.0) -> None:
        """Walk the path in ``seconds`` on a thread (the slider follows)."""
        def walk() -> None:
            steps = 80
            for i in range(steps + 1):
                t = i / steps
                self.walk_path(t, [client] if client is not None else None)
                time.sleep(seconds / steps)
            if slider is not None:
                slider.value = 1.0

        threading.Thread(target=walk, daemon=True).start()

    def show_camera_frusta(self, on: bool) -> None:
        """The toggle: the cameras and the path, or a clean look."""
        self.cameras_shown = bool(on)
        self._inside = None
        for handle in self.rig_handles:
            handle.visible = self.cameras_shown
        self._camera_moved(None)

    def _camera_moved(self, cam) -> None:
        """A frustum the camera is at would cover the view with its own small image: it
        hides while the camera is there (at home, after "View B") and shows again after."""
        if cam is None:
            clients = list(self.server.get_clients().values())
            if not clients:
                return
            cam = clients[0].camera
        position = np.asarray(cam.position, float)
        inside = {name for name, (c, _) in self.frusta.items()
                  if np.linalg.norm(position - c.center) < 0.5 * self.frustum_size}
        if inside == self._inside:
            return
        self._inside = inside
        for name, (_, handle) in self.frusta.items():
            handle.visible = self.cameras_shown and name not in inside

    def pick_point(self, timeout: float = 120.0) -> np.ndarray | None:
        """Wait for the next click in the 3D view (any browser of this viewer): the scene's
        point under it, or None (no click within ``timeout`` s, or a click on the background)."""
        from .viewer_data import point_on_ray

        clicked = threading.Event()
        ray: dict = {}

        def on_click(event) -> None:
            ray["origin"], ray["direction"] = event.ray_origin, event.ray_direction
            clicked.set()

        self.server.scene.on_click()(on_click)  # only while waiting: the view orbits as usual otherwise
        try:
            clicked.wait(timeout)
        finally:
            self.server.scene.remove_pointer_callback()
        if not ray or self.last is None:
            return None
        return point_on_ray(self.last, ray["origin"], ray["direction"])

    def show_annotations(self, items: list) -> None:
        """The author's annotations as labels in the 3D view (``items``: publishing.Annotation)."""
        for k, a in enumerate(items):
            self.server.scene.add_label(f"/annotations/{k}", a.label, position=tuple(float(v) for v in a.position))

    def camera(self, long_side: int) -> Camera | None:
        """What the browser that moved its camera last shows: its pose, vertical field of view
        and canvas aspect, ``long_side`` pixels on the long side (None: nobody connected)."""
        clients = list(self.server.get_clients().values())
        if not clients:
            return None
        client = max(clients, key=lambda c: getattr(c.camera, "update_timestamp", 0.0))
        cam = client.camera
        aspect = float(getattr(cam, "aspect", 0.0) or 0.0)
        if not np.isfinite(aspect) or aspect <= 0:
            return None
        return camera_from_viser(cam.wxyz, cam.position, cam.fov, *long_side_size(aspect, long_side))

    def stop(self) -> None:
        try:
            self.server.stop()
        except Exception:  # the server thread may already be gone
            pass


class ViewerPool:
    """Viser servers by key (a browser tab), on ports from a range of 127.0.0.1: browsers
    reach them only through the app (app/viewer_proxy.py), each under its own token."""

    def __init__(self, host: str = "127.0.0.1", ports: range = range(8100, 8164)):
        # viser takes seconds to import on a cold start: begin now, beside the launch, so that
        # the first visitor's page load does not wait for it.
        threading.Thread(target=importlib.import_module, args=("viser",), daemon=True).start()
        self.host = host
        self.ports = ports
        self._viewers: dict[str, Viewer] = {}
        self._lock = threading.Lock()

    def get(self, key: str) -> Viewer:
        with self._lock:
            if key in self._viewers:
                return self._viewers[key]
            import viser

            used = {v.port for v in self._viewers.values()}
            port = next((p for p in self.ports if p not in used), 0)
            server = viser.ViserServer(host=self.host, port=port, verbose=False)
            server.scene.set_up_direction("-y")
            server.gui.configure_theme(control_width="small", show_logo=False, show_share_button=False)
            # the 3D view first: the controls fold into a rail on the right until asked for
            server.gui.main_panel.dock_right()
            server.gui.main_panel.set_width(PANEL_WIDTH)
            server.gui.main_panel.minimize()
            viewer = Viewer(server=server, port=server.get_port(), token=secrets.token_urlsafe(24))
            server.on_client_connect(viewer.connected)
            server.on_client_disconnect(viewer.disconnected)
            home = server.gui.add_button("First photo", hint="Back to where the first photo was taken")
            home.on_click(lambda event: viewer.go_home(event.client))
            to_next = server.gui.add_button("Next photo", hint="Where the next photo of the tour was taken")
            to_next.on_click(lambda event: viewer.fly_next("view", event.client))
            to_anchor = server.gui.add_button("Next anchor", hint="Where a chosen anchor image looks from")
            to_anchor.on_click(lambda event: viewer.fly_next("anchor", event.client))
            shown = server.gui.add_checkbox("Cameras", True, hint="The photos' and anchors' frusta and the path")
            shown.on_update(lambda _: viewer.show_camera_frusta(shown.value))
            path = server.gui.add_slider("Path through the photos", 0.0, 1.0, 0.01, 0.0,
                                         hint="Walk the path the evaluation renders, from the first photo to the last")
            path.on_update(lambda event: viewer.walk_path(path.value, [event.client] if event.client else None))
            play = server.gui.add_button("Play path", hint="Walk from the first photo to the last")
            play.on_click(lambda event: viewer.play_path(event.client, path))
            self._viewers[key] = viewer
            return viewer

    def port_of(self, token: str) -> int | None:
        """The local port of the viewer that ``token`` opens (None: nobody's)."""
        with self._lock:
            viewers = list(self._viewers.values())
        for v in viewers:
            if v.token and secrets.compare_digest(v.token, token):
                return v.port
        return None

    def existing(self, key: str) -> Viewer | None:
        return self._viewers.get(key)

    def release(self, key: str) -> None:
        with self._lock:
            viewer = self._viewers.pop(key, None)
        if viewer is not None:
            viewer.stop()

    def release_all(self) -> None:
        for key in list(self._viewers):
            self.release(key)
