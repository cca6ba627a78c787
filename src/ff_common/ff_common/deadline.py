"""Deadline-driven periodic work on a thread of its own: the 2 ms clock of the pipeline.

rclpy's timers miss and bunch at 500 Hz (DESIGN.md 3: p99 period error over
1.9 ms, worst case over 70 ms on this class of machine), so the compensator
streams from a dedicated thread that sleeps to *absolute* deadlines
``t0 + n T`` on the monotonic clock. A stall makes samples late; it never
drops one: after a stall the overdue samples are published at once, in
order, and the schedule resumes on the original grid (no drift).

The module is ROS-free; a node hands it a ``publish(n, due_ns)`` callable.
The compensator streams its precomputed commands with it, and the servo
simulator's wall-clock mode runs the drive's own 2 ms clock on it.
:func:`sleep_until` is the one absolute-deadline sleep of the pipeline: the
streamer and the bag replay both use it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ['StreamStats', 'DeadlineStreamer', 'sleep_until']

#: Longest single wait [ns]: a stop request is honoured within this time.
_SLICE_NS = 50_000_000


def sleep_until(deadline_ns: int, stop: threading.Event) -> bool:
    """Sleep until the absolute ``time.monotonic_ns()`` deadline, or until ``stop`` is set.

    Parameters
    ----------
    deadline_ns : int
        Absolute deadline on the monotonic clock [ns]. A deadline in the past
        returns at once (the caller is late; it never sleeps to catch up).
    stop : threading.Event
        Ends the wait early; it is checked at least every 50 ms.

    Returns
    -------
    bool
        True when the deadline was reached, False when ``stop`` was set.

    Examples
    --------
    >>> import time, threading
    >>> sleep_until(time.monotonic_ns() - 1, threading.Event())
    True
    >>> stop = threading.Event(); stop.set()
    >>> sleep_until(time.monotonic_ns() + 10**9, stop)
    False
    """
    while not stop.is_set():
        remaining = deadline_ns - time.monotonic_ns()
        if remaining <= 0:
            return True
        stop.wait(min(remaining, _SLICE_NS) * 1e-9)
    return False


@dataclass
class StreamStats:
    """Timing statistics of one stream.

    Attributes
    ----------
    published : int
        Samples published so far.
    total : int
        Samples the stream was started with.
    late : int
        Samples published more than ``late_threshold`` seconds after their due time.
    lateness : list of float
        Per-sample lateness in seconds (the time the publish call starts
        minus the due time, clamped at 0), one entry per published sample
        (empty when the streamer was made with ``record_lateness=False``).
    worst : float
        Largest lateness so far in seconds.
    late_threshold : float
        Lateness above which a sample counts as late, in seconds.
    """

    published: int = 0
    total: int = 0
    late: int = 0
    late_threshold: float = 0.0
    lateness: list[float] = field(default_factory=list)
    worst: float = 0.0

    @property
    def max_lateness(self) -> float:
        """Worst lateness in seconds (0.0 before the first sample)."""
        return self.worst

    def percentile(self, q: float) -> float:
        """Lateness percentile ``q`` (0-100) in seconds (0.0 before the first sample)."""
        if not self.lateness:
            return 0.0
        return float(np.percentile(np.asarray(self.lateness), q))

    @property
    def complete(self) -> bool:
        """True when every sample of the stream was published."""
        return self.total > 0 and self.published == self.total


class DeadlineStreamer:
    """Call ``publish(n)`` for ``n = 0 .. total-1`` at ``t0 + n * period``.

    Parameters
    ----------
    period : float
        Sample period T in seconds (> 0).
    total : int
        Number of samples to stream (>= 1).
    publish : callable
        ``publish(n, due_ns)``; ``due_ns`` is the sample's due time as
        nanoseconds on the ``stamp_clock`` (the node uses it as header stamp).
    late_threshold : float, optional
        A sample published later than this many seconds after its due time
        counts as late. Default: half a period.
    on_done : callable, optional
        Called with the final :class:`StreamStats` from the stream thread
        when the stream ends (completed or stopped).
    stamp_clock : callable, optional
        Returns nanoseconds; sets the stamp base ``t0``. Default ``time.time_ns``.
    record_lateness : bool, optional
        Keep every sample's lateness (for percentiles). Off for endless
        streams, which then keep only counts and the worst case.

    Notes
    -----
    Deadlines run on ``time.monotonic_ns`` so wall-clock jumps do not
    disturb the schedule; stamps are ``t0_stamp + n * period``, exact
    multiples of the period.
    """

    def __init__(self, period: float, total: int, publish: Callable[[int, int], None], *,
                 late_threshold: float | None = None,
                 on_done: Callable[[StreamStats], None] | None = None,
                 stamp_clock: Callable[[], int] = time.time_ns,
                 record_lateness: bool = True) -> None:
        if not (np.isfinite(period) and period > 0):
            msg = f'period must be a finite number > 0 s, got {period!r}'
            raise ValueError(msg)
        if int(total) != total or total < 1:
            msg = f'total must be an integer >= 1, got {total!r}'
            raise ValueError(msg)
        self._period_ns = round(period * 1e9)
        self._publish = publish
        self._on_done = on_done
        self._stamp_clock = stamp_clock
        self._record = record_lateness
        threshold = 0.5 * period if late_threshold is None else float(late_threshold)
        self.stats = StreamStats(total=int(total), late_threshold=threshold)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0_stamp_ns: int | None = None
        self.error: BaseException | None = None

    def start(self, delay: float = 0.0) -> None:
        """Start streaming; the first sample is due ``delay`` seconds from now."""
        if self._thread is not None:
            msg = 'stream already started'
            raise RuntimeError(msg)
        delay_ns = round(max(delay, 0.0) * 1e9)
        t0_mono = time.monotonic_ns() + delay_ns
        self.t0_stamp_ns = self._stamp_clock() + delay_ns
        self._thread = threading.Thread(target=self._run, args=(t0_mono,),
                                        name='ff_stream', daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Ask the stream to end after the sample in progress."""
        self._stop.set()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the stream thread; True once it has ended."""
        if self._thread is None:
            return True
        self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def running(self) -> bool:
        """True while the stream thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def _run(self, t0_mono: int) -> None:
        stats = self.stats
        assert self.t0_stamp_ns is not None
        try:
            for n in range(stats.total):
                due = t0_mono + n * self._period_ns
                if not sleep_until(due, self._stop):
                    break
                lateness = max(time.monotonic_ns() - due, 0) * 1e-9
                self._publish(n, self.t0_stamp_ns + n * self._period_ns)
                if self._record:
                    stats.lateness.append(lateness)
                stats.worst = max(stats.worst, lateness)
                stats.published += 1
                if lateness > stats.late_threshold:
                    stats.late += 1
        except BaseException as exc:  # reported by the owner, never silently lost
            self.error = exc
        finally:
            if self._on_done is not None:
                self._on_done(stats)
