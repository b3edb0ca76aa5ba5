"""Policy checkpoints: ``model.safetensors`` + ``config.json`` + ``normalization.json`` (+ tokenizer).

Nothing is ever unpickled. Loading rebuilds the model from ``config.json`` and refuses
weights whose names or shapes do not match it.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from fabrivla_rl.errors import DataError
from fabrivla_rl.policies.fabrivla.config import FabriVLAConfig
from fabrivla_rl.policies.fabrivla.model import FabriVLA

WEIGHTS, CONFIG, NORMS = "model.safetensors", "config.json", "normalization.json"


def save_policy(model: FabriVLA, path: str | Path, extra: dict | None = None) -> Path:
    from safetensors.torch import save_file

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    save_file(state, str(path / WEIGHTS), metadata={"format": "fabrivla-rl/1"})
    model.config.save(path / CONFIG)
    norms = {"action": model.action_norm.state_dict_json(), "state": model.state_norm.state_dict_json()}
    (path / NORMS).write_text(json.dumps(norms | {"extra": extra or {}}, indent=2))
    return path


def _identity(config: FabriVLAConfig) -> dict:
    """The config without what ``train`` derives from its own settings: the training record (later
    checks extend it) and the inference ``frame_crop`` (follows the augmentation, which a resume checks)."""
    return {k: v for k, v in config.to_dict().items() if k not in ("training", "frame_crop")}


def load_policy(path: str | Path, config: FabriVLAConfig | None = None) -> FabriVLA:
    """Rebuild from ``config.json`` (or check it against ``config``) and load the weights."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    from fabrivla_rl.artifacts import resolve

    path = resolve(path)  # a path, or a committed artifact:NAME
    if not (path / WEIGHTS).exists() or not (path / CONFIG).exists():
        raise DataError(f"{path} is not a FabriVLA checkpoint (needs {WEIGHTS} and {CONFIG})")
    saved = FabriVLAConfig.load(path / CONFIG)
    if config is not None and _identity(config) != _identity(saved):
        diff = sorted(k for k, v in _identity(config).items() if _identity(saved).get(k) != v)
        raise DataError(f"checkpoint {path} was saved with another config (differs in: {', '.join(diff)})")
    saved.backbone_path = None  # the weights below hold the backbone
    model = FabriVLA(saved)
    try:
        state = load_file(str(path / WEIGHTS))
    except (SafetensorError, OSError) as err:
        raise DataError(f"corrupt checkpoint weights {path / WEIGHTS}: {err}") from err
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(state) & set(expected) if state[k].shape != expected[k].shape)
    if missing or unexpected or wrong:
        raise DataError(
            f"checkpoint {path} does not match its config: {len(missing)} missing, "
            f"{len(unexpected)} unexpected, {len(wrong)} mis-shaped tensors (e.g. {(missing + unexpected + wrong)[:3]})"
        )
    model.load_state_dict(state)
    return model.eval()


def count_parameters(model: FabriVLA) -> dict[str, int]:
    """Parameter count by part (works on the meta device)."""
    backbone = model.backbone.model
    parts = {
        "vision encoder": backbone.vision_tower,
        "projector": backbone.multi_modal_projector,
        "text embeddings": backbone.language_model.embed_tokens,
        f"text layers (x{len(backbone.language_model.layers)})": backbone.language_model.layers,
        "text final norm (unused)": backbone.language_model.norm,
        "fusion W": model.fusion,
        "head": model.head,
    }
    counts = {name: sum(p.numel() for p in module.parameters()) for name, module in parts.items()}
    counts["total"] = sum(p.numel() for p in model.parameters())
    return counts


def checkpoint_fingerprint(path: str | Path, n_exec: int) -> str:
    """The identity of a checkpoint as queried at H_e = ``n_exec``: a digest of its config,
    normalisation statistics and weights. JCAC calibrations record it and refuse others."""
    path = Path(path)
    h = hashlib.sha256()
    for name in (CONFIG, NORMS, WEIGHTS):
        try:
            h.update(name.encode() + b"\0" + (path / name).read_bytes())
        except OSError as err:
            raise DataError(f"{path} is not a complete FabriVLA checkpoint: {err}") from err
    return f"fabrivla:{h.hexdigest()[:16]}:n_exec={int(n_exec)}"
