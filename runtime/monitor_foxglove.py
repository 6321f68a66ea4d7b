"""The monitor's Foxglove side (``hexplore monitor --foxglove HOST:PORT`` / ``--mcap FILE``), through foxglove-sdk.

The telemetry, as Foxglove's own schemas (protobuf on the wire), on its own ``foxglove.Context`` so the websocket
server and the MCAP writer carry exactly these channels:

* ``/map``     foxglove.Grid in ``odom``: RGBA cells (free white, unknown transparent grey, occupied black), the
               grid's pose its lower-left corner, rows from -y to +y as Foxglove reads them;
* ``/pose``    foxglove.PoseInFrame in ``odom``, and ``/tf`` foxglove.FrameTransform odom -> base_link;
* ``/path``    foxglove.SceneUpdate: entity ``path``, a line strip;
* ``/goal``    foxglove.SceneUpdate: entity ``goal``, a sphere and its source as text (deleted when no goal);
* ``/events``  foxglove.Log, one per event (level from its severity, name = its source);
* ``/health``, ``/status``  the JSON messages as they are (JSON channels, for plots and the raw view).

Timestamps are the monitor's receive time (the robot's clock is monotonic, not an epoch), so every channel shares
one time base in Foxglove. foxglove and numpy are imported here, only when the flags ask for them.
"""
from __future__ import annotations

import math
import time

LEVELS = {"debug": "Debug", "info": "Info", "warning": "Warning", "error": "Error", "critical": "Fatal"}


def parse_host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"--foxglove {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8765")
    return host.strip("[]"), int(port)


