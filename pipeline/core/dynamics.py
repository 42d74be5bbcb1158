"""Inverse dynamics of the human arm worn in the NESM + wrist module (passive mobilisation).

The torques the actuators must deliver to move a completely passive arm (paper 2.1.1: the NESM
is position controlled for "completely passive mobilization of the user's arm") along a planned
joint trajectory: the inverse dynamics of the human upper arm, forearm and hand rigidly attached
to the exoskeleton links, gravity included, the trunk (base frame) fixed. Muscle tone, joint
friction, SEA spring dynamics, motor rotor inertia and cuff compliance are not modelled.

Chain and frames
----------------
The chain of `pipeline.core.urdf.nesm_urdf` / `pipeline.core.kinematics`
(``docs/kinematics.md``): five
revolute joints sAA, sFE, sIE, eFE, wPS (axes +x, +y, -z, -y, -z of the parent frame), links
``shoulder_aa_link``, ``shoulder_fe_link``, ``upper_arm_link`` (origin at the shoulder),
``forearm_link`` (origin at the elbow, (0, 0, -d3) in the upper-arm frame) and ``wrist_link``
(origin at the wrist, (0, 0, -d5) in the forearm frame; the fixed ``hand`` frame is merged into
it). Every link frame is parallel to the base frame B at zero configuration (arm hanging, palm
facing the thigh), so each segment points along its link's -z.

**Gravity**: B has x forward, y left, **z up** (REP-103, ``docs/kinematics.md``), so gravity is
g = (0, 0, -9.81) m/s^2 in B, the same vector as Pinocchio's default ``model.gravity``.

Human segments: de Leva (1996)
------------------------------
P. de Leva, "Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters", J. Biomech.
29(9):1223-1230, 1996, Table 4, males (reference subject 73.0 kg, 1.741 m):

==========  ==============  ======  ======  ==========  ============  ============  ===========
segment     endpoints       length  mass    CoM from    r sagittal    r transverse  r longitud.
                            [mm]    [% BM]  proximal    [% length]    [% length]    [% length]
                                            [% length]
==========  ==============  ======  ======  ==========  ============  ============  ===========
upper arm   SJC - EJC       281.7   2.71    57.72       28.5          26.9          15.8
forearm     EJC - WJC       268.9   1.62    45.74       27.6          26.5          12.1
hand        WJC - MET3      86.2    0.61    79.00       62.8          51.3          40.1
==========  ==============  ======  ======  ==========  ============  ============  ===========

(SJC/EJC/WJC shoulder/elbow/wrist joint centres, MET3 the third metacarpale.) Segment mass =
fraction x body mass (a parameter, default 75 kg); CoM on the segment axis at the fraction of the
segment length from the proximal joint; principal moments at the CoM m (r L)^2. The upper-arm and
forearm lengths are the subject's d3 and d5 (joint centre to joint centre, as in de Leva). The hand
length (WJC-MET3) is not measured by the project: it is taken as 86.2 / 268.9 = 0.3206 of the
forearm length, de Leva's mean ratio (`ArmInertia.hand_length_ratio`).

Axis assignment: "sagittal" / "transverse" / "longitudinal" radii are read as being about the
antero-posterior, medio-lateral and long axes of the segment in the anatomical position
(Zatsiorsky's naming; the table itself is ambiguous about the first two, which differ by about 20 %
for the hand and < 7 % for the arm segments). At zero configuration the upper arm's and forearm's
antero-posterior axis is link x and medio-lateral is link y; the hand's palm faces the thigh, so
its anatomical antero-posterior axis (the palm normal) is wrist-link y and its medio-lateral
(radial-ulnar) axis is wrist-link x. The forearm segment rides on ``forearm_link`` (it does not
turn with wPS); pronation rotating the radius about the ulna is not modelled (its transverse radii
differ by 4 %).

Exoskeleton links
-----------------
The paper gives no masses or inertias of the NESM or the wrist module, and no verified published
figures were available while writing this module. `ExoInertia`'s defaults are therefore
**placeholder assumptions** of plausible magnitude (SEA units of about 1 kg, lighter cuffs), not
NESM data; pass measured values (CAD or identification) for any conclusion about actuator sizing.
`ExoInertia.none()` gives the human arm alone.

Actuator limits
---------------
Paper 2.1.1: the sA/A and sF/E units "withstand peak torques up to 60 Nm", the sI/E and eF/E units
"deliver up to 30 Nm of peak torques". The wrist module's peak torque is not given (the paper only
says it is position controlled), so wPS is unconstrained (inf) unless the caller passes one.

Two implementations
-------------------
`inverse_dynamics_pinocchio` (the reference: Pinocchio's RNEA on `urdf_with_inertia`) and
`inverse_dynamics_torch` (pure-torch recursive Newton-Euler, batched, elementwise operations
only, so it can be traced by ``torch.export`` with the arm lengths as graph inputs through
`link_params`). A test holds them equal to 1e-6 Nm.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np

from pipeline.core.kinematics import JOINTS
from pipeline.core.urdf import nesm_urdf

GRAVITY = 9.81
"""Magnitude of gravity [m/s^2], acting along -z of the base frame (z is up)."""

DEFAULT_BODY_MASS_KG = 75.0

LINKS: tuple[str, ...] = (
    "shoulder_aa_link",
    "shoulder_fe_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_link",
)
"""The moving link of each joint in `JOINTS` order (the child links of `pipeline.core.urdf`)."""

# Joint axes of the chain (pipeline.urdf / docs/kinematics.md): principal axis index and sign.
_AXES: tuple[tuple[int, float], ...] = ((0, 1.0), (1, 1.0), (2, -1.0), (1, -1.0), (2, -1.0))

SEA_PEAK_NM: tuple[float, ...] = (60.0, 60.0, 30.0, 30.0, math.inf)
"""Peak torques [Nm] in `JOINTS` order: paper 2.1.1 for the NESM joints; wPS not given (inf)."""


# --------------------------------------------------------------------------- inertial tables


@dataclass(frozen=True)
class DeLevaSegment:
    """One row of de Leva (1996) Table 4 (all fractions are dimensionless).

    Attributes
    ----------
    mass_fraction : float
        Segment mass / body mass.
    com_fraction : float
        CoM distance from the proximal joint / segment length.
    gyration : tuple of float
        Radii of gyration about the CoM / segment length: (sagittal, transverse, longitudinal).
    """

    mass_fraction: float
    com_fraction: float
    gyration: tuple[float, float, float]


@dataclass(frozen=True)
class ArmInertia:
    """Anthropometric table of the human arm (default: de Leva 1996, Table 4, males).

    Attributes
    ----------
    upper_arm, forearm, hand : DeLevaSegment
        Table rows (see the module docstring for the numbers and their source).
    hand_length_ratio : float
        Hand length (wrist joint centre to third metacarpale) / forearm length; default de Leva's
        mean segment lengths 86.2 mm / 268.9 mm.
    """

    upper_arm: DeLevaSegment = DeLevaSegment(0.0271, 0.5772, (0.285, 0.269, 0.158))
    forearm: DeLevaSegment = DeLevaSegment(0.0162, 0.4574, (0.276, 0.265, 0.121))
    hand: DeLevaSegment = DeLevaSegment(0.0061, 0.7900, (0.628, 0.513, 0.401))
    hand_length_ratio: float = 86.2 / 268.9


DE_LEVA_MALE = ArmInertia()


def _five(*rows):
    return tuple(tuple(float(v) for v in r) for r in rows)


@dataclass(frozen=True)
class ExoInertia:
    """Inertial parameters of the five exoskeleton links (`LINKS` order) in their link frames.

    The paper does not publish them; the defaults are placeholder assumptions (see the module
    docstring), not NESM data. Each link's CoM is ``com_offset + (0, 0, -com_fraction * L)``
    with L the length of the segment the link runs along (upper arm for the three shoulder-side
    links, forearm for ``forearm_link``, hand for ``wrist_link``), because the NESM's size
    regulations move its cuffs and the elbow unit with the subject's arm lengths.

    Attributes
    ----------
    mass : tuple of 5 float
        Link masses [kg].
    com_offset : tuple of 5 (x, y, z)
        Length-independent part of each CoM [m] (y < 0 is lateral for the right arm).
    com_fraction : tuple of 5 float
        Length-proportional part of each CoM along the segment (-z), as a fraction of L.
    inertia_diag : tuple of 5 (Ixx, Iyy, Izz)
        Principal moments at the CoM along the link axes [kg m^2].

    Default values (assumed)
    ------------------------
    =================  ======  ===================  ========  =====================
    link               m [kg]  offset [m]           fraction  I_diag [kg m^2]
    =================  ======  ===================  ========  =====================
    shoulder_aa_link   1.5     (0, -0.12, 0)        0         (4e-3, 2e-3, 4e-3)
    shoulder_fe_link   1.0     (0, -0.08, 0)        0.15      (3e-3, 3e-3, 2e-3)
    upper_arm_link     1.2     (0, -0.06, 0)        0.75      (8e-3, 8e-3, 2e-3)
    forearm_link       0.4     (0, 0, 0)            0.5       (3e-3, 3e-3, 5e-4)
    wrist_link         0.6     (0, 0, 0.02)         0.3       (1e-3, 1e-3, 1e-3)
    =================  ======  ===================  ========  =====================

    (sFE unit lateral of the shoulder on the sFE axis; sIE unit and its guide; upper-arm cuff and
    the eFE unit lateral at the elbow; forearm shell; rotating wrist ring and hand exoskeleton.)
    """

    mass: tuple[float, ...] = (1.5, 1.0, 1.2, 0.4, 0.6)
    com_offset: tuple[tuple[float, ...], ...] = field(
        default=_five((0, -0.12, 0), (0, -0.08, 0), (0, -0.06, 0), (0, 0, 0), (0, 0, 0.02))
    )
    com_fraction: tuple[float, ...] = (0.0, 0.15, 0.75, 0.5, 0.3)
    inertia_diag: tuple[tuple[float, ...], ...] = field(
        default=_five(
            (4e-3, 2e-3, 4e-3),
            (3e-3, 3e-3, 2e-3),
            (8e-3, 8e-3, 2e-3),
            (3e-3, 3e-3, 5e-4),
            (1e-3, 1e-3, 1e-3),
        )
    )

    @classmethod
    def none(cls) -> ExoInertia:
        """Massless exoskeleton: the human arm alone."""
        zero3 = _five(*([(0, 0, 0)] * 5))
        return cls((0.0,) * 5, zero3, (0.0,) * 5, zero3)


DEFAULT_EXO = ExoInertia()


def device_model_arrays(
    exo: ExoInertia = DEFAULT_EXO,
    arm: ArmInertia = DE_LEVA_MALE,
    *,
    body_mass_kg: float,
    gravity: float = GRAVITY,
) -> dict[str, np.ndarray]:
    """The device model as float64 arrays, keyed by the members of the C++ ``exo::DeviceModel``.

    What the C++ torque check (``controller/src/dynamics.h``: ``arm_dynamics``,
    ``inverse_dynamics``) needs to reproduce `link_components` and `inverse_dynamics_torch`
    for any arm lengths.

    Parameters
    ----------
    exo : ExoInertia
        Exoskeleton links.
    arm : ArmInertia
        Anthropometric table (rows upper arm, forearm, hand).
    body_mass_kg : float
        Subject body mass [kg] (keyword only: the caller says which, e.g. the envelope's).
    gravity : float
        Magnitude of gravity [m/s^2], along -z of the base frame.

    Returns
    -------
    dict of str to ndarray
        ``exo_mass`` (5,) [kg], ``exo_com_offset`` (5, 3) [m], ``exo_com_fraction`` (5,),
        ``exo_inertia_diag`` (5, 3) [kg m^2] (`LINKS` order); ``segment_mass_fraction`` (3,),
        ``segment_com_fraction`` (3,), ``segment_gyration`` (3, 3) (rows upper arm, forearm,
        hand; columns sagittal, transverse, longitudinal), ``hand_length_ratio`` (),
        ``body_mass_kg`` () [kg], ``gravity`` () [m/s^2].
    """
    segments = (arm.upper_arm, arm.forearm, arm.hand)

    def f64(value: Any) -> np.ndarray:
        return np.array(value, dtype=np.float64)

    return {
        "exo_mass": f64(exo.mass),
        "exo_com_offset": f64(exo.com_offset),
        "exo_com_fraction": f64(exo.com_fraction),
        "exo_inertia_diag": f64(exo.inertia_diag),
        "segment_mass_fraction": f64([s.mass_fraction for s in segments]),
        "segment_com_fraction": f64([s.com_fraction for s in segments]),
        "segment_gyration": f64([s.gyration for s in segments]),
        "hand_length_ratio": f64(arm.hand_length_ratio),
        "body_mass_kg": f64(body_mass_kg),
        "gravity": f64(gravity),
    }


@dataclass(frozen=True, eq=False)
class LinkInertial:
    """Inertial parameters of one link, in that link's frame.

    Attributes
    ----------
    name : str
        URDF link name.
    mass : float
        [kg].
    com : ndarray (3,)
        Centre of mass [m] in the link frame.
    inertia : ndarray (3, 3)
        Inertia tensor about the CoM, link axes [kg m^2].
    """

    name: str
    mass: float
    com: np.ndarray
    inertia: np.ndarray


class LinkParams(NamedTuple):
    """Dynamic parameters of the chain in the form the RNEA uses (numpy arrays or torch tensors).

    Leading axes ``...`` must broadcast against those of the joint arrays.

    Attributes
    ----------
    mass : (..., 5)
        Link masses [kg].
    first_moment : (..., 5, 3)
        mass x CoM in the link frame [kg m].
    inertia : (..., 5, 3, 3)
        Inertia tensor about the link frame's origin (not the CoM), link axes [kg m^2].
    joint_origin : (..., 5, 3)
        Origin of each joint in its parent link frame [m]: 0, 0, 0, (0, 0, -d3), (0, 0, -d5).
    """

    mass: Any
    first_moment: Any
    inertia: Any
    joint_origin: Any


# --------------------------------------------------------------------- array-agnostic helpers


def _is_torch(x: Any) -> bool:
    if isinstance(x, np.ndarray | float | int | np.floating):
        return False
    import torch

    return isinstance(x, torch.Tensor)


def _stack(items: list[Any], axis: int) -> Any:
    if _is_torch(items[0]):
        import torch

        return torch.stack(items, dim=axis)
    return np.stack(items, axis=axis)


# ----------------------------------------------------------------- structural-zero arithmetic
#
# The chain's parameters and kinematics have many entries that are exactly zero whatever the arm
# lengths (joint origins on one axis, CoMs in a plane, angular velocities about one axis at the
# base). Kept as the Python float 0.0 and skipped by these operations, they never become graph
# nodes: the exported planner's torque check shrinks to the terms that can be non-zero. Skipping
# x * 0 and x + 0 changes no value (IEEE: x + 0 = x; only the sign of a zero result may differ).


def _is_zero(x: Any) -> bool:
    """True for the structural zero: a Python (or numpy scalar) float equal to 0."""
    return isinstance(x, int | float) and not isinstance(x, bool) and x == 0.0


def _mul(a: Any, b: Any) -> Any:
    return 0.0 if _is_zero(a) or _is_zero(b) else a * b


def _plus(a: Any, b: Any) -> Any:
    if _is_zero(a):
        return b
    return a if _is_zero(b) else a + b


def _minus(a: Any, b: Any) -> Any:
    if _is_zero(b):
        return a
    return -b if _is_zero(a) else a - b


def _sum(terms: Any) -> Any:
    total: Any = 0.0
    for t in terms:
        total = _plus(total, t)
    return total


class LinkComponents(NamedTuple):
    """`LinkParams` as nested tuples of components: ``mass[i]``, ``first_moment[i][j]``,
    ``inertia[i][j][k]``, ``joint_origin[i][j]`` (link i, axis j, k). Each is an array or tensor
    of the lengths' shape, a float constant, or the structural zero 0.0, which
    `inverse_dynamics_torch` skips (`link_components`)."""

    mass: tuple
    first_moment: tuple
    inertia: tuple
    joint_origin: tuple


def _bodies(d3: Any, d5: Any, mass: Any, arm: ArmInertia, exo: ExoInertia) -> list[list]:
    """Per link, the rigid bodies on it: (mass, com [3], principal moments [3]), each an array,
    a float constant or the structural zero."""
    hand = arm.hand_length_ratio * d5

    def segment(seg: DeLevaSegment, length: Any, moment_axes: tuple[int, int, int]):
        m = seg.mass_fraction * mass
        com = [0.0, 0.0, -seg.com_fraction * length]
        radii = [seg.gyration[a] for a in moment_axes]  # radius about link x, y, z
        return m, com, [m * (r * length) ** 2 for r in radii]

    # (sagittal, transverse, longitudinal) -> link (x, y, z); the hand's palm normal is link y.
    human = {
        2: segment(arm.upper_arm, d3, (0, 1, 2)),
        3: segment(arm.forearm, d5, (0, 1, 2)),
        4: segment(arm.hand, hand, (1, 0, 2)),
    }
    lengths = (d3, d3, d3, d5, hand)
    bodies = []
    for i in range(5):
        off = exo.com_offset[i]
        exo_body = (
            exo.mass[i],
            [off[0], off[1], _minus(off[2], _mul(exo.com_fraction[i], lengths[i]))],
            [exo.inertia_diag[i][a] for a in range(3)],
        )
        bodies.append([exo_body] + ([human[i]] if i in human else []))
    return bodies


def _as_arrays(upper_arm: Any, forearm: Any, body_mass_kg: Any) -> tuple[Any, Any, Any]:
    if _is_torch(upper_arm) or _is_torch(forearm) or _is_torch(body_mass_kg):
        import torch

        ref = next(x for x in (upper_arm, forearm, body_mass_kg) if _is_torch(x))
        dtype = ref.dtype if ref.is_floating_point() else torch.float64
        return tuple(
            torch.as_tensor(x, dtype=dtype, device=ref.device)
            for x in (upper_arm, forearm, body_mass_kg)
        )
    return tuple(np.asarray(x, dtype=float) for x in (upper_arm, forearm, body_mass_kg))


def link_components(
    upper_arm: Any,
    forearm: Any,
    body_mass_kg: Any = DEFAULT_BODY_MASS_KG,
    exo: ExoInertia = DEFAULT_EXO,
    arm: ArmInertia = DE_LEVA_MALE,
) -> LinkComponents:
    """`link_params` before stacking: every entry on its own, the structural zeros as 0.0.

    What `inverse_dynamics_torch` reads fastest: the terms that are zero for every arm length
    (joint origins on one axis, CoMs in a plane, products of inertia of planar CoMs) are not
    computed at all, neither here nor in the dynamics, so an exported graph does not hold them.
    Same values as `link_params` (IEEE: adding or multiplying by an exact zero changes nothing).
    """
    d3, d5, mass = _as_arrays(upper_arm, forearm, body_mass_kg)
    masses, moments, inertias = [], [], []
    for link in _bodies(d3, d5, mass, arm, exo):
        m_link: Any = 0.0
        h: list[Any] = [0.0, 0.0, 0.0]
        inertia: list[list[Any]] = [[0.0, 0.0, 0.0] for _ in range(3)]
        for m, c, diag in link:
            m_link = _plus(m_link, m)
            cc = _sum(_mul(c[j], c[j]) for j in range(3))
            for j in range(3):
                h[j] = _plus(h[j], _mul(m, c[j]))
                for k in range(3):
                    # Parallel-axis theorem: I_O = I_C + m (|c|^2 E - c c^T).
                    term = _mul(m, _minus(cc if j == k else 0.0, _mul(c[j], c[k])))
                    inertia[j][k] = _plus(_plus(inertia[j][k], term),
                                          diag[j] if j == k else 0.0)
        masses.append(m_link)
        moments.append(tuple(h))
        inertias.append(tuple(tuple(row) for row in inertia))
    origins = ((0.0, 0.0, 0.0),) * 3 + ((0.0, 0.0, -d3), (0.0, 0.0, -d5))
    return LinkComponents(tuple(masses), tuple(moments), tuple(inertias), origins)


def link_params(
    upper_arm: Any,
    forearm: Any,
    body_mass_kg: Any = DEFAULT_BODY_MASS_KG,
    exo: ExoInertia = DEFAULT_EXO,
    arm: ArmInertia = DE_LEVA_MALE,
) -> LinkParams:
    """Combined human + exoskeleton link parameters from arm lengths (numpy or torch).

    Works on numpy arrays / floats and on torch tensors with the same code (elementwise
    operations and stacks only), so with tensor lengths it is differentiable and traceable and
    the lengths can be inputs of an exported graph.

    Parameters
    ----------
    upper_arm, forearm : float or array (...)
        Shoulder-elbow d3 and elbow-wrist d5 lengths [m]; torch tensors give torch outputs.
    body_mass_kg : float or array (...)
        Subject body mass [kg].
    exo : ExoInertia
        Exoskeleton links.
    arm : ArmInertia
        Anthropometric table (default de Leva 1996 males).

    Returns
    -------
    LinkParams
        Shapes (..., 5), (..., 5, 3), (..., 5, 3, 3), (..., 5, 3); same array type as the lengths
        (torch: float64 unless the inputs are another floating dtype).
    """
    d3, d5, mass = _as_arrays(upper_arm, forearm, body_mass_kg)
    parts = link_components(d3, d5, mass, exo, arm)
    zero = d3 * 0.0 + d5 * 0.0 + mass * 0.0  # broadcast shape, dtype and device

    def full(x: Any) -> Any:
        return x + zero

    return LinkParams(
        mass=_stack([full(m) for m in parts.mass], -1),
        first_moment=_stack([_stack([full(v) for v in h], -1) for h in parts.first_moment], -2),
        inertia=_stack([_stack([_stack([full(v) for v in row], -1) for row in inertia], -2)
                        for inertia in parts.inertia], -3),
        joint_origin=_stack([_stack([full(v) for v in o], -1) for o in parts.joint_origin], -2),
    )


def link_params_torch(
    upper_arm: Any,
    forearm: Any,
    body_mass_kg: Any = DEFAULT_BODY_MASS_KG,
    exo: ExoInertia = DEFAULT_EXO,
    arm: ArmInertia = DE_LEVA_MALE,
) -> LinkParams:
    """`link_params` as float64 torch tensors, whatever the input type (e.g. lengths (B,))."""
    return link_params(*_float64_tensors(upper_arm, forearm, body_mass_kg), exo, arm)


def link_components_torch(
    upper_arm: Any,
    forearm: Any,
    body_mass_kg: Any = DEFAULT_BODY_MASS_KG,
    exo: ExoInertia = DEFAULT_EXO,
    arm: ArmInertia = DE_LEVA_MALE,
) -> LinkComponents:
    """`link_components` of float64 torch lengths, whatever the input type (e.g. (B, 1))."""
    return link_components(*_float64_tensors(upper_arm, forearm, body_mass_kg), exo, arm)


def _float64_tensors(*values: Any) -> tuple[Any, ...]:
    import torch

    return tuple(torch.as_tensor(v, dtype=torch.float64) for v in values)


def link_inertials(
    upper_arm: float,
    forearm: float,
    body_mass_kg: float = DEFAULT_BODY_MASS_KG,
    exo: ExoInertia = DEFAULT_EXO,
    arm: ArmInertia = DE_LEVA_MALE,
) -> tuple[LinkInertial, ...]:
    """Per-link mass, CoM and inertia about the CoM (human + exoskeleton) for one subject.

    Parameters
    ----------
    upper_arm, forearm : float
        Arm lengths d3, d5 [m].
    body_mass_kg : float
        Subject body mass [kg].
    exo, arm : ExoInertia, ArmInertia
        Exoskeleton links and anthropometric table.

    Returns
    -------
    tuple of 5 LinkInertial
        In `LINKS` order; a massless link has com 0 and inertia 0.
    """
    p = link_params(float(upper_arm), float(forearm), float(body_mass_kg), exo, arm)
    out = []
    for i, name in enumerate(LINKS):
        m = float(p.mass[i])
        com = p.first_moment[i] / m if m > 0 else np.zeros(3)
        inertia = p.inertia[i] - m * (com @ com * np.eye(3) - np.outer(com, com))
        out.append(LinkInertial(name, m, com, 0.5 * (inertia + inertia.T)))
    return tuple(out)


def link_params_from_inertials(
    inertials: tuple[LinkInertial, ...], upper_arm: float, forearm: float
) -> LinkParams:
    """float64 torch `LinkParams` (unbatched) for arbitrary per-link inertials (`LINKS` order)."""
    import torch

    mass = np.array([li.mass for li in inertials], dtype=float)
    com = np.stack([np.asarray(li.com, dtype=float) for li in inertials])
    inertia = np.stack([np.asarray(li.inertia, dtype=float) for li in inertials])
    cc = np.einsum("ij,ij->i", com, com)
    shift = cc[:, None, None] * np.eye(3) - np.einsum("ij,ik->ijk", com, com)
    origin = np.zeros((5, 3))
    origin[3, 2], origin[4, 2] = -upper_arm, -forearm
    return LinkParams(
        *(
            torch.as_tensor(a, dtype=torch.float64)
            for a in (mass, mass[:, None] * com, inertia + mass[:, None, None] * shift, origin)
        )
    )


# ------------------------------------------------------------------------------------- URDF


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in values)  # shortest round-trip text


def urdf_from_inertials(
    upper_arm: float,
    forearm: float,
    limits_rad: np.ndarray,
    velocity_rad_s: np.ndarray,
    inertials: tuple[LinkInertial, ...],
    name: str = "nesm_wrist",
) -> str:
    """`pipeline.core.urdf.nesm_urdf` with an ``<inertial>`` element per moving link.

    Existing ``<inertial>`` elements of those links are replaced; massless links get none. The
    four NESM joints' ``effort`` limits are set to `SEA_PEAK_NM` (wPS keeps nesm_urdf's value,
    the paper gives none). Kinematics are untouched.

    Parameters
    ----------
    upper_arm, forearm : float
        Arm lengths [m].
    limits_rad : array (5, 2)
        Joint ranges [rad].
    velocity_rad_s : array (5,)
        Joint speed limits [rad/s].
    inertials : tuple of 5 LinkInertial
        Mass, CoM and inertia at the CoM of each link of `LINKS`.
    """
    root = ET.fromstring(nesm_urdf(upper_arm, forearm, limits_rad, velocity_rad_s, name))
    links = {el.get("name"): el for el in root.iter("link")}
    for li in inertials:
        link = links[li.name]
        for old in link.findall("inertial"):
            link.remove(old)
        if li.mass <= 0:
            continue
        inertial = ET.Element("inertial")
        ET.SubElement(inertial, "origin", xyz=_fmt(li.com), rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=_fmt([li.mass]))
        t = np.asarray(li.inertia, dtype=float)
        entries = {"ixx": (0, 0), "ixy": (0, 1), "ixz": (0, 2), "iyy": (1, 1), "iyz": (1, 2)}
        entries["izz"] = (2, 2)
        ET.SubElement(inertial, "inertia", {k: _fmt([t[ij]]) for k, ij in entries.items()})
        link.insert(0, inertial)
    for joint in root.iter("joint"):
        if joint.get("name") in JOINTS[:4]:
            peak = SEA_PEAK_NM[JOINTS.index(joint.get("name"))]
            joint.find("limit").set("effort", f"{peak:g}")
    ET.indent(root, "  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def urdf_with_inertia(
    upper_arm: float,
    forearm: float,
    limits_rad: np.ndarray,
    velocity_rad_s: np.ndarray,
    body_mass_kg: float = DEFAULT_BODY_MASS_KG,
    exo: ExoInertia = DEFAULT_EXO,
    arm: ArmInertia = DE_LEVA_MALE,
) -> str:
    """URDF text of the chain with the human (de Leva) + exoskeleton inertials of each link.

    Parameters
    ----------
    upper_arm, forearm : float
        Arm lengths d3, d5 [m].
    limits_rad : array (5, 2)
        Joint ranges [rad].
    velocity_rad_s : array (5,)
        Joint speed limits [rad/s].
    body_mass_kg : float
        Subject body mass [kg].
    exo, arm : ExoInertia, ArmInertia
        Exoskeleton links and anthropometric table.
    """
    inertials = link_inertials(upper_arm, forearm, body_mass_kg, exo, arm)
    return urdf_from_inertials(upper_arm, forearm, limits_rad, velocity_rad_s, inertials)


# ------------------------------------------------------------------------------- Pinocchio

_ANY_LIMITS = np.tile([-math.pi, math.pi], (5, 1))  # RNEA ignores limits


def _pinocchio_model_from_urdf(urdf: str):
    import pinocchio

    model = pinocchio.buildModelFromXML(urdf)
    if tuple(model.names[1:]) != JOINTS:
        raise ValueError(f"unexpected joint order in the URDF model: {tuple(model.names[1:])}")
    model.gravity.linear = np.array([0.0, 0.0, -GRAVITY])
    return model


@lru_cache(maxsize=64)
def pinocchio_model(
    upper_arm: float,
    forearm: float,
    body_mass_kg: float = DEFAULT_BODY_MASS_KG,
    exo: ExoInertia = DEFAULT_EXO,
    arm: ArmInertia = DE_LEVA_MALE,
):
    """Pinocchio model of `urdf_with_inertia` (cached per arm lengths, mass and tables)."""
    urdf = urdf_with_inertia(
        upper_arm, forearm, _ANY_LIMITS, np.full(5, 10.0), body_mass_kg, exo, arm
    )
    return _pinocchio_model_from_urdf(urdf)


def inverse_dynamics_pinocchio(
    q: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    upper_arm: float,
    forearm: float,
    body_mass_kg: float = DEFAULT_BODY_MASS_KG,
    exo: ExoInertia = DEFAULT_EXO,
    arm: ArmInertia = DE_LEVA_MALE,
    inertials: tuple[LinkInertial, ...] | None = None,
) -> np.ndarray:
    """Joint torques by Pinocchio's RNEA (the reference implementation).

    Parameters
    ----------
    q, qd, qdd : array (..., 5)
        Joint positions [rad], velocities [rad/s], accelerations [rad/s^2] (`JOINTS` order);
        broadcast against each other.
    upper_arm, forearm : float
        Arm lengths d3, d5 [m] (one model per call; it is cached).
    body_mass_kg : float
        Subject body mass [kg].
    exo, arm : ExoInertia, ArmInertia
        Exoskeleton links and anthropometric table.
    inertials : tuple of 5 LinkInertial, optional
        Explicit link inertials instead of body mass / exo / arm (model not cached).

    Returns
    -------
    ndarray (..., 5)
        Torques [Nm] the joints must apply (gravity included, z up).
    """
    import pinocchio

    if inertials is None:
        model = pinocchio_model(float(upper_arm), float(forearm), float(body_mass_kg), exo, arm)
    else:
        urdf = urdf_from_inertials(upper_arm, forearm, _ANY_LIMITS, np.full(5, 10.0), inertials)
        model = _pinocchio_model_from_urdf(urdf)
    data = model.createData()
    q, qd, qdd = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (q, qd, qdd)))
    shape = q.shape
    flat = [np.ascontiguousarray(x.reshape(-1, 5)) for x in (q, qd, qdd)]
    tau = np.empty_like(flat[0])
    for r in range(tau.shape[0]):
        tau[r] = pinocchio.rnea(model, data, flat[0][r], flat[1][r], flat[2][r])
    return tau.reshape(shape)


# ----------------------------------------------------------------------------- torch RNEA


def _rotate(axis: int, c: Any, s: Any, v: tuple, transpose: bool = False) -> tuple:
    """R v (or R^T v) for a rotation about principal `axis` with cosine c and sine s (component
    tuples; structural zeros skipped)."""
    x, y, z = v
    if transpose:  # R^T: the rotation by -angle; written with s, not -s (no negation node)
        if axis == 0:
            return (x, _plus(_mul(c, y), _mul(s, z)), _minus(_mul(c, z), _mul(s, y)))
        if axis == 1:
            return (_minus(_mul(c, x), _mul(s, z)), y, _plus(_mul(c, z), _mul(s, x)))
        return (_plus(_mul(c, x), _mul(s, y)), _minus(_mul(c, y), _mul(s, x)), z)
    if axis == 0:
        return (x, _minus(_mul(c, y), _mul(s, z)), _plus(_mul(s, y), _mul(c, z)))
    if axis == 1:
        return (_plus(_mul(c, x), _mul(s, z)), y, _minus(_mul(c, z), _mul(s, x)))
    return (_minus(_mul(c, x), _mul(s, y)), _plus(_mul(s, x), _mul(c, y)), z)


def _cross(a: tuple, b: tuple) -> tuple:
    return (_minus(_mul(a[1], b[2]), _mul(a[2], b[1])),
            _minus(_mul(a[2], b[0]), _mul(a[0], b[2])),
            _minus(_mul(a[0], b[1]), _mul(a[1], b[0])))


def _add(*vs: tuple) -> tuple:
    return tuple(_sum(parts) for parts in zip(*vs, strict=True))


def _scale(k: Any, v: tuple) -> tuple:
    return (_mul(k, v[0]), _mul(k, v[1]), _mul(k, v[2]))


def _on_axis(axis: int, value: Any) -> tuple:
    return tuple(value if j == axis else 0.0 for j in range(3))


def _components_of(params: LinkParams) -> LinkComponents:
    """A stacked `LinkParams` read entry by entry (no entry is known to be zero)."""
    m, h, inertia, p = params
    return LinkComponents(
        tuple(m[..., i] for i in range(5)),
        tuple(tuple(h[..., i, j] for j in range(3)) for i in range(5)),
        tuple(tuple(tuple(inertia[..., i, j, k] for k in range(3)) for j in range(3))
              for i in range(5)),
        tuple(tuple(p[..., i, j] for j in range(3)) for i in range(5)),
    )


def inverse_dynamics_torch(
    q: Any, qd: Any, qdd: Any, params: LinkParams | LinkComponents, gravity: float = GRAVITY,
    joint_axis: int = -1,
) -> Any:
    """Joint torques by a pure-torch recursive Newton-Euler algorithm (batched).

    Link frames as in `pipeline.core.urdf`; every vector is kept as three (...,) components and
    every product is written out, so the graph has only elementwise ops, indexing and sums
    (no matmul, no data-dependent control flow) and traces with ``torch.export``. Components
    that are zero by the chain's structure (the float 0.0, e.g. from `link_components`) are
    skipped, so they cost no graph node. Gravity enters as the base's fictitious upward
    acceleration (0, 0, +gravity).

    Parameters
    ----------
    q, qd, qdd : Tensor (..., 5)
        Joint positions [rad], velocities [rad/s], accelerations [rad/s^2] (`JOINTS` order);
        broadcast against each other.
    params : LinkParams or LinkComponents
        Tensors from `link_params` / `link_params_torch` / `link_params_from_inertials`, or the
        components of `link_components` / `link_components_torch` (fewer operations), with
        leading axes broadcasting against ``...`` (e.g. per-row arm lengths (B,) for q (B, 5);
        unsqueeze them to (B, 1) for trajectories q (B, T, 5)).
    gravity : float
        [m/s^2] along -z of the base frame.
    joint_axis : int
        Axis of q, qd, qdd (and of the result) that holds the five joints; ``...`` are the other
        axes, in order. ``0`` suits joint-major data (5, B, T): each joint's samples are then
        contiguous, which a compiled graph vectorises.

    Returns
    -------
    Tensor (..., 5)
        Torques [Nm] each joint must apply, in the broadcast shape of inputs and params (the
        joints on `joint_axis`).
    """
    import torch

    q, qd, qdd = torch.broadcast_tensors(q, qd, qdd)
    if joint_axis not in (-1, q.dim() - 1):
        q, qd, qdd = (x.movedim(joint_axis, -1) for x in (q, qd, qdd))
    parts = params if isinstance(params, LinkComponents) else _components_of(params)
    m, h, inertia, p = parts
    w: tuple = (0.0, 0.0, 0.0)  # angular velocity of the parent, parent frame
    dw: tuple = (0.0, 0.0, 0.0)  # its angular acceleration
    acc: tuple = (0.0, 0.0, gravity)  # linear acceleration of the parent's origin
    forces, moments, rotations = [], [], []
    for i, (axis, sign) in enumerate(_AXES):
        c, sin = torch.cos(q[..., i]), torch.sin(q[..., i])
        s = sin if sign > 0 else -sin
        rotations.append((c, s))
        origin = p[i]
        acc_parent = _add(acc, _cross(dw, origin), _cross(w, _cross(w, origin)))
        w_in = _rotate(axis, c, s, w, transpose=True)  # parent's angular velocity, this frame
        joint_w = _on_axis(axis, qd[..., i] if sign > 0 else -qd[..., i])
        w = _add(w_in, joint_w)
        joint_dw = _on_axis(axis, qdd[..., i] if sign > 0 else -qdd[..., i])
        dw = _add(_rotate(axis, c, s, dw, transpose=True), joint_dw, _cross(w_in, joint_w))
        acc = _rotate(axis, c, s, acc_parent, transpose=True)
        hi, inertia_i = h[i], inertia[i]

        def apply(v, inertia_i=inertia_i):
            return tuple(_sum(_mul(inertia_i[j][k], v[k]) for k in range(3)) for j in range(3))

        # Newton-Euler about the link origin with first moment h = m c.
        forces.append(_add(_scale(m[i], acc), _cross(dw, hi), _cross(w, _cross(w, hi))))
        moments.append(_add(apply(dw), _cross(w, apply(w)), _cross(hi, acc)))
    tau: list[Any] = [0.0] * 5
    f_child: tuple = (0.0, 0.0, 0.0)
    n_child: tuple = (0.0, 0.0, 0.0)
    for i in reversed(range(5)):
        f, n = _add(forces[i], f_child), _add(moments[i], n_child)
        axis, sign = _AXES[i]
        tau[i] = n[axis] if sign > 0 else -n[axis]
        c, s = rotations[i]
        f_child = _rotate(axis, c, s, f)  # into the parent frame
        n_child = _add(_rotate(axis, c, s, n), _cross(p[i], f_child))
    zero = torch.zeros_like(q[..., 0])
    full = torch.broadcast_tensors(*(t + zero if not torch.is_tensor(t) else t for t in tau))
    return torch.stack(full, dim=joint_axis if joint_axis >= 0 else -1)


# --------------------------------------------------------------------------- actuator limits


def sea_peak_torques(wps_peak_nm: float = math.inf) -> np.ndarray:
    """Peak torques (5,) [Nm]: 60, 60, 30, 30 (paper 2.1.1) and `wps_peak_nm` (not in the paper)."""
    return np.array(SEA_PEAK_NM[:4] + (float(wps_peak_nm),))


def torque_margins(tau: Any, peaks: Any = SEA_PEAK_NM, time_axis: int = -2) -> Any:
    """Worst per-joint margin, peak - max_t |tau|, over a trajectory.

    Parameters
    ----------
    tau : array or Tensor (..., T, 5)
        Joint torques along trajectories [Nm] (time on `time_axis`).
    peaks : sequence or array (5,)
        Per-joint peak torques [Nm]; default `SEA_PEAK_NM` (wPS inf, so its margin is inf).
    time_axis : int
        Axis of `tau` holding time; must not be the last (joint) axis.

    Returns
    -------
    array or Tensor (..., 5)
        Margins [Nm]; negative where a joint's peak is exceeded somewhere on the trajectory.
    """
    if _is_torch(tau):
        import torch

        peak = torch.as_tensor(peaks, dtype=tau.dtype, device=tau.device)
        return peak - torch.amax(torch.abs(tau), dim=time_axis)
    tau = np.asarray(tau, dtype=float)
    return np.asarray(peaks, dtype=float) - np.max(np.abs(tau), axis=time_axis)
