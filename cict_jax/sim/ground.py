"""The bird's-eye ground texture of a town: grass, sidewalks, kerbs, asphalt, lane markings.

Drawn once per town with OpenCV polygons at ``TownConfig.texture_resolution`` metres per
pixel. Markings: a dashed centre line between the lanes, solid edge lines between the driving
lanes and the parking strips, and stop lines across every lane at the intersections.
"""

from __future__ import annotations

import cv2
import numpy as np

from cict_jax.sim import scene as scene_lib

MARGIN = 30.0  # metres of grass around the road network

PALETTE = {
    "grass": (86, 125, 62),
    "sidewalk": (170, 168, 160),
    "kerb": (205, 205, 200),
    "asphalt": (72, 72, 76),
    "marking": (235, 235, 230),
}


def _palette(rng: np.random.Generator | None) -> dict[str, np.ndarray]:
    if rng is None:
        return {k: np.array(v, np.float64) for k, v in PALETTE.items()}
    brightness = rng.uniform(0.85, 1.15)
    out = {}
    for k, v in PALETTE.items():
        tint = rng.uniform(-10, 10, 3)
        out[k] = np.clip(np.array(v) * brightness + tint, 0, 255)
    return out


def render_ground(
    nodes: np.ndarray, links, config, rng: np.random.Generator
) -> scene_lib.GroundTexture:
    """Renders the ground texture of a road network.

    Args:
      nodes: (N, 2) intersection centres, world metres.
      links: sequence of (a, b) node index pairs.
      config: the :class:`~cict_jax.sim.town.TownConfig`.
      rng: colour randomisation (used when ``config.randomize_colors``).
    Returns:
      A :class:`~cict_jax.sim.scene.GroundTexture` covering the network plus ``MARGIN``.
    """
    res = config.texture_resolution
    lo = nodes.min(0) - MARGIN
    hi = nodes.max(0) + MARGIN
    width = int(np.ceil((hi[0] - lo[0]) / res)) + 1
    height = int(np.ceil((hi[1] - lo[1]) / res)) + 1
    colors = _palette(rng if config.randomize_colors else None)
    img = np.empty((height, width, 3), np.uint8)
    img[:] = colors["grass"].astype(np.uint8)
    # Low-frequency grass variation so the ground is not a flat colour.
    noise_rng = np.random.default_rng(int(rng.integers(1 << 31)))
    coarse = noise_rng.normal(0, 8, (height // 40 + 2, width // 40 + 2)).astype(np.float32)
    shade = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_LINEAR)
    img[:] = np.clip(img.astype(np.float32) + shade[..., None], 0, 255).astype(np.uint8)

    def to_px(xy):
        return np.round((np.asarray(xy) - lo) / res * 16).astype(np.int32)

    def fill_rect(centre_a, centre_b, half_width, extend, color):
        d = centre_b - centre_a
        d = d / np.linalg.norm(d)
        n = np.array([-d[1], d[0]])
        a = centre_a - d * extend
        b = centre_b + d * extend
        poly = np.array(
            [a + n * half_width, b + n * half_width, b - n * half_width, a - n * half_width]
        )
        cv2.fillPoly(
            img, [to_px(poly).reshape(-1, 1, 2)], tuple(int(c) for c in color), cv2.LINE_AA, 4
        )

    def fill_square(c, half, color):
        poly = np.array(
            [c + [-half, -half], c + [half, -half], c + [half, half], c + [-half, half]]
        )
        cv2.fillPoly(
            img, [to_px(poly).reshape(-1, 1, 2)], tuple(int(v) for v in color), cv2.LINE_AA, 4
        )

    kerb_out = config.carriageway_half_width
    walk_out = kerb_out + config.sidewalk_width
    used = sorted({n for lk in links for n in lk})
    for _layer, half, color in (
        ("sidewalk", walk_out, colors["sidewalk"]),
        ("kerb", kerb_out + 0.25, colors["kerb"]),
        ("asphalt", kerb_out, colors["asphalt"]),
    ):
        for a, b in links:
            fill_rect(nodes[a], nodes[b], half, 0.0, color)
        for n in used:
            fill_square(nodes[n], half, color)

    mark = tuple(int(c) for c in colors["marking"])
    line_px = max(1, int(round(0.15 / res)))
    stop = config.stop_offset
    for a, b in links:
        pa, pb = nodes[a], nodes[b]
        d = (pb - pa) / np.linalg.norm(pb - pa)
        n = np.array([-d[1], d[0]])
        length = np.linalg.norm(pb - pa)
        # Dashed centre line: 3 m dashes every 6 m between the stop lines.
        for s in np.arange(stop, length - stop - 1.0, 6.0):
            p, q = pa + d * s, pa + d * min(s + 3.0, length - stop)
            cv2.line(img, tuple(to_px(p)), tuple(to_px(q)), mark, line_px, cv2.LINE_AA, 4)
        # Solid edge lines between driving lanes and parking strips.
        for side in (-1.0, 1.0):
            off = n * side * config.lane_width
            p, q = pa + d * stop + off, pb - d * stop + off
            cv2.line(img, tuple(to_px(p)), tuple(to_px(q)), mark, line_px, cv2.LINE_AA, 4)
        # Stop lines across the incoming lane at each end (lane is on the right of travel).
        stop_w = max(1, int(round(0.4 / res)))
        for end, sign in ((pb, -1.0), (pa, 1.0)):
            travel = -sign * d  # direction of travel into this end
            right = np.array([travel[1], -travel[0]])
            base = end - travel * stop
            cv2.line(
                img,
                tuple(to_px(base)),
                tuple(to_px(base + right * config.lane_width)),
                mark,
                stop_w,
                cv2.LINE_AA,
                4,
            )
    return scene_lib.GroundTexture(image=img, origin=(float(lo[0]), float(lo[1])), resolution=res)
