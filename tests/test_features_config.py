"""Feature settings have one home: ``trajpool.features.FeatureConfig``, nested in the training config as
``TrainConfig.features`` (``features.d_lat=4``), with the flat keys of older configs (``d_lat=4``) read
as aliases in overrides, TOML files and stored config dicts."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from trajpool.features import FEATURE_KEYS, MODEL_KEYS, OPTION_KEYS, FeatureConfig, feature_config_for
from trajpool.train.config import TrainConfig, load_train_config, to_toml

FLAT = [("d_lat", "4", 4.0), ("d_lon", "20.5", 20.5), ("frame", "moving", "moving")]


def test_feature_config_has_one_definition() -> None:
    import trajpool.data.batch
    import trajpool.evaluate.evaluate
    import trajpool.features
    import trajpool.predict

    assert trajpool.data.batch.FeatureConfig is trajpool.features.FeatureConfig
    assert trajpool.evaluate.evaluate.feature_config_for is trajpool.features.feature_config_for
    assert FEATURE_KEYS == tuple(f.name for f in dataclasses.fields(FeatureConfig))
    assert set(OPTION_KEYS) | set(MODEL_KEYS) == set(FEATURE_KEYS) and not set(OPTION_KEYS) & set(MODEL_KEYS)
    src = Path(trajpool.features.__file__).parents[1]
    defined = [p for p in src.rglob("*.py") if "class FeatureConfig" in p.read_text()
               or "FEATURE_KEYS = " in p.read_text()]
    assert defined == [src / "features" / "__init__.py"]


def test_one_default_distance_for_features_and_datasets() -> None:
    from trajpool.constants import D_LAT, D_LON
    from trajpool.data.build import PrepareConfig

    assert (FeatureConfig().d_lat, FeatureConfig().d_lon) == (D_LAT, D_LON) == (5.49, 27.432)
    assert (PrepareConfig().d_lat, PrepareConfig().d_lon) == (D_LAT, D_LON)
    assert TrainConfig().features == FeatureConfig()


def test_literal_choices_are_validated() -> None:
    with pytest.raises(ValueError, match="FeatureConfig.frame='rotating'; valid: fixed, moving"):
        FeatureConfig(frame="rotating")
    assert FeatureConfig.from_mapping({"d_lat": 4.0, "unknown": 1, "frame": None}) == FeatureConfig(d_lat=4.0)


def test_nested_override() -> None:
    cfg = load_train_config(None, ["features.d_lat=4", "features.frame=moving"])
    assert cfg.features == FeatureConfig(d_lat=4.0, frame="moving")
    with pytest.raises(ValueError, match="features.nope"):
        load_train_config(None, ["features.nope=1"])
    with pytest.raises(ValueError, match="features.frame"):
        load_train_config(None, ["features.frame=rotating"])


@pytest.mark.parametrize(("key", "value", "want"), FLAT)
def test_each_flat_key_is_an_alias(key: str, value: str, want, tmp_path: Path) -> None:
    assert getattr(load_train_config(None, [f"{key}={value}"]).features, key) == want  # command line
    toml = tmp_path / "flat.toml"
    toml.write_text(f'{key} = {value if key.startswith("d_") else repr(value)}\n'.replace("'", '"'))
    assert getattr(load_train_config(str(toml)).features, key) == want  # TOML file
    assert getattr(TrainConfig.from_dict({key: want}).features, key) == want  # a stored config dict


def test_layers_keep_their_order_and_a_key_given_twice_is_refused(tmp_path: Path) -> None:
    flat = tmp_path / "flat.toml"
    flat.write_text("d_lat = 4.0\n")
    assert load_train_config(str(flat), ["features.d_lat=3"]).features.d_lat == 3.0  # override after file
    nested = tmp_path / "nested.toml"
    nested.write_text("[features]\nd_lat = 4.0\n")
    assert load_train_config(str(nested), ["d_lat=3"]).features.d_lat == 3.0
    both = tmp_path / "both.toml"
    both.write_text("d_lat = 4.0\n[features]\nd_lat = 3.0\n")
    with pytest.raises(ValueError, match="give it once"):
        load_train_config(str(both))


def test_an_old_flat_config_dict_loads() -> None:
    """The ``config`` of a checkpoint (or config.json's ``train``) written before the nesting."""
    old = dataclasses.asdict(TrainConfig(model="polar", lr=5e-4))
    old.pop("features")
    old.update(angle_encoding="raw", vr="paper", d_lat=4.0, d_lon=27.432)  # and no frame: older still
    cfg = TrainConfig.from_dict(old)
    assert cfg.model == "polar" and cfg.lr == 5e-4
    assert cfg.features == FeatureConfig(d_lat=4.0)
    assert TrainConfig.from_dict(dataclasses.asdict(cfg)) == cfg  # the nested layout round-trips


def test_a_stored_config_of_before_the_pruning_loads_and_one_that_used_a_removed_option_is_refused() -> None:
    """A run's config.json of the last commit with the removed options: every one at its neutral value
    (dropped), the model arguments a dict of strings, maneuvers and neighbourhood top-level."""
    from trajpool.removed import LAST_COMMIT, TRAIN_REMOVED

    old = {"data": "D", "model": "csp", "maneuvers": True, "neighbourhood": None, "out": "R",
           "model_args": {"anchor": "speed", "lane_context": "true"}, "lr": 0.003,
           "features": {"representation": "cartesian", "neighbourhood": "grid", "angle_encoding": "raw",
                        "vr": "paper", "d_lat": 5.49, "d_lon": 27.432, "frame": "moving", "lane_context": True},
           **TRAIN_REMOVED}
    cfg = TrainConfig.from_dict(old)
    assert cfg.model_args.maneuvers is True and cfg.model_args.anchor == "speed" and cfg.model_args.lane_context
    assert cfg.features.frame == "moving" and cfg.lr == 0.003
    for key, value in (("ema_decay", 0.995), ("maneuver_loss", "weighted"), ("augment_mirror", 0.5)):
        with pytest.raises(ValueError, match=rf"{key}=.*removed.*{LAST_COMMIT}"):
            TrainConfig.from_dict({**old, key: value})
        with pytest.raises(ValueError, match=rf"{key}=.*removed"):
            load_train_config(None, [f"{key}={value}"])  # on the command line too
    with pytest.raises(ValueError, match=rf"features.vr='range_rate'.*removed.*{LAST_COMMIT}"):
        TrainConfig.from_dict({**old, "features": {**old["features"], "vr": "range_rate"}})
    with pytest.raises(ValueError, match=r"features.angle_encoding='sincos'.*removed"):
        load_train_config(None, ["angle_encoding=sincos"])
    with pytest.raises(ValueError, match=r"model_args.anchor='cv'.*removed"):
        load_train_config(None, ["model_args.anchor=cv"])


def test_written_toml_loads_back(tmp_path: Path) -> None:
    cfg = load_train_config(None, ["model=sgan", "d_lat=4", "features.frame=moving", "model_args.enc_dim=16"])
    path = tmp_path / "config.toml"
    path.write_text(to_toml(dataclasses.asdict(cfg)))
    assert load_train_config(str(path)) == cfg


def test_the_model_decides_representation_and_neighbourhood() -> None:
    from trajpool.errors import TrajpoolError
    from trajpool.models import create_model

    model = create_model("polar_vr")
    fc = load_train_config(None, ["d_lat=4"]).features_for(model)
    assert fc == FeatureConfig("polar_vr", "distance", d_lat=4.0) == feature_config_for(model, {"d_lat": 4.0})
    assert TrainConfig(features=fc).features_for(model) == fc  # a resolved (written) config agrees
    with pytest.raises(TrajpoolError, match="features.neighbourhood='distance'.*neighbourhood="):
        TrainConfig(features=FeatureConfig("cartesian", "distance")).features_for(create_model("slstm"))
    with pytest.raises(TrajpoolError, match="features.representation='polar'"):
        load_train_config(None, ["features.representation=polar"]).features_for(model)
