"""The live view: a Foxglove WebSocket server fed from a run as it happens (``hil run --live``) or from a
replayed log (``hil replay --live``).

What a viewer gets (topics fixed, the run's namespace left out, so one layout serves every run:
``docs/foxglove/hil.json``):

- ``/hil/<channel>`` for every wire channel (``state``, ``command``, ``reference``, ...): the CDR bytes as
  they crossed Zenoh, with the ``ros2msg`` schemas of ``wire.SCHEMAS``; in lockstep the records that reach
  the recorder in signed batches each on its own channel, as the recorder wrote them;
- ``/robot_description`` (``std_msgs/msg/String``): a URDF made from the arm's model (a cylinder per
  link), and ``/tf`` (``foxglove.FrameTransforms``): each link's pose from the state's q, so the 3D panel
  draws the arm moving;
- ``/hil/ee_paths`` (``foxglove.SceneUpdate``): the end effector's reference path and its actual path;
- ``/hil/ee_error`` (JSON): the distance between the two at each answered state, mm;
- ``/hil/torque`` (JSON): each joint's torque in force, its limit and their ratio;
- ``/hil/log`` (``foxglove.Log``): the events and the plant's end.

Off the run's path: the recorder hands the view each message it has written (``Recorder``'s ``tap``:
authentic, a batch already unpacked), so the view neither hears the wire nor checks a MAC again; the
hand-over is an append to a bounded deque (a view that falls behind loses its oldest messages, never the
recorder's), drained by a thread of its own. That thread and the SDK's run at the lowest priority, only
what a derived channel needs is decoded, and the derived channels (``/tf``, ``/hil/torque``,
``/hil/ee_error``) come at most 30 times a second, whatever the control rate: on a small host every
microsecond of the view's is one the run's processes may wait for. Each viewer has a bounded backlog in the
SDK (``BACKLOG``): a slow one loses its own oldest messages, a vanished one nothing but its connection.
"""

from __future__ import annotations

import collections
import math
import os
import struct
import threading
import time

import foxglove
import numpy as np
import pinocchio as pin
from foxglove.channels import FrameTransformsChannel, LogChannel, SceneUpdateChannel
from foxglove.websocket import ServerListener
from foxglove.messages import (
    Color,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from harness.contract import wire
from harness.contract import vocabulary as vocab
from harness.contract.errors import ConfigError, LogError, RunError
from harness.model.dynamics import pin_robot
from harness.model.robots import Robot

DEFAULT_ADDRESS = "127.0.0.1:8765"
PREFIX = "/hil/"
ROBOT_DESCRIPTION = "/robot_description"
TF = "/tf"
EE_PATHS = PREFIX + "ee_paths"
EE_ERROR = PREFIX + "ee_error"
TORQUE = PREFIX + "torque"
LOG = PREFIX + "log"
WORLD = "world"  # the root frame of the URDF and of the paths

QUEUE_SAMPLES = 4096  # what the view may fall behind before its oldest messages go
BACKLOG = 1024  # per viewer, in the SDK: the oldest data message goes when it is full
PATH_POINTS = 2000  # of the actual path shown (about a minute at the pose's 30 Hz); the reference is drawn whole
SCENE_PERIOD_S = 0.1  # the actual path grows by a segment this often (a segment: the points since the last)
# the arm's pose, torques and tracking error at most this often (an arm followed by eye at 30 frames a second):
# at the control rate, their FK and JSON were most of the view's CPU, taken from the run's processes on a
# small host
DERIVED_PERIOD_NS = 33_000_000
RESEND_PERIOD_S = 1.0  # the description and both paths as drawn again, for viewers that joined late
POLL_S = 0.033  # a viewer sees a message at most this late (a frame at 30 Hz); each wake-up is CPU the run may need
LINK_RADIUS_M = 0.02

_FINISHED, _ABORTED = (state.encode() for state in vocab.ENDED)
_BLUE = Color(r=0.2, g=0.5, b=1.0, a=1.0)  # the reference path
_ORANGE = Color(r=1.0, g=0.4, b=0.1, a=1.0)  # the actual path and the end effector
_LEVELS = {"info": LogLevel.Info, "warn": LogLevel.Warning, "error": LogLevel.Error}
_STRING_SCHEMA = foxglove.Schema(name="std_msgs/msg/String", encoding="ros2msg", data=b"string data")


def topic(channel: str) -> str:
    """The live topic of a wire channel."""
    return PREFIX + channel


def topics() -> list[str]:
    """Every topic a live view advertises."""
    return [*(topic(c) for c in wire.CHANNELS), ROBOT_DESCRIPTION, TF, EE_PATHS, EE_ERROR, TORQUE, LOG]


def parse_address(text: str, flag: str = "--live") -> tuple[str, int]:
    """(host, port) of ``HOST:PORT``; the empty text (a bare ``--live``) is DEFAULT_ADDRESS."""
    host, sep, port = (text or DEFAULT_ADDRESS).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"{flag} {text}: not HOST:PORT (e.g. {DEFAULT_ADDRESS})")
    return host, int(port)


