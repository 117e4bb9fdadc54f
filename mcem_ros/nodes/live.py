"""Live view of a learning run: a foxglove-sdk WebSocket server in the learner's process.

The learner node calls :class:`LiveView` at every iteration result, finished or dropped episode
and step; nothing here feeds back into learning. Channels (JSON schemas unless noted):

``/stats``                one message per iteration: the fields of mcem_msgs/IterationStats
                          (same names, so a layout's ``/stats.theta[0]`` works on a bag too),
                          plus ``theta_<name>`` / ``sigma_<name>`` per parameter
``<ns>/state``            decimated state of the running episode: ``x`` (as StateVector.x), one
                          field per observation name, ``episode_id``, ``t``
``<ns>/command``          decimated command of the same steps: ``u`` (as CommandVector.u), one
                          field per action name
``/live/episodes``        one message per finished or dropped episode: return, length, aborted
``/live/helicopter``      helicopter task: its pose as a foxglove.SceneUpdate (protobuf), frame
                          ``world`` (x north, y west, z up: NED turned 180 deg about north)
``/live/robba_tilt``      robba task: the state's tilt (the Kalman estimate when the estimator is
                          in the loop) beside the accelerometer-only tilt and the gyro rate

Publishing never waits: steps are decimated to ``step_rate_hz`` per worker (a time check per
step, nothing is built while no client subscribes), and the SDK queues at most ``backlog``
messages per client, dropping the oldest for a client that does not keep up.
"""
from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from mcem_ros.control.assembly import DropKind, Dropped
from mcem_ros.core.params import Field, Table

if TYPE_CHECKING:  # the SDK is imported at run time only with the live view on
    from foxglove import WebSocketServer  # foxglove: type only, the SDK loads with the live view on

#: observation names per task (indices of StateVector.x)
OBS_NAMES: dict[str, tuple[str, ...]] = {
    "mdp2d": ("x1", "x2"),
    "helicopter": ("u", "v", "w", "x_err", "y_err", "z_err", "p", "q", "r", "qx", "qy", "qz"),
    "robba": ("tilt", "tilt_rate", "velocity", "position"),
}
#: action names per task (one feature block per action, in order)
ACTION_NAMES: dict[str, tuple[str, ...]] = {
    "mdp2d": ("u",),
    "helicopter": ("aileron", "elevator", "rudder", "collective"),
    "robba": ("voltage",),
}
#: fields of the state / command messages; a name equal to one of them gets no field of its own
_STATE_FIELDS = {"episode_id", "iteration", "t", "x"}
_COMMAND_FIELDS = {"episode_id", "t", "u"}
STEP_RATE_HZ = 30.0  #: decimated state / command / scene messages per second and worker
BACKLOG = 256  #: messages queued per client before the oldest are dropped
MAX_PORT = 65535

#: live channel topics that exist for every task ("<ns>" = worker namespace, '' for one worker)
COMMON_TOPICS = ("/stats", "<ns>/state", "<ns>/command", "/live/episodes")
TASK_TOPICS = {"helicopter": ("/live/helicopter",), "robba": ("/live/robba_tilt",)}


def parse_address(value: str) -> tuple[str, int]:
    """'PORT' -> ('127.0.0.1', PORT); 'HOST:PORT' -> (HOST, PORT); ValueError naming 'live'."""
    text = str(value).strip()
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host = "127.0.0.1"
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not 0 <= port <= MAX_PORT:
        raise ValueError(f"parameter 'live' = {value!r}: expected PORT or HOST:PORT with PORT in "
                         f"0..{MAX_PORT} (0 = any free port), e.g. 8765 or 0.0.0.0:8765")
    return host, port


def port_as_string(node: Any, name: str = "live") -> None:
    """A bare port given on the command line (``-p live:=8765``) arrives as an integer: take it as
    the string the parameter is."""
    over = node._parameter_overrides.get(name)
    if over is not None and isinstance(over.value, int) and not isinstance(over.value, bool):
        from rclpy.parameter import Parameter  # rclpy: only in a node; the view stays ROS-free
        node._parameter_overrides[name] = Parameter(name, value=str(over.value))


