"""Stroke renderers of PaintGym: a batched, differentiable torch rasteriser and an OpenCV reference.

Stroke parameters (13 values, each in [0, 1]), in this order:

    x0, y0, x1, y1, x2, y2   the quadratic Bézier's start point, control point and end point;
                             x is the column (0 = left edge, 1 = right), y the row (0 = top,
                             1 = bottom), mapped to pixel centres: px = x·(W−1), py = y·(H−1).
    r0, t0, r1, t1           radius and opacity at the start (u = 0) and the end (u = 1); both
                             interpolate linearly in the curve parameter u. Radius in pixels is
                             0.5 + r·W/4 (Learning to Paint's range); opacity α = t, 1 = opaque
                             (Learning to Paint calls it transparency).
    R, G, B                  the colour.

Semantics (both renderers): the stroke covers the union of the discs of radius r(u) centred on
the curve B(u); the canvas becomes C·(1 − A) + A·colour with A = coverage·α. Edges are
anti-aliased over one pixel, which also gives position and radius gradients.

The torch renderer works only inside each stroke's bounding box and measures the distance to a
polyline fitted to the curve (as few segments as keep it within 0.1 px of the Bézier), rather
than testing every pixel against ~100 discs: on a CPU the dense version is ~10× slower than the
OpenCV reference, this one is faster (BENCHMARKS.md). The reference draws 100 anti-aliased discs
with OpenCV, like Learning to Paint's stroke generator.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

STROKE_DIM = 13
TILE = 8  # pixels per side of the tiles that are culled as a whole when the stroke is far from them
TILE_ITERATIONS, PIXEL_ITERATIONS = 5, 1  # Newton steps for the closest curve point (tile centre, pixel)
INIT_SAMPLES = 8  # curve points the tile-level search starts from
REFERENCE_DISCS = 100


def radius_px(r: torch.Tensor | np.ndarray | float, width: int):
    return 0.5 + r * (width / 4.0)


def _check(canvas: torch.Tensor, strokes: torch.Tensor) -> None:
    if canvas.dim() != 4 or canvas.shape[1] != 3:
        raise ValueError(f"canvas must be (B, 3, H, W), got {tuple(canvas.shape)}")
    if strokes.shape != (canvas.shape[0], STROKE_DIM):
        raise ValueError(f"strokes must be (B, {STROKE_DIM}) = ({canvas.shape[0]}, {STROKE_DIM}), got {tuple(strokes.shape)}")


def _stroke_table(strokes: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Per stroke, in pixels: P0, a = P1 − P0, b = P0 − 2P1 + P2 (so B(u) = P0 + 2u·a + u²·b),
    radius r0 and its change dr, opacity o0 and its change do, colour. Shape (B, 13)."""
    scale = strokes.new_tensor([width - 1.0, height - 1.0])
    p0, p1, p2 = (strokes[:, 2 * i : 2 * i + 2] * scale for i in range(3))
    r0, r1 = radius_px(strokes[:, 6:7], width), radius_px(strokes[:, 8:9], width)
    return torch.cat([p0, p1 - p0, p0 - 2 * p1 + p2, r0, r1 - r0, strokes[:, 7:8], strokes[:, 9:10] - strokes[:, 7:8],
                      strokes[:, 10:13]], 1)


def _offset(u, mx, my, ax, ay, bx, by):
    """B(u) − p from m = P0 − p: m + u·(2a + u·b). (addcmul: one pass instead of two.)"""
    return (torch.addcmul(mx, u, torch.addcmul(2 * ax, u, bx)), torch.addcmul(my, u, torch.addcmul(2 * ay, u, by)))


