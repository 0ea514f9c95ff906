"""Test-session set-up: the package's process set-up (float64 JAX, the compile cache), and
how ``make test`` shares the tests between its workers (``--dist loadgroup``): the tests of a
file run on one worker, so that its module fixtures are made once, except in the files that
set ``SPLIT_ACROSS_WORKERS`` (long tests without module fixtures), whose tests are shared out
one by one.
"""

import pytest

from flapshell.runtime import setup

setup()


def pytest_collection_modifyitems(items):
    for item in items:
        if not getattr(item.module, "SPLIT_ACROSS_WORKERS", False):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
