"""The calibration store: measured model corrections read and written by (quantity, key), one JSON file.

``assets/rover/calibration.json`` maps a quantity (``effective_wheel_radius_m``,
``effective_yaw_lever_m``) to ``{key: value}``, where a key names the wheel model, roller count and
physics step (``calibration_key``), plus a ``provenance`` section. The twin world reads it, the
calibration procedure (``twin.world.calibration``, which drives a ``TwinWorld``) writes it; this
module imports neither, so any tool can read or extend the store.
"""

from __future__ import annotations

import json
from pathlib import Path

from twin.world.rover_model import ASSET_DIR, DEFAULT_PHYSICS_DT_S

CALIBRATION_FILE = ASSET_DIR / "calibration.json"
WHEEL_RADIUS = "effective_wheel_radius_m"
YAW_LEVER = "effective_yaw_lever_m"


def calibration_key(wheels: str, num_rollers: int, physics_dt_s: float | None = None) -> str:
    """Key of a calibration entry: wheel model, roller count and physics step (soft contacts sink
    differently at another step), e.g. ``rollers_10@2.5ms`` or ``fast@5ms``."""
    dt = DEFAULT_PHYSICS_DT_S[wheels] if physics_dt_s is None else physics_dt_s
    model = "fast" if wheels == "fast" else f"rollers_{num_rollers}"
    return f"{model}@{1000.0 * dt:g}ms"


class CalibrationStore:
    """Read and write calibrated values by (quantity, key) in one JSON file (see the module docstring)."""

    def __init__(self, path: Path | str = CALIBRATION_FILE):
        self.path = Path(path)

    def _load(self) -> dict:
        return json.loads(self.path.read_text()) if self.path.exists() else {}

    def get(self, quantity: str, key: str) -> float | None:
        """The stored value, or None when the file, the quantity or the key is missing."""
        value = self._load().get(quantity, {}).get(key)
        return None if value is None else float(value)

    def keys(self, quantity: str) -> list[str]:
        return sorted(self._load().get(quantity, {}))

    def put(
        self, values: dict[str, dict[str, float]], provenance: dict | None = None, replace_all: bool = False
    ) -> None:
        """Merge ``{quantity: {key: value}}`` into the file (with `replace_all`, write only these)."""
        data = {} if replace_all else self._load()
        for quantity, entries in values.items():
            data.setdefault(quantity, {}).update({k: float(v) for k, v in entries.items()})
        if provenance:
            data.setdefault("provenance", {}).update(provenance)
        self.path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


def calibrated_wheel_radius(
    wheels: str, num_rollers: int, physics_dt_s: float | None = None, path: Path = CALIBRATION_FILE
) -> float | None:
    """Effective wheel radius (m) measured by scripts/bench_twin.py --calibrate, or None."""
    return CalibrationStore(path).get(WHEEL_RADIUS, calibration_key(wheels, num_rollers, physics_dt_s))


def calibrated_yaw_lever(
    wheels: str, num_rollers: int, physics_dt_s: float | None = None, path: Path = CALIBRATION_FILE
) -> float | None:
    """Effective lx + ly (m) measured by scripts/bench_twin.py --calibrate, or None."""
    return CalibrationStore(path).get(YAW_LEVER, calibration_key(wheels, num_rollers, physics_dt_s))
