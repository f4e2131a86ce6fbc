"""What each robot's onboard controller is given, read from the exported files.

Two sources, each turning the files of a plan directory into the per-instant setpoints
(:data:`~cableplan.sim.firmware.SETPOINT_SIZE` per robot) that the firmware's controller sees:

* :class:`FullStateStream` (``--setpoints fullstate``): ``robots/NAME.csv`` streamed with
  ``cmdFullState`` at ``rate`` Hz (default 100), each packet received ``latency`` s after it is
  sent and held (zero-order hold) until the next.  The packet is the firmware's
  ``fullStatePacket_s`` (``crtp_commander_generic.c``, ``fullStateDecoder``): position in mm,
  velocity in mm/s, acceleration in mm/s^2 and the body rates ``wx, wy, wz`` in mrad/s as
  int16 (the host truncates toward zero, as ``int16_t(v * 1000)`` does), the orientation as a
  compressed quaternion (``quatcompress.h``: smallest three, 9 bits each; a yaw-only
  quaternion, of which the controllers use the yaw), and no jerk (the decoder sets it to 0).
  The decoder stores the rates as ``attitudeRate`` in deg/s: Mellinger feeds all three
  forward, Lee only the yaw rate.  ``accel='cmd'`` streams ``ax_cmd, ay_cmd, az_cmd`` (the
  cable's planned pull folded in), ``accel='kinematic'`` the true ``ax, ay, az``.
* :class:`PolyCommander` (``--setpoints poly``): ``robots/NAME.poly.csv`` evaluated on board as
  the high-level commander does (``crtp_commander_high_level.c``, ``planner.c``, ``pptraj.c``):
  at 100 Hz (``RATE_HL_COMMANDER``), in float32, walking the pieces from the start and
  subtracting each piece's duration, Horner evaluation of the polynomial and its derivatives,
  body rates from the jerk (``poly4d_eval``; ``attitudeRate`` = their degrees), after the last
  piece its end position at rest.
  The trajectory starts ``latency`` s after t = 0 (the broadcast ``startTrajectory`` packet).

Both are held between their updates for the 500 Hz controller.  Before its first packet (or the
start) a robot holds the first setpoint (it hovers at the plan's start).
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from ..errors import ProblemError
from .firmware import FIRMWARE_GRAVITY, SETPOINT_SIZE

__all__ = ["FullStateStream", "PolyCommander", "read_robot_csv", "read_poly_csv",
           "int16_milli", "rates_through_packet", "quat_compress", "quat_decompress",
           "poly_eval_float32", "setpoint_source", "MODES"]

MODES = ("plan", "fullstate", "poly")
HL_RATE_HZ = 100.0
_F32 = np.float32


# -- readers -------------------------------------------------------------------------------
def read_robot_csv(path) -> dict:
    """{column: (N,) float64} of a ``robots/NAME.csv`` file (header row, then numbers)."""
    path = Path(path)
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise ProblemError(str(path), "a readable robots/NAME.csv", exc.strerror) from None
    if len(rows) < 2:
        raise ProblemError(str(path), "a header row and at least one sample")
    head = [h.strip() for h in rows[0]]
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:] if r], float)
    except ValueError:
        raise ProblemError(str(path), "numbers in every row after the header") from None
    if data.ndim != 2 or data.shape[1] != len(head):
        raise ProblemError(str(path), f"{len(head)} values in every row")
    return {h: data[:, k] for k, h in enumerate(head)}


def read_poly_csv(path) -> np.ndarray:
    """(P, 33) rows ``duration, x^0..x^7, y^0..y^7, z^0..z^7, yaw^0..yaw^7`` of a poly file."""
    path = Path(path)
    try:
        with path.open(newline="") as f:
            rows = [r for r in csv.reader(f) if r]
    except OSError as exc:
        raise ProblemError(str(path), "a readable NAME.poly.csv", exc.strerror) from None
    if not rows or rows[0][0].strip() != "duration" or len(rows[0]) != 33 or len(rows) < 2:
        raise ProblemError(str(path), "a Crazyswarm poly CSV (header 'duration,x^0,...', 33 "
                           "columns, at least one piece)")
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]], float)
    except ValueError:
        raise ProblemError(str(path), "numbers in every row after the header") from None
    if data.shape[1] != 33 or not np.all(data[:, 0] > 0):
        raise ProblemError(str(path), "33 values per row and positive durations")
    return data


def _poly_files(plan_dir: Path, name: str) -> list:
    one = plan_dir / "robots" / f"{name}.poly.csv"
    if one.is_file():
        return [one]
    parts, k = [], 1
    while (plan_dir / "robots" / f"{name}.part{k}.poly.csv").is_file():
        parts.append(plan_dir / "robots" / f"{name}.part{k}.poly.csv")
        k += 1
    if not parts:
        raise ProblemError(f"robots/{name}.poly.csv", f"the Crazyswarm export in {plan_dir} "
                           "(cableplan export DIR --format crazyswarm)")
    return parts


# -- the radio packet ------------------------------------------------------------------------
def int16_milli(v) -> np.ndarray:
    """``int16_t(v * 1000) / 1000.0f``: the packet's milli-units, truncated toward zero,
    saturated to the int16 range, back as float32."""
    q = np.trunc(np.asarray(v, float) * 1000.0)
    return (np.clip(q, -32768, 32767).astype(_F32) / _F32(1000.0)).astype(_F32)


def quat_compress(q) -> np.ndarray:
    """(N,) uint32 compressed quaternions (N, 4) (x, y, z, w): smallest three, 9 bits + sign."""
    q = np.atleast_2d(np.asarray(q, _F32))
    big = np.argmax(np.abs(q), axis=1)
    neg = q[np.arange(len(q)), big] < 0
    comp = big.astype(np.uint64)
    for i in range(4):
        mag = (_F32(511) * (np.abs(q[:, i]) / _F32(math.sqrt(0.5))) + _F32(0.5)).astype(
            np.uint64)
        sign = ((q[:, i] < 0) ^ neg).astype(np.uint64)
        packed = (comp << np.uint64(10)) | (sign << np.uint64(9)) | mag
        comp = np.where(big == i, comp, packed)
    return comp.astype(np.uint32)


def quat_decompress(comp) -> np.ndarray:
    """(N, 4) float32 quaternions (x, y, z, w) from :func:`quat_compress`'s words."""
    comp = np.atleast_1d(np.asarray(comp, np.uint64))
    big = (comp >> np.uint64(30)).astype(int)
    q = np.zeros((len(comp), 4), _F32)
    sumsq = np.zeros(len(comp), _F32)
    c = comp.copy()
    for i in (3, 2, 1, 0):
        here = big != i
        mag = (c & np.uint64(511)).astype(_F32)
        neg = ((c >> np.uint64(9)) & np.uint64(1)) == 1
        v = _F32(math.sqrt(0.5)) * mag / _F32(511)
        v = np.where(neg, -v, v).astype(_F32)
        q[:, i] = np.where(here, v, q[:, i])
        sumsq = np.where(here, sumsq + v * v, sumsq).astype(_F32)
        c = np.where(here, c >> np.uint64(10), c)
    q[np.arange(len(comp)), big] = np.sqrt(np.maximum(_F32(1) - sumsq, _F32(0)))
    return q


