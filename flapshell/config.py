"""Typed, frozen, validated parameters (paper Table 1 and section 4), TOML in and out.

Every parameter object is a frozen dataclass with SI units; vary one with
``dataclasses.replace``. Validation runs in ``__post_init__`` and raises
:class:`ConfigError` naming the field and its allowed range, so a bad value is caught before
any work starts. Defaults reproduce the paper (Stanford & Beran, Table 1 and section 4).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import tomli_w


class ConfigError(ValueError):
    """An invalid parameter: the message names the field and the allowed range."""


def _check(section: str, name: str, value: float, lo: float | None = None, hi: float | None = None,
           lo_open: bool = False, hi_open: bool = False) -> None:
    """Raise :class:`ConfigError` if ``value`` lies outside [lo, hi] (open ends as flagged)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{section}.{name} must be a finite number, got {value!r}")
    bad = (lo is not None and (value <= lo if lo_open else value < lo)) or (
        hi is not None and (value >= hi if hi_open else value > hi))
    if bad:
        lo_s = "-inf" if lo is None else repr(lo)
        hi_s = "inf" if hi is None else repr(hi)
        rng = f"{'(' if lo_open or lo is None else '['}{lo_s}, {hi_s}{')' if hi_open or hi is None else ']'}"
        raise ConfigError(f"{section}.{name} = {value!r} is outside the allowed range {rng}")


