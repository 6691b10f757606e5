"""Secondary-path files: what the LMS controller knows of the system it controls.

A path file (.npz) holds the sampled secondary paths from the control points to a set
of receivers, identified by co-simulation, and the system they belong to:

- ``path`` (R, L) Pa/N for one control point, (R, A, L) for A: receiver pressure at
  grid point m after a unit hat force (linear up over one sample period, down over the
  next) at the control point, centred at grid point 0;
- ``receivers`` (R,): receiver numbers, 1-based, as the radiator numbers its outputs;
- ``weights`` (R,) J/Pa^2: dA_r T / (rho0 c0), the weight of each sampled pressure in
  the radiated energy;
- ``sample_period`` s, ``control_point`` (x, y) m (A points: ((x1, y1), ...)),
  ``plate`` (the eight plate parameters of ``PLATE_KEYS``), and the receivers' layout
  and air: ``receiver_radius`` m, ``sound_speed`` m/s, ``receiver_count``,
  ``air_density`` kg/m^3 and the radiating modes' ``acoustic_frequency_limit`` Hz.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

PLATE_KEYS = ("length_x", "length_y", "thickness", "density", "youngs_modulus",
              "poisson_ratio", "loss_factor", "thesis_literal")
_RELATIVE = 1e-9  # parameters agree to this relative tolerance
Point = tuple[float, float]


@dataclass(frozen=True)
class PathModel:
    """The content of a path file (see the module docstring for units)."""

    path: np.ndarray
    receivers: np.ndarray
    weights: np.ndarray
    sample_period: float
    control_point: Point | tuple[Point, ...]
    plate: dict[str, float]
    receiver_radius: float
    sound_speed: float
    receiver_count: int = 513
    air_density: float = 1.2
    acoustic_frequency_limit: float = 2500.0

    @property
    def points(self) -> list[Point]:
        """The control points (x, y) in m, one per actuator."""
        point = np.asarray(self.control_point, dtype=float)
        return [(float(x), float(y)) for x, y in point.reshape(-1, 2)]

    @property
    def paths(self) -> np.ndarray:
        """The paths (R, A, L) in Pa/N, one actuator's as A = 1."""
        return self.path if self.path.ndim == 3 else self.path[:, None, :]

    def save(self, file: str | Path) -> Path:
        """Write the model as .npz; returns the path."""
        file = Path(file)
        file.parent.mkdir(parents=True, exist_ok=True)
        np.savez(file, path=self.path, receivers=self.receivers, weights=self.weights,
                 sample_period=self.sample_period, control_point=np.array(self.control_point),
                 plate=np.array([float(self.plate[k]) for k in PLATE_KEYS]),
                 receiver_radius=self.receiver_radius, sound_speed=self.sound_speed,
                 receiver_count=self.receiver_count, air_density=self.air_density,
                 acoustic_frequency_limit=self.acoustic_frequency_limit)
        return file if file.suffix == ".npz" else file.with_suffix(file.suffix + ".npz")

    @classmethod
    def load(cls, file: str | Path) -> PathModel:
        """Read a path file; ValueError naming the file and what is wrong."""
        names = [f.name for f in fields(cls)]
        try:
            data = np.load(file, allow_pickle=False)
        except Exception as error:  # any unreadable file gets the same message
            raise ValueError(f"path file {file}: not a readable .npz file "
                             f"({type(error).__name__}: {error})") from None
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ValueError(f"path file {file}: a single array, not an .npz archive of "
                             f"{names}")
        with data:
            missing = [n for n in names if n not in data.files]
            if missing:
                raise ValueError(f"path file {file}: missing {missing}")
            raw = {n: data[n] for n in names}
        path = np.asarray(raw["path"], dtype=float)
        receivers = np.asarray(raw["receivers"]).astype(int)
        weights = np.asarray(raw["weights"], dtype=float)
        point = np.asarray(raw["control_point"], dtype=float)
        if path.ndim not in (2, 3) or path.shape[0] != receivers.size \
                or weights.shape != receivers.shape \
                or point.shape != ((2,) if path.ndim == 2 else (path.shape[1], 2)):
            raise ValueError(f"path file {file}: path has shape {path.shape}, receivers "
                             f"{receivers.shape}, weights {weights.shape}, control_point "
                             f"{point.shape}; expected (R, L), (R,), (R,), (2,) for one control "
                             f"point or (R, A, L), (R,), (R,), (A, 2) for A")
        plate = np.asarray(raw["plate"], dtype=float)
        if plate.shape != (len(PLATE_KEYS),):
            raise ValueError(f"path file {file}: plate has shape {plate.shape}, expected "
                             f"({len(PLATE_KEYS)},)")
        control: Point | tuple[Point, ...] = (float(point[0]), float(point[1])) \
            if point.ndim == 1 else tuple((float(x), float(y)) for x, y in point)
        return cls(path, receivers, weights, float(raw["sample_period"]), control,
                   dict(zip(PLATE_KEYS, plate.tolist(), strict=True)),
                   float(raw["receiver_radius"]), float(raw["sound_speed"]),
                   int(raw["receiver_count"]), float(raw["air_density"]),
                   float(raw["acoustic_frequency_limit"]))

    def mismatches(self, sample_period: float, control_point: Point | Sequence[Point],
                   plate: dict[str, float], receiver_radius: float, sound_speed: float,
                   **layout: float) -> list[str]:
        """What differs between this model and the system described by the arguments
        (``control_point`` (x, y) m, or one per actuator); ``layout`` may add
        receiver_count, air_density and acoustic_frequency_limit."""
        control_points = np.asarray(control_point, dtype=float).reshape(-1, 2).tolist()
        if len(control_points) != len(self.points):
            return [f"the path file holds the paths of {len(self.points)} control point(s), "
                    f"this system has {len(control_points)} (control_count)"]
        expected = {"sample_period": sample_period, "receiver_radius": receiver_radius,
                    "sound_speed": sound_speed, **{k: float(plate[k]) for k in PLATE_KEYS},
                    **layout}
        stored = {"sample_period": self.sample_period, "receiver_radius": self.receiver_radius,
                  "sound_speed": self.sound_speed, **self.plate,
                  "receiver_count": self.receiver_count, "air_density": self.air_density,
                  "acoustic_frequency_limit": self.acoustic_frequency_limit}
        for k, (given, kept) in enumerate(zip(control_points, self.points, strict=True), 1):
            suffix = "" if k == 1 else f"_{k}"
            for axis, value, own in zip("xy", given, kept, strict=True):
                expected[f"control_{axis}{suffix}"], stored[f"control_{axis}{suffix}"] = value, own
        return [f"{name} = {stored[name]!r} in the path file, {value!r} in this system"
                for name, value in expected.items()
                if not math.isclose(stored[name], value, rel_tol=_RELATIVE, abs_tol=0.0)]