#: the live view's parameter of the node that serves it
PARAMETERS: Table = (
    Field("live", "str", "", "serve the live view (foxglove-sdk WebSocket) on PORT (127.0.0.1) or "
          "HOST:PORT ('' = off)"),
)


def declare_live(node: Any) -> str:
    """The node's `live` parameter: the address to serve the live view on ('' = off)."""
    from mcem_ros.nodes.common import declare_fields  # rclpy: only in a node; the view stays ROS-free
    port_as_string(node)  # -p live:=8765 is an integer
    return str(declare_fields(node, PARAMETERS).live)


def obs_names(task: str, obs_dim: int) -> list[str]:
    """Names of the observations of ``task`` (x<i> where the task has none)."""
    known = OBS_NAMES.get(task, ())
    return [known[i] if i < len(known) else f"x{i}" for i in range(obs_dim)]


def theta_names(task: str, blocks: Sequence[tuple[Sequence[int], bool]], obs_dim: int) -> list[str]:
    """One name per parameter: ``<action>_<observation>`` (``<action>_const`` for the constant).

    Blocks without a task action name are ``<block index>``, e.g. ``0_x1``.
    """
    obs = obs_names(task, obs_dim)
    acts = ACTION_NAMES.get(task, ())
    names: list[str] = []
    for j, (idx, const) in enumerate(blocks):
        a = acts[j] if j < len(acts) and len(blocks) == len(acts) else str(j)
        names += [f"{a}_{obs[i]}" for i in idx] + ([f"{a}_const"] if const else [])
    return names


def _num(v: Any) -> float | None:
    """JSON has no NaN: non-finite floats become null."""
    f = float(v)
    return f if math.isfinite(f) else None


def _nums(a: Any) -> list[float | None]:
    """The values of ``a`` flattened, each as :func:`_num`."""
    return [_num(v) for v in np.asarray(a, dtype=float).ravel()]


def helicopter_pose(x: Sequence[float]) -> tuple[tuple[float, float, float],
                                                 tuple[float, float, float, float]]:
    """Position and attitude (x, y, z, w) in frame ``world`` from the 12 observations.

    The observation holds the position error in the body frame (target = origin) and the
    quaternion's vector part; the NED position is q e q*. ``world`` is NED turned 180 deg about
    north (x north, y west, z up) and the body frame forward-right-down turned alike, so the
    quaternion becomes (qx, -qy, -qz, qw).
    """
    e = np.asarray(x[3:6], dtype=float)
    qv = np.asarray(x[9:12], dtype=float)
    qw = math.sqrt(max(0.0, 1.0 - float(qv @ qv)))
    t = 2.0 * np.cross(qv, e)
    p = e + qw * t + np.cross(qv, t)  # q e q*
    return (float(p[0]), float(-p[1]), float(-p[2])), (float(qv[0]), float(-qv[1]),
                                                       float(-qv[2]), qw)


def _object(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props}


#: plain types only (the app's schema parser knows no unions); a non-finite value is sent as null
_NUM = {"type": "number"}
_INT = {"type": "integer"}
_ARR = {"type": "array", "items": {"type": "number"}}


