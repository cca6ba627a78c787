"""Isolation (issue 9): the demo runner and a test session refuse a domain that already
carries a pipeline, saying so, instead of failing later with a misleading error."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ff_bringup.pipeline import executable, foreign_pipeline, fresh_domain_env, run_pipeline

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def occupied_domain():
    """A domain (outside the session's and the demo's ranges) with a servo_sim on it."""
    domain = random.SystemRandom().randint(205, 230)
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain)}
    proc = subprocess.Popen([executable('servo_sim', 'node')], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 20.0
        while not foreign_pipeline(domain, seconds=0.5):
            assert time.monotonic() < deadline, 'the servo never appeared on its domain'
        yield domain
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.mark.ros
@pytest.mark.slow
def test_runner_refuses_a_domain_with_a_pipeline(tmp_path, occupied_domain):
    env = fresh_domain_env({**os.environ, 'ROS_DOMAIN_ID': str(occupied_domain)})
    result = run_pipeline(tmp_path / 'bag', env=env, log_dir=tmp_path / 'log', timeout=30)
    assert not result.completed and not result.returncodes     # nothing was started
    assert f'ROS_DOMAIN_ID {occupied_domain} already has a pipeline on it' in result.error
    assert 'node /servo_sim' in result.error or 'a publisher of /joint_states' in result.error


@pytest.mark.ros
@pytest.mark.slow
def test_session_refuses_a_domain_with_a_pipeline(occupied_domain):
    env = {**os.environ, 'FF_TEST_DOMAIN_ID': str(occupied_domain)}
    proc = subprocess.run(
        [sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider',
         'tests/nodes/test_servo_node.py::test_invalid_command_is_held_not_applied'],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert f'ROS_DOMAIN_ID {occupied_domain} already has a pipeline on it' in proc.stdout


class _SeesACompensator:
    """A stand-in monitor whose domain shows a compensator (no DDS involved)."""

    def __init__(self) -> None:
        self.asked = 0

    def foreign_pipeline(self) -> list[str]:
        self.asked += 1
        return ['node /ff_compensator']


@pytest.mark.parametrize('claimed, refused', [('7', False), ('8', True), (None, True)])
def test_runner_takes_its_owners_nodes_for_its_own(claimed, refused):
    """A run on the domain its test session claimed (tests/conftest.py) does not refuse the
    session's own nodes; on any other domain it looks, and refuses what it finds."""
    from ff_bringup.pipeline import CLAIMED_DOMAIN_VAR, _domain_in_use

    env = {'ROS_DOMAIN_ID': '7'}
    if claimed is not None:
        env[CLAIMED_DOMAIN_VAR] = claimed
    monitor = _SeesACompensator()
    error = _domain_in_use(monitor, env)
    assert bool(error) is refused and monitor.asked == int(refused)
    if refused:
        assert 'ROS_DOMAIN_ID 7 already has a pipeline on it (node /ff_compensator)' in error
