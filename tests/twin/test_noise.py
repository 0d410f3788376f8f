"""Image and box noise: seeded, changing what they should and nothing else."""

import numpy as np

from twin.config import BoxNoiseConfig, ImageNoiseConfig, LotConfig
from twin.noise import FALSE_DETECTION, apply_box_noise, apply_image_noise, frame_rng
from twin.obstacles import ObjectState

BOXES = [ObjectState(object_id=i, kind="parked_car", x_m=0.5 * i, y_m=-0.5, z_m=0.06, yaw_rad=1.57, length_m=0.46,
                     width_m=0.29, height_m=0.12) for i in range(1, 6)]


def test_image_noise_is_seeded_and_bounded():
    img = np.full((40, 50, 3), 128, np.uint8)
    a = apply_image_noise(img, frame_rng(1, 10, 3), ImageNoiseConfig())
    b = apply_image_noise(img, frame_rng(1, 10, 3), ImageNoiseConfig())
    c = apply_image_noise(img, frame_rng(1, 10, 4), ImageNoiseConfig())
    assert a.dtype == np.uint8 and a.shape == img.shape
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    diff = a.astype(float) - 128
    assert 2.0 < diff.std() < 15.0 and abs(diff.mean()) < 40


def test_zero_image_noise_is_identity():
    img = np.random.default_rng(0).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    quiet = ImageNoiseConfig(gaussian_sigma=0, blur_probability=0, brightness_max_delta=0, colour_shift_max=0)
    assert np.array_equal(apply_image_noise(img, frame_rng(0, 0, 0), quiet), img)


def test_box_noise_jitters_misses_and_invents():
    cfg, lot = BoxNoiseConfig(), LotConfig()
    runs = [apply_box_noise(BOXES, frame_rng(2, 11, k), cfg, lot) for k in range(400)]
    true = [[b for b in r if b.kind != FALSE_DETECTION] for r in runs]
    false = [[b for b in r if b.kind == FALSE_DETECTION] for r in runs]
    miss_rate = 1 - sum(map(len, true)) / (len(BOXES) * len(runs))
    assert abs(miss_rate - cfg.miss_probability) < 0.04
    assert abs(np.mean([len(f) for f in false]) - cfg.false_rate_per_frame) < 0.08
    dx = np.array([b.x_m - BOXES[b.object_id - 1].x_m for r in true for b in r])
    assert abs(dx.std() - cfg.centre_sigma_m) < 0.005
    for f in (b for r in false for b in r):
        assert lot.floor_x_min_m <= f.x_m <= lot.floor_x_max_m
    assert apply_box_noise(BOXES, frame_rng(2, 11, 0), cfg, lot) == runs[0]
