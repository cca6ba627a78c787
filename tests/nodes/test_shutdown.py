"""Every node exits cleanly within 2 s of SIGINT or SIGTERM (issue 9, controlled stop;
issue 12, "Names and shutdown"): exit code 0, no traceback. ``ff_common.ros.spin_node``
takes both signals itself, so destroy_node still runs with a live context. The
compensator mid-stream is covered by tests/faults/test_stop.py."""

from __future__ import annotations

import signal
import subprocess
import time

import pytest

from ff_bringup.pipeline import executable, ros_args

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NODES = [
    ('ff_compensator', 'node', {}),
    ('servo_sim', 'node', {}),
    ('trajectory_planner', 'node', {}),
    ('ff_bringup', 'record', {}),
]


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
@pytest.mark.parametrize(('package', 'name', 'params'), NODES,
                         ids=[f'{p}.{n}' for p, n, _ in NODES])
def test_node_exits_within_2_s(tmp_path, package, name, params, sig):
    if package == 'ff_bringup':
        params = {'output': str(tmp_path / 'bag')}
    proc = subprocess.Popen([executable(package, name), *ros_args(params)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=tmp_path)
    try:
        time.sleep(3.0)                      # up and spinning (a slow machine needs time)
        assert proc.poll() is None, proc.communicate()[0]
        t0 = time.monotonic()
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=10)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert elapsed < 2.0, f'{package} {name} took {elapsed:.2f} s to exit'
    assert 'Traceback' not in out, out