class LiveView:
    """Channels and the WebSocket server of one learner; ``close()`` stops the server."""

    def __init__(self, address: str, *, task: str, blocks: Sequence[tuple[Sequence[int], bool]],
                 obs_dim: int, workers: Sequence[str] = ("",), step_rate_hz: float = STEP_RATE_HZ,
                 backlog: int = BACKLOG, name: str = "mcem_ros") -> None:
        import foxglove  # only with the live view on

        host, port = parse_address(address)
        self.task = task
        self.obs = obs_names(task, obs_dim)
        self.names = theta_names(task, blocks, obs_dim)
        known = ACTION_NAMES.get(task, ())
        acts = list(known) if len(known) == len(blocks) else [f"u{j}" for j in range(len(blocks))]
        #: (index, name) of the named fields of state and command messages
        self._obs_fields = [(i, n) for i, n in enumerate(self.obs) if n not in _STATE_FIELDS]
        self._act_fields = [(j, n) for j, n in enumerate(acts) if n not in _COMMAND_FIELDS]
        self.period = 1.0 / step_rate_hz if step_rate_hz > 0 else 0.0
        self.ctx = foxglove.Context()
        try:
            server = foxglove.start_server(name=name, host=host, port=port, context=self.ctx,
                                           message_backlog_size=int(backlog))
        except Exception as exc:  # the SDK raises its own error type for a port in use
            raise ValueError(f"parameter 'live' = {address!r}: cannot serve on {host}:{port}: "
                             f"{exc}") from exc
        self.server: WebSocketServer | None = server  #: None once closed
        self.host, self.port = host, int(server.port)

        def channel(topic: str, title: str, props: dict[str, Any]):
            return foxglove.Channel(topic, schema=_object(title, props), message_encoding="json",
                                    context=self.ctx)

        stats = {"run_id": {"type": "string"}, "iteration": _INT, "episodes": _INT,
                 "reused": _INT, "dropped": _INT, "aborted": _INT, "mean_return": _NUM,
                 "mean_discounted_return": _NUM, "mean_native_return": _NUM, "ess": _NUM,
                 "updated": {"type": "boolean"}, "reason": {"type": "string"},
                 "clipped": {"type": "boolean"},  # the update was clipped to theta_bounds
                 "theta_old": _ARR, "theta": _ARR, "sigma": _ARR,  # sigma = sqrt(diag Sigma)
                 "sigma_condition": _NUM}  # cond(Sigma) of the exploration covariance
        for n in self.names:
            stats[f"theta_{n}"] = _NUM
            stats[f"sigma_{n}"] = _NUM
        self.stats = channel("/stats", "mcem_ros.live.IterationStats", stats)
        self.episodes = channel("/live/episodes", "mcem_ros.live.Episode", {
            "worker": {"type": "string"}, "episode_id": _INT, "iteration": _INT,
            "return": _NUM, "native_return": _NUM, "length": _INT, "terminal": {"type": "boolean"},
            "aborted": {"type": "boolean"}, "used": {"type": "boolean"},
            "reason": {"type": "string"}})
        state = dict({"episode_id": _INT, "iteration": _INT, "t": _INT, "x": _ARR},
                     **{n: _NUM for _, n in self._obs_fields})
        command = dict({"episode_id": _INT, "t": _INT, "u": _ARR},
                       **{n: _NUM for _, n in self._act_fields})
        self.state: dict[str, Any] = {}
        self.command: dict[str, Any] = {}
        for ns in workers or [""]:
            pre = ns.rstrip("/") if ns else ""
            self.state[ns] = channel(f"{pre}/state", "mcem_ros.live.State", state)
            self.command[ns] = channel(f"{pre}/command", "mcem_ros.live.Command", command)
        self.scene = None
        self.tilt = None
        if task == "helicopter":
            self.scene = foxglove.channels.SceneUpdateChannel("/live/helicopter", context=self.ctx)
        if task == "robba":
            self.tilt = channel("/live/robba_tilt", "mcem_ros.live.RobbaTilt", {
                "worker": {"type": "string"}, "episode_id": _INT, "t": _INT,
                "tilt": _NUM, "tilt_rate": _NUM, "accel_tilt": _NUM, "gyro_rate": _NUM})
        self._due: dict[str, float] = {}  #: next time a step of the worker is published
        self._imu_due: dict[str, float] = {}
        self._last: dict[str, Any] = {}  #: the newest step of each worker

    # -- what the learner calls ------------------------------------------------------------
    def topics(self) -> list[str]:
        """The topics of every channel this view advertises."""
        out = [self.stats.topic(), self.episodes.topic()]
        out += [c.topic() for c in self.state.values()] + [c.topic() for c in self.command.values()]
        out += [c.topic() for c in (self.scene, self.tilt) if c is not None]
        return out

    def on_iteration(self, res: Any, run_id: str = "") -> None:
        """One finished EM iteration (an IterationResult)."""
        from mcem_ros.interfaces.msgs import result_row  # only with the live view on
        row = result_row(res)
        msg: dict[str, Any] = {k: (_num(v) if isinstance(v, float) else v) for k, v in row.items()
                               if k not in ("theta_old", "theta", "sigma")}
        msg.update(run_id=run_id, aborted=int(getattr(res, "aborted", 0)),
                   mean_native_return=None if getattr(res, "mean_native_return", None) is None
                   else _num(res.mean_native_return),
                   theta_old=row["theta_old"], theta=row["theta"], sigma=row["sigma"])
        for n, th, sg in zip(self.names, row["theta"], row["sigma"]):
            msg[f"theta_{n}"] = th
            msg[f"sigma_{n}"] = sg
        self.stats.log(msg)

    def on_episode(self, worker: str, ep: Any) -> None:
        """A finished episode that was handed to the learner (an Episode)."""
        if not self.episodes.has_sinks():
            return
        native = None if ep.r_native is None else _num(np.sum(ep.r_native))
        self.episodes.log({"worker": worker, "episode_id": int(ep.episode_id),
                           "iteration": int(ep.iteration), "return": _num(np.sum(ep.r)),
                           "native_return": native, "length": int(len(ep.r)),
                           "terminal": bool(ep.terminal), "aborted": bool(ep.aborted),
                           "used": True, "reason": ep.reason})

    def on_dropped(self, d: Dropped) -> None:
        """An episode that ended without being usable (aborted, or data missing)."""
        if not self.episodes.has_sinks():
            return
        last = self._last.get(d.worker)
        length = int(last.t) + 1 if last is not None and last.episode_id == d.episode_id else 0
        self.episodes.log({"worker": d.worker, "episode_id": int(d.episode_id),
                           "iteration": int(last.iteration) if last is not None else 0,
                           "return": None, "native_return": None, "length": length,
                           "terminal": False, "aborted": d.kind is DropKind.ABORTED,
                           "used": False, "reason": d.reason})

    def on_step(self, worker: str, f: Any) -> None:
        """A step of ``worker`` (StepFields: x, u_applied, ...); published at most every period."""
        self._last[worker] = f
        now = time.monotonic()
        if now < self._due.get(worker, 0.0):
            return
        self._due[worker] = now + self.period
        state, command = self.state.get(worker), self.command.get(worker)
        if state is None or command is None:  # both exist for every configured worker
            return
        if state.has_sinks():
            x = _nums(f.x)
            smsg: dict[str, Any] = {"episode_id": int(f.episode_id), "iteration": int(f.iteration),
                                    "t": int(f.t), "x": x}
            smsg.update((n, x[i]) for i, n in self._obs_fields if i < len(x))
            state.log(smsg)
        if command.has_sinks():
            u = _nums(f.u_applied)
            cmsg: dict[str, Any] = {"episode_id": int(f.episode_id), "t": int(f.t), "u": u}
            cmsg.update((n, u[j]) for j, n in self._act_fields if j < len(u))
            command.log(cmsg)
        if self.scene is not None and self.scene.has_sinks():
            self._log_scene(f)

    def on_imu(self, worker: str, data: bytes) -> None:
        """A serialized sensor_msgs/Imu of ``worker`` (robba): decoded only when it is published."""
        if self.tilt is None:
            return
        now = time.monotonic()
        if now < self._imu_due.get(worker, 0.0) or not self.tilt.has_sinks():
            return
        self._imu_due[worker] = now + self.period
        from rclpy.serialization import deserialize_message  # rclpy: only in a node; the view stays ROS-free
        from sensor_msgs.msg import Imu  # rclpy: only in a node; the view stays ROS-free

        from mcem_ros.models.estimation import DEG, accel_tilt_deg  # only with the live view on
        m = deserialize_message(data, Imu)
        a = m.linear_acceleration
        last = self._last.get(worker)
        x = last.x if last is not None else [math.nan, math.nan]
        self.tilt.log({"worker": worker, "episode_id": int(last.episode_id) if last else 0,
                       "t": int(last.t) if last else 0, "tilt": _num(x[0]), "tilt_rate": _num(x[1]),
                       "accel_tilt": _num(accel_tilt_deg((a.x, a.y, a.z))),
                       "gyro_rate": _num(m.angular_velocity.y * DEG)})

    @classmethod
    def serve(cls, node: Any, address: str, *, task: str, blocks: Sequence[tuple[Sequence[int], bool]],
              obs_dim: int, workers: Sequence[str]) -> LiveView:
        """The live view of a learner node, serving on ``address``, its extra subscriptions
        attached (ParameterError for a bad address)."""
        from mcem_ros.nodes.common import ParameterError  # rclpy: only in a node; the view stays ROS-free
        try:
            view = cls(address, task=task, blocks=blocks, obs_dim=obs_dim, workers=workers)
        except ValueError as exc:
            raise ParameterError(f"{node.get_name()}: {exc}") from exc
        view.attach(node, workers)
        node.get_logger().info(f"live view on ws://{view.host}:{view.port}")
        return view

    def attach(self, node: Any, workers: Sequence[str]) -> None:
        """Extra subscriptions of the learner node that only the live view needs (robba: imu)."""
        if self.tilt is None:
            return
        from rclpy.qos import qos_profile_sensor_data  # rclpy: only in a node; the view stays ROS-free
        from sensor_msgs.msg import Imu  # rclpy: only in a node; the view stays ROS-free
        for ns in workers or [""]:
            pre = f"{ns.rstrip('/')}/" if ns else ""
            node.create_subscription(Imu, pre + "imu", lambda d, n=ns: self.on_imu(n, d),
                                     qos_profile_sensor_data, raw=True)

    def close(self) -> None:
        """Stop the server (idempotent)."""
        server, self.server = getattr(self, "server", None), None
        if server is not None:
            server.stop()

    # -- helpers ---------------------------------------------------------------------------
    def _log_scene(self, f: Any) -> None:
        """The helicopter body and the hover target as a SceneUpdate (helicopter task only)."""
        assert self.scene is not None, "only the helicopter view has a scene channel"
        from foxglove.messages import (  # foxglove: only with the live view on
            ArrowPrimitive,
            Color,
            CubePrimitive,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            SpherePrimitive,
            Vector3,
        )
        (px, py, pz), (qx, qy, qz, qw) = helicopter_pose(f.x)
        pose = Pose(position=Vector3(x=px, y=py, z=pz),
                    orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))
        body = SceneEntity(
            frame_id="world", id="helicopter",
            cubes=[CubePrimitive(pose=pose, size=Vector3(x=1.2, y=0.4, z=0.3),
                                 color=Color(r=0.2, g=0.5, b=0.9, a=1.0))],
            arrows=[ArrowPrimitive(pose=pose, shaft_length=1.0, shaft_diameter=0.08,
                                   head_length=0.3, head_diameter=0.2,
                                   color=Color(r=0.9, g=0.3, b=0.2, a=1.0))])
        target = SceneEntity(
            frame_id="world", id="target",
            spheres=[SpherePrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0),
                                               orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                                     size=Vector3(x=0.3, y=0.3, z=0.3),
                                     color=Color(r=0.2, g=0.8, b=0.3, a=0.8))])
        self.scene.log(SceneUpdate(entities=[body, target]))

