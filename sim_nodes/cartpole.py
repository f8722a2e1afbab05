"""The cart-pole with a continuous force, as in Si & Wang (2001) and the RL-KS paper (VII-B).

State x = [theta (rad), theta_dot (rad/s), x (m), x_dot (m/s)], in the paper's order.
Action u in [-1, 1]; the force on the cart is `force_mag * u` (N). Classic Barto-Sutton-Anderson
dynamics with cart and pole friction, integrated with RK4 at dt = 0.02 s.
A trial fails when |theta| > 12 deg or |x| > 2.4 m (reward -1, terminated); it succeeds when it
lasts `max_steps` steps (truncated, default 6000 = 120 s). Otherwise the reward is 0: the stage
cost of the paper's convention is R = -reward (1 on failure, else 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["CartPoleParams", "ContinuousCartPoleEnv", "FAILURE_BOUNDS", "STATE_SCALE", "step_dynamics"]

FAILURE_BOUNDS = (math.radians(12.0), math.inf, 2.4, math.inf)
"""|theta| (rad), |theta_dot|, |x| (m), |x_dot| beyond which a trial fails."""
STATE_SCALE = (math.radians(12.0), math.radians(120.0), 2.4, 1.5)
"""Si & Wang's input normalisation for the networks: [12 deg, 120 deg/s, 2.4 m, 1.5 m/s]."""


@dataclass(frozen=True)
class CartPoleParams:
    """Plant constants (SI units); defaults from Si & Wang's cart-pole."""

    half_pole_length: float = 0.5
    """l, half the pole length (m). The transfer experiments change it (0.3 .. 0.7 m)."""
    gravity: float = 9.8
    """g (m/s^2)."""
    cart_mass: float = 1.0
    """m_c (kg)."""
    pole_mass: float = 0.1
    """m_p (kg)."""
    cart_friction: float = 5e-4
    """mu_c, Coulomb friction of the cart on the track (N, times sign of x_dot)."""
    pole_friction: float = 2e-6
    """mu_p, viscous friction of the pole on the cart (N m s)."""
    force_mag: float = 10.0
    """Force per unit action (N)."""
    dt: float = 0.02
    """Integration step (s)."""

    def __post_init__(self) -> None:
        for name in ("half_pole_length", "gravity", "cart_mass", "pole_mass", "force_mag", "dt"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"CartPoleParams.{name} = {v!r} is not allowed: it must be > 0")
        if not 0.05 <= self.half_pole_length <= 5.0:
            raise ValueError(f"half_pole_length = {self.half_pole_length!r} m is not allowed: "
                             "it must lie in [0.05, 5.0] m")


def _deriv(p: CartPoleParams, th: float, thd: float, xd: float, force: float) -> tuple[float, float]:
    total = p.cart_mass + p.pole_mass
    s, c = math.sin(th), math.cos(th)
    sgn = (xd > 0) - (xd < 0)
    tmp = (-force - p.pole_mass * p.half_pole_length * thd * thd * s + p.cart_friction * sgn) / total
    thdd = (p.gravity * s + c * tmp - p.pole_friction * thd / (p.pole_mass * p.half_pole_length)) / (
        p.half_pole_length * (4.0 / 3.0 - p.pole_mass * c * c / total))
    xdd = (force + p.pole_mass * p.half_pole_length * (thd * thd * s - thdd * c)
           - p.cart_friction * sgn) / total
    return thdd, xdd


