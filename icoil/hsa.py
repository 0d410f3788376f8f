"""Hybrid scenario analysis (HSA): the paper's IL/CO switch (Huang, Han et al. 2023, §IV-C).

Per frame i, from the IL probability vector p_i (M classes) and the obstacle distances
D_{i,k} (metres, k = 1..K_i, ego to obstacle k as perception reports them):

- instant uncertainty  omega_i = -sum_j p_ij ln p_ij          (nats; 0 ln 0 := 0)
- uncertainty          U_i = (1/T) sum_{h<T} omega_{i-h}
- frame complexity     c_j = [H (N_a + sum_k exp(-|D_0,j - D_{j,k}| / L))]^3.5
- complexity           C_i = (1/T) sum_{h<T} c_{i-h}
- mode                 IL if U_i / C_i <= lambda, else CO; after each switch a guard of
                       ``guard_frames`` frames during which the mode cannot change.

High uncertainty (IL unsure) raises the ratio -> CO; high complexity (CO slow) lowers it -> IL.

Choices the paper leaves open, fixed here (see docs/hsa.md):

- D_0 ("the most dangerous obstacle distance"), ``d0_mode``: ``"fixed"`` (default) uses the
  configured ``danger_distance_m`` for every frame, so an obstacle contributes most when it is
  at that distance and little when far away or very close (the paper's interpretation of the
  term); ``"min"`` uses the smallest D_{j,k} of frame j (the closest obstacle contributes 1).
- L = ``distance_scale_m`` (default 1.0 m: the paper's formula exactly). 0.1 m expresses the
  1:10 car's distances in full-size metres.
- ``complexity_normalisation``: ``"none"`` (paper exact, C_i reaches ~1e8) or
  ``"obstacle_free"`` (default): C_i is divided by (H N_a)^3.5, its value with no obstacles, so
  C_i >= 1 and lambda reads in nats. The two give the same decisions for
  lambda_none = lambda_obstacle_free / (H N_a)^3.5.
- Before T frames have been seen, U_i and C_i average over the frames available.
- Bad input never raises: a probability vector that is not of length M (``num_classes``), not
  finite, negative, or does not sum to 1 (within 1e-3) counts as maximally uncertain
  (omega = ln M, which favours CO, the mode with collision constraints); non-finite or negative distances are dropped (fewer obstacles, lower
  C_i, again favouring CO). Both are counted and logged.
"""

from __future__ import annotations

import enum
import logging
import math
from collections import deque
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

__all__ = [
    "Mode",
    "HSAConfig",
    "HSAState",
    "HybridScenarioAnalyzer",
    "entropy",
    "frame_complexity",
    "most_dangerous_distance",
]

_LOG = logging.getLogger(__name__)
_PROB_SUM_TOL = 1e-3


class Mode(str, enum.Enum):
    """The controller's working mode."""

    IL = "il"
    CO = "co"


@dataclass(frozen=True, kw_only=True)
class HSAConfig:
    """HSA parameters. ``window_frames`` is T, ``horizon_steps`` H (the MPC horizon),
    ``action_dim`` N_a (the MPC's action components per step: acceleration and steer),
    ``lambda_`` the threshold, ``guard_frames`` the post-switch guard, ``num_classes`` M, the
    length IL's probability vectors must have (the IL checkpoint's action table size)."""

    window_frames: int = 20
    horizon_steps: int = 20
    action_dim: int = 2
    lambda_: float = 0.05
    guard_frames: int = 20
    exponent: float = 3.5
    d0_mode: str = "fixed"
    danger_distance_m: float = 0.3
    distance_scale_m: float = 1.0
    complexity_normalisation: str = "obstacle_free"
    initial_mode: Mode = Mode.CO
    num_classes: int = 11

    def __post_init__(self) -> None:
        if self.num_classes < 2:
            raise ValueError(f"num_classes must be >= 2, got {self.num_classes}")
        if self.window_frames < 1 or self.horizon_steps < 1 or self.action_dim < 1:
            raise ValueError("window_frames, horizon_steps and action_dim must be >= 1")
        if self.guard_frames < 0:
            raise ValueError(f"guard_frames must be >= 0, got {self.guard_frames}")
        if not (math.isfinite(self.lambda_) and self.lambda_ >= 0):
            raise ValueError(f"lambda_ must be finite and >= 0, got {self.lambda_}")
        if not (self.exponent > 0 and self.distance_scale_m > 0 and self.danger_distance_m >= 0):
            raise ValueError("exponent and distance_scale_m must be > 0, danger_distance_m >= 0")
        if self.d0_mode not in ("fixed", "min"):
            raise ValueError(f"d0_mode must be 'fixed' or 'min', got {self.d0_mode!r}")
        if self.complexity_normalisation not in ("none", "obstacle_free"):
            raise ValueError(f"complexity_normalisation must be 'none' or 'obstacle_free', "
                             f"got {self.complexity_normalisation!r}")
        object.__setattr__(self, "initial_mode", Mode(self.initial_mode))

    @property
    def complexity_reference(self) -> float:
        """The divisor of C_i: (H N_a)^exponent for ``obstacle_free``, 1 for ``none``."""
        if self.complexity_normalisation == "none":
            return 1.0
        return float(self.horizon_steps * self.action_dim) ** self.exponent


