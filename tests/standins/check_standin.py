#!/usr/bin/env python3
"""Self-check of ros2_kortex_standin.py, as an independent ROS 2 client over zenoh.

Run: python check_standin.py   (exit 0 when every check passes; the last line reads
"N passed, N failed").  It starts the stand-in as a subprocess on a free loopback port and talks
to it the way an rmw_zenoh node would: keys and liveliness tokens as ros2/rmw_zenoh's
liveliness_utils.cpp writes them, the 33-byte attachment of attachment_helpers.cpp, services as
rmw_client_data.cpp calls them (a get on the service key, target ALL_COMPLETE, no consolidation,
the request's CDR and an attachment; the reply must echo the sequence number and the GID), and
CDR through rosbags' Jazzy type store.  It imports nothing from the stand-in: the expected keys,
tokens and hashes are written out below.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import unittest

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

HERE = os.path.dirname(os.path.abspath(__file__))
STANDIN = os.path.join(HERE, 'ros2_kortex_standin.py')

# RIHS01 hashes.  The first two are published (docs/hardware-facts.md, made with rosbags);
# GoalStatusArray and CancelGoal match an independent codec's golden keys; the control_msgs and
# example_interfaces ones were computed with rosidl's rules and agree with the bridge's own
# calculator on their prefixes (ParallelGripperCommand_SendGoal 567c3737..., _GetResult e4c7f0e8...).
H = {
    'JointTrajectory': '179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e',
    'JointState': 'a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e',
    'GoalStatusArray': '6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e',
    'CancelGoal': '573d8b0a534451d7bc2ac8c5ffde8ac14b8593b7001175d0cd6516dcbeb8689a',
    'ParallelGripperCommand_SendGoal': '567c37373fed1260adbe047415688c73e4f3e94b2e3982761ecc71fd63d710a7',
    'ParallelGripperCommand_GetResult': 'e4c7f0e8a831ce5625ed20abcd13796406d945f92ebc7ad5972e0b0d29b381bd',
    'ParallelGripperCommand_FeedbackMessage': 'c61f4cf99d06c5a3e24bed17c2910bdf66a30d89461e2ac7b5fd538a34b022cc',
    'Bool': '4765c142500f8fd4e1a32fb3edd7b7d9d822a16ec270445f5120e772c5f9aed5',
    'Trigger': 'cfeeee47f8105dd7685e4c92d46d4074669cb1c477402be1dea37486542a69e0',
}

DOMAIN = 3
NS = 'left'
PREFIX = 'left_'
JOINTS = [f'{PREFIX}joint_{i}' for i in range(1, 8)]
GRIPPER = f'{PREFIX}robotiq_85_left_knuckle_joint'
INITIAL = [3.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

TS = get_typestore(Stores.ROS2_JAZZY)
_NAMES = {}


def _register(name, text):
    t = get_types_from_msg(text, name)
    (rb,) = t.keys()
    TS.register(t)
    _NAMES[name] = rb


for _a, _goal, _res in (
        ('control_msgs/action/ParallelGripperCommand', 'sensor_msgs/msg/JointState command',
         'sensor_msgs/msg/JointState state\nbool stalled\nbool reached_goal'),
        ('control_msgs/action/GripperCommand', 'control_msgs/msg/GripperCommand command',
         'float64 position\nfloat64 effort\nbool stalled\nbool reached_goal')):
    if _a.endswith('/GripperCommand'):
        _register('control_msgs/msg/GripperCommand', 'float64 position\nfloat64 max_effort')
    _register(f'{_a}_Goal', _goal)
    _register(f'{_a}_Result', _res)
    _register(f'{_a}_SendGoal_Request', f'unique_identifier_msgs/msg/UUID goal_id\n{_a}_Goal goal')
    _register(f'{_a}_SendGoal_Response', 'bool accepted\nbuiltin_interfaces/msg/Time stamp')
    _register(f'{_a}_GetResult_Request', 'unique_identifier_msgs/msg/UUID goal_id')
    _register(f'{_a}_GetResult_Response', f'int8 status\n{_a}_Result result')
_register('example_interfaces/msg/Bool', 'bool data')
_register('example_interfaces/srv/Trigger_Request', 'uint8 structure_needs_at_least_one_member')
_register('example_interfaces/srv/Trigger_Response', 'bool success\nstring message')
_register('action_msgs/srv/CancelGoal_Request', 'action_msgs/msg/GoalInfo goal_info')
_register('action_msgs/srv/CancelGoal_Response', 'int8 return_code\naction_msgs/msg/GoalInfo[] goals_canceling')

PGC = 'control_msgs/action/ParallelGripperCommand'
GC = 'control_msgs/action/GripperCommand'


def T(name):
    return TS.types[_NAMES.get(name, name)]


def enc(obj, name):
    return bytes(TS.serialize_cdr(obj, _NAMES.get(name, name), little_endian=True))


def dec(data, name):
    return TS.deserialize_cdr(data, _NAMES.get(name, name))


def stamp(ns=0):
    return T('builtin_interfaces/msg/Time')(sec=ns // 10**9, nanosec=ns % 10**9)


def dur(s):
    ns = int(round(s * 1e9))
    return T('builtin_interfaces/msg/Duration')(sec=ns // 10**9, nanosec=ns % 10**9)


def trajectory(points, names=None, stamp_ns=0):
    P = T('trajectory_msgs/msg/JointTrajectoryPoint')
    pts = []
    for p in points:
        pts.append(P(positions=np.array(p.get('pos', []), dtype=np.float64),
                     velocities=np.array(p.get('vel', []), dtype=np.float64),
                     accelerations=np.array(p.get('acc', []), dtype=np.float64),
                     effort=np.array(p.get('eff', []), dtype=np.float64),
                     time_from_start=dur(p['t'])))
    msg = T('trajectory_msgs/msg/JointTrajectory')(
        header=T('std_msgs/msg/Header')(stamp=stamp(stamp_ns), frame_id=''),
        joint_names=list(names or JOINTS), points=pts)
    return enc(msg, 'trajectory_msgs/msg/JointTrajectory')


def att(seq, gid):
    return struct.pack('<qqB', seq, time.time_ns(), 16) + gid


def parse_att(raw):
    assert raw is not None and len(raw) == 33 and raw[16] == 0x10, raw
    seq, ts = struct.unpack_from('<qq', raw)
    return seq, ts, raw[17:]


def free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def si_started(si):
    return si.t_ready


class StandIn:
    def __init__(self, *extra, control):
        self.port = free_port()
        self.endpoint = f'tcp/127.0.0.1:{self.port}'
        self.report = tempfile.mktemp(prefix='standin-report-', suffix='.json')
        self.control = control
        self.stderr = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            [sys.executable, STANDIN, '--listen', self.endpoint, '--control', control,
             '--report', self.report, *extra],
            stdout=subprocess.PIPE, stderr=self.stderr, text=True)
        t0 = time.monotonic()
        line = self.proc.stdout.readline()
        if line.strip() != 'standin ready':
            self.stderr.seek(0)
            raise RuntimeError(f'stand-in did not start: {line!r} {self.stderr.read()[-3000:]!r}')
        self.startup_s = time.monotonic() - t0
        self.t_ready = time.monotonic()
        conf = zenoh.Config()
        conf.insert_json5('mode', '"peer"')
        conf.insert_json5('connect/endpoints', json.dumps([self.endpoint]))
        conf.insert_json5('listen/endpoints', '[]')
        conf.insert_json5('scouting/multicast/enabled', 'false')
        self.session = zenoh.open(conf)
        self.gid = os.urandom(16)
        self.seq = 0
        self.lock = threading.Lock()
        for _ in range(100):
            if self.session.info.peers_zid():
                break
            time.sleep(0.02)
        self.zid = str(self.session.info.peers_zid()[0])

    def next_seq(self):
        with self.lock:
            self.seq += 1
            return self.seq

    def call(self, key, payload, timeout=5.0, attach=True):
        """A service call as rmw_zenoh's ClientData::send_request makes it; returns the reply's
        payload (bytes) after checking its attachment, or None without a reply."""
        seq = self.next_seq()
        replies = self.session.get(
            key, payload=payload, attachment=att(seq, self.gid) if attach else None,
            target=zenoh.QueryTarget.ALL_COMPLETE, consolidation=zenoh.ConsolidationMode.NONE,
            timeout=timeout)
        for reply in replies:
            if reply.ok is None:
                continue
            s = reply.ok
            rseq, _, rgid = parse_att(s.attachment.to_bytes())
            assert rseq == seq and rgid == self.gid, (rseq, seq, rgid, self.gid)
            assert str(s.key_expr) == key, (str(s.key_expr), key)
            return s.payload.to_bytes()
        return None

    def status(self):
        for reply in self.session.get(f'{self.control}/status', timeout=3.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        raise AssertionError('no status reply')

    def command(self, obj):
        self.session.put(f'{self.control}/command', json.dumps(obj).encode())

    def stop(self):
        try:
            self.session.close()
        except Exception:
            pass
        t0 = time.monotonic()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            rc = self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = None
        return rc, time.monotonic() - t0


def key(name, typ, h):
    return f'{DOMAIN}/{NS}/{name}/{typ}/RIHS01_{h}'


K_TRAJ = key('joint_trajectory_controller/joint_trajectory', 'trajectory_msgs::msg::dds_::JointTrajectory_', H['JointTrajectory'])
K_JS = key('joint_states', 'sensor_msgs::msg::dds_::JointState_', H['JointState'])
ACT = 'robotiq_gripper_controller/gripper_cmd/_action'
K_SEND = key(f'{ACT}/send_goal', 'control_msgs::action::dds_::ParallelGripperCommand_SendGoal_', H['ParallelGripperCommand_SendGoal'])
K_RESULT = key(f'{ACT}/get_result', 'control_msgs::action::dds_::ParallelGripperCommand_GetResult_', H['ParallelGripperCommand_GetResult'])
K_CANCEL = key(f'{ACT}/cancel_goal', 'action_msgs::srv::dds_::CancelGoal_', H['CancelGoal'])
K_STATUS = key(f'{ACT}/status', 'action_msgs::msg::dds_::GoalStatusArray_', H['GoalStatusArray'])
K_FAULT = key('fault_controller/internal_fault', 'example_interfaces::msg::dds_::Bool_', H['Bool'])
K_RESET = key('fault_controller/reset_fault', 'example_interfaces::srv::dds_::Trigger_', H['Trigger'])


class JointStates:
    """Every joint state received, decoded, with its attachment."""

    def __init__(self, session):
        self.lock = threading.Lock()
        self.samples = []  # (recv_monotonic, seq, stamp_ns, gid, msg)
        self.errors = []
        self.sub = session.declare_subscriber(K_JS, self._on)

    def _on(self, sample):
        try:
            seq, ts, gid = parse_att(sample.attachment.to_bytes() if sample.attachment else None)
            msg = dec(sample.payload.to_bytes(), 'sensor_msgs/msg/JointState')
            with self.lock:
                self.samples.append((time.monotonic(), seq, ts, gid, msg))
                if len(self.samples) > 200000:
                    del self.samples[:100000]
        except Exception as exc:  # pragma: no cover
            self.errors.append(repr(exc))

    def last(self):
        with self.lock:
            return self.samples[-1][4]

    def window(self, t0, t1):
        with self.lock:
            return [s for s in self.samples if t0 <= s[0] < t1]

    def positions(self):
        m = self.last()
        return dict(zip(m.name, (float(x) for x in m.position)))


def uuid_msg(u):
    return T('unique_identifier_msgs/msg/UUID')(uuid=np.frombuffer(u, dtype=np.uint8).copy())


def js_cmd(pos):
    return T('sensor_msgs/msg/JointState')(
        header=T('std_msgs/msg/Header')(stamp=stamp(), frame_id=''), name=[GRIPPER],
        position=np.array(pos, dtype=np.float64), velocity=np.array([], dtype=np.float64),
        effort=np.array([], dtype=np.float64))


class CheckStandIn(unittest.TestCase):
    si: StandIn

    @classmethod
    def setUpClass(cls):
        cls.si = StandIn('--domain', str(DOMAIN), '--namespace', NS, '--joint-prefix', PREFIX,
                         '--initial-joints', ','.join(map(str, INITIAL)),
                         control=f'check/{os.getpid()}')
        cls.js = JointStates(cls.si.session)
        cls.traj_pub = cls.si.session.declare_publisher(K_TRAJ)
        cls.traj_seq = 0
        cls.sent = 0
        cls.fault_samples = []
        cls.fault_sub = cls.si.session.declare_subscriber(
            K_FAULT, lambda s: cls.fault_samples.append(
                (time.monotonic(), parse_att(s.attachment.to_bytes()),
                 dec(s.payload.to_bytes(), 'example_interfaces/msg/Bool').data)))
        cls.status_samples = []
        cls.status_sub = cls.si.session.declare_subscriber(
            K_STATUS, lambda s: cls.status_samples.append(
                dec(s.payload.to_bytes(), 'action_msgs/msg/GoalStatusArray')))
        deadline = time.monotonic() + 3
        while not cls.js.samples and time.monotonic() < deadline:
            time.sleep(0.01)

    @classmethod
    def tearDownClass(cls):
        rc, took = cls.si.stop()
        cls.stop_rc, cls.stop_s = rc, took

    # -- helpers ------------------------------------------------------------------------
    def send_traj(self, payload, with_attachment=True):
        type(self).traj_seq += 1
        type(self).sent += 1
        self.traj_pub.put(payload, attachment=att(self.traj_seq, self.si.gid) if with_attachment else None)

    def arm(self):
        p = self.js.positions()
        return [p[j] for j in JOINTS]

    def wait_status(self, pred, timeout=2.0):
        deadline = time.monotonic() + timeout
        st = self.si.status()
        while not pred(st) and time.monotonic() < deadline:
            time.sleep(0.02)
            st = self.si.status()
        return st

    def send_goal(self, pos, action=PGC, key=K_SEND, uuid=None, si=None):
        si = si or self.si
        u = uuid or os.urandom(16)
        if action == PGC:
            goal = T(f'{PGC}_Goal')(command=js_cmd(pos))
        else:
            goal = T(f'{GC}_Goal')(command=T('control_msgs/msg/GripperCommand')(position=pos[0], max_effort=25.0))
        req = T(f'{action}_SendGoal_Request')(goal_id=uuid_msg(u), goal=goal)
        raw = si.call(key, enc(req, f'{action}_SendGoal_Request'))
        self.assertIsNotNone(raw, 'no send_goal reply')
        return u, dec(raw, f'{action}_SendGoal_Response')

    def get_result(self, u, timeout=5.0, action=PGC, key=K_RESULT, si=None):
        si = si or self.si
        req = T(f'{action}_GetResult_Request')(goal_id=uuid_msg(u))
        raw = si.call(key, enc(req, f'{action}_GetResult_Request'), timeout=timeout)
        self.assertIsNotNone(raw, 'no get_result reply')
        return dec(raw, f'{action}_GetResult_Response')

    # -- checks -------------------------------------------------------------------------
    def test_01_liveliness_tokens(self):
        tokens = []
        for r in self.si.session.liveliness().get(f'@ros2_lv/{DOMAIN}/**', timeout=2.0):
            if r.ok is not None:
                tokens.append(str(r.ok.key_expr))
        zid = self.si.zid
        self.assertRegex(zid, r'^[0-9a-f]{1,32}$')
        ns = f'%{NS}'
        want = {
            'MS': ('joint_trajectory_controller', '%left%joint_trajectory_controller%joint_trajectory',
                   'trajectory_msgs::msg::dds_::JointTrajectory_', H['JointTrajectory'], '::,:,:,:,,'),
            'MP': ('joint_state_broadcaster', '%left%joint_states', 'sensor_msgs::msg::dds_::JointState_',
                   H['JointState'], '::,:,:,:,,'),
            'SS': ('robotiq_gripper_controller', '%left%robotiq_gripper_controller%gripper_cmd%_action%send_goal',
                   'control_msgs::action::dds_::ParallelGripperCommand_SendGoal_',
                   H['ParallelGripperCommand_SendGoal'], '::,10:,:,:,,'),
        }
        nodes = {}
        for t in tokens:
            m = re.fullmatch(rf'@ros2_lv/{DOMAIN}/{zid}/(\d+)/(\d+)/NN/%/{ns}/([a-z_]+)', t)
            if m:
                self.assertEqual(m.group(1), m.group(2), t)
                nodes[m.group(3)] = m.group(1)
        for node in ('joint_trajectory_controller', 'joint_state_broadcaster',
                     'robotiq_gripper_controller', 'fault_controller'):
            self.assertIn(node, nodes, tokens)
        for kind, (node, topic, typ, h, qos) in want.items():
            pat = (rf'@ros2_lv/{DOMAIN}/{zid}/{nodes[node]}/\d+/{kind}/%/{ns}/{node}/{re.escape(topic)}/'
                   rf'{re.escape(typ)}/RIHS01_{h}/{re.escape(qos)}')
            self.assertTrue(any(re.fullmatch(pat, t) for t in tokens), (pat, tokens))
        status_tok = [t for t in tokens if '%_action%status/' in t]
        self.assertEqual(len(status_tok), 1, tokens)
        self.assertTrue(status_tok[0].endswith(f'/action_msgs::msg::dds_::GoalStatusArray_/RIHS01_{H["GoalStatusArray"]}/:1:,1:,:,:,,'))
        for t in tokens:
            self.assertNotIn('//', t)
            parts = t.split('/')
            self.assertIn(len(parts), (9, 13), t)
        self.assertIn(f'%left%fault_controller%reset_fault/example_interfaces::srv::dds_::Trigger_/RIHS01_{H["Trigger"]}/::,10:,:,:,,',
                      '\n'.join(tokens))

    def test_02_joint_states_1khz(self):
        time.sleep(1.2)
        t1 = time.monotonic()
        win = self.js.window(t1 - 1.0, t1)
        self.assertGreater(len(win), 900, len(win))
        self.assertLess(len(win), 1100, len(win))
        seqs = [s[1] for s in win]
        self.assertEqual(seqs, list(range(seqs[0], seqs[0] + len(seqs))))  # no loss, in order
        self.assertEqual(len({s[3] for s in win}), 1)  # one GID
        m = win[-1][4]
        self.assertEqual(list(m.name), JOINTS + [GRIPPER])
        self.assertEqual((len(m.position), len(m.velocity), len(m.effort)), (8, 8, 8))
        self.assertLess(abs(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 - time.time()), 1.0)
        self.assertEqual(self.js.errors, [])
        self.assertAlmostEqual(float(m.position[0]), 3.1, places=9)

    def test_03_refuses_nonzero_last_velocity(self):
        before = self.arm()
        st0 = self.si.status()
        q = list(before)
        q[1] = 0.5
        self.send_traj(trajectory([{'t': 0.3, 'pos': q, 'vel': [0, 0.1, 0, 0, 0, 0, 0]}]))
        st = self.wait_status(lambda s: s['trajectories']['refused'] > st0['trajectories']['refused'])
        self.assertEqual(st['trajectories']['refusals'].get('nonzero_last_velocity'), 1, st)
        self.assertIn(f'Velocity of last trajectory point of joint {PREFIX}joint_2 is not zero',
                      st['trajectories']['last_refusal'])
        time.sleep(0.4)
        self.assertEqual(self.arm(), before)

    def test_04_one_point_positions_only_interpolates(self):
        start = self.arm()
        q = list(start)
        q[1] = 0.3
        t0 = time.monotonic()
        self.send_traj(trajectory([{'t': 0.4, 'pos': q}]))
        mids = []
        while time.monotonic() - t0 < 0.7:
            mids.append((time.monotonic() - t0, self.arm()[1]))
            time.sleep(0.01)
        mid = [v for t, v in mids if 0.15 < t < 0.3]
        self.assertTrue(mid and all(0.01 < v < 0.29 for v in mid), mids)
        self.assertTrue(all(b >= a - 1e-12 for (_, a), (_, b) in zip(mids, mids[1:])), 'not monotonic')
        self.assertAlmostEqual(self.arm()[1], 0.3, places=9)
        st = self.si.status()
        self.assertAlmostEqual(st['commanded_end'][1], 0.3)

    def test_05_two_points_ending_at_rest(self):
        start = self.arm()
        a, b = list(start), list(start)
        a[3], b[3] = 0.2, 0.4
        va = [0.0] * 7
        va[3] = 0.5
        t0 = time.monotonic()
        # joint names in another order: matched by name
        order = [6, 5, 4, 3, 2, 1, 0]
        names = [JOINTS[i] for i in order]
        self.send_traj(trajectory([{'t': 0.25, 'pos': [a[i] for i in order], 'vel': [va[i] for i in order]},
                                   {'t': 0.5, 'pos': [b[i] for i in order], 'vel': [0.0] * 7}], names=names))
        samples = []
        while time.monotonic() - t0 < 0.8:
            samples.append((time.monotonic() - t0, self.arm()[3]))
            time.sleep(0.01)
        early = [v for t, v in samples if 0.08 < t < 0.2]
        late = [v for t, v in samples if 0.33 < t < 0.45]
        self.assertTrue(early and all(0.0 < v < 0.25 for v in early), samples)
        self.assertTrue(late and all(0.2 < v < 0.4 for v in late), samples)
        self.assertAlmostEqual(self.arm()[3], 0.4, places=9)
        self.assertEqual(self.arm()[1], 0.3)  # other joints held

    def test_06_continuous_joint_wraps(self):
        start = self.arm()
        self.assertAlmostEqual(start[0], 3.1, places=9)
        q = list(start)
        q[0] = 3.3
        t0 = time.monotonic()
        self.send_traj(trajectory([{'t': 0.3, 'pos': q}]))
        seen = []
        while time.monotonic() - t0 < 0.55:
            seen.append(self.arm()[0])
            time.sleep(0.005)
        # never through 0: every reading within 0.25 rad of +-pi
        self.assertTrue(all(abs(v) > math.pi - 0.25 for v in seen), seen)
        end = self.arm()[0]
        self.assertAlmostEqual(end, 3.3 - 2 * math.pi, places=6)  # about -2.983
        self.assertTrue(any(v > 3.1 for v in seen) and any(v < 0 for v in seen), seen)
        # a command given wrapped (near -2.98 -> 3.4 - 2 pi) moves 0.1 rad, not around
        q[0] = 3.4
        self.send_traj(trajectory([{'t': 0.1, 'pos': q}]))
        time.sleep(0.25)
        self.assertAlmostEqual(self.arm()[0], 3.4 - 2 * math.pi, places=6)

    def test_07_gripper_closes(self):
        t0 = time.monotonic()
        u, resp = self.send_goal([0.8])
        self.assertTrue(resp.accepted)
        self.assertGreater(resp.stamp.sec, 0)
        res = self.get_result(u)
        took = time.monotonic() - t0
        self.assertEqual(res.status, 4)  # SUCCEEDED
        self.assertTrue(res.result.reached_goal)
        self.assertFalse(res.result.stalled)
        self.assertAlmostEqual(float(res.result.state.position[0]), 0.8, delta=0.011)
        self.assertTrue(0.45 < took < 1.0, took)
        self.assertAlmostEqual(self.js.positions()[GRIPPER], 0.8, delta=0.011)
        # a finished goal's result is answered at once, the status array lists it SUCCEEDED
        t1 = time.monotonic()
        self.assertEqual(self.get_result(u).status, 4)
        self.assertLess(time.monotonic() - t1, 0.5)
        time.sleep(0.05)
        last = self.status_samples[-1]
        self.assertIn((bytes(bytearray(u)), 4),
                      [(bytes(bytearray(s.goal_info.goal_id.uuid)), s.status) for s in last.status_list])

    def test_08_preempted_goal_ends_canceled(self):
        u1, r1 = self.send_goal([0.0])
        self.assertTrue(r1.accepted)
        box = {}
        th = threading.Thread(target=lambda: box.setdefault('r', self.get_result(u1)))
        th.start()
        time.sleep(0.15)
        u2, r2 = self.send_goal([0.8])
        self.assertTrue(r2.accepted)
        th.join(3)
        self.assertEqual(box['r'].status, 5)  # CANCELED
        self.assertEqual(len(box['r'].result.state.position), 0)  # empty result
        self.assertFalse(box['r'].result.reached_goal)
        res2 = self.get_result(u2)
        self.assertEqual(res2.status, 4)
        self.assertTrue(res2.result.reached_goal)

    def test_09_object_stalls_goal_succeeds_stalled(self):
        u, r = self.send_goal([0.0])
        self.assertEqual(self.get_result(u).status, 4)
        self.si.command({'object_at': 0.4})
        time.sleep(0.05)
        t0 = time.monotonic()
        u, r = self.send_goal([0.8])
        self.assertTrue(r.accepted)
        res = self.get_result(u, timeout=5)  # held open ~1.3 s: the 1 kHz loop must keep going
        t1 = time.monotonic()
        took = t1 - t0
        self.assertEqual(res.status, 4)
        self.assertTrue(res.result.stalled)
        self.assertFalse(res.result.reached_goal)
        self.assertAlmostEqual(float(res.result.state.position[0]), 0.4, delta=1e-6)
        self.assertTrue(1.2 < took < 1.6, took)
        rate = len(self.js.window(t0, t1)) / (t1 - t0)
        self.assertGreater(rate, 900, rate)
        self.si.command({'object_at': None})
        u, r = self.send_goal([0.0])
        self.assertEqual(self.get_result(u).status, 4)

    def test_10_unknown_goal_and_cancel(self):
        t0 = time.monotonic()
        res = self.get_result(os.urandom(16))
        self.assertEqual(res.status, 0)  # STATUS_UNKNOWN at once
        self.assertLess(time.monotonic() - t0, 0.5)
        u, r = self.send_goal([0.8])
        self.assertTrue(r.accepted)
        time.sleep(0.1)
        req = T('action_msgs/srv/CancelGoal_Request')(goal_info=T('action_msgs/msg/GoalInfo')(
            goal_id=uuid_msg(u), stamp=stamp(0)))
        raw = self.si.call(K_CANCEL, enc(req, 'action_msgs/srv/CancelGoal_Request'))
        resp = dec(raw, 'action_msgs/srv/CancelGoal_Response')
        self.assertEqual(resp.return_code, 0)
        self.assertEqual([bytes(bytearray(g.goal_id.uuid)) for g in resp.goals_canceling], [u])
        res = self.get_result(u)
        self.assertEqual(res.status, 5)
        pos = self.js.positions()[GRIPPER]
        self.assertTrue(0.05 < pos < 0.75, pos)  # held where it was
        # cancelling it again: it is terminal now
        resp = dec(self.si.call(K_CANCEL, enc(req, 'action_msgs/srv/CancelGoal_Request')),
                   'action_msgs/srv/CancelGoal_Response')
        self.assertEqual(resp.return_code, 3)

    def test_11_bad_input_is_counted(self):
        st0 = self.si.status()
        self.send_traj(trajectory([{'t': 0.3, 'pos': self.arm()}]), with_attachment=False)
        self.traj_pub.put(b'\x00\x01\x00\x00\xff\xff', attachment=att(999, self.si.gid))
        type(self).sent += 1
        self.traj_pub.put(trajectory([{'t': 0.3, 'pos': self.arm()}]), attachment=b'short')
        self.si.session.put(f'{self.si.control}/command', b'{not json')
        self.si.session.put(f'{self.si.control}/command', json.dumps({'warp': 9}).encode())
        # a service request without attachment gets no reply (rmw_zenoh's take_request fails)
        self.assertIsNone(self.si.call(K_SEND, b'\x00\x01\x00\x00', timeout=0.5, attach=False))
        # refusals by reason
        q = self.arm()
        self.send_traj(trajectory([{'t': 0.3, 'pos': q[:6]}], names=JOINTS[:6]))
        self.send_traj(trajectory([{'t': 0.3, 'pos': q}, {'t': 0.3, 'pos': q}]))
        self.send_traj(trajectory([{'t': 0.3, 'pos': q[:6]}]))
        self.send_traj(trajectory([{'t': 0.3, 'pos': q, 'eff': [0.0] * 7}]))
        self.send_traj(trajectory([]))
        self.send_traj(trajectory([{'t': 0.3, 'pos': [math.nan] + q[1:]}]))
        self.send_traj(trajectory([{'t': 0.3, 'pos': q}], stamp_ns=time.time_ns() - 10**9))
        st = self.wait_status(lambda s: s['bad_command'] >= st0['bad_command'] + 2 and
                              s['trajectories']['refused'] >= st0['trajectories']['refused'] + 7)
        self.assertEqual(st['bad_attachment'] - st0['bad_attachment'], 3)  # 2 topic + 1 service
        self.assertEqual(st['bad_cdr'] - st0['bad_cdr'], 1)
        self.assertEqual(st['bad_command'] - st0['bad_command'], 2)
        r = st['trajectories']['refusals']
        for reason in ('joint_names', 'time_not_increasing', 'sizes', 'effort', 'empty', 'nonfinite',
                       'ends_in_past'):
            self.assertEqual(r.get(reason), 1, (reason, r))
        self.assertEqual(self.si.proc.poll(), None)

    def test_12_fault_and_reset(self):
        st0 = self.si.status()
        self.assertFalse(st0['fault']['active'])
        n0 = len(self.fault_samples)
        self.assertTrue(n0 > 0 and self.fault_samples[-1][2] is False)
        self.si.command({'fault': True})
        deadline = time.monotonic() + 1
        while not (self.fault_samples and self.fault_samples[-1][2]) and time.monotonic() < deadline:
            time.sleep(0.01)
        self.assertTrue(self.fault_samples[-1][2], 'internal_fault not true')
        before = self.arm()
        q = list(before)
        q[5] = 0.2
        self.send_traj(trajectory([{'t': 0.2, 'pos': q}]))
        st = self.wait_status(lambda s: s['trajectories']['ignored'] > st0['trajectories']['ignored'])
        self.assertEqual(st['trajectories']['ignored'], st0['trajectories']['ignored'] + 1)
        self.assertTrue(st['fault']['active'])
        t0 = time.monotonic()
        time.sleep(0.4)
        self.assertEqual(self.arm(), before)
        self.assertGreater(len(self.js.window(t0, time.monotonic())), 300)  # still flowing
        u, r = self.send_goal([0.5])
        self.assertFalse(r.accepted)
        # 10 Hz while faulted
        t1 = time.monotonic()
        time.sleep(0.5)
        n = len([s for s in self.fault_samples if s[0] >= t1])
        self.assertTrue(3 <= n <= 7, n)
        raw = self.si.call(K_RESET, enc(T('example_interfaces/srv/Trigger_Request')(
            structure_needs_at_least_one_member=0), 'example_interfaces/srv/Trigger_Request'))
        resp = dec(raw, 'example_interfaces/srv/Trigger_Response')
        self.assertTrue(resp.success)
        time.sleep(0.15)
        self.assertFalse(self.fault_samples[-1][2])
        st = self.si.status()
        self.assertFalse(st['fault']['active'])
        self.assertEqual((st['fault']['faults'], st['fault']['resets']), (1, 1))
        self.send_traj(trajectory([{'t': 0.2, 'pos': q}]))
        time.sleep(0.4)
        self.assertAlmostEqual(self.arm()[5], 0.2, places=9)

    def test_13_status_counts_match(self):
        st = self.si.status()
        t = st['trajectories']
        # every trajectory sent but the one without attachment and the one with bad CDR
        self.assertEqual(t['received'], self.sent - 2)
        self.assertEqual(t['received'], t['accepted'] + t['refused'] + t['ignored'])
        self.assertEqual(t['accepted'], 5)
        self.assertEqual(t['refused'], 8)
        self.assertEqual(t['ignored'], 1)
        g = st['gripper']
        self.assertEqual(g['accepted'], 7)
        self.assertEqual(g['refused'], 1)
        self.assertEqual(g['goals'], 8)
        self.assertEqual(g['canceled'], 2)
        self.assertEqual(g['stalled'], 1)
        self.assertEqual(g['succeeded'], 5)
        self.assertEqual(st['beyond_limits'], 0)
        self.assertGreater(st['joint_states']['published'], 3000)
        self.assertEqual(len(st['joints']), 7)
        self.assertAlmostEqual(st['joints'][0], 3.4 - 2 * math.pi, places=6)
        self.assertTrue(st['controller_active'])


    def test_14_runtime_switches(self):
        st0 = self.si.status()
        self.si.command({'controller_active': False})
        time.sleep(0.05)
        before = self.arm()
        q = list(before)
        q[2] = 0.1
        self.send_traj(trajectory([{'t': 0.1, 'pos': q}]))
        st = self.wait_status(lambda s: s['trajectories']['ignored'] > st0['trajectories']['ignored'])
        self.assertFalse(st['controller_active'])
        time.sleep(0.2)
        self.assertEqual(self.arm(), before)
        self.si.command({'controller_active': True})
        time.sleep(0.05)
        self.send_traj(trajectory([{'t': 0.1, 'pos': q}]))
        time.sleep(0.3)
        self.assertAlmostEqual(self.arm()[2], 0.1, places=9)
        # joint states off and on
        self.si.command({'joint_states': False})
        time.sleep(0.1)
        t0 = time.monotonic()
        time.sleep(0.3)
        self.assertEqual(len(self.js.window(t0, time.monotonic())), 0)
        self.si.command({'joint_states': True})
        time.sleep(0.2)
        self.assertGreater(len(self.js.window(time.monotonic() - 0.1, time.monotonic())), 50)
        # gripper goals refused on command
        self.si.command({'refuse_gripper_goals': True})
        time.sleep(0.05)
        u, r = self.send_goal([0.3])
        self.assertFalse(r.accepted)
        self.assertEqual(self.get_result(u).status, 0)  # a refused goal is unknown
        self.si.command({'refuse_gripper_goals': False})
        time.sleep(0.05)
        u, r = self.send_goal([0.3])
        self.assertTrue(r.accepted)
        self.assertEqual(self.get_result(u).status, 4)
        st = self.si.status()
        self.assertEqual(st['gripper']['refused'] - st0['gripper']['refused'], 1)
        self.assertEqual(st['trajectories']['ignored'] - st0['trajectories']['ignored'], 1)


class CheckHumbleDefaults(unittest.TestCase):
    """--distro humble: literal TypeHashNotSupported, GripperCommand, no fault controller,
    default namespace '/', and a clean, prompt SIGTERM with the report written."""

    def test_humble(self):
        si = StandIn('--distro', 'humble', '--no-fault-controller', '--rate-hz', '200',
                     '--joint-states-for-s', '1.5', control=f'checkh/{os.getpid()}')
        got = []
        sub = si.session.declare_subscriber(
            '0/joint_states/sensor_msgs::msg::dds_::JointState_/TypeHashNotSupported',
            lambda s: got.append(time.monotonic()))
        try:
            tokens = [str(r.ok.key_expr) for r in si.session.liveliness().get('@ros2_lv/0/**', timeout=2.0)
                      if r.ok is not None]
            self.assertTrue(any(re.fullmatch(
                rf'@ros2_lv/0/{si.zid}/\d+/\d+/SS/%/%/robotiq_gripper_controller/'
                r'%robotiq_gripper_controller%gripper_cmd%_action%send_goal/'
                r'control_msgs::action::dds_::GripperCommand_SendGoal_/TypeHashNotSupported/::,10:,:,:,,', t)
                for t in tokens), tokens)
            self.assertFalse(any('fault_controller' in t for t in tokens), tokens)
            self.assertTrue(all('RIHS01' not in t for t in tokens))
            ks = '0/robotiq_gripper_controller/gripper_cmd/_action/send_goal/control_msgs::action::dds_::GripperCommand_SendGoal_/TypeHashNotSupported'
            kr = '0/robotiq_gripper_controller/gripper_cmd/_action/get_result/control_msgs::action::dds_::GripperCommand_GetResult_/TypeHashNotSupported'
            c = CheckStandIn('test_07_gripper_closes')
            u, r = c.send_goal([0.8], action=GC, key=ks, si=si)
            self.assertTrue(r.accepted)
            res = c.get_result(u, action=GC, key=kr, si=si)
            self.assertEqual(res.status, 4)
            self.assertTrue(res.result.reached_goal)
            self.assertAlmostEqual(res.result.position, 0.8, delta=0.011)
            self.assertEqual(res.result.effort, 25.0)
            # --joint-states-for-s 1.5: the joint states stop (the driver's fault), 200 Hz before
            while time.monotonic() - si_started(si) < 1.8:
                time.sleep(0.05)
            n = len(got)
            self.assertTrue(100 < n <= 310, n)  # the subscription came up after the first ones
            time.sleep(0.3)
            self.assertEqual(len(got), n)
            published = si.status()['joint_states']['published']
            self.assertTrue(n <= published and 280 <= published <= 310, (n, published))
        finally:
            sub.undeclare()
            rc, took = si.stop()
        self.assertEqual(rc, 0)
        self.assertLess(took, 3.0)
        with open(si.report) as f:
            rep = json.load(f)
        self.assertEqual(rep['gripper']['succeeded'], 1)
        self.assertEqual(rep['standin']['distro'], 'humble')


class CheckUpstreamFaultAndNoWrap(unittest.TestCase):
    """--fault-semantics upstream (a faulted Kortex arm: the controllers go on, nothing moves,
    gripper goals stall; after reset_fault the arm jumps to the JTC's command) and --no-wrap
    (mock_components reports joints unwrapped)."""

    def test_upstream_fault(self):
        si = StandIn('--fault-semantics', 'upstream', '--no-wrap', '--rate-hz', '500',
                     '--initial-joints', '3.1,0,0,0,0,0,0', '--stall-timeout-s', '0.3',
                     control=f'checku/{os.getpid()}')
        try:
            k = lambda n, t, h: f'0/{n}/{t}/RIHS01_{h}'
            ktraj = k('joint_trajectory_controller/joint_trajectory', 'trajectory_msgs::msg::dds_::JointTrajectory_', H['JointTrajectory'])
            ksend = k(f'{ACT}/send_goal', 'control_msgs::action::dds_::ParallelGripperCommand_SendGoal_', H['ParallelGripperCommand_SendGoal'])
            kres = k(f'{ACT}/get_result', 'control_msgs::action::dds_::ParallelGripperCommand_GetResult_', H['ParallelGripperCommand_GetResult'])
            kreset = k('fault_controller/reset_fault', 'example_interfaces::srv::dds_::Trigger_', H['Trigger'])
            pub = si.session.declare_publisher(ktraj)
            names = [f'joint_{i}' for i in range(1, 8)]
            q = [3.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            pub.put(trajectory([{'t': 0.2, 'pos': q}], names=names), attachment=att(1, si.gid))
            time.sleep(0.4)
            st = si.status()
            self.assertAlmostEqual(st['joints'][0], 3.3, places=9)  # unwrapped
            si.command({'fault': True})
            time.sleep(0.05)
            q2 = [3.3, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0]
            pub.put(trajectory([{'t': 0.2, 'pos': q2}], names=names), attachment=att(2, si.gid))
            time.sleep(0.4)
            st = si.status()
            self.assertEqual(st['trajectories']['accepted'], 2)  # accepted while faulted
            self.assertEqual(st['joints'][1], 0.0)                # but the arm did not move
            c = CheckStandIn('test_07_gripper_closes')
            u, r = c.send_goal([0.8], key=ksend, si=si)
            self.assertTrue(r.accepted)                            # accepted while faulted
            res = c.get_result(u, key=kres, si=si)
            self.assertEqual(res.status, 4)
            self.assertTrue(res.result.stalled)                    # ... and stalls where it is
            self.assertAlmostEqual(float(res.result.state.position[0]), 0.0)
            raw = si.call(kreset, enc(T('example_interfaces/srv/Trigger_Request')(
                structure_needs_at_least_one_member=0), 'example_interfaces/srv/Trigger_Request'))
            self.assertTrue(dec(raw, 'example_interfaces/srv/Trigger_Response').success)
            time.sleep(0.05)
            self.assertAlmostEqual(si.status()['joints'][1], 0.5, places=9)  # jumped
        finally:
            si.stop()


def main():
    suite = unittest.TestSuite()
    loader = unittest.TestLoader()
    suite.addTests(loader.loadTestsFromTestCase(CheckStandIn))
    suite.addTests(loader.loadTestsFromTestCase(CheckHumbleDefaults))
    suite.addTests(loader.loadTestsFromTestCase(CheckUpstreamFaultAndNoWrap))
    t0 = time.monotonic()
    result = unittest.TextTestRunner(verbosity=2).run(suite)
    failed = len(result.failures) + len(result.errors)
    # the shared stand-in stopped cleanly on SIGTERM, its report written
    extra_fail = 0
    rc = getattr(CheckStandIn, 'stop_rc', None)
    rep = CheckStandIn.si.report if hasattr(CheckStandIn, 'si') else None
    if rc != 0 or not rep or not os.path.exists(rep):
        print(f'FAIL: stand-in exit on SIGTERM: rc={rc}, report={rep}')
        extra_fail = 1
    else:
        print(f'stand-in ended on SIGTERM in {CheckStandIn.stop_s:.2f} s, report written')
    failed += extra_fail
    if failed and hasattr(CheckStandIn, 'si'):
        CheckStandIn.si.stderr.seek(0)
        print('--- stand-in stderr (tail) ---')
        print(CheckStandIn.si.stderr.read()[-4000:].decode(errors='replace'))
    passed = result.testsRun + 1 - failed
    print(f'took {time.monotonic() - t0:.1f} s')
    print(f'{passed} passed, {failed} failed')
    return 0 if failed == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