def cdr_string(text: str) -> bytes:
    """A ``std_msgs/msg/String`` in XCDR1 little endian (docs/wire.md: a string counts its NUL)."""
    data = text.encode() + b"\x00"
    return b"\x00\x01\x00\x00" + struct.pack("<I", len(data)) + data


def _stamp(ns: int) -> Timestamp:
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _json_schema(properties: dict) -> dict:
    """A JSON schema: the SDK sends such a channel's messages as JSON, which the Plot panel reads."""
    return {"type": "object", "properties": properties}


# ------------------------------------------------------------------ the arm for the 3D panel


class Arm:
    """The arm's links for the 3D panel: a URDF with a cylinder per link and, per q, each link's pose in
    its parent's frame (what robot_state_publisher would put on /tf)."""

    def __init__(self, robot: Robot) -> None:
        self.pr = pin_robot(robot)
        m = self.pr.model
        self.links = [WORLD, *(f"{name}_link" for name in m.names[1:])]
        self.parents = list(m.parents)
        self.ee_frame = robot.ee_frame

    def urdf(self) -> str:
        m = self.pr.model
        ends: dict[int, list[np.ndarray]] = collections.defaultdict(list)  # joint -> where its link reaches
        for i in range(1, m.njoints):
            ends[self.parents[i]].append(m.jointPlacements[i].translation)
        ee = m.frames[self.pr.ee_frame_id]
        ends[ee.parentJoint].append(ee.placement.translation)
        lines = ['<?xml version="1.0"?>', f'<robot name="{self.pr.robot.name}">', f'  <link name="{WORLD}"/>']
        for i in range(1, m.njoints):
            lines.append(f'  <link name="{self.links[i]}">')
            lines.append(_visual(np.zeros(3), None))
            lines += [_visual(np.zeros(3), end) for end in ends[i] if np.linalg.norm(end) > 1e-6]
            lines.append("  </link>")
            place = m.jointPlacements[i]
            axis = {"X": "1 0 0", "Y": "0 1 0"}.get(m.joints[i].shortname()[-1], "0 0 1")
            lines += [f'  <joint name="{m.names[i]}" type="revolute">',
                      f'    <parent link="{self.links[self.parents[i]]}"/><child link="{self.links[i]}"/>',
                      f'    <origin xyz="{_xyz(place.translation)}" rpy="{_xyz(pin.rpy.matrixToRpy(place.rotation))}"/>',
                      f'    <axis xyz="{axis}"/><limit lower="-6.3" upper="6.3" effort="0" velocity="0"/>',
                      "  </joint>"]
        lines.append("</robot>")
        return "\n".join(lines) + "\n"

    def transforms(self, q: np.ndarray, stamp_ns: int) -> tuple[FrameTransforms, np.ndarray]:
        """Each link in its parent's frame at ``q``, and the end effector's position."""
        m, d = self.pr.model, self.pr.data
        pin.forwardKinematics(m, d, q)
        ts = _stamp(stamp_ns)
        out = []
        for i in range(1, m.njoints):
            # one call per link: its rotation and translation as arrays, and a Quaternion of them, cost 3x
            x, y, z, qx, qy, qz, qw = pin.SE3ToXYZQUAT(d.liMi[i]).tolist()
            out.append(FrameTransform(timestamp=ts, parent_frame_id=self.links[self.parents[i]],
                                      child_frame_id=self.links[i], translation=Vector3(x=x, y=y, z=z),
                                      rotation=Quaternion(x=qx, y=qy, z=qz, w=qw)))
        ee = pin.updateFramePlacement(m, d, self.pr.ee_frame_id).translation.copy()
        return FrameTransforms(transforms=out), ee


