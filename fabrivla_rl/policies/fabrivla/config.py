"""FabriVLA configuration: a plain, JSON-serialisable object kept apart from the modules.

Three presets: ``paper`` (InternVL3.5-1B dimensions, M=14, m=6, L=8, H=50, D=24),
``small`` (trainable on a CPU in minutes; small vision and text towers built from
scratch with the same classes) and ``tiny`` (tests).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from fabrivla_rl.data.atomic import LEGACY_PRESET
from fabrivla_rl.envs.suite import DEFAULT_SUITE
from fabrivla_rl.errors import ConfigurationError, DataError


@dataclass
class HeadConfig:
    """The flow-matching action head (§3.3). ``ffn_mult`` and the widths are design values,
    not tuned to reach a parameter total."""

    blocks: int = 8  # L
    heads: int = 16
    ffn_mult: int = 4  # FFN hidden width = ffn_mult * e
    horizon: int = 50  # H
    action_dim: int = 24  # D (padded)
    embodiments: int = 3  # 0: Meta-World (d=4), 1: Unitree D1-T (d=7), 2: Franka Panda / LIBERO (d=7)
    time_scale: float = 1000.0  # t in [0, 1] is scaled before the sinusoidal encoding
    gated_self_attention: bool = True  # False: blocks without the λ-gated self-attention path (§5.4 ablation)
    #: What the head's output means (:data:`~fabrivla_rl.policies.fabrivla.parameterisation.PREDICTIONS`): "velocity"
    #: (the paper: v directly) or "clean" (the clean chunk â, with v = (â − x) / (1 − t): an exact
    #: per-entry restoring term, the fix of the diverging N-step integration; see docs/policies_v2.md)
    prediction: str = "velocity"
    #: With ``prediction="clean"``: â = B · tanh(output / B), a clean chunk bounded by B in normalised
    #: units (the actions' range is [−1, 1]); None: unbounded. DDPM's ``clip_sample`` for x₀ predictions,
    #: made smooth so the loss still has a gradient there (see docs/policies_v2.md)
    clean_bound: float | None = None


@dataclass
class FabriVLAConfig:
    """Everything needed to rebuild a policy; saved as ``config.json`` beside the weights."""

    backbone: dict = field(default_factory=dict)  # an InternVLConfig as a dict (HF layout)
    kept_layers: int = 14  # M: language-model layers kept
    shallow_layer: int = 6  # m: tapped and fused with layer M
    fusion: bool = True
    head: HeadConfig = field(default_factory=HeadConfig)
    suite: str = DEFAULT_SUITE  # the suite it is trained for (its instructions, embodiment and cameras)
    embodiment: int = 0  # the suite's embodiment index in the head
    valid_action_dims: int = 4  # d
    state_dim: int = 4  # valid state dims before padding to D
    n_exec: int = 5  # H_e
    euler_steps: int = 50  # N
    cameras: tuple[str, ...] = ("corner2",)
    #: The centre fraction of each frame side the policy sees, resized back (the mean view of a training
    #: random crop: what diffusion policy / UMI do at evaluation); 1: the whole frame (checkpoints before it)
    frame_crop: float = 1.0
    render_preset: str = LEGACY_PRESET  # the frames it was trained on (checkpoints without the field: legacy)
    tokenizer: str = "word"  # "word": offline word-level vocabulary; "checkpoint": from the backbone dir
    backbone_path: str | None = None  # a local HF InternVL checkpoint directory
    #: How it was trained and validated (padded-step rule, augmentation, the held-out error by N and the N
    #: it was validated at); written by ``train``, informational (checkpoints without it: not recorded)
    training: dict = field(default_factory=dict)

    def __post_init__(self):
        if isinstance(self.head, dict):
            self.head = HeadConfig(**self.head)
        if self.head.prediction not in ("velocity", "clean"):
            raise ConfigurationError(f"head prediction {self.head.prediction!r}: use velocity or clean")
        if self.head.clean_bound is not None and (self.head.prediction != "clean" or not self.head.clean_bound >= 1.0):
            raise ConfigurationError(
                f"clean_bound {self.head.clean_bound}: needs prediction 'clean' and a bound >= 1 "
                "(the actions' normalised range is [-1, 1])"
            )
        self.cameras = tuple(self.cameras)
        if not 0 < self.frame_crop <= 1:
            raise ConfigurationError(f"frame_crop must be in (0, 1], got {self.frame_crop}")
        if not 1 <= self.shallow_layer < self.kept_layers:
            raise ConfigurationError(f"need 1 <= m < M, got m={self.shallow_layer}, M={self.kept_layers}")
        if not 1 <= self.n_exec <= self.head.horizon:
            raise ConfigurationError(f"H_e={self.n_exec} must be in 1..H={self.head.horizon}")
        if max(self.valid_action_dims, self.state_dim) > self.head.action_dim:
            raise ConfigurationError("valid action/state dims exceed the padded width D")
        if not 0 <= self.embodiment < self.head.embodiments:
            raise ConfigurationError(
                f"embodiment index {self.embodiment} needs a head with more than "
                f"{self.head.embodiments} embodiments (this checkpoint predates it)"
            )

    @property
    def width(self) -> int:
        """e: the backbone's text width, shared by the fusion and the head."""
        return int(self.backbone["text_config"]["hidden_size"])

    def to_dict(self) -> dict:
        return asdict(self)

    def save(self, path: Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2, sort_keys=True))

    @classmethod
    def load(cls, path: Path) -> FabriVLAConfig:
        try:
            raw = json.loads(Path(path).read_text())
        except (OSError, ValueError) as err:
            raise DataError(f"cannot read policy config {path}: {err}") from err
        known = {f.name for f in fields(cls)}
        unknown = set(raw) - known
        if unknown:
            raise DataError(f"policy config {path} has unknown fields {sorted(unknown)}")
        return cls(**raw)


