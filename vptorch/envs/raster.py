r"""Batched rasterisation of pen paths: polylines (…, T, 2) in pixels to boolean images.

Coordinates are pixels: x to the right (columns), y downwards (rows); a point inks the pixel
whose centre is nearest, and a round pen of diameter ``thickness`` inks every pixel whose
centre lies within thickness / 2 of an inked centre.
"""

from __future__ import annotations

import math

import torch

from .._checks import as_tensor, check_count, check_finite, check_positive

__all__ = ["Rasterizer"]


class Rasterizer:
    """Batched rasterisation of polylines with a round pen of a given thickness.

    Each path is resampled so consecutive points are at most half a pixel apart (each segment
    gets the points its length needs); every point inks the pixel it falls in (one indexed
    write for the whole batch), and the images are then dilated by a disc of diameter
    ``thickness``, row by row (an OR of shifted slices along x, then along y): no per-sample
    loop, and the target and the pen go through the same code.

    Parameters
    ----------
    height, width : int
        The image size in pixels.
    thickness : float
        The pen's diameter in pixels: a pixel is inked if its centre lies within thickness / 2
        of the centre of a pixel the path passes through.
    """

    def __init__(self, height: int, width: int, thickness: float) -> None:
        # int() truncated 2.7 to 2 and let -5 through to torch's "Dimension size".
        self.height, self.width = check_count(height, "height"), check_count(width, "width")
        self.thickness = check_positive(thickness, "thickness")
        # The pen's disc is built pixel by pixel: 1e9 hung the process building it. One
        # twice the image's height plus width already inks the whole image from any pixel.
        largest = 2 * (self.height + self.width)
        if self.thickness > largest:
            raise ValueError(f"thickness must be at most 2 (height + width) = {largest} pixels "
                             f"(a wider pen inks the whole image), got {self.thickness:g}")
        r = self.thickness / 2
        span = math.floor(r + 1e-9)  # the disc's reach in whole pixels
        self._span = span
        self._disc = [(dy, dx) for dy in range(-span, span + 1) for dx in range(-span, span + 1)
                      if dy * dy + dx * dx <= r * r + 1e-9]
        # The disc's row at offset dy spans dx ∈ [−a, a]: {dy: a}.
        self._row_reach = {dy: max(abs(dx) for d, dx in self._disc if d == dy)
                           for dy in sorted({d for d, _ in self._disc})}

    @property
    def disc(self) -> list[tuple[int, int]]:
        """The pen's footprint: pixel offsets (dy, dx) an inked centre spreads to."""
        return list(self._disc)

    def __call__(self, paths: torch.Tensor, *, max_subdivision: int = 64) -> torch.Tensor:
        """Ink of paths (…, T, 2) (x, y in pixels): a boolean image (…, H, W)."""
        paths = as_tensor(paths, "paths")
        if paths.dim() < 2 or paths.shape[-1] != 2 or paths.shape[-2] < 1:
            raise ValueError(f"paths must have shape (..., T, 2), got {tuple(paths.shape)}")
        check_finite(paths, "paths")
        batch = paths.shape[:-2]
        flat = paths.reshape(-1, paths.shape[-2], 2)
        n = flat.shape[0]
        span = self._span
        # Points far off the canvas ink nothing; clamping bounds the resampling work.
        lo = torch.tensor([-span - 1.0, -span - 1.0], dtype=flat.dtype, device=flat.device)
        hi = torch.tensor([self.width + span + 1.0, self.height + span + 1.0], dtype=flat.dtype,
                          device=flat.device)
        flat = torch.maximum(torch.minimum(flat, hi), lo)
        points, owner = self._resample(flat, max_subdivision)
        # Pixel of every point on a canvas padded by the pen's reach plus the clamping margin,
        # so every clamped point lands on it and ink just off the border still reaches the
        # border pixels; no bounds test is needed.
        pad = span + 1
        H, W = self.height + 2 * pad + 1, self.width + 2 * pad + 1
        pixel = torch.round(points).long() + pad  # (N, 2): column, row
        index = (owner * H + pixel[:, 1]) * W + pixel[:, 0]
        hits = torch.zeros(n * H * W, dtype=torch.bool, device=flat.device)
        hits[index] = True
        hits = hits.reshape(n, H, W)[:, 1:, 1:]  # the canvas padded by exactly span
        h, w = self.height, self.width
        # The disc is a stack of centred rows: dilate along x by each row's half-width
        # (growing one pixel at a time), then OR the rows in at their y offsets.
        across = [hits[:, :, span : span + w]]  # across[a]: dilated by a pixels along x
        for a in range(1, max(self._row_reach.values()) + 1):
            across.append(across[a - 1] | hits[:, :, span - a : span - a + w]
                          | hits[:, :, span + a : span + a + w])
        rows = iter(self._row_reach.items())
        dy, a = next(rows)  # _row_reach holds the centre row at least
        ink = across[a][:, span + dy : span + dy + h].clone()
        for dy, a in rows:
            ink.bitwise_or_(across[a][:, span + dy : span + dy + h])
        return ink.reshape(*batch, h, w)

    @staticmethod
    def _resample(flat: torch.Tensor, max_subdivision: int):
        """Points (N, 2) along paths (n, T, 2), at most half a pixel apart, and their path (N,).

        Each segment gets just the points it needs (ceil(√2 · its longest coordinate step
        / 0.5), at most ``max_subdivision``), so the work follows the paths' total length
        rather than n T times the longest step of the batch.
        """
        n, T = flat.shape[:2]
        if T == 1:
            return flat.reshape(n, 2), torch.arange(n, device=flat.device)
        starts = flat[:, :-1].reshape(-1, 2)
        step = (flat[:, 1:] - flat[:, :-1]).reshape(-1, 2)
        counts = torch.ceil(step.abs().amax(-1) * (2 * math.sqrt(2))).clamp_(1, max_subdivision)
        first = torch.cumsum(counts, 0) - counts  # index of each segment's first point
        owner = torch.arange(n, dtype=flat.dtype, device=flat.device).repeat_interleave(T - 1)
        # One gather of every per-segment quantity (exact in float64: all small integers).
        table = torch.cat([starts, step, torch.stack([first, counts, owner], -1)], -1)
        rows = table[torch.repeat_interleave(counts.long())]  # (N, 7)
        index = torch.arange(rows.shape[0], dtype=flat.dtype, device=flat.device)
        frac = ((index - rows[:, 4]) / rows[:, 5]).unsqueeze(-1)  # k / count, k = 0 … count − 1
        points = torch.cat([rows[:, 0:2] + frac * rows[:, 2:4], flat[:, -1]])
        owner = torch.cat([rows[:, 6].long(), torch.arange(n, device=flat.device)])
        return points, owner
