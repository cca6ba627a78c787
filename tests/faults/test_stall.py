"""A 300 ms stall of the compensator process mid-stream, under each on_stall policy (issue 9).

The compensator is frozen with SIGSTOP for 300 ms (150 samples; far beyond
stall_budget, 20 ms) while a wall_clock servo keeps its own 2 ms clock and
holds the last command. What the drive applied at each tick is read from its
outputs alone: u = y + w / Kp (joint_states and control_input carry the same
stamp), and located in the stream the probe received (the sample index).

* shift: the rest of the stream is re-timed: no burst of the 150 overdue
  samples, nothing saturates, |w| < w_max;
* catch_up: the overdue samples arrive at once and the drive takes the newest
  at its next tick: the applied command jumps by tens of increments, the
  difference the policy makes;
* abort: the stall ends the stream with a controlled stop (stop reason names
  the stall) and the commands come to rest.

On this loaded 2-core VM the literal bound of the issue for shift (every
applied jump <= 1.05 x the largest taught increment du) does not hold for a
wall_clock drive, with or without a stall: lateness below stall_budget is
caught up at once by design (bursts of up to stall_budget / T = 10 samples),
and the simulated drive takes the newest of several commands whenever its
tick and the command delivery jitter by a period (it counts hundreds of holds
and skips per 4 s stream; applied jumps of 10-25 du were measured under
shift, and only 15-100 du under catch_up, whose burst the drive's executor
spreads over several ticks). What separates the policies robustly is how far
the drive goes through the stream in WINDOW ticks after the hold: one sample
per tick under shift (plus sub-budget catch-up), the 150 overdue samples at
once under catch_up. Both measures are printed (-s).
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from faults.cell import (DRIVE, ERROR, STREAM, T, W_MAX, applied_commands, at_rest_tail,
                         nominal_commands, saturated_samples, start_cell)
from ros_helpers import ramp_trajectory, trajectory_msg, wait_for

pytestmark = [pytest.mark.ros, pytest.mark.slow]

STALL = 0.3
OVERDUE = round(STALL / T)          # 150 samples
BUDGET = 0.02                       # the compensator's default stall_budget
JUMP_FACTOR = 1.05
#: The drive's progress through the stream is measured over WINDOW ticks, and the jumps
#: looked at, from the hold over the stall to AFTER ticks after it (0.6 s).
WINDOW = 50
AFTER = 300
_MS = 1_000_000


def _stalled_stream(probe, comp, r):
    """Stream ``r``, freeze the compensator for STALL once it is under way; the stream's
    final status (complete or stopped)."""
    probe.taught.publish(trajectory_msg(r))
    wait_for(lambda: len(probe.commands) >= 700, timeout=30, what='the stream under way')
    os.kill(comp.pid, signal.SIGSTOP)
    t_stop = time.monotonic()
    time.sleep(STALL)
    os.kill(comp.pid, signal.SIGCONT)
    return probe.wait_status(
        STREAM, lambda s: s.values.get('state') in ('complete', 'stopped'), 30,
        'the stream ended', since=t_stop)


def _stall_run(launch, probe, policy, budget=BUDGET):
    r = ramp_trajectory(2000)                  # 4 s; peak velocity at 2 s
    _, comp = start_cell(launch, probe, r[0], servo={'mode': 'wall_clock'},
                         compensator={'on_stall': policy, 'stall_budget': budget})
    final = _stalled_stream(probe, comp, r)
    # The drive settles on the last command and parks: every step it made is heard.
    rest = probe.wait_status(DRIVE, lambda s: s.values.get('state') == 'at rest', 30,
                             'the drive at rest', since=final.t)
    probe.wait_heard(final, rest)
    stamps, u, w = applied_commands(probe)
    sent = probe.positions()
    # The sample each tick applied (the drive applies received commands exactly).
    distance = sum(np.abs(u[:, None, j] - sent[None, :, j]) for j in range(u.shape[1]))
    index = np.argmin(distance, axis=1)
    consecutive = np.diff(stamps) == round(T * 1e9)
    jumps = np.max(np.abs(np.diff(u, axis=0)), axis=1)
    jumps[~consecutive] = 0.0
    du = float(np.max(np.abs(np.diff(nominal_commands(r), axis=0))))
    result = {'final': final, 'rest': rest, 'w': w, 'du': du, 'jump': float(jumps.max())}
    if policy != 'abort':
        # What separates shift from catch_up, from the hold over the stall on. (An abort
        # ends in a stop, judged by its own test; the drive's hold, seen from a busy
        # machine's re-timed drive, need not be the longest run there.)
        k0, k1 = _held_run(index)
        after = slice(max(k0 - 10, 0), min(k1 + AFTER, jumps.size))
        # The most samples the drive went through in WINDOW ticks from the hold on.
        ahead = index[k0 + WINDOW:min(k1 + AFTER + WINDOW, index.size)]
        result['advance'] = int(np.max(ahead - index[k0:k0 + ahead.size]))
        result['jump_near'] = float(jumps[after].max())
        print(f'\non_stall={policy}: around the stall applied jumps up to '
              f'{result["jump_near"] / du:.2f} du, {result["advance"]} samples in {WINDOW} '
              f'ticks at most after the {(k1 - k0) * T * 1e3:.0f} ms hold')
    print(f'\non_stall={policy}: applied jump max {result["jump"] / du:.2f} du '
          f'(du = {du:.3e} rad); max |w| '
          f'{np.max(np.abs(w)):.4f} rad/s, saturated {saturated_samples(rest)}; '
          f'stream {final.values["state"]}: '
          f'{final.values["published"]} published, stalls {final.values["stalls"]}, worst '
          f'{final.values["worst stall [ms]"]} ms, shifted {final.values["shifted [ms]"]} ms; '
          f'drive held {rest.values["held (late) ticks"]} ticks, skipped '
          f'{rest.values["skipped commands"]} commands')
    return result


def _held_run(index):
    """(first, last) tick of the drive's hold over the stall: the longest run of ticks
    applying one sample, other than the final rest.

    Found by its length, not by the wall times of the SIGSTOP: the drive's stamps are its
    own due times, which its clock re-times after a stall of its own (a busy machine), so
    they drift from the wall clock. The induced stall (OVERDUE ticks) is far longer than
    any the machine makes; the hold must be at least half of it.
    """
    change = np.flatnonzero(np.diff(index) != 0) + 1           # ticks applying a new sample
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change - 1, [index.size - 1]])
    ok = ends < index.size - 1
    assert np.any(ok), 'no hold of the drive over the stall'
    j = int(np.argmax(np.where(ok, ends - starts, -1)))
    assert ends[j] - starts[j] >= OVERDUE // 2, (
        f'the longest hold is {ends[j] - starts[j]} ticks, not the {OVERDUE}-tick stall')
    return int(starts[j]), int(ends[j])


def test_stall_with_shift_neither_bursts_nor_saturates(launch, probe):
    res = _stall_run(launch, probe, 'shift')
    final = res['final']
    assert final.values['state'] == 'complete'
    assert int(final.values['stalls']) >= 1
    assert float(final.values['worst stall [ms]']) >= 0.5 * STALL * 1e3
    assert float(final.values['shifted [ms]']) >= 0.5 * STALL * 1e3
    assert saturated_samples(res['rest']) == 0
    assert np.max(np.abs(res['w'])) < W_MAX
    # No burst of the overdue samples: the drive goes on one sample per tick (plus what
    # sub-budget lateness catches up), the stream stays 300 ms behind its old grid.
    assert res['advance'] <= WINDOW + 2 * BUDGET / T + 5


def test_stall_with_catch_up_jumps(launch, probe):
    res = _stall_run(launch, probe, 'catch_up')
    final, du = res['final'], res['du']
    assert final.values['state'] == 'complete'
    assert int(final.values['stalls']) >= 1
    assert float(final.values['shifted [ms]']) == 0.0
    # The overdue samples are caught up in a burst: the drive skips samples, going on
    # faster than the most shift allows (its test's bound). How many it skips depends on
    # how fast this machine lets the burst out (150 when quiet, about 100 beside two busy
    # loops), so the bound is the policy's difference, not the burst's size.
    assert res['advance'] > WINDOW + 2 * BUDGET / T + 5
    assert res['jump_near'] > JUMP_FACTOR * du + 1e-9
    assert int(res['rest'].values['skipped commands']) > 0


def test_stall_with_abort_stops_under_control(launch, probe):
    # stall_budget 0.2 s: this loaded VM stalls the stream by itself for up to ~90 ms,
    # which the default 20 ms would abort on before the injected 300 ms stall.
    res = _stall_run(launch, probe, 'abort', budget=0.2)
    final = res['final']
    assert final.values['state'] == 'stopped'
    assert 'stall' in final.values['stop reason']
    assert probe.status(STREAM, lambda s: s.level == ERROR and 'stall' in s.message
                        and s.message.startswith('aborted:')) is not None
    u = probe.positions()
    assert u.shape[0] == int(final.values['published']) < 2000
    assert at_rest_tail(u, 50)
    assert saturated_samples(res['rest']) == 0


def test_a_stall_beyond_the_robot_command_timeout_is_never_resumed(launch, probe):
    """The servo gives the motion up after its command_timeout (0.1 s, the product's
    default on both sides) and holds; the compensator, 300 ms late, ends the stream
    holding the last command it sent (on_stall shift would resume the motion), names the
    robot's timeout, and sends nothing more. Issue 18, item 6: it resumed, and the goal
    SUCCEEDED."""
    r = ramp_trajectory(2000)
    _, comp = start_cell(launch, probe, r[0], servo={'mode': 'wall_clock',
                                                     'command_timeout': 0.1})
    final = _stalled_stream(probe, comp, r)
    assert final.values['state'] == 'stopped', final.values
    reason = final.values['stop reason']
    assert "longer than the robot's command timeout (100 ms" in reason, reason
    assert 'not resumed' in reason
    rest = probe.wait_status(DRIVE, lambda s: s.values.get('state') == 'at rest', 30,
                             'the drive at rest', since=final.t)
    probe.wait_heard(final, rest)
    u = probe.positions()
    published = int(final.values['published'])
    assert u.shape[0] == published == int(final.values['stop from sample']) < 2000
    # The drive gave up mid-motion and holds the last command it had: where it rests.
    assert int(rest.values['mid-motion command timeouts']) >= 1, rest.values
    y = np.array(probe.states[-1][1].position)
    np.testing.assert_allclose(y, u[-1], rtol=0, atol=1e-6)
