"""Level I, the inertial model: pseudo-inertia matrices H_k and gravity loads F_Gk.

Both are constants of a run (no per-tick input); they are computed once and published once.
"""

from __future__ import annotations

import numpy as np

from .nodes import Kind, Params, Role

__all__ = ["FG", "H", "pseudo_inertia"]


def pseudo_inertia(mass: np.ndarray, com: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """H = integral of r r^T dm over the link, r = (x, y, z, 1) in the link's frame.

    From mass m, centre of mass c and rotational inertia I_c about the COM:
    I_o = I_c + m(|c|^2 E - c c^T), Sigma = tr(I_o)/2 E - I_o, H = [[Sigma, m c], [m c^T, m]].
    (N,), (N, 3), (N, 3, 3) -> (N, 4, 4).
    """
    cc = com[:, :, None] * com[:, None, :]
    eye = np.eye(3)
    m = mass[:, None, None]
    I_o = inertia + m * (np.trace(cc, axis1=1, axis2=2)[:, None, None] * eye - cc)
    sigma = 0.5 * np.trace(I_o, axis1=1, axis2=2)[:, None, None] * eye - I_o
    H = np.zeros((len(mass), 4, 4))
    H[:, :3, :3] = sigma
    H[:, :3, 3] = H[:, 3, :3] = mass[:, None] * com
    H[:, 3, 3] = mass
    return H


def _H(p: Params) -> np.ndarray:
    return pseudo_inertia(p["mass"][:, 0], p["com"][..., 0], p["inertia"][..., 0])[..., None]


def _FG(p: Params, H: np.ndarray) -> np.ndarray:
    """F_Gk = g~ (m_k c~_k)^T with g~ = (g, 0): tr(F_Gk dA^T) = m_k g . (dA c~_k), eq. (5)."""
    g = np.zeros((len(p["gravity"]), 4, 1))
    g[:, :3] = p["gravity"]
    return g[:, :, None, :] * H[:, None, :, 3, :]


H = Kind(
    "H",
    "I",
    "H_k: 4x4 pseudo-inertia of link k in its own frame (Pinocchio's model.inertias[k])",
    kernel=_H,
    constant=True,
)
FG = Kind(
    "FG",
    "I",
    "F_Gk: 4x4 gravity load of link k, g~ (m_k c~_k)^T, for eq. (5)",
    roles=(Role("H", ("H",)),),
    kernel=_FG,
    constant=True,
)
