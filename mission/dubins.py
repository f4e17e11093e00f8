"""Dubins paths: the shortest forward-only path between two poses for a minimum turning radius.

A path is three segments, each a left arc (L), right arc (R) or straight (S): LSL, RSR, LSR, RSL,
RLR, LRL. Poses are (x, y, heading) with heading in radians from the x axis, counter-clockwise.
The six candidates are returned shortest first so that a planner can take the first that fits the
field (stays off the rows and inside the fence).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

WORDS = ("LSL", "RSR", "LSR", "RSL", "RLR", "LRL")


@dataclass(frozen=True)
class DubinsPath:
    start: tuple[float, float, float]
    word: str
    lengths: tuple[float, float, float]  # of each segment, in units of the turning radius
    radius: float

    @property
    def length(self) -> float:
        return sum(self.lengths) * self.radius

    def sample(self, step: float) -> np.ndarray:
        """Points (N, 3) x, y, heading every ``step`` along the path, both ends included."""
        total = self.length
        s = np.linspace(0.0, total, max(int(math.ceil(total / step)) + 1, 2)) / self.radius
        r = self.radius
        # Each segment's start pose, then every sample from the start of its own segment.
        poses, x, y, h = [], *self.start
        for kind, seg in zip(self.word, self.lengths, strict=True):
            poses.append((x, y, h))
            if kind == "S":
                x, y = x + seg * r * math.cos(h), y + seg * r * math.sin(h)
            else:
                turn = 1.0 if kind == "L" else -1.0
                end = h + turn * seg
                x, y = (
                    x + turn * r * (math.sin(end) - math.sin(h)),
                    y - turn * r * (math.cos(end) - math.cos(h)),
                )
                h = end
        lengths = np.array(self.lengths)
        begin = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
        k = np.minimum(np.searchsorted(begin + lengths, s, side="right"), 2)
        t = np.minimum(s - begin[k], lengths[k])  # rounding past the end stays at the end
        x0, y0, h0 = np.array(poses).T[:, k]
        turn = np.array([{"S": 0.0, "L": 1.0, "R": -1.0}[c] for c in self.word])[k]
        nh = h0 + turn * t
        straight = turn == 0
        return np.stack(
            [
                np.where(straight, x0 + t * r * np.cos(h0), x0 + turn * r * (np.sin(nh) - np.sin(h0))),
                np.where(straight, y0 + t * r * np.sin(h0), y0 - turn * r * (np.cos(nh) - np.cos(h0))),
                nh,
            ],
            1,
        )

    def pose_at(self, s: float) -> tuple[float, float, float]:
        x, y, h = self.start
        r = self.radius
        remaining = s / r
        for kind, seg in zip(self.word, self.lengths, strict=True):
            t = min(remaining, seg)
            if kind == "S":
                x, y = x + t * r * math.cos(h), y + t * r * math.sin(h)
            else:
                turn = 1.0 if kind == "L" else -1.0
                nh = h + turn * t
                x += turn * r * (math.sin(nh) - math.sin(h))
                y -= turn * r * (math.cos(nh) - math.cos(h))
                h = nh
            remaining -= t
            if remaining <= 0:
                break
        return x, y, h


def _mod2pi(a: float) -> float:
    return a % (2 * math.pi)


def _word_lengths(word: str, alpha: float, beta: float, d: float) -> tuple[float, float, float] | None:
    """Segment lengths in the normalised frame (start at origin heading alpha, goal at (d, 0))."""
    sa, sb, ca, cb = math.sin(alpha), math.sin(beta), math.cos(alpha), math.cos(beta)
    cab = math.cos(alpha - beta)
    if word == "LSL":
        p2 = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
        if p2 < 0:
            return None
        tmp = math.atan2(cb - ca, d + sa - sb)
        return _mod2pi(tmp - alpha), math.sqrt(p2), _mod2pi(beta - tmp)
    if word == "RSR":
        p2 = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
        if p2 < 0:
            return None
        tmp = math.atan2(ca - cb, d - sa + sb)
        return _mod2pi(alpha - tmp), math.sqrt(p2), _mod2pi(tmp - beta)
    if word == "LSR":
        p2 = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
        if p2 < 0:
            return None
        p = math.sqrt(p2)
        tmp = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
        return _mod2pi(tmp - alpha), p, _mod2pi(tmp - beta)
    if word == "RSL":
        p2 = d * d - 2 + 2 * cab - 2 * d * (sa + sb)
        if p2 < 0:
            return None
        p = math.sqrt(p2)
        tmp = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
        return _mod2pi(alpha - tmp), p, _mod2pi(beta - tmp)
    if word == "RLR":
        tmp = (6 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8
        if abs(tmp) > 1:
            return None
        p = _mod2pi(2 * math.pi - math.acos(tmp))
        t = _mod2pi(alpha - math.atan2(ca - cb, d - sa + sb) + p / 2)
        return t, p, _mod2pi(alpha - beta - t + p)
    if word == "LRL":
        tmp = (6 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8
        if abs(tmp) > 1:
            return None
        p = _mod2pi(2 * math.pi - math.acos(tmp))
        t = _mod2pi(-alpha - math.atan2(ca - cb, d + sa - sb) + p / 2)
        return t, p, _mod2pi(beta - alpha - t + p)
    raise ValueError(word)


def dubins_paths(start, goal, radius: float) -> list[DubinsPath]:
    """Every feasible Dubins path from pose ``start`` to pose ``goal``, shortest first."""
    dx, dy = goal[0] - start[0], goal[1] - start[1]
    d = math.hypot(dx, dy) / radius
    theta = math.atan2(dy, dx) if d > 1e-12 else 0.0
    alpha, beta = _mod2pi(start[2] - theta), _mod2pi(goal[2] - theta)
    paths = []
    for word in WORDS:
        lengths = _word_lengths(word, alpha, beta, d)
        if lengths is not None:
            paths.append(DubinsPath(tuple(start), word, lengths, radius))
    return sorted(paths, key=lambda p: p.length)
