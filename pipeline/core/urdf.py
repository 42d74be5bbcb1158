"""The NESM + wrist chain as URDF, generated from the same constants as `pipeline.core.kinematics`.

`pipeline/core/robots/nesm.urdf` is this output for the volunteer (params `subject`) and the
mechanical ranges (params `limits`); a test regenerates it and compares, so the shipped file
cannot drift from the Python model, and another test loads it with a third-party URDF library
and checks its FK against ours.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.core.kinematics import HAND_AT_ZERO, JOINTS

# (joint, parent link, child link, origin xyz as a function of (d3, d5), axis)
_CHAIN = (
    ("sAA", "base_link", "shoulder_aa_link", lambda d3, d5: (0.0, 0.0, 0.0), (1, 0, 0)),
    ("sFE", "shoulder_aa_link", "shoulder_fe_link", lambda d3, d5: (0.0, 0.0, 0.0), (0, 1, 0)),
    ("sIE", "shoulder_fe_link", "upper_arm_link", lambda d3, d5: (0.0, 0.0, 0.0), (0, 0, -1)),
    ("eFE", "upper_arm_link", "forearm_link", lambda d3, d5: (0.0, 0.0, -d3), (0, -1, 0)),
    ("wPS", "forearm_link", "wrist_link", lambda d3, d5: (0.0, 0.0, -d5), (0, 0, -1)),
)


def _fmt(values) -> str:
    return " ".join(f"{float(v):.12g}" for v in values)


def nesm_urdf(
    upper_arm: float,
    forearm: float,
    limits_rad: np.ndarray,
    velocity_rad_s: np.ndarray,
    name: str = "nesm_wrist",
) -> str:
    """URDF text of the chain for arm lengths [m], joint ranges (5, 2) and speeds (5,) [rad/s]."""
    hand_rpy = Rotation.from_matrix(HAND_AT_ZERO).as_euler("xyz")  # URDF rpy = extrinsic xyz
    links = ["base_link"] + [c[2] for c in _CHAIN] + ["hand"]
    visuals = {
        "upper_arm_link": (upper_arm, 0.045),
        "forearm_link": (forearm, 0.035),
    }
    lines = ['<?xml version="1.0"?>', f'<robot name="{name}">']
    for link in links:
        if link in visuals:
            length, radius = visuals[link]
            lines += [
                f'  <link name="{link}">',
                "    <visual>",
                f'      <origin xyz="0 0 {-length / 2:.12g}" rpy="0 0 0"/>',
                f'      <geometry><cylinder length="{length:.12g}" radius="{radius}"/></geometry>',
                "    </visual>",
                "  </link>",
            ]
        else:
            lines.append(f'  <link name="{link}"/>')
    for k, (joint, parent, child, origin, axis) in enumerate(_CHAIN):
        lo, hi = limits_rad[JOINTS.index(joint)]
        lines += [
            f'  <joint name="{joint}" type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="{child}"/>',
            f'    <origin xyz="{_fmt(origin(upper_arm, forearm))}" rpy="0 0 0"/>',
            f'    <axis xyz="{_fmt(axis)}"/>',
            f'    <limit lower="{lo:.12g}" upper="{hi:.12g}" effort="60" '
            f'velocity="{velocity_rad_s[k]:.12g}"/>',
            "  </joint>",
        ]
    lines += [
        '  <joint name="hand_fixed" type="fixed">',
        '    <parent link="wrist_link"/>',
        '    <child link="hand"/>',
        f'    <origin xyz="0 0 0" rpy="{_fmt(hand_rpy)}"/>',
        "  </joint>",
        "</robot>",
        "",
    ]
    return "\n".join(lines)


def urdf_for_params(params) -> str:
    """The URDF for the volunteer and limits of a validated `Params`."""
    return nesm_urdf(
        params.subject.upper_arm_m,
        params.subject.forearm_m,
        params.limits.mechanical_deg.as_array_rad(),
        params.limits.velocity_deg_s.as_array_rad(),
    )


if __name__ == "__main__":  # regenerate the shipped file: python -m pipeline.urdf
    from pathlib import Path

    from pipeline.core.params import load_params

    Path("pipeline/core/robots/nesm.urdf").write_text(urdf_for_params(load_params()))