def rates_through_packet(w) -> np.ndarray:
    """Body rates (rad/s) as the controllers read them from a ``cmdFullState`` packet.

    The host sends ``int16_t(w * 1000)`` (mrad/s, truncated toward zero; crazyflie_cpp's
    ``crtpFullStateSetpointRequest``), ``fullStateDecoder`` (``crtp_commander_generic.c``)
    stores ``attitudeRate = millirad2deg * rate`` in deg/s (float32) and the controllers take
    ``radians()`` of it (float32, ``math3d.h``).  Returns float64 of the float32 result.
    """
    q = np.clip(np.trunc(np.asarray(w, float) * 1000.0), -32768, 32767).astype(_F32)
    deg = (_F32(180.0) / (_F32(math.pi) * _F32(1000.0)) * q).astype(_F32)
    return (_F32(math.pi) / _F32(180.0) * deg).astype(_F32).astype(float)


def _degrees_radians32(w) -> np.ndarray:
    """``radians(degrees(w))`` in float32: the high-level commander's body rates as the
    controllers read them (``setpoint.attitudeRate`` holds deg/s)."""
    deg = (np.asarray(w, float).astype(_F32) * _F32(180.0) / _F32(math.pi)).astype(_F32)
    return (_F32(math.pi) / _F32(180.0) * deg).astype(_F32).astype(float)


def _yaw_through_quaternion(yaw) -> np.ndarray:
    """The yaw the firmware reads back from a compressed yaw-only quaternion, rad."""
    yaw = np.asarray(yaw, float)
    q = np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], 1)
    x, y, z, w = quat_decompress(quat_compress(q)).astype(float).T
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


