"""The server's configuration: one typed, immutable dataclass tree with working defaults.

Load overrides from TOML (tables mirror the tree) and from the command line as
``--set section.field=value`` (the value parsed as TOML, e.g. ``--set ik.solver="quadprog"``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from server.control.rcm_policy import RcmPolicyConfig
from server.control.vessel_task import VesselTaskConfig
from server.ik.ik_config import IkConfig
from server.model.ranges import check_ranges
from server.model.robot_config import RobotConfig
from server.plant.fbg import FbgConfig
from server.plant.patient import PatientMotionConfig
from server.plant.sim import SimConfig
from server.safety import SafetyConfig
from server.sensing import EstimatorConfig
from server.teleop.teleop_config import TeleopConfig


class ConfigError(ValueError):
    """A configuration key or value that does not fit the tree."""


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = 1000.0
    """Control rate; one tick = inputs → goal shaping → IK → simulation → outputs."""
    snapshot_every: int = 10
    """Publish a state snapshot every this many ticks (100 Hz at 1 kHz: telemetry rate)."""
    tare_samples: int = 200
    """FBG readings averaged at rest, before the first tick, to remove the bias."""
    contact_normal_within_m: float = 0.001
    """Give the estimator the registered retina normal when the tip is this close."""
    force_filter_tau_s: float = 0.004
    """Low-pass of the force estimate (see server/control/force_filter.py); 0 disables it."""
    sense_every: int = 2
    """Read the FBG interrogator and estimate the forces every this many ticks (500 Hz at
    1 kHz). The safety monitor still runs every tick, on the newest estimate and on the
    tip's eye margin of that tick; the estimator's windows count these samples (see
    ``estimator`` in ``ServerConfig``)."""
    gc_threshold0: int = 5000
    """Drivers freeze the objects built at start-up out of Python's cyclic GC and collect the
    youngest generation after this many allocations (Python's default, 700, collects every
    tick or two: 10-20 % of the tick in the headless evaluation). 0 keeps the defaults."""
    rt_priority: int = 0
    """SCHED_FIFO priority the real-time driver asks for its thread (0: do not ask). Granted
    to root or with CAP_SYS_NICE / an rtprio limit; refused, the loop runs normally and
    says so in its log and in ``loop.rt_sched`` of the state. 0 by default, so tests and
    scripted runs share a small machine fairly; ``make run`` asks for 10."""
    cpu_latency_us: int = 0
    """With ``rt_priority`` > 0, the driver holds this CPU wake-up latency bound
    (``/dev/cpu_dma_latency``; -1: do not ask): with 0 idle CPUs poll instead of halting,
    so the tick after a sleep does not start on cold caches (on this 2-core VM: deadline
    misses 13.7 % without, 1.5 % with, same run; docs/architecture.md, Scheduling)."""
    io_nice: int = -10
    """With ``rt_priority`` > 0, the server's Zenoh threads (its receive and send paths:
    poses in, forces and state out) run at this nice value, so that a busy machine (a
    browser on it) delays them less. Not SCHED_FIFO: that was tried, and made the stream
    stall (docs/architecture.md, Scheduling). Granted as ``rt_priority`` is."""
    max_backlog_ms: float = 20.0
    """A late loop catches up (ticks back to back) at most this far behind the wall clock;
    a longer stall is dropped and counted (``loop.dropped_ticks``, the real-time factor)."""
    gil_switch_interval_s: float = 2e-4
    """The real-time driver sets Python's thread switch interval (default 5 ms) to this.
    Every MuJoCo call releases the GIL; a UI or Zenoh thread that takes it then holds it
    until it blocks or this interval runs out, while the tick waits."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            positive=("rate_hz", "gil_switch_interval_s"),
            non_negative=("contact_normal_within_m", "force_filter_tau_s", "max_backlog_ms"),
            at_least_one=("snapshot_every", "tare_samples", "sense_every"),
        )
        if not 0 <= self.rt_priority <= 99:
            raise ValueError(f"rt_priority must be 0 (none) to 99, got {self.rt_priority}")
        if self.cpu_latency_us < -1:
            raise ValueError(f"cpu_latency_us must be >= 0 or -1, got {self.cpu_latency_us}")
        if not -20 <= self.io_nice <= 19:
            raise ValueError(f"io_nice must be -20 to 19, got {self.io_nice}")


@dataclass(frozen=True)
class ZenohConfig:
    prefix: str = "sher"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    """A Zenoh JSON5 config (routers, TLS, other hosts); replaces listen/connect."""
    lease_ms: int = 1000
    ui_connect: str | None = None
    """Where the web UI's process connects (default: the first listen endpoint)."""
    secure_dir: str | None = None
    """Secure mode (``--secure DIR``, see ``server/protocol/certs.py``): mutual TLS on every
    endpoint with the certificates in DIR, and the server's access-control list (default
    deny)."""

    def __post_init__(self) -> None:
        check_ranges(self, at_least_one=("lease_ms",))
        if not self.prefix or any(c in self.prefix for c in "*$?#"):
            raise ValueError(f"prefix must be a plain key expression, got {self.prefix!r}")


@dataclass(frozen=True)
class FilesConfig:
    """Where commands may touch the server's file system (nowhere else)."""

    recordings_dir: str = "recordings"
    """``record/start`` creates its file here only (relative to the server's working
    directory unless absolute); a client names a plain file, never a path."""
    path_dirs: tuple[str, ...] = ("paths",)
    """``trajectory/start`` reads ``.json`` path files from these directories only."""


