"""Fixtures of the fault suite: the real installed processes, always stopped afterwards.

``launch(package, params, remaps=None)`` starts ``executable(package, 'node')``
(what ``ros2 run`` runs) with ``--ros-args`` on the session's private
ROS_DOMAIN_ID (tests/conftest.py), its stdout and stderr in one log file under
the test's tmp_path. The finalizer stops every process that is still alive:
SIGCONT (a test may have left it SIGSTOPped), SIGINT, and SIGKILL after a
timeout. ``probe`` is an in-process observer node on the ``graph`` fixture
(tests/faults/cell.py).
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import pytest

from faults.cell import Probe, Process, stop_processes

#: Seconds a process gets to exit after SIGINT in the finalizer before it is killed.
STOP_TIMEOUT = 5.0


@pytest.fixture
def launch(tmp_path: Path) -> Iterator[Callable[..., Process]]:
    """Start installed nodes as processes; every one is stopped after the test."""
    from ff_bringup.pipeline import executable, ros_args

    try:
        executable('ff_compensator', 'node')
        executable('servo_sim', 'node')
    except Exception as exc:      # any lookup failure means: not built
        pytest.skip(f'workspace not built/sourced: {exc}')
    procs: list[Process] = []
    env = {**os.environ, 'PYTHONUNBUFFERED': '1'}

    def start(package: str, params: Mapping[str, Any],
              remaps: Mapping[str, str] | None = None) -> Process:
        log = tmp_path / f'{package}-{len(procs)}.log'
        with log.open('wb') as out:
            popen = subprocess.Popen([executable(package, 'node'), *ros_args(params, remaps)],
                                     stdout=out, stderr=subprocess.STDOUT, env=env,
                                     start_new_session=True)
        proc = Process(package, popen, log)
        procs.append(proc)
        return proc

    yield start

    stop_processes(procs, STOP_TIMEOUT)


@pytest.fixture
def probe(graph: Any) -> Probe:
    """The observer: subscribes the command stream, the servo outputs and /diagnostics."""
    return Probe(graph)