# -- fullstate ---------------------------------------------------------------------------------
class FullStateStream:
    """``cmdFullState`` streaming of robots/NAME.csv (see the module docstring).

    Parameters
    ----------
    tables : {robot name: {column: (N,) array}} (``read_robot_csv``).
    accel : ``'cmd'`` (ax_cmd.. columns) or ``'kinematic'`` (ax..).
    rate : Hz of the stream; latency : s from sending to the controller using a packet.
    """

    mode = "fullstate"

    def __init__(self, tables: dict, accel: str = "cmd", rate: float = 100.0,
                 latency: float = 0.0):
        if accel not in ("cmd", "kinematic"):
            raise ValueError(f"accel must be 'cmd' or 'kinematic', got {accel!r}")
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError("stream rate must be > 0 Hz")
        if not (math.isfinite(latency) and latency >= 0):
            raise ValueError("latency must be >= 0 s")
        self.accel, self.rate, self.latency = accel, float(rate), float(latency)
        acc = ("ax_cmd", "ay_cmd", "az_cmd") if accel == "cmd" else ("ax", "ay", "az")
        need = ("t", "x", "y", "z", "vx", "vy", "vz") + acc + ("yaw", "wx", "wy", "wz")
        self.tables = {}
        for name, tab in tables.items():
            miss = [c for c in need if c not in tab]
            if miss:
                hint = " (re-export: cableplan export DIR --format csv)" if "ax_cmd" in miss \
                    else ""
                raise ProblemError(f"robots/{name}.csv", f"columns {','.join(miss)}{hint}")
            self.tables[name] = np.column_stack([tab[c] for c in need])

    @classmethod
    def from_dir(cls, plan_dir, names, **kw) -> "FullStateStream":
        d = Path(plan_dir)
        return cls({nm: read_robot_csv(d / "robots" / f"{nm}.csv") for nm in names}, **kw)

    def packets(self, name: str, n_ticks: int) -> np.ndarray:
        """(n_ticks, SETPOINT_SIZE) the setpoints of the packets sent at ticks j / rate."""
        tab = self.tables[name]
        ts = np.arange(n_ticks) / self.rate
        row = np.clip(np.searchsorted(tab[:, 0], ts + 1e-9, side="right") - 1, 0, len(tab) - 1)
        r = tab[row]
        out = np.zeros((n_ticks, SETPOINT_SIZE))
        out[:, 0:9] = int16_milli(r[:, 1:10])                 # mm, mm/s, mm/s^2
        out[:, 12] = _yaw_through_quaternion(r[:, 10])        # compressed quaternion
        out[:, 13:16] = rates_through_packet(r[:, 11:14])     # mrad/s -> deg/s -> rad/s
        return out                                            # jerk 0 (decoder)

    def setpoints(self, t: np.ndarray, names) -> np.ndarray:
        """(N, nR, SETPOINT_SIZE) the setpoint in use at each controller instant t (s)."""
        t = np.asarray(t, float)
        j = np.floor((t - self.latency) * self.rate + 1e-9).astype(int)
        j = np.maximum(j, 0)
        return np.stack([self.packets(nm, int(j.max()) + 1)[j] for nm in names], axis=1)

    def describe(self) -> dict:
        return {"source": "robots/NAME.csv streamed with cmdFullState", "rate_Hz": self.rate,
                "latency_s": self.latency, "acceleration_columns":
                "ax_cmd,ay_cmd,az_cmd" if self.accel == "cmd" else "ax,ay,az",
                "packet": "int16 mm, mm/s, mm/s^2, mrad/s (truncated); compressed quaternion; "
                          "body rates wx,wy,wz; no jerk"}


