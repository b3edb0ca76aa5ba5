"""Training-time image augmentation: ranges, reproducibility, and what a checkpoint records."""

import json
from pathlib import Path

import pytest
import torch

from fabrivla_rl.policies.fabrivla.augmentation import RECIPE, Augmentation


def _gens(n, offset=0):
    return [torch.Generator().manual_seed(offset + i) for i in range(n)]


def _frames(n=8, value=None):
    g = torch.Generator().manual_seed(0)
    frames = torch.randint(20, 150, (n, 2, 3, 28, 28), generator=g, dtype=torch.uint8)
    return frames if value is None else torch.full_like(frames, value)


def test_zero_ranges_and_a_full_crop_leave_frames_unchanged():
    frames = _frames()
    none = Augmentation(crop=1.0, brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0)
    assert torch.equal(none(frames, _gens(8)), frames)


def test_parameters_are_a_function_of_the_generators_only():
    frames, aug = _frames(), Augmentation()
    assert torch.equal(aug(frames, _gens(8)), aug(frames, _gens(8)))
    assert not torch.equal(aug(frames, _gens(8)), aug(frames, _gens(8, offset=100)))


def test_brightness_factors_cover_the_recipe_range_and_stay_inside_it():
    # a flat grey image below 255 / 1.3 never clips, so the output/input ratio is the drawn factor
    frames = _frames(n=200, value=100)
    out = Augmentation(crop=1.0, contrast=0.0, saturation=0.0, hue=0.0)(frames, _gens(200)).float()
    ratio = out.mean((2, 3, 4)) / 100  # per image and view
    assert ratio.min() >= 0.7 - 0.01 and ratio.max() <= 1.3 + 0.01
    # 400 uniform draws: P(none below 0.75) = (1 - 0.05 / 0.6)^400 < 1e-15
    assert ratio.min() < 0.75 and ratio.max() > 1.25


def test_random_crop_moves_the_content_by_at_most_the_margin():
    frames = torch.zeros(64, 1, 3, 28, 28, dtype=torch.uint8)
    frames[..., 14, 14] = 255  # one bright pixel at the centre
    out = Augmentation(brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0)(frames, _gens(64)).float()
    peak = out[:, 0, 0].flatten(1).argmax(1)
    rows, cols = peak // 28, peak % 28
    # a 0.95 window anywhere inside the frame shifts the centre by at most 0.05 * 28 / 2 px (+1 for rounding)
    assert (rows - 14).abs().max() <= 2 and (cols - 14).abs().max() <= 2
    assert len(set(zip(rows.tolist(), cols.tolist()))) > 1  # and it does move


def test_inference_sees_the_centre_window_of_the_training_crops():
    from fabrivla_rl.policies.fabrivla.processor import preprocess_images

    frames = torch.randint(0, 256, (6, 1, 3, 28, 28), dtype=torch.uint8)
    crops = Augmentation(brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0)(frames, _gens(6))
    centre = preprocess_images(frames.flatten(0, 1), 28, crop=0.95)
    trained = preprocess_images(crops.flatten(0, 1), 28)
    whole = preprocess_images(frames.flatten(0, 1), 28)
    # the centre window is the mean of the training windows: nearer them than the whole frame is
    assert (centre - trained).abs().mean() < 0.8 * (whole - trained).abs().mean()
    assert not torch.equal(centre, whole)


def test_bad_ranges_are_refused():
    from fabrivla_rl.errors import ConfigurationError

    with pytest.raises(ConfigurationError):
        Augmentation(crop=0.0)
    with pytest.raises(ConfigurationError):
        Augmentation(hue=0.7)


@pytest.mark.parametrize("augment", [True, False])
def test_training_records_the_augmentation_and_the_steps_curve(demo_root, tmp_path, augment):
    from fabrivla_rl.cli import main
    from fabrivla_rl.policies.fabrivla.evaluation import CURVE_STEPS

    out = tmp_path / "run"
    args = [
        "train",
        "--config",
        "tiny",
        "--data",
        str(demo_root),
        "--out",
        str(out),
        "--batch-size",
        "4",
        "--steps",
        "2",
        "--no-progress",
        "--heldout",
        str(demo_root),
    ]
    assert main(args + ([] if augment else ["--no-augment"])) == 0
    config = json.loads((out / "checkpoint" / "config.json").read_text())
    training = config["training"]
    assert config["frame_crop"] == (0.95 if augment else 1.0)  # inference sees the crops' mean view
    assert training["padded_steps"] == "hold"
    assert (training["augmentation"]["recipe"] == RECIPE) if augment else training["augmentation"] is None
    validation = training["validation"]
    assert validation["euler_steps"] == 10  # the tiny config's N
    # relative to the checkpoint: its fingerprint digests this file and must not name the machine
    assert not Path(validation["heldout"]).is_absolute()
    assert (out / "checkpoint" / validation["heldout"]).resolve() == Path(demo_root).resolve()
    assert {str(n) for n in CURVE_STEPS} <= set(validation["prefix_mae_by_n"])
    assert all(0 <= v <= 1 for v in validation["raw_beyond_by_n"].values())
    record = json.loads((out / "train.json").read_text())
    assert record["steps_curve"]["50"]["prefix_mae"] == validation["prefix_mae_by_n"]["50"]
