"""The planar human-prosthesis body: segment geometry, masses and the PyBullet multibody.

Kinematic tree (all joints in the sagittal x-z plane, y is the joint axis):

    world --prismatic x--> harness slider --prismatic z--> pelvis/HAT (pitch locked)
    pelvis --hip--> thigh --knee--> shank --ankle--> foot   (right = prosthetic, left = intact)

`body_weight` is the paper's normalised body weight: total body mass = body_weight x
`mass_per_unit_kg` (700 kg, so the source subject 0.10 weighs 70 kg). The human segment
masses (head-arms-trunk on the pelvis, both thighs, the intact shank and foot) are that
total times Winter's mass fractions; the prosthetic shank and foot are hardware and keep
the masses they have for the source subject (`prosthesis_mass_fixed`). Moments of inertia
follow Winter's radii of gyration; segment lengths do not change. The harness sliders
have fixed tiny masses. Nothing else scales with body weight: a heavier subject puts more
load on the same prosthetic knee (and on the same human-side controllers).

Joint sign conventions (joint angle as PyBullet reports it): hip positive = thigh forward,
knee positive = flexion, ankle positive = dorsiflexion.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rlks_ros.contract import BODY_WEIGHT_RANGE
from sim_nodes.prosthesis._pybullet import pb

GRAVITY = 9.81
"""m/s^2."""

DATA_DIR = Path(__file__).resolve().parent / "data"
"""Calibration data of the body model (body_weight_calibration.json)."""

"""Accepted normalised body weights (the paper's targets are 0.08..0.12)."""


@dataclass(frozen=True)
class BodyConfig:
    """Segment geometry and the body-weight-to-mass scaling."""

    mass_per_unit_kg: float = 700.0
    """Total body mass per unit of normalised body weight, kg (0.10 -> 70 kg)."""
    thigh_length_m: float = 0.45
    """Hip-to-knee distance, m."""
    shank_length_m: float = 0.45
    """Knee-to-ankle distance, m."""
    ankle_height_m: float = 0.08
    """Ankle joint height above the sole, m."""
    heel_x_m: float = -0.05
    """Heel contact sphere centre, m forward of the ankle."""
    toe_x_m: float = 0.16
    """Toe contact sphere centre, m forward of the ankle."""
    contact_radius_m: float = 0.025
    """Radius of the heel and toe contact spheres, m."""
    hip_half_width_m: float = 0.10
    """Lateral hip offset, m (only keeps the legs visually apart; motion is planar)."""
    frac_hat: float = 0.678
    """Head-arms-trunk mass fraction (Winter), carried by the pelvis link."""
    frac_thigh: float = 0.100
    """Thigh mass fraction (Winter)."""
    frac_shank: float = 0.0465
    """Shank mass fraction (Winter)."""
    frac_foot: float = 0.0145
    """Foot mass fraction (Winter)."""
    com_thigh: float = 0.433
    """Thigh centre of mass, fraction of length from the hip (Winter)."""
    com_shank: float = 0.433
    """Shank centre of mass, fraction of length from the knee (Winter)."""
    gyr_thigh: float = 0.323
    """Thigh radius of gyration about its COM, fraction of length (Winter)."""
    gyr_shank: float = 0.302
    """Shank radius of gyration about its COM, fraction of length (Winter)."""
    gyr_foot: float = 0.475
    """Foot radius of gyration about its COM, fraction of foot length (Winter)."""
    slider_mass_kg: float = 0.01
    """Mass of the dummy harness slider link, kg."""
    prosthesis_mass_fixed: bool = True
    """Prosthetic shank and foot keep their source-subject (0.10) masses at every body
    weight (False: they scale like the human segments)."""
    source_body_weight: float = 0.10
    """Body weight whose Winter masses the prosthetic shank and foot keep."""

    def total_mass(self, body_weight: float) -> float:
        """Total body mass in kg for a normalised body weight."""
        return body_weight * self.mass_per_unit_kg

    def masses(self, body_weight: float) -> dict[str, float]:
        """The walker's segment masses, kg, and their ``total`` (the human segments scale with body
        weight; the prosthetic shank and foot as `prosthesis_mass_fixed` says)."""
        m = self.total_mass(body_weight)
        m_hat, m_th, m_sh, m_ft = (m * self.frac_hat, m * self.frac_thigh, m * self.frac_shank,
                                   m * self.frac_foot)
        m_src = self.total_mass(self.source_body_weight) if self.prosthesis_mass_fixed else m
        m_psh, m_pft = m_src * self.frac_shank, m_src * self.frac_foot
        total = m - (m_sh + m_ft) + (m_psh + m_pft)
        return {"total": total, "hat": m_hat, "thigh": m_th, "shank": m_sh, "foot": m_ft,
                "prosthetic_shank": m_psh, "prosthetic_foot": m_pft}

    def weight_n(self, body_weight: float) -> float:
        """The walker's whole weight, N (the unit of its foot's load)."""
        return self.masses(body_weight)["total"] * GRAVITY

    @property
    def foot_length_m(self) -> float:
        return self.toe_x_m - self.heel_x_m + 2 * self.contact_radius_m


def validate_body_weight(body_weight: float) -> float:
    """Return body_weight as float or raise ValueError naming the allowed range."""
    bw = float(body_weight)
    lo, hi = BODY_WEIGHT_RANGE
    if not (lo <= bw <= hi):
        raise ValueError(
            f"body_weight = {body_weight!r} is outside the allowed range [{lo}, {hi}] "
            "(normalised units, source subject 0.10)"
        )
    return bw


@dataclass(frozen=True)
class WalkerHandles:
    """PyBullet ids of the built walker; link index == joint index in PyBullet."""

    body: int
    ground: int
    x_slider: int
    z_slider: int
    hips: tuple[int, int]
    knees: tuple[int, int]
    ankles: tuple[int, int]
    feet: tuple[int, int]
    """(right = prosthetic, left = intact) in every pair."""
    masses_kg: dict[str, float]


def _rod_inertia(mass: float, length: float, gyr: float) -> list[float]:
    i = mass * (gyr * length) ** 2
    # Roll/pitch inertia from Winter; a small yaw inertia keeps the 3-D solver well posed.
    return [i, i, max(1e-4, 0.05 * i)]


def build_walker(client: int, cfg: BodyConfig, body_weight: float, hip_z_m: float) -> WalkerHandles:
    """Create the ground plane and the walker (pelvis at height `hip_z_m`) in `client`."""
    masses_kg = cfg.masses(body_weight)
    m_hat, m_th, m_sh, m_ft = (masses_kg[k] for k in ("hat", "thigh", "shank", "foot"))
    m_psh, m_pft = masses_kg["prosthetic_shank"], masses_kg["prosthetic_foot"]
    plane_shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=client)
    ground = pb.createMultiBody(0, plane_shape, physicsClientId=client)

    r = cfg.contact_radius_m
    sole_z = -cfg.ankle_height_m + r
    foot_shape = pb.createCollisionShapeArray(
        [pb.GEOM_SPHERE, pb.GEOM_SPHERE], radii=[r, r],
        collisionFramePositions=[[cfg.heel_x_m, 0, sole_z], [cfg.toe_x_m, 0, sole_z]],
        physicsClientId=client,
    )
    foot_com = [0.5 * (cfg.heel_x_m + cfg.toe_x_m), 0.0, -0.5 * cfg.ankle_height_m]
    lt, ls = cfg.thigh_length_m, cfg.shank_length_m

    masses, shapes, pos, inert_pos, parents, types, axes, inertias = [], [], [], [], [], [], [], []

    def add(mass, shape, p, ip, parent, jtype, axis, inertia) -> int:
        masses.append(mass)
        shapes.append(shape)
        pos.append(p)
        inert_pos.append(ip)
        parents.append(parent)
        types.append(jtype)
        axes.append(axis)
        inertias.append(inertia)
        return len(masses) - 1

    x_slider = add(cfg.slider_mass_kg, -1, [0, 0, 0], [0, 0, 0], 0, pb.JOINT_PRISMATIC,
                   [1, 0, 0], [1e-4] * 3)
    # The z slider is the pelvis itself; the HAT mass sits on it (pitch is locked, so
    # where its centre of mass lies along the trunk does not change the dynamics).
    z_slider = add(m_hat, -1, [0, 0, hip_z_m], [0, 0, 0], x_slider + 1, pb.JOINT_PRISMATIC,
                   [0, 0, 1], [1.0, 1.0, 1.0])
    hips, knees, ankles, feet = [], [], [], []
    for side in (-1.0, 1.0):  # right (prosthetic) first
        msh, mft = (m_psh, m_pft) if side < 0 else (m_sh, m_ft)
        hip = add(m_th, -1, [0, side * cfg.hip_half_width_m, 0], [0, 0, -cfg.com_thigh * lt],
                  z_slider + 1, pb.JOINT_REVOLUTE, [0, -1, 0],
                  _rod_inertia(m_th, lt, cfg.gyr_thigh))
        knee = add(msh, -1, [0, 0, -lt], [0, 0, -cfg.com_shank * ls], hip + 1,
                   pb.JOINT_REVOLUTE, [0, 1, 0], _rod_inertia(msh, ls, cfg.gyr_shank))
        ankle = add(mft, foot_shape, [0, 0, -ls], foot_com, knee + 1, pb.JOINT_REVOLUTE,
                    [0, -1, 0], _rod_inertia(mft, cfg.foot_length_m, cfg.gyr_foot))
        hips.append(hip)
        knees.append(knee)
        ankles.append(ankle)
        feet.append(ankle)

    n = len(masses)
    body = pb.createMultiBody(
        baseMass=0.0, baseCollisionShapeIndex=-1, basePosition=[0, 0, 0],
        linkMasses=masses, linkCollisionShapeIndices=shapes, linkVisualShapeIndices=[-1] * n,
        linkPositions=pos, linkOrientations=[[0, 0, 0, 1]] * n,
        linkInertialFramePositions=inert_pos, linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
        linkParentIndices=parents, linkJointTypes=types, linkJointAxis=axes,
        physicsClientId=client,
    )
    for i, inertia in enumerate(inertias):
        pb.changeDynamics(body, i, localInertiaDiagonal=inertia, linearDamping=0.0,
                          angularDamping=0.0, jointDamping=0.0, physicsClientId=client)
    return WalkerHandles(
        body=body, ground=ground, x_slider=x_slider, z_slider=z_slider,
        hips=(hips[0], hips[1]), knees=(knees[0], knees[1]), ankles=(ankles[0], ankles[1]),
        feet=(feet[0], feet[1]), masses_kg=masses_kg,
    )
