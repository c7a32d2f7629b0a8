"""Write ``arm7.urdf``: a 7-DoF arm of primitive geometry with KUKA-iiwa-like proportions.

    python models/make_arm_urdf.py          # rewrites models/arm7.urdf

Joint offsets follow the LBR iiwa 14's published dimensions (0.36 m to the shoulder, 0.42 m
upper arm, 0.40 m forearm, 0.126 m wrist to flange) with its axis pattern z, y, z, −y, z, y,
z; joint limits and effort limits are the iiwa 14's. Links are capsule-like cylinders with
solid-cylinder inertials. A peg (a 12 cm cylinder of 1.5 cm radius) is fixed to the flange,
and a massless ``peg_tip`` link marks its end. The ``<mujoco>`` block keeps fixed links
from being fused so that MuJoCo keeps a body (and site) for the tip.
"""

from __future__ import annotations

import math
from pathlib import Path

# name, offset of the joint from the previous one (z, m), axis, limit (deg), effort (N m),
# link radius, link mass
JOINTS = [
    ("a1", 0.1575, (0, 0, 1), 170, 320, 0.07, 4.0),
    ("a2", 0.2025, (0, 1, 0), 120, 320, 0.07, 4.0),
    ("a3", 0.2045, (0, 0, 1), 170, 176, 0.06, 3.0),
    ("a4", 0.2155, (0, -1, 0), 120, 176, 0.06, 2.7),
    ("a5", 0.1845, (0, 0, 1), 170, 110, 0.055, 1.7),
    ("a6", 0.2155, (0, 1, 0), 120, 40, 0.05, 1.8),
    ("a7", 0.0810, (0, 0, 1), 175, 40, 0.045, 0.3),
]
FLANGE = 0.045
PEG_LENGTH, PEG_RADIUS, PEG_MASS = 0.12, 0.015, 0.1
DAMPING = 2.0


def inertial(mass: float, radius: float, length: float, z: float) -> str:
    ixx = mass * (3 * radius**2 + length**2) / 12
    izz = mass * radius**2 / 2
    return (f'<inertial><origin xyz="0 0 {z:.4f}"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx:.6g}" iyy="{ixx:.6g}" izz="{izz:.6g}" ixy="0" ixz="0" iyz="0"/>'
            "</inertial>")


def cylinder(radius: float, length: float, z: float, tag: str) -> str:
    return (f'<{tag}><origin xyz="0 0 {z:.4f}"/><geometry><cylinder radius="{radius}" '
            f'length="{length:.4f}"/></geometry></{tag}>')


def link(name: str, radius: float, length: float, mass: float) -> str:
    z = length / 2
    return (f'<link name="{name}">{inertial(mass, radius, length, z)}'
            f'{cylinder(radius, length, z, "visual")}{cylinder(radius, length, z, "collision")}'
            "</link>")


def build() -> str:
    parts = ['<?xml version="1.0"?>', '<robot name="arm7">',
             '<mujoco><compiler fusestatic="false" discardvisual="true"/></mujoco>',
             link("base", 0.09, JOINTS[0][1], 5.0)]
    parent = "base"
    for i, (name, offset, axis, limit, effort, radius, mass) in enumerate(JOINTS):
        child = f"link{i + 1}"
        length = JOINTS[i + 1][1] if i + 1 < len(JOINTS) else FLANGE
        parts.append(
            f'<joint name="{name}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="0 0 {offset}"/>'
            f'<axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>'
            f'<limit lower="{-math.radians(limit):.6f}" upper="{math.radians(limit):.6f}" '
            f'effort="{effort}" velocity="2.0"/><dynamics damping="{DAMPING}"/></joint>')
        parts.append(link(child, radius, length, mass))
        parent = child
    parts.append(f'<joint name="peg_mount" type="fixed"><parent link="{parent}"/>'
                 f'<child link="peg"/><origin xyz="0 0 {FLANGE}"/></joint>')
    parts.append(f'<link name="peg">{inertial(PEG_MASS, PEG_RADIUS, PEG_LENGTH, PEG_LENGTH / 2)}'
                 f'{cylinder(PEG_RADIUS, PEG_LENGTH, PEG_LENGTH / 2, "visual")}'
                 f'{cylinder(PEG_RADIUS, PEG_LENGTH, PEG_LENGTH / 2, "collision")}</link>')
    parts.append('<joint name="peg_tip_mount" type="fixed"><parent link="peg"/>'
                 f'<child link="peg_tip"/><origin xyz="0 0 {PEG_LENGTH}"/></joint>')
    parts.append('<link name="peg_tip"/>')
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


if __name__ == "__main__":
    out = Path(__file__).resolve().parent / "arm7.urdf"
    out.write_text(build())
    print(f"wrote {out}")
