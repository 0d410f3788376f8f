"""Hard-level sensor noise: images and detection boxes. Pure and seeded.

The sim draws each frame's noise from ``frame_rng(seed, stream, frame)``, so the noise of
frame k depends only on the scenario seed and k (not on how often anyone rendered before).

Image model, in this order: with probability ``blur_probability`` a Gaussian blur
(``blur_kernel_px`` square kernel); a brightness offset b ~ U(-brightness_max_delta, +) added
to all channels and a colour shift c_ch ~ U(-colour_shift_max, +) per channel; Gaussian pixel
noise N(0, gaussian_sigma^2) per pixel and channel; clip to 0..255, uint8.

Box model, per true box: missed with probability ``miss_probability``; else centre += N(0,
centre_sigma^2) per axis, yaw += N(0, yaw_sigma^2), length/width/height *= (1 + N(0,
size_sigma_frac^2)) (floored at 1 cm). False detections: Poisson(false_rate_per_frame) boxes,
uniform over the lot floor, size U(false_size_min, false_size_max), yaw U(-pi, pi), kind
``false_detection``, ids FALSE_ID_BASE + k.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import cv2
import numpy as np

from twin.config import BoxNoiseConfig, ImageNoiseConfig, LotConfig
from twin.obstacles import ObjectState

__all__ = ["frame_rng", "apply_image_noise", "apply_box_noise", "FALSE_DETECTION", "FALSE_ID_BASE",
           "STREAM_IMAGE", "STREAM_BOX"]

FALSE_DETECTION = "false_detection"
FALSE_ID_BASE = 1000
STREAM_IMAGE, STREAM_BOX = 10, 11


def frame_rng(seed: int, stream: int, frame: int, sub: int = 0) -> np.random.Generator:
    """A generator that depends only on (seed, stream, frame, sub)."""
    return np.random.default_rng([seed, stream, frame, sub])


def apply_image_noise(rgb: np.ndarray, rng: np.random.Generator, cfg: ImageNoiseConfig) -> np.ndarray:
    """A noisy copy of an (H, W, 3) uint8 image."""
    img = rgb.astype(np.float32)
    if cfg.blur_kernel_px > 1 and rng.random() < cfg.blur_probability:
        k = cfg.blur_kernel_px | 1
        img = cv2.GaussianBlur(img, (k, k), 0)
    shift = rng.uniform(-cfg.brightness_max_delta, cfg.brightness_max_delta) + rng.uniform(
        -cfg.colour_shift_max, cfg.colour_shift_max, size=3)
    img += shift.astype(np.float32)
    if cfg.gaussian_sigma > 0:
        img += rng.normal(0.0, cfg.gaussian_sigma, size=img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def apply_box_noise(boxes: Sequence[ObjectState], rng: np.random.Generator, cfg: BoxNoiseConfig,
                    lot: LotConfig) -> list[ObjectState]:
    """Noisy detections of ``boxes`` (missed ones dropped, false ones appended)."""
    out: list[ObjectState] = []
    for b in boxes:
        if rng.random() < cfg.miss_probability:
            continue
        dx, dy = rng.normal(0.0, cfg.centre_sigma_m, size=2)
        dyaw = rng.normal(0.0, cfg.yaw_sigma_rad)
        sl, sw, sh = 1.0 + rng.normal(0.0, cfg.size_sigma_frac, size=3)
        out.append(dataclasses.replace(
            b, x_m=b.x_m + float(dx), y_m=b.y_m + float(dy), yaw_rad=b.yaw_rad + float(dyaw),
            length_m=max(0.01, b.length_m * float(sl)), width_m=max(0.01, b.width_m * float(sw)),
            height_m=max(0.01, b.height_m * float(sh))))
    for k in range(int(rng.poisson(cfg.false_rate_per_frame))):
        size = rng.uniform(cfg.false_size_min_m, cfg.false_size_max_m, size=3)
        out.append(ObjectState(
            object_id=FALSE_ID_BASE + k, kind=FALSE_DETECTION,
            x_m=float(rng.uniform(lot.floor_x_min_m, lot.floor_x_max_m)),
            y_m=float(rng.uniform(lot.floor_y_min_m, lot.floor_y_max_m)), z_m=float(size[2] / 2),
            yaw_rad=float(rng.uniform(-math.pi, math.pi)), length_m=float(size[0]), width_m=float(size[1]),
            height_m=float(size[2])))
    return out
