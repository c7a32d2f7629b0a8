r"""Letter writing (paper Sec. 4.2): a pen driven by a 2-D DMP writes a word.

Coordinates are pixels of the target image: x to the right (columns), y downwards (rows).
The target is a word from a single-stroke Hershey font (``hershey-fonts`` ships them; no
download) rasterised with a stroke thickness; the pen's path over the movement is rasterised
for a whole batch at once. Rewards (N = #pixels where pen and target ink overlap):

- ``"paper"``: −10⁴ / (N + 1), exactly as written in the paper. It can be gamed: a pen that
  scribbles over the whole canvas overlaps everything.
- ``"ink"``: −10⁴ / (max(N − N_out, 0) + 1) with N_out the pen's pixels outside the target,
  so ink off the word costs as much as ink on it earns; scribbling no longer pays, but every
  pen with more ink off the word than on it sits on the same −10⁴ plateau.
- ``"distance"``: minus the two-sided (chamfer) distance between the pen and the word, in
  pixels: the mean over the pen's path of the distance to the nearest point of the word,
  plus the mean over the word of the distance to the nearest point of the pen's path. Ink
  off the word costs through the first term and missing parts of the word through the
  second, so a scribble that covers the word ranks below a clean tracing; the reward is
  continuous, so no two different pens tie and there is no plateau. The word is its strokes
  sampled every pixel along their length (not the jumps between strokes), moved by the
  context for contextual tasks.

Contexts (Sec. 4.2.3): the target rotated by θ and scaled by (s_x, s_y) about the pen's start
point, with features Φ = (s_x cos θ, s_y cos θ, s_x sin θ, s_y sin θ, 1). A point p of the
word (relative to the start c) moves to c + R(θ) S p, which is linear in Φ:

    x' = c_x + Φ₁ p_x − Φ₄ p_y,      y' = c_y + Φ₃ p_x + Φ₂ p_y

so the via-point model B (2, 5) of a word point is exact. The start point is fixed, so
every context shares the DMP's start state.

The DMP. A cursive word is a fast path: "robot" swings up and down about fifteen times in
the one-second movement. With the library's defaults (α = 25, τ = 1, phase decaying to 1 %)
the DMP's bandwidth is 2 Hz and the weights that write the word reach 10⁷–10⁹, far outside
the paper's prior (variance 10⁵), so conditioning cannot reach the via-points. The letter
DMP is therefore fast and soft: τ = 24, α = 2 (β = α/4, critically damped, time constant
1/24 s) and a phase that decays to 50 % over the movement; least-squares weights of the word
are then ~10³ and the paper's variances work as written (measured in a grid over α, τ and
the phase decay: the conditioned mean meets 30 via-points within 0.1 px).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .._checks import (
    as_finite_tensor,
    as_tensor,
    check_count,
    check_generator,
    check_positive,
    check_shape,
    check_times,
)
from ..dmp import DMP
from ..viapoints import ViaPoint
from .raster import Rasterizer

__all__ = ["LetterTask", "context_features", "word_strokes"]

LETTER_ALPHA = 2.0
LETTER_TAU = 24.0
LETTER_PHASE_END = 0.5  # z at the end of the movement
PAPER_GOAL_VARIANCE = 500.0
PAPER_WEIGHT_VARIANCE = 1e5
REWARDS = ("paper", "ink", "distance")
_DISTANCE_CHUNK = 16  # samples per pairwise-distance block: 12 MB for 300 × 313 points


def _nearest_distances(pen: torch.Tensor, word: torch.Tensor, buffer: torch.Tensor | None):
    """Mean nearest-point distances (pen → word, word → pen), each (n,), for the points
    ``pen`` (n, T, 2) and ``word`` (n, M, 2): ``torch.cdist``'s minima, bit for bit.

    Past 25 points on either side cdist computes d² = [−2x, ‖x‖², 1] · [y, 1, ‖y‖²] as one
    matrix product, then √ max(d², 0) of every pair. That map is monotone, so taking it of
    the minima instead gives the same numbers with a root per point, not per pair; ``amin``
    skips the indices ``min`` finds. 2.7–3.9× faster for 150 pens of 300 points against 313
    word points (``benchmarks/bench_letters.py``), and checked against ``torch.cdist`` in the
    tests. Below that size, and when a
    gradient is wanted (cdist's is 0 at a zero distance, the root's is not), cdist itself.
    The products go into ``buffer`` (at least (n, T, M)), if given: megabytes, which a
    fresh tensor per chunk would page-fault into memory again each time.
    """
    if _uses_products(pen, word):
        pen_norm = pen.pow(2).sum(-1, keepdim=True)
        word_norm = word.pow(2).sum(-1, keepdim=True)
        squared = torch.matmul(  # (n, T, M)
            torch.cat([pen.mul(-2), pen_norm, torch.ones_like(pen_norm)], -1),
            torch.cat([word, torch.ones_like(word_norm), word_norm], -1).mT,
            out=None if buffer is None else buffer[: pen.shape[0]])
        return (squared.amin(-1).clamp_min_(0).sqrt_().mean(-1),
                squared.amin(-2).clamp_min_(0).sqrt_().mean(-1))
    d = torch.cdist(pen, word)
    return d.amin(-1).mean(-1), d.amin(-2).mean(-1)


def _uses_products(pen: torch.Tensor, word: torch.Tensor) -> bool:
    """Whether :func:`_nearest_distances` takes the product formula for these points."""
    return (pen.shape[-2] > 25 or word.shape[-2] > 25) and not (
        torch.is_grad_enabled() and (pen.requires_grad or word.requires_grad))


def word_strokes(word: str, font: str = "cursive") -> list[np.ndarray]:
    """The strokes of ``word`` in ``font``: polylines (n_i, 2) in font units, y upwards."""
    from HersheyFonts import HersheyFonts

    if not isinstance(word, str) or not word.strip():
        raise ValueError(f"word must be a non-empty string, got {word!r}")
    fonts = HersheyFonts()
    if font not in fonts.default_font_names:
        raise ValueError(f"unknown font {font!r}; hershey-fonts has {fonts.default_font_names}")
    fonts.load_default_font(font)
    unknown = sorted(set(word) - set(fonts.all_glyphs))
    if unknown:  # the font would silently skip them
        raise ValueError(f"font {font!r} has no glyph for {''.join(unknown)!r} in word "
                         f"{word!r}; it draws the printable ASCII characters")
    fonts.normalize_rendering(1.0)
    strokes = [np.asarray(s, dtype=float) for s in fonts.strokes_for_text(word)]
    strokes = [s for s in strokes if len(s) >= 2]
    if not strokes:
        raise ValueError(f"font {font!r} draws nothing for {word!r}")
    return strokes


def context_features(rotation, scale_x, scale_y) -> torch.Tensor:
    """Φ = (s_x cos θ, s_y cos θ, s_x sin θ, s_y sin θ, 1), shape (…, 5); θ in radians."""
    rotation, scale_x, scale_y = torch.broadcast_tensors(
        *(as_tensor(v, name) for v, name in ((rotation, "rotation"), (scale_x, "scale_x"),
                                             (scale_y, "scale_y"))))
    c, s = torch.cos(rotation), torch.sin(rotation)
    return torch.stack([scale_x * c, scale_y * c, scale_x * s, scale_y * s,
                        torch.ones_like(c)], -1)


@dataclass(frozen=True)
class _Layout:
    scale: float  # pixels per font unit
    origin: tuple[float, float]  # pixel position of font (0, y_max)
    y_max: float


class LetterTask:
    r"""Write a word with a 2-D DMP; rewards from the overlap with the target image.

    Parameters
    ----------
    word : str
        Default ``"robot"`` (7 connected strokes in the cursive font).
    font : str
        A Hershey font name (``hershey-fonts``), default ``"cursive"``.
    letter_height : float
        Pixels per font unit (a lower-case letter is about a quarter of that).
    thickness : float
        Stroke thickness in pixels, of the target and of the pen.
    margin : float
        Pixels around the word; for the contextual task choose it large enough to hold the
        rotated, scaled word (``contextual=True`` does).
    num_basis : int
        Weights per DoF (paper: 60).
    num_steps : int
        Points of the pen's path over the movement.
    reward : {"paper", "ink", "distance"}
    contextual : bool
        Lay out a canvas that holds every rotation in [−45°, 45°] and scale in [0.6, 1.4].
    """

    def __init__(self, word: str = "robot", *, font: str = "cursive", letter_height: float = 40.0,
                 thickness: float = 3.0, margin: float = 6.0, num_basis: int = 60,
                 num_steps: int = 300, reward: str = "paper", contextual: bool = False) -> None:
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}")
        self.word, self.font, self.reward = word, font, reward
        self.strokes = word_strokes(word, font)
        scale = check_positive(letter_height, "letter_height")
        points = np.concatenate(self.strokes)
        lo, hi = points.min(0), points.max(0)
        if contextual:
            # The word pivots about its start: the canvas holds its bounding box over the
            # extreme rotations and scales (the box of a linear image of the word is spanned
            # by the images at the extreme parameters).
            start = self.strokes[0][0]
            rel = (points - start) * [1.0, -1.0] * scale  # pixels, y down
            boxes = []
            for degrees in (-45.0, -22.5, 0.0, 22.5, 45.0):
                c, s_ = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
                for sx in (0.6, 1.4):
                    for sy in (0.6, 1.4):
                        x = sx * c * rel[:, 0] - sy * s_ * rel[:, 1]
                        y = sx * s_ * rel[:, 0] + sy * c * rel[:, 1]
                        boxes.append((x.min(), y.min(), x.max(), y.max()))
            extent = np.array(boxes)
            x0, y0 = extent[:, 0].min() - margin, extent[:, 1].min() - margin
            width = int(math.ceil(extent[:, 2].max() + margin - x0))
            height = int(math.ceil(extent[:, 3].max() + margin - y0))
            origin = (-x0 - (start[0] - lo[0]) * scale, -y0 - (hi[1] - start[1]) * scale)
        else:
            width = int(math.ceil((hi[0] - lo[0]) * scale + 2 * margin))
            height = int(math.ceil((hi[1] - lo[1]) * scale + 2 * margin))
            origin = (margin, margin)
        self._layout = _Layout(scale, (origin[0] - lo[0] * scale, origin[1]), float(hi[1]))
        self.height, self.width = height, width
        self.rasterizer = Rasterizer(height, width, thickness)
        self.dmp = DMP(2, num_basis, alpha=LETTER_ALPHA, tau=LETTER_TAU,
                       alpha_z=math.log(1 / LETTER_PHASE_END) / LETTER_TAU)
        self.times = self.dmp.time_grid(check_count(num_steps, "num_steps", minimum=2))
        self._pixel_strokes = [self.to_pixels(s) for s in self.strokes]
        self.path = torch.cat(self._pixel_strokes)  # the strokes joined into one pen path
        self.word_points = torch.cat([_resample_polyline(s, 1.0) for s in self._pixel_strokes])
        self.y0 = self.path[0].clone()
        self.target = self.render_target()

    # ------------------------------------------------------------------ geometry
    def to_pixels(self, points) -> torch.Tensor:
        """Font units (y up) to pixels (y down), shape (…, 2)."""
        points = as_finite_tensor(np.asarray(points), "points", dtype=torch.float64)
        check_shape(points, "points", [2])  # a (3,) point gave two numbers, no error
        L = self._layout
        x = L.origin[0] + points[..., 0] * L.scale
        y = L.origin[1] + (L.y_max - points[..., 1]) * L.scale
        return torch.stack([x, y], -1)

    def transform(self, points: torch.Tensor, context: torch.Tensor | None) -> torch.Tensor:
        """Move word points (T, 2) to contexts Φ (…, 5) about the start: (…, T, 2).

        The shapes are checked (an IndexError named neither), not the values: the callers
        pass contexts :meth:`check_context` has checked.
        """
        if context is None:
            return points
        check_shape(points, "points", ["T", 2])
        check_shape(context, "context", [5])
        points = points.to(context)
        rel = points - self.y0.to(context)
        phi = context.unsqueeze(-2)  # (…, 1, 5) against the T points
        start = self.y0.to(context)
        x = start[0] + phi[..., 0] * rel[..., 0] - phi[..., 3] * rel[..., 1]
        y = start[1] + phi[..., 2] * rel[..., 0] + phi[..., 1] * rel[..., 1]
        return torch.stack([x, y], -1)

    def check_context(self, context, n: int | None = None) -> torch.Tensor | None:
        """Contexts Φ of shape (5,) (one for all) or (n, 5), as :func:`context_features` makes
        them (finite, the last feature 1), else a ``ValueError`` that says so."""
        if context is None:
            return None
        context = as_finite_tensor(context, "context")
        if context.shape[-1:] != (5,) or context.dim() > 2 or (
                n is not None and context.dim() == 2 and context.shape[0] != n):
            expected = "(5,)" + ("" if n is None else f" or ({n}, 5)")
            raise ValueError(f"context must be features Φ of shape {expected} "
                             f"(context_features(rotation, scale_x, scale_y)), got "
                             f"{tuple(context.shape)}")
        if bool((context[..., -1] != 1).any()):
            raise ValueError("context's last feature must be the constant 1, as "
                             "context_features makes it")
        return context

    def render_target(self, context: torch.Tensor | None = None) -> torch.Tensor:
        """The target image (H, W), or a batch (N, H, W) for contexts Φ (N, 5)."""
        context = self.check_context(context)
        images: torch.Tensor | None = None
        for stroke in self._pixel_strokes:  # strokes separately: no ink between them
            if context is not None:
                stroke = self.transform(stroke, context)
            ink = self.rasterizer(stroke)
            images = ink if images is None else images | ink
        assert images is not None  # a word has at least one stroke (checked at init)
        return images

    # ------------------------------------------------------------------ the teacher
    def clean_path(self, times) -> torch.Tensor:
        """The joined word path at constant speed along its length over [0, duration], (T, 2).

        ``times`` (T,) within [0, duration] (outside, the path was clamped to its ends).
        """
        times = check_times(times, dtype=torch.float64)
        if float(times.max()) > self.dmp.duration * (1 + 1e-12):
            raise ValueError(f"times must lie within the movement [0, {self.dmp.duration}], "
                             f"got up to {float(times.max())}")
        seg = (self.path[1:] - self.path[:-1]).norm(dim=-1)
        arc = torch.cat([torch.zeros(1, dtype=torch.float64), seg.cumsum(0)])
        s = (times / self.dmp.duration).clamp(0, 1) * arc[-1]
        i = torch.searchsorted(arc, s, right=True).clamp(1, len(arc) - 1)
        frac = ((s - arc[i - 1]) / (arc[i] - arc[i - 1]).clamp_min(1e-12)).unsqueeze(-1)
        return self.path[i - 1] + frac * (self.path[i] - self.path[i - 1])

    def via_point_times(self, count: int) -> torch.Tensor:
        """``count`` equidistant times over the movement, ending at its end, (count,)."""
        if int(count) < 1:
            raise ValueError(f"count must be >= 1, got {count}")
        return torch.linspace(0, self.dmp.duration, int(count) + 1, dtype=torch.float64)[1:]

    def via_points(self, count: int, variance: float = 1.0, *, every: int = 1,
                   offset: int = 0) -> list[ViaPoint]:
        """``count`` points of the clean path at equidistant times (the paper's heuristic).

        ``every``/``offset`` select a subset (e.g. ``every=2`` for half of them).
        """
        every, offset = check_count(every, "every"), check_count(offset, "offset", minimum=0)
        times = self.via_point_times(count)
        points = self.clean_path(times)
        return [ViaPoint(float(t), p, variance) for t, p in
                list(zip(times, points, strict=True))[offset::every]]

    def point_model(self, point, context=None) -> torch.Tensor:
        """B (2, 5) with y* = B Φ for a point (2,) that moves with the word.

        ``point`` is where it is shown at context Φ (5,) (default: the word's own frame).
        With p = L(Φ)⁻¹ (point − c) its place in the word's frame (c the start,
        L(Φ) = [[Φ₁, −Φ₄], [Φ₃, Φ₂]]), B Φ' = c + L(Φ') p at every context Φ'.
        """
        point = as_finite_tensor(point, "point", dtype=torch.float64)
        if point.shape != (2,):
            raise ValueError(f"point must have shape (2,), got {tuple(point.shape)}")
        rel = point - self.y0
        if context is not None:
            phi = self.check_context(context)
            if phi is None or phi.shape != (5,):  # not None: context is given
                raise ValueError(f"context must be one Φ of shape (5,), got "
                                 f"{tuple(torch.as_tensor(context).shape)}")
            phi = phi.to(torch.float64)
            L = torch.stack([torch.stack([phi[0], -phi[3]]), torch.stack([phi[2], phi[1]])])
            rel = torch.linalg.solve(L, rel)
        px, py = rel.tolist()
        return torch.tensor([[px, 0.0, 0.0, -py, float(self.y0[0])],
                             [0.0, py, px, 0.0, float(self.y0[1])]], dtype=torch.float64)

    def via_point_models(self, count: int, variance: float = 1.0) -> list[ViaPoint]:
        """Contextual via-points y* = B Φ with the exact linear models B (2, 5) of the path."""
        times = self.via_point_times(count)
        return [ViaPoint(float(t), self.point_model(p), variance)
                for t, p in zip(times, self.clean_path(times), strict=True)]

    def fit_via_point_models(self, count: int, variance: float = 1.0, *, demonstrations: int = 20,
                             generator: torch.Generator | None = None) -> list[ViaPoint]:
        """Via-point models B (2, 5) learned by least squares from transformed targets.

        What a teacher without the formula does (Sec. 3): demonstrate the via-points on
        ``demonstrations`` random rotations and scales of the word, then regress y* on Φ
        per via-point. The transform is linear in Φ, so the fit recovers the exact models
        of :meth:`via_point_models` up to rounding.
        """
        if int(demonstrations) < 5:
            raise ValueError(f"demonstrations must be >= 5 (F = 5 features), got {demonstrations}")
        times = self.via_point_times(count)
        contexts = self.sample_contexts(int(demonstrations), generator)  # (M, 5)
        shown = self.transform(self.clean_path(times), contexts)  # (M, count, 2)
        # One least-squares problem per via-point: y*_m = B Φ_m for the M demonstrations.
        # gelsd, not the default gelsy: MKL's gelsy rounds differently from one process to the
        # next (tests/test_letters.py), and a seed must give the same numbers everywhere.
        models = torch.linalg.lstsq(contexts, shown.reshape(len(contexts), -1),
                                    driver="gelsd").solution
        models = models.reshape(5, int(count), 2).permute(1, 2, 0)  # (count, 2, 5)
        return [ViaPoint(float(t), B, variance) for t, B in zip(times, models, strict=True)]

    def demonstration(self, *, seed: int = 0, noise: float = 1.5, smoothness: float = 0.08,
                      speed_variation: float = 0.3) -> tuple[torch.Tensor, torch.Tensor]:
        """A continuous demonstration as a person would record it: (times (T,), path (T, 2)).

        The clean path with smooth spatial noise (std ``noise`` pixels, correlated over
        ``smoothness`` of the movement) and uneven speed (a smooth random time warp with
        relative speed changes of ``speed_variation``). Seeded.
        """
        rng = np.random.default_rng(check_count(seed, "seed", minimum=0))
        noise = check_positive(noise, "noise", allow_zero=True)
        smoothness = check_positive(smoothness, "smoothness")  # 0 gave a NaN path
        speed_variation = check_positive(speed_variation, "speed_variation", allow_zero=True)
        T = len(self.times)
        u = np.linspace(0, 1, T)

        def smooth(n_dims):
            raw = rng.normal(size=(T, n_dims))
            kernel = np.exp(-0.5 * ((u[:, None] - u[None, :]) / smoothness) ** 2)
            out = kernel @ raw
            return out / out.std(0)

        speed = np.exp(speed_variation * smooth(1)[:, 0])
        progress = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]))])
        progress /= progress[-1]
        path = self.clean_path(torch.tensor(progress) * self.dmp.duration)
        path = path + torch.tensor(noise * smooth(2))
        return self.times.clone(), path

    def fit_demonstration(self, times, path, *, ridge: float = 1e-6) -> torch.Tensor:
        """Least-squares θ (P,) whose trajectory follows ``path`` (T, 2) at ``times``.

        ``ridge`` penalises ‖θ‖²: the map is ill-conditioned (cond ~ 6·10⁷ for 300 steps), so
        without it a noisy demonstration is fitted with wildly oscillating weights; 10⁻⁶
        moves an exact DMP path by ~0.06 px.
        """
        block = self.dmp.basis_map(times)  # (T, K + 1), the same for both DoFs
        path = as_finite_tensor(path, "path", dtype=torch.float64)
        if path.shape != (block.shape[0], 2):
            raise ValueError(f"path must have shape ({block.shape[0]}, 2), a point per time, "
                             f"got {tuple(path.shape)}")
        ridge = check_positive(ridge, "ridge", allow_zero=True)
        target = path - self.dmp.offset(times, self.y0)
        # Ridge as extra rows, solved by QR: the normal equations would square the map's
        # condition number.
        K1 = block.shape[1]
        design = torch.cat([block, math.sqrt(ridge) * torch.eye(K1, dtype=torch.float64)])
        rhs = torch.cat([target, torch.zeros(K1, 2, dtype=torch.float64)])
        # gelsd (see fit_via_point_models): gelsy's result changes between processes.
        theta = torch.linalg.lstsq(design, rhs, driver="gelsd").solution  # (K + 1, 2)
        return theta.T.reshape(-1)

    def demonstration_prior_variances(self) -> torch.Tensor:
        """The paper's variances around a demonstration: 10³ on weights, 5 on goals, (P,)."""
        v = torch.full((2, self.dmp.num_basis + 1), 1e3, dtype=torch.float64)
        v[:, 0] = 5.0
        return v.reshape(-1)

    # ------------------------------------------------------------------ rewards
    def pen_paths(self, theta) -> torch.Tensor:
        """The pen's path (…, T, 2) for parameters θ (…, P)."""
        return self.dmp.positions(theta, self.times, self.y0)

    def ink(self, theta) -> torch.Tensor:
        """The pen's ink (…, H, W) for parameters θ (…, P)."""
        return self.rasterizer(self.pen_paths(theta))

    def overlap(self, theta, context=None):
        """(pixels on the target, pixels off it), each (…,), for θ (…, P)."""
        theta = self.dmp.check_theta(theta)
        return self._overlap(theta, self._target(context, _batch_size(theta)))

    def _target(self, context, n: int | None) -> torch.Tensor:
        if context is None:
            return self.target
        return self.render_target(self.check_context(context, n))

    def _overlap(self, theta, target: torch.Tensor):
        ink = self.ink(theta)
        target = target.to(ink.device)  # the pen's device: θ's
        on = (ink & target).sum((-1, -2))
        return on, ink.sum((-1, -2)) - on

    def rewards_from_overlap(self, on, off) -> torch.Tensor:
        """Rewards (…,) from the pixel counts of :meth:`overlap`: the paper's −10⁴ / (n + 1)
        with n the pen's pixels on the word (``reward="paper"``), or on minus off, at least 0."""
        n = on if self.reward == "paper" else (on - off).clamp_min(0)
        return -1e4 / (n.to(torch.float64) + 1.0)

    def distances(self, theta, context=None):
        """(pen → word, word → pen): mean nearest-point distances in pixels, each (N,).

        θ (N, P); contexts Φ (N, 5) move the word. One batched pairwise-distance block per
        chunk of samples.
        """
        return self.path_distances(self.pen_paths(theta), context)

    def path_distances(self, pens: torch.Tensor, context=None):
        """:meth:`distances` of pen paths (N, T, 2) in pixels (e.g. a demonstration)."""
        pens = as_tensor(pens, "pens")
        if pens.dim() != 3 or pens.shape[-1] != 2:
            raise ValueError(f"pens must have shape (N, T, 2), got {tuple(pens.shape)}")
        context = self.check_context(context, pens.shape[0])
        word = self.word_points.to(pens)
        if not pens.shape[0]:  # no samples: no distances (torch.cat of no chunks fails)
            return pens.new_empty(0), pens.new_empty(0)
        out_pen, out_word = [], []
        buffer = pens.new_empty(min(_DISTANCE_CHUNK, pens.shape[0]), pens.shape[-2],
                                word.shape[0]) if _uses_products(pens, word) else None
        for start in range(0, pens.shape[0], _DISTANCE_CHUNK):
            pen = pens[start : start + _DISTANCE_CHUNK]
            target = word if context is None else self.transform(
                word, context[start : start + _DISTANCE_CHUNK].to(pens))
            to_word, to_pen = _nearest_distances(
                pen, target.expand(pen.shape[0], *target.shape[-2:]), buffer)
            out_pen.append(to_word)
            out_word.append(to_pen)
        return torch.cat(out_pen), torch.cat(out_word)

    def __call__(self, theta, context=None) -> torch.Tensor:
        """Rewards (N,) of parameters θ (N, P), at contexts Φ (N, 5) if given."""
        theta = self.dmp.check_theta(theta)
        context = self.check_context(context, _batch_size(theta))
        if self.reward == "distance":
            to_word, to_pen = self.distances(theta, context)
            rewards = -(to_word + to_pen)
        else:
            rewards = self.rewards_from_overlap(*self.overlap(theta, context))
        # In θ's dtype, as the other tasks' (the pixels and distances are float64 inside).
        return rewards.to(theta.dtype)

    def iou(self, theta, context=None) -> torch.Tensor:
        """Intersection over union of pen and target ink, (…,): a reward-free quality score."""
        theta = self.dmp.check_theta(theta)
        target = self._target(context, _batch_size(theta))  # rendered once for both counts
        on, off = self._overlap(theta, target)
        return on / (target.sum((-1, -2)).to(on.device) + off).to(torch.float64)

    def sample_contexts(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Φ (n, 5) for rotations U[−45°, 45°] and scales U[0.6, 1.4]² (Sec. 4.2.3)."""
        n = check_count(n, "n", minimum=0)
        generator = check_generator(generator)
        device = None if generator is None else generator.device
        u = torch.rand(n, 3, generator=generator, dtype=torch.float64, device=device)
        rotation = (u[:, 0] * 2 - 1) * math.pi / 4
        return context_features(rotation, 0.6 + 0.8 * u[:, 1], 0.6 + 0.8 * u[:, 2])


def _batch_size(theta: torch.Tensor) -> int | None:
    """N of θ (N, P); None for one θ (P,) (or a deeper batch), which a context (5,) fits."""
    return theta.shape[0] if theta.dim() == 2 else None


def _resample_polyline(points: torch.Tensor, spacing: float) -> torch.Tensor:
    """Points along a polyline (n, 2) at most ``spacing`` apart, both ends included."""
    pieces = [points[:1]]
    for a, b in zip(points[:-1], points[1:], strict=True):
        steps = max(1, math.ceil(float((b - a).norm()) / spacing))
        frac = torch.arange(1, steps + 1, dtype=points.dtype).unsqueeze(-1) / steps
        pieces.append(a + frac * (b - a))
    return torch.cat(pieces)
