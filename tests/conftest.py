"""Session-wide test set-up.

* A fresh ROS_DOMAIN_ID for this test session and localhost-only discovery,
  set before anything imports rclpy, so parallel runs never see each other; the
  domain is checked for other pipelines once collected, then claimed.
* The packages' pure cores import straight from ``src/`` when the colcon
  overlay is not sourced, so core tests run without a build.
"""

import os
import random
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _draw_domain() -> None:
    """A fresh session domain: IDs 1..101 keep Fast DDS ports well inside the valid range
    and apart from the runner's own draws (102..200, ff_bringup.pipeline.fresh_domain_env)."""
    os.environ['FF_TEST_DOMAIN_ID'] = str(random.SystemRandom().randint(1, 101))
    os.environ['ROS_DOMAIN_ID'] = os.environ['FF_TEST_DOMAIN_ID']


_INHERITED_DOMAIN = 'FF_TEST_DOMAIN_ID' in os.environ
if _INHERITED_DOMAIN:
    os.environ['ROS_DOMAIN_ID'] = os.environ['FF_TEST_DOMAIN_ID']
else:
    _draw_domain()
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

# tests/ros_helpers.py is shared by the node and pipeline tests.
sys.path.insert(0, str(ROOT / 'tests'))

for pkg in ('ff_common', 'ff_compensator', 'servo_sim', 'trajectory_planner', 'ff_bringup'):
    path = str(ROOT / 'src' / pkg)
    if path not in sys.path:
        sys.path.append(path)


import pytest  # noqa: E402


@pytest.fixture
def graph():
    """An rclpy context with a spinning executor (tests/ros_helpers.py: Graph), closed after."""
    from ros_helpers import Graph

    g = Graph()
    try:
        yield g
    finally:
        g.close()


#: Fresh domains tried before a session gives up: each is occupied only by another session
#: that drew the same one (1 in 101), or by what such a session left behind.
DOMAIN_DRAWS = 5


def pytest_collection_finish(session):
    """Run ROS tests only on a domain that carries no other pipeline, then claim it.

    A drawn domain that is occupied (another session drew it, or a killed run's DDS
    participants are still announced there for their lease) is replaced by a fresh
    draw; an inherited FF_TEST_DOMAIN_ID is the caller's choice and is refused with
    exit code 3 instead, naming what is there. Once checked, the domain is the session's
    own (``ff_bringup.pipeline.CLAIMED_DOMAIN_VAR``): the runner does not take the
    session's own nodes, such as an earlier test's compensator still exiting, for a
    stranger's.
    """
    if not any(item.get_closest_marker('ros') for item in session.items):
        return
    from ff_bringup.pipeline import CLAIMED_DOMAIN_VAR, foreign_pipeline

    draws = DOMAIN_DRAWS if not _INHERITED_DOMAIN else 1
    for _ in range(draws):
        domain = int(os.environ['ROS_DOMAIN_ID'])
        found = foreign_pipeline(domain)
        if not found:
            os.environ[CLAIMED_DOMAIN_VAR] = str(domain)
            return
        if _INHERITED_DOMAIN:
            break
        _draw_domain()
    pytest.exit(f'ROS_DOMAIN_ID {domain} already has a pipeline on it ({", ".join(found)}); '
                'another test session or demo runs there. Unset FF_TEST_DOMAIN_ID (a fresh '
                'domain is drawn) or stop the other run.', returncode=3)
