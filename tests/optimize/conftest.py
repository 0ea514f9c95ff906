"""The optimize tests draw their figures as placeholders (fault_tools.placeholder_figures),
except those marked ``figures``, which draw them and check them: drawing is most of the time
of an optimization on the fake physics, and what the other tests check is elsewhere.
"""

import pytest
from fault_tools import placeholder_figures


@pytest.fixture(autouse=True)
def _placeholder_figures(request, monkeypatch):
    if request.node.get_closest_marker("figures") is None:
        placeholder_figures(monkeypatch.setattr)
