"""Shared pytest configuration: heavy physics validations are opt-in (``--run-slow``), THE Taichi fixture, and
the one folder of configs/ci_small.toml's campaign.

``taichi_runtime`` is the one way tests get the Taichi runtime: ``dem.runtime.init("cpu")`` once per session
(one runtime per process; ``dem.runtime.init`` refuses other settings later), returning its settings.  Test
modules never call ``dem.runtime.init`` / ``ti.init`` themselves; they ask for this fixture.
"""

import signal

import pytest


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="also run the heavy physics validations marked 'slow'")


def pytest_configure(config):
    # A shell starts a background job with SIGINT ignored, and its children inherit that, so the Ctrl-C tests'
    # subprocesses would never see their SIGINT. A handler (unlike SIG_IGN) is reset to the default on exec.
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-slow"):
        return
    skip_slow = pytest.mark.skip(reason="heavy validation: pass --run-slow to run it")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip_slow)


@pytest.fixture(scope="session")
def taichi_runtime():
    """The process's Taichi runtime (CPU, default threads), initialised on first use; returns its settings."""
    import dem.runtime
    return dem.runtime.settings() if dem.runtime.is_initialised() else dem.runtime.init("cpu")


@pytest.fixture(scope="session")
def ci_small_campaign_folder(tmp_path_factory):
    """The folder of configs/ci_small.toml's campaign, one per session: tests/test_campaign.py's end-to-end test
    runs the campaign into it, and tests/test_swim.py's clockwise circle is that campaign's circle run (the same
    digest, so whichever comes second skips it: a ci_small cycle is minutes on 2 cores)."""
    return tmp_path_factory.mktemp("ci_small_campaign")
