"""PyBullet planar human-prosthesis walker with a finite-state impedance-controlled knee.

The plant is built so that the prosthetic knee carries the body in stance and the gait
timing follows events, not a fixed clock (the first version of this walker had neither;
see the package README for the measurements behind each choice):

- Pelvis: guided forward by a stiff treadmill-like harness (x), free vertically under
  gravity (z), pitch locked (a perfect trunk stabiliser). With x guided and the foot on
  the ground, single stance has one free degree of freedom, the pelvis height, and the
  prosthetic knee is what holds it up: body weight flexes the knee and the stance
  impedance decides how much (a knee with zero stance stiffness buckles).
- Prosthetic leg: full physical leg with heel and toe contact spheres. The hip is torque
  driven by a PD on the thigh angle whose gains depend on what the leg is doing: stiff
  in swing (the normative thigh pattern), compliant while the foot carries weight (so the
  hip does not prescribe the stance knee angle), and moderately stiff when it is the
  trailing leg after the intact heel strike (it pulls the thigh forward against the
  stance-extension impedance: pre-swing). The prosthetic ankle is a PD on its pattern,
  compliant in stance. The knee is the impedance T = K (theta - theta_e) + B omega.
- Intact leg: a kinematic limb (stiff PD on the normative hip, knee and ankle patterns;
  its masses move with it) whose ground support is a compliant telescopic leg acting
  vertically on the pelvis (a spring-damper whose rest length is the pattern's
  hip-to-ground reach, active from late swing to toe-off). It carries the body in its own
  stance and in double support shares the load by compliance, so weight moves onto the
  prosthesis at the rate the intact leg unloads, and off it when the intact leg lands.
- Clock: the patterns are indexed by one event-driven phase variable. It restarts at
  every prosthetic heel strike (and holds the heel-strike pose if the strike is late),
  and in terminal swing it advances at a rate that falls as the prosthetic knee is still
  flexed (the subject waits for the knee to extend before committing to the step). Heel
  strike, toe-off and the knee's own velocity reversals define the phase boundaries, so
  the phase durations follow the knee's dynamics.
- Body weight: the human segment masses scale with body weight; no controller gain or
  contact parameter does (the prosthesis masses are fixed hardware). A heavier subject
  loads the same knee more, which is what moves the target-meeting impedance.

One `run_cycle` call simulates from one prosthetic heel strike to the next. The state is
kept between calls, so consecutive cycles continue walking; `reset` starts over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rlks_ros.contract import N_PHASES, Phase, validate_impedance
from rlks_ros.gait.features import cycle_features
from rlks_ros.gait.phases import PhaseMachine, PhaseMachineConfig
from sim_nodes.prosthesis._pybullet import pb
from sim_nodes.prosthesis.body import (
    GRAVITY,
    BodyConfig,
    WalkerHandles,
    build_walker,
    validate_body_weight,
)
from sim_nodes.prosthesis.trajectories import GaitPatternConfig, NormativeGait

_FATAL = ("fall", "buckle", "non_finite", "timeout")


@dataclass(frozen=True)
class StrideVariability:
    """Stride-to-stride variation of the human side of the walker: a person's strides, not noise
    added to the features. Martin, Villarreal and Gregg (J. Biomech. 49(14), 2016) describe each
    step's joint curves as low-order Fourier series whose coefficients vary from step to step with
    normal distributions; here each stride draws, independently and normally, the terms that carry
    most of that variation: its cadence (the pattern clock's rate), the thigh pattern's excursion
    and mean, the intact knee's excursion, and the prosthetic side's hip effort in stance and
    pre-swing. The variation passes through the plant's dynamics to the prosthetic knee's
    features, as a person's would.

    Every SD below is the "typical" one (``level`` 1, calibrated at the prescribed impedance of
    the source subject so that the peak angles vary by up to about 1 deg and the durations by about
    10-20 ms from stride to stride, while at twice the level the subject still walks; the plant's
    README gives the SDs measured per feature and level, `sim_nodes.prosthesis.variability`
    measures them); ``level`` scales them all. ``level`` 0 is the deterministic plant, bit for bit."""

    level: float = 0.0
    """0: no variation (the deterministic plant); 1: typical; 2: twice typical."""
    seed: int = 0
    """Seed of the strides: the same seed gives the same strides."""
    cadence_sd: float = 0.008
    """Relative SD of the pattern clock's rate (stride duration)."""
    thigh_amplitude_sd: float = 0.06
    """Relative SD of the thigh pattern's excursion around its mean (both hips)."""
    thigh_offset_sd_rad: float = 0.009
    """SD of a shift of the thigh pattern (both hips), rad (about 0.5 deg)."""
    knee_amplitude_sd: float = 0.15
    """Relative SD of the intact knee pattern's excursion."""
    hip_effort_sd: float = 0.15
    """Relative SD of the prosthetic-side hip gains in stance and pre-swing."""
    knee_noise_rad: float = 0.0
    """Measurement noise: SD of white noise on every knee-angle sample the features are computed
    from, rad (a separate option, not scaled by ``level``)."""

    def __post_init__(self) -> None:
        for name in ("level", "cadence_sd", "thigh_amplitude_sd", "thigh_offset_sd_rad",
                     "knee_amplitude_sd", "hip_effort_sd", "knee_noise_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"StrideVariability.{name} = {v!r} is not allowed: a finite value >= 0")
        if self.level > 5:
            raise ValueError(f"StrideVariability.level = {self.level!r} is not allowed: 0 .. 5")


@dataclass(frozen=True)
class WalkerConfig:
    """Simulation and human-model settings of the walker.

    Every gain here is an absolute value (N m/rad, N/m, ...): none scales with body
    weight, so a heavier subject loads the same controllers (and the prosthesis) more.
    """

    dt: float = 1.0 / 500.0
    """Physics time step, s (part of the plant's definition: features are not dt-converged)."""
    solver_iterations: int = 50
    """PyBullet constraint solver iterations per step."""
    friction: float = 1.0
    """Prosthetic foot-ground lateral friction coefficient."""
    contact_stiffness: float = 1.05e5
    """Prosthetic foot-ground contact stiffness, N/m (compliant, like the lab's
    Hunt-Crossley spheres; 0 = PyBullet's rigid contact)."""
    contact_damping: float = 2.1e3
    """Prosthetic foot-ground contact damping, N s/m."""
    speed_mps: float = 1.28
    """Treadmill speed, m/s: the stance progression the patterns imply."""
    harness_kp: float = 2.0e4
    """Horizontal harness stiffness toward a point moving at `speed_mps`, N/m."""
    harness_kd: float = 2.0e3
    """Horizontal harness damping relative to `speed_mps`, N s/m."""
    hip_kp_swing: float = 1500.0
    """Hip PD stiffness on the thigh angle in swing (both legs), N m/rad."""
    hip_kd_swing: float = 30.0
    """Hip PD damping in swing (both legs), N m s/rad."""
    hip_kp_stance: float = 100.0
    """Prosthetic-side hip stiffness while its foot carries weight, N m/rad."""
    hip_kd_stance: float = 10.0
    """Prosthetic-side hip damping while its foot carries weight, N m s/rad."""
    hip_kp_preswing: float = 300.0
    """Prosthetic-side hip stiffness while it is the trailing leg (after the intact heel
    strike, foot still loaded), N m/rad."""
    hip_kd_preswing: float = 15.0
    """Prosthetic-side hip damping while trailing, N m s/rad."""
    stance_load_full: float = 0.3
    """Foot load (fraction of body weight) from which the prosthetic hip and ankle use
    their stance (or pre-swing) gains; below it they blend linearly toward swing gains."""
    trail_ramp_s: float = 0.05
    """After the intact heel strike the prosthetic hip and ankle move from stance to
    pre-swing gains over this time, s."""
    hip_torque_limit_nm: float = 300.0
    """Hip actuator torque limit, N m."""
    knee_kp: float = 1400.0
    """Intact-knee PD stiffness, N m/rad."""
    knee_kd: float = 21.0
    """Intact-knee PD damping, N m s/rad."""
    ankle_kp: float = 420.0
    """Intact-ankle PD stiffness, N m/rad."""
    ankle_kd: float = 3.5
    """Intact-ankle PD damping, N m s/rad."""
    prosthetic_ankle_kp: float = 100.0
    """Prosthetic-ankle PD stiffness (a powered ankle following its pattern) in swing,
    N m/rad."""
    prosthetic_ankle_kd: float = 1.0
    """Prosthetic-ankle PD damping in swing, N m s/rad."""
    prosthetic_ankle_kp_stance: float = 150.0
    """Prosthetic-ankle PD stiffness while its foot carries weight, N m/rad."""
    prosthetic_ankle_kd_stance: float = 3.5
    """Prosthetic-ankle PD damping while its foot carries weight, N m s/rad."""
    prosthetic_ankle_kp_preswing: float = 30.0
    """Prosthetic-ankle PD stiffness while trailing (lets the leg unload), N m/rad."""
    prosthetic_ankle_kd_preswing: float = 1.0
    """Prosthetic-ankle PD damping while trailing, N m s/rad."""
    intact_support_stiffness: float = 4.0e4
    """Stiffness of the intact leg's telescopic ground support, N/m."""
    intact_support_damping: float = 3.0
    """Hunt-Crossley damping of the intact leg's ground support, s/m: the force is
    k d (1 + c dd/dt) for compression d (like the lab's contact spheres)."""
    intact_support_preload_m: float = 0.008
    """Rest length of the intact support above the pattern's reach, m (about its static
    compression at the source body weight, so the loaded leg has the pattern's length)."""
    intact_support_window: tuple[float, float] = (0.88, 0.65)
    """Intact-cycle fractions (from, to) in which its support may carry weight: terminal
    swing through stance to toe-off (it never catches the body in mid-swing). The leg
    lands when its reach meets the pelvis, so the landing is soft."""
    ready_window: float = 0.85
    """Cycle fraction from which the clock waits for the prosthetic knee to extend; the
    rate falls linearly from 1 at `ready_rad[0]` of knee flexion to 0 at `ready_rad[1]`
    (1.0 = a plain clock)."""
    ready_rad: tuple[float, float] = (0.0, float(np.deg2rad(20.0)))
    """Knee flexion range over which the terminal-swing clock rate falls from 1 to 0, rad."""
    ready_min_rate: float = 0.2
    """Lowest terminal-swing clock rate (the subject never stops completely)."""
    clock_hold: bool = True
    """At the end of the pattern without a heel strike: hold the heel-strike pose (True)
    or run the pattern on periodically (False)."""
    knee_limit_rad: tuple[float, float] = (0.0, float(np.deg2rad(120.0)))
    """Prosthetic knee mechanical range (hyperextension stop at 0), rad."""
    buckle_rad: float = float(np.deg2rad(50.0))
    """Prosthetic knee flexion in stance (STF, STE) beyond which the knee has buckled, rad."""
    fall_height_m: float = 0.72
    """A pelvis lower than this (standing ~0.98 m) is a fall, m."""
    max_cycle_s: float = 1.8
    """A gait cycle without a heel strike by then is a failure, s."""
    clearance_until: float = 0.85
    """Mid-swing foot clearance is checked from 0.05 s after lift-off until the clock
    reaches this cycle fraction (afterwards the foot is lowered to the ground)."""
    start_phase: float = 0.8
    """Cycle fraction of the prosthetic leg at reset (terminal swing)."""
    warmup_cycles: int = 2
    """Full gait cycles simulated by reset() after the first heel strike."""
    reference_knee: bool = False
    """Diagnostic: drive the prosthetic knee like the intact one (normative PD tracking),
    ignoring the impedance; shows the gait the rest of the model produces."""
    gait: GaitPatternConfig = field(default_factory=GaitPatternConfig)
    """Normative trajectories of the hips and the intact leg."""
    body: BodyConfig = field(default_factory=BodyConfig)
    """Segment geometry and mass scaling."""
    phase: PhaseMachineConfig = field(default_factory=PhaseMachineConfig)
    """Phase switching rules of the impedance controller."""
    variability: StrideVariability = field(default_factory=StrideVariability)
    """Stride-to-stride variation of the subject (default none)."""


@dataclass(frozen=True)
class GaitCycleResult:
    """One gait cycle, prosthetic heel strike to the next.

    `features[i] = [peak angle rad, duration s]` for phase i (STF, STE, SWF, SWE);
    always finite: a phase that did not occur has zeros there and `present[i]` False.
    """

    time_s: NDArray[np.float64]
    """Sample times from the cycle's heel strike, s."""
    knee_angle_rad: NDArray[np.float64]
    """Prosthetic knee flexion, rad (flexion positive)."""
    knee_torque_nm: NDArray[np.float64]
    """Applied prosthetic knee extension torque T (after the limit), N m."""
    phase: NDArray[np.int64]
    """Active phase index per sample."""
    foot_load_bw: NDArray[np.float64]
    """Filtered vertical load on the prosthetic foot, fraction of body weight."""
    pelvis_height_m: NDArray[np.float64]
    """Pelvis (hip joint) height above the ground, m."""
    clock_phase: NDArray[np.float64]
    """Phase of the event-driven clock that indexes the patterns (0 at the cycle's heel
    strike, 1 = end of the pattern; it holds at 1 while a late heel strike is awaited)."""
    phase_sequence: tuple[tuple[str, float, float], ...]
    """(phase name, start s, end s) of each phase segment in order."""
    features: NDArray[np.float64]
    present: NDArray[np.bool_]
    duration_s: float
    """Cycle duration, s."""
    failed: bool
    reason: str
    """'' when not failed; otherwise fall, buckle (stance knee flexed past buckle_rad),
    timeout, missing_phase:<names>, phase_order, non_finite, or fallen_earlier:<reason>
    (the walker failed in an earlier cycle or during reset's warm-up and needs a reset)."""
    min_swing_clearance_m: float
    """Lowest prosthetic-foot point in mid-swing, m (0 when the foot touched the ground:
    a scuff)."""
    torque_saturation_fraction: float
    """Fraction of samples with the knee torque on its limit."""
    intact_load_bw: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    """Filtered vertical load on the intact leg, fraction of body weight."""
    knee_velocity_rad_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    """Prosthetic knee flexion rate, rad/s (what the phase machine sees)."""
    foot_force_n: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    """Vertical contact force on the prosthetic foot, N, unfiltered (a load cell's signal)."""
    strike: tuple[float, float, float] | None = None
    """(knee flexion rad, its rate rad/s, foot force N) at the heel strike that ended the cycle: the
    first sample of the next cycle, which a stream needs to close this one (None: no heel strike,
    the cycle failed)."""


class ProsthesisWalker:
    """The gait simulator. Deterministic: the same calls give bitwise the same results."""

    cycles_simulated = 0
    """Gait cycles every walker of this process has simulated (warm-up cycles included): the work
    a sweep's plant-time floor counts."""

    def __init__(
        self,
        body_weight: float = 0.10,
        config: WalkerConfig | None = None,
        gui: bool = False,
    ) -> None:
        self.config = config or WalkerConfig()
        self.body_weight = validate_body_weight(body_weight)
        self._gait = NormativeGait(self.config.gait)
        self._tables = self._gait.tables(self.config.dt)
        self._n = self._tables.steps_per_cycle
        self._half = self._n // 2
        # Rest length of the intact leg's support along its pattern: the pattern's
        # hip-to-ground reach plus the preload compression.
        self._reach = self._reach_of(self._tables.position)
        var = self.config.variability
        # its own stream of the seed (a caller may draw other things, e.g. a start, from the same seed)
        self._strides = (np.random.default_rng(np.random.SeedSequence([var.seed, 0x57])) if var.level > 0
                         or var.knee_noise_rad > 0 else None)
        self.gui = gui
        self._client = pb.connect(pb.GUI if gui else pb.DIRECT)
        self._h: WalkerHandles | None = None
        self._impedance: NDArray[np.float64] | None = None

    # ------------------------------------------------------------------ life cycle
    def close(self) -> None:
        if getattr(self, "_client", -1) >= 0:
            try:
                pb.disconnect(physicsClientId=self._client)
            except pb.error:
                pass
            self._client = -1

    def __del__(self) -> None:
        self.close()

    @property
    def weight_n(self) -> float:
        """The subject's weight (the whole walker's), N: the unit of the foot's load."""
        return float(self._mg)

    def set_body_weight(self, body_weight: float) -> None:
        """Change the subject; takes effect at the next reset()."""
        self.body_weight = validate_body_weight(body_weight)

    @property
    def total_mass_kg(self) -> float:
        """Total mass of the walker (human segments and prosthesis), kg."""
        if self._h is not None:
            return float(self._h.masses_kg["total"])
        b = self.config.body
        m = b.total_mass(self.body_weight)
        if b.prosthesis_mass_fixed:
            src = b.total_mass(b.source_body_weight)
            m += (src - m) * (b.frac_shank + b.frac_foot)
        return m

    def reset(self, impedance: ArrayLike, warmup_cycles: int | None = None) -> None:
        """Rebuild the world, start in terminal swing and walk to a prosthetic heel strike,
        then `warmup_cycles` (default config.warmup_cycles) more cycles with `impedance`."""
        imp = validate_impedance(impedance)
        c = self.config
        cid = self._client
        pb.resetSimulation(physicsClientId=cid)
        pb.setGravity(0, 0, -GRAVITY, physicsClientId=cid)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=c.dt, numSolverIterations=c.solver_iterations,
            deterministicOverlappingPairs=1, physicsClientId=cid,
        )
        h = build_walker(cid, c.body, self.body_weight, hip_z_m=0.0)
        self._h = h
        foot = h.feet[0]
        pb.changeDynamics(h.body, foot, lateralFriction=c.friction, physicsClientId=cid)
        if c.contact_stiffness > 0:
            pb.changeDynamics(h.body, foot, contactStiffness=c.contact_stiffness,
                              contactDamping=c.contact_damping, physicsClientId=cid)
        # The intact foot is supported by its telescopic leg model, not by collision.
        pb.setCollisionFilterPair(h.body, h.ground, h.feet[1], -1, 0, physicsClientId=cid)
        pb.changeDynamics(h.ground, -1, lateralFriction=c.friction, physicsClientId=cid)
        pb.changeDynamics(h.body, h.knees[0], jointLowerLimit=c.knee_limit_rad[0],
                          jointUpperLimit=c.knee_limit_rad[1], physicsClientId=cid)
        self._mg = h.masses_kg["total"] * GRAVITY
        # Joint order used below: x, z, hip R, hip L, knee R, knee L, ankle R, ankle L
        # (R = prosthetic). Every joint is torque driven (x by the harness, z by the
        # intact support): PyBullet's default velocity motors are switched off.
        self._joints = [h.x_slider, h.z_slider, *h.hips, *h.knees, *h.ankles]
        pb.setJointMotorControlArray(
            h.body, self._joints, pb.VELOCITY_CONTROL,
            forces=[0.0] * len(self._joints), physicsClientId=cid,
        )
        self._ph = float(round(c.start_phase * self._n) % self._n)
        self._steps = 0
        self._load_f = [0.0, 0.0]
        self._trail_on = False
        self._trail = 0.0

        self._l_swing = 1.0
        self._set_initial_pose()
        self._pm = PhaseMachine(c.phase, c.dt)
        self._pm.reset(Phase.SWE)
        self._pm.time_since_stance = 1.0
        self._fallen = False
        self._fall_reason = ""
        self._strike_pending = False
        self._impedance = imp
        # Walk into the first heel strike with the knee on the normative trajectory, so the
        # start-up transient does not depend on the impedance; then settle with it.
        self._simulate_cycle(imp, record=False, reference_knee=True)
        n_warm = c.warmup_cycles if warmup_cycles is None else int(warmup_cycles)
        for _ in range(n_warm):
            self._simulate_cycle(imp, record=False)

    def _set_initial_pose(self) -> None:
        h, c, tab = self._h, self.config, self._tables
        assert h is not None
        k = int(self._ph)
        rows = (k, (k + self._half) % self._n)
        q = tab.position[rows[0]]
        lowest = self._foot_lowest(q[0], q[1], q[3])
        pelvis_z = max(-lowest, self._reach[rows[1]] - c.intact_support_preload_m) + 1e-3
        cid = self._client
        pb.resetJointState(h.body, h.x_slider, 0.0, c.speed_mps, physicsClientId=cid)
        pb.resetJointState(h.body, h.z_slider, pelvis_z, 0.0, physicsClientId=cid)
        for side in (0, 1):
            q, qd = tab.position[rows[side]], tab.velocity[rows[side]]
            cols = (0, 1, 3 if side == 0 else 2)
            for j, joint in zip(cols, (h.hips[side], h.knees[side], h.ankles[side]), strict=True):
                pb.resetJointState(h.body, joint, float(q[j]), float(qd[j]), physicsClientId=cid)

    def _reach_of(self, position: NDArray[np.float64]) -> list[float]:
        pre = self.config.intact_support_preload_m
        return [pre - self._foot_lowest(float(r[0]), float(r[1]), float(r[2])) for r in position]

    def _stride(self) -> tuple[NDArray[np.float64], NDArray[np.float64], list[float], float, float]:
        """This stride's pattern tables, intact-support reach, clock-rate factor and hip-effort
        factor (`StrideVariability`); the normative ones, unchanged, without variation."""
        tab, var = self._tables, self.config.variability
        if self._strides is None or var.level == 0:
            return tab.position, tab.velocity, self._reach, 1.0, 1.0
        z = self._strides.standard_normal(5) * var.level
        cad = max(0.5, 1.0 + var.cadence_sd * z[0])
        a_thigh, a_knee = 1.0 + var.thigh_amplitude_sd * z[1], 1.0 + var.knee_amplitude_sd * z[3]
        pos, vel = tab.position.copy(), tab.velocity.copy()
        mean = tab.position.mean(axis=0)
        pos[:, 0] = mean[0] + a_thigh * (tab.position[:, 0] - mean[0]) + var.thigh_offset_sd_rad * z[2]
        vel[:, 0] *= a_thigh
        pos[:, 1] = mean[1] + a_knee * (tab.position[:, 1] - mean[1])
        vel[:, 1] *= a_knee
        vel *= cad  # the pattern runs at the stride's clock rate
        return pos, vel, self._reach_of(pos), cad, max(0.2, 1.0 + var.hip_effort_sd * z[4])

    def _foot_lowest(self, thigh: float, knee: float, ankle: float) -> float:
        """Lowest contact-sphere point relative to the hip, m (planar kinematics, pitch
        locked: the thigh angle is absolute)."""
        b = self.config.body
        shank = thigh - knee
        az = -b.thigh_length_m * math.cos(thigh) - b.shank_length_m * math.cos(shank)
        pitch = shank + ankle
        zc = -b.ankle_height_m + b.contact_radius_m
        s, co = math.sin(pitch), math.cos(pitch)
        return az + min(b.heel_x_m * s, b.toe_x_m * s) + zc * co - b.contact_radius_m

    # ------------------------------------------------------------------ simulation
    def run_cycle(self, impedance: ArrayLike) -> GaitCycleResult:
        """Simulate one gait cycle with `impedance` ((4, 3) [K, B, theta_e] per phase)."""
        imp = validate_impedance(impedance)
        if self._h is None:
            raise RuntimeError("call reset() before run_cycle()")
        self._impedance = imp
        return self._simulate_cycle(imp, record=True)

    def run_cycles(self, impedance: ArrayLike, n_cycles: int = 1) -> list[GaitCycleResult]:
        """Simulate `n_cycles` consecutive gait cycles with the same impedance."""
        if int(n_cycles) < 1:
            raise ValueError(f"n_cycles = {n_cycles!r} must be >= 1")
        return [self.run_cycle(impedance) for _ in range(int(n_cycles))]

    def _failure(self, reason: str) -> GaitCycleResult:
        z = np.zeros(0)
        return GaitCycleResult(
            time_s=z, knee_angle_rad=z, knee_torque_nm=z, phase=np.zeros(0, dtype=np.int64),
            foot_load_bw=z, pelvis_height_m=z, clock_phase=z,
            phase_sequence=(), features=np.zeros((N_PHASES, 2)),
            present=np.zeros(N_PHASES, dtype=bool), duration_s=0.0, failed=True,
            reason=reason, min_swing_clearance_m=0.0, torque_saturation_fraction=0.0,
        )

    def _simulate_cycle(
        self, imp: NDArray[np.float64], record: bool, reference_knee: bool = False
    ) -> GaitCycleResult:
        if self._fallen:
            return self._failure(f"fallen_earlier:{self._fall_reason}")
        ProsthesisWalker.cycles_simulated += 1
        h, c, pm = self._h, self.config, self._pm
        assert h is not None
        cid, body = self._client, h.body
        pos_tab, vel_tab, reach, cadence, effort = self._stride()
        n, half = self._n, self._half
        last = n - 1
        hold = c.clock_hold
        dt = c.dt
        v = c.speed_mps
        mg = self._mg
        # Controller gains (absolute, see WalkerConfig).
        kx, bx = c.harness_kp, c.harness_kd
        khw, bhw = c.hip_kp_swing, c.hip_kd_swing
        khs, bhs = c.hip_kp_stance * effort, c.hip_kd_stance * effort
        khp, bhp = c.hip_kp_preswing * effort, c.hip_kd_preswing * effort
        kaw, baw = c.prosthetic_ankle_kp, c.prosthetic_ankle_kd
        kas, bas = c.prosthetic_ankle_kp_stance, c.prosthetic_ankle_kd_stance
        kap, bap = c.prosthetic_ankle_kp_preswing, c.prosthetic_ankle_kd_preswing
        kk, bk = c.knee_kp, c.knee_kd
        ka, ba = c.ankle_kp, c.ankle_kd
        hip_lim = c.hip_torque_limit_nm
        tau_max = c.phase.torque_limit_nm
        inv_full = 1.0 / (c.stance_load_full * mg)
        ramp = dt / c.trail_ramp_s
        kv, hc = c.intact_support_stiffness, c.intact_support_damping
        v_on = round(c.intact_support_window[0] * n)
        v_off = round(c.intact_support_window[1] * n)
        ready_at = round(c.ready_window * n)
        ready_hi = c.ready_rad[1]
        ready_inv = 1.0 / (c.ready_rad[1] - c.ready_rad[0])
        ready_min = c.ready_min_rate
        clear_until = c.clearance_until * n
        buckle = c.buckle_rad
        alpha = dt / (c.phase.load_filter_s + dt)
        l_on, l_off = c.phase.load_on * mg, c.phase.load_off * mg
        l_min_swing = c.phase.min_swing_s
        load_off = c.phase.load_off
        foot_r = h.feet[0]
        ground = h.ground
        joints = self._joints
        imp_rows = [tuple(float(x) for x in imp[i]) for i in range(N_PHASES)]
        max_steps = round(c.max_cycle_s / dt)
        reference_knee = reference_knee or c.reference_knee
        foot_lowest = self._foot_lowest
        zero4 = (0.0, 0.0, 0.0, 0.0)
        # Recording: one tuple per step (theta, torque, phase, foot load, intact load, z, clock,
        # omega, raw foot force).
        rows: list[tuple[float, float, int, float, float, float, float, float, float]] = []
        row = rows.append
        clearance = math.inf
        lift_off_t = -1.0
        strike_at: tuple[float, float, float] | None = None
        saturated = 0
        reason = ""
        swing_started = False
        lf_r, lf_l = self._load_f
        tr = self._trail
        # The walker's step state, kept in locals in the loop and stored back after it.
        ph_f, steps, l_swing = self._ph, self._steps, self._l_swing
        trail_on, strike_pending = self._trail_on, self._strike_pending
        pm_update = pm.update
        swf = Phase.SWF
        getJointStates = pb.getJointStates
        getContactPoints = pb.getContactPoints
        setArray = pb.setJointMotorControlArray
        TORQUE = pb.TORQUE_CONTROL
        stepSimulation = pb.stepSimulation
        isfinite = math.isfinite
        fall_height = c.fall_height_m
        neg_hip_lim = -hip_lim
        # The Bullet calls take their arguments by position (keyword parsing costs about 1 us a call).
        for step in range(max_steps):
            st = getJointStates(body, joints, cid)
            sx, sz, shr, shl, skr, skl, sar, sal = st
            x, xd = sx[0], sx[1]
            z, zd = sz[0], sz[1]
            theta, omega = skr[0], skr[1]
            if not (isfinite(z) and isfinite(theta) and isfinite(omega)):
                reason = "non_finite"
                break
            if z < fall_height:
                reason = "fall"
                break
            k = int(ph_f)
            # Pattern rows: prosthetic leg at k, intact leg half a cycle on.
            if k < n:
                rr, vr = pos_tab[k], vel_tab[k]
                k2 = (k + half) % n
            elif hold:
                rr, vr = pos_tab[last], zero4
                k2 = (last + half) % n
            else:
                rr, vr = pos_tab[k % n], vel_tab[k % n]
                k2 = (k + half) % n
            rl, vl = pos_tab[k2], vel_tab[k2]
            # Ground reactions: prosthetic foot contact, intact telescopic support.
            load_r = 0.0
            for cp in getContactPoints(body, ground, foot_r, -1, cid):
                load_r += cp[9]
            f_int = 0.0
            if k2 >= v_on or k2 < v_off:
                pen = reach[k2] - z
                if pen > 0.0:
                    # Hunt-Crossley: damping grows with the compression (no impact spike).
                    f_int = kv * pen * (1.0 - hc * zd)
                    if f_int < 0.0:
                        f_int = 0.0
            lf_r += alpha * (load_r - lf_r)
            lf_l += alpha * (f_int - lf_l)
            # Intact heel strike (loaded after a swing): the prosthesis becomes trailing.
            if lf_l < l_off:
                l_swing += dt
            elif lf_l > l_on:
                if l_swing >= l_min_swing:
                    trail_on = True
                l_swing = 0.0
            if strike_pending:
                # This state was already classified when the previous cycle ended on it.
                phase, strike = pm.phase, False
                strike_pending = False
            else:
                phase, strike = pm_update(theta, omega, load_r / mg)
            if strike:
                strike_at = (theta, omega, load_r)
                strike_pending = True
                ph_f = 0.0
                trail_on, tr = False, 0.0
                break
            if trail_on:
                tr += ramp
                if not tr < 1.0:  # min(1.0, tr + ramp)
                    tr = 1.0
            else:
                tr = 0.0
            if phase >= swf:
                if pm.load < load_off:
                    swing_started = True
            elif theta > buckle:
                reason = "buckle"
                break
            # Prosthetic knee: the impedance law.
            kp_, bp_, te_ = imp_rows[phase]
            t_ext = kp_ * (theta - te_) + bp_ * omega
            if reference_knee:
                t_ext = kk * (theta - rr[1]) + bk * (omega - vr[1])
            if t_ext > tau_max:
                t_ext, saturated = tau_max, saturated + 1
            elif t_ext < -tau_max:
                t_ext, saturated = -tau_max, saturated + 1
            t_harness = kx * (v * steps * dt - x) + bx * (v - xd)
            # Prosthetic hip and ankle: gains blend swing -> stance (or pre-swing when
            # trailing) with the foot load.
            s = lf_r * inv_full
            if not s < 1.0:  # min(1.0, lf_r * inv_full)
                s = 1.0
            wsw, wst, wpr = 1.0 - s, s * (1.0 - tr), s * tr
            qhr, whr = shr[0], shr[1]
            t_hr = ((wsw * khw + wst * khs + wpr * khp) * (rr[0] - qhr)
                    + (wsw * bhw + wst * bhs + wpr * bhp) * (vr[0] - whr))
            # max(-lim, min(lim, t)) as the builtins compute it (a NaN becomes -lim), inline
            t_hr = t_hr if t_hr < hip_lim else hip_lim
            t_hr = t_hr if t_hr > neg_hip_lim else neg_hip_lim
            qar, war = sar[0], sar[1]
            t_ar = ((wsw * kaw + wst * kas + wpr * kap) * (rr[3] - qar)
                    + (wsw * baw + wst * bas + wpr * bap) * (vr[3] - war))
            # Intact leg: stiff tracking of its pattern (a kinematic limb).
            t_hl = khw * (rl[0] - shl[0]) + bhw * (vl[0] - shl[1])
            t_hl = t_hl if t_hl < hip_lim else hip_lim
            t_hl = t_hl if t_hl > neg_hip_lim else neg_hip_lim
            t_kl = kk * (rl[1] - skl[0]) + bk * (vl[1] - skl[1])
            t_al = ka * (rl[2] - sal[0]) + ba * (vl[2] - sal[1])
            setArray(body, joints, TORQUE,
                     forces=[t_harness, f_int, t_hr, t_hl, -t_ext, t_kl, t_ar, t_al],
                     physicsClientId=cid)
            if record:
                row((theta, t_ext, int(phase), pm.load, lf_l / mg, z, ph_f if ph_f < n else float(n),
                     omega, load_r))
                if swing_started and load_r == 0.0 and lift_off_t < 0:
                    lift_off_t = step * dt
                if lift_off_t >= 0 and step * dt >= lift_off_t + 0.05 and ph_f < clear_until:
                    low = z + foot_lowest(qhr, theta, qar)
                    if low < clearance:
                        clearance = low
            stepSimulation(cid)
            steps += 1
            # Event-driven clock: unit rate, slower in terminal swing while the knee is
            # still flexed.
            rate = 1.0
            if k >= ready_at:
                rate = (ready_hi - theta) * ready_inv
                rate = 1.0 if rate > 1.0 else (ready_min if rate < ready_min else rate)
            ph_f = ph_f + rate * cadence
        else:
            reason = "timeout"
        self._ph, self._steps, self._l_swing = ph_f, steps, l_swing
        self._trail_on, self._strike_pending = trail_on, strike_pending
        self._load_f = [lf_r, lf_l]
        self._trail = tr
        if not record:
            if reason in _FATAL:
                self._fallen, self._fall_reason = True, reason
            return self._failure(reason)
        if lift_off_t >= 0 and math.isfinite(clearance):
            clearance = max(0.0, clearance)
        cols = np.array(rows, dtype=np.float64).reshape(-1, 9).T.copy()
        extra = (cols[3], cols[5], cols[6] / n, cols[4], cols[7], cols[8])
        return self._finish(cols[0], cols[1], cols[2].astype(np.int64), extra, reason, clearance, saturated,
                            None if reason else strike_at)

    def _finish(
        self, theta_l, tau_l, phase_l, extra, reason, clearance, saturated, strike=None
    ) -> GaitCycleResult:
        dt = self.config.dt
        theta = np.asarray(theta_l, dtype=np.float64)
        tau = np.asarray(tau_l, dtype=np.float64)
        phase = np.asarray(phase_l, dtype=np.int64)
        t = np.arange(len(theta)) * dt
        if reason in _FATAL:
            self._fallen, self._fall_reason = True, reason
        finite = bool(np.all(np.isfinite(theta)))
        if not finite:
            theta = np.nan_to_num(theta, nan=0.0, posinf=0.0, neginf=0.0)
            reason = reason or "non_finite"
        noise = self.config.variability.knee_noise_rad
        if noise > 0 and self._strides is not None:  # what the knee's sensor reports
            theta = theta + noise * self._strides.standard_normal(len(theta))
        cf = cycle_features(t, theta, phase)
        feats, present = cf.features, cf.present
        seq = [(name, float(s * dt), float(e * dt)) for name, s, e in cf.segments]
        reason = reason or cf.reason
        return GaitCycleResult(
            time_s=t, knee_angle_rad=theta, knee_torque_nm=tau, phase=phase,
            foot_load_bw=extra[0], pelvis_height_m=extra[1], clock_phase=extra[2],
            phase_sequence=tuple(seq), features=feats, present=present,
            duration_s=float(len(theta) * dt), failed=bool(reason), reason=reason,
            min_swing_clearance_m=float(clearance) if math.isfinite(clearance) else 0.0,
            torque_saturation_fraction=float(saturated / max(1, len(theta))),
            intact_load_bw=extra[3], knee_velocity_rad_s=extra[4], foot_force_n=extra[5],
            strike=strike if not reason else None,
        )
