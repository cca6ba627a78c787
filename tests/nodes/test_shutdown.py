"""Every node exits cleanly on SIGINT or SIGTERM (issue 9, controlled stop; issue 12,
"Names and shutdown"): exit code 0, no traceback. ``ff_common.ros.spin_node`` takes
both signals itself, so destroy_node still runs with a live context. The compensator
mid-stream is covered by tests/faults/test_stop.py.

The signal is sent once the node says it is spinning (its ``executor: ...`` line,
logged by ``spin_node`` after the node is made and its signal handlers are in place),
never after a fixed sleep. How long the exit takes is measured by
bench/bench_shutdown.py, not here: a busy machine stretches it.
"""

from __future__ import annotations

import signal
import subprocess

import pytest

from faults.cell import Process, wait_alive
from ff_bringup.pipeline import executable, ros_args

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NODES = [
    ('ff_compensator', 'node', {}),
    ('servo_sim', 'node', {}),
    ('trajectory_planner', 'node', {}),
    ('ff_bringup', 'record', {}),
]
#: What spin_node logs once the node exists and spins (ff_common.ros._make_executor).
SPINNING = 'executor: '
#: Bounds on waits that only end a hung test; nothing is asserted about them [s].
START_WAIT, EXIT_WAIT = 60.0, 60.0


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
@pytest.mark.parametrize(('package', 'name', 'params'), NODES,
                         ids=[f'{p}.{n}' for p, n, _ in NODES])
def test_node_exits_cleanly(tmp_path, package, name, params, sig):
    if package == 'ff_bringup':
        params = {'output': str(tmp_path / 'bag')}
    log = tmp_path / f'{package}.log'
    with log.open('wb') as out:
        popen = subprocess.Popen([executable(package, name), *ros_args(params)],
                                 stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path)
    proc = Process(package, popen, log)
    try:
        wait_alive([proc], lambda: SPINNING in proc.output(), START_WAIT,
                   f'{package} {name} to log {SPINNING!r}')
        popen.send_signal(sig)
        popen.wait(EXIT_WAIT)
    finally:
        if popen.poll() is None:
            popen.kill()
            popen.wait()
    out = proc.output()
    assert popen.returncode == 0, out
    assert 'Traceback' not in out, out
