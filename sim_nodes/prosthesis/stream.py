"""The simulated knee as a stream: the samples a powered knee publishes, from the walker's cycles.

A real powered knee (the Open Source Leg, for one) streams its joint state at its loop rate and, with
a load cell, the load on its foot; the features of a gait cycle are computed from that stream by the
gait-cycle node (`rlks_ros.gait.stream`). `KneeStreamer` gives the walker's cycles that form: every
``every``-th simulation step of each cycle as a `rlks_ros.gait.KneeSample` (knee angle, velocity, the
foot's load as a fraction of body weight, and the controller's phase when asked for), stamped on one
clock, the heel strike that ends a cycle included (the first sample of the next cycle, streamed
once). After a failed cycle the walker is rebuilt, and the stream resumes after ``restart_s`` of
silence, as a device's would while its wearer stands up.
"""

from __future__ import annotations

from rlks_ros.gait.stream import NO_PHASE, KneeSample
from sim_nodes.prosthesis.walker import GaitCycleResult

__all__ = ["KneeStreamer"]


class KneeStreamer:
    """The stream of a walker's cycles (module docstring)."""

    def __init__(self, dt: float, weight_n: float, rate_hz: float | None = None, *, start_ns: int = 0,
                 with_phase: bool = True, restart_s: float = 1.0) -> None:
        """``dt``: the walker's step, s; ``weight_n``: the subject's weight, N (the load's unit);
        ``rate_hz``: the stream's rate, the step rate divided by a whole number (None: every step);
        ``with_phase``: the samples carry the controller's phase (else `NO_PHASE`: the gait-cycle
        node detects it)."""
        step_hz = 1.0 / dt
        self.every = 1 if rate_hz is None else round(step_hz / rate_hz)
        if self.every < 1 or abs(step_hz / self.every - (rate_hz or step_hz)) > 1e-6 * step_hz:
            raise ValueError(f"rate_hz = {rate_hz!r} is not allowed: the step rate {step_hz:g} Hz divided "
                             "by a whole number")
        self.rate_hz = step_hz / self.every
        self._dt_ns = round(dt * 1e9)
        self._weight = float(weight_n)
        self._with_phase = bool(with_phase)
        self._restart_steps = round(restart_s / dt)
        self._step = start_ns // self._dt_ns  # the stream's clock, in walker steps
        self._closed = False  # the heel strike that starts the next cycle was streamed already

    @property
    def next_start_ns(self) -> int:
        """The stamp of the next cycle's heel strike (on the walker's steps; a lower rate may not
        carry that sample)."""
        return (self._step - int(self._closed)) * self._dt_ns

    def _sample(self, theta: float, omega: float, force: float, phase: int) -> KneeSample | None:
        step, self._step = self._step, self._step + 1
        if step % self.every:
            return None
        return KneeSample(step * self._dt_ns, theta, omega, force / self._weight,
                          phase if self._with_phase else NO_PHASE)

    def cycle(self, result: GaitCycleResult) -> list[KneeSample]:
        """The samples of one cycle of the walker, in order."""
        rows = zip(result.knee_angle_rad, result.knee_velocity_rad_s, result.foot_force_n, result.phase,
                   strict=True)
        if self._closed:
            next(rows, None)  # its heel strike closed the cycle before
        out = [s for r in rows if (s := self._sample(float(r[0]), float(r[1]), float(r[2]), int(r[3])))]
        if result.strike is not None:
            theta, omega, force = result.strike
            s = self._sample(theta, omega, force, 0)  # the heel strike (STF): the next cycle's first step
            if s is not None:
                out.append(s)
            self._closed = True
        else:
            self._step += self._restart_steps
            self._closed = False
        return out
