"""Which tokenizer a config uses, and where it is saved.

``word``: the offline word-level vocabulary of :func:`~.processor.word_tokenizer` (small
and tiny configs). ``checkpoint``: the tokenizer files of the local InternVL checkpoint.
Trained policies keep theirs in ``<checkpoint>/tokenizer``.
"""

from __future__ import annotations

from pathlib import Path

from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.policies.fabrivla.config import FabriVLAConfig
from fabrivla_rl.policies.fabrivla.processor import word_tokenizer


def make_tokenizer(config: FabriVLAConfig):
    if config.tokenizer == "word":
        return word_tokenizer(int(config.backbone["text_config"]["vocab_size"]), config.suite)
    if config.tokenizer == "checkpoint":
        if not config.backbone_path:
            raise ConfigurationError(
                "this config reads its tokenizer from a checkpoint: set backbone to its directory",
                settings=("backbone",),
            )
        return load_tokenizer(Path(config.backbone_path))
    raise ConfigurationError(f"unknown tokenizer kind {config.tokenizer!r}")


def load_tokenizer(path: Path):
    from transformers import AutoTokenizer

    try:
        return AutoTokenizer.from_pretrained(str(path), local_files_only=True)
    except (OSError, ValueError) as err:
        raise DataError(f"no usable tokenizer in {path}: {err}") from err
