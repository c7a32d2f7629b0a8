"""Bit-for-bit check of the hot paths: does a change move any last digit?

A faster kernel that moves the last digit moves every stored run (the insertion task's
contacts amplify 1e-16 to 1e-3), so a speed change to the hot paths is taken only if it
keeps every output bit for bit (benchmarks/README.md). This writes a digest of each of
some 2,300 outputs of ``positions``, conditioning (fixed times, DoF subsets, velocities,
near-exact and loose via-points, correlated DoFs, contexts, batches), ``reps_weights``,
``weighted_fit`` and ``creps_weights``, in float64 and float32, from fixed seeds; run it
before and after the change, on the same machine with the same thread count::

    python tests/bitwise.py write before.txt     # on the old code
    python tests/bitwise.py check before.txt     # on the new: the outputs that differ

Digests differ across CPUs and BLAS builds (MKL picks its kernels by CPU), so compare only
files written on one machine. Not collected by pytest (it is no test_*.py).
"""

from __future__ import annotations

import hashlib
import sys
import warnings

import numpy as np
import torch

from vptorch import DMP, DMPPolicy, ViaPoint
from vptorch.objectives import creps_weights, reps_weights, weighted_fit


def outputs():
    """(name, digest) of every output, in a fixed order."""
    rng = np.random.default_rng(1)

    def digest(*tensors) -> str:
        h = hashlib.sha256()
        for t in tensors:
            h.update(t.detach().contiguous().cpu().numpy().tobytes())
        return h.hexdigest()[:16]

    for D, K in [(1, 5), (2, 10), (2, 60), (3, 7), (7, 6)]:
        dmp = DMP(D, K)
        P = dmp.num_params
        for dtype in (torch.float64, torch.float32):
            name = f"D{D} K{K} {dtype}"
            prior = DMPPolicy.from_prior(dmp, goal_variance=500.0, weight_variance=1e5,
                                         y0=torch.zeros(D, dtype=dtype))
            theta = torch.tensor(rng.normal(size=(20, P)), dtype=dtype)
            times = dmp.time_grid(50).to(dtype)
            yield f"{name} positions", digest(dmp.positions(theta, times, prior.y0))
            B = torch.tensor(rng.normal(size=(P, P)), dtype=dtype)
            correlated = DMPPolicy(dmp, prior.mean_matrix,
                                   B @ B.T / P + torch.eye(P, dtype=dtype), y0=prior.y0)
            for kind, policy in (("prior", prior), ("correlated", correlated)):
                for n in (1, 2, 5, 50):
                    for variance in (1e-4, 1e-12, 1.0):
                        ts = np.sort(rng.uniform(0.01, 1.0, n))
                        cases = {
                            "all DoFs": [ViaPoint(float(t), rng.normal(size=D), variance)
                                         for t in ts],
                            "last DoF": [ViaPoint(float(t), rng.normal(size=1), variance,
                                                  dofs=[D - 1]) for t in ts],
                            "velocity": [ViaPoint(float(t), rng.normal(size=D), variance,
                                                  derivative=1) for t in ts],
                        }
                        for case, vias in cases.items():
                            p = policy.condition(vias)
                            yield (f"{name} {kind} {n} {case} σ {variance:g}",
                                   digest(p.mean_matrix, p.scale_tril, p.loc))
                repeated = [ViaPoint(0.5, rng.normal(size=D), 1e-4) for _ in range(3)]
                p = policy.condition(repeated)
                yield f"{name} {kind} repeated", digest(p.mean_matrix, p.scale_tril, p.loc)
            A = torch.tensor(rng.normal(size=(P, 2)), dtype=dtype)
            contextual = DMPPolicy(dmp, A, prior.covariance_matrix, y0=prior.y0,
                                   context=torch.tensor([0.3, 1.0], dtype=dtype))
            vias = [ViaPoint(0.4, rng.normal(size=D), 1e-3),
                    ViaPoint(0.8, rng.normal(size=D), 1e-3)]
            p = contextual.condition(vias)
            yield f"{name} contextual", digest(p.mean_matrix, p.scale_tril, p.loc)
            batch = contextual.with_context(torch.tensor([[0.3, 1.0], [0.9, 1.0]], dtype=dtype))
            p = batch.condition(vias)
            yield f"{name} contextual batch", digest(p.mean_matrix, p.scale_tril, p.loc)
            mean, cov = p.trajectory_moments(times)
            yield f"{name} trajectory moments", digest(mean, cov)
    for i in range(300):
        n, P = int(rng.integers(2, 300)), int(rng.integers(1, 60))
        rewards = torch.tensor(rng.normal(size=n) * 10 ** rng.uniform(-3, 3))
        epsilon = float(rng.uniform(0.05, 3))
        w, eta = reps_weights(rewards, epsilon)
        yield f"reps {i}", digest(w, eta)
        yield f"reps float32 {i}", digest(*reps_weights(rewards.float(), epsilon))
        theta = torch.tensor(rng.normal(size=(n, P)))
        yield f"fit {i}", digest(*weighted_fit(theta, w))
        yield f"fit options {i}", digest(*weighted_fit(theta, w, min_variance=1e-6,
                                                       shrinkage=0.1))
        features = torch.tensor(np.c_[rng.uniform(-1, 1, size=(n, 2)), np.ones(n)])
        yield f"fit contextual {i}", digest(*weighted_fit(theta, w, features))
        if i % 10 == 0:
            yield f"creps {i}", digest(*creps_weights(rewards, features, epsilon))


def main() -> None:
    if len(sys.argv) != 3 or sys.argv[1] not in ("write", "check"):
        sys.exit(__doc__)
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")  # the at-start and convergence warnings of odd cases
    lines = [f"{name}\t{value}" for name, value in outputs()]
    if sys.argv[1] == "write":
        with open(sys.argv[2], "w") as f:
            f.write("\n".join(lines) + "\n")
        print(f"{len(lines)} outputs written to {sys.argv[2]}")
        return
    with open(sys.argv[2]) as f:
        stored = f.read().splitlines()
    differ = [now.split("\t")[0] for now, then in zip(lines, stored, strict=False) if now != then]
    if len(stored) != len(lines):
        differ.append(f"(the count: {len(stored)} stored, {len(lines)} now)")
    for name in differ:
        print("differs:", name)
    print(f"{len(lines) - len(differ)} of {len(lines)} outputs equal bit for bit")
    sys.exit(1 if differ else 0)


if __name__ == "__main__":
    main()
