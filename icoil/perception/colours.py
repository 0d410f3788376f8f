"""Pixel classes by colour: parked cars (red) and pedestrians (yellow) against the grey floor,
white lines, green goal mark and orange-brown curbs. Integer rules on rgb8.

Before the rules, each image is white-balanced against the floor: the hard level adds a
per-image brightness offset (+-25) and colour shift (+-12 per channel) (a real camera's
exposure and white balance drift likewise, if not additively), which alone pushed 37 % of pedestrian pixels out of the yellow class and 6 % of the
curb's into it (measured on twin frames, docs/perception.md). The floor is most of every image
and one known colour (``floor_rgb``), so the median of the image's low-chroma, not-bright
pixels minus ``floor_rgb`` is that offset (within 2 levels on the twin's hard frames); it is
subtracted before the rules. The same pixels give the image's noise (robust sigma), by which
the detector decides to close its class masks (pixel noise punches holes in them)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigError

__all__ = ["ColourRules", "classify", "floor_stats"]


@dataclass(frozen=True, kw_only=True)
class ColourRules:
    """Thresholds, in percent of the red channel unless stated."""

    red_min_r: int = 70
    red_max_g_pct: int = 42
    red_max_b_pct: int = 48
    yellow_min_r: int = 90
    yellow_min_g_pct: int = 60
    yellow_max_g_pct: int = 98
    yellow_max_b_pct_of_sum: int = 9  # B / (R + G + B) in percent: curbs are ~16 %
    # white balance against the floor (None: off). The twin's floor renders as (71, 71, 78) in
    # every camera; for a real lot, the median floor pixel of a few frames under its lighting.
    floor_rgb: tuple[int, int, int] | None = (71, 71, 78)
    balance_max: int = 48          # largest correction per channel (levels): beyond it, clipped
    balance_chroma_max: int = 40   # floor candidates: max - min channel below this ...
    balance_value_max: int = 170   # ... and the brightest channel below this (not lines or sky)
    balance_min_px: int = 100      # fewer candidates (of every 4th pixel, both ways): no correction

    def __post_init__(self) -> None:
        # classify works in int16: every threshold times 255 (x3 for the sum) must stay below 2^15
        if not all(0 <= v <= 255 for v in (self.red_min_r, self.yellow_min_r)) or not all(
                0 <= v <= 100 for v in (self.red_max_g_pct, self.red_max_b_pct, self.yellow_min_g_pct,
                                        self.yellow_max_g_pct, self.yellow_max_b_pct_of_sum)):
            raise ConfigError(f"colour thresholds out of range (levels 0..255, percentages 0..100): {self}")
        if self.floor_rgb is not None and (len(self.floor_rgb) != 3 or not all(0 <= v <= 255 for v in self.floor_rgb)):
            raise ConfigError(f"floor_rgb must be three levels 0..255, got {self.floor_rgb}")
        if not 0 <= self.balance_max <= 255 or self.balance_min_px < 1:
            raise ConfigError(f"bad white balance settings: balance_max {self.balance_max}, "
                              f"balance_min_px {self.balance_min_px}")


def floor_stats(rgb: np.ndarray, rules: ColourRules) -> tuple[np.ndarray, float]:
    """(offset, noise) of an H x W x 3 uint8 image's floor: the (3,) int16 offset of its median
    from ``rules.floor_rgb`` and its pixel noise (robust sigma of the green channel, levels).
    (zeros, 0.0) when balancing is off or too few floor-like pixels are seen."""
    if rules.floor_rgb is None:
        return np.zeros(3, np.int16), 0.0
    sub = rgb[::4, ::4]
    r, g, b = sub[..., 0], sub[..., 1], sub[..., 2]
    hi = np.maximum(np.maximum(r, g), b)
    lo = np.minimum(np.minimum(r, g), b)
    keep = (hi - lo < rules.balance_chroma_max) & (hi < rules.balance_value_max)  # uint8: hi >= lo
    n = int(np.count_nonzero(keep))
    if n < rules.balance_min_px:
        return np.zeros(3, np.int16), 0.0
    vals = sub[keep].astype(np.int16)  # (n, 3)
    med = np.partition(vals, n // 2, axis=0)[n // 2]  # the (upper) median, per channel
    dev = np.abs(vals[:, 1] - med[1])
    noise = 1.4826 * float(np.partition(dev, n // 2)[n // 2])
    off = np.clip(med - np.asarray(rules.floor_rgb, np.int16), -rules.balance_max, rules.balance_max)
    return off.astype(np.int16), noise


def classify(rgb: np.ndarray, rules: ColourRules, offset: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(red mask, yellow mask), H x W bool, of an H x W x 3 uint8 rgb image, after subtracting
    ``offset`` (int levels, broadcastable to the image: (3,) or (H, 1, 3) for stacked images
    with one offset each; None: no correction)."""
    px = rgb.astype(np.int16)  # products stay below 2^15 (255 * 100, with the offset's 48)
    if offset is not None and np.any(offset):
        px -= np.asarray(offset, np.int16)
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    red = (r >= rules.red_min_r) & (g * 100 <= rules.red_max_g_pct * r) & (b * 100 <= rules.red_max_b_pct * r)
    yellow = ((r >= rules.yellow_min_r) & (g * 100 >= rules.yellow_min_g_pct * r) & (g * 100 <= rules.yellow_max_g_pct * r)
              & (b * 100 <= rules.yellow_max_b_pct_of_sum * (r + g + b)))
    return red, yellow