def _xyz(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def _visual(start: np.ndarray, end: np.ndarray | None) -> str:
    """A sphere at the joint (``end`` None), or a cylinder from ``start`` to ``end`` in the link's frame."""
    if end is None:
        return f'    <visual><geometry><sphere radius="{1.5 * LINK_RADIUS_M:g}"/></geometry></visual>'
    v = end - start
    length = float(np.linalg.norm(v))
    z = v / length
    # a rotation taking the cylinder's z axis onto the link
    x = np.cross([0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    rot = np.column_stack([x, np.cross(z, x), z])
    rpy = pin.rpy.matrixToRpy(rot)
    return (f'    <visual><origin xyz="{_xyz(start + v / 2)}" rpy="{_xyz(rpy)}"/>'
            f'<geometry><cylinder radius="{LINK_RADIUS_M:g}" length="{length:.6g}"/></geometry></visual>')


# ------------------------------------------------------------------ the view


class LiveView:
    """A Foxglove WebSocket server on ``host:port`` showing one run of ``robot``; ``reference_ee`` (T, 3)
    is the end effector's reference path, drawn whole from the start. Messages come from ``feed`` (the
    recorder's tap in a run, the replay loop's in a replay). ``close`` stops the server; idempotent."""

    def __init__(self, robot: Robot, reference_ee: np.ndarray | None, *, host: str = "127.0.0.1", port: int = 8765,
                 name: str = "hil") -> None:
        self.arm = Arm(robot)
        self.tau_max = [float(t) for t in robot.tau_max]
        self.urdf = self.arm.urdf()
        step = max(1, len(reference_ee) // PATH_POINTS) if reference_ee is not None else 1
        self.reference_ee = None if reference_ee is None else np.asarray(reference_ee)[::step]
        # built once: a path's Python objects cost ~1.5 us a point, the SDK's sending of them next to nothing
        self._reference_path = None if self.reference_ee is None else _path("reference", self.reference_ee, _BLUE)
        self.context = foxglove.Context()
        self._viewer = threading.Event()  # a viewer subscribed to the states
        before = _threads()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context,
                                                message_backlog_size=BACKLOG, server_listener=_Listener(self._viewer))
        except Exception as exc:  # the SDK's own error, e.g. the port is taken
            raise RunError(f"--live {host}:{port}: cannot listen: {exc}") from None
        for tid in _threads() - before:  # the SDK's own threads (those they start inherit it)
            _yield_cpu(tid)
        ctx = self.context
        self.wire_channels = {
            c: foxglove.Channel(topic(c), message_encoding="cdr", context=ctx,
                                schema=foxglove.Schema(name=t.SCHEMA, encoding="ros2msg", data=wire.SCHEMAS[t.SCHEMA].encode()))
            for c, t in wire.CHANNEL_TYPES.items()}
        self.description = foxglove.Channel(ROBOT_DESCRIPTION, message_encoding="cdr", schema=_STRING_SCHEMA, context=ctx)
        self.tf = FrameTransformsChannel(TF, context=ctx)
        self.paths = SceneUpdateChannel(EE_PATHS, context=ctx)
        self.error = foxglove.Channel(EE_ERROR, context=ctx, schema=_json_schema(
            {"state_seq": {"type": "integer"}, "error_mm": {"type": "number"}}))
        self.torque = foxglove.Channel(TORQUE, context=ctx, schema=_json_schema(
            {"effort": {"type": "array"}, "limit": {"type": "array"}, "ratio": {"type": "array"}}))
        self.log = LogChannel(LOG, context=ctx)
        self._fed = self._taken = 0
        # appends and pops of a deque are atomic: the feeding thread never waits for the view's
        self._queue: collections.deque = collections.deque(maxlen=QUEUE_SAMPLES)
        self._fresh: list[np.ndarray] = []  # the end effector where the arm was drawn since the last segment
        self._segments: collections.deque[tuple[str, SceneEntity, int]] = collections.deque()  # (id, it, points)
        self._path_points = 0
        self._segment_no = 0
        self._tail: Point3 | None = None  # where the last segment ends: the next begins there
        # state seq -> the end effector drawn there, until the reference answering that state (or a later one) comes
        self._posed: collections.OrderedDict[int, np.ndarray] = collections.OrderedDict()
        self._last_scene = self._last_resend = 0.0
        self._last_derived = -DERIVED_PERIOD_NS
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return self.server.port

    # ------------------------------------------------------------------ sources

    def feed(self, channel: str, payload: bytes, seq: int, log_time_ns: int) -> None:
        """One message to show: never blocks; when the view is ``QUEUE_SAMPLES`` behind, its oldest goes."""
        self._fed += 1
        self._queue.append((channel, payload, seq, log_time_ns))

    @property
    def dropped(self) -> int:
        """Messages fed that the view had no room for."""
        return self._fed - self._taken - len(self._queue)

    def wait_viewer(self, timeout_s: float) -> bool:
        """Wait until a viewer has subscribed to the states (True), or ``timeout_s`` passed."""
        return self._viewer.wait(timeout_s)

    def flush(self, timeout_s: float = 5.0) -> None:
        """Wait until every fed message has been shown (the end of a replay)."""
        deadline = time.monotonic() + timeout_s
        while self._queue and time.monotonic() < deadline:
            time.sleep(POLL_S)
        time.sleep(0.1)  # the last one is being shown; the SDK sends it on its own threads

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(2.0)
        self.server.stop()

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ the view's thread

    def _run(self) -> None:
        _yield_cpu(threading.get_native_id())
        while True:
            busy = self._drain()
            self._redraw()
            if self._stop.is_set():
                self._drain()
                return
            if not busy:
                self._stop.wait(POLL_S)

    def _drain(self) -> bool:
        busy = False
        while True:
            try:
                channel, payload, seq, t = self._queue.popleft()
            except IndexError:
                return busy
            self._taken += 1
            busy = True
            self._show(channel, payload, seq, t)

    def _show(self, channel: str, payload: bytes, seq: int, t: int) -> None:
        ch = self.wire_channels.get(channel)
        if ch is None:
            return
        ch.log(payload, log_time=t)
        # decoded only for a derived channel: a state when the arm is next drawn, a reference while a state drawn
        # awaits its answer, events and statuses (rare); one that does not decode is still relayed as it came
        if channel == wire.STATE:
            if t - self._last_derived >= DERIVED_PERIOD_NS and (msg := _decoded(channel, payload)) is not None:
                self._state(msg, seq, t)
        elif channel == wire.REFERENCE:
            if self._posed and (msg := _decoded(channel, payload)) is not None:
                self._reference(msg, t)
        elif channel == wire.EVENT:
            if (msg := _decoded(channel, payload)) is not None:
                self.log.log(Log(timestamp=_stamp(t), level=_LEVELS.get(msg.severity, LogLevel.Unknown),
                                 message=f"{msg.kind}: {msg.detail}" if msg.detail else msg.kind, name=msg.source),
                             log_time=t)
        # a status the plant ends with names its end; the rest (one per command applied) are not drawn
        elif channel == wire.STATUS and (_FINISHED in payload or _ABORTED in payload):
            msg = _decoded(channel, payload)
            if msg is not None and msg.node == vocab.PLANT and msg.state in vocab.ENDED:
                level = LogLevel.Info if msg.state == vocab.FINISHED else LogLevel.Error
                self.log.log(Log(timestamp=_stamp(t), level=level, message=f"{msg.state}: {msg.detail}",
                                 name=msg.node), log_time=t)

    def _state(self, msg: wire.JointState, seq: int, t: int) -> None:
        self._last_derived = t
        q = np.asarray(msg.position)
        if q.shape != (self.arm.pr.model.nq,) or not np.all(np.isfinite(q)):
            return
        frames, ee = self.arm.transforms(q, t)
        self.tf.log(frames, log_time=t)
        self._fresh.append(ee)
        self._posed[seq] = ee  # the reference answering this state names it by its seq
        if len(self._posed) > 256:
            self._posed.popitem(last=False)
        effort = [float(e) for e in msg.effort]
        self.torque.log({"effort": effort, "limit": self.tau_max,
                         "ratio": [e / m if m else 0.0 for e, m in zip(effort, self.tau_max)]}, log_time=t)

    def _reference(self, msg: wire.Reference, t: int) -> None:
        ee = self._posed.get(msg.state_seq)
        if ee is not None:
            err = math.dist(ee, msg.ee_position) * 1e3  # not numpy's norm: BLAS for three numbers
            self.error.log({"state_seq": msg.state_seq, "error_mm": err}, log_time=t)
        # references come in the order of the states they answer: one drawn before this is answered or never
        while self._posed and next(iter(self._posed)) <= msg.state_seq:
            self._posed.popitem(last=False)

    def _redraw(self) -> None:
        now = time.monotonic()
        if now - self._last_resend >= RESEND_PERIOD_S:  # for viewers that joined late: what was drawn, as it was
            self._last_resend = now
            self.description.log(cdr_string(self.urdf))
            drawn = [e for _id, e, _n in self._segments]
            if self._reference_path is not None:
                drawn.insert(0, self._reference_path)
            if drawn:
                self.paths.log(SceneUpdate(entities=drawn))
        if now - self._last_scene >= SCENE_PERIOD_S and self._fresh:
            self._last_scene = now
            self._grow_path()

    def _grow_path(self) -> None:
        """The actual path: one more segment, from the last one's end through the points since; the oldest go
        once more than PATH_POINTS are shown. Redrawing the whole path each time cost ms of CPU per redraw."""
        pts = ([] if self._tail is None else [self._tail]) + _points(self._fresh)
        self._tail = pts[-1]
        tip = self._fresh[-1]
        self._fresh = []
        self._segment_no += 1
        seg_id = f"actual/{self._segment_no}"
        seg = _line(seg_id, pts, _ORANGE)
        self._segments.append((seg_id, seg, len(pts)))
        self._path_points += len(pts)
        gone, now = [], _stamp(time.time_ns())
        while self._path_points > PATH_POINTS and len(self._segments) > 1:
            old, _e, n = self._segments.popleft()
            self._path_points -= n
            gone.append(SceneEntityDeletion(timestamp=now, type=SceneEntityDeletionType.MatchingId, id=old))
        here = SceneEntity(frame_id=WORLD, id="ee", spheres=[SpherePrimitive(
            pose=Pose(position=Vector3(x=tip[0], y=tip[1], z=tip[2]), orientation=Quaternion(w=1.0)),
            size=Vector3(x=0.02, y=0.02, z=0.02), color=_ORANGE)])
        self.paths.log(SceneUpdate(deletions=gone, entities=[seg, here]))


class _Listener(ServerListener):
    """Tells when a viewer subscribes to the states (``hil replay --live`` waits for one)."""

    def __init__(self, viewer: threading.Event) -> None:
        self.viewer = viewer

    def on_subscribe(self, client, channel) -> None:
        if channel.topic == topic(wire.STATE):
            self.viewer.set()


def view_of_log(path, host: str, port: int) -> LiveView:
    """A live view for replaying the log at ``path``: its arm and reference path as the log records them."""
    from harness.contract.reference import read_reference
    from harness.evaluate.checks import scenario_of
    from harness.log.reader import read_log
    from harness.model.robots import load_robot

    log = read_log(path)
    try:
        scenario = scenario_of(log)
    except ValueError as exc:
        raise LogError(str(exc)) from None
    ref = log.attachments.get("reference.npz")
    return LiveView(load_robot(scenario.robot), read_reference(ref).ee if ref else None, host=host, port=port,
                    name=scenario.name)


def _decoded(channel: str, payload: bytes) -> wire.Message | None:
    try:
        return wire.decode(channel, payload)
    except wire.WireError:
        return None


def _threads() -> set[int]:
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:  # not Linux: no per-thread priorities to set either
        return set()


def _yield_cpu(tid: int) -> None:
    """The lowest priority for one of the view's threads: they serve a person's eyes, and on a small host
    the run's plant and controller processes must not wait for them (Linux: a thread's nice value is its own)."""
    try:
        os.setpriority(os.PRIO_PROCESS, tid, 19)
    except (OSError, AttributeError):
        pass


def _points(pts) -> list[Point3]:
    return [Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in pts]


def _path(name: str, pts: np.ndarray, color: Color) -> SceneEntity:
    return _line(name, _points(pts), color)


def _line(name: str, points: list[Point3], color: Color) -> SceneEntity:
    return SceneEntity(frame_id=WORLD, id=name, lines=[LinePrimitive(
        pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)), thickness=3.0, scale_invariant=True,
        points=points, color=color)])
