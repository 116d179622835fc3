"""The page's link to the server: a Zenoh client like any other.

It reads ``<prefix>/state`` (the newest message wins), turns it into a ``UiView`` (numpy
arrays in the SI units the scene code uses, the robot's body poses computed here from q
with the same MuJoCo model), and sends commands as queries on ``<prefix>/cmd/<name>``. The
server needs nothing else from the page, so a page served from another host works the same.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import zenoh

from server.app.command_service import Reply, Ticket
from server.config import ServerConfig, with_served
from server.model.eye import EyeGeometry, register_eye
from server.model.mjcf import EYE_JOINTS, joint_map, load_model
from server.protocol import Keys, State, decode_state
from server.protocol.query import CommandQuery
from server.protocol.session import session_config
from server.protocol.state import Alarm
from server.safety import SafetyState

log = logging.getLogger(__name__)

COMMAND_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class UiEvent:
    """A safety transition as the page shows it (``seq`` identifies it across messages)."""

    seq: int
    t: float
    from_state: SafetyState
    to_state: SafetyState
    cause: str


@dataclass(frozen=True)
class UiSafety:
    state: SafetyState
    alarms: tuple[Alarm, ...]
    warnings: tuple[Alarm, ...]
    latched: tuple[Alarm, ...]
    events: tuple[UiEvent, ...]


def _a(v: tuple[float | None, ...], scale: float = 1.0) -> np.ndarray:
    return np.array([math.nan if x is None else x * scale for x in v])


@dataclass(frozen=True)
class UiView:
    """One state message in the scene code's terms (eye frame and world frame in m, forces
    in N as vectors and mN as magnitudes)."""

    state: State
    received_s: float
    """``time.monotonic()`` when it arrived."""
    safety: UiSafety
    q: np.ndarray
    tip_p_eye: np.ndarray
    tip_dir: np.ndarray
    goal_p_eye: np.ndarray
    goal_dir: np.ndarray
    requested_p_eye: np.ndarray
    requested_dir: np.ndarray
    f_world_tip: np.ndarray
    f_world_sclera: np.ndarray
    p_world_sclera: np.ndarray | None
    body_xpos: np.ndarray
    body_xquat: np.ndarray
    eye_R: np.ndarray
    """The globe's true rotation from its registered pose (world)."""
    eye_R_est: np.ndarray
    """The rotation the server believes (its eye frame's pose): eye-frame points and
    directions turn by it into the scene, whose axes are the registered eye frame's."""
    eye_center_scene: np.ndarray
    """The globe's centre in the registered eye frame, m (the scene's pivot for the eye)."""

    def scene_p(self, p_eye: np.ndarray) -> np.ndarray:
        """An eye-frame point (m) in the registered eye frame the scene draws in."""
        c = self.eye_center_scene
        return c + self.eye_R_est @ (p_eye - c)

    def scene_dir(self, d_eye: np.ndarray) -> np.ndarray:
        return self.eye_R_est @ d_eye

    def eye_p(self, p_scene: np.ndarray) -> np.ndarray:
        """``scene_p`` inverted: a registered-frame point (a gizmo's) in the eye frame."""
        c = self.eye_center_scene
        return c + (p_scene - c) @ self.eye_R_est

    def eye_dir(self, d_scene: np.ndarray) -> np.ndarray:
        return d_scene @ self.eye_R_est

    def __getattr__(self, name: str):  # t, mode, rcm_err_mm, ...: the message's own fields.
        return getattr(self.state, name)

    @property
    def modifications(self) -> tuple[str, ...]:
        return self.state.goal.modifications

    @property
    def tip_force_mN(self) -> float:
        f = self.state.forces.tip_mN
        return math.nan if f is None else f

    @property
    def sclera_force_mN(self) -> float:
        f = self.state.forces.sclera_mN
        return math.nan if f is None else f


