"""PyBullet planar human-prosthesis walker with a finite-state impedance-controlled knee.

Design: the pelvis is guided forward by a soft harness (a spring and damper toward a
point moving at walking speed) and is free vertically, under gravity, with pitch locked.
Only the hips are tracked stiffly (relative to the pelvis); the intact knee and both
ankles track normative trajectories through finite PD gains, and the foot contact is
compliant. The human's tracking gains, the harness and the contact scale with body mass
(a heavier person is proportionally stronger); the prosthesis impedance does not.

Known limitation (measured, see the xfail test): this did NOT make the stance knee
load-bearing. With the thigh angle prescribed, the early-stance shank leans with its foot
ahead of the knee, so body weight tends to extend rather than flex the knee, and stance
flexion follows the pelvis's forward progression; even zero stance impedance walks with a
near-normal stance profile. Stance features respond to theta_e (about +-1 deg per +-20 %)
but barely to K and B. A compliant (torque-controlled) hip or free pelvis pitch is the
likely fix.

One `run_cycle` call simulates from one prosthetic heel strike to the next. The state is
kept between calls, so consecutive cycles continue walking; `reset` starts over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb
from numpy.typing import ArrayLike, NDArray

from sim_nodes.prosthesis.body import (
    BodyConfig,
    WalkerHandles,
    build_walker,
    validate_body_weight,
)
from sim_nodes.prosthesis.controller import PhaseMachine, PhaseMachineConfig
from sim_nodes.prosthesis.features import phase_features
from sim_nodes.prosthesis.phases import N_PHASES, Phase, validate_impedance
from sim_nodes.prosthesis.trajectories import GaitPatternConfig, NormativeGait

GRAVITY = 9.81


@dataclass(frozen=True)
class WalkerConfig:
    """Simulation and human-model settings of the walker."""

    dt: float = 1.0 / 500.0
    """Physics time step, s (part of the plant's definition: features are not dt-converged)."""
    solver_iterations: int = 50
    """PyBullet constraint solver iterations per step."""
    friction: float = 1.0
    """Foot-ground lateral friction coefficient."""
    contact_stiffness_per_kg: float = 1500.0
    """Foot-ground contact stiffness per kg of body mass, N/m/kg (compliant, like the lab's
    Hunt-Crossley spheres; 0 = PyBullet's rigid contact)."""
    contact_damping_per_kg: float = 30.0
    """Foot-ground contact damping per kg of body mass, N s/m/kg."""
    speed_mps: float = 1.1
    """Harness (treadmill) walking speed, m/s."""
    harness_kp_per_kg: float = 10.0
    """Horizontal harness stiffness per kg of body mass, N/m/kg."""
    harness_kd_per_kg: float = 5.0
    """Horizontal harness damping per kg of body mass, N s/m/kg."""
    hip_kp: float = 0.3
    """Hip position-control gain (PyBullet POSITION_CONTROL positionGain)."""
    hip_kd: float = 1.0
    """Hip velocity gain (PyBullet POSITION_CONTROL velocityGain)."""
    hip_force_per_kg: float = 10.0
    """Hip actuator force limit per kg of body mass, N m/kg."""
    knee_kp_per_kg: float = 20.0
    """Intact-knee PD stiffness per kg of body mass, N m/rad/kg."""
    knee_kd_per_kg: float = 0.3
    """Intact-knee PD damping per kg of body mass, N m s/rad/kg."""
    ankle_kp_per_kg: float = 6.0
    """Intact-ankle PD stiffness per kg of body mass, N m/rad/kg."""
    ankle_kd_per_kg: float = 0.05
    """Intact-ankle PD damping per kg of body mass, N m s/rad/kg."""
    prosthetic_ankle_kp_per_kg: float = 5.0
    """Prosthetic-ankle PD stiffness per kg of body mass, N m/rad/kg."""
    prosthetic_ankle_kd_per_kg: float = 0.05
    """Prosthetic-ankle PD damping per kg of body mass, N m s/rad/kg."""
    knee_limit_rad: tuple[float, float] = (0.0, float(np.deg2rad(120.0)))
    """Prosthetic knee mechanical range (hyperextension stop at 0), rad."""
    fall_height_m: float = 0.72
    """A pelvis lower than this (standing ~0.98 m) is a fall, m."""
    max_cycle_s: float = 1.8
    """A gait cycle without a heel strike by then is a failure, s."""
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
    """Phase of the normative trajectories' clock (0..1, 0 = scheduled heel strike)."""
    phase_sequence: tuple[tuple[str, float, float], ...]
    """(phase name, start s, end s) of each phase segment in order."""
    features: NDArray[np.float64]
    present: NDArray[np.bool_]
    duration_s: float
    """Cycle duration, s."""
    failed: bool
    reason: str
    """'' when not failed; otherwise fall, timeout, missing_phase:<names>, phase_order,
    non_finite or fallen_earlier."""
    min_swing_clearance_m: float
    """Lowest prosthetic-foot sphere bottom during swing after toe-off, m (0 when the
    foot touched the ground: a scuff)."""
    torque_saturation_fraction: float
    """Fraction of samples with the knee torque on its limit."""


class ProsthesisWalker:
    """The gait simulator. Deterministic: the same calls give bitwise the same results."""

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

    def set_body_weight(self, body_weight: float) -> None:
        """Change the subject; takes effect at the next reset()."""
        self.body_weight = validate_body_weight(body_weight)

    @property
    def total_mass_kg(self) -> float:
        return self.config.body.total_mass(self.body_weight)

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
        m = self.total_mass_kg
        for link in h.feet:
            pb.changeDynamics(h.body, link, lateralFriction=c.friction, physicsClientId=cid)
            if c.contact_stiffness_per_kg > 0:
                pb.changeDynamics(
                    h.body, link, contactStiffness=c.contact_stiffness_per_kg * m,
                    contactDamping=c.contact_damping_per_kg * m, physicsClientId=cid,
                )
        pb.changeDynamics(h.ground, -1, lateralFriction=c.friction, physicsClientId=cid)
        pb.changeDynamics(h.body, h.knees[0], jointLowerLimit=c.knee_limit_rad[0],
                          jointUpperLimit=c.knee_limit_rad[1], physicsClientId=cid)
        m = self.total_mass_kg
        self._mg = m * GRAVITY
        self._torque_joints = [h.x_slider, h.knees[0], h.knees[1], h.ankles[0], h.ankles[1]]
        self._all_joints = [h.x_slider, h.z_slider, *h.hips, *h.knees, *h.ankles]
        # Free the z slider and the torque-driven joints from PyBullet's default motors.
        pb.setJointMotorControlArray(
            h.body, [h.z_slider, *self._torque_joints], pb.VELOCITY_CONTROL,
            forces=[0.0] * 6, physicsClientId=cid,
        )
        self._gains = (
            c.harness_kp_per_kg * m, c.harness_kd_per_kg * m,
            c.knee_kp_per_kg * m, c.knee_kd_per_kg * m,
            c.ankle_kp_per_kg * m, c.ankle_kd_per_kg * m, c.hip_force_per_kg * m,
            c.prosthetic_ankle_kp_per_kg * m, c.prosthetic_ankle_kd_per_kg * m,
        )
        self._step_index = round(c.start_phase * self._n) % self._n
        self._steps = 0
        self._set_initial_pose()
        self._pm = PhaseMachine(c.phase, c.dt)
        self._pm.reset(Phase.SWE)
        self._pm.time_since_stance = 1.0
        self._fallen = False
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
        k = self._step_index
        rows = (k, (k + self._half) % self._n)
        lowest = math.inf
        for side in (0, 1):
            q = tab.position[rows[side]]
            lowest = min(lowest, self._foot_lowest(q[0], q[1], q[3 if side == 0 else 2]))
        pelvis_z = -lowest + 1e-3
        cid = self._client
        pb.resetJointState(h.body, h.x_slider, 0.0, c.speed_mps, physicsClientId=cid)
        pb.resetJointState(h.body, h.z_slider, pelvis_z, 0.0, physicsClientId=cid)
        for side in (0, 1):
            q, qd = tab.position[rows[side]], tab.velocity[rows[side]]
            cols = (0, 1, 3 if side == 0 else 2)
            for j, joint in zip(cols, (h.hips[side], h.knees[side], h.ankles[side]), strict=True):
                pb.resetJointState(h.body, joint, float(q[j]), float(qd[j]), physicsClientId=cid)

    def _foot_lowest(self, thigh: float, knee: float, ankle: float) -> float:
        """Lowest contact-sphere point relative to the hip, m (planar kinematics)."""
        b = self.config.body
        shank = thigh - knee
        ax = b.thigh_length_m * math.sin(thigh) + b.shank_length_m * math.sin(shank)
        az = -b.thigh_length_m * math.cos(thigh) - b.shank_length_m * math.cos(shank)
        del ax
        pitch = shank + ankle
        zc = -b.ankle_height_m + b.contact_radius_m
        lows = [
            az + x * math.sin(pitch) + zc * math.cos(pitch) - b.contact_radius_m
            for x in (b.heel_x_m, b.toe_x_m)
        ]
        return min(lows)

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
            return self._failure("fallen_earlier")
        h, c, tab, pm = self._h, self.config, self._tables, self._pm
        assert h is not None
        cid, body = self._client, h.body
        pos_tab, vel_tab = tab.position, tab.velocity
        n, half = self._n, self._half
        kx, bx, kk, bk, ka, ba, hip_force, kpa, bpa = self._gains
        v = c.speed_mps
        dt = c.dt
        tau_max = c.phase.torque_limit_nm
        mg = self._mg
        feet = h.feet
        ground = h.ground
        all_joints = self._all_joints
        torque_joints = self._torque_joints
        hips = list(h.hips)
        hip_forces = [hip_force, hip_force]
        hip_kp = [c.hip_kp, c.hip_kp]
        hip_kd = [c.hip_kd, c.hip_kd]
        imp_rows = [tuple(float(x) for x in imp[i]) for i in range(N_PHASES)]
        max_steps = round(c.max_cycle_s / dt)
        reference_knee = reference_knee or c.reference_knee
        sole_offset = c.body.contact_radius_m
        theta_l: list[float] = []
        tau_l: list[float] = []
        phase_l: list[int] = []
        load_l: list[float] = []
        z_l: list[float] = []
        clock_l: list[int] = []
        clear_l: list[float] = []
        lift_off = -1
        saturated = 0
        reason = ""
        swing_started = False
        getJointStates = pb.getJointStates
        getContactPoints = pb.getContactPoints
        setArray = pb.setJointMotorControlArray
        TORQUE, POSITION = pb.TORQUE_CONTROL, pb.POSITION_CONTROL
        stepSimulation = pb.stepSimulation
        for _ in range(max_steps):
            states = getJointStates(body, all_joints, physicsClientId=cid)
            x, xd = states[0][0], states[0][1]
            z = states[1][0]
            theta, omega = states[4][0], states[4][1]
            if not (math.isfinite(z) and math.isfinite(theta) and math.isfinite(omega)):
                reason = "non_finite"
                break
            if z < c.fall_height_m:
                reason = "fall"
                break
            k = self._step_index
            rr, rl = pos_tab[k], pos_tab[(k + half) % n]
            vr, vl = vel_tab[k], vel_tab[(k + half) % n]
            # Prosthetic foot load (vertical ground reaction), fraction of body weight.
            load = 0.0
            for cp in getContactPoints(body, ground, feet[0], -1, physicsClientId=cid):
                load += cp[9]
            if self._strike_pending:
                # This state was already classified when the previous cycle ended on it.
                phase, strike = pm.phase, False
                self._strike_pending = False
            else:
                phase, strike = pm.update(theta, omega, load / mg)
            if strike:
                self._strike_pending = True
                break
            if phase in (Phase.SWF, Phase.SWE) and pm.load < c.phase.load_off:
                swing_started = True
            kp_, bp_, te_ = imp_rows[phase]
            t_ext = kp_ * (theta - te_) + bp_ * omega
            if reference_knee:
                t_ext = kk * (theta - rr[1]) + bk * (omega - vr[1])
            if t_ext > tau_max:
                t_ext, saturated = tau_max, saturated + 1
            elif t_ext < -tau_max:
                t_ext, saturated = -tau_max, saturated + 1
            t_harness = kx * (v * self._steps * dt - x) + bx * (v - xd)
            qkl, wkl = states[5][0], states[5][1]
            qar, war = states[6][0], states[6][1]
            qal, wal = states[7][0], states[7][1]
            t_knee_l = kk * (rl[1] - qkl) + bk * (vl[1] - wkl)
            t_ank_r = kpa * (rr[3] - qar) + bpa * (vr[3] - war)
            t_ank_l = ka * (rl[2] - qal) + ba * (vl[2] - wal)
            setArray(body, torque_joints, TORQUE,
                     forces=[t_harness, -t_ext, t_knee_l, t_ank_r, t_ank_l],
                     physicsClientId=cid)
            setArray(body, hips, POSITION, targetPositions=[rr[0], rl[0]],
                     targetVelocities=[vr[0], vl[0]], forces=hip_forces,
                     positionGains=hip_kp, velocityGains=hip_kd, physicsClientId=cid)
            if record:
                theta_l.append(theta)
                tau_l.append(t_ext)
                phase_l.append(int(phase))
                load_l.append(pm.load)
                z_l.append(z)
                clock_l.append(k)
                if swing_started and load == 0.0 and lift_off < 0:
                    lift_off = len(clear_l)
                clear_l.append(self._swing_clearance(sole_offset) if lift_off >= 0 else math.nan)
            stepSimulation(physicsClientId=cid)
            self._steps += 1
            self._step_index = (k + 1) % n
        else:
            reason = "timeout"
        if not record:
            if reason in ("fall", "non_finite"):
                self._fallen = True
            return self._failure(reason) if reason else self._failure("")
        extra = (np.asarray(load_l), np.asarray(z_l), np.asarray(clock_l, dtype=float) / n)
        # Scuff check over mid-swing only: lift-off and the approach to heel strike are
        # at ground level by design.
        clr = np.asarray(clear_l)
        clearance = math.inf
        if lift_off >= 0:
            window = clr[lift_off + round(0.05 / dt) : len(clr) - round(0.08 / dt)]
            if len(window):
                clearance = float(window.min())
        return self._finish(theta_l, tau_l, phase_l, extra, reason, clearance, saturated)

    def _swing_clearance(self, radius: float) -> float:
        h = self._h
        assert h is not None
        ls = pb.getLinkState(h.body, h.feet[0], physicsClientId=self._client)
        pos, orn = ls[4], ls[5]
        b = self.config.body
        rot = pb.getMatrixFromQuaternion(orn)
        zc = -b.ankle_height_m + b.contact_radius_m
        lows = [pos[2] + rot[6] * xc + rot[8] * zc - radius for xc in (b.heel_x_m, b.toe_x_m)]
        return max(0.0, min(lows))

    def _finish(
        self, theta_l, tau_l, phase_l, extra, reason, clearance, saturated
    ) -> GaitCycleResult:
        dt = self.config.dt
        theta = np.asarray(theta_l, dtype=np.float64)
        tau = np.asarray(tau_l, dtype=np.float64)
        phase = np.asarray(phase_l, dtype=np.int64)
        t = np.arange(len(theta)) * dt
        if reason in ("fall", "non_finite"):
            self._fallen = True
        finite = bool(np.all(np.isfinite(theta)))
        if not finite:
            theta = np.nan_to_num(theta, nan=0.0, posinf=0.0, neginf=0.0)
            reason = reason or "non_finite"
        feats, present, n_segments = phase_features(t, theta, phase)
        seq = []
        if len(phase):
            change = np.flatnonzero(np.diff(phase)) + 1
            starts = np.concatenate([[0], change])
            ends = np.concatenate([change, [len(phase)]])
            seq = [(Phase(int(phase[s])).name, float(s * dt), float(e * dt))
                   for s, e in zip(starts, ends, strict=True)]
        if not reason:
            if not present.all():
                missing = ",".join(Phase(i).name for i in range(N_PHASES) if not present[i])
                reason = f"missing_phase:{missing}"
            elif n_segments != N_PHASES or [s[0] for s in seq] != [p.name for p in Phase]:
                reason = "phase_order"
        return GaitCycleResult(
            time_s=t, knee_angle_rad=theta, knee_torque_nm=tau, phase=phase,
            foot_load_bw=extra[0], pelvis_height_m=extra[1], clock_phase=extra[2],
            phase_sequence=tuple(seq), features=feats, present=present,
            duration_s=float(len(theta) * dt), failed=bool(reason), reason=reason,
            min_swing_clearance_m=float(clearance) if math.isfinite(clearance) else 0.0,
            torque_saturation_fraction=float(saturated / max(1, len(theta))),
        )
