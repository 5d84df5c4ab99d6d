"""Sensors and their bands, read from models/sensors/*.toml (eager, at the edge)."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

SENSOR_DIR = Path(__file__).resolve().parents[2] / "models" / "sensors"

__all__ = ["Band", "Sensor", "load_sensor", "list_sensors", "SENSOR_DIR"]


@dataclasses.dataclass(frozen=True)
class Band:
    """One band: box response between ``lower_nm`` and ``upper_nm``, centre ``centre_nm``."""

    name: str
    centre_nm: float
    lower_nm: float
    upper_nm: float
    ozone_tau: float = 0.0
    dark_rho_mean: float = 0.02
    dark_rho_sd: float = 0.01
    aliases: tuple[str, ...] = ()
    gas_note: str = ""


@dataclasses.dataclass(frozen=True)
class Sensor:
    name: str
    description: str
    bands: tuple[Band, ...]
    reflectance_scale: float = 1e-4
    nodata: float = -1.0

    @property
    def band_names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bands)

    def band(self, name: str) -> Band:
        key = name.strip().upper()
        for b in self.bands:
            if key == b.name.upper() or key in (a.upper() for a in b.aliases):
                return b
        raise ValueError(f"band {name!r} is not a band of sensor {self.name!r}; allowed: "
                         f"{', '.join(self.band_names)} (or their aliases).")

    def select(self, names) -> tuple[Band, ...]:
        """Bands by name or alias, in the order given."""
        out = tuple(self.band(n) for n in names)
        seen = [b.name for b in out]
        dup = sorted({n for n in seen if seen.count(n) > 1})
        if dup:
            raise ValueError(f"bands {list(names)} name band(s) {dup} more than once.")
        return out


def list_sensors() -> list[str]:
    return sorted(p.stem for p in SENSOR_DIR.glob("*.toml"))


def _band(sensor: str, i: int, d: dict) -> Band:
    where = f"sensor {sensor!r} band #{i}"
    try:
        name = str(d["name"])
        c, lo, hi = float(d["centre_nm"]), float(d["lower_nm"]), float(d["upper_nm"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{where}: needs name, centre_nm, lower_nm and upper_nm ({e}).") from e
    if not (200.0 < lo < c < hi < 5000.0):
        raise ValueError(f"{where} ({name}): lower_nm={lo}, centre_nm={c}, upper_nm={hi}; "
                         f"allowed: 200 < lower_nm < centre_nm < upper_nm < 5000.")
    sd = float(d.get("dark_rho_sd", 0.01))
    if not sd > 0:
        raise ValueError(f"{where} ({name}): dark_rho_sd={sd}; allowed: > 0.")
    oz = float(d.get("ozone_tau", 0.0))
    if oz < 0:
        raise ValueError(f"{where} ({name}): ozone_tau={oz}; allowed: >= 0.")
    return Band(name=name, centre_nm=c, lower_nm=lo, upper_nm=hi, ozone_tau=oz,
                dark_rho_mean=float(d.get("dark_rho_mean", 0.02)), dark_rho_sd=sd,
                aliases=tuple(str(a) for a in d.get("aliases", ())),
                gas_note=str(d.get("gas_note", "")))


def load_sensor(name_or_path) -> Sensor:
    """A sensor by name (``sentinel2_msi``, ``landsat8_oli``, ``rgb_camera``) or TOML path."""
    p = Path(str(name_or_path))
    if p.suffix != ".toml":
        p = SENSOR_DIR / f"{name_or_path}.toml"
    if not p.is_file():
        raise ValueError(f"unknown sensor {str(name_or_path)!r}; allowed: "
                         f"{', '.join(list_sensors())} or a path to a sensor .toml file.")
    try:
        d = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"sensor file {p} is not valid TOML: {e}") from e
    bands = d.get("bands")
    if not isinstance(bands, list) or not bands:
        raise ValueError(f"sensor file {p} has no [[bands]] table.")
    sname = str(d.get("name", p.stem))
    return Sensor(name=sname, description=str(d.get("description", "")),
                  bands=tuple(_band(sname, i, b) for i, b in enumerate(bands)),
                  reflectance_scale=float(d.get("reflectance_scale", 1e-4)),
                  nodata=float(d.get("nodata", -1)))
