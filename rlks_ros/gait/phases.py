"""The phase machine of the knee's finite-state impedance controller (FS-IC, paper Sec. VII-C).

One rule for both sides of the device contract: the simulated knee's controller switches its
impedance with it (`sim_nodes.prosthesis.walker`), as does the Open Source Leg adapter
(`rlks_ros.nodes.osl`, the rules as its state machine's criteria), and the gait-cycle node detects
the phases of a device that streams its joint angle and load but not its phase
(`rlks_ros.gait.stream`), with the thresholds of an Open Source Leg style controller: load and
knee angle/velocity, with hysteresis and a minimum time in each phase.

Phase switching rules (theta = knee flexion, omega its rate, load = filtered vertical
ground reaction on the prosthetic foot as a fraction of body weight):

- SWE/SWF -> STF (heel strike): load above `load_on` for `load_hold_s`, after at least
  `min_swing_s` of swing, with the knee extended below `strike_max_rad` (a contact of a
  flexed leg is a toe scuff, not a heel strike). A strike from SWF skips SWE (reported as
  a missing phase).
- STF -> STE: the knee stops flexing (omega < -`omega_switch`) after `min_time_s[STF]`.
- STE -> SWF: the knee flexes `reflex_rad` beyond its STE minimum (pre-swing) or the foot
  unloads (load below `load_off`), after `min_time_s[STE]`.
- SWF -> SWE: the knee stops flexing (omega < -`omega_switch`) with the foot unloaded
  (load below `load_off` held for `load_hold_s`), after `min_time_s[SWF]`.

Why the hysteresis (two load thresholds, hold time) and minimum phase times: the contact
force of a rigid-contact solver flickers, and a switch on a single sample makes the phase
machine chatter (seen in the first prototype).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rlks_ros.contract import Phase


@dataclass(frozen=True)
class PhaseMachineConfig:
    """Switching thresholds of the phase machine."""

    load_on: float = 0.15
    """Heel-strike threshold on the prosthetic foot load, fraction of body weight."""
    load_off: float = 0.05
    """Unloaded (toe-off) threshold, fraction of body weight."""
    load_hold_s: float = 0.01
    """Time the load must stay past a threshold before it counts, s."""
    load_filter_s: float = 0.005
    """Time constant of the first-order low-pass filter on the load signal, s."""
    omega_switch: float = 0.1
    """Knee velocity that counts as 'stopped flexing', rad/s."""
    reflex_rad: float = float(np.deg2rad(3.0))
    """Knee flexion beyond the STE minimum that starts pre-swing (STE -> SWF), rad."""
    min_time_s: tuple[float, float, float, float] = field(default=(0.04, 0.05, 0.08, 0.04))
    """Minimum time in each phase (STF, STE, SWF, SWE) before it may end, s."""
    min_swing_s: float = 0.3
    """Minimum time from the end of stance (STE -> SWF) to the next heel strike, s."""
    strike_max_rad: float = float(np.deg2rad(30.0))
    """Largest knee flexion at which a foot contact counts as a heel strike, rad."""
    torque_limit_nm: float = 250.0
    """Prosthetic knee torque limit (actuator saturation), N m."""


_STF, _STE, _SWF, _SWE = Phase.STF, Phase.STE, Phase.SWF, Phase.SWE  # (an enum's attribute is slow)

TRANSITIONS: dict[Phase, tuple[Phase, ...]] = {
    Phase.STF: (Phase.STE,),
    Phase.STE: (Phase.SWF,),
    Phase.SWF: (Phase.STF, Phase.SWE),
    Phase.SWE: (Phase.STF,),
}
"""The phases each phase may switch to, in the order their rules are tried (a heel strike in SWF
wins over SWF -> SWE)."""


class PhaseMachine:
    """Stateful phase switching; `update` is called once per simulation step.

    `update` is `observe` (take the step's sensor values), then `may_switch` for each transition out
    of the current phase (`TRANSITIONS`, in order) and `switch` to the first one whose rule holds. A
    controller with a state machine of its own (the Open Source Leg adapter, `rlks_ros.nodes.osl`)
    calls the three itself, with `may_switch` as its transitions' criteria and `switch` on entering
    a phase: the same rules, one definition.
    """

    def __init__(self, config: PhaseMachineConfig, dt: float) -> None:
        self.config = config
        self.dt = dt
        self._alpha = dt / (config.load_filter_s + dt)
        self.reset(Phase.SWE)

    def reset(self, phase: Phase) -> None:
        self.phase = phase
        self.time_in_phase = 0.0
        self.time_since_stance = 1.0
        self.load = 0.0
        self._on_time = 0.0
        self._off_time = 0.0
        self._ste_min = np.inf
        self._theta = 0.0
        self._omega = 0.0

    def observe(self, theta: float, omega: float, raw_load: float) -> None:
        """Take one step's knee angle, its rate and the raw load (fraction of body weight): filter
        the load, count the hold times and the time in the phase, track the STE minimum."""
        c, dt = self.config, self.dt
        load = self.load + self._alpha * (raw_load - self.load)
        self.load = load
        self._on_time = self._on_time + dt if load > c.load_on else 0.0
        self._off_time = self._off_time + dt if load < c.load_off else 0.0
        self.time_in_phase += dt
        self.time_since_stance += dt
        self._theta, self._omega = theta, omega
        if self.phase == _STE and theta < self._ste_min:  # min(ste_min, theta)
            self._ste_min = theta

    def may_switch(self, to: Phase) -> bool:
        """Whether the rule of the transition from the current phase to ``to`` holds at the last
        observed step (module docstring); False for a transition the rules do not have."""
        c = self.config
        ph, theta, omega = self.phase, self._theta, self._omega
        if to not in TRANSITIONS[ph]:
            return False
        ready = self.time_in_phase >= c.min_time_s[ph]
        unloaded = self._off_time >= c.load_hold_s
        if to == _STF:  # heel strike, from SWE (after its minimum time) or SWF
            return (self._on_time >= c.load_hold_s and self.time_since_stance >= c.min_swing_s
                    and theta < c.strike_max_rad and (ph == _SWF or ready))
        if to == _SWE:
            return ready and unloaded and omega < -c.omega_switch
        if to == _STE:
            return ready and omega < -c.omega_switch
        return ready and (theta > self._ste_min + c.reflex_rad or unloaded)  # STE -> SWF

    def switch(self, to: Phase) -> None:
        """Enter ``to``: its time from 0 (and the swing's, leaving stance)."""
        if self.phase == _STE:
            self.time_since_stance = 0.0
        self.phase = to
        self.time_in_phase = 0.0
        self._ste_min = np.inf

    def update(self, theta: float, omega: float, raw_load: float) -> tuple[Phase, bool]:
        """Advance by one step; return (phase, heel_strike) for the coming step."""
        self.observe(theta, omega, raw_load)
        for to in TRANSITIONS[self.phase]:
            if self.may_switch(to):
                self.switch(to)
                return self.phase, to == _STF
        return self.phase, False
