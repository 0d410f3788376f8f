"""Expert demonstrations for IL: the CO expert drives the twin, every recorded frame is labelled.

``collect(out_dir, config) -> card`` runs :class:`twin.sim.TwinSim` IN-PROCESS (a training tool,
not a controller: ``twin`` is imported lazily inside :func:`collect`, so nothing under
``icoil`` imports it at controller run time). For each (level, seed) episode:

1. a :class:`twin.config.TwinConfig` with randomized colours (floor, lines, curbs, goal mark,
   parked cars, pedestrians: each RGB channel + U(-j, j), seeded by the episode) and the
   scenario ``make_scenario(level, seed, start=starts[seed % len(starts)])`` (start poses of
   every kind, obstacle layouts and pedestrians from the seed; the hard level's image noise);
2. every frame the expert (:class:`icoil.co.controller.COController`, with exact ground-truth
   boxes and velocities from ``sim.objects()``) computes its command; its class label is the
   expert's *intent* (:func:`intent_label`);
3. the driver of each ``segment_frames`` segment is the expert, or with probability
   ``dagger_p`` the perturbation driver: the learner (``learner`` checkpoint, argmax of its
   output on the BEV) when given, else the noisy expert (its command with a steer offset drawn
   per segment and a throttle scale). The expert labels every frame whoever drives (DAgger);
4. recorded frames (every ``stride_forward``-th frame while the expert's path segment goes
   forward, every ``stride_reverse``-th in reverse, so reverse is well represented) render
   the four cameras and compute the BEV exactly as ``icoil perceive`` does:
   :class:`~icoil.perception.bev.BevTransformer` with the calibration from each
   ``CameraFrame.K`` / ``T_base_cam`` (camera order ``keyspace.topics.CAMERAS``), then
   :func:`~icoil.perception.bev.to_il_input` (64 x 64).

``max_stop_run`` > 0 keeps at most that many consecutive stop samples per episode (a stuck
expert brakes for hundreds of frames); :func:`trim_dataset` applies the same rule afterwards.
The episode ends on the judge's outcome or after ``max_frames``. The dataset is written with
:class:`icoil.il.dataset.DatasetWriter`; the card's ``meta`` holds the config and per-episode
outcomes.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from icoil.il.actions import ActionTable
from icoil.il.dataset import LEVELS, DatasetWriter
from icoil.il.errors import ILError

__all__ = ["CollectConfig", "EpisodeSummary", "collect", "intent_label", "parse_seeds", "stop_run_mask", "trim_dataset"]

_LOG = logging.getLogger(__name__)

STARTS = ("close", "remote", "random")
_COLOUR_FIELDS = (("lot", "floor_rgba"), ("lot", "line_rgba"), ("lot", "wall_rgba"), ("lot", "goal_rgba"),
                  ("scenario", "parked_rgba"), ("scenario", "pedestrian_rgba"))


@dataclass(frozen=True, kw_only=True)
class CollectConfig:
    """What :func:`collect` drives and records. Seeds are ``range(seed_start, seed_stop)``."""

    levels: tuple[str, ...] = LEVELS
    seed_start: int = 0
    seed_stop: int = 60
    starts: tuple[str, ...] = STARTS
    dagger_p: float = 0.0            # probability per segment that the perturbation driver drives
    segment_frames: int = 20         # 1 s of 20 Hz frames
    # the first segment may be perturbed too (False: the expert always starts the episode; the
    # learner's start manoeuvre is then never labelled, docs/il.md "IL-only parking")
    perturb_first_segment: bool = False
    learner: str | None = None       # checkpoint path: the learner drives perturbed segments
    noise_steer: float = 0.6         # noisy expert: steer offset U(-s, s) per segment (CARLA units)
    noise_throttle: tuple[float, float] = (0.7, 1.3)  # noisy expert: throttle scale per segment
    stride_forward: int = 1          # record every n-th frame while the expert's segment is forward
    stride_reverse: int = 2          # ... in reverse (the expert spends about 3x longer reversing)
    colour_jitter: float = 0.05      # +-j per RGB channel (0..1 units) of the lot's colours
    max_frames: int = 900            # 45 s of sim time
    max_stop_run: int = 0            # > 0: drop recorded stop samples beyond this many in a row
    il_size_px: int = 64
    rng_seed: int = 0                # randomization (colours, DAgger draws, noise), per episode
    workers: int = 1                 # episodes run in this many processes (the dataset is the same)
    progress: bool = True

    def __post_init__(self) -> None:
        bad = [lv for lv in self.levels if lv not in LEVELS]
        if bad or not self.levels:
            raise ILError(f"levels must be among {LEVELS}, got {self.levels}")
        if not 0 <= self.seed_start < self.seed_stop:
            raise ILError(f"bad seed range {self.seed_start}:{self.seed_stop}")
        if any(s not in STARTS for s in self.starts) or not self.starts:
            raise ILError(f"starts must be among {STARTS}, got {self.starts}")
        if not 0.0 <= self.dagger_p <= 1.0:
            raise ILError(f"dagger probability must be in [0, 1], got {self.dagger_p}")
        if min(self.segment_frames, self.stride_forward, self.stride_reverse, self.max_frames, self.workers) < 1:
            raise ILError("segment_frames, strides and max_frames must be >= 1")


@dataclass(frozen=True, kw_only=True)
class EpisodeSummary:
    level: str
    seed: int
    start: str
    outcome: str | None
    frames: int
    samples: int
    perturbed_frames: int

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def parse_seeds(text: str) -> tuple[int, int]:
    """``"A:B"`` -> (A, B), seeds A..B-1; ``"A"`` -> (A, A+1)."""
    try:
        if ":" in text:
            a, b = (int(p) for p in text.split(":", 1))
        else:
            a = int(text)
            b = a + 1
    except ValueError as exc:
        raise ILError(f"seeds must be A:B (integers), got {text!r}") from exc
    if not 0 <= a < b:
        raise ILError(f"seeds must satisfy 0 <= A < B, got {text!r}")
    return a, b


def intent_label(table: ActionTable, throttle: float, brake: float, steer: float, reverse: bool,
                 hand_brake: bool = False) -> int:
    """The class of what the expert MEANS: a command with no brake and some throttle moves.

    :meth:`ActionTable.encode` maps throttle < 0.1 to *stop*; the expert's first frames out of
    a standstill (at the start and at every cusp) ask for only 0.05 m/s (its acceleration
    limit), which would teach the learner to stand still forever where it must move off. So a
    command with ``brake < brake_threshold`` and ``throttle > 0.01`` is labelled as the moving
    class of its gear (IL's only speed is the creep); everything else as ``encode`` says.
    """
    if hand_brake:
        return table.STOP_INDEX
    if table.intends_motion(throttle, brake):
        throttle = max(throttle, table.move_throttle_threshold)
    return table.encode(throttle, brake, steer, reverse)


def _jittered_config(rng: np.random.Generator, jitter: float):
    from twin.config import TwinConfig

    cfg = TwinConfig()
    for section, name in _COLOUR_FIELDS:
        rgba = getattr(getattr(cfg, section), name)
        new = tuple(float(np.clip(c + rng.uniform(-jitter, jitter), 0.0, 1.0)) for c in rgba[:3]) + (rgba[3],)
        cfg = cfg.override(section, **{name: new})
    return cfg


def _rig(frames):
    from keyspace.topics import CAMERAS

    from icoil.perception.calibration import CameraCalibration, RigCalibration

    cams = [frames[n] for n in CAMERAS if n in frames]
    return RigCalibration(cameras=tuple(CameraCalibration(name=f.name, width_px=f.rgb.shape[1], height_px=f.rgb.shape[0],
                                                          K=f.K, T_base_cam=f.T_base_cam) for f in cams))


def _boxes(sim):
    from icoil.co.geometry import Box

    return [Box(x=o.x_m, y=o.y_m, yaw=o.yaw_rad, length_m=o.length_m, width_m=o.width_m, vx=o.vx_mps,
                vy=o.vy_mps, kind=o.kind, id=o.object_id) for o in sim.objects(include_walls=False)]


class _Episode:
    """One demonstration episode (internal): the sim, the expert, the driver schedule."""

    def __init__(self, cfg: CollectConfig, level: str, seed: int, learner, table: ActionTable):
        from twin.scenarios import make_scenario

        from icoil.co.controller import COController, ParkingTask
        from icoil.co.geometry import LotBounds, Pose2D

        self.cfg, self.level, self.seed, self.learner, self.table = cfg, level, seed, learner, table
        self.rng = np.random.default_rng([cfg.rng_seed, LEVELS.index(level), seed])
        self.twin_config = _jittered_config(self.rng, cfg.colour_jitter)
        self.start = cfg.starts[seed % len(cfg.starts)]
        self.scenario = make_scenario(level, seed, start=self.start, config=self.twin_config)
        lot = self.twin_config.lot
        self.goal = tuple(float(v) for v in self.scenario.goal_pose[:3])
        self.task = ParkingTask(goal=Pose2D(x=self.goal[0], y=self.goal[1], yaw=self.goal[2]),
                                lot=LotBounds(x_min=lot.floor_x_min_m, x_max=lot.floor_x_max_m,
                                              y_min=lot.floor_y_min_m, y_max=lot.floor_y_max_m))
        self.expert = COController()
        self.bev = None

    def _il_input(self, sim) -> np.ndarray:
        from icoil.perception.bev import BevTransformer, to_il_input

        frames = sim.render()
        if self.bev is None:
            self.bev = BevTransformer(_rig(frames))
        return to_il_input(self.bev.transform({n: f.rgb for n, f in frames.items()}), self.cfg.il_size_px)

    def run(self) -> tuple[EpisodeSummary, list[dict[str, Any]]]:
        """Drive the episode; returns its summary and its recorded samples (``DatasetWriter.add`` keywords)."""
        from twin.sim import TwinSim
        from twin.vehicle import DriveCommand

        from icoil.il.state import GearMemory, il_state

        cfg, table = self.cfg, self.table
        samples: list[dict[str, Any]] = []
        perturbed = frame = stop_run = 0
        status = None
        perturb, steer_off, thr_scale = False, 0.0, 1.0
        gear = GearMemory(table)
        with TwinSim(self.twin_config) as sim:
            sim.reset(self.scenario)
            while frame < cfg.max_frames:
                if frame % cfg.segment_frames == 0:
                    perturb = (frame > 0 or cfg.perturb_first_segment) and self.rng.random() < cfg.dagger_p
                    steer_off = float(self.rng.uniform(-cfg.noise_steer, cfg.noise_steer))
                    thr_scale = float(self.rng.uniform(*cfg.noise_throttle))
                s = sim.ego_state()
                state = il_state(s.x_m, s.y_m, s.yaw_rad, s.speed_mps, *self.goal, gear.gear)
                cmd, _ = self.expert.step(s.stamp_ns, (s.x_m, s.y_m, s.yaw_rad, s.speed_mps, None),
                                          _boxes(sim), self.task)
                ex = self.expert
                seg_dir = ex.path.segments[ex.segment].direction if ex.path is not None else (-1 if cmd.reverse else 1)
                direction = -1 if seg_dir < 0 else 1
                stride = cfg.stride_reverse if direction < 0 else cfg.stride_forward
                bev = None
                if frame % stride == 0 or (perturb and self.learner is not None):
                    bev = self._il_input(sim)
                if frame % stride == 0:
                    label = intent_label(table, cmd.throttle, cmd.brake, cmd.steer, cmd.reverse, cmd.hand_brake)
                    stop_run = stop_run + 1 if label == table.STOP_INDEX else 0
                    if cfg.max_stop_run <= 0 or stop_run <= cfg.max_stop_run:
                        samples.append(dict(bev=bev, action=label, direction=direction, seed=self.seed,
                                            level=self.level, frame=frame, state=state))
                drive = cmd
                if perturb:
                    perturbed += 1
                    if self.learner is not None:
                        drive = self.learner.predict(bev, state if self.learner.state_dim else None).command
                    elif cmd.brake < table.brake_threshold and not cmd.hand_brake:
                        drive = dataclasses.replace(cmd, steer=float(np.clip(cmd.steer + steer_off, -1, 1)),
                                                    throttle=float(np.clip(cmd.throttle * thr_scale, 0, 1)))
                gear.sent(float(drive.throttle), float(drive.brake), bool(drive.reverse), bool(drive.hand_brake))
                sim.set_command(DriveCommand(throttle=float(drive.throttle), steer=float(drive.steer),
                                             brake=float(drive.brake), hand_brake=bool(drive.hand_brake),
                                             reverse=bool(drive.reverse)))
                status = sim.step()
                frame += 1
                if status.outcome is not None:
                    break
        summary = EpisodeSummary(level=self.level, seed=self.seed, start=self.start,
                                 outcome=status.outcome if status is not None else None, frames=frame,
                                 samples=len(samples), perturbed_frames=perturbed)
        return summary, samples


_WORKER: dict[str, Any] = {}


def _load_learner(cfg: CollectConfig, table: ActionTable):
    if cfg.learner is None:
        return None
    from icoil.il.infer import ILPolicy
    from icoil.il.model import load_checkpoint

    learner = ILPolicy(load_checkpoint(cfg.learner), num_threads=1)
    if learner.action_table.to_dict() != table.to_dict():
        raise ILError(f"learner {cfg.learner} uses another action table than the dataset")
    if learner.spec.hwc != (cfg.il_size_px, cfg.il_size_px, 3):
        raise ILError(f"learner {cfg.learner} takes {learner.spec.hwc}, the dataset records "
                      f"{cfg.il_size_px}x{cfg.il_size_px}x3")
    return learner


def _worker_init(cfg: CollectConfig, table_dict: dict) -> None:
    import torch

    torch.set_num_threads(1)
    table = ActionTable.from_dict(table_dict)
    _WORKER.update(cfg=cfg, table=table, learner=_load_learner(cfg, table))


def _worker_episode(level: str, seed: int):
    w = _WORKER
    return _Episode(w["cfg"], level, seed, w["learner"], w["table"]).run()


def collect(out_dir: str | os.PathLike, config: CollectConfig | None = None,
            action_table: ActionTable | None = None, command: str = "") -> dict[str, Any]:
    """Collect demonstrations into the new dataset directory ``out_dir``; returns its card."""
    from tqdm.auto import tqdm

    cfg = config or CollectConfig()
    table = action_table or ActionTable()
    learner = _load_learner(cfg, table)  # (checked here also when workers load their own)
    episodes = [(lv, s) for s in range(cfg.seed_start, cfg.seed_stop) for lv in cfg.levels]
    meta: dict[str, Any] = {"command": command, "collect_config": _plain(dataclasses.asdict(cfg)),
                            "expert": "icoil.co.COController (ground-truth boxes)",
                            "labels": "intent_label: no brake + throttle > 0.01 -> the gear's moving class",
                            "bev": "BevTransformer(CameraFrame K, T_base_cam) -> to_il_input",
                            "state": "icoil.il.state.il_state: twin ego state, scenario goal, gear of the command driven"}
    summaries: list[EpisodeSummary] = []
    t0 = time.monotonic()
    with DatasetWriter(out_dir, action_table=table, bev_shape=(cfg.il_size_px, cfg.il_size_px, 3), meta=meta) as w:
        bar = tqdm(total=len(episodes), desc="collect", unit="episode", disable=not cfg.progress)

        def done(summary: EpisodeSummary, samples: list[dict[str, Any]]) -> None:
            for sample in samples:
                w.add(**sample)
            summaries.append(summary)
            bar.update(1)
            bar.set_postfix(samples=sum(e.samples for e in summaries), last=summary.outcome)
            _LOG.debug("episode %s/%d: %s, %d samples", summary.level, summary.seed, summary.outcome, summary.samples)

        if cfg.workers <= 1:
            for level, seed in episodes:
                done(*_Episode(cfg, level, seed, learner, table).run())
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            # spawn: each worker starts its own PyBullet and torch (nothing shared from this process)
            with ProcessPoolExecutor(cfg.workers, mp_context=multiprocessing.get_context("spawn"),
                                     initializer=_worker_init, initargs=(cfg, table.to_dict())) as pool:
                # written in episode order, whichever worker finishes first: the dataset is the same
                for fut in [pool.submit(_worker_episode, lv, s) for lv, s in episodes]:
                    done(*fut.result())
        bar.close()
        outcomes: dict[str, int] = {}
        for e in summaries:
            outcomes[str(e.outcome)] = outcomes.get(str(e.outcome), 0) + 1
        w.meta.update({"episode_outcomes": outcomes, "episodes_detail": [e.to_dict() for e in summaries],
                       "collect_wall_s": round(time.monotonic() - t0, 1)})
    from icoil.il.dataset import read_card

    card = read_card(out_dir)
    _LOG.info("collected %d samples (%d forward, %d reverse) from %d episodes in %.0f s", card["num_samples"],
              card["samples_forward"], card["samples_reverse"], len(summaries), time.monotonic() - t0)
    return card


def _plain(d: dict) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}



def stop_run_mask(action: np.ndarray, episode: np.ndarray, frame: np.ndarray, stop_index: int,
                  max_run: int) -> np.ndarray:
    """Bool mask keeping at most ``max_run`` consecutive stop samples per episode (frame order).

    A stuck expert (planning failed, or waiting on a pedestrian that waits on it) brakes for
    hundreds of frames; kept, those samples teach the learner to stand still in odd places.
    The same rule as ``CollectConfig.max_stop_run`` applies while collecting.
    """
    keep = np.ones(action.shape[0], dtype=bool)
    order = np.lexsort((frame, episode))
    run, last_ep = 0, None
    for i in order:
        if episode[i] != last_ep:
            run, last_ep = 0, episode[i]
        run = run + 1 if action[i] == stop_index else 0
        keep[i] = run <= max_run
    return keep


def trim_dataset(src: str | os.PathLike, dst: str | os.PathLike, max_stop_run: int, command: str = "") -> dict[str, Any]:
    """Copy dataset ``src`` to the new ``dst`` without stop runs longer than ``max_stop_run``."""
    from icoil.il.dataset import load_dataset, read_card

    if max_stop_run < 1:
        raise ILError(f"max_stop_run must be >= 1, got {max_stop_run}")
    a = load_dataset(src)
    table = a.action_table
    episode = a.level.astype(np.int64) * (1 << 32) + a.seed.astype(np.int64)
    keep = stop_run_mask(a.action, episode, a.frame, table.STOP_INDEX, max_stop_run)
    meta = {**a.card.get("meta", {}), "trimmed_from": str(src), "trim_command": command,
            "max_stop_run": max_stop_run, "samples_before_trim": len(a)}
    with DatasetWriter(dst, action_table=table, bev_shape=tuple(a.card["bev_shape"]),
                       state_features=a.state_features, meta=meta) as w:
        for i in np.flatnonzero(keep):
            w.add(a.bev[i], action=int(a.action[i]), direction=int(a.direction[i]), seed=int(a.seed[i]),
                  level=int(a.level[i]), frame=int(a.frame[i]), state=a.state[i] if a.state.shape[1] else None)
    _LOG.info("trimmed %s: %d of %d samples kept", src, int(keep.sum()), len(a))
    return read_card(dst)