class FoxgloveBridge:
    def __init__(self, listen: tuple[str, int] | None = None, mcap_path=None) -> None:
        import foxglove
        from foxglove import channels as ch
        self.fg = foxglove
        from foxglove import messages as msg
        self.msg = msg
        self.context = foxglove.Context()
        c = self.context
        self.channels = {
            "map": ch.GridChannel("/map", context=c), "pose": ch.PoseInFrameChannel("/pose", context=c),
            "tf": ch.FrameTransformChannel("/tf", context=c), "path": ch.SceneUpdateChannel("/path", context=c),
            "goal": ch.SceneUpdateChannel("/goal", context=c), "events": ch.LogChannel("/events", context=c),
            "health": foxglove.Channel("/health", message_encoding="json", context=c),
            "status": foxglove.Channel("/status", message_encoding="json", context=c),
        }
        self.mcap = None
        self.server = None
        self._listen_host = listen[0] if listen is not None else ""
        self.logged = {k: 0 for k in self.channels}
        try:
            if mcap_path is not None:
                self.mcap = foxglove.open_mcap(str(mcap_path), allow_overwrite=True, context=c)
            if listen is not None:
                self.server = foxglove.start_server(name="hexplore monitor", host=listen[0], port=listen[1],
                                                    context=c)
        except Exception as exc:
            self.close()
            raise ValueError(" ".join(str(exc).split())) from None

    @property
    def url(self) -> str | None:
        return None if self.server is None else f"ws://{self._host()}:{self.server.port}"

    def _host(self) -> str:
        return self._listen_host if ":" not in self._listen_host else f"[{self._listen_host}]"

    def _stamp(self):
        return self.msg.Timestamp.from_epoch_secs(time.time())

    def _log(self, name: str, message) -> None:
        self.channels[name].log(message)
        self.logged[name] += 1

    # --- Monitor.on_message (zenoh's threads) -------------------------------------------------------------
    def __call__(self, topic: str, message) -> None:
        handler = getattr(self, f"_on_{topic}", None)
        if handler is not None:
            handler(message)

    def _pose3(self, x: float, y: float, yaw: float = 0.0):
        m = self.msg
        return m.Pose(position=m.Vector3(x=x, y=y, z=0.0),
                      orientation=m.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))

    def _on_pose(self, p: dict) -> None:
        m, t = self.msg, self._stamp()
        self._log("pose", m.PoseInFrame(timestamp=t, frame_id=p["frame"], pose=self._pose3(p["x_m"], p["y_m"],
                                                                                           p["yaw_rad"])))
        yaw = p["yaw_rad"]
        self._log("tf", m.FrameTransform(timestamp=t, parent_frame_id=p["frame"], child_frame_id="base_link",
                                         translation=m.Vector3(x=p["x_m"], y=p["y_m"], z=0.0),
                                         rotation=m.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                               w=math.cos(yaw / 2))))

    def _on_map(self, image) -> None:
        import cv2
        import numpy as np
        grey = cv2.imdecode(np.frombuffer(image.png, np.uint8), cv2.IMREAD_GRAYSCALE)
        if grey is None:
            return
        tri = grey[::-1]                         # PNG row 0 is +y; a Grid's first row is at its origin (-y)
        rgba = np.empty(tri.shape + (4,), np.uint8)
        rgba[...] = (128, 128, 128, 60)          # unknown
        rgba[tri >= 250] = (255, 255, 255, 255)  # free
        rgba[tri <= 50] = (0, 0, 0, 255)         # occupied
        meta, m = image.meta, self.msg
        u8 = m.PackedElementFieldNumericType.Uint8
        fields = [m.PackedElementField(name=n, offset=i, type=u8) for i, n in enumerate(("red", "green", "blue",
                                                                                          "alpha"))]
        res = float(meta["resolution"])
        self._log("map", m.Grid(timestamp=self._stamp(), frame_id=meta.get("frame", "odom"),
                                pose=self._pose3(meta["origin_x_m"], meta["origin_y_m"]),
                                column_count=int(tri.shape[1]), cell_size=m.Vector2(x=res, y=res),
                                row_stride=4 * int(tri.shape[1]), cell_stride=4, fields=fields,
                                data=rgba.tobytes()))

    def _on_path(self, p: dict) -> None:
        m = self.msg
        points = [m.Point3(x=x, y=y, z=0.05) for x, y in p["xy_m"]]
        line = m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, thickness=0.05, points=points,
                               color=m.Color(r=0.1, g=0.4, b=1.0, a=1.0), pose=self._pose3(0.0, 0.0))
        entity = m.SceneEntity(timestamp=self._stamp(), frame_id=p["frame"], id="path", lines=[line] if points
                               else [])
        self._log("path", m.SceneUpdate(entities=[entity]))

    def _on_goal(self, g: dict) -> None:
        m = self.msg
        if not g.get("active"):
            self._log("goal", m.SceneUpdate(deletions=[m.SceneEntityDeletion(
                timestamp=self._stamp(), type=m.SceneEntityDeletionType.MatchingId, id="goal")]))
            return
        pose = self._pose3(g["x_m"], g["y_m"])
        entity = m.SceneEntity(
            timestamp=self._stamp(), frame_id=g["frame"], id="goal",
            spheres=[m.SpherePrimitive(pose=pose, size=m.Vector3(x=0.3, y=0.3, z=0.3),
                                       color=m.Color(r=0.9, g=0.1, b=0.1, a=0.9))],
            texts=[m.TextPrimitive(pose=self._pose3(g["x_m"], g["y_m"] + 0.3), billboard=True, font_size=14.0,
                                   scale_invariant=True, color=m.Color(r=0.9, g=0.1, b=0.1, a=1.0),
                                   text=str(g.get("source")))])
        self._log("goal", m.SceneUpdate(entities=[entity]))

    def _on_events(self, batch: dict) -> None:
        m = self.msg
        for e in batch.get("events", []):
            level = getattr(m.LogLevel, LEVELS.get(e.get("severity", ""), "Unknown"))
            self._log("events", m.Log(timestamp=self._stamp(), level=level, name=e.get("source", ""),
                                      message=f"{e.get('kind')}: {e.get('detail')}" if e.get("detail")
                                      else str(e.get("kind")), file="", line=0))

    def _on_health(self, h: dict) -> None:
        self._log("health", h)

    def _on_status(self, s: dict) -> None:
        self._log("status", s)

    def close(self) -> None:
        if self.mcap is not None:
            self.mcap.close()
            self.mcap = None
        if self.server is not None:
            self.server.stop()
            self.server = None