class _Kinematics:
    """Body poses from q with the server's own model (qpos = C·q)."""

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.data = mujoco.MjData(model)
        self.C = joint_map(model).C
        adr = int(model.jnt_qposadr[model.joint(EYE_JOINTS[0]).id])
        self._eye = slice(adr, adr + 3)

    def bodies(self, q: np.ndarray, eye_R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.data.qpos[:] = self.C @ q
        self.data.qpos[self._eye] = gimbal_angles(eye_R)
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.xpos.copy(), self.data.xquat.copy()


def gimbal_angles(R: np.ndarray) -> np.ndarray:
    """The globe's hinge angles for a rotation ``R = Rx(a) Ry(b) Rz(c)`` (|b| < 90°)."""
    return np.array(
        [
            math.atan2(-R[1, 2], R[2, 2]),
            math.asin(max(-1.0, min(1.0, R[0, 2]))),
            math.atan2(-R[0, 1], R[0, 0]),
        ]
    )


def _matrix(quat: tuple[float, float, float, float]) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, dtype=float))
    return R.reshape(3, 3)


def view_of(
    state: State, kin: _Kinematics, received_s: float, eye_center_scene: np.ndarray
) -> UiView:
    s = state.safety
    q = np.array(state.q)
    eye_R = _matrix(state.eye.quat)
    xpos, xquat = kin.bodies(q, eye_R)
    f = state.forces
    return UiView(
        state=state,
        received_s=received_s,
        safety=UiSafety(
            state=SafetyState[s.state],
            alarms=s.alarms,
            warnings=s.warnings,
            latched=s.latched,
            events=tuple(
                UiEvent(e.seq, e.t, SafetyState[e.from_state], SafetyState[e.to_state], e.cause)
                for e in s.events
            ),
        ),
        q=q,
        tip_p_eye=_a(state.tip.p_eye_mm, 1e-3),
        tip_dir=_a(state.tip.dir),
        goal_p_eye=_a(state.goal.p_eye_mm, 1e-3),
        goal_dir=_a(state.goal.dir),
        requested_p_eye=_a(state.goal.requested_p_eye_mm, 1e-3),
        requested_dir=_a(state.goal.requested_dir),
        f_world_tip=_a(f.f_world_tip_mN, 1e-3),
        f_world_sclera=_a(f.f_world_sclera_mN, 1e-3),
        p_world_sclera=None if f.p_world_sclera_mm is None else _a(f.p_world_sclera_mm, 1e-3),
        body_xpos=xpos,
        body_xquat=xquat,
        eye_R=eye_R,
        eye_R_est=_matrix(state.eye.est_quat),
        eye_center_scene=eye_center_scene,
    )


class _Sim:
    def __init__(self, model: mujoco.MjModel):
        self.model = model


class ZenohTicket(Ticket):
    """A command's reply, read from its query when asked for (the query is sent again, with
    the same request id, if it ends with no reply at all: ``server/protocol/query.py``)."""

    def __init__(self, query: CommandQuery):
        super().__init__()
        self._query = query
        self._lock = threading.Lock()

    def result(self, timeout: float | None = COMMAND_TIMEOUT_S) -> Reply:
        with self._lock:
            if not self.done():
                self.set(self._read(timeout))
        return super().result(0)

    def _read(self, timeout: float | None) -> Reply:
        deadline = time.monotonic() + (COMMAND_TIMEOUT_S if timeout is None else timeout)
        while time.monotonic() < deadline:
            reply = self._query.poll()
            if reply is None:
                if self._query.expired:
                    break
                time.sleep(0.002)
                continue
            if reply.ok is None:
                return {"ok": False, "error": f"server error: {reply.err}"}
            try:
                answer = json.loads(reply.ok.payload.to_bytes())
            except ValueError as e:
                return {"ok": False, "error": f"bad reply from the server: {e}"}
            return answer if isinstance(answer, dict) else {"ok": False, "error": "bad reply"}
        return {"ok": False, "error": "the server did not answer (is it running?)"}


class _Commands:
    def __init__(self, session: zenoh.Session, keys: Keys):
        self._session = session
        self._keys = keys

    def call(self, name: str, args: dict | None = None) -> Ticket:
        payload = json.dumps(args or {}).encode()
        try:
            query = CommandQuery(self._session, self._keys.cmd(name), payload, COMMAND_TIMEOUT_S)
        except zenoh.ZError as e:
            return Ticket({"ok": False, "error": f"the server is not reachable: {e}"})
        return ZenohTicket(query)


