"""Scoring boxes against ground truth: oriented IoU on the ground plane and one-to-one matching.
Boxes are (x m, y m, yaw rad, length m, width m) in one frame."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Box", "oriented_iou", "match", "Match"]

Box = tuple[float, float, float, float, float]


def oriented_iou(a: Box, b: Box) -> float:
    """Intersection over union of two oriented rectangles on the ground plane."""
    ra = ((a[0], a[1]), (a[3], a[4]), math.degrees(a[2]))
    rb = ((b[0], b[1]), (b[3], b[4]), math.degrees(b[2]))
    kind, pts = cv2.rotatedRectangleIntersection(ra, rb)
    if kind == cv2.INTERSECT_NONE or pts is None:
        return 0.0
    inter = float(cv2.contourArea(cv2.convexHull(pts.reshape(-1, 2).astype(np.float32))))
    union = a[3] * a[4] + b[3] * b[4] - inter
    return inter / union if union > 0 else 0.0


@dataclass(frozen=True)
class Match:
    truth: int  # index into the ground-truth list
    detection: int  # index into the detection list
    iou: float
    centre_error_m: float


def match(truth: Sequence[Box], detections: Sequence[Box], min_iou: float = 0.5,
          truth_class: Sequence[str] | None = None, det_class: Sequence[str] | None = None) -> list[Match]:
    """Greedy one-to-one matching by IoU (highest first), pairs with IoU >= ``min_iou``; with
    classes given, only same-class pairs match."""
    pairs = []
    for i, t in enumerate(truth):
        for j, d in enumerate(detections):
            if truth_class is not None and det_class is not None and truth_class[i] != det_class[j]:
                continue
            if math.hypot(t[0] - d[0], t[1] - d[1]) > (max(t[3], t[4]) + max(d[3], d[4])):
                continue
            iou = oriented_iou(t, d)
            if iou >= min_iou:
                pairs.append((iou, i, j))
    pairs.sort(reverse=True)
    used_t, used_d, out = set(), set(), []
    for iou, i, j in pairs:
        if i in used_t or j in used_d:
            continue
        used_t.add(i)
        used_d.add(j)
        out.append(Match(i, j, iou, math.hypot(truth[i][0] - detections[j][0], truth[i][1] - detections[j][1])))
    return out