@dataclass(frozen=True, kw_only=True)
class HSAState:
    """HSA output for one frame (what ``<ns>/icoil/status`` publishes).

    ``uncertainty`` is U_i (nats), ``complexity`` C_i (normalised as configured), ``ratio``
    U_i / C_i, ``lambda_`` the threshold, ``omega`` this frame's entropy, ``frame_complexity``
    this frame's c_i, ``switched`` whether the mode changed on this frame, ``frame_index`` i.
    """

    mode: Mode
    uncertainty: float
    complexity: float
    ratio: float
    lambda_: float
    guard_frames_left: int
    omega: float
    frame_complexity: float
    switched: bool
    frame_index: int


def entropy(probabilities: Sequence[float] | np.ndarray) -> float:
    """Shannon entropy -sum p ln p in nats, with 0 ln 0 = 0 (no validation)."""
    p = np.asarray(probabilities, dtype=np.float64).ravel()
    nz = p[p > 0]
    return float(-np.sum(nz * np.log(nz)))


def most_dangerous_distance(distances_m: np.ndarray, config: HSAConfig) -> float:
    """D_0 for one frame: ``danger_distance_m`` (``fixed``) or min distance (``min``; fixed if none)."""
    if config.d0_mode == "min" and distances_m.size:
        return float(distances_m.min())
    return float(config.danger_distance_m)


def frame_complexity(distances_m: Iterable[float], config: HSAConfig) -> float:
    """c_j = [H (N_a + sum_k exp(-|D_0 - D_{j,k}| / L))]^exponent / reference (finite inputs)."""
    d = np.asarray(list(distances_m) if not isinstance(distances_m, np.ndarray) else distances_m,
                   dtype=np.float64).ravel()
    d0 = most_dangerous_distance(d, config)
    s = float(np.sum(np.exp(-np.abs(d0 - d) / config.distance_scale_m)))
    c = (config.horizon_steps * (config.action_dim + s)) ** config.exponent
    return c / config.complexity_reference


class HybridScenarioAnalyzer:
    """Pure, stateful HSA: call :meth:`update` once per frame; no clock, no I/O."""

    def __init__(self, config: HSAConfig | None = None) -> None:
        self.config = config or HSAConfig()
        self.invalid_probability_frames = 0
        self.dropped_distances = 0
        self.reset()

    def reset(self) -> None:
        """Forget the window, go back to ``initial_mode`` with no guard running."""
        t = self.config.window_frames
        self._omegas: deque[float] = deque(maxlen=t)
        self._complexities: deque[float] = deque(maxlen=t)
        self._mode = self.config.initial_mode
        self._guard_left = 0
        self._frame = -1

    @property
    def mode(self) -> Mode:
        """The current mode."""
        return self._mode

    def _omega(self, probabilities: Sequence[float] | np.ndarray) -> float:
        p = np.asarray(probabilities, dtype=np.float64).ravel()
        ok = p.size == self.config.num_classes and bool(np.all(np.isfinite(p))) and bool(np.all(p >= 0))
        ok = ok and abs(float(p.sum()) - 1.0) <= _PROB_SUM_TOL
        if ok:
            return entropy(p)
        self.invalid_probability_frames += 1
        if self.invalid_probability_frames in (1, 10, 100) or self.invalid_probability_frames % 1000 == 0:
            _LOG.warning("HSA: invalid probability vector (%d so far); treating it as maximal uncertainty",
                         self.invalid_probability_frames)
        return math.log(self.config.num_classes)

    def _distances(self, obstacle_distances_m: Iterable[float] | None) -> np.ndarray:
        if obstacle_distances_m is None:
            return np.zeros(0)
        d = np.asarray(list(obstacle_distances_m) if not isinstance(obstacle_distances_m, np.ndarray)
                       else obstacle_distances_m, dtype=np.float64).ravel()
        good = np.isfinite(d) & (d >= 0)
        bad = int(d.size - good.sum())
        if bad:
            self.dropped_distances += bad
            _LOG.debug("HSA: dropped %d invalid obstacle distances (%d so far)", bad, self.dropped_distances)
        return d[good]

    def update(self, probabilities: Sequence[float] | np.ndarray,
               obstacle_distances_m: Iterable[float] | None) -> HSAState:
        """Advance one frame with IL's probability vector and the obstacle distances (metres)."""
        cfg = self.config
        self._frame += 1
        omega = self._omega(probabilities)
        c_frame = frame_complexity(self._distances(obstacle_distances_m), cfg)
        self._omegas.append(omega)
        self._complexities.append(c_frame)
        u = math.fsum(self._omegas) / len(self._omegas)
        c = math.fsum(self._complexities) / len(self._complexities)
        ratio = u / c
        wanted = Mode.IL if ratio <= cfg.lambda_ else Mode.CO
        switched = False
        if self._guard_left > 0:
            self._guard_left -= 1
        elif wanted is not self._mode:
            self._mode = wanted
            self._guard_left = cfg.guard_frames
            switched = True
            _LOG.info("HSA frame %d: switch to %s (U=%.4f C=%.4g ratio=%.4g lambda=%.4g)",
                      self._frame, wanted.value, u, c, ratio, cfg.lambda_)
        return HSAState(mode=self._mode, uncertainty=u, complexity=c, ratio=ratio, lambda_=cfg.lambda_,
                        guard_frames_left=self._guard_left, omega=omega, frame_complexity=c_frame,
                        switched=switched, frame_index=self._frame)