def _backbone(vision: dict, text: dict, image_token_id: int) -> dict:
    return {
        "model_type": "internvl",
        "vision_config": {"model_type": "internvl_vision", **vision},
        "text_config": {"model_type": "qwen3", **text},
        "image_token_id": image_token_id,
        "downsample_ratio": 0.5,
        "projector_hidden_act": "gelu",
        "vision_feature_layer": -1,
        "vision_feature_select_strategy": "default",
    }


def paper_config(backbone_path: str | None = None) -> FabriVLAConfig:
    """InternVL3.5-1B: InternViT-300M (448², patch 14) + Qwen3-0.6B text (e = 1024)."""
    vision = dict(
        hidden_size=1024,
        num_hidden_layers=24,
        num_attention_heads=16,
        intermediate_size=4096,
        image_size=[448, 448],
        patch_size=[14, 14],
        norm_type="layer_norm",
        use_qk_norm=False,
    )
    text = dict(
        hidden_size=1024,
        num_hidden_layers=28,
        num_attention_heads=16,
        num_key_value_heads=8,
        head_dim=128,
        intermediate_size=3072,
        vocab_size=151936,
        max_position_embeddings=40960,
        rms_norm_eps=1e-6,
        rope_theta=1_000_000.0,
        tie_word_embeddings=True,
    )
    return FabriVLAConfig(
        backbone=_backbone(vision, text, image_token_id=151667),
        kept_layers=14,
        shallow_layer=6,
        head=HeadConfig(blocks=8, heads=16, ffn_mult=4, horizon=50, action_dim=24),
        tokenizer="checkpoint",
        backbone_path=backbone_path,
    )


def small_config() -> FabriVLAConfig:
    """Small towers of the same classes: trains on 2 CPU cores in minutes.

    H = 16 rather than 50: the pooling projection R^{He} -> R^e must carry the H·d valid
    velocity entries through width e, and at e = 128 the paper's H·d = 200 would not fit
    (a trial with H = 50 trained to a held-out prefix error above the mean-chunk baseline).
    """
    vision = dict(
        hidden_size=64,
        num_hidden_layers=2,
        num_attention_heads=2,
        intermediate_size=128,
        image_size=[112, 112],
        patch_size=[14, 14],
    )
    text = dict(
        hidden_size=128,
        num_hidden_layers=4,
        num_attention_heads=4,
        num_key_value_heads=2,
        head_dim=32,
        intermediate_size=256,
        vocab_size=256,
        max_position_embeddings=512,
    )
    return FabriVLAConfig(
        backbone=_backbone(vision, text, image_token_id=3),
        kept_layers=4,
        shallow_layer=2,
        head=HeadConfig(blocks=4, heads=4, ffn_mult=4, horizon=16, action_dim=24),
    )


