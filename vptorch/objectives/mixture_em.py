r"""The E-step of reward-weighted EM for a mixture policy: each episode's share of each component.

Notation: N episodes θ_i with returns R_i, K components π_k = N(θ; μ_k, Σ_k) with weights
w_k. The M-step refits component k to the episodes with weights s_ik (the shares, N × K) by
the weighted fit (:func:`~vptorch.objectives.weighted_fit`), and the new weights are
w'_k ∝ m_k (the mass). Two ways to share:

Per component (each component is a REPS of its own). Component k drew the episodes
I_k = {i : o_i = k} (o_i the owner, N_k ≈ w_k N of them), and

.. math::

    s_{ik} = [o_i = k]\, d^{(k)}_i, \qquad d^{(k)} = \text{REPS weights of } \{R_i\}_{i ∈ I_k},
    \qquad m_k = w_k

so a worse solution is refined rather than dropped; only via-points move the weights.

EM (one REPS over all episodes, drawn from the mixture). With REPS weights d_i ∝ e^{R_i / η}
over all N and the responsibilities r_ik = w_k π_k(θ_i) / Σ_l w_l π_l(θ_i):

.. math::

    s_{ik} = d_i\, r_{ik}, \qquad m_k = \sum_i s_{ik}

so the better solution takes the weight (Neumann 2011's reward-weighted EM).
"""

from __future__ import annotations

import torch

from .duals import reps_weights

__all__ = ["em_shares", "per_component_shares"]


def per_component_shares(rewards, owners, num_components: int, epsilon: float):
    r"""Shares s_ik of per-component REPS: each component's REPS weights of its own episodes.

    Parameters
    ----------
    rewards : tensor (N,)
    owners : tensor (N,) of int
        o_i, the component that drew episode i; every component must own an episode.
    num_components : int
        K.
    epsilon : float
        Every component's REPS bound ε.

    Returns
    -------
    shares : tensor (N, K)
        Column k holds component k's normalised weights on its episodes, 0 elsewhere.
    eta : tensor (K,)
        Each component's temperature η_k.
    """
    owners = torch.as_tensor(owners, device=rewards.device)
    if owners.shape != rewards.shape or owners.is_floating_point():
        raise ValueError(f"owners must be integers of the rewards' shape {tuple(rewards.shape)}, "
                         f"got {owners.dtype} of shape {tuple(owners.shape)}")
    if owners.numel() and (int(owners.min()) < 0 or int(owners.max()) >= num_components):
        raise ValueError(f"owners must be component indices in [0, {num_components}), got "
                         f"{int(owners.min())} … {int(owners.max())}")
    shares = torch.zeros(rewards.shape[0], num_components, dtype=rewards.dtype,
                         device=rewards.device)
    etas = []
    for k in range(num_components):
        mine = owners == k
        if not bool(mine.any()):
            raise ValueError(f"component {k} owns no episode: each needs its own to be updated")
        w_k, eta_k = reps_weights(rewards[mine], epsilon)
        shares[mine, k] = w_k
        etas.append(eta_k)
    return shares, torch.stack(etas)


def em_shares(rewards, log_joint, epsilon: float):
    r"""Shares s_ik = d_i r_ik of reward-weighted EM.

    Parameters
    ----------
    rewards : tensor (N,)
    log_joint : tensor (N, K)
        log w_k + log π_k(θ_i): the responsibilities are its softmax over k.
    epsilon : float
        REPS's bound ε on the weights d over all episodes.

    Returns
    -------
    shares : tensor (N, K)
    eta : tensor ()
        The temperature of d.
    """
    if log_joint.dim() != 2 or log_joint.shape[0] != rewards.shape[0]:
        raise ValueError(f"log_joint must have shape ({rewards.shape[0]}, K), got "
                         f"{tuple(log_joint.shape)}")
    weights, eta = reps_weights(rewards, epsilon)
    return weights[:, None] * torch.softmax(log_joint, -1), eta
