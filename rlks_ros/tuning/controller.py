"""A gait cycle's handling around the loop: the device's impedance and the operator's requests.

The tuner node and ``rlks replay --retune`` both handle a cycle through `CycleHandler`, so a
replayed session re-enacts exactly what the node did:

- the device's applied impedance for the cycle, when it differs from the last command (a lost
  command, a restarted plant), becomes the loop's current impedance: `Event.DEVICE_OVERRIDE`;
- a requested reset gives a new learner and steers back to the initial impedance: `Event.RESET`;
- a cycle whose measurement was invalid (`FeatureSample.invalid`) is skipped (nothing learnt or
  judged, the command stays): `Event.INVALID`;
- while paused, the cycle is held (no learning, the command stays): `Event.PAUSED`;
- otherwise the loop observes the cycle (`TuningLoop.observe`), and `finish` completes it with the
  knowledge values it asked for;
- a rejected command is undone (`TuningLoop.reject`): `Event.REJECTED`.

`Event` has the values of rlks_msgs/TunerStatus's EVENT_* bits (a test holds them together).
"""

from __future__ import annotations

from enum import IntFlag

import numpy as np

from .loop import Decision, FeatureSample, Step, TuningLoop

__all__ = ["Event", "CycleHandler", "PAUSED_NOTE"]

PAUSED_NOTE = "paused: commands held at their last value"


class Event(IntFlag):
    """What happened at a cycle (TunerStatus.events)."""

    NONE = 0
    RESET = 1
    REJECTED = 2
    PAUSED = 4
    DEVICE_OVERRIDE = 8
    APPROVED = 16
    KNOWLEDGE_MISSING = 32
    FAILURE = 64
    INVALID = 128
    SOURCE_SWITCH = 256


class CycleHandler:
    """The per-cycle handling shared by the node and the replay (module docstring)."""

    def __init__(self, loop: TuningLoop) -> None:
        self.loop = loop
        self.paused = False
        self.reset_requested = False

    def begin(self, sample: FeatureSample, device: np.ndarray | None = None) -> tuple[Step | Decision, Event]:
        """Start handling ``sample``; ``device``: the impedance the device says it ran the cycle
        with (None: unknown). Returns the loop's step to `finish` (with the knowledge values its
        ``query`` asks for), or, while paused, the final decision; and the cycle's events so far."""
        loop = self.loop
        events = Event.NONE
        if device is not None and not np.array_equal(device, loop.current):
            loop.current = np.asarray(device, dtype=np.float64).copy()
            events |= Event.DEVICE_OVERRIDE
        if self.reset_requested:
            self.reset_requested = False
            loop.reset()
            events |= Event.RESET
        if sample.invalid:
            return loop.skip(sample), events | Event.INVALID
        if self.paused:
            return loop.hold(sample, PAUSED_NOTE), events | Event.PAUSED
        return loop.observe(sample), events

    def finish(self, step: Step, values: np.ndarray | None) -> Decision:
        return self.loop.finish(step, values)

    def reject(self, decision: Decision) -> Decision:
        return self.loop.reject(decision)