def tiny_config() -> FabriVLAConfig:
    """For tests: one-layer vision tower, 3-layer text tower, 2-block head."""
    vision = dict(
        hidden_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=64,
        image_size=[28, 28],
        patch_size=[14, 14],
    )
    text = dict(
        hidden_size=64,
        num_hidden_layers=3,
        num_attention_heads=2,
        num_key_value_heads=1,
        head_dim=32,
        intermediate_size=128,
        vocab_size=256,
        max_position_embeddings=256,
    )
    return FabriVLAConfig(
        backbone=_backbone(vision, text, image_token_id=3),
        kept_layers=3,
        shallow_layer=1,
        head=HeadConfig(blocks=2, heads=2, ffn_mult=2, horizon=8, action_dim=24),
        n_exec=3,
        euler_steps=10,
    )


PRESETS = {"paper": paper_config, "small": small_config, "tiny": tiny_config}


#: The head's embodiment-embedding slot of each robot (by :class:`~fabrivla_rl.envs.suite.Embodiment` name).
#: A FabriVLA detail, so it lives here rather than in the suites; a new robot registers its slot
#: (:func:`register_embodiment`): a free one below ``HeadConfig.embodiments``, or that of a robot
#: with the same action layout.
EMBODIMENT_SLOTS: dict[str, int] = {"sawyer": 0, "unitree-d1t": 1, "franka-panda": 2, "franka-panda (ManiSkill3)": 2}


def register_embodiment(robot: str, slot: int) -> None:
    """Give the robot ``robot`` (an ``Embodiment.name``) the head's embodiment slot ``slot``."""
    if not 0 <= slot < HeadConfig.embodiments:
        raise ConfigurationError(f"embodiment slot {slot}: the head has slots 0..{HeadConfig.embodiments - 1}")
    EMBODIMENT_SLOTS[robot] = slot


def embodiment_slot(robot: str) -> int:
    """The head's embodiment slot of the robot ``robot``."""
    if robot not in EMBODIMENT_SLOTS:
        raise ConfigurationError(
            f"FabriVLA has no embodiment slot for the robot '{robot}'; give it one with "
            "fabrivla_rl.policies.fabrivla.config.register_embodiment(robot, slot)"
        )
    return EMBODIMENT_SLOTS[robot]


def for_suite(config: FabriVLAConfig, suite) -> FabriVLAConfig:
    """``config`` adapted to a suite: its embodiment index, action and state widths, H_e and cameras."""
    from fabrivla_rl.envs.suite import get_suite

    table = get_suite(suite)
    body = table.embodiment
    # the preset's H_e was chosen for its own suite; another suite brings its default (within H)
    n_exec = config.n_exec if suite == config.suite else min(body.n_exec, config.head.horizon)
    return preset_from(
        config,
        suite=suite,
        embodiment=embodiment_slot(body.name),
        valid_action_dims=body.action_dim,
        state_dim=body.state_dim,
        n_exec=n_exec,
        cameras=tuple(table.cameras),
    )


def preset_from(config: FabriVLAConfig, **overrides) -> FabriVLAConfig:
    for key, value in overrides.items():
        setattr(config, key, value)
    config.__post_init__()
    return config


def preset(name: str, **overrides) -> FabriVLAConfig:
    if name not in PRESETS:
        raise ConfigurationError(f"unknown config '{name}'; choose one of {', '.join(PRESETS)}")
    config = PRESETS[name]()
    for key, value in overrides.items():
        setattr(config, key, value)
    config.__post_init__()
    return config
