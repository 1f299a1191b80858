"""Options that were measured and removed (docs/ablations.md has what each did and what it measured).

A config file, a command line or a stored run may still name one. At its neutral value (what every
run had while the option was off) it is dropped, so older runs and configs keep loading; at any other
value it is refused with an error that names the option and the last commit that has it, where the
run can be reproduced. Removed values of a kept option (``anchor = "cv"``) are refused the same way.
"""

from __future__ import annotations

from typing import Any, Mapping

LAST_COMMIT = "8d17f39"  # the last commit that has every option below

# TrainConfig: option → its neutral value
TRAIN_REMOVED: dict[str, Any] = {
    "lr_schedule": "constant", "lr_final": 0.1, "ema_decay": 0.0, "augment_mirror": 0.0, "augment_noise": 0.0,
    "augment_speed_noise": 0.0, "maneuver_loss": "ce", "focal_gamma": 2.0, "mse_space": "model",
    "oversample_lane_changes": 1.0, "min_future_s": 0.0,
}
# ModelConfig (``model_args.*``); ``method`` was the ``cv`` baseline's velocity estimate (now always Kalman)
MODEL_REMOVED: dict[str, Any] = {"ego_input": "native", "maneuver_hidden": 0, "output_scale": None,
                                 "angle_encoding": "raw", "method": "kalman"}
FEATURE_REMOVED: dict[str, Any] = {"angle_encoding": "raw", "vr": "paper"}
# removed values of kept options: option → values
REMOVED_VALUES: dict[str, tuple[Any, ...]] = {"anchor": ("cv",)}


def _same(value: Any, neutral: Any) -> bool:
    """``value`` (as stored, or a command-line string) is the neutral value."""
    if value is None or neutral is None:
        return value is None or (isinstance(value, str) and value.lower() in ("none", "null", ""))
    if isinstance(neutral, str):
        return str(value) == neutral
    if isinstance(value, str):
        try:
            return float(value) == float(neutral)
        except ValueError:
            return False
    return value == neutral


def removed_message(key: str, value: Any) -> str:
    return (f"{key}={value!r}: this option was measured and removed (docs/ablations.md); the last commit that "
            f"has it is {LAST_COMMIT} (git checkout {LAST_COMMIT} to reproduce a run that used it)")


def check_removed(removed: Mapping[str, Any], data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``data`` without its removed options at their neutral values; ``ValueError`` naming the option and
    ``LAST_COMMIT`` for one set otherwise, or for a removed value of a kept option (``REMOVED_VALUES``)."""
    out = {}
    for key, value in data.items():
        if key in removed:
            if not _same(value, removed[key]):
                raise ValueError(removed_message(prefix + key, value))
            continue
        if key in REMOVED_VALUES and isinstance(value, str) and value in REMOVED_VALUES[key]:
            raise ValueError(removed_message(prefix + key, value))
        out[key] = value
    return out