class ServerLink:
    """What the page reads and sends, over its own Zenoh session.

    The limits, levels, eye and robot the page draws are the server's own: its
    ``<prefix>/info`` (``server.config.config_payload``) replaces those sections of
    ``config`` before anything is built. A server that does not answer within ``wait_s``
    (none yet, or one without it) leaves ``config`` as given, and the log says so.

    Args:
        config: This process's configuration (its own Zenoh and page sections).
        connect: The server's Zenoh endpoint.
        prefix: Key prefix.
        wait_s: How long to wait for the server's configuration.

    Raises:
        ConfigError: If the server's configuration does not fit this version's schema.
    """

    def __init__(
        self, config: ServerConfig, connect: str, prefix: str = "sher", *, wait_s: float = 10.0
    ):
        self.keys = Keys(prefix)
        # A loopback listener of its own: gossip lets other clients (tests) reach its
        # queryable. In secure mode mutual TLS as an operator and no listener (the server's
        # ACL is the door).
        secure = config.zenoh.secure_dir or None
        listen = () if secure else ("tcp/127.0.0.1:0",)
        zc = session_config("operator", connect=[connect], listen=listen, secure_dir=secure)
        self._session = zenoh.open(zc)
        try:
            self.config = self._servers_config(config, wait_s)
        except BaseException:
            self._session.close()
            raise
        config = self.config
        self.eye: EyeGeometry = register_eye(config.robot)
        model = load_model(config.robot)
        self.sim = _Sim(model)
        self._kin = _Kinematics(model)
        self._states = self._session.declare_subscriber(
            self.keys.state, zenoh.handlers.RingChannel(4)
        )
        self.commands = _Commands(self._session, self.keys)
        self._view: UiView | None = None
        self._info: Any = None
        self.rejected = 0

    def _servers_config(self, config: ServerConfig, wait_s: float) -> ServerConfig:
        deadline = time.monotonic() + wait_s
        while True:
            for reply in self._session.get(self.keys.info, timeout=1.0):
                if reply.ok is not None:
                    log.info("limits and levels from the server (%s)", self.keys.info)
                    return with_served(config, reply.ok.payload.to_bytes())
            if time.monotonic() >= deadline:
                log.warning(
                    "no answer on %s in %.0f s: the page uses its own configuration",
                    self.keys.info,
                    wait_s,
                )
                return config
            time.sleep(0.2)

    def poll(self) -> UiView | None:
        """The newest state (decoded once), or the last one if nothing new came."""
        newest = None
        while (sample := self._states.try_recv()) is not None:
            newest = sample
        if newest is not None:
            try:
                state = decode_state(newest.payload.to_bytes())
                self._view = view_of(state, self._kin, time.monotonic(), self.eye.center_eye)
            except Exception as e:  # StateError, or one the decoder let through: refused.
                self.rejected += 1
                if self.rejected == 1 or self.rejected % 1000 == 0:
                    log.warning("state refused (%d so far): %s", self.rejected, e)
        return self._view

    def wait_first(self, timeout_s: float) -> UiView | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            view = self.poll()
            if view is not None:
                return view
            time.sleep(0.02)
        return None

    @property
    def snapshot(self) -> UiView:
        view = self._view
        assert view is not None, "no state received yet (wait_first first)"
        return view

    def serve_info(self, port: int, info: Callable[[], dict[str, Any]]) -> None:
        """Answer ``<prefix>/ui/<port>/info`` with ``info()`` (operator, viewers, frame rate)."""

        def reply(query: zenoh.Query) -> None:
            try:
                query.reply(query.key_expr, json.dumps(info()).encode())
            except Exception:
                log.exception("ui info query failed")

        self._info = self._session.declare_queryable(f"{self.keys.prefix}/ui/{port}/info", reply)

    def close(self) -> None:
        try:
            if self._info is not None:
                self._info.undeclare()
            self._states.undeclare()
            self._session.close()
        except zenoh.ZError as e:
            log.debug("closing the page's Zenoh session: %s", e)
