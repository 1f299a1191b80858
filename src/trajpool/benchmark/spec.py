"""What decides a benchmark's numbers: ``BenchmarkSpec``, and each variant's ``TrainConfig`` from its
recipe (``trajpool.recipes``), the spec's budget and its overrides."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal, Sequence

from trajpool.benchmark.layout import run_dir
from trajpool.errors import TrajpoolError
from trajpool.features import REPRESENTATIONS
from trajpool.models import create_model
from trajpool.recipes import DEFAULT, Recipe, find_recipe
from trajpool.train.config import TrainConfig, split_epochs


@dataclass(frozen=True)
class BenchmarkSpec:
    """Everything that decides a benchmark's numbers (plain data; the CLI and the demo build one)."""

    data: str
    out: str
    recipe: str = DEFAULT  # a recipe's name (configs/<name>/) or a folder or TOML file (``trajpool.recipes``)
    variants: tuple[str, ...] = ()  # variants of the recipe; () = all of them (filled in)
    seeds: tuple[int, ...] = (0,)
    seed_dirs: bool = False  # runs/<variant>/seed<k>/ (``--seeds``) instead of runs/<variant>/ (``--seed``)
    epochs: int | None = None  # per model, split MSE:NLL 5:3 (None: the recipe's 8)
    max_steps: int | None = None
    stride: int = 1  # training sample stride
    eval_stride: int = 1  # keep samples of the test split thinned by this (lane changes: all)
    device: str = "cpu"
    threads: int | None = None
    overrides: tuple[str, ...] = ()  # TrainConfig key=value for every model; SCOPE:key=value for some
    # (``scoped_overrides``)
    test_data: tuple[str, ...] = ()  # other prepared datasets, evaluated but never trained on (cross/<name>/)
    bootstrap: int = 1000  # bootstrap resamples of the intervals and the paired tests
    ci_seed: int = 0
    ensemble: bool = False  # also evaluate each trained variant's seeds as one deep ensemble (<variant>_ens<N>)
    on_stale: Literal["refuse", "rebuild"] = "refuse"
    command: str = field(default="(python API)", compare=False)

    def __post_init__(self) -> None:
        known = self.resolved_recipe.variants()
        if not self.variants:
            object.__setattr__(self, "variants", known)  # frozen: filled in once, as if given
        unknown = [v for v in self.variants if v not in known]
        if unknown:
            raise TrajpoolError(f"unknown variant(s) {', '.join(unknown)} of recipe {self.recipe}; "
                                f"valid: {', '.join(known)}")
        if not self.seeds:
            raise TrajpoolError("give at least one training seed")
        if len(set(self.seeds)) != len(self.seeds):
            raise TrajpoolError(f"training seeds repeat: {list(self.seeds)}")
        if self.eval_stride < 1 or self.stride < 1:
            raise TrajpoolError("strides must be ≥ 1")
        if len(self.seeds) > 1 and not self.seed_dirs:
            raise TrajpoolError("several seeds need one run folder each (seed_dirs=True)")
        if self.ensemble and len(self.seeds) < 2:
            raise TrajpoolError("an ensemble needs at least 2 training seeds (--seeds 0,1,2)")

    @cached_property
    def resolved_recipe(self) -> Recipe:
        """The recipe's files (not a field: ``asdict`` and ``benchmark.json`` hold ``recipe`` as given)."""
        return find_recipe(self.recipe)


def scoped_overrides(overrides: Sequence[str], variant: str, representation: str,
                     variants: Sequence[str]) -> list[str]:
    """The overrides that apply to ``variant``: ``key=value`` applies to every variant,
    ``SCOPE:key=value`` only to those named in the comma-separated SCOPE, by variant name (``csp``) or
    by representation (``cartesian``, ``polar``, ``polar_vr``): e.g. ``cartesian:frame=moving``, an
    input option that only Cartesian models have. ``variants``: the names a scope may give (the recipe's)."""
    out = []
    for item in overrides:
        key = item.split("=", 1)[0]
        if ":" not in key:
            out.append(item)
            continue
        scope, setting = item.split(":", 1)
        names = {s.strip() for s in scope.split(",") if s.strip()}
        unknown = names - set(variants) - set(REPRESENTATIONS)
        if unknown:
            raise TrajpoolError(f"override {item!r}: unknown scope {', '.join(sorted(unknown))}; a scope names "
                                f"variants ({', '.join(variants)}) or representations ({', '.join(REPRESENTATIONS)})")
        if variant in names or representation in names:
            out.append(setting)
    return out


def variant_config(spec: BenchmarkSpec, variant: str, seed: int) -> TrainConfig:
    """The ``TrainConfig`` of one variant and seed: its recipe's files, the spec's budget and overrides."""
    recipe = spec.resolved_recipe
    representation = create_model(recipe.config(variant).model).representation
    over = [f"data={spec.data}", f"out={run_dir(spec, variant, seed)}", f"seed={seed}", f"stride={spec.stride}",
            f"device={spec.device}"] + scoped_overrides(spec.overrides, variant, representation, recipe.variants())
    if spec.max_steps is not None:
        over.append(f"max_steps={spec.max_steps}")
    if spec.threads is not None:
        over.append(f"threads={spec.threads}")
    if spec.epochs is not None:
        mse, nll = split_epochs(spec.epochs)
        over += [f"mse_epochs={mse}", f"nll_epochs={nll}"]
    return recipe.config(variant, over)
