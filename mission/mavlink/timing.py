"""How long to wait for the vehicle's answer before sending again, learned from the link itself."""

from __future__ import annotations

import statistics
from collections import deque

# A vehicle counts as silent only after the silence timeout *and* this many resends without an
# answer: with a long resend interval on a lossy link, a few seconds can hold too few tries.
MIN_RESENDS = 10


def lossy(misses: int, answered: int) -> bool:
    """Whether `misses` (timeouts, lost answers) among `answered` exchanges say the link loses packets.

    At least 3, and more than one in 20: a loaded computer delays an answer past the resend
    interval now and then on a clean link, and that alone must not double what is sent.
    """
    return misses >= 3 and misses * 20 > answered


class ResendTimer:
    """Resend interval from the measured round trip, with backoff.

    A fixed interval is wrong on every link but one: on loopback a round trip is a millisecond, so a
    1 s interval makes a lossy 2000-item upload take half an hour; on a 57600-baud telemetry radio a
    round trip can be 100 ms or more, so a 20 ms interval floods the radio with duplicates.

    The interval is three times the median of the last few round trips, within [minimum, maximum].
    A median rather than TCP's smoothed mean: now and then an "answer" is really the vehicle's own
    timed repeat (MAVSDK repeats MISSION_COUNT after 0.5 s, ArduPilot re-requests after 1 s), and one
    such sample must not lift the interval for the rest of the transfer. Round trips of requests that
    were sent again are not used (Karn's rule: which copy was answered?), except for the very first
    sample, taken from the last copy: with `initial` above a usual radio round trip, the answer that
    comes after a resend almost surely belongs to it, and on a lossy fast link waiting for a clean
    first sample at `initial` per try costs seconds (and MAVSDK abandons a download after 2.5 s of
    quiet). Each resend without an answer doubles the interval, up to four times the estimate: the
    mission protocol has one message in flight, so it cannot congest a link, and radio losses are
    mostly random, where a long backoff only adds waiting.
    """

    MAX_BACKOFF = 4
    FACTOR = 3.0
    HISTORY = 5

    def __init__(self, minimum: float = 0.01, initial: float = 0.5, maximum: float = 1.0) -> None:
        if not 0 < minimum <= initial <= maximum:
            raise ValueError(
                f"resend intervals need 0 < minimum <= initial <= maximum: {minimum}, {initial}, {maximum}"
            )
        self.minimum, self.initial, self.maximum = minimum, initial, maximum
        self._samples: deque[float] = deque(maxlen=self.HISTORY)
        self._backoff = 1

    @property
    def interval(self) -> float:
        """Seconds to wait for an answer before the next resend."""
        if self._samples:
            base = max(self.minimum, self.FACTOR * statistics.median(self._samples))
        else:
            base = self.initial
        return min(self.maximum, base * self._backoff)

    def answered(self, round_trip: float, resent: bool = False) -> None:
        """The vehicle answered `round_trip` s after our last send of the request (`resent`: sent twice+)."""
        self._backoff = 1
        if not resent or not self._samples:
            self._samples.append(round_trip)

    def timed_out(self) -> None:
        """No answer within `interval`: the next wait is twice as long, up to MAX_BACKOFF times."""
        if self._backoff < self.MAX_BACKOFF and self.interval < self.maximum:
            self._backoff *= 2