@torch.no_grad()
def _closest(u, mx, my, ax, ay, bx, by, iterations: int):
    """Newton steps on d/du |B(u) − p|² = 0 from `u`, clamped to [0, 1] (the end caps)."""
    for _ in range(iterations):
        tx, ty = torch.addcmul(ax, u, bx), torch.addcmul(ay, u, by)  # B'(u) / 2
        dx, dy = torch.addcmul(mx, u, tx + ax), torch.addcmul(my, u, ty + ay)  # B(u) − p
        tt = torch.addcmul(tx * tx, ty, ty)
        curvature = torch.addcmul(dx * bx, dy, by)
        slope = torch.addcmul(dx * tx, dy, ty)
        # Newton where the distance is convex in u, Gauss-Newton (denominator tt) where it is not.
        u = u.sub(slope.div_(torch.maximum(tt.mul(2).add_(curvature), tt).add_(1e-6))).clamp_(0.0, 1.0)
    return u


def render(canvas: torch.Tensor, strokes: torch.Tensor) -> torch.Tensor:
    """Paint one stroke on each canvas: canvas (B, 3, H, W) float in [0, 1], strokes (B, 13) in
    [0, 1] -> new canvases (B, 3, H, W). Differentiable in both arguments; any device.

    Per stroke, only the TILE×TILE tiles of its bounding box that can reach the stroke are
    visited. Each pixel's nearest curve point is found by Newton's method, started from its
    tile's (itself started from the nearest of INIT_SAMPLES curve points); the coverage is then
    differentiable in every stroke parameter (the nearest point's u is held fixed, which the
    envelope theorem allows).
    """
    _check(canvas, strokes)
    batch, _, height, width = canvas.shape
    device = canvas.device
    table = _stroke_table(strokes.to(canvas.dtype), height, width)
    columns = table.T.contiguous()  # (13, B): gathering columns[:, b] gives contiguous per-pixel rows

    with torch.no_grad():
        # Bounding boxes (curve inside the control points' hull), in tiles.
        control = strokes[:, :6].reshape(batch, 3, 2).to(canvas.dtype) * table.new_tensor([width - 1.0, height - 1.0])
        reach = torch.maximum(table[:, 6], table[:, 6] + table[:, 7]) + 1.0  # largest radius + the anti-aliased pixel
        lo = ((control.min(1).values - reach[:, None]).clamp(min=0) // TILE).long()
        limit = torch.tensor([width - 1, height - 1], device=device)
        hi = (torch.minimum((control.max(1).values + reach[:, None]).ceil().long(), limit) // TILE)
        tiles_xy = (hi - lo + 1).clamp(min=0)
        count = tiles_xy[:, 0] * tiles_xy[:, 1]
        b = torch.repeat_interleave(torch.arange(batch, device=device), count)
        local = torch.arange(b.numel(), device=device) - torch.repeat_interleave(torch.cumsum(count, 0) - count, count)
        tx = lo[b, 0] + local % tiles_xy[b, 0]
        ty = lo[b, 1] + local // tiles_xy[b, 0]
        # Tile centres: nearest curve point, from the best of a few samples along the curve.
        t = columns[:6, b]
        mx, my = t[0] - (tx * TILE + (TILE - 1) / 2), t[1] - (ty * TILE + (TILE - 1) / 2)
        ax, ay, bx, by = t[2], t[3], t[4], t[5]
        samples = torch.linspace(0.0, 1.0, INIT_SAMPLES, device=device, dtype=canvas.dtype)
        sx, sy = _offset(samples, mx[:, None], my[:, None], ax[:, None], ay[:, None], bx[:, None], by[:, None])
        u = samples[(sx * sx + sy * sy).argmin(1)]
        u = _closest(u, mx, my, ax, ay, bx, by, TILE_ITERATIONS)
        dx, dy = _offset(u, mx, my, ax, ay, bx, by)
        # A tile is skipped when even its corner nearest the curve lies beyond the widest disc.
        near = (dx * dx + dy * dy).sqrt() <= reach[b] + TILE * 0.7072
        b, tx, ty, u = b[near], tx[near], ty[near], u[near]

        # Pixels of the surviving tiles as (tiles, TILE²): per-tile values broadcast over their
        # pixels, so nothing is gathered per pixel. Each pixel starts Newton from its tile's u.
        cell = torch.arange(TILE * TILE, device=device)
        cx, cy = (cell % TILE).to(canvas.dtype), (cell // TILE).to(canvas.dtype)
        ox, oy = (tx * TILE).to(canvas.dtype)[:, None] + cx, (ty * TILE).to(canvas.dtype)[:, None] + cy
        t = torch.index_select(columns[:6], 1, b)[:, :, None]
        u = _closest(u[:, None].expand(-1, TILE * TILE), t[0] - ox, t[1] - oy, t[2], t[3], t[4], t[5], PIXEL_ITERATIONS)

    t = torch.index_select(columns, 1, b)[:, :, None]  # (13, tiles, 1), with gradients from here on
    dx, dy = _offset(u, t[0] - ox, t[1] - oy, t[2], t[3], t[4], t[5])
    edge = torch.addcmul(dx * dx, dy, dy).add(1e-12).sqrt() - torch.addcmul(t[6], u, t[7])  # < 0 inside the stroke
    coverage = (0.5 - edge).clamp(0.0, 1.0)
    covered = coverage > 0  # pixels the stroke misses stay as they are
    if width % TILE or height % TILE:  # tiles at the right and bottom edges overhang the canvas
        covered &= (ox < width) & (oy < height)
    hit = torch.nonzero(covered.reshape(-1)).squeeze(1)
    amount = (coverage * torch.addcmul(t[8], u, t[9])).reshape(-1).index_select(0, hit)
    tile = hit // (TILE * TILE)
    colour = t[10:13, :, 0].index_select(1, tile)  # (3, P)
    # Flat indices of the (3, P) channel values of the hit pixels in the (B, 3, H, W) canvas.
    corner = b * (3 * height * width) + ty * TILE * width + tx * TILE
    pixel = (corner[:, None] + (cell // TILE) * width + cell % TILE).reshape(-1).index_select(0, hit)
    index = pixel[None] + torch.arange(3, device=device)[:, None] * (height * width)
    flat = canvas.reshape(-1)
    old = flat.take(index)
    return flat.index_put((index,), old * (1 - amount) + amount * colour).view_as(canvas)


def render_reference(canvas: np.ndarray, stroke: np.ndarray, discs: int = REFERENCE_DISCS) -> np.ndarray:
    """OpenCV reference of one stroke: canvas (H, W, 3) float32 in [0, 1], stroke (13,) in [0, 1].

    Draws `discs` anti-aliased filled discs along the curve onto an opacity map (a later disc
    overwrites an earlier one, as in Learning to Paint), then composites the colour through it.
    """
    height, width = canvas.shape[:2]
    x0, y0, x1, y1, x2, y2, r0, t0, r1, t1 = (float(v) for v in stroke[:10])
    alpha = np.zeros((height, width), np.uint8)  # OpenCV anti-aliases 8-bit images only
    shift = 4  # OpenCV fixed point: coordinates and radius in 1/16 pixel
    for u in np.linspace(0.0, 1.0, discs):
        x = ((1 - u) ** 2 * x0 + 2 * u * (1 - u) * x1 + u**2 * x2) * (width - 1)
        y = ((1 - u) ** 2 * y0 + 2 * u * (1 - u) * y1 + u**2 * y2) * (height - 1)
        r = radius_px(r0 + (r1 - r0) * u, width)  # OpenCV's anti-aliased disc of radius ρ covers ≈ ρ + ½
        cv2.circle(alpha, (round(x * 16), round(y * 16)), round(max(r - 0.5, 0.0) * 16), round(255 * (t0 + (t1 - t0) * u)), -1, cv2.LINE_AA, shift)
    a = alpha[..., None].astype(np.float32) / 255
    return canvas * (1 - a) + a * np.asarray(stroke[10:13], np.float32)