# -- high-level commander ----------------------------------------------------------------------
def _horner32(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """float32 Horner: c (..., 8) ascending coefficients at s (...)."""
    x = np.zeros(s.shape, _F32)
    for i in range(c.shape[-1] - 1, -1, -1):
        x = (x * s + c[..., i]).astype(_F32)
    return x


def _der32(c: np.ndarray) -> np.ndarray:
    d = np.zeros_like(c)
    for i in range(1, c.shape[-1]):
        d[..., i - 1] = (_F32(i) * c[..., i]).astype(_F32)
    return d


def _unit32(v):
    return (v / np.sqrt(np.sum(v * v, axis=-1, keepdims=True))).astype(_F32)


def poly_eval_float32(rows: np.ndarray, tau) -> dict:
    """The high-level commander's ``piecewise_eval`` at local times ``tau`` (s), in float32.

    ``rows`` (P, 33) as read.  Returns {pos, vel, acc, jerk, omega (N, 3), yaw (N,), ...}
    (float64 arrays of the float32 results); after the end: the end position at rest.
    """
    rows32 = np.asarray(rows, float).astype(_F32)
    dur = rows32[:, 0]
    coef = rows32[:, 1:].reshape(-1, 4, 8)                    # (P, [x y z yaw], 8)
    tau = np.atleast_1d(np.asarray(tau, float)).astype(_F32)
    N, P = tau.size, len(dur)
    piece = np.full(N, -1)
    local = tau.copy()
    left = np.ones(N, bool)
    for k in range(P):                                        # the firmware's cursor walk
        hit = left & (local <= dur[k])
        piece[hit] = k
        left &= ~hit
        local = np.where(left, (local - dur[k]).astype(_F32), local)
    ended = piece < 0
    piece[ended] = P - 1
    local[ended] = dur[P - 1]
    c0 = coef[piece]                                          # (N, 4, 8)
    c1 = _der32(c0)
    c2 = _der32(c1)
    c3 = _der32(c2)
    s = local[:, None]
    pos, vel = _horner32(c0[:, :3], s), _horner32(c1[:, :3], s)
    acc, jerk = _horner32(c2[:, :3], s), _horner32(c3[:, :3], s)
    yaw = _horner32(c0[:, 3], local)
    dyaw = _horner32(c1[:, 3], local)
    thrust = (acc + np.array([0, 0, FIRMWARE_GRAVITY], _F32)).astype(_F32)
    zb = _unit32(thrust)
    xw = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], 1).astype(_F32)
    yb = _unit32(np.cross(zb, xw))
    xb = np.cross(yb, zb).astype(_F32)
    jo = (jerk - np.sum(jerk * zb, 1, keepdims=True) * zb).astype(_F32)
    hw = (jo / np.linalg.norm(thrust, axis=1, keepdims=True)).astype(_F32)
    omega = np.stack([-np.sum(hw * yb, 1), np.sum(hw * xb, 1), zb[:, 2] * dyaw], 1)
    for a in (vel, acc, jerk, omega):
        a[ended] = 0.0
    return {"pos": pos.astype(float), "vel": vel.astype(float), "acc": acc.astype(float),
            "jerk": jerk.astype(float), "yaw": yaw.astype(float),
            "omega": omega.astype(float), "piece": piece, "ended": ended}


class PolyCommander:
    """The high-level commander flying robots/NAME.poly.csv (see the module docstring).

    Parameters
    ----------
    pieces : {robot name: (P, 33) rows} (``read_poly_csv``; chained parts concatenated).
    latency : s from t = 0 to the trajectory's start on board.
    """

    mode = "poly"

    def __init__(self, pieces: dict, latency: float = 0.0):
        if not (math.isfinite(latency) and latency >= 0):
            raise ValueError("latency must be >= 0 s")
        self.latency = float(latency)
        self.pieces = {nm: np.asarray(p, float) for nm, p in pieces.items()}

    @classmethod
    def from_dir(cls, plan_dir, names, **kw) -> "PolyCommander":
        d = Path(plan_dir)
        return cls({nm: np.concatenate([read_poly_csv(p) for p in _poly_files(d, nm)])
                    for nm in names}, **kw)

    def setpoints(self, t: np.ndarray, names) -> np.ndarray:
        """(N, nR, SETPOINT_SIZE) the setpoint in use at each controller instant t (s)."""
        t = np.asarray(t, float)
        j = np.floor(t * HL_RATE_HZ + 1e-9).astype(int)       # the 100 Hz tick in use
        ticks = np.arange(int(j.max()) + 1) / HL_RATE_HZ
        tau = (ticks.astype(_F32) - _F32(self.latency)).astype(_F32)
        out = np.zeros((t.size, len(names), SETPOINT_SIZE))
        for a, nm in enumerate(names):
            ev = poly_eval_float32(self.pieces[nm], np.maximum(tau, 0))
            before = tau < 0                                   # hovering at the start
            for k in ("vel", "acc", "jerk", "omega"):
                ev[k][before] = 0.0
            yaw = np.radians(np.degrees(ev["yaw"].astype(_F32)).astype(_F32))
            sp = np.column_stack([ev["pos"], ev["vel"], ev["acc"], ev["jerk"], yaw,
                                  _degrees_radians32(ev["omega"])])
            out[:, a] = sp[j]
        return out

    def describe(self) -> dict:
        return {"source": "robots/NAME.poly.csv on the high-level commander",
                "rate_Hz": HL_RATE_HZ, "latency_s": self.latency, "arithmetic": "float32",
                "pieces": {nm: int(len(p)) for nm, p in self.pieces.items()}}


def setpoint_source(mode: str, plan_dir, names, accel: str = "cmd", latency: float = 0.0,
                    rate: float = 100.0):
    """The source of ``mode`` ('fullstate' or 'poly') reading the files of ``plan_dir``."""
    if mode == "fullstate":
        return FullStateStream.from_dir(plan_dir, names, accel=accel, rate=rate,
                                        latency=latency)
    if mode == "poly":
        return PolyCommander.from_dir(plan_dir, names, latency=latency)
    raise ValueError(f"setpoints must be one of {MODES}, got {mode!r}")
