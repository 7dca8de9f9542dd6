"""The study tests call ``report()`` directly: nothing saves (and so closes) the figures it returns, as the
runner's ``write_report`` does. Each test's figures are closed after it, so they do not pile up over a session."""

import pytest


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import sys

    if "matplotlib.pyplot" in sys.modules:
        sys.modules["matplotlib.pyplot"].close("all")
