"""flapshell: aeroelastic design of flexible flapping wings.

A geometrically nonlinear corotational shell coupled to an unsteady vortex lattice method,
with exact design gradients and MMA optimization (Stanford & Beran, "Optimal thickness
distributions of aeroelastic flapping shells").

Importing the package has no side effects. The public drivers and the command line call
:func:`flapshell.runtime.setup` before any JAX computation (float64, the machine-wide
compile cache, the thread policy).
"""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version

try:
    __version__ = _version("flapshell")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
