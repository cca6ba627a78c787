"""Session-wide test set-up.

* A fresh ROS_DOMAIN_ID for this test session and localhost-only discovery,
  set before anything imports rclpy, so parallel runs never see each other.
* The packages' pure cores import straight from ``src/`` when the colcon
  overlay is not sourced, so core tests run without a build.
"""

import os
import random
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

if 'FF_TEST_DOMAIN_ID' not in os.environ:
    # Domain IDs 1..101 keep Fast DDS ports well inside the valid range.
    os.environ['FF_TEST_DOMAIN_ID'] = str(random.SystemRandom().randint(1, 101))
os.environ['ROS_DOMAIN_ID'] = os.environ['FF_TEST_DOMAIN_ID']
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


def pytest_collection_finish(session):
    """Refuse to run ROS tests on a domain that already carries a pipeline.

    The session's domain is random unless FF_TEST_DOMAIN_ID is inherited; two
    sessions on one domain would take each other's messages and fail later with
    misleading errors, so say so at once instead.
    """
    if not any(item.get_closest_marker('ros') for item in session.items):
        return
    from ff_bringup.pipeline import foreign_pipeline

    domain = int(os.environ['ROS_DOMAIN_ID'])
    found = foreign_pipeline(domain)
    if found:
        pytest.exit(f'ROS_DOMAIN_ID {domain} already has a pipeline on it ({", ".join(found)}); '
                    'another test session or demo runs there. Unset FF_TEST_DOMAIN_ID (a fresh '
                    'domain is drawn) or stop the other run.', returncode=3)
