"""Losses of the visual mapping model (paper 001, eq. 2 and 3).

Both compare a predicted ``dr_hat`` with the ground truth ``dr`` (B, 7): translation (3) +
unit quaternion (4). The rotation error is the angle between the two quaternions (a metric on
SO(3)), not a difference of Euler angles.

* :func:`absolute_loss`, eq. (2) (F. Tokuda et al.): ``alpha |t_hat - t| + beta angle(q_hat, q)``.
* :func:`relative_loss`, eq. (3) (the paper's): each error divided by the size of the true motion,
  ``|t|`` and ``angle(q, identity)``. The paper's own zero-motion triples ``(s_i, s_i, 0)`` make
  these zero, so the denominators have a floor (``floor_t``, ``floor_r``): a departure from the
  printed equation, which is undefined there.
"""

from __future__ import annotations

import torch

_EPS = 1e-12


def quaternion_angle(q_a: torch.Tensor, q_b: torch.Tensor) -> torch.Tensor:
    """Rotation angle (rad) between unit quaternions (B, 4), (B, 4) -> (B,); sign-invariant.

    ``2 atan2(|vec(q_a^* q_b)|, |w(q_a^* q_b)|)``, smooth near zero unlike ``2 acos|<q_a, q_b>|``.
    """
    wa, va = q_a[:, :1], q_a[:, 1:]
    wb, vb = q_b[:, :1], q_b[:, 1:]
    w = (wa * wb + (va * vb).sum(1, keepdim=True)).squeeze(1)
    v = wa * vb - wb * va - torch.linalg.cross(va, vb, dim=1)
    vn = torch.sqrt((v * v).sum(1) + _EPS)
    return 2.0 * torch.atan2(vn, w.abs())


def _errors(dr_hat: torch.Tensor, dr: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    dt = dr_hat[:, :3] - dr[:, :3]
    e_t = torch.sqrt((dt * dt).sum(1) + _EPS)
    e_r = quaternion_angle(dr_hat[:, 3:], dr[:, 3:])
    return e_t, e_r


def absolute_loss(
    dr_hat: torch.Tensor, dr: torch.Tensor, alpha: float = 1.0, beta: float = 1.0
) -> torch.Tensor:
    """Eq. (2), batch mean."""
    e_t, e_r = _errors(dr_hat, dr)
    return (alpha * e_t + beta * e_r).mean()


def relative_loss(
    dr_hat: torch.Tensor,
    dr: torch.Tensor,
    floor_t: float,
    floor_r: float,
    alpha: float = 1.0,
    beta: float = 1.0,
) -> torch.Tensor:
    """Eq. (3) with floors on the denominators, batch mean."""
    if not (floor_t > 0.0 and floor_r > 0.0):
        raise ValueError(f"loss floors must be > 0, got {floor_t}, {floor_r}")
    e_t, e_r = _errors(dr_hat, dr)
    size_t = torch.sqrt((dr[:, :3] ** 2).sum(1)).clamp_min(floor_t)
    identity = torch.zeros_like(dr[:, 3:])
    identity[:, 0] = 1.0
    size_r = quaternion_angle(dr[:, 3:], identity).clamp_min(floor_r)
    return (alpha * e_t / size_t + beta * e_r / size_r).mean()
