r"""Peg insertion with a 7-DoF arm in MuJoCo (paper Sec. 4.1).

The arm (``models/arm7.urdf``, loaded by MuJoCo through ``MjSpec`` — the same file the
kinematics reads) holds a peg and must put its tip into the hole in the lid of a closed box it
knows nothing about. The scene is added in code: a floor, a box of four walls and a lid made of
four strips around a square hole, a goal site at the bottom of the hole, joint position servos
that track the DMP's joint trajectory, gravity compensation of the arm, and sensors of the
peg tip's position and of contact between the arm and the box (read per step for free from
the roll-out's sensordata).

θ ∈ R⁴⁹: 7 DMPs (one per joint, in radians) × (goal + 6 weights). A roll-out clamps the DMP's
joint targets to the joint limits (the servos never ask for more; MuJoCo also enforces the
limits), simulates the whole batch with ``mujoco.rollout`` on all threads, and the reward is

    R(θ) = −min_t ‖p_tip(t) − p_goal‖²   in cm²

The box is solid (contacts only, no explicit penalty) and the goal lies at the bottom of a
6 cm shaft under a 5 cm hole: the peg only gets there straight down, so policy search
without help stalls on the lid around the hole, as the paper reports (in
``train/insertion.py``'s reference run, 0 of 20 trials within 2 cm, median 4.9 cm).
A roll-out that diverges (non-finite state or joint speeds beyond 100 rad/s) gets
``diverged_reward`` and a logged warning.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import mujoco.rollout
import numpy as np
import torch

from .._checks import check_count, check_positive
from ..dmp import DMP
from ..kinematics import ArmKinematics, model_path

__all__ = ["BoxGeometry", "InsertionTask", "Rollout", "build_model"]

log = logging.getLogger(__name__)

REST = (-1.3, 0.35, 0.0, -1.3, 0.0, 0.6, 0.0)  # folded, turned away from the box
PEG_DOWN = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))  # tool z-axis pointing down
KP = (600.0, 600.0, 400.0, 400.0, 150.0, 80.0, 40.0)  # servo gains, N m / rad
# The prior of the experiments and the studio: goal angles ~ N(rest, 0.5 rad²), weights
# ~ N(0, 100).
GOAL_VARIANCE, WEIGHT_VARIANCE = 0.5, 100.0


@dataclass(frozen=True)
class BoxGeometry:
    """The closed box: centre (x, y) on the floor, outer half sizes, wall and lid thickness, and
    the half width of the square hole in the lid's centre (metres)."""

    center: tuple[float, float] = (0.55, 0.0)
    half_size: tuple[float, float, float] = (0.16, 0.16, 0.15)
    wall: float = 0.04
    lid: float = 0.06
    hole: float = 0.025

    @property
    def top(self) -> float:
        """Height of the box's top above the floor, in metres."""
        return 2 * self.half_size[2]

    def parts(self) -> list[tuple[tuple, tuple]]:
        """(centre, half size) of the 8 boxes: four walls, then four lid strips around the hole."""
        cx, cy = self.center
        hx, hy, hz = self.half_size
        w, lid, hole = self.wall, self.lid, self.hole
        walls = [
            ((cx + hx - w / 2, cy, hz), (w / 2, hy, hz)),
            ((cx - hx + w / 2, cy, hz), (w / 2, hy, hz)),
            ((cx, cy + hy - w / 2, hz), (hx - w, w / 2, hz)),
            ((cx, cy - hy + w / 2, hz), (hx - w, w / 2, hz)),
        ]
        top = self.top - lid / 2
        strip_x = (hx - hole) / 2  # lid strips left and right of the hole run the full depth
        strip_y = (hy - hole) / 2
        lids = [
            ((cx + hole + strip_x, cy, top), (strip_x, hy, lid / 2)),
            ((cx - hole - strip_x, cy, top), (strip_x, hy, lid / 2)),
            ((cx, cy + hole + strip_y, top), (hole, strip_y, lid / 2)),
            ((cx, cy - hole - strip_y, top), (hole, strip_y, lid / 2)),
        ]
        return walls + lids

    @property
    def goal(self) -> tuple[float, float, float]:
        """The bottom of the hole: the lid's underside at its centre."""
        return (self.center[0], self.center[1], self.top - self.lid)


