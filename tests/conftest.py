"""Test-session set-up: the package's process set-up (float64 JAX, the compile cache)."""

from flapshell.runtime import setup

setup()
