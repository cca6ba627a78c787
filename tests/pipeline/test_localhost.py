"""Localhost by default (issue 18, item 11): with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
the project's processes listen on loopback only (docs/pipeline.md, "Localhost by default").

* The runner (``fresh_domain_env``), tools/with_env and cell.launch.py give Fast DDS
  share/ff_bringup/dds/fastdds_localhost.xml under LOCALHOST, and leave a user's own
  profile, static peers and any other range alone.
* A servo_sim process started with the runner's environment has every UDP socket it
  listens on bound to 127.0.0.1, read from /proc. What is left on other addresses is the
  send sockets of the UDPv4 transport rmw_fastrtps adds itself: ports the kernel picked
  (bound to port 0), never one of the domain's RTPS ports.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import pytest

from ff_bringup.pipeline import executable, fresh_domain_env, localhost_profile

ROOT = Path(__file__).resolve().parents[2]
PROFILE = ROOT / 'src' / 'ff_bringup' / 'dds' / 'fastdds_localhost.xml'
NAMES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
NS = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def _without_profile(env: Mapping[str, str], **extra: str) -> dict[str, str]:
    """``env`` without Fast DDS profile variables (tools/with_env sets them), plus ``extra``."""
    return {**{k: v for k, v in env.items() if k not in NAMES}, **extra}


def _installed_profile() -> str:
    from ament_index_python.packages import get_package_share_directory

    return f'{get_package_share_directory("ff_bringup")}/dds/fastdds_localhost.xml'


# --- who gets the profile ---------------------------------------------------------------

def test_runner_gives_the_profile_under_localhost():
    env = fresh_domain_env(_without_profile(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'))
    assert env[NAMES[0]] == env[NAMES[1]] == _installed_profile()
    base = _without_profile(os.environ)
    base.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
    assert fresh_domain_env(base)[NAMES[0]] == _installed_profile()   # the runner's default


@pytest.mark.parametrize('own', [{NAMES[0]: '/cell/my_profile.xml'},
                                 {NAMES[1]: '/cell/my_fastdds3_profile.xml'},
                                 {NAMES[0]: '/cell/a.xml', NAMES[1]: '/cell/b.xml'}])
def test_runner_leaves_a_users_own_profile_alone(own):
    env = fresh_domain_env(_without_profile(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                                            **own))
    assert {n: env.get(n) for n in NAMES} == {n: own.get(n) for n in NAMES}
    assert localhost_profile({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', **own}) == {}


@pytest.mark.parametrize('scope', ['SUBNET', 'SYSTEM_DEFAULT', 'OFF', 'localhost'])
def test_runner_leaves_other_ranges_alone(scope):
    env = fresh_domain_env(_without_profile(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE=scope))
    assert not set(NAMES) & set(env)


def test_runner_leaves_static_peers_alone():
    """LOCALHOST with ROS_STATIC_PEERS reaches other hosts: loopback-only would cut them off."""
    env = fresh_domain_env(_without_profile(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                                            ROS_STATIC_PEERS='192.168.1.20'))
    assert not set(NAMES) & set(env)


def _with_env(env: Mapping[str, str]) -> dict[str, str]:
    """The environment tools/with_env gives a command, started with ``env``."""
    out = subprocess.run([str(ROOT / 'tools' / 'with_env'), sys.executable, '-c',
                          'import json, os; print(json.dumps(dict(os.environ)))'],
                         env=dict(env), capture_output=True, text=True, check=True, timeout=60)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_with_env_gives_the_profile_and_leaves_a_users_own_alone():
    base = _without_profile(os.environ)
    base.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
    got = _with_env(base)
    assert got['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert Path(got[NAMES[0]]).resolve() == Path(got[NAMES[1]]).resolve() == PROFILE.resolve()
    got = _with_env({**base, NAMES[0]: '/cell/my_profile.xml'})
    assert got[NAMES[0]] == '/cell/my_profile.xml' and NAMES[1] not in got
    assert not set(NAMES) & set(_with_env({**base, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}))
    assert not set(NAMES) & set(_with_env({**base, 'ROS_STATIC_PEERS': '192.168.1.20'}))


@pytest.fixture
def launch_env(launch_cell):
    """``launch_env(environment)`` -> each Node's additional_env from cell.launch.py."""
    def run(environment: Mapping[str, str]) -> list[Any]:
        return [node['additional_env'] for node in launch_cell(environment, bag='/tmp/b')]
    return run