def build_model(box: BoxGeometry = BoxGeometry(), *, timestep: float = 0.002) -> mujoco.MjModel:
    """The arm from its URDF plus the floor, the box, the goal, servos and sensors."""
    spec = mujoco.MjSpec.from_file(str(model_path("arm7.urdf")))
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    world = spec.worldbody
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1])
    stiff = {"solref": [0.002, 1.0], "solimp": [0.99, 0.999, 0.001, 0.5, 2.0]}
    box_body = world.add_body(name="box")  # static: no joint
    for i, (pos, size) in enumerate(box.parts()):
        box_body.add_geom(name=f"box{i}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(pos),
                          size=list(size), rgba=[0.7, 0.5, 0.3, 1], **stiff)
    world.add_site(name="goal", pos=list(box.goal), size=[0.01, 0.01, 0.01])
    spec.body("peg_tip").add_site(name="tip", size=[0.005, 0.005, 0.005])
    for body in spec.bodies:
        if body.name.startswith("link") or body.name == "peg":
            body.gravcomp = 1.0  # ideal gravity compensation: the servos track the DMP
    for j, kp in zip(range(1, 8), KP, strict=True):
        joint = spec.joint(f"a{j}")
        act = spec.add_actuator(name=f"servo{j}", target=f"a{j}",
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, kv=2 * np.sqrt(kp) * 0.5)
        act.ctrlrange = list(joint.range)
        act.ctrllimited = True
    spec.add_sensor(name="tip_pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname="tip")
    # Contact between the arm (the subtree of its base) and the box: (found, min distance),
    # as <contact subtree1="base" body2="box" data="found dist" reduce="mindist" num="1"/>.
    found_and_dist = (1 << int(mujoco.mjtConDataField.mjCONDATA_FOUND)) | (
        1 << int(mujoco.mjtConDataField.mjCONDATA_DIST))
    spec.add_sensor(name="arm_box_contact", type=mujoco.mjtSensor.mjSENS_CONTACT,
                    objtype=mujoco.mjtObj.mjOBJ_XBODY, objname="base",
                    reftype=mujoco.mjtObj.mjOBJ_BODY, refname="box",
                    intprm=[found_and_dist, 1, 1])  # reduce = mindist, one contact
    return spec.compile()


class Rollout(NamedTuple):
    """What a batch of roll-outs returns: tip (N, steps, 3) in metres, diverged (N,), and
    contact (N, steps): whether the arm or peg touches the box at each step."""

    tip: torch.Tensor
    diverged: torch.Tensor
    contact: torch.Tensor


class InsertionTask:
    r"""Rewards of DMP parameters for the insertion task, by batched MuJoCo roll-outs.

    Parameters
    ----------
    box : BoxGeometry
    duration : float
        Of the movement, seconds (the roll-out lasts as long).
    timestep : float
        Physics step, seconds (500 steps for the default 1 s).
    threads : int
        MuJoCo roll-out threads (one MjData each, reused across calls).
    num_basis : int
        Weights per joint DMP (paper: 6).
    diverged_reward : float
        Reward (cm²) of a roll-out that diverges.
    start : sequence of 7 floats, optional
        The arm's start (and the DMPs' y0), default the folded rest pose ``REST``.

    Examples
    --------
    >>> task = InsertionTask()
    >>> rewards = task(torch.zeros(4, 49, dtype=torch.float64))   # (4,), in −cm²
    """

    def __init__(self, box: BoxGeometry = BoxGeometry(), *, duration: float = 1.0,
                 timestep: float = 0.002, threads: int = 2, num_basis: int = 6,
                 diverged_reward: float = -1e5, start=None) -> None:
        check_positive(duration, "duration")
        check_positive(timestep, "timestep")
        if duration / timestep < 1:
            raise ValueError(f"timestep = {timestep} s must not exceed duration = {duration} s")
        check_count(threads, "threads")
        self.box = box
        self.model = build_model(box, timestep=timestep)
        self.threads = int(threads)
        self._data = [mujoco.MjData(self.model) for _ in range(max(1, self.threads))]
        self._pool = mujoco.rollout.Rollout(nthread=self.threads if self.threads > 1 else 0)
        self.num_steps = int(round(duration / timestep))
        self.dmp = DMP(7, num_basis, duration=duration)
        self.times = torch.arange(1, self.num_steps + 1, dtype=torch.float64) * timestep
        self.y0 = torch.as_tensor(REST if start is None else start, dtype=torch.float64).clone()
        if self.y0.shape != (7,) or not bool(torch.isfinite(self.y0).all()):
            raise ValueError(f"start must be 7 finite joint angles, got {start!r}")
        self.kinematics = ArmKinematics()
        self.goal = torch.tensor(box.goal, dtype=torch.float64)
        self.diverged_reward = float(diverged_reward)
        self.lower = torch.as_tensor(self.model.jnt_range[:, 0], dtype=torch.float64)
        self.upper = torch.as_tensor(self.model.jnt_range[:, 1], dtype=torch.float64)
        data = self._data[0]
        mujoco.mj_resetData(self.model, data)
        data.qpos[:] = self.y0.numpy()
        mujoco.mj_forward(self.model, data)
        size = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._initial_state = np.empty(size)
        mujoco.mj_getState(self.model, data, self._initial_state,
                           mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._qvel = slice(1 + self.model.nq, 1 + self.model.nq + self.model.nv)

    @property
    def num_params(self) -> int:
        """P = 7 × (K + 1): the length of θ."""
        return self.dmp.num_params

    def joint_targets(self, theta) -> torch.Tensor:
        """The servos' targets (N, steps, 7): DMP positions clamped to the joint limits."""
        q = self.dmp.positions(theta, self.times, self.y0)
        return torch.minimum(torch.maximum(q, self.lower), self.upper)

    def _simulate(self, theta):
        """(state (N, steps, S), sensordata (N, steps, 4)) of θ (N, 49) from ``mujoco.rollout``."""
        theta = self.dmp.check_theta(theta)
        if theta.dim() != 2:
            raise ValueError(f"theta must have shape (N, {self.num_params}), got "
                             f"{tuple(theta.shape)}")
        control = self.joint_targets(theta).detach().cpu().numpy()
        n = control.shape[0]
        if n == 0:  # mujoco.rollout crashes the interpreter on an empty batch
            size = self._initial_state.shape[0]
            return (np.empty((0, self.num_steps, size)),
                    np.empty((0, self.num_steps, self.model.nsensordata)))
        return self._pool.rollout(
            self.model, self._data, np.tile(self._initial_state, (n, 1)), control)

    def joint_paths(self, theta) -> torch.Tensor:
        """The simulated joint angles (N, steps, 7) of θ (N, 49): where the arm really went."""
        state, _ = self._simulate(theta)
        return torch.as_tensor(state[..., 1 : 1 + self.model.nq], dtype=torch.float64)

    def rollout(self, theta) -> Rollout:
        """Simulate θ (N, 49): tip positions, divergence flags and box contacts."""
        state, sensors = self._simulate(theta)
        qvel = state[..., self._qvel]
        diverged = ~np.isfinite(state).all(axis=(1, 2)) | (np.abs(np.nan_to_num(
            qvel, nan=np.inf)) > 100.0).any(axis=(1, 2))
        sensors = np.nan_to_num(sensors)
        tip = torch.as_tensor(sensors[..., :3], dtype=torch.float64)
        contact = torch.as_tensor(sensors[..., 3] > 0)
        return Rollout(tip, torch.as_tensor(diverged), contact)

    def __call__(self, theta, context=None) -> torch.Tensor:
        """Rewards (N,): −min over the episode of the squared tip-to-goal distance, in cm².

        In θ's dtype and on its device, as every other task's rewards; the simulation itself
        runs in float64 on the CPU.
        """
        if context is not None:
            raise ValueError("the insertion task has no contexts: call it with theta alone")
        theta = self.dmp.check_theta(theta)
        tip, diverged, _ = self.rollout(theta)
        distance = self.distance(tip)
        rewards = -(100.0 * distance) ** 2
        if bool(diverged.any()):
            log.warning("%d of %d roll-outs diverged; they get reward %g", int(diverged.sum()),
                        len(diverged), self.diverged_reward)
            rewards = torch.where(diverged, torch.full_like(rewards, self.diverged_reward),
                                  rewards)
        return rewards.to(theta)

    def distance(self, tip: torch.Tensor) -> torch.Tensor:
        """Minimum tip-to-goal distance (N,) in metres over paths (N, steps, 3)."""
        return (tip - self.goal).norm(dim=-1).min(dim=-1).values

    def above_hole(self, height: float) -> torch.Tensor:
        """The point (3,) ``height`` metres above the hole, on the lid's top (the teacher's
        via-point over the hole)."""
        height = check_positive(height, "height", allow_zero=True)
        return self.goal + torch.tensor([0.0, 0.0, self.box.lid + height], dtype=torch.float64)

    def hole_via_point_configuration(self, height: float = 0.1) -> torch.Tensor:
        """Joint angles (7,) with the peg pointing down, its tip ``height`` above the hole.

        What a teacher gives by moving the robot there (Fig 1b); found by IK.
        """
        target = self.above_hole(height)
        down = torch.tensor(PEG_DOWN, dtype=torch.float64)
        guess = torch.tensor([0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0], dtype=torch.float64)
        q, ok, error = self.kinematics.inverse(target, down, q0=guess)
        if not bool(ok):
            raise RuntimeError(f"IK did not reach the via-point above the hole ({error:.3g} m)")
        return q