def _check_int(section: str, name: str, value: int, lo: int, hi: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{section}.{name} must be an integer, got {value!r}")
    _check(section, name, value, lo, hi)


@dataclass(frozen=True)
class WingConfig:
    """Rectangular wing planform and its structured mesh (paper section 2, Fig. 1, section 4).

    chord : m, along body x (leading edge at x = 0).
    length : m, along body y (root at y = 0).
    root_offset : m, distance of the root from the flapping (inertial X) axis.
    n_span, n_chord : panels (quads) along the span and the chord; each quad is two triangles.
    """

    chord: float = 0.05
    length: float = 0.10
    root_offset: float = 0.08
    n_span: int = 16
    n_chord: int = 8

    def __post_init__(self) -> None:
        _check("wing", "chord", self.chord, 0.0, None, lo_open=True)
        _check("wing", "length", self.length, 0.0, None, lo_open=True)
        _check("wing", "root_offset", self.root_offset, 0.0, None)
        _check_int("wing", "n_span", self.n_span, 1, 400)
        _check_int("wing", "n_chord", self.n_chord, 1, 200)


@dataclass(frozen=True)
class MaterialConfig:
    """Isotropic plate material (paper Table 1). SI units; damping C = damping_alpha * M."""

    youngs_modulus: float = 40e9
    poisson_ratio: float = 0.3
    density: float = 1400.0
    thickness: float = 0.5e-3
    damping_alpha: float = 20.0

    def __post_init__(self) -> None:
        _check("material", "youngs_modulus", self.youngs_modulus, 0.0, None, lo_open=True)
        _check("material", "poisson_ratio", self.poisson_ratio, -1.0, 0.5, lo_open=True, hi_open=True)
        _check("material", "density", self.density, 0.0, None, lo_open=True)
        _check("material", "thickness", self.thickness, 0.0, None, lo_open=True)
        _check("material", "damping_alpha", self.damping_alpha, 0.0, None)


@dataclass(frozen=True)
class FlowConfig:
    """Free stream (paper Table 1): velocity along +X in m/s, density in kg/m^3."""

    velocity: float = 5.0
    density: float = 1.225

    def __post_init__(self) -> None:
        _check("flow", "velocity", self.velocity, 0.0, None, lo_open=True)
        _check("flow", "density", self.density, 0.0, None)


@dataclass(frozen=True)
class KinematicsConfig:
    """Flapping motion beta(t) = beta_m (1 - exp(beta_o t^2)) sin(omega t) (paper Eq. 26).

    beta_m : rad, amplitude (negative: the downstroke comes first).
    beta_o : 1/s^2, start-up rate (<= 0; 0 switches the motion off).
    omega : rad/s, flapping frequency.
    """

    beta_m: float = -math.pi / 4.0
    beta_o: float = -1000.0
    omega: float = 40.0

    def __post_init__(self) -> None:
        _check("kinematics", "beta_m", self.beta_m, -math.pi / 2, math.pi / 2)
        _check("kinematics", "beta_o", self.beta_o, None, 0.0)
        _check("kinematics", "omega", self.omega, 0.0, None, lo_open=True)

    @property
    def period(self) -> float:
        """Flapping period T = 2 pi / omega in s."""
        return 2.0 * math.pi / self.omega


@dataclass(frozen=True)
class TimeConfig:
    """Time discretization (paper section 4: 50 steps per cycle, 4 cycles)."""

    steps_per_cycle: int = 50
    n_cycles: int = 4

    def __post_init__(self) -> None:
        _check_int("time", "steps_per_cycle", self.steps_per_cycle, 4, 100000)
        _check_int("time", "n_cycles", self.n_cycles, 1, 1000)

    @property
    def n_steps(self) -> int:
        """Number of time steps of a run: steps_per_cycle * n_cycles."""
        return self.steps_per_cycle * self.n_cycles


FORCE_METHODS = ("pressure", "kutta-joukowski")
SHEDDING = ("quarter-panel", "step-fraction")
#: the velocity that the pressure method's induced drag takes (``AeroConfig.induced_drag``)
INDUCED_DRAG = ("streamwise", "free-vorticity")
#: the vortex-lattice settings that results/paper, results/stress and the benchmark records
#: of docs/performance.md were computed with (``aero`` overrides of :class:`AeroConfig`): the
#: paper's streamwise induced drag (its Eq. 5) and the quarter-panel shedding
PAPER_RUNS_AERO = {"shedding": "quarter-panel", "induced_drag": "streamwise"}
#: configuration keys that stored records may lack (they were written before the keys
#: existed), with the value every such run had (:func:`complete_record`): the lattice of
#: PAPER_RUNS_AERO, which those runs are
RECORD_FILL = {"aero": {**PAPER_RUNS_AERO, "shedding_fraction": 0.3}}


def complete_record(record):
    """A stored configuration record (``Config.to_dict()`` read back from JSON), with the keys
    of :data:`RECORD_FILL` it lacks at the values its run had; other values (None, a record of
    another form) are returned as they are. Compare stored records with this, not as read.
    """
    if not isinstance(record, dict):
        return record
    out = dict(record)
    for section, fill in RECORD_FILL.items():
        if isinstance(out.get(section), dict):
            out[section] = {**fill, **out[section]}
    return out


@dataclass(frozen=True)
class AeroConfig:
    """Unsteady vortex lattice settings.

    n_free_wake : newest wake rows moved with the local velocity (paper: 10); older rows are
        convected with the free stream.
    core_radius : m, radius of the vortex core cut-off of every segment (see
        :mod:`flapshell.aero.biot_savart`): the induced velocity of a segment is set to zero
        within this distance of its axis.
    force_method : "pressure" (unsteady Bernoulli pressure jump + induced drag, as the paper)
        or "kutta-joukowski" (rho Gamma V x dl on every bound segment with the local velocity,
        plus the unsteady term).
    shedding : where the newest wake row is shed (the trailing ring row of the lattice):
        "step-fraction" (the default: ``shedding_fraction`` of the distance the free stream
        travels in one step, U dt, behind the trailing edge along the last panel's chord line;
        Katz & Plotkin's program sheds at 0.2-0.3 U dt) or "quarter-panel" (a quarter of the
        last panel behind the trailing edge, whatever the time step: the discretization of
        results/paper, which converges in neither the time step nor the lattice).
        docs/verification.md, "Shedding position".
    shedding_fraction : the fraction of U dt with ``shedding = "step-fraction"``, in (0, 1].
    induced_drag : the velocity in the pressure method's induced drag (the Kutta-Joukowski
        force of the bound circulation): "free-vorticity" (the default: that of all the free
        vorticity, the wing's streamwise and trailing-edge segments and the whole wake,
        spanwise shed vortices included; the plunge's thrust is then Garrick's) or
        "streamwise" (that of the streamwise segments of wing and wake, the paper's Eq. 5 and
        Katz & Plotkin's steady form, 16-19 % above Garrick in plunge; results/paper).
        docs/verification.md, "The pressure method's induced drag". Not used by the
        Kutta-Joukowski method.
    """

    n_free_wake: int = 10
    core_radius: float = 1e-6
    force_method: str = "pressure"
    shedding: str = "step-fraction"
    shedding_fraction: float = 0.3
    induced_drag: str = "free-vorticity"

    def __post_init__(self) -> None:
        _check_int("aero", "n_free_wake", self.n_free_wake, 0, 100000)
        _check("aero", "core_radius", self.core_radius, 0.0, 1.0)
        if self.force_method not in FORCE_METHODS:
            raise ConfigError(f"aero.force_method = {self.force_method!r} is not one of {FORCE_METHODS}")
        if self.shedding not in SHEDDING:
            raise ConfigError(f"aero.shedding = {self.shedding!r} is not one of {SHEDDING}")
        _check("aero", "shedding_fraction", self.shedding_fraction, 0.0, 1.0, lo_open=True)
        if self.induced_drag not in INDUCED_DRAG:
            raise ConfigError(f"aero.induced_drag = {self.induced_drag!r} is not one of {INDUCED_DRAG}")


@dataclass(frozen=True)
class SolverConfig:
    """Nonlinear solver settings (paper section 4: tolerances 1e-6, fewer than 5 iterations)."""

    newton_tol: float = 1e-6
    max_newton_iter: int = 25
    spectral_radius: float = 0.8
    coupling_tol: float = 1e-6
    max_coupling_iter: int = 30

    def __post_init__(self) -> None:
        _check("solver", "newton_tol", self.newton_tol, 0.0, 1.0, lo_open=True)
        _check_int("solver", "max_newton_iter", self.max_newton_iter, 1, 1000)
        _check("solver", "spectral_radius", self.spectral_radius, 0.0, 1.0)
        _check("solver", "coupling_tol", self.coupling_tol, 0.0, 1.0, lo_open=True)
        _check_int("solver", "max_coupling_iter", self.max_coupling_iter, 1, 1000)


CASES = (1, 2, 3, 4)


@dataclass(frozen=True)
class Config:
    """All parameters of one run. Defaults: the paper's baseline (Table 1, section 4, case 1)."""

    wing: WingConfig = field(default_factory=WingConfig)
    material: MaterialConfig = field(default_factory=MaterialConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    time: TimeConfig = field(default_factory=TimeConfig)
    aero: AeroConfig = field(default_factory=AeroConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    case: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.case, bool) or self.case not in CASES:
            raise ConfigError(f"case = {self.case!r} is not one of the boundary-condition cases {CASES}")

    @property
    def dt(self) -> float:
        """Time step in s: period / steps_per_cycle."""
        return self.kinematics.period / self.time.steps_per_cycle

    def to_dict(self) -> dict[str, Any]:
        """The config as a nested dict, one table per section (the form :meth:`from_dict` reads)."""
        return asdict(self)

    def to_toml(self) -> str:
        """The config as TOML text (the form :meth:`from_toml` reads)."""
        return tomli_w.dumps(self.to_dict())

    def write_toml(self, path: str | Path) -> None:
        """Write :meth:`to_toml` to the file ``path``."""
        Path(path).write_text(self.to_toml())

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Config:
        """Build a config from a (possibly partial) nested dict; unknown keys are errors."""
        sections = {f.name: f for f in fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key not in sections:
                raise ConfigError(f"unknown configuration key {key!r}; allowed: {sorted(sections)}")
            if key == "case":
                kwargs[key] = value
                continue
            section_cls = type(getattr(cls(), key))
            if not isinstance(value, dict):
                raise ConfigError(f"[{key}] must be a table of parameters, got {value!r}")
            allowed = {f.name for f in fields(section_cls)}
            unknown = set(value) - allowed
            if unknown:
                raise ConfigError(f"unknown key(s) {sorted(unknown)} in [{key}]; allowed: {sorted(allowed)}")
            kwargs[key] = section_cls(**value)
        return cls(**kwargs)

    @classmethod
    def from_toml(cls, path: str | Path) -> Config:
        """Read a config from a (possibly partial) TOML file, as :meth:`from_dict`; a missing file
        or invalid TOML raises :class:`ConfigError`.
        """
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"config file {str(path)!r} does not exist")
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {str(path)!r} is not valid TOML: {exc}") from exc
        return cls.from_dict(data)


def with_overrides(cfg: Config, **sections: dict[str, Any]) -> Config:
    """Return ``cfg`` with some fields of some sections replaced, e.g. ``time={"n_cycles": 2}``."""
    changes: dict[str, Any] = {}
    for name, values in sections.items():
        if name == "case":
            changes["case"] = values
        else:
            changes[name] = replace(getattr(cfg, name), **values)
    return replace(cfg, **changes)
