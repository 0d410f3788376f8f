"""Pixel classes by colour: parked cars (red) and pedestrians (yellow) against the grey floor,
white lines, green goal mark and orange-brown curbs. Integer rules on rgb8, robust to the hard
level's brightness shift (+-25), colour shift (+-12 per channel) and pixel noise (sigma 6)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigError

__all__ = ["ColourRules", "classify"]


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

    def __post_init__(self) -> None:
        # classify works in int16: every threshold times 255 (x3 for the sum) must stay below 2^15
        if not all(0 <= v <= 255 for v in (self.red_min_r, self.yellow_min_r)) or not all(
                0 <= v <= 100 for v in (self.red_max_g_pct, self.red_max_b_pct, self.yellow_min_g_pct,
                                        self.yellow_max_g_pct, self.yellow_max_b_pct_of_sum)):
            raise ConfigError(f"colour thresholds out of range (levels 0..255, percentages 0..100): {self}")


def classify(rgb: np.ndarray, rules: ColourRules) -> tuple[np.ndarray, np.ndarray]:
    """(red mask, yellow mask), H x W bool, of an H x W x 3 uint8 rgb image."""
    r = rgb[..., 0].astype(np.int16)  # products stay below 2^15 (255 * 100)
    g = rgb[..., 1].astype(np.int16)
    b = rgb[..., 2].astype(np.int16)
    red = (r >= rules.red_min_r) & (g * 100 <= rules.red_max_g_pct * r) & (b * 100 <= rules.red_max_b_pct * r)
    yellow = ((r >= rules.yellow_min_r) & (g * 100 >= rules.yellow_min_g_pct * r) & (g * 100 <= rules.yellow_max_g_pct * r)
              & (b * 100 <= rules.yellow_max_b_pct_of_sum * (r + g + b)))
    return red, yellow
