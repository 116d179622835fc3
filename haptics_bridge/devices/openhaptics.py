"""Real Phantom Omni / Geomagic Touch through the OpenHaptics HD API (ctypes).

Needs ``libHD.so`` from the OpenHaptics SDK for Linux (3D Systems) and the
device driver (Touch Device Driver, configured with ``Touch_Setup``). Nothing
is faked: without the library or the device, construction raises
``DeviceUnavailable`` naming what is missing.

An asynchronous HD scheduler callback (the 1 kHz servo loop, highest
priority) reads ``HD_CURRENT_TRANSFORM`` and ``HD_CURRENT_BUTTONS`` into a
shared snapshot and writes the latest commanded ``HD_CURRENT_FORCE``. The
servo loop zeroes the force on its own when no command arrived for
``force_hold_s``, so a stalled bridge cannot leave the motors pushing.

Units: HD reports millimetres; this backend converts to metres. The HD
transform (column-major 4x4, OpenGL order) carries both the position (same
as ``HD_CURRENT_POSITION``) and the stylus orientation. Button 1 (front) is
the clutch, button 2 (rear) the grip.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import threading
import time
from typing import Any

import numpy as np
import numpy.typing as npt

from .base import Buttons, DeviceError, DeviceReading, DeviceUnavailable, HapticDevice

# hdDefines.h (OpenHaptics 3.x).
HD_SUCCESS = 0x0000
HD_COMM_ERROR = 0x0302
HD_COMM_CONFIG_ERROR = 0x0303
HD_TIMER_ERROR = 0x0304
HD_INVALID_PRIORITY = 0x0500
HD_SCHEDULER_FULL = 0x0501
HD_INVALID_HANDLE = 0xFFFFFFFF
HD_CURRENT_BUTTONS = 0x2000
HD_CURRENT_TRANSFORM = 0x2052
HD_CURRENT_FORCE = 0x2700
HD_FORCE_OUTPUT = 0x4000
HD_DEVICE_BUTTON_1 = 1 << 0
HD_DEVICE_BUTTON_2 = 1 << 1
HD_MAX_SCHEDULER_PRIORITY = 0xFFFF
# hdScheduler.h.
HD_CALLBACK_DONE = 0
HD_CALLBACK_CONTINUE = 1

# Errors after which the servo loop cannot go on (OpenHaptics' hduIsSchedulerError).
_FATAL_ERRORS = {
    HD_COMM_ERROR,
    HD_COMM_CONFIG_ERROR,
    HD_TIMER_ERROR,
    HD_INVALID_PRIORITY,
    HD_SCHEDULER_FULL,
}

LIBHD_HELP = (
    "install the OpenHaptics SDK for Linux (3D Systems) and the Touch device driver, "
    "or pass --hd-library /path/to/libHD.so (or add its directory to LD_LIBRARY_PATH)"
)


class HDErrorInfo(ctypes.Structure):
    """``HDErrorInfo`` from hdDefines.h."""

    _fields_ = [
        ("errorCode", ctypes.c_uint),
        ("internalErrorCode", ctypes.c_int),
        ("hHD", ctypes.c_uint),
    ]


HDSchedulerCallback = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_void_p)


def load_libhd(path: str | None = None) -> ctypes.CDLL:
    """Load ``libHD.so`` and declare the prototypes this backend calls.

    Args:
        path: Explicit library path; default searches the system like the
            dynamic linker (``ctypes.util.find_library("HD")``, then ``libHD.so``).

    Raises:
        DeviceUnavailable: If no library loads or it lacks an HD symbol.
    """
    candidates = [path] if path else [ctypes.util.find_library("HD"), "libHD.so"]
    errors: list[str] = []
    lib: ctypes.CDLL | None = None
    for name in filter(None, candidates):
        try:
            lib = ctypes.CDLL(name)
            break
        except OSError as e:
            errors.append(str(e))
    if lib is None:
        raise DeviceUnavailable(f"libHD.so not found: {LIBHD_HELP} (tried: {'; '.join(errors)})")
    c_uint, c_double_p = ctypes.c_uint, ctypes.POINTER(ctypes.c_double)
    prototypes: dict[str, tuple[Any, list[Any]]] = {
        "hdInitDevice": (c_uint, [ctypes.c_char_p]),
        "hdDisableDevice": (None, [c_uint]),
        "hdBeginFrame": (None, [c_uint]),
        "hdEndFrame": (None, [c_uint]),
        "hdEnable": (None, [c_uint]),
        "hdGetDoublev": (None, [c_uint, c_double_p]),
        "hdGetIntegerv": (None, [c_uint, ctypes.POINTER(ctypes.c_int)]),
        "hdSetDoublev": (None, [c_uint, c_double_p]),
        "hdGetError": (HDErrorInfo, []),
        "hdGetErrorString": (ctypes.c_char_p, [c_uint]),
        "hdStartScheduler": (None, []),
        "hdStopScheduler": (None, []),
        "hdScheduleAsynchronous": (
            ctypes.c_ulong,
            [HDSchedulerCallback, ctypes.c_void_p, ctypes.c_ushort],
        ),
        "hdUnschedule": (None, [ctypes.c_ulong]),
    }
    for symbol, (restype, argtypes) in prototypes.items():
        try:
            fn = getattr(lib, symbol)
        except AttributeError:
            raise DeviceUnavailable(
                f"{lib._name} lacks {symbol}: not an OpenHaptics HD library; {LIBHD_HELP}"
            ) from None
        fn.restype = restype
        fn.argtypes = argtypes
    return lib


def quat_wxyz_from_matrix(R: npt.ArrayLike) -> np.ndarray:
    """Unit quaternion (wxyz, w >= 0) of a rotation matrix."""
    import mujoco  # Here, not at the top: only a real device needs it (0.6 s to import).

    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).reshape(9))
    return -q if q[0] < 0 else q


class OpenHapticsDevice(HapticDevice):
    """Phantom Omni / Geomagic Touch with force output.

    Args:
        device_name: HD device name as configured with Touch_Setup; None
            opens the default device.
        library: Explicit path to ``libHD.so``.
        max_force_N: Force magnitude clamp applied before the motors (the
            Omni's continuous maximum is ~3.3 N).
        force_hold_s: The servo loop renders zero force when the newest
            command is older than this.

    Raises:
        DeviceUnavailable: If the library is missing or the device does not open.
    """

    def __init__(
        self,
        *,
        device_name: str | None = None,
        library: str | None = None,
        max_force_N: float = 3.3,
        force_hold_s: float = 0.1,
    ) -> None:
        self._lib = load_libhd(library)
        self._max_force_N = max_force_N
        self._force_hold_s = force_hold_s
        self._lock = threading.Lock()
        self._transform = (ctypes.c_double * 16)()
        self._buttons_raw = ctypes.c_int(0)
        self._force_buf = (ctypes.c_double * 3)()
        self._snapshot = np.eye(4)
        self._snapshot_buttons = 0
        self._force_cmd = np.zeros(3)
        self._force_cmd_t = -math.inf
        self._servo_error: str | None = None
        self._first_tick = threading.Event()
        self._scheduled = False

        label = device_name or "Default Device"
        self._hhd = self._lib.hdInitDevice(device_name.encode() if device_name else None)
        error = self._pop_error()
        if error is not None or self._hhd == HD_INVALID_HANDLE:
            raise DeviceUnavailable(
                f"OpenHaptics could not open the haptic device {label!r}: {error}. "
                "Check that the Touch/Omni is connected and powered, its driver is "
                "installed and the device is configured with Touch_Setup."
            )
        self._lib.hdEnable(HD_FORCE_OUTPUT)
        # Keep a reference: ctypes callbacks are freed with their Python object.
        self._callback = HDSchedulerCallback(self._servo)
        self._handle = self._lib.hdScheduleAsynchronous(
            self._callback, None, HD_MAX_SCHEDULER_PRIORITY
        )
        self._lib.hdStartScheduler()
        self._scheduled = True
        error = self._pop_error()
        if error is not None or not self._first_tick.wait(timeout=1.0):
            self.close()
            reason = error or "no servo tick within 1 s"
            raise DeviceUnavailable(f"OpenHaptics servo loop did not start on {label!r}: {reason}")

    def _pop_error(self) -> str | None:
        info = self._lib.hdGetError()
        if info.errorCode == HD_SUCCESS:
            return None
        text = self._lib.hdGetErrorString(info.errorCode) or b"unknown error"
        return (
            f"{text.decode(errors='replace')} (HD error 0x{info.errorCode:04x}, "
            f"internal {info.internalErrorCode})"
        )

    def _servo(self, _user_data: int | None) -> int:
        lib = self._lib
        lib.hdBeginFrame(self._hhd)
        lib.hdGetDoublev(HD_CURRENT_TRANSFORM, self._transform)
        lib.hdGetIntegerv(HD_CURRENT_BUTTONS, ctypes.byref(self._buttons_raw))
        with self._lock:
            self._snapshot = np.array(self._transform).reshape(4, 4).T
            self._snapshot_buttons = self._buttons_raw.value
            fresh = time.monotonic() - self._force_cmd_t < self._force_hold_s
            force = self._force_cmd if fresh else np.zeros(3)
        self._force_buf[:] = [float(x) for x in force]
        lib.hdSetDoublev(HD_CURRENT_FORCE, self._force_buf)
        lib.hdEndFrame(self._hhd)
        self._first_tick.set()
        info = lib.hdGetError()
        if info.errorCode in _FATAL_ERRORS:
            self._servo_error = f"HD error 0x{info.errorCode:04x} in the servo loop"
            return HD_CALLBACK_DONE
        return HD_CALLBACK_CONTINUE

    def read(self, t_s: float) -> DeviceReading:
        if self._servo_error is not None:
            raise DeviceError(f"OpenHaptics servo loop stopped: {self._servo_error}")
        with self._lock:
            T = self._snapshot.copy()
            raw = self._snapshot_buttons
        buttons = Buttons(
            clutch=bool(raw & HD_DEVICE_BUTTON_1), grip=bool(raw & HD_DEVICE_BUTTON_2)
        )
        return DeviceReading(T[:3, 3] * 1e-3, quat_wxyz_from_matrix(T[:3, :3]), buttons)

    def render_force(self, f_N: npt.ArrayLike) -> None:
        f = np.asarray(f_N, dtype=float).reshape(3)
        norm = float(np.linalg.norm(f))
        if not math.isfinite(norm):
            f, norm = np.zeros(3), 0.0
        if norm > self._max_force_N:
            f = f * (self._max_force_N / norm)
        with self._lock:
            self._force_cmd = f
            self._force_cmd_t = time.monotonic()

    def stats(self) -> dict[str, Any]:
        return {"servo_error": self._servo_error}

    def close(self) -> None:
        with self._lock:
            self._force_cmd = np.zeros(3)
        if self._scheduled:
            self._lib.hdStopScheduler()
            self._lib.hdUnschedule(self._handle)
            self._scheduled = False
        if self._hhd != HD_INVALID_HANDLE:
            self._lib.hdDisableDevice(self._hhd)
            self._hhd = HD_INVALID_HANDLE
