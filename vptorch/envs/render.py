r"""Pictures of a MuJoCo scene with paths drawn into it, by MuJoCo's offscreen renderer.

Headless machines need an OpenGL platform without a display: set ``MUJOCO_GL=egl`` (or
``osmesa``) before anything imports ``mujoco``; the ``train/`` scripts and the tests do.
Without one, :func:`render_scene` raises ``RuntimeError`` and callers fall back to a
matplotlib view.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import mujoco
import numpy as np

__all__ = ["render_insertion", "render_scene"]


def render_scene(model: mujoco.MjModel, qpos, paths: Sequence = (), *,
                 colors: Sequence = (), width: int = 800, height: int = 600,
                 lookat=(0.35, 0.0, 0.25), distance: float = 1.9, azimuth: float = 135.0,
                 elevation: float = -25.0, path_width: float = 0.004) -> np.ndarray:
    """Render ``model`` in configuration ``qpos`` with polylines drawn as thin capsules.

    Parameters
    ----------
    model : mujoco.MjModel
    qpos : array_like of shape (nq,)
    paths : sequence of arrays of shape (T_i, 3)
        Points in world coordinates (metres), e.g. peg-tip paths.
    colors : sequence of RGBA tuples, one per path (default: matplotlib's first colours)
    width, height : int
        Image size in pixels (at most the model's offscreen buffer, 640 x 480 unless the
        model's ``<visual><global offwidth offheight>`` says more).
    lookat, distance, azimuth, elevation
        The free camera: its target (m), distance (m) and angles (degrees).

    Returns
    -------
    ndarray of shape (height, width, 3), uint8
    """
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.shape != (model.nq,):
        raise ValueError(f"qpos must have shape ({model.nq},), got {qpos.shape}")
    if not np.isfinite(qpos).all():
        raise ValueError("qpos must be finite")
    paths = [np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in paths]
    colors = list(colors) or [(0.12, 0.47, 0.71, 1), (1.0, 0.5, 0.05, 1), (0.17, 0.63, 0.17, 1)]
    segments = sum(max(len(p) - 1, 0) for p in paths)
    model = copy.copy(model)  # a brighter headlight, without touching the caller's model
    model.vis.headlight.ambient[:] = 0.45
    model.vis.headlight.diffuse[:] = 0.75
    try:
        renderer = mujoco.Renderer(model, height, width, max_geom=model.ngeom + segments + 64)
    except Exception as err:  # no OpenGL platform (mujoco raises several kinds)
        raise RuntimeError(
            "MuJoCo's offscreen renderer needs an OpenGL platform: set MUJOCO_GL=egl (or "
            f"osmesa) before importing mujoco ({type(err).__name__}: {err})"
        ) from err
    try:
        data = mujoco.MjData(model)
        data.qpos[:] = qpos
        mujoco.mj_forward(model, data)
        camera = mujoco.MjvCamera()
        camera.lookat[:] = lookat
        camera.distance, camera.azimuth, camera.elevation = distance, azimuth, elevation
        renderer.update_scene(data, camera=camera)
        scene = renderer.scene
        for i, path in enumerate(paths):
            rgba = np.asarray(colors[i % len(colors)], dtype=np.float32)
            for a, b in zip(path[:-1], path[1:], strict=True):
                geom = scene.geoms[scene.ngeom]
                mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3),
                                    np.eye(3).reshape(-1), rgba)
                mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, path_width, a, b)
                scene.ngeom += 1
        return renderer.render().copy()
    finally:
        renderer.close()


def render_insertion(box, qpos, paths: Sequence = (), **options) -> np.ndarray:
    """Render the insertion scene (:func:`~vptorch.envs.insertion.build_model`) of ``box``.

    ``box`` is a :class:`~vptorch.envs.insertion.BoxGeometry` or its fields as a mapping (as
    a results JSON stores them, tuples turned into lists); the other arguments are those of
    :func:`render_scene`.
    """
    from .insertion import BoxGeometry, build_model

    if not isinstance(box, BoxGeometry):
        fields: dict = {k: tuple(v) if isinstance(v, list) else v for k, v in box.items()}
        box = BoxGeometry(**fields)
    return render_scene(build_model(box), qpos, paths, **options)
