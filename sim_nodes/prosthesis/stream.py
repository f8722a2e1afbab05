"""The simulated knee as a stream: the samples a powered knee publishes, from the walker's cycles.

A real powered knee (the Open Source Leg, for one) streams its joint state at its loop rate and, with
a load cell, the load on its foot; the features of a gait cycle are computed from that stream by the
gait-cycle node (`rlks_ros.gait.stream`). `KneeStreamer` gives the walker's cycles that form: every
``every``-th simulation step of each cycle as a `rlks_ros.gait.KneeSample` (knee angle, velocity, the
foot's load as a fraction of body weight, and the controller's phase when asked for), stamped on one
clock, the heel strike that ends a cycle included (the first sample of the next cycle, streamed
once, also where it falls between two samples of a lower rate: a device's controller publishes at
its switch, and the gait-cycle node closes the cycle at once). After a failed cycle the walker is
rebuilt, and the stream resumes after ``restart_s`` of silence, as a device's would while its
wearer stands up. `stream_match` holds such a stream's
features, cut by the gait-cycle node's segmenter, against the walker's own.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rlks_ros.contract import prescribed_impedance
from rlks_ros.gait.stream import NO_PHASE, CycleSegmenter, KneeSample, StreamLimits
from sim_nodes.prosthesis.walker import GaitCycleResult

__all__ = ["KneeStreamer", "stream_match"]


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

    def _sample(self, theta: float, omega: float, force: float, phase: int,
                always: bool = False) -> KneeSample | None:
        step, self._step = self._step, self._step + 1
        if step % self.every and not always:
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
            # the heel strike (STF), the next cycle's first step, on or off the rate's grid: the
            # controller switches there, and the sample closes the cycle at once
            s = self._sample(theta, omega, force, 0, always=True)
            if s is not None:
                out.append(s)
            self._closed = True
        else:
            self._step += self._restart_steps
            self._closed = False
        return out


def stream_match(body_weights: tuple[float, ...] = (0.08, 0.10, 0.12), cycles: int = 200,
                 rates: tuple[float | None, ...] = (None, 250.0), variability: float = 1.0,
                 seed: int = 11) -> list[dict[str, Any]]:
    """The features of the walker's stream, cut by `rlks_ros.gait.stream.CycleSegmenter`, against
    the walker's own, per body weight, stream rate (None: the walker's 500 Hz) and phase source (the
    controller's, or detected by the phase rules): every ``k % 4 == 3`` cycle at a random impedance
    of +-20 %, the rest at the prescribed one. Each entry: cycles walked and cut, compared (valid
    on both sides), marked (invalid or failed), unmatched (valid, but starting more than a sample
    period from every heel strike the walker had), and the worst peak (deg) and duration (ms)
    error of the compared ones."""
    from sim_nodes.prosthesis.plant import GaitPlant  # (the plant makes streamers: imported here)

    out = []
    imp = prescribed_impedance()
    for bw in body_weights:
        rng = np.random.default_rng(seed)
        with GaitPlant(bw, imp, variability=variability, seed=seed) as plant:
            variants = {(r, ph): (plant.streamer(r, ph), CycleSegmenter(StreamLimits(rate_hz=r or 500.0)), [])
                        for r in rates for ph in (True, False)}
            walked = []
            for k in range(cycles):
                cmd = imp * (1 + rng.uniform(-0.2, 0.2, imp.shape)) if k % 4 == 3 else imp
                start = next(iter(variants.values()))[0].next_start_ns
                c = plant.run(cmd)
                walked.append((start, c.features, c.fell))
                for streamer, seg, cut in variants.values():
                    cut += [x for s in streamer.cycle(plant.last_result) if (x := seg.push(s)) is not None]
        for (_, with_phase), (streamer, _, cut) in variants.items():
            period = 1e9 / streamer.rate_hz
            worst, compared, marked, unmatched = np.zeros(2), 0, 0, 0
            for x in cut:
                ref = [w for w in walked if abs(w[0] - x.start_ns) <= period]
                if x.invalid or x.failure or (ref and ref[0][2]):
                    marked += 1
                elif not ref:
                    unmatched += 1  # a valid cycle that starts more than a sample from every heel strike
                else:
                    worst = np.maximum(worst, np.abs(x.features - ref[0][1]).max(axis=0))
                    compared += 1
            out.append({"body_weight": bw, "rate_hz": streamer.rate_hz,
                        "phase": "device" if with_phase else "detected", "cycles_walked": cycles,
                        "cycles_cut": len(cut), "compared": compared, "marked": marked,
                        "unmatched": unmatched,
                        "walker_failed": int(sum(w[2] for w in walked)),
                        "worst_peak_deg": float(np.degrees(worst[0])),
                        "worst_duration_ms": float(1e3 * worst[1])})
    return out
