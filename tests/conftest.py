import os
import socket

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering, before mujoco loads

import numpy as np  # noqa: E402
import pytest
import torch
from scipy.integrate import solve_ivp

torch.set_default_dtype(torch.float64)


def ode_solve(dmp, theta, times, y0, yd0):
    """Integrate Eq. (1) numerically (DOP853, rtol 1e-12): the independent reference.

    The forcing term is evaluated from its definition, Eqs. (3)–(4), in NumPy.
    """
    D, K = dmp.num_dofs, dmp.num_basis
    th = np.asarray(theta, dtype=float).reshape(D, K + 1)
    c = dmp.centers.numpy()
    h = dmp.widths.numpy()
    tau, a, b, az = dmp.tau, dmp.alpha, dmp.beta, dmp.alpha_z

    def forcing(t):
        z = np.exp(-tau * az * t)
        logits = -0.5 * (z - c) ** 2 / h
        phi = np.exp(logits - logits.max())  # same ratio as Eq. (3)
        return th[:, 1:] @ (phi * z / phi.sum())

    def rhs(t, x):
        y, v = x[:D], x[D:]
        acc = tau**2 * a * (b * (th[:, 0] - y) - v / tau) + tau**2 * forcing(t)
        return np.concatenate([v, acc])

    times = np.asarray(times, dtype=float)
    x0 = np.concatenate([np.asarray(y0, float), np.asarray(yd0, float)])
    sol = solve_ivp(rhs, (0.0, float(times.max())), x0, method="DOP853", rtol=1e-12,
                    atol=1e-14, t_eval=times, max_step=1e-3 / tau)
    states = sol.y.T
    acc = np.stack([rhs(t, x)[D:] for t, x in zip(times, states, strict=True)])
    return states[:, :D], states[:, D:], acc


def free_port() -> int:
    """A free TCP port on the loopback (viser takes no port 0)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def arm_mujoco():
    """(model, data) of the insertion arm's MuJoCo model, for its kinematics."""
    import mujoco

    from vptorch.envs.insertion import build_model

    model = build_model()
    return model, mujoco.MjData(model)


def mujoco_tip(mj, q):
    """The tool tip's position (3,) and rotation (3, 3) at joint angles ``q`` (7,), by
    MuJoCo's kinematics on ``mj`` = :func:`arm_mujoco`'s (model, data)."""
    import mujoco

    model, data = mj
    data.qpos[:] = np.asarray(q)
    mujoco.mj_kinematics(model, data)
    return data.site("tip").xpos.copy(), data.site("tip").xmat.reshape(3, 3).copy()


def assert_json_close(actual, expected, rtol: float, path: str = "") -> None:
    """``actual`` equals the JSON-like ``expected`` in every key, length and non-float, and
    in every float to ``rtol`` relative (of the larger magnitude); the message names the path.

    For stored references replayed where the arithmetic differs from the machine that wrote
    them: MKL picks its kernels by CPU (an AMD EPYC here runs its AVX2 path), so the same
    code moves the last digits, which conditioning and learning then amplify.
    """
    if isinstance(expected, dict):
        assert isinstance(actual, dict) and actual.keys() == expected.keys(), path
        for key in expected:
            assert_json_close(actual[key], expected[key], rtol, f"{path}/{key}")
    elif isinstance(expected, list):
        assert isinstance(actual, list) and len(actual) == len(expected), path
        for i, (a, e) in enumerate(zip(actual, expected, strict=True)):
            assert_json_close(a, e, rtol, f"{path}[{i}]")
    elif isinstance(expected, float) and not isinstance(actual, bool):
        assert isinstance(actual, (int, float)), path
        scale = max(abs(actual), abs(expected))
        assert abs(actual - expected) <= rtol * scale, (
            f"{path}: {actual!r} against {expected!r} (relative "
            f"{abs(actual - expected) / scale:.3g} > {rtol:g})")
    else:
        assert actual == expected, f"{path}: {actual!r} against {expected!r}"


def departures(caught) -> list[str]:
    """The replay's "departs from the log" warnings among ``caught`` (warning records)."""
    return [str(w.message) for w in caught if "departs from the log" in str(w.message)]


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def assert_sample_moments(samples, mean, cov, k=5.0):
    """Sample mean and covariance within k standard errors of the stated moments.

    ``samples`` (n, …, D); ``mean`` (…, D); ``cov`` (…, D, D). The standard errors are
    sqrt(Σ_ii / n) for the mean and sqrt((Σ_ii Σ_jj + Σ_ij²) / n) for Σ_ij (Gaussian data).
    """
    n = samples.shape[0]
    d = cov.diagonal(dim1=-2, dim2=-1)
    assert torch.all((samples.mean(0) - mean).abs() <= k * (d / n).sqrt() + 1e-12)
    centred = samples - samples.mean(0)
    emp = torch.einsum("n...i,n...j->...ij", centred, centred) / (n - 1)
    se = ((d.unsqueeze(-1) * d.unsqueeze(-2) + cov**2) / n).sqrt()
    assert torch.all((emp - cov).abs() <= k * se + 1e-12)


def offscreen_rendering():
    """Whether MuJoCo can render offscreen here (an EGL or OSMesa platform exists)."""
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
    try:
        mujoco.Renderer(model, 8, 8).close()
    except Exception:  # mujoco raises several kinds when no OpenGL platform loads
        return False
    return True


needs_rendering = pytest.mark.skipif(not offscreen_rendering(),
                                     reason="no OpenGL platform for MuJoCo's offscreen renderer")


@pytest.fixture(scope="session")
def ray_cluster():
    """One real local Ray cluster for the test session (Ray 2.60 has no local_mode). Its
    workers import train/common.py and benchmarks/policy_search.py from this checkout."""
    ray = pytest.importorskip("ray")
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": f"{root / 'train'}:{root / 'benchmarks'}"}})
    yield ray
    ray.shutdown()


def drag(page, start, end):
    """A person's drag on a Playwright page: press at ``start``, move in 5 steps, release."""
    page.mouse.move(*start)
    page.mouse.down()
    for k in range(1, 6):
        page.mouse.move(start[0] + (end[0] - start[0]) * k / 5,
                        start[1] + (end[1] - start[1]) * k / 5)
    page.mouse.up()
