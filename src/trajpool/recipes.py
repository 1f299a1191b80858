"""Recipes: the training settings of a benchmark's variants, as files (``configs/<recipe>/``).

A recipe is a folder: ``recipe.toml`` holds what every variant shares and ``<variant>.toml`` one
variant each (the variant's name is the file's stem). A variant's config is TrainConfig's defaults
← ``recipe.toml`` ← ``<variant>.toml`` ← the user's ``key=value`` overrides. ``configs/paper`` is
the paper's recipe (TrainConfig's defaults), ``configs/trajpool`` the demo's. A single TOML file is
a recipe of one variant (its stem), read like ``trajpool train --config``.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from trajpool.config import load_config
from trajpool.errors import TrajpoolError
from trajpool.evaluate.tables import BASELINES, FIVE
from trajpool.models import create_model
from trajpool.train.config import TrainConfig

CONFIGS = Path(__file__).resolve().parents[2] / "configs"  # the repository's, as an editable install finds it
SHARED = "recipe.toml"  # the settings every variant of a folder shares
DEFAULT = "paper"
TABLE_ORDER = (*FIVE, *BASELINES)  # variants are listed (and tabulated) in the order of the paper's tables


@dataclass(frozen=True)
class Recipe:
    """One recipe: a folder of variant files, or a single TOML file (one variant)."""

    name: str
    path: Path

    @property
    def shared(self) -> Path | None:
        """The folder's ``recipe.toml``, if any (a single-file recipe has none)."""
        file = self.path / SHARED
        return file if self.path.is_dir() and file.is_file() else None

    def variants(self) -> tuple[str, ...]:
        """Every variant, in the paper's table order of their models, then by name (other models last)."""
        if not self.path.is_dir():
            return (self.path.stem,)
        names = [p.stem for p in self.path.glob("*.toml") if p.name != SHARED]
        if not names:
            raise TrajpoolError(f"recipe {self.name} ({self.path}): no variant files (<variant>.toml)")

        def key(variant: str) -> tuple[int, str]:
            model = self.config(variant).model
            return (TABLE_ORDER.index(model) if model in TABLE_ORDER else len(TABLE_ORDER), variant)

        return tuple(sorted(names, key=key))

    def file(self, variant: str) -> Path:
        """The file of ``variant``; an unknown one raises with the recipe's variants."""
        if self.path.is_dir():
            file = self.path / f"{variant}.toml"
            known = file.name != SHARED and file.is_file()
        else:
            file, known = self.path, variant == self.path.stem
        if not known:
            raise TrajpoolError(f"recipe {self.name} ({self.path}) has no variant {variant!r}; "
                                f"its variants: {', '.join(self.variants())}")
        return file

    def config(self, variant: str, overrides: Sequence[str] = ()) -> TrainConfig:
        """The validated ``TrainConfig`` of ``variant``: defaults ← recipe.toml ← <variant>.toml ← ``overrides``."""
        base = None
        for file in (self.shared, self.file(variant)):
            if file is not None:
                try:
                    base = load_config(TrainConfig, file, base=base)
                except ValueError as exc:
                    where = "" if str(file) in str(exc) else f" ({file})"
                    raise TrajpoolError(f"recipe {self.name}{where}: {exc}") from None
        try:
            cfg = load_config(TrainConfig, None, list(overrides), base=base)
            cfg.validate()
        except ValueError as exc:
            raise TrajpoolError(f"recipe {self.name}, variant {variant}: {exc}") from None
        return cfg

    def is_baseline(self, variant: str) -> bool:
        """An untrained baseline (cv, cv_raw): evaluated as its model is, once whatever the seeds."""
        return not create_model(self.config(variant).model).trainable

    def digest(self) -> str:
        """8 hex digits of the recipe's settings (comments aside): a changed recipe, another digest."""
        files = [self.path] if not self.path.is_dir() else sorted(self.path.glob("*.toml"))
        settings = {f.name: tomllib.loads(f.read_text()) for f in files}
        return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:8]


def known_recipes() -> list[str]:
    """The recipes under the repository's ``configs/``: its folders that hold TOML files."""
    if not CONFIGS.is_dir():
        return []
    return sorted(d.name for d in CONFIGS.iterdir() if d.is_dir() and any(d.glob("*.toml")))


def find_recipe(recipe: str | Path = DEFAULT) -> Recipe:
    """The recipe named ``recipe`` (a folder of ``configs/``; a name wins over a path), or the folder or
    TOML file at that path."""
    text = str(recipe)
    if text in known_recipes():
        return Recipe(text, CONFIGS / text)
    path = Path(recipe)
    if path.is_dir() or (path.is_file() and path.suffix == ".toml"):
        return Recipe(path.stem if path.is_file() else path.resolve().name, path)
    raise TrajpoolError(f"no recipe {text!r}: neither a recipe of {CONFIGS} (known: "
                        f"{', '.join(known_recipes()) or 'none'}) nor a folder or .toml file")
