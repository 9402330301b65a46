"""Fixtures shared by the tests (the helpers they use are in ros_helpers.py)."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

import pytest
from ros_helpers import Processes, close_context, new_context

from scenario_runner.report_cache import CACHE_ENV
from scenario_runner.run_experiment import claim_domain_id

# The reports' robustness analyses and preparations and the controllers' designs are cached
# (by default in the user's cache folder): a test session makes each one again, in a folder of
# its own (within the session, a configuration designed once is read from there).
if not os.environ.get(CACHE_ENV):
    os.environ[CACHE_ENV] = tempfile.mkdtemp(prefix="test-report-cache-")
    atexit.register(shutil.rmtree, os.environ[CACHE_ENV], True)


@pytest.fixture(scope="session")
def ros_env():
    """The session's ROS environment (domain id, localhost discovery), also in os.environ."""
    saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    os.environ["ROS_DOMAIN_ID"] = str(claim_domain_id(keep=True))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    yield env
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


@pytest.fixture
def processes(ros_env, tmp_path):
    """A :class:`Processes` whose processes are all ended at teardown."""
    started = Processes(ros_env, tmp_path)
    yield started
    started.stop_all()


@pytest.fixture
def ros_context(ros_env):
    """An rclpy context in the session's domain (with the node processes); closed at teardown."""
    context = new_context(None)
    yield context
    close_context(context)


@pytest.fixture
def isolated_context(ros_env):
    """An rclpy context in a ROS domain of its own, so that nothing of another test (a latched
    timeline, a run event) reaches it; closed at teardown."""
    context = new_context(claim_domain_id(keep=True))
    yield context
    close_context(context)
