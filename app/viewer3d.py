"""The 3D latent view: a Viser server on its own port, embedded in the Gradio page as an iframe.

Each Gradio session gets a token; its iframe connects Viser's websocket at ``/t/<token>`` (Viser's
``?websocket=`` URL parameter), and :meth:`LatentViewer.show` draws that session's
:class:`~app.analysis_api.LatentStudy` for the clients of that token only, so visitors never see each other's
scenes. A client opened without a token (Viser's page directly) is shown none of them, only where to open it.

Per client: ``gui_time`` (time slider: a marker per method and its shift from the reference), ``gui_color``
(colour by time, reward or background), ``gui_reference`` (show the 'none' background points). Scene updates
are batched in ``with client.atomic():``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.analysis_api import LatentStudy

COLOR_MODES = ("time", "reward", "background")
SPACING = 2.6  # distance between the methods' clouds (each normalised to radius ~1)
MAX_SCENES = 256  # sessions whose latest scene is kept
MOVED_RGB = np.array([245, 130, 30], np.uint8)
REFERENCE_RGB = np.array([150, 150, 160], np.uint8)


def colormap(x: np.ndarray) -> np.ndarray:
    """Values in [0, 1] -> uint8 RGB (matplotlib's viridis)."""
    import matplotlib

    return (matplotlib.colormaps["viridis"](np.clip(x, 0.0, 1.0))[..., :3] * 255).astype(np.uint8)


def point_colors(study: LatentStudy, mode: str) -> np.ndarray:
    """(T, 3) uint8 colours of the moved points for a colour mode."""
    t = study.steps
    if mode == "time":
        return colormap(np.linspace(0.0, 1.0, t))
    if mode == "reward":
        r = study.reward
        span = float(r.max() - r.min())
        return colormap((r - r.min()) / span if span > 0 else np.zeros(t))
    return np.tile(MOVED_RGB, (t, 1))


def layout(study: LatentStudy) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per method: reference (T, 3) and moved (T, 3) scaled into the unit ball (together), and its offset."""
    out = []
    for i, m in enumerate(study.methods):
        radius = float(np.linalg.norm(np.concatenate([m.reference, m.moved]), axis=-1).max()) or 1.0
        offset = np.array([(i - (len(study.methods) - 1) / 2) * SPACING, 0.0, 0.0])
        out.append((m.reference / radius, m.moved / radius, offset))
    return out


@dataclass
class _Client:
    token: str
    handle: Any
    gui: dict[str, Any] = field(default_factory=dict)


class LatentViewer:
    """One Viser server for all visitors; scenes kept per session token."""

    def __init__(self, host: str = "127.0.0.1", port: int = 7861):
        import viser

        self.server = viser.ViserServer(host=host, port=port, label="TPC latent space", verbose=False)
        self.port = self.server.get_port()
        # Three unit clouds in a row fill a wide iframe (75 degree vertical field of view, aspect >= 1.3).
        self.server.initial_camera.position = (0.0, -3.6, 1.4)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.0)
        self.server.scene.set_up_direction("+z")
        self._lock = threading.RLock()
        self._scenes: dict[str, tuple[LatentStudy, str]] = {}
        self._clients: dict[int, _Client] = {}
        self.draws: dict[str, int] = {}  # token -> scenes drawn for its clients (read by tests)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    def url(self, token: str, hostname: str = "127.0.0.1") -> str:
        """The iframe address for a session: Viser's page with the websocket on ``/t/<token>``."""
        return f"http://{hostname}:{self.port}/?websocket=ws://{hostname}:{self.port}/t/{token}"

    def stop(self) -> None:
        self.server.stop()

    def clients(self, token: str) -> int:
        with self._lock:
            return sum(c.token == token for c in self._clients.values())

    # ------------------------------------------------------------------------------ publishing
    def show(self, token: str, study: LatentStudy, color: str = "time") -> None:
        """Draw ``study`` for every client of ``token``."""
        color = color if color in COLOR_MODES else "time"
        with self._lock:
            self._scenes.pop(token, None)
            self._scenes[token] = (study, color)  # newest last
            while len(self._scenes) > MAX_SCENES:
                oldest = next(iter(self._scenes))
                self._scenes.pop(oldest)
                self.draws.pop(oldest, None)
            targets = [c for c in self._clients.values() if token and c.token == token]
        for client in targets:
            self._draw(client)

    def _scene_for(self, client: _Client) -> tuple[LatentStudy, str] | None:
        with self._lock:
            return self._scenes.get(client.token) if client.token else None

    # ------------------------------------------------------------------------------ clients
    def _token_of(self, handle: Any) -> str:
        """The token in the websocket path (``/t/<token>``); '' when opened without one.

        Reads the websocket request of Viser's connection (private in viser 1.1.1, pinned); any other shape
        of that internal makes the client tokenless (it is shown no scene).
        """
        try:
            path = self.server._websock_server._live_connections[handle.client_id].request.path
        except (AttributeError, KeyError):
            return ""
        parts = [p for p in path.split("?")[0].split("/") if p]
        return parts[1] if len(parts) == 2 and parts[0] == "t" else ""

    def _on_connect(self, handle: Any) -> None:
        client = _Client(self._token_of(handle), handle)
        gui = handle.gui
        client.gui["gui_info"] = gui.add_markdown(
            "**Latent PCA** — run the *Latents* tab of the study app." if client.token else
            "**Latent PCA** — open this view from the *Latents* tab of the study app: each visitor sees only "
            "their own scenes there.")
        client.gui["gui_color"] = gui.add_dropdown("Colour by", COLOR_MODES, initial_value="time")
        client.gui["gui_reference"] = gui.add_checkbox("Show 'none' background", True)
        client.gui["gui_time"] = gui.add_slider("Time step", 0, 1, 1, 0)
        client.gui["gui_color"].on_update(lambda _: self._draw(client, keep_color=True))
        client.gui["gui_reference"].on_update(lambda _: self._draw(client, keep_color=True))
        client.gui["gui_time"].on_update(lambda _: self._mark_time(client))
        with self._lock:
            self._clients[handle.client_id] = client
        self._draw(client)

    def _on_disconnect(self, handle: Any) -> None:
        with self._lock:
            self._clients.pop(handle.client_id, None)

    # ------------------------------------------------------------------------------ drawing
    def _draw(self, client: _Client, keep_color: bool = False) -> None:
        scene_item = self._scene_for(client)
        if scene_item is None:
            return
        study, color = scene_item
        gui, scene = client.gui, client.handle.scene
        if keep_color:
            color = gui["gui_color"].value
        parts = layout(study)
        colors = point_colors(study, color)
        show_ref = bool(gui["gui_reference"].value) and study.background != "none"
        with client.handle.atomic():
            scene.reset()
            for i, (m, (ref, moved, offset)) in enumerate(zip(study.methods, parts, strict=True)):
                root = f"/method{i}"
                scene.add_point_cloud(f"{root}/moved", moved.astype(np.float32), colors, point_size=0.045,
                                      point_shape="circle", position=offset)
                segs = np.stack([moved[:-1], moved[1:]], 1).astype(np.float32)  # (T-1, 2, 3)
                seg_colors = np.stack([colors[:-1], colors[1:]], 1)
                if len(segs):
                    scene.add_line_segments(f"{root}/trajectory", segs, seg_colors, thickness=0.012,
                                            position=offset)
                if show_ref:
                    scene.add_point_cloud(f"{root}/reference", ref.astype(np.float32),
                                          np.tile(REFERENCE_RGB, (len(ref), 1)), point_size=0.03,
                                          point_shape="circle", position=offset)
                scene.add_label(f"{root}/label", f"{m.method} · shift {m.sensitivity:.2f}",
                                position=offset + np.array([0.0, 0.0, 1.2]), anchor="bottom-center")
            gui["gui_color"].value = color
            gui["gui_time"].max = max(study.steps - 1, 1)
            gui["gui_time"].value = min(int(gui["gui_time"].value), study.steps - 1)
            names = ", ".join(f"{m.method} {m.sensitivity:.2f}" for m in study.methods)
            gui["gui_info"].content = (f"**Latent PCA**, background `{study.background}` vs `none` (grey). "
                                       f"Shift ratio (0 = ignores the background): {names}.")
            self._place_markers(client, study, parts)
        with self._lock:
            if client.token in self._scenes:  # not for a session whose scene was evicted meanwhile
                self.draws[client.token] = self.draws.get(client.token, 0) + 1

    def _place_markers(self, client: _Client, study: LatentStudy, parts: list) -> None:
        t = min(int(client.gui["gui_time"].value), study.steps - 1)
        scene = client.handle.scene
        for i, (ref, moved, offset) in enumerate(parts):
            scene.add_icosphere(f"/method{i}/now", radius=0.07, color=(220, 30, 60), position=offset + moved[t])
            if study.background != "none":
                seg = np.stack([ref[t], moved[t]])[None].astype(np.float32)
                scene.add_line_segments(f"/method{i}/shift", seg, (220, 30, 60), thickness=0.02, position=offset)

    def _mark_time(self, client: _Client) -> None:
        scene_item = self._scene_for(client)
        if scene_item is not None:
            with client.handle.atomic():
                self._place_markers(client, scene_item[0], layout(scene_item[0]))
