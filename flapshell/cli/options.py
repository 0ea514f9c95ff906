"""What the subcommands share: checked argument types, the run config, progress lines."""

from __future__ import annotations

import argparse

from flapshell.config import CASES, FORCE_METHODS, INDUCED_DRAG, SHEDDING, Config, ConfigError, with_overrides
from flapshell.parallel import SCHEDULER_PROTOCOLS, Workers
from flapshell.runtime import available_cores


def checked(name: str, convert, kind: str, ok, requirement: str):
    """Argparse type: ``convert(text)`` (else "``name`` must be ``kind``"), then ``ok(value)``
    (else "``name`` must ``requirement``"), each error naming the flag and the value.
    """
    def parse(text: str):
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be {kind}, got {text!r}") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"{name} must {requirement}, got {v:g}")
        return v
    return parse


def positive_int(name: str):
    """Argparse type of an integer >= 1 for flag ``name``."""
    return checked(name, int, "an integer", lambda v: v >= 1, "be >= 1")


def open_unit_float(name: str):
    """Argparse type of a float in (0, 1), e.g. a solver tolerance, for flag ``name``."""
    return checked(name, float, "a number", lambda v: 0.0 < v < 1.0, "lie in (0, 1)")


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """The flags of one run's configuration, as :func:`build_config` reads them: ``--case``,
    ``--config``, ``--thickness``, ``--force-method``, ``--induced-drag``, ``--shedding``,
    ``--shedding-fraction``, ``--cycles``, ``--steps-per-cycle``.
    """
    parser.add_argument("--case", type=int, choices=CASES, help="clamped-boundary case (paper section 5)")
    parser.add_argument("--config", metavar="FILE", help="TOML file of parameters (keys as in Config.to_toml())")
    parser.add_argument("--thickness", metavar="FILE",
                        help="element thicknesses (m): CSV or NPY, one value per element")
    add_aero_options(parser)
    parser.add_argument("--cycles", type=positive_int("--cycles"), metavar="N", help="number of flapping cycles")
    parser.add_argument("--steps-per-cycle", type=positive_int("--steps-per-cycle"), metavar="N",
                        help="time steps per cycle")


def add_aero_options(parser: argparse.ArgumentParser) -> None:
    """The vortex-lattice flags, as :func:`aero_overrides` reads them: ``--force-method``,
    ``--induced-drag``, ``--shedding``, ``--shedding-fraction``.
    """
    parser.add_argument("--force-method", choices=FORCE_METHODS, help="aerodynamic load model")
    parser.add_argument("--induced-drag", choices=INDUCED_DRAG,
                        help="velocity in the pressure method's induced drag (aero.induced_drag)")
    parser.add_argument("--shedding", choices=SHEDDING,
                        help="where the newest wake row is shed (aero.shedding)")
    parser.add_argument("--shedding-fraction", metavar="F",
                        type=checked("--shedding-fraction", float, "a number", lambda v: 0.0 < v <= 1.0,
                                     "lie in (0, 1]"),
                        help="with --shedding step-fraction: the fraction of U dt behind the trailing edge "
                             "(aero.shedding_fraction)")


def aero_overrides(args: argparse.Namespace, cfg: Config) -> dict:
    """The ``aero`` overrides of the flags of :func:`add_aero_options` on top of ``cfg``; a
    ``--shedding-fraction`` without the step-fraction shedding (from the flag or ``cfg``) is a
    ConfigError naming both flags.
    """
    aero_over = {}
    if getattr(args, "force_method", None):
        aero_over["force_method"] = args.force_method
    if getattr(args, "induced_drag", None):
        aero_over["induced_drag"] = args.induced_drag
    if getattr(args, "shedding", None):
        aero_over["shedding"] = args.shedding
    if getattr(args, "shedding_fraction", None) is not None:
        shedding = aero_over.get("shedding", cfg.aero.shedding)
        if shedding != "step-fraction":
            raise ConfigError(f"--shedding-fraction applies to aero.shedding = 'step-fraction' only (this run's "
                              f"is {shedding!r}); add --shedding step-fraction")
        aero_over["shedding_fraction"] = args.shedding_fraction
    return aero_over


def base_config(args: argparse.Namespace) -> Config:
    """Defaults (paper Table 1), then --config FILE, then the vortex-lattice flags."""
    cfg = Config.from_toml(args.config) if args.config else Config()
    aero_over = aero_overrides(args, cfg)
    return with_overrides(cfg, aero=aero_over) if aero_over else cfg


def build_config(args: argparse.Namespace) -> Config:
    """The run config: :func:`base_config`, then the case and time flags."""
    cfg = base_config(args)
    overrides: dict = {}
    if getattr(args, "case", None) is not None:
        overrides["case"] = args.case
    time_over = {}
    if getattr(args, "cycles", None) is not None:
        time_over["n_cycles"] = args.cycles
    if getattr(args, "steps_per_cycle", None) is not None:
        time_over["steps_per_cycle"] = args.steps_per_cycle
    if time_over:
        overrides["time"] = time_over
    return with_overrides(cfg, **overrides) if overrides else cfg


def reporter(args: argparse.Namespace):
    """A progress callback that prints one line (None with --quiet)."""
    return None if args.quiet else (lambda line: print(line, flush=True))


def scheduler_address(text: str) -> str:
    """Argparse type of ``--scheduler``: "local" or a Dask scheduler address."""
    if text == "local" or text.startswith(SCHEDULER_PROTOCOLS):
        return text
    raise argparse.ArgumentTypeError(
        f"--scheduler must be 'local' (a Dask LocalCluster of --workers workers) or a Dask scheduler "
        f"address starting with one of {', '.join(SCHEDULER_PROTOCOLS)}, got {text!r}")


def add_worker_options(parser: argparse.ArgumentParser, default: int | None = None) -> None:
    """``--workers N`` and ``--scheduler ADDRESS`` of a command that runs independent jobs;
    ``default`` workers, or one per core this process may use.
    """
    n = available_cores() if default is None else default
    parser.add_argument("--workers", type=positive_int("--workers"), default=n, metavar="N",
                        help=f"run the independent jobs on N pinned local processes (default {n}: one per "
                             "core; 1: one after the other in this process), or on N LocalCluster workers "
                             "with --scheduler local")
    parser.add_argument("--scheduler", type=scheduler_address, metavar="ADDRESS",
                        help="run the jobs on Dask (pip install 'flapshell[dask]'): 'local' starts a "
                             "LocalCluster of --workers workers, tcp://HOST:PORT uses a running scheduler")


def workers_of(args: argparse.Namespace) -> Workers:
    """The :class:`~flapshell.parallel.Workers` of ``--workers`` and ``--scheduler``."""
    try:
        return Workers(args.workers, args.scheduler)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
