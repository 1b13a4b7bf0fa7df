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
import torch

from glados.camera import Camera
from glados.splats import Gaussians, Provenance

__all__ = ["ViewerPool", "Viewer", "provenance_colours", "splat_arrays", "chunk_slices", "camera_from_viser", "long_side_size"]

VIEWER_BACKGROUND = (1.0, 1.0, 1.0)  # viser's canvas: what "Capture view" renders behind the scene
NOTICE_MIN_S = 1.5  # the "loading N splats…" notice shows at least this long
DATA_SCALE = 100.0  # splats are sent this much larger, under a node scaled by its inverse
FRUSTUM_RGB = {"view_a": (40, 110, 240), "view_b": (20, 160, 90), "anchor": (245, 170, 30),
               "expansion": (150, 150, 150), "path": (220, 60, 120)}
# a scene goes to the browser in chunks of this many splats (one viser node each, about 7 MB
# on the wire), so the first shows at once; past MAX_VIEWER_SPLATS only the most opaque go
# (the quality preset makes about 1 M; software WebGL sorts 1.5 M at a few frames a second)
CHUNK_SPLATS = 250_000
MAX_VIEWER_SPLATS = 1_500_000
THUMBNAIL_SIDE = 160  # the images on the frusta (sent once per build)
CATEGORY_RGB = {"observed": (0.20, 0.55, 0.95), "anchor": (0.98, 0.70, 0.15), "generated": (0.90, 0.25, 0.45)}


def provenance_colours(codes: torch.Tensor) -> np.ndarray:
    out = np.empty((len(codes), 3), np.float32)
    out[Provenance.is_observed(codes).numpy()] = CATEGORY_RGB["observed"]
    out[Provenance.is_anchor(codes).numpy()] = CATEGORY_RGB["anchor"]
    out[Provenance.is_generated(codes).numpy()] = CATEGORY_RGB["generated"]
    return out


def splat_arrays(g: Gaussians, by_provenance: bool = False, max_splats: int | None = None) -> dict[str, np.ndarray]:
    """What viser's ``add_gaussian_splats`` takes (activated values), scaled by DATA_SCALE,
    the most opaque first (the first chunk a browser gets shows the most), at most
    ``max_splats`` (default MAX_VIEWER_SPLATS) of them."""
    max_splats = MAX_VIEWER_SPLATS if max_splats is None else max_splats
    order = torch.argsort(g.opacities().detach(), descending=True, stable=True)[:max_splats]
    g = g.select(order)
    with torch.no_grad():
        cov = g.covariances().numpy().astype(np.float32) * DATA_SCALE**2
        rgb = provenance_colours(g.provenance) if by_provenance else g.rgb().numpy().astype(np.float32)
        return {
            "centers": g.means.numpy().astype(np.float32) * DATA_SCALE,
            "covariances": cov,
            "rgbs": rgb,
            "opacities": g.opacities().numpy().astype(np.float32)[:, None],
        }


def chunk_slices(n: int, chunk: int = CHUNK_SPLATS) -> list[slice]:
    """The chunks a scene of ``n`` splats is sent in (none for an empty scene)."""
    return [slice(i, min(i + chunk, n)) for i in range(0, n, max(1, chunk))]


def _thumbnail(image: np.ndarray | None) -> np.ndarray | None:
    if image is None:
        return None
    import cv2

    h, w = image.shape[:2]
    f = THUMBNAIL_SIDE / max(h, w)
    return cv2.resize(image, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA) if f < 1 else image


def median_depth(g: Gaussians, cam: Camera) -> float:
    """The median depth of the splats in front of ``cam`` (1 when none is)."""
    with torch.no_grad():
        z = (g.means.double().numpy() @ cam.R.T + cam.t)[:, 2] if len(g) else np.ones(1)
    z = z[z > 0]
    return float(np.median(z)) if len(z) else 1.0


def _quat_wxyz_to_R(q) -> np.ndarray:
    w, x, y, z = (float(v) for v in q)
    n = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _R_to_wxyz(R: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return float(w), float(x), float(y), float(z)


def long_side_size(aspect: float, long_side: int) -> tuple[int, int]:
    """(width, height) of an image of ``aspect`` (width / height) with ``long_side`` pixels
    on its long side."""
    if aspect >= 1:
        return long_side, max(1, round(long_side / aspect))
    return max(1, round(long_side * aspect)), long_side


def camera_from_viser(wxyz, position, fov_y: float, width: int, height: int) -> Camera:
    """viser's camera (OpenCV axes, camera-to-world pose, vertical fov) as our Camera."""
    R_c2w = _quat_wxyz_to_R(wxyz)
    c2w = np.eye(4)
    c2w[:3, :3] = R_c2w
    c2w[:3, 3] = np.asarray(position, dtype=np.float64)
    f = 0.5 * height / np.tan(0.5 * fov_y)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    return Camera(K, np.linalg.inv(c2w), width, height)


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
        """A browser opened the viewer: the scene so far, from view A."""
        client.camera.on_update(lambda cam: self._camera_moved(cam))
        with self.lock:
            if self.arrays is not None:
                self._send(client)
            self._home_client(client)

    def disconnected(self, client) -> None:
        with self.lock:
            self.handles.pop(client.client_id, None)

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
        """Put this client's camera back at view A (the "View A" button)."""
        if client is not None:
            client._glados_homed = False
            self._home_client(client)

    def fly_to(self, name: str, client) -> None:
        """The "View B" / "Anchor" buttons and a click on a frustum."""
        if client is not None and self.rig is not None and name in self.rig.main:
            self.fly(client, self.rig.main[name][0])

    def walk_path(self, t: float, clients=None) -> None:
        """The path slider: the camera ``t`` of the way from view A to view B."""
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
                    color=FRUSTUM_RGB[name], image=_thumbnail(image), wxyz=_R_to_wxyz(cam.cam_to_world[:3, :3]),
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
            server.gui.configure_theme(control_layout="collapsible", control_width="small", show_logo=False,
                                       show_share_button=False)
            viewer = Viewer(server=server, port=server.get_port(), token=secrets.token_urlsafe(24))
            server.on_client_connect(viewer.connected)
            server.on_client_disconnect(viewer.disconnected)
            home = server.gui.add_button("View A", hint="Back to where photo A was taken")
            home.on_click(lambda event: viewer.go_home(event.client))
            to_b = server.gui.add_button("View B", hint="Where photo B was taken")
            to_b.on_click(lambda event: viewer.fly_to("view_b", event.client))
            to_anchor = server.gui.add_button("Anchor", hint="Where the chosen anchor image looks from")
            to_anchor.on_click(lambda event: viewer.fly_to("anchor", event.client))
            shown = server.gui.add_checkbox("Cameras", True, hint="The photos' and anchor's frusta and the path")
            shown.on_update(lambda _: viewer.show_camera_frusta(shown.value))
            path = server.gui.add_slider("Path A → B", 0.0, 1.0, 0.01, 0.0,
                                         hint="Walk the path the evaluation renders, from view A to view B")
            path.on_update(lambda event: viewer.walk_path(path.value, [event.client] if event.client else None))
            play = server.gui.add_button("Play path", hint="Walk from view A to view B")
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
