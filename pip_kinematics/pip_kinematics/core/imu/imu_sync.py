"""Synchronise, validate and resample six IMU sample streams into 60 Hz frames (pure numpy; no ROS).

The ``imu_ingest`` node is a thin wrapper around :class:`ImuSynchronizer` (the imu_tools pattern: the algorithm is
a plain class, the node converts messages and publishes). Input: one call of :meth:`ImuSynchronizer.add` per
sensor sample (sensor index in ``skeleton.IMU_SITES`` order, header stamp in ns, REP 145 orientation quaternion
x, y, z, w = R_IS, specific force f_S in m/s^2). Output: :class:`SyncFrame` objects holding all six sensors at one
stamp; the node then applies :func:`pip_kinematics.core.imu.ingest.ingest` with its current calibration.

Pipeline of one sample (every rejection is counted by cause in :attr:`ImuSynchronizer.drops`)
---------------------------------------------------------------------------------------------
1. **Validation** (per sample, drop and count): ``zero_stamp`` (stamp <= 0: the driver set none); ``nan``
   (non-finite orientation or acceleration); ``bad_quaternion`` (``| |q| - 1 | > quaternion_norm_tolerance``;
   smaller errors are renormalised); ``out_of_range`` (``|f_S| > max_specific_force``: saturated or garbage);
   ``duplicate`` (stamp equal to the sensor's last accepted stamp: a re-sent message); ``stamp_backwards``
   (older than the sensor's last accepted stamp). A jump BACK by more than ``time_reset_s`` on
   ``time_reset_count`` consecutive samples of one sensor is a clock restart (a bag replayed again with its own
   stamps): the whole synchroniser resets (event ``time_reset``) and the stream is accepted from there.
   A forward jump larger than ``gap_factor`` nominal periods is counted as event ``gap`` (the sample is kept).
2. **Grouping** by stamp: each sensor has a FIFO queue; whenever every queue has a sample and the six oldest
   samples lie within ``tolerance_s`` of each other they form one frame, stamped with the ``stamp_sensor``'s
   stamp (default the pelvis: an INPUT stamp, so downstream latency is measured from a real sample). Otherwise
   the oldest sample cannot have a partner in the sensor whose oldest sample is later than it + tolerance: it is
   dropped as ``unmatched``. Skew and jitter up to the tolerance therefore group correctly (e.g. 5 ms skew with
   the default 8 ms tolerance at 60 Hz).
3. **Silent sensors**: a sensor whose newest accepted stamp is more than ``sensor_timeout_s`` older than the
   newest stamp of any sensor is TIMED OUT (event ``sensor_timeout``, listed in :attr:`timed_out`). PIP needs all
   six sensors, so NO frame is emitted while a sensor is missing (no flagged partial frames: the networks have no
   input for a missing sensor); samples of the other sensors older than the timeout window are discarded as
   ``incomplete`` (bounded memory). Frames resume as soon as the sensor delivers again (event
   ``sensor_resumed``); samples that waited less than the timeout still match late-arriving data.
4. **Rate**: the input frame rate is estimated from the median of the last ``rate_window`` frame intervals (or
   fixed by ``input_rate_hz``). Until ``rate_min_intervals`` intervals are known the first frames are HELD (a
   startup delay of 8 frames, once); later the decision changes only on a full window (no flapping on jitter).
   Within ``rate_tolerance`` (relative) of ``output_rate_hz`` frames pass through unchanged
   (``resampled = False``, stamp = input stamp). Otherwise the stream is RESAMPLED onto a grid
   ``t_k = t_0 + round(k * 1e9 / output_rate_hz)`` anchored at the first resampled frame: orientations are
   slerped and specific forces linearly interpolated between the two input frames that bracket ``t_k``; each
   resampled frame carries its grid time and ``resampled = True``. Grid points inside a gap longer than
   ``gap_factor`` input periods are skipped (no interpolation across gaps).
5. **Output gaps**: consecutive output stamps further apart than 1.5 output periods count an event
   ``frame_gap`` and ``missing_frames`` += the frames that would have fitted.

Everything is driven by the samples' stamps (deterministic, independent of the replay rate); the node adds only
wall-clock "no data at all" reporting.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from pip_kinematics.core.body import rotations as rot
from pip_kinematics.core.imu.ingest import GRAVITY
from pip_kinematics.core.body.skeleton import IMU_SITES, ROOT_SITE

__all__ = ["DROP_CAUSES", "EVENTS", "ImuSyncConfig", "SyncFrame", "Drop", "ImuSynchronizer", "slerp", "site_index"]

#: Causes of dropped samples (keys of :attr:`ImuSynchronizer.drops`), in the order diagnostics list them.
DROP_CAUSES: tuple[str, ...] = (
    "zero_stamp", "nan", "bad_quaternion", "out_of_range", "no_orientation", "duplicate", "stamp_backwards",
    "unmatched", "incomplete", "overflow",
)
#: Counted events (keys of :attr:`ImuSynchronizer.events`).
EVENTS: tuple[str, ...] = ("sensor_timeout", "sensor_resumed", "gap", "time_reset", "frame_gap", "missing_frames")

_RENORMALISE_ABOVE = 1e-9   # norm errors below this are left alone (keeps exact inputs bit-exact)


@dataclass(frozen=True)
class ImuSyncConfig:
    """Configuration of :class:`ImuSynchronizer` (validated on construction; times in s, rates in Hz).

    Attributes:
        num_sensors: sensors per frame (6 for PIP).
        tolerance_s: the six samples of one frame may be at most this far apart, s. Keep it below half the
            sensors' sample period (8 ms suits 60 Hz and still groups 5 ms of skew).
        quaternion_norm_tolerance: samples whose quaternion norm differs from 1 by more are dropped; smaller
            errors are renormalised.
        max_specific_force: |f_S| above this (m/s^2) is dropped as out of range; 0 disables the check.
        sensor_timeout_s: a sensor this far behind the newest stamp is timed out (no frames until it is back).
        output_rate_hz: the frame rate of the output (the networks and the physics assume 60 Hz).
        input_rate_hz: the sensors' frame rate; 0 = estimate it from the stamps.
        rate_tolerance: relative band around ``output_rate_hz`` within which frames pass through unresampled.
        stamp_sensor: index of the sensor whose stamp a (non-resampled) frame carries.
        gap_factor: a stamp step over this many nominal periods is a gap.
        rate_window: frame intervals in the rate estimate (median).
        rate_min_intervals: intervals needed before the first frame is emitted (auto rate only); after that the
            mode changes only when the median over a full ``rate_window`` says so.
        time_reset_s / time_reset_count: a backward jump of more than ``time_reset_s`` on this many consecutive
            samples of one sensor resets the synchroniser (clock restart).
        max_queue: samples kept per sensor while waiting for the others (oldest dropped as ``overflow``).
    """

    num_sensors: int = len(IMU_SITES)
    tolerance_s: float = 0.008
    quaternion_norm_tolerance: float = 0.01
    max_specific_force: float = 16.0 * GRAVITY
    sensor_timeout_s: float = 0.5
    output_rate_hz: float = 60.0
    input_rate_hz: float = 0.0
    rate_tolerance: float = 0.1
    stamp_sensor: int = ROOT_SITE
    gap_factor: float = 2.5
    rate_window: int = 15
    rate_min_intervals: int = 8
    time_reset_s: float = 1.0
    time_reset_count: int = 3
    max_queue: int = 1000

    def __post_init__(self) -> None:
        def finite_in(name: str, lo: float, hi: float, *, lo_open: bool = False) -> None:
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
            if not ok:
                raise ValueError(f"ImuSyncConfig.{name} must be in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {v!r}")

        if not (isinstance(self.num_sensors, int) and self.num_sensors >= 1):
            raise ValueError(f"ImuSyncConfig.num_sensors must be an int >= 1, got {self.num_sensors!r}")
        finite_in("tolerance_s", 0.0, 1.0, lo_open=True)
        finite_in("quaternion_norm_tolerance", 0.0, 0.5, lo_open=True)
        finite_in("max_specific_force", 0.0, 1e5)
        finite_in("sensor_timeout_s", 0.0, 60.0, lo_open=True)
        finite_in("output_rate_hz", 1.0, 10_000.0)
        if self.input_rate_hz != 0.0:
            finite_in("input_rate_hz", 1.0, 10_000.0)
        finite_in("rate_tolerance", 0.0, 0.5)
        finite_in("gap_factor", 1.0, 1000.0, lo_open=True)
        finite_in("time_reset_s", 0.0, 3600.0, lo_open=True)
        if not 0 <= int(self.stamp_sensor) < self.num_sensors:
            raise ValueError(f"ImuSyncConfig.stamp_sensor must be in [0, {self.num_sensors}), got {self.stamp_sensor}")
        for name, lo in (("rate_window", 1), ("rate_min_intervals", 1), ("time_reset_count", 1), ("max_queue", 2)):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= lo):
                raise ValueError(f"ImuSyncConfig.{name} must be an int >= {lo}, got {v!r}")
        if self.rate_min_intervals > self.rate_window:
            raise ValueError("ImuSyncConfig.rate_min_intervals must not exceed rate_window")
        if self.sensor_timeout_s <= self.tolerance_s:
            raise ValueError("ImuSyncConfig.sensor_timeout_s must be longer than tolerance_s")

    @property
    def output_period_ns(self) -> float:
        return 1e9 / self.output_rate_hz


@dataclass(frozen=True, eq=False)
class SyncFrame:
    """One synchronised frame of all sensors.

    Attributes:
        stamp_ns: frame time, ns: the ``stamp_sensor``'s sample stamp, or the 60 Hz grid time when resampled.
        quat_xyzw: (N, 4) unit quaternions R_IS (sensor in its REP 145 reference frame), ROS order.
        specific_force: (N, 3) specific force in the sensor frame, m/s^2 (gravity included).
        resampled: True when interpolated onto the output grid.
        sensor_stamps_ns: (N,) the stamps of the samples that formed the frame (None when resampled).
    """

    stamp_ns: int
    quat_xyzw: np.ndarray
    specific_force: np.ndarray
    resampled: bool = False
    sensor_stamps_ns: np.ndarray | None = None

    @cached_property
    def r_is(self) -> np.ndarray:
        """(N, 3, 3) sensor orientations R_IS."""
        return rot.quat_to_matrix(self.quat_xyzw)

    @property
    def stamp_s(self) -> float:
        return self.stamp_ns * 1e-9


@dataclass(frozen=True)
class Drop:
    """One dropped sample: sensor index, cause (one of :data:`DROP_CAUSES`), its stamp (ns) and a detail text."""

    sensor: int
    cause: str
    stamp_ns: int
    detail: str = ""


def slerp(q0: np.ndarray, q1: np.ndarray, u: float | np.ndarray) -> np.ndarray:
    """Shortest-arc slerp of unit quaternions (..., 4) at fraction ``u`` (:func:`rotations.quat_slerp`)."""
    return rot.quat_slerp(q0, q1, u)


@dataclass
class _Sample:
    stamp: int
    quat: np.ndarray
    force: np.ndarray


class ImuSynchronizer:
    """Stateful synchroniser / validator / resampler (see the module docstring for the policy).

    Usage::

        sync = ImuSynchronizer(ImuSyncConfig())
        for frame in sync.add(site_index, stamp_ns, quat_xyzw, specific_force):
            ...  # frame.stamp_ns, frame.r_is (6, 3, 3), frame.specific_force (6, 3), frame.resampled

    Counters (cumulative, never reset by :meth:`reset`): :attr:`drops` by cause, :attr:`drops_by_sensor`,
    :attr:`events`, :attr:`samples_accepted`, :attr:`frames_in` (synchronised input frames), :attr:`frames_out`.
    State: :attr:`timed_out` (sensor indices), :attr:`input_rate_hz` (None until estimated), :attr:`resampling`
    (None until decided). :attr:`last_drops` lists the drops of the latest :meth:`add` call (for throttled logs).
    """

    def __init__(self, config: ImuSyncConfig | None = None) -> None:
        self.config = config or ImuSyncConfig()
        n = self.config.num_sensors
        self.drops: dict[str, int] = {c: 0 for c in DROP_CAUSES}
        self.drops_by_sensor: list[int] = [0] * n
        self.events: dict[str, int] = {e: 0 for e in EVENTS}
        self.samples_accepted = 0
        self.frames_in = 0
        self.frames_out = 0
        self.last_drops: list[Drop] = []
        self._reset_state()

    # --- configuration / state ----------------------------------------------------------------------
    def configure(self, config: ImuSyncConfig) -> None:
        """Swap in a new configuration; the stream state is kept unless the number of sensors changes."""
        old, self.config = self.config, config
        if config.num_sensors != old.num_sensors:
            self.drops_by_sensor = [0] * config.num_sensors
            self._reset_state()
        elif config.input_rate_hz != old.input_rate_hz or config.output_rate_hz != old.output_rate_hz:
            self._mode = None
            self._prev = None

    def reset(self) -> None:
        """Forget the stream state (queues, last stamps, rate, resampler); counters are kept."""
        self._reset_state()

    def _reset_state(self) -> None:
        n = self.config.num_sensors
        self._queues: list[deque[_Sample]] = [deque() for _ in range(n)]
        self._last_stamp: list[int | None] = [None] * n
        self._back_run = [0] * n
        self._newest: int | None = None
        self._first: int | None = None
        self.timed_out: set[int] = set()
        self._intervals: deque[int] = deque(maxlen=self.config.rate_window)
        self._last_in_stamp: int | None = None
        self._pending: list[SyncFrame] = []
        self._mode: str | None = None
        self.input_rate_hz: float | None = None
        self._prev: SyncFrame | None = None
        self._grid0 = 0
        self._grid_k = 0
        self._last_out_stamp: int | None = None

    @property
    def resampling(self) -> bool | None:
        """True when resampling onto the output grid, False when passing through, None before the rate is known."""
        return None if self._mode is None else self._mode == "resample"

    @property
    def last_stamps_ns(self) -> list[int | None]:
        """The last accepted stamp of each sensor (None: none yet)."""
        return list(self._last_stamp)

    def counters(self) -> dict[str, int]:
        """All counters in one flat dict: ``drop:<cause>``, ``event:<name>``, ``frames_in``, ``frames_out``,
        ``samples_accepted``."""
        out = {f"drop:{k}": v for k, v in self.drops.items()}
        out.update({f"event:{k}": v for k, v in self.events.items()})
        out.update(samples_accepted=self.samples_accepted, frames_in=self.frames_in, frames_out=self.frames_out)
        return out

    @property
    def total_drops(self) -> int:
        return sum(self.drops.values())

    # --- input ----------------------------------------------------------------------------------------
    def reject(self, sensor: int, cause: str, stamp_ns: int = 0, detail: str = "") -> None:
        """Count a sample that the caller rejected before :meth:`add` (e.g. ``no_orientation``: REP 145
        orientation_covariance[0] == -1)."""
        self.last_drops = []
        self._drop(sensor, cause, stamp_ns, detail)

    def _drop(self, sensor: int, cause: str, stamp_ns: int, detail: str = "") -> list[SyncFrame]:
        if cause not in self.drops:
            raise ValueError(f"unknown drop cause {cause!r} (one of {DROP_CAUSES})")
        self.drops[cause] += 1
        self.drops_by_sensor[sensor] += 1
        self.last_drops.append(Drop(sensor, cause, int(stamp_ns), detail))
        return []

    def _nominal_period_ns(self) -> float:
        rate = self.input_rate_hz or self.config.input_rate_hz or self.config.output_rate_hz
        return 1e9 / rate

    def add(self, sensor: int, stamp_ns: int, quat_xyzw, specific_force) -> list[SyncFrame]:
        """Add one sample of ``sensor`` (index, 0 <= sensor < num_sensors) stamped ``stamp_ns`` (int ns):
        orientation ``quat_xyzw`` (4,) R_IS and ``specific_force`` (3,) m/s^2 in the sensor frame.

        Returns the frames completed by this sample (often none, usually one, several when resampling up or
        when held frames are released). Raises ValueError only for a bad sensor index or array shape
        (programming errors); bad DATA is dropped and counted.
        """
        cfg = self.config
        self.last_drops = []
        if not 0 <= sensor < cfg.num_sensors:
            raise ValueError(f"sensor index {sensor} out of range [0, {cfg.num_sensors})")
        q = np.asarray(quat_xyzw, dtype=np.float64)
        f = np.asarray(specific_force, dtype=np.float64)
        if q.shape != (4,) or f.shape != (3,):
            raise ValueError(f"expected quaternion (4,) and specific force (3,), got {q.shape}, {f.shape}")
        stamp = int(stamp_ns)
        if stamp <= 0:
            return self._drop(sensor, "zero_stamp", stamp, "header stamp is zero (driver sets no time)")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(f))):
            return self._drop(sensor, "nan", stamp, "non-finite orientation or linear_acceleration")
        norm = math.sqrt(float(q @ q))
        if abs(norm - 1.0) > cfg.quaternion_norm_tolerance:
            return self._drop(sensor, "bad_quaternion", stamp,
                              f"quaternion norm {norm:.6g} (tolerance {cfg.quaternion_norm_tolerance:g})")
        if abs(norm - 1.0) > _RENORMALISE_ABOVE:
            q = q / norm
        if cfg.max_specific_force > 0.0:
            fn = math.sqrt(float(f @ f))
            if fn > cfg.max_specific_force:
                return self._drop(sensor, "out_of_range", stamp,
                                  f"|linear_acceleration| {fn:.1f} m/s^2 > {cfg.max_specific_force:g}")
        last = self._last_stamp[sensor]
        if last is not None:
            if stamp == last:
                return self._drop(sensor, "duplicate", stamp, "same stamp as the previous sample")
            if stamp < last:
                if last - stamp > cfg.time_reset_s * 1e9:
                    self._back_run[sensor] += 1
                    if self._back_run[sensor] < cfg.time_reset_count:
                        return self._drop(sensor, "stamp_backwards", stamp,
                                          f"{(last - stamp) * 1e-9:.3f} s before the previous sample")
                    self.events["time_reset"] += 1       # the clock restarted: start over from this sample
                    self._reset_state()
                    last = None
                else:
                    self._back_run[sensor] = 0
                    return self._drop(sensor, "stamp_backwards", stamp,
                                      f"{(last - stamp) * 1e-6:.3f} ms before the previous sample")
        if last is not None:
            self._back_run[sensor] = 0
            if stamp - last > cfg.gap_factor * self._nominal_period_ns():
                self.events["gap"] += 1
        return self._accept(sensor, _Sample(stamp, q, f))

    def _accept(self, sensor: int, sample: _Sample) -> list[SyncFrame]:
        cfg = self.config
        self.samples_accepted += 1
        self._last_stamp[sensor] = sample.stamp
        queue = self._queues[sensor]
        queue.append(sample)
        if len(queue) > cfg.max_queue:
            old = queue.popleft()
            self._drop(sensor, "overflow", old.stamp, f"more than {cfg.max_queue} samples waiting")
        if sensor in self.timed_out:
            self.timed_out.discard(sensor)
            self.events["sensor_resumed"] += 1
        if self._first is None:
            self._first = sample.stamp
        if self._newest is None or sample.stamp > self._newest:
            self._newest = sample.stamp
        self._check_timeouts()
        return self._match()

    def _check_timeouts(self) -> None:
        limit = self._newest - self.config.sensor_timeout_s * 1e9
        for s in range(self.config.num_sensors):
            seen = self._last_stamp[s] if self._last_stamp[s] is not None else self._first
            if seen < limit and s not in self.timed_out:
                self.timed_out.add(s)
                self.events["sensor_timeout"] += 1
        if self.timed_out:
            for s, queue in enumerate(self._queues):
                while queue and queue[0].stamp < limit:
                    old = queue.popleft()
                    self._drop(s, "incomplete", old.stamp, "a sensor is timed out")

    def _match(self) -> list[SyncFrame]:
        tol = self.config.tolerance_s * 1e9
        queues = self._queues
        out: list[SyncFrame] = []
        while all(queues):
            heads = [q[0].stamp for q in queues]
            lo, hi = min(heads), max(heads)
            if hi - lo <= tol:
                samples = [q.popleft() for q in queues]
                out.extend(self._on_input_frame(samples))
            else:
                i = heads.index(lo)
                old = queues[i].popleft()
                self._drop(i, "unmatched", old.stamp, f"no sample of every sensor within {tol * 1e-6:g} ms")
        return out

    # --- rate handling --------------------------------------------------------------------------------
    def _on_input_frame(self, samples: list[_Sample]) -> list[SyncFrame]:
        cfg = self.config
        stamp = samples[cfg.stamp_sensor].stamp
        frame = SyncFrame(stamp, np.stack([s.quat for s in samples]), np.stack([s.force for s in samples]),
                          False, np.array([s.stamp for s in samples], dtype=np.int64))
        self.frames_in += 1
        if self._last_in_stamp is not None:
            self._intervals.append(stamp - self._last_in_stamp)
        self._last_in_stamp = stamp
        mode = self._decide_mode()
        if mode is None:
            self._pending.append(frame)
            return []
        frames, self._pending = self._pending + [frame], []
        out: list[SyncFrame] = []
        for fr in frames:
            out.extend(self._emit(fr, mode))
        return out

    def _decide_mode(self) -> str | None:
        cfg = self.config
        n = len(self._intervals)
        if cfg.input_rate_hz > 0.0:
            rate = cfg.input_rate_hz
        elif self._mode is None and n >= cfg.rate_min_intervals:
            rate = 1e9 / float(np.median(self._intervals))
        elif self._mode is not None and n >= cfg.rate_window:     # re-check only on a full window (hysteresis)
            rate = 1e9 / float(np.median(self._intervals))
        else:
            return self._mode
        self.input_rate_hz = rate
        mode = "resample" if abs(rate - cfg.output_rate_hz) > cfg.rate_tolerance * cfg.output_rate_hz \
            else "passthrough"
        if mode != self._mode:
            self._mode = mode
            self._prev = None
        return mode

    def _emit(self, frame: SyncFrame, mode: str) -> list[SyncFrame]:
        if mode == "passthrough":
            return [self._output(frame)]
        cfg = self.config
        if self._prev is None:                       # anchor the output grid at the first resampled frame
            self._prev = frame
            self._grid0, self._grid_k = frame.stamp_ns, 1
            return [self._output(replace(frame, resampled=True, sensor_stamps_ns=None))]
        a, b = self._prev, frame
        span = b.stamp_ns - a.stamp_ns
        max_span = cfg.gap_factor * 1e9 / (self.input_rate_hz or cfg.output_rate_hz)
        period = 1e9 / cfg.output_rate_hz
        out = []
        while True:
            t = self._grid0 + int(round(self._grid_k * period))
            if t > b.stamp_ns:
                break
            self._grid_k += 1
            if span > max_span:                      # never interpolate across a gap: skip its grid points
                continue
            u = (t - a.stamp_ns) / span
            out.append(self._output(SyncFrame(
                t, slerp(a.quat_xyzw, b.quat_xyzw, u),
                a.specific_force + u * (b.specific_force - a.specific_force), True, None)))
        self._prev = b
        return out

    def _output(self, frame: SyncFrame) -> SyncFrame:
        period = self.config.output_period_ns
        if self._last_out_stamp is not None:
            dt = frame.stamp_ns - self._last_out_stamp
            if dt > 1.5 * period:
                self.events["frame_gap"] += 1
                self.events["missing_frames"] += max(0, int(round(dt / period)) - 1)
        self._last_out_stamp = frame.stamp_ns
        self.frames_out += 1
        return frame


def site_index(name: str, sites: tuple[str, ...] = IMU_SITES) -> int:
    """Index of an IMU site name; ValueError naming the valid sites."""
    try:
        return sites.index(name)
    except ValueError:
        raise ValueError(f"unknown IMU site {name!r} (one of {list(sites)})") from None

