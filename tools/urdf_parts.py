"""What the URDF generators share: numbers as the URDF writes them, a modified-DH joint origin, a link's cylinder."""

import numpy as np


def f(values) -> str:
    """Numbers as written in the URDF: full precision, with the 1e-17 residues of cos(π/2)·d dropped."""
    return " ".join(repr(0.0 if abs(float(v)) < 1e-12 else float(v)) for v in values)


def origin(a: float, d: float, alpha: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The joint origin of a modified (Craig) DH step Rx(α)·Tx(a)·Rz(θ)·Tz(d): xyz and rpy."""
    return (a, -d * np.sin(alpha), d * np.cos(alpha)), (alpha, 0.0, 0.0)


def segment(xyz, radius: float = 0.05, material: str = "white") -> str:
    """A cylinder from a link's origin to the next joint's origin (in the link's frame)."""
    v = np.asarray(xyz, float)
    n = np.linalg.norm(v)
    if n < 1e-9:
        return ""
    d = v / n
    rpy = (0.0, np.arctan2(np.hypot(d[0], d[1]), d[2]), np.arctan2(d[1], d[0]))
    return (f'    <visual><origin xyz="{f(v / 2)}" rpy="{f(rpy)}"/><geometry><cylinder radius="{radius}" '
            f'length="{n:.6g}"/></geometry><material name="{material}"/></visual>')
