"""The surround cameras: pinhole intrinsics, extrinsics in base_link, headless rendering.

Conventions (docs/twin.md, "Cameras"):
- Optical frame as ROS: x right, y down, z forward (out of the lens).
- ``T_base_cam`` (4x4) maps optical-frame points to base_link: p_base = T_base_cam @ p_cam.
- ``K`` = [[f, 0, cx], [0, f, cy], [0, 0, 1]] with f = (H / 2) / tan(vfov / 2) (square pixels),
  in pixel-index coordinates: the CENTRE of pixel (column u, row v) is at (u, v); row 0 is the
  top of the image. A camera point (X, Y, Z) is seen at u = f X / Z + cx, v = f Y / Z + cy.
  No distortion. Principal point: TinyRenderer (W / 2, H / 2 - 1) (its rasteriser's pixel
  convention, measured); EGL/OpenGL ((W - 1) / 2, (H - 1) / 2).
"""

from __future__ import annotations

import importlib.util
import logging
import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from twin.config import CameraConfig, CameraMount
from twin.errors import RenderError

__all__ = ["CameraFrame", "CameraRig", "intrinsics", "mount_extrinsics", "NO_OBJECT_ID"]

log = logging.getLogger(__name__)

NO_OBJECT_ID = -1


@dataclass(frozen=True, kw_only=True, eq=False)
class CameraFrame:
    """One rendered image. ``segmentation`` holds our object ids (twin.sim ids), -1 = nothing."""

    name: str
    stamp_ns: int
    rgb: np.ndarray  # (H, W, 3) uint8
    segmentation: np.ndarray | None  # (H, W) int32
    K: np.ndarray  # (3, 3)
    T_base_cam: np.ndarray  # (4, 4), optical frame -> base_link
    T_world_cam: np.ndarray  # (4, 4), optical frame -> world (at render time)

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])


def intrinsics(cfg: CameraConfig) -> np.ndarray:
    """The 3x3 pinhole matrix of every camera in ``cfg`` (see module docstring)."""
    f = (cfg.height_px / 2.0) / math.tan(math.radians(cfg.vertical_fov_deg) / 2.0)
    if cfg.renderer == "tiny":
        # TinyRenderer samples pixels at integer viewport coordinates and flips rows as
        # row = H - 1 - y: the principal point is (W / 2, H / 2 - 1) (measured, tests/twin).
        cx, cy = cfg.width_px / 2.0, cfg.height_px / 2.0 - 1.0
    else:
        # OpenGL samples pixel centres at half-integers.
        cx, cy = (cfg.width_px - 1) / 2.0, (cfg.height_px - 1) / 2.0
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def mount_extrinsics(m: CameraMount) -> np.ndarray:
    """T_base_cam (4x4) of a mount: optical z along the viewing direction (yaw, pitched down)."""
    cy, sy = math.cos(m.yaw_rad), math.sin(m.yaw_rad)
    cp, sp = math.cos(m.pitch_down_rad), math.sin(m.pitch_down_rad)
    fwd = np.array([cp * cy, cp * sy, -sp])
    right = np.array([sy, -cy, 0.0])
    down = np.cross(fwd, right)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2] = right, down, fwd
    t[:3, 3] = (m.x_m, m.y_m, m.z_m)
    return t


def _load_egl(cid: int) -> int:
    spec = importlib.util.find_spec("eglRenderer")
    if spec is None or spec.origin is None:
        raise RenderError("EGL renderer plugin (eglRenderer) not found in this pybullet build")
    plugin = pb.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=cid)
    if plugin < 0:
        raise RenderError("loading the EGL renderer plugin failed")
    log.info("EGL renderer plugin loaded (%s)", spec.origin)
    return plugin


class CameraRig:
    """The cameras of one sim client. ``render`` takes the ego pose and a body-id lookup."""

    def __init__(self, cid: int, cfg: CameraConfig) -> None:
        self.cid, self.cfg = cid, cfg
        self.K = intrinsics(cfg)
        self.extrinsics = {m.name: mount_extrinsics(m) for m in cfg.mounts}
        self._proj = pb.computeProjectionMatrixFOV(fov=cfg.vertical_fov_deg, aspect=cfg.width_px / cfg.height_px,
                                                   nearVal=cfg.near_m, farVal=cfg.far_m, physicsClientId=cid)
        self._plugin = None
        if cfg.renderer == "egl":
            self._plugin = _load_egl(cid)
            self._renderer = pb.ER_BULLET_HARDWARE_OPENGL
        else:
            self._renderer = pb.ER_TINY_RENDERER

    def render(self, T_world_base: np.ndarray, stamp_ns: int, body_to_object: np.ndarray,
               names: tuple[str, ...] | None = None) -> dict[str, CameraFrame]:
        """Render the cameras ``names`` (all by default). ``body_to_object[b + 1]`` is our id of
        PyBullet body b (index 0 is for "no body"; ids past the end map to the last entry)."""
        cfg, out = self.cfg, {}
        flags = 0 if cfg.segmentation else pb.ER_NO_SEGMENTATION_MASK
        for name in names or tuple(self.extrinsics):
            if name not in self.extrinsics:
                raise RenderError(f"no camera named {name!r}; have {tuple(self.extrinsics)}")
            T_wc = T_world_base @ self.extrinsics[name]
            eye, fwd, down = T_wc[:3, 3], T_wc[:3, 2], T_wc[:3, 1]
            view = pb.computeViewMatrix(cameraEyePosition=eye.tolist(), cameraTargetPosition=(eye + fwd).tolist(),
                                        cameraUpVector=(-down).tolist(), physicsClientId=self.cid)
            try:
                _, _, rgba, _, seg = pb.getCameraImage(cfg.width_px, cfg.height_px, viewMatrix=view,
                                                       projectionMatrix=self._proj, renderer=self._renderer,
                                                       flags=flags, physicsClientId=self.cid)
            except pb.error as exc:
                raise RenderError(f"camera {name!r} failed to render") from exc
            rgb = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(cfg.height_px, cfg.width_px, 4)[..., :3])
            mask = None
            if cfg.segmentation:
                raw = np.asarray(seg, dtype=np.int64).reshape(cfg.height_px, cfg.width_px)
                raw = np.where(raw >= 0, raw & ((1 << 24) - 1), -1)
                idx = np.clip(raw + 1, 0, len(body_to_object) - 1)
                mask = body_to_object[idx].astype(np.int32)
            out[name] = CameraFrame(name=name, stamp_ns=stamp_ns, rgb=rgb, segmentation=mask, K=self.K.copy(),
                                    T_base_cam=self.extrinsics[name].copy(), T_world_cam=T_wc)
        return out

    def close(self) -> None:
        if self._plugin is not None:
            try:
                pb.unloadPlugin(self._plugin, physicsClientId=self.cid)
            except pb.error:
                log.debug("EGL plugin unload failed", exc_info=True)
            self._plugin = None
