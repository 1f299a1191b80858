"""The shared Registry and config loader: loud failures, typed overrides."""

from dataclasses import dataclass, field

import pytest

from trajpool.config import load_config
from trajpool.registry import Registry


def test_registry_duplicate_and_unknown_names_raise():
    reg: Registry[int] = Registry("widget")
    reg.register("a", 1)

    @reg.register("b")
    def b():  # noqa: D401
        return 2

    assert reg.get("a") == 1 and reg.get("b")() == 2
    assert reg.names() == ["a", "b"]
    with pytest.raises(ValueError, match="already registered"):
        reg.register("a", 3)
    with pytest.raises(KeyError, match="valid names: a, b"):
        reg.get("c")


@dataclass(frozen=True)
class Inner:
    size: int = 64
    act: str = "leaky"


@dataclass(frozen=True)
class Outer:
    lr: float = 1e-3
    flag: bool = False
    names: tuple[str, ...] = ("x",)
    inner: Inner = field(default_factory=Inner)
    maybe: int | None = None


def test_load_config_file_and_overrides(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('lr = 0.01\n[inner]\nsize = 32\n')
    cfg = load_config(Outer, path, ["inner.act=relu", "flag=true", "names=a,b", "maybe=3"])
    assert cfg == Outer(lr=0.01, flag=True, names=("a", "b"), inner=Inner(size=32, act="relu"), maybe=3)
    assert load_config(Outer, None, ["maybe=none"]).maybe is None


def test_load_config_rejects_unknown_and_badly_typed_keys(tmp_path):
    with pytest.raises(ValueError, match="unknown config key"):
        load_config(Outer, None, ["inner.nope=1"])
    with pytest.raises(ValueError, match="expected an integer"):
        load_config(Outer, None, ["inner.size=1.5"])
    with pytest.raises(ValueError, match="not of the form"):
        load_config(Outer, None, ["lr"])
    bad = tmp_path / "bad.toml"
    bad.write_text("lr = = 1")
    with pytest.raises(ValueError, match="invalid TOML"):
        load_config(Outer, bad)
