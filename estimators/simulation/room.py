"""The operating room's rig: 12 GoPro-class cameras around an operating table.

4 far-field cameras high on the walls about 3 m from the surgical site and 8 near-field cameras
about 1.2 m from it; 4K portrait (2160 x 3840), 30 fps.
"""

from __future__ import annotations

import numpy as np

from ..camera import Camera, Rig

GOPRO_SIZE = (2160, 3840)  # 4K portrait: width, height
# GoPro "linear" field of view: about 85 degrees across the 3840-pixel side, so f = 1920 / tan(42.5).
GOPRO_FOCAL_PX = 2095.0
# Residual barrel distortion of a wide action camera (k1, k2, p1, p2, k3), for distortion=True.
GOPRO_DISTORTION = (-0.12, 0.035, 0.0004, -0.0003, -0.004)

SITE = np.array([0.0, 0.0, 1.05])  # the surgical site: above a table top at 0.9 m


def operating_room_rig(distortion: bool = False, seed: int = 0) -> Rig:
    """12 cameras around a table at the origin (x along the table, z up): 4 far-field on the
    walls (about 3 m from the site, 2.6 m high) and 8 near-field (about 1.2 m, 1.5-1.9 m high).
    Intrinsics vary by a few percent per camera, as real units do."""
    rng = np.random.default_rng(seed + 17)
    cameras = []
    for i, azimuth in enumerate(np.radians([45, 135, 225, 315])):
        eye = SITE + np.array([2.8 * np.cos(azimuth), 2.8 * np.sin(azimuth), 1.55])
        cameras.append(_gopro(f"far{i}", eye, rng, distortion))
    for i, azimuth in enumerate(np.radians(np.arange(8) * 45.0 + 22.5)):
        height = 0.45 + 0.35 * (i % 2)
        eye = SITE + np.array([1.1 * np.cos(azimuth), 1.1 * np.sin(azimuth), height])
        cameras.append(_gopro(f"near{i}", eye, rng, distortion))
    return Rig(tuple(cameras))


def _gopro(name: str, eye, rng, distortion: bool) -> Camera:
    target = SITE + rng.normal(0.0, 0.03, 3)  # aimed by hand, not exactly at the site
    focal = GOPRO_FOCAL_PX * rng.uniform(0.97, 1.03)
    camera = Camera.look_at(name, eye, target, focal_px=focal, size=GOPRO_SIZE)
    K = camera.K.copy()
    K[:2, 2] += rng.normal(0.0, 8.0, 2)  # principal point a few pixels off centre
    dist = np.array(GOPRO_DISTORTION) * rng.uniform(0.8, 1.2, 5) if distortion else np.zeros(0)
    return Camera(name, K, dist, camera.R, camera.t, camera.size)