def test_launch_gives_the_profile_only_under_localhost_without_ones_own(launch_env):
    envs = launch_env({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    assert len(envs) == 3
    assert all(e == dict.fromkeys(NAMES, _installed_profile()) for e in envs)
    own = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', NAMES[0]: '/cell/my_profile.xml'}
    assert launch_env(own) == [None] * 3
    peers = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_STATIC_PEERS': '192.168.1.20'}
    assert launch_env(peers) == [None] * 3
    assert launch_env({}) == [None] * 3           # unset: rcl's default range, SUBNET


# --- the profile ------------------------------------------------------------------------

def test_profile_is_a_default_participant_on_a_loopback_udp_transport():
    root = ET.parse(PROFILE).getroot()
    participant, = root.findall('p:participant', NS)
    assert participant.get('is_default_profile') == 'true'
    assert participant.findtext('p:rtps/p:useBuiltinTransports', namespaces=NS) == 'false'
    used = [t.text for t in participant.findall('p:rtps/p:userTransports/p:transport_id', NS)]
    descriptors = {d.findtext('p:transport_id', namespaces=NS): d
                   for d in root.findall('p:transport_descriptors/p:transport_descriptor', NS)}
    assert used == list(descriptors) and len(used) == 1
    udp = descriptors[used[0]]
    assert udp.findtext('p:type', namespaces=NS) == 'UDPv4'
    assert [a.text for a in udp.findall('p:interfaceWhiteList/*', NS)] == ['127.0.0.1']
    # rmw_fastrtps's own LOCALHOST transport reaches 32 processes; so must this one.
    assert udp.findtext('p:maxInitialPeersRange', namespaces=NS) == '32'


def test_installed_profile_is_the_source():
    installed = Path(_installed_profile())
    assert installed.is_file(), f'{installed} missing: rebuild the workspace (make build)'
    assert installed.read_bytes() == PROFILE.read_bytes()


# --- what a node binds ------------------------------------------------------------------

def _udp_sockets(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every UDP socket process ``pid`` holds, from /proc."""
    inodes = set()
    for fd in Path(f'/proc/{pid}/fd').iterdir():
        try:
            target = os.readlink(fd)
        except OSError:                      # closed meanwhile
            continue
        if target.startswith('socket:['):
            inodes.add(target[len('socket:['):-1])
    found = []
    for table, family in (('udp', socket.AF_INET), ('udp6', socket.AF_INET6)):
        for line in Path(f'/proc/{pid}/net/{table}').read_text().splitlines()[1:]:
            fields = line.split()
            if fields[9] not in inodes:
                continue
            address, port = fields[1].split(':')
            raw = bytes.fromhex(address)     # 32-bit words in host byte order
            if sys.byteorder == 'little':
                raw = b''.join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
            found.append((socket.inet_ntop(family, raw), int(port, 16)))
    return sorted(found)


def _rtps_ports(domain: int) -> set[int]:
    """Every port Fast DDS listens on in ``domain`` (RTPS 9.6.1.1 with Fast DDS's defaults:
    the multicast ports, the unicast ones of participants 0..119) and its unique-flow
    ports (7000..7399)."""
    base = 7400 + 250 * domain
    unicast = {base + offset + 2 * participant
               for offset in (10, 11) for participant in range(120)}
    return {base, base + 1} | unicast | set(range(7000, 7400))


def _ephemeral_ports() -> range:
    low, high = Path('/proc/sys/net/ipv4/ip_local_port_range').read_text().split()
    return range(int(low), int(high) + 1)


@pytest.fixture
def servo_process(graph, tmp_path) -> Iterator[Any]:
    """``start(env)`` -> the pid of a servo_sim process with ``env``, once it is ready and
    this process's node has discovered it (its discovery sockets are all open)."""
    from ros_helpers import wait_for

    probe = graph.node('localhost_probe')
    procs: list[subprocess.Popen[bytes]] = []

    def start(env: Mapping[str, str]) -> int:
        log = tmp_path / f'servo_{len(procs)}.log'
        with log.open('wb') as out:
            procs.append(subprocess.Popen([executable('servo_sim', 'node')], env=dict(env),
                                          stdout=out, stderr=subprocess.STDOUT,
                                          start_new_session=True))
        wait_for(lambda: ']: ready (' in log.read_text(errors='replace'), what='servo_sim ready')
        wait_for(lambda: 'servo_sim' in probe.get_node_names(), what='servo_sim discovered')
        return procs[-1].pid
    yield start
    for proc in procs:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.mark.ros
def test_node_listens_on_loopback_only(servo_process):
    """With the runner's environment (the profile from fresh_domain_env itself), no socket
    of the node is on another address but the send sockets of rmw_fastrtps's own UDPv4
    transport: kernel-picked ports, none of them an RTPS port."""
    env = fresh_domain_env(_without_profile(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'))
    assert env[NAMES[0]] == _installed_profile()
    domain = int(env['ROS_DOMAIN_ID'])
    rtps, ephemeral = _rtps_ports(domain), _ephemeral_ports()
    sockets = _udp_sockets(servo_process(env))
    loopback = [(a, p) for a, p in sockets if a in ('127.0.0.1', '::1')]
    others = [(a, p) for a, p in sockets if (a, p) not in loopback]
    assert any(p in rtps for _, p in loopback), f'no RTPS port on loopback: {sockets}'
    assert all(p in ephemeral and p not in rtps for _, p in others), \
        f'a socket on a non-loopback address that is not a send socket: {others}'


@pytest.mark.ros
def test_node_with_a_users_own_profile_is_left_to_it(servo_process, tmp_path):
    """The control: a profile of the user's own (here one that changes nothing) is kept,
    and the node listens on every interface as Fast DDS does by default."""
    own = tmp_path / 'my_profile.xml'
    own.write_text(f'<profiles xmlns="{NS["p"]}"><participant profile_name="mine"/></profiles>\n',
                   encoding='utf-8')
    env = fresh_domain_env(_without_profile(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                                            FASTRTPS_DEFAULT_PROFILES_FILE=str(own)))
    assert env[NAMES[0]] == str(own) and NAMES[1] not in env
    rtps = _rtps_ports(int(env['ROS_DOMAIN_ID']))
    sockets = _udp_sockets(servo_process(env))
    assert any(a == '0.0.0.0' and p in rtps for a, p in sockets), sockets
