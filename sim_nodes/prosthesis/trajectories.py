"""Normative joint trajectories that the hips and the intact leg follow.

Each trajectory is a periodic cubic spline through keypoints (percent of the gait cycle,
angle in degrees) approximating adult level walking (Winter's normative curves; see also
Fukuchi et al. 2018, PeerJ e4640), adjusted for this planar model: the double-support
geometry is consistent (the leading heel reaches the ground as the trailing toe leaves
its lowest point) and the swing foot clears the ground. Cycle time 0 is the heel strike
of the leg the trajectory belongs to; the other leg runs half a cycle later. The walker
indexes these patterns with an event-driven clock (see walker.py), not with time.

The prosthetic ankle has its own pattern (more swing dorsiflexion).

Angle conventions (rad in the tables, degrees in the keypoints):
- thigh: absolute thigh angle from the vertical, positive = thigh forward (hip flexion);
  with the pelvis pitch locked this equals the hip angle.
- knee: flexion positive, 0 = straight.
- ankle: dorsiflexion positive, 0 = foot perpendicular to the shank.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Keypoints = tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class GaitPatternConfig:
    """Normative gait pattern: cycle time and the keypoints of each trajectory."""

    period_s: float = 0.95
    """Duration of the pattern, s. The event-driven clock adds a short, knee-dependent
    wait in terminal swing, so a steady gait cycle lasts about 1.0 s (the lab's cycle)."""
    thigh_deg: Keypoints = field(
        default=(
            (0, 18.0), (10, 17.0), (20, 12.0), (30, 4.0), (40, -4.0), (50, -11.0),
            (55, -13.0), (60, -11.0), (65, -5.0), (70, 4.0), (75, 14.0), (80, 20.0),
            (85, 23.0), (90, 22.5), (95, 20.0),
        )
    )
    """Thigh angle keypoints, (percent of cycle, deg from vertical, forward positive)."""
    knee_deg: Keypoints = field(
        default=(
            (0, 2.0), (5, 9.0), (10, 15.0), (15, 17.0), (20, 16.0), (30, 10.0), (35, 8.0),
            (40, 8.0), (45, 12.0), (50, 20.0), (55, 31.0), (60, 42.0), (65, 53.0),
            (70, 60.0), (73, 62.0), (76, 61.0), (80, 56.0), (85, 42.0), (90, 22.0),
            (95, 6.0),
        )
    )
    """Intact knee keypoints, (percent of cycle, deg flexion)."""
    ankle_deg: Keypoints = field(
        default=(
            (0, 0.0), (5, -4.0), (8, -5.0), (12, -3.0), (20, 2.0), (30, 6.0), (40, 10.0),
            (45, 13.0), (50, 14.0), (55, 6.0), (60, -6.0), (63, -10.0), (67, -4.0),
            (72, 3.0), (78, 7.0), (85, 7.0), (92, 3.0),
        )
    )
    """Intact-ankle keypoints, (percent of cycle, deg dorsiflexion). Little heel rise
    before the other leg's heel strike, so the intact leg's reach (and the pelvis) comes
    down gradually at the end of the prosthetic swing."""
    prosthetic_ankle_deg: Keypoints = field(
        default=(
            (0, 0.0), (5, -4.0), (8, -5.0), (12, -3.0), (20, 2.0), (30, 6.0), (40, 9.0),
            (45, 11.0), (50, 10.0), (55, 4.0), (60, -3.0), (64, 3.0), (68, 14.0),
            (72, 20.0), (76, 19.0), (81, 13.0), (86, 8.0), (92, 4.0),
        )
    )
    """Prosthetic-ankle keypoints, (percent of cycle, deg dorsiflexion): the intact
    stance pattern, but dorsiflexed in early swing (as a powered ankle does) for toe
    clearance, and less so when the shank passes the vertical (heel clearance)."""

    def __post_init__(self) -> None:
        if not self.period_s > 0:
            raise ValueError(f"period_s = {self.period_s!r} must be > 0")


class PeriodicSpline:
    """C2 periodic cubic spline through (x, y) knots on [0, period)."""

    def __init__(self, x: NDArray[np.float64], y: NDArray[np.float64], period: float) -> None:
        order = np.argsort(x)
        self._x = np.asarray(x, dtype=np.float64)[order]
        self._y = np.asarray(y, dtype=np.float64)[order]
        self._period = float(period)
        n = len(self._x)
        h = np.diff(np.append(self._x, self._x[0] + period))
        # Cyclic system for the knot second derivatives (natural C2 continuity conditions).
        a = np.zeros((n, n))
        rhs = np.zeros(n)
        for i in range(n):
            hp, hn = h[i - 1], h[i]
            a[i, i - 1] += hp / 6.0
            a[i, i] += (hp + hn) / 3.0
            a[i, (i + 1) % n] += hn / 6.0
            yp, yc, yn = self._y[i - 1], self._y[i], self._y[(i + 1) % n]
            rhs[i] = (yn - yc) / hn - (yc - yp) / hp
        self._m = np.linalg.solve(a, rhs)
        self._h = h

    def __call__(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Value and first derivative at times `t`."""
        n = len(self._x)
        tt = np.mod(np.asarray(t, dtype=np.float64) - self._x[0], self._period) + self._x[0]
        idx = np.clip(np.searchsorted(self._x, tt, side="right") - 1, 0, n - 1)
        h = self._h[idx]
        x0 = self._x[idx]
        y0, y1 = self._y[idx], self._y[(idx + 1) % n]
        m0, m1 = self._m[idx], self._m[(idx + 1) % n]
        a = (x0 + h - tt) / h
        b = (tt - x0) / h
        val = a * y0 + b * y1 + ((a**3 - a) * m0 + (b**3 - b) * m1) * h**2 / 6.0
        der = (y1 - y0) / h + (-(3 * a**2 - 1) * m0 + (3 * b**2 - 1) * m1) * h / 6.0
        return val, der


def _spline(kp: Keypoints, period: float) -> PeriodicSpline:
    pts = np.asarray(kp, dtype=np.float64)
    return PeriodicSpline(pts[:, 0] / 100.0 * period, np.deg2rad(pts[:, 1]), period)


@dataclass(frozen=True)
class JointTables:
    """Trajectory tables sampled at every simulation step of one period, rad and rad/s.

    Row i is cycle time i * dt; columns are (thigh, knee, ankle, prosthetic ankle) of the
    leg whose heel strike is at cycle time 0.
    """

    dt: float
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]

    @property
    def steps_per_cycle(self) -> int:
        return int(self.position.shape[0])


class NormativeGait:
    """Evaluate the normative thigh, knee and ankle trajectories of one leg."""

    def __init__(self, config: GaitPatternConfig | None = None) -> None:
        self.config = config or GaitPatternConfig()
        p = self.config.period_s
        self._splines = (
            _spline(self.config.thigh_deg, p),
            _spline(self.config.knee_deg, p),
            _spline(self.config.ankle_deg, p),
            _spline(self.config.prosthetic_ankle_deg, p),
        )

    def evaluate(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Positions and velocities, shape (len(t), 4) = (thigh, knee, ankle, prosthetic
        ankle)."""
        vals = [s(np.asarray(t, dtype=np.float64)) for s in self._splines]
        return (np.stack([v[0] for v in vals], -1), np.stack([v[1] for v in vals], -1))

    def tables(self, dt: float) -> JointTables:
        """Sample one period at `dt`; the period must be a whole number of steps."""
        n = round(self.config.period_s / dt)
        if n < 10 or abs(n * dt - self.config.period_s) > 1e-9:
            raise ValueError(
                f"dt = {dt} s must divide the gait period {self.config.period_s} s "
                "into a whole number (>= 10) of steps"
            )
        pos, vel = self.evaluate(np.arange(n) * dt)
        return JointTables(dt=dt, position=pos, velocity=vel)