def step_dynamics(p: CartPoleParams, state: tuple[float, float, float, float],
                  force: float) -> tuple[float, float, float, float]:
    """One RK4 step of dt with a constant force (N)."""
    th, thd, x, xd = state
    h = p.dt
    a1, b1 = _deriv(p, th, thd, xd, force)
    k1 = (thd, a1, xd, b1)
    a2, b2 = _deriv(p, th + 0.5 * h * k1[0], thd + 0.5 * h * k1[1], xd + 0.5 * h * k1[3], force)
    k2 = (thd + 0.5 * h * a1, a2, xd + 0.5 * h * b1, b2)
    a3, b3 = _deriv(p, th + 0.5 * h * k2[0], thd + 0.5 * h * k2[1], xd + 0.5 * h * k2[3], force)
    k3 = (thd + 0.5 * h * a2, a3, xd + 0.5 * h * b2, b3)
    a4, b4 = _deriv(p, th + h * k3[0], thd + h * k3[1], xd + h * k3[3], force)
    k4 = (thd + h * a3, a4, xd + h * b3, b4)
    return tuple(s + h / 6.0 * (q1 + 2 * q2 + 2 * q3 + q4)  # type: ignore[return-value]
                 for s, q1, q2, q3, q4 in zip(state, k1, k2, k3, k4, strict=True))


class ContinuousCartPoleEnv(gym.Env[np.ndarray, np.ndarray]):
    """Gymnasium cart-pole with a continuous force and a `half_pole_length` parameter (m).

    reset(options=) accepts ``initial_angle`` (rad; the rest of the state 0) or
    ``initial_state`` (4 values); by default theta_0 ~ U(-5.7 deg, 5.7 deg), the rest 0.
    info carries ``cost`` (the paper's stage cost) and ``failed``.
    """

    metadata = {"render_modes": []}

    def __init__(self, half_pole_length: float = 0.5, max_steps: int = 6000,
                 init_angle_range: float = math.radians(5.7), params: CartPoleParams | None = None,
                 render_mode: str | None = None) -> None:
        base = params if params is not None else CartPoleParams()
        self.params = replace(base, half_pole_length=float(half_pole_length))
        if max_steps < 1:
            raise ValueError(f"max_steps = {max_steps!r} is not allowed: it must be >= 1")
        if not 0.0 <= init_angle_range < FAILURE_BOUNDS[0]:
            raise ValueError(f"init_angle_range = {init_angle_range!r} rad is not allowed: "
                             f"it must lie in [0, {FAILURE_BOUNDS[0]:.4f})")
        self.max_steps = int(max_steps)
        self.init_angle_range = float(init_angle_range)
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64)
        # generous finite bounds: a trial ends long before a state could leave them
        high = np.array([2 * FAILURE_BOUNDS[0] + 1.0, 50.0, 2 * FAILURE_BOUNDS[2] + 1.0, 50.0])
        self.observation_space = spaces.Box(-high, high, dtype=np.float64)
        self._state = (0.0, 0.0, 0.0, 0.0)
        self._t = 0

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        if "initial_state" in options:
            st = np.asarray(options["initial_state"], dtype=np.float64)
            if st.shape != (4,) or not np.all(np.isfinite(st)):
                raise ValueError(f"initial_state = {options['initial_state']!r}: expected 4 finite "
                                 "values [theta rad, theta_dot rad/s, x m, x_dot m/s]")
            self._state = tuple(float(v) for v in st)  # type: ignore[assignment]
        elif "initial_angle" in options:
            a = float(options["initial_angle"])
            if not abs(a) < FAILURE_BOUNDS[0]:
                raise ValueError(f"initial_angle = {a!r} rad is not allowed: |angle| must be "
                                 f"< {FAILURE_BOUNDS[0]:.4f} rad (12 deg)")
            self._state = (a, 0.0, 0.0, 0.0)
        else:
            a = float(self.np_random.uniform(-self.init_angle_range, self.init_angle_range))
            self._state = (a, 0.0, 0.0, 0.0)
        self._t = 0
        return np.array(self._state), {"cost": 0.0, "failed": False}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        u = float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        if not math.isfinite(u):
            raise ValueError(f"action = {action!r} is not allowed: it must be finite")
        u = min(1.0, max(-1.0, u))
        self._state = step_dynamics(self.params, self._state, self.params.force_mag * u)
        self._t += 1
        th, _, x, _ = self._state
        failed = abs(th) > FAILURE_BOUNDS[0] or abs(x) > FAILURE_BOUNDS[2]
        truncated = (not failed) and self._t >= self.max_steps
        cost = 1.0 if failed else 0.0
        return np.array(self._state), -cost, failed, truncated, {"cost": cost, "failed": failed}