@dataclass(frozen=True)
class UiConfig:
    host: str = "127.0.0.1"
    """Loopback by default: viser's own default binds every interface."""
    port: int = 8080
    rate_hz: float = 40.0
    """Scene updates per second (browsers receive about 30 Hz on this 2-core machine)."""
    plot_window_s: float = 10.0
    nice: int = 5
    """The UI process's niceness: on a busy machine the kernel runs the control loop first."""

    def __post_init__(self) -> None:
        check_ranges(self, positive=("rate_hz", "plot_window_s"))
        if not 0 < self.port < 65536:
            raise ValueError(f"port must be 1 to 65535, got {self.port}")
        if not 0 <= self.nice <= 19:
            raise ValueError(f"nice must be 0 to 19, got {self.nice}")


@dataclass(frozen=True)
class ServerConfig:
    robot: RobotConfig = field(default_factory=RobotConfig)
    ik: IkConfig = field(default_factory=IkConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    fbg: FbgConfig = field(default_factory=FbgConfig)
    estimator: EstimatorConfig = field(
        default_factory=lambda: EstimatorConfig(stuck_window=13, consistency_persistence=3)
    )
    """Windows in the loop's sensing samples (``loop.sense_every``, 2 ms apart): a stuck
    grating is found after 26 ms and an inconsistent model after 6 ms, as with the
    estimator's own defaults (25 and 5 samples) at 1 kHz."""
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    rcm: RcmPolicyConfig = field(default_factory=RcmPolicyConfig)
    """Where the RCM goes and where the loop believes the eye is (server/control/rcm_policy.py)."""
    patient: PatientMotionConfig = field(default_factory=PatientMotionConfig)
    """The patient's scripted eye motion (server/plant/patient.py)."""
    task: VesselTaskConfig = field(default_factory=VesselTaskConfig)
    """The vessel-following task (server/control/vessel_task.py)."""
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    files: FilesConfig = field(default_factory=FilesConfig)
    ui: UiConfig = field(default_factory=UiConfig)

    def __post_init__(self) -> None:
        self.sim.steps_per_tick(1.0 / self.loop.rate_hz)  # The physics keeps the loop's time.


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """``value`` as the field's type: a nested table merges onto the field's defaults; any
    other value goes through ``msgspec.convert`` (strict: no bool for a number, no string
    for a number, tuples of their length, literals of their values)."""
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a table")
        return merge(hint(), value, where)
    try:
        converted = msgspec.convert(value, type=hint, strict=True)
    except msgspec.ValidationError as e:
        raise ConfigError(f"{where}: {e}") from None
    if _has_nan(converted):  # TOML has `nan`; no setting means anything by it.
        raise ConfigError(f"{where}: NaN is not a value")
    return converted


def _has_nan(value: Any) -> bool:
    if isinstance(value, float):
        return math.isnan(value)
    return isinstance(value, tuple | list) and any(map(_has_nan, value))


def merge(base: Any, overrides: dict[str, Any], where: str = "") -> Any:
    """A copy of dataclass ``base`` with ``overrides`` (nested dicts) applied, type-checked."""
    hints = _field_types(type(base))
    changes = {}
    for key, value in overrides.items():
        path = f"{where}.{key}" if where else key
        if key not in hints:
            raise ConfigError(f"unknown configuration key {path!r}")
        current = getattr(base, key)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            changes[key] = merge(current, value, path)
        else:
            changes[key] = _coerce(value, hints[key], path)
    try:
        return dataclasses.replace(base, **changes)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where or 'config'}: {e}") from None


def parse_set(items: list[str]) -> dict[str, Any]:
    """``["ik.solver=\"quadprog\"", "loop.rate_hz=500"]`` → nested overrides."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set expects KEY=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        node = out
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out


SERVED_SECTIONS = (
    "robot",
    "ik",
    "sim",
    "fbg",
    "estimator",
    "safety",
    "teleop",
    "loop",
    "rcm",
    "patient",
    "task",
)
"""What ``<prefix>/info`` carries: everything but the process's own sections (its Zenoh
endpoints and certificates, its file directories, its page), which are no one else's."""


def config_payload(config: ServerConfig) -> bytes:
    """``config``'s served sections as JSON (the ``<prefix>/info`` reply)."""
    return msgspec.json.encode({k: getattr(config, k) for k in SERVED_SECTIONS})


def with_served(config: ServerConfig, payload: bytes) -> ServerConfig:
    """``config`` with the served sections of a ``config_payload`` (the server's own).

    Raises:
        ConfigError: If the payload is not such a JSON object or does not fit the schema.
    """
    try:
        served = msgspec.json.decode(payload)
    except msgspec.DecodeError as e:
        raise ConfigError(f"the server's configuration is not JSON: {e}") from None
    if not isinstance(served, dict) or set(served) != set(SERVED_SECTIONS):
        raise ConfigError("the server's configuration lacks sections or has others")
    return merge(config, served, "server")


def load_config(path: str | Path | None = None, sets: list[str] | None = None) -> ServerConfig:
    """Defaults, then a TOML file, then ``--set`` overrides."""
    config = ServerConfig()
    if path is not None:
        with open(path, "rb") as f:
            config = merge(config, tomllib.load(f))
    if sets:
        config = merge(config, parse_set(sets))
    return config
