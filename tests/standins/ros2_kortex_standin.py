#!/usr/bin/env python3
"""A stand-in for one arm's ros2_kortex driver (mock hardware), speaking ROS 2 over zenoh.

It stands in for the controller manager process of Kinovarobotics/ros2_kortex with its
controllers (joint_state_broadcaster, joint_trajectory_controller, robotiq_gripper_controller,
fault_controller), as rmw_zenoh_cpp would put them on the wire.  It is an independent
implementation: it uses only eclipse-zenoh (Python), rosbags (CDR codec, Jazzy type store) and the
standard library, and shares no code with the Rust bridge.  Every behaviour is taken from the
upstream sources named in the comments ("upstream" below); where the stand-in deliberately differs,
the comment says so.

Upstream sources read (branch / commit of the snapshot read):
  ros-controls/ros2_controllers, branch jazzy (ed360c9):
    joint_trajectory_controller/src/joint_trajectory_controller.cpp  (validate_trajectory_msg,
        topic_callback, update)
    joint_trajectory_controller/src/trajectory.cpp  (set_point_before_trajectory_msg,
        wraparound_joint, sample, interpolate_between_points)
    joint_trajectory_controller/src/joint_trajectory_controller_parameters.yaml
    parallel_gripper_controller/include/parallel_gripper_controller/
        parallel_gripper_action_controller_impl.hpp, src/gripper_action_controller_parameters.yaml
    gripper_controllers/include/gripper_controllers/gripper_action_controller_impl.hpp,
        hardware_interface_adapter.hpp  (GripperCommand, ros2_kortex <= 0.2.3 and Humble)
    joint_state_broadcaster/src/joint_state_broadcaster.cpp (+ _parameters.yaml)
  ros-controls/control_msgs, branch jazzy (f901df2): action/ParallelGripperCommand.action,
    action/GripperCommand.action, msg/GripperCommand.msg
  Kinovarobotics/ros2_kortex, main (1fdbef3): kortex_description/arms/gen3/7dof/config/
    ros2_controllers.yaml, kortex_description/arms/gen3/7dof/urdf/gen3_macro.xacro,
    kortex_driver/src/hardware_interface.cpp, kortex_driver/src/kortex_math_util.cpp
  PickNikRobotics/picknik_controllers, main (c605b68):
    picknik_reset_fault_controller/src/picknik_reset_fault_controller.cpp
  ros2/rmw_zenoh (rolling; files of 2025: zenoh-cpp 1.x): rmw_zenoh_cpp/src/detail/
    liveliness_utils.cpp, attachment_helpers.cpp, qos.cpp, rmw_publisher_data.cpp,
    rmw_service_data.cpp, rmw_client_data.cpp, service_type_support.cpp; docs/design.md
  ros2/rosidl (rolling, 95739d5): rosidl_generator_type_description/__init__.py,
    rosidl_parser/definition.py (Service, Action), rosidl_adapter/msg/__init__.py ('char'->uint8)
  ros2/rcl (c19dab5): rcl_action/include/rcl_action/default_qos.h,
    rcl_action/src/rcl_action/action_server.c, goal_state_machine.c
  ros2/rmw, branch jazzy: rmw/include/rmw/qos_profiles.h, types.h
  ros2/rcl_interfaces, branch jazzy: action_msgs, service_msgs;
  ros2/example_interfaces, branch jazzy: msg/Bool.msg, srv/Trigger.srv
"""

from __future__ import annotations

import argparse
import collections
import ctypes
import hashlib
import json
import math
import os
import signal
import struct
import sys
import threading
import time
import traceback

import numpy as np  # rosbags' own dependency: its float64/uint8 arrays
import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype

# --------------------------------------------------------------------------------------------
# Upstream parameters
# --------------------------------------------------------------------------------------------

ARM_JOINTS = [f'joint_{i}' for i in range(1, 8)]
GRIPPER_JOINT = 'robotiq_85_left_knuckle_joint'
# gen3_macro.xacro: joints 1, 3, 5, 7 are type="continuous"; the JTC reads the URDF and sets
# joints_angle_wraparound_ for continuous joints (joint_trajectory_controller.cpp on_init).
CONTINUOUS = [True, False, True, False, True, False, True]
# The brief's limits (Kinova's published ranges) for the `beyond_limits` counter, and
# ros2_kortex's URDF limits (gen3_macro.xacro: joint_2 +-2.24, joint_4 +-2.57, joint_6 +-2.09)
# for `beyond_urdf_limits`.
LIMITS = {1: 2.41, 3: 2.66, 5: 2.23}
URDF_LIMITS = {1: 2.24, 3: 2.57, 5: 2.09}
FLT_EPSILON = 1.1920928955078125e-07  # std::numeric_limits<float>::epsilon()
# parallel_gripper_controller / gripper_controllers parameters (defaults), with
# ros2_kortex's ros2_controllers.yaml: allow_stalling: true.
GOAL_TOLERANCE = 0.01
STALL_VELOCITY_THRESHOLD = 0.001
ACTION_MONITOR_RATE_HZ = 20.0
GRIPPER_CLOSED = 0.8
# rcl_action_server_get_default_options(): result_timeout 10 s.
RESULT_TIMEOUT_NS = 10_000_000_000

# action_msgs/msg/GoalStatus constants
STATUS_UNKNOWN, STATUS_ACCEPTED, STATUS_EXECUTING, STATUS_CANCELING = 0, 1, 2, 3
STATUS_SUCCEEDED, STATUS_CANCELED, STATUS_ABORTED = 4, 5, 6
TERMINAL = (STATUS_SUCCEEDED, STATUS_CANCELED, STATUS_ABORTED)
# action_msgs/srv/CancelGoal response codes
CANCEL_ERROR_NONE, CANCEL_ERROR_REJECTED, CANCEL_ERROR_UNKNOWN_GOAL_ID, CANCEL_ERROR_GOAL_TERMINATED = 0, 1, 2, 3


def log(*parts):
    print('[ros2_kortex_standin]', *parts, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# Types: rosbags' Jazzy store plus the interfaces it lacks, and REP-2011 RIHS01 hashes
# --------------------------------------------------------------------------------------------

# (name, .msg text).  Action and service implicit types are spelled as rosidl's
# rosidl_parser/definition.py builds them (Action: _Goal, _Result, _Feedback, _SendGoal
# {_Request: goal_id, goal; _Response: accepted, stamp}, _GetResult {_Request: goal_id;
# _Response: status, result}, _FeedbackMessage {goal_id, feedback}).  An empty .msg gets
# rosidl's `uint8 structure_needs_at_least_one_member` (written out here so that the CDR and the
# hash both carry it).
EXTRA_MSGS = [
    ('example_interfaces/msg/Bool', 'bool data'),
    ('example_interfaces/srv/Trigger_Request', 'uint8 structure_needs_at_least_one_member'),
    ('example_interfaces/srv/Trigger_Response', 'bool success\nstring message'),
    ('action_msgs/srv/CancelGoal_Request', 'action_msgs/msg/GoalInfo goal_info'),
    ('action_msgs/srv/CancelGoal_Response',
     'int8 return_code\naction_msgs/msg/GoalInfo[] goals_canceling'),
    ('control_msgs/msg/GripperCommand', 'float64 position\nfloat64 max_effort'),
]


def _action_msgs(action, goal, result, feedback):
    return [
        (f'{action}_Goal', goal),
        (f'{action}_Result', result),
        (f'{action}_Feedback', feedback),
        (f'{action}_SendGoal_Request',
         f'unique_identifier_msgs/msg/UUID goal_id\n{action}_Goal goal'),
        (f'{action}_SendGoal_Response', 'bool accepted\nbuiltin_interfaces/msg/Time stamp'),
        (f'{action}_GetResult_Request', 'unique_identifier_msgs/msg/UUID goal_id'),
        (f'{action}_GetResult_Response', f'int8 status\n{action}_Result result'),
        (f'{action}_FeedbackMessage',
         f'unique_identifier_msgs/msg/UUID goal_id\n{action}_Feedback feedback'),
    ]


PARALLEL = 'control_msgs/action/ParallelGripperCommand'
GRIPPER_COMMAND = 'control_msgs/action/GripperCommand'
# control_msgs action/ParallelGripperCommand.action and action/GripperCommand.action (jazzy)
EXTRA_MSGS += _action_msgs(
    PARALLEL, 'sensor_msgs/msg/JointState command',
    'sensor_msgs/msg/JointState state\nbool stalled\nbool reached_goal',
    'sensor_msgs/msg/JointState state')
EXTRA_MSGS += _action_msgs(
    GRIPPER_COMMAND, 'control_msgs/msg/GripperCommand command',
    'float64 position\nfloat64 effort\nbool stalled\nbool reached_goal',
    'float64 position\nfloat64 effort\nbool stalled\nbool reached_goal')

# Field type ids of type_description_interfaces/msg/FieldType, as
# rosidl_generator_type_description lists them.  NOTE: a .msg `char` is an IDL uint8
# (rosidl_adapter/msg/__init__.py: 'char': 'uint8'), so it hashes as FIELD_TYPE_UINT8; rosbags'
# own hash_rihs01 uses FIELD_TYPE_CHAR (13) instead, which gives a wrong hash for
# service_msgs/msg/ServiceEventInfo (char[16] client_gid) and so for every service type.  This
# module's hasher is checked against example_interfaces/srv/AddTwoInts (rmw_zenoh docs/design.md).
_BASE_TYPE_IDS = {
    'int8': 2, 'uint8': 3, 'int16': 4, 'uint16': 5, 'int32': 6, 'uint32': 7, 'int64': 8,
    'uint64': 9, 'float32': 10, 'float64': 11, 'float128': 12, 'char': 3, 'bool': 15,
    'byte': 16, 'string': 17, 'wstring': 18,
}


class Types:
    """rosbags' Jazzy store (CDR) + a RIHS01 calculator following rosidl's rules."""

    def __init__(self):
        self.store = get_typestore(Stores.ROS2_JAZZY)
        self.rb_name = {}  # logical ROS name -> the name rosbags registered it under
        for name, text in EXTRA_MSGS:
            types = get_types_from_msg(text, name)
            assert len(types) == 1, (name, types)
            (rbname,) = types.keys()
            self.store.register(types)
            self.rb_name[name] = rbname
        self.composites = {}  # service / action-level structures: name -> fields
        for srv in ('example_interfaces/srv/Trigger', 'action_msgs/srv/CancelGoal',
                    f'{PARALLEL}_SendGoal', f'{PARALLEL}_GetResult',
                    f'{GRIPPER_COMMAND}_SendGoal', f'{GRIPPER_COMMAND}_GetResult'):
            self._add_service(srv)
        self.cls = {}
        # warm up: rosbags generates a type's (de)serializer on its first use
        for name in ('trajectory_msgs/msg/JointTrajectory', 'sensor_msgs/msg/JointState'):
            cls = self.store.types[name]
            defaults = {'header': self.store.types['std_msgs/msg/Header'](
                stamp=self.store.types['builtin_interfaces/msg/Time'](sec=0, nanosec=0), frame_id='')}
            if name.endswith('JointTrajectory'):
                obj = cls(joint_names=[], points=[], **defaults)
            else:
                empty = np.array([], dtype=np.float64)
                obj = cls(name=[], position=empty, velocity=empty, effort=empty, **defaults)
            self.decode(self.encode(obj, name), name)

    # -- CDR ----------------------------------------------------------------------------
    def _rb(self, name):
        return self.rb_name.get(name, name)

    def msg(self, typename, /, **fields):
        rb = self._rb(typename)
        cls = self.cls.get(rb)
        if cls is None:
            cls = self.cls[rb] = self.store.types[rb]
        return cls(**fields)

    def encode(self, obj, name):
        return bytes(self.store.serialize_cdr(obj, self._rb(name), little_endian=True))

    def decode(self, data, name):
        return self.store.deserialize_cdr(data, self._rb(name))

    # -- RIHS01 (rosidl_generator_type_description: serialize_field_type, calculate_type_hash)
    @staticmethod
    def _field_type(desc):
        increment, capacity = 0, 0
        if desc[0] == Nodetype.ARRAY:
            increment, capacity, desc = 48, desc[1][1], desc[1][0]
        elif desc[0] == Nodetype.SEQUENCE:
            bound = desc[1][1]
            increment, capacity = (96, bound) if bound else (144, 0)
            desc = desc[1][0]
        if desc[0] == Nodetype.NAME:
            return {'type_id': increment + 1, 'capacity': capacity, 'string_capacity': 0,
                    'nested_type_name': desc[1]}
        base, bound = desc[1]
        if base == 'string' and bound:
            return {'type_id': increment + 21, 'capacity': capacity, 'string_capacity': bound,
                    'nested_type_name': ''}
        return {'type_id': increment + _BASE_TYPE_IDS[base], 'capacity': capacity,
                'string_capacity': 0, 'nested_type_name': ''}

    def _fields(self, name):
        if name in self.composites:
            return self.composites[name]
        fielddefs = self.store.fielddefs[self._rb(name)][1]
        if not fielddefs:
            fielddefs = [('structure_needs_at_least_one_member', (Nodetype.BASE, ('uint8', 0)))]
        return [{'name': n, 'type': self._field_type(d)} for n, d in fielddefs]

    @staticmethod
    def _nested(name, capacity=0, bounded_sequence=False):
        return {'type_id': 97 if bounded_sequence else 1, 'capacity': capacity,
                'string_capacity': 0, 'nested_type_name': name}

    def _add_service(self, srv):
        # rosidl_parser.definition.Service: the implicit _Event message, and
        # rosidl_generator_type_description.add_srv: the service's own description.
        self.composites[f'{srv}_Event'] = [
            {'name': 'info', 'type': self._nested('service_msgs/msg/ServiceEventInfo')},
            {'name': 'request', 'type': self._nested(f'{srv}_Request', 1, True)},
            {'name': 'response', 'type': self._nested(f'{srv}_Response', 1, True)},
        ]
        self.composites[srv] = [
            {'name': 'request_message', 'type': self._nested(f'{srv}_Request')},
            {'name': 'response_message', 'type': self._nested(f'{srv}_Response')},
            {'name': 'event_message', 'type': self._nested(f'{srv}_Event')},
        ]

    def type_hash(self, name):
        refs, todo = set(), [f['type']['nested_type_name'] for f in self._fields(name)]
        while todo:
            ref = todo.pop()
            if ref and ref not in refs:
                refs.add(ref)
                todo.extend(f['type']['nested_type_name'] for f in self._fields(ref))
        desc = {
            'type_description': {'type_name': name, 'fields': self._fields(name)},
            'referenced_type_descriptions': [
                {'type_name': r, 'fields': self._fields(r)} for r in sorted(refs)],
        }
        text = json.dumps(desc, ensure_ascii=True, separators=(', ', ': '), sort_keys=False)
        return 'RIHS01_' + hashlib.sha256(text.encode('utf-8')).hexdigest()


# Published hashes this calculator must reproduce (checked at start-up; the stand-in refuses to
# run with a wrong calculator).  The first four: docs/hardware-facts.md (rosbags-made); AddTwoInts:
# ros2/rmw_zenoh docs/design.md; the Fibonacci ones: golden keys of an independent ROS 2 codec
# (SwiftROS2Wire ActionWireTests.swift, its newer service-level version).
KNOWN_HASHES = {
    'geometry_msgs/msg/Twist': '9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a',
    'trajectory_msgs/msg/JointTrajectory':
        '179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e',
    'sensor_msgs/msg/JointState': 'a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e',
    'std_msgs/msg/String': 'df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18',
    'action_msgs/msg/GoalStatusArray':
        '6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e',
    'action_msgs/srv/CancelGoal': '573d8b0a534451d7bc2ac8c5ffde8ac14b8593b7001175d0cd6516dcbeb8689a',
}


def self_check_hashes(types):
    bad = []
    for name, want in KNOWN_HASHES.items():
        got = types.type_hash(name)
        if got != 'RIHS01_' + want:
            bad.append((name, got, want))
    # example_interfaces/srv/AddTwoInts, with its types registered only for this check.
    probe = Types.__new__(Types)
    probe.store, probe.rb_name, probe.composites = types.store, dict(types.rb_name), {}
    for name, text in (('example_interfaces/srv/AddTwoInts_Request', 'int64 a\nint64 b'),
                       ('example_interfaces/srv/AddTwoInts_Response', 'int64 sum')):
        t = get_types_from_msg(text, name)
        (rb,) = t.keys()
        if rb not in probe.store.fielddefs:
            probe.store.register(t)
        probe.rb_name[name] = rb
    probe._add_service('example_interfaces/srv/AddTwoInts')
    got = probe.type_hash('example_interfaces/srv/AddTwoInts')
    want = 'e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a'
    if got != 'RIHS01_' + want:
        bad.append(('example_interfaces/srv/AddTwoInts', got, want))
    return bad


# --------------------------------------------------------------------------------------------
# rmw_zenoh naming: keys, liveliness tokens, QoS, attachments
# --------------------------------------------------------------------------------------------

def dds_type_name(ros_type):
    # type_support_common.cpp _create_type_name: "<pkg>::<msg|srv|action>::dds_::<Name>_"
    pkg, kind, name = ros_type.split('/')
    return f'{pkg}::{kind}::dds_::{name}_'


def mangle(name):
    # liveliness_utils.cpp mangle_name: every '/' becomes '%'
    return name.replace('/', '%')


def fq_name(namespace, name):
    return ('/' if namespace == '/' else namespace + '/') + name


# QoS as liveliness_utils.cpp qos_to_keyexpr writes it: a field is empty where it equals
# rmw_zenoh's default (qos.cpp: KEEP_LAST, depth 42, RELIABLE, VOLATILE, infinite deadline and
# lifespan, AUTOMATIC liveliness, infinite lease), after QoS::best_available_qos has replaced the
# SYSTEM_DEFAULT policies and depth 0 by those defaults.  Enum values: rmw/types.h (RELIABLE=1,
# TRANSIENT_LOCAL=1, VOLATILE=2, KEEP_LAST=1).
def qos_keyexpr(depth=None, transient_local=False):
    durability = '1' if transient_local else ''
    return f':{durability}:,{"" if depth in (None, 42) else depth}:,:,:,,'


QOS_SYSTEM_DEFAULT = qos_keyexpr()              # rclcpp::SystemDefaultsQoS(): '::,:,:,:,,'
QOS_DEFAULT = qos_keyexpr(10)                   # rmw_qos_profile_default / _services_default
QOS_DEPTH_1 = qos_keyexpr(1)                    # create_publisher(..., 1)
QOS_ACTION_STATUS = qos_keyexpr(1, True)        # rcl_action_qos_profile_status_default


def attachment(seq, stamp_ns, gid):
    # attachment_helpers.cpp AttachmentData::serialize_to_zbytes with zenoh-cpp's serializer:
    # int64 LE sequence number, int64 LE source timestamp (ns), the GID array as a length
    # (LEB128 0x10) and its 16 bytes.
    return struct.pack('<qqB', seq, stamp_ns, len(gid)) + bytes(gid)


def parse_attachment(raw, allow_humble_gid=False):
    """(seq, stamp_ns, gid) or None.  33 bytes, 0x10 before the GID; with --distro humble also
    the 41-byte form a 24-byte GID would give (rmw humble types.h: RMW_GID_STORAGE_SIZE 24u;
    not verified against rmw_zenoh humble)."""
    if raw is None:
        return None
    sizes = (16, 24) if allow_humble_gid else (16,)
    for gid_len in sizes:
        if len(raw) == 17 + gid_len and raw[16] == gid_len:
            seq, stamp = struct.unpack_from('<qq', raw, 0)
            return seq, stamp, bytes(raw[17:])
    return None


# --------------------------------------------------------------------------------------------
# joint_trajectory_controller: validation and sampling
# --------------------------------------------------------------------------------------------

def normalize_angle(angle):
    # ros angles::normalize_angle
    result = math.fmod(angle + math.pi, 2.0 * math.pi)
    if result <= 0.0:
        return result + math.pi
    return result - math.pi


def shortest_angular_distance(frm, to):
    return normalize_angle(to - frm)


def wrap_minus_pi_pi(rad):
    # KortexMathUtil::wrapRadiansFromMinusPiToPi (kortex_math_util.cpp): subtract/add 2*pi
    # while outside [-pi, pi] (a closed form here, so that absurd values cannot hang the loop).
    if not math.isfinite(rad) or -math.pi <= rad <= math.pi:
        return rad
    turns = math.ceil((rad - math.pi) / (2.0 * math.pi)) if rad > math.pi else \
        -math.ceil((-math.pi - rad) / (2.0 * math.pi))
    out = rad - 2.0 * math.pi * turns
    return max(-math.pi, min(math.pi, out))


def duration_ns(d):
    return int(d.sec) * 1_000_000_000 + int(d.nanosec)


class Refusal(Exception):
    def __init__(self, reason, text):
        super().__init__(text)
        self.reason, self.text = reason, text


def validate_trajectory(msg, joints, now_ns):
    """JointTrajectoryController::validate_trajectory_msg (jazzy) with ros2_kortex's parameters:
    allow_partial_joints_goal false, allow_nonzero_velocity_at_trajectory_end false (default),
    allow_integration_in_goal_trajectories false (default), no effort command interface (command
    interface: position).  Raises Refusal(reason, upstream's log text).  Checks in upstream's order;
    then the stand-in's own extra checks (marked)."""
    names = list(msg.joint_names)
    points = list(msg.points)
    dof = len(joints)
    if len(names) != dof:  # allow_partial_joints_goal: false
        raise Refusal('joint_names', "Joints on incoming trajectory don't match the controller joints.")
    if not names:  # unreachable with dof 7: the check above fires first (as upstream)
        raise Refusal('joint_names', 'Empty joint names on incoming trajectory.')
    if not points:
        raise Refusal('empty', 'Empty trajectory received.')
    for n in names:
        if n not in joints:
            raise Refusal('joint_names', f"Incoming joint {n} doesn't match the controller's joints.")
    last_vel = list(points[-1].velocities)
    for i, v in enumerate(last_vel):
        # fabs(v) > float epsilon; NaN passes this test upstream (caught by 'nonfinite' below).
        if abs(v) > FLT_EPSILON:
            # upstream indexes joint_names.at(i): a velocities array longer than joint_names
            # with a non-zero extra entry would throw std::out_of_range in the controller.
            jn = names[i] if i < len(names) else f'<index {i}>'
            raise Refusal('nonzero_last_velocity',
                          f'Velocity of last trajectory point of joint {jn} is not zero: {v:.15f}')
    # upstream checks no accelerations of the last point: no 'nonzero_last_acceleration'.
    stamp = msg.header.stamp
    if int(stamp.sec) < 0:
        # stand-in's own: rclcpp::Time(builtin_interfaces::msg::Time) throws on a negative sec
        # ("cannot store a negative time point in rclcpp::Time") inside the subscription callback.
        raise Refusal('negative_stamp', 'header.stamp with negative seconds (rclcpp::Time would throw)')
    start_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    if start_ns != 0:
        end_ns = start_ns + duration_ns(points[-1].time_from_start)
        if end_ns < now_ns:
            raise Refusal('ends_in_past',
                          'Received trajectory with non-zero start time (%f) that ends in the past (%f)'
                          % (start_ns / 1e9, end_ns / 1e9))
    prev = 0
    for i, p in enumerate(points):
        t = duration_ns(p.time_from_start)
        if i > 0 and t <= prev:
            raise Refusal('time_not_increasing',
                          'Time between points %d and %d is not strictly increasing, it is %f and %f respectively'
                          % (i - 1, i, prev / 1e9, t / 1e9))
        prev = t
        for field, arr, allow_empty in (('positions', p.positions, False),
                                        ('velocities', p.velocities, True),
                                        ('accelerations', p.accelerations, True)):
            if allow_empty and len(arr) == 0:
                continue
            if len(arr) != len(names):
                raise Refusal('sizes', 'Mismatch between joint_names size (%d) and %s (%d) at point #%d.'
                              % (len(names), field, len(arr), i))
        if len(p.effort) != 0:
            raise Refusal('effort', "Trajectories with effort fields are only supported for "
                                    "controllers using the 'effort' command interface.")
    # --- stand-in's own checks: upstream would accept these and pass them on to the hardware ---
    if len(set(names)) != len(names):
        # upstream accepts duplicates; sort_to_local_joint_order then leaves a joint's slot stale.
        raise Refusal('duplicate_joint_names', f'Duplicate joint names: {names}')
    for i, p in enumerate(points):
        for field in ('positions', 'velocities', 'accelerations'):
            for v in getattr(p, field):
                if not math.isfinite(float(v)):
                    # upstream: no check; NaN/inf go into the splines and on to the hardware.
                    raise Refusal('nonfinite', f'Non-finite value in {field} at point #{i}: {v}')


class Point:
    __slots__ = ('t', 'positions', 'velocities', 'accelerations')

    def __init__(self, t, positions, velocities, accelerations):
        self.t, self.positions, self.velocities, self.accelerations = t, positions, velocities, accelerations


def interpolate(time_a, a, time_b, b, sample_time):
    """Trajectory::interpolate_between_points (trajectory.cpp)."""
    so_far = (sample_time - time_a) / 1e9
    between = (time_b - time_a) / 1e9
    dim = len(a.positions)
    pos, vel, acc = [0.0] * dim, [0.0] * dim, [0.0] * dim
    has_vel = bool(a.velocities) and bool(b.velocities)
    has_acc = bool(a.accelerations) and bool(b.accelerations)
    if so_far < 0.0:
        so_far, has_vel, has_acc = 0.0, False, False
    if so_far > between:
        so_far, has_vel, has_acc = between, False, False
    t = [so_far ** k for k in range(6)]
    if not has_vel and not has_acc:  # linear
        for i in range(dim):
            c1 = (b.positions[i] - a.positions[i]) / between if between != 0.0 else 0.0
            pos[i] = a.positions[i] + t[1] * c1
            vel[i] = c1
    elif has_vel and not has_acc:  # cubic
        T = [between ** k for k in range(4)]
        for i in range(dim):
            p0, v0, p1, v1 = a.positions[i], a.velocities[i], b.positions[i], b.velocities[i]
            c2 = c3 = 0.0
            if between != 0.0:
                c2 = (-3.0 * p0 + 3.0 * p1 - 2.0 * v0 * T[1] - v1 * T[1]) / T[2]
                c3 = (2.0 * p0 - 2.0 * p1 + v0 * T[1] + v1 * T[1]) / T[3]
            pos[i] = p0 + t[1] * v0 + t[2] * c2 + t[3] * c3
            vel[i] = v0 + t[1] * 2.0 * c2 + t[2] * 3.0 * c3
            acc[i] = 2.0 * c2 + t[1] * 6.0 * c3
    elif has_vel and has_acc:  # quintic
        T = [between ** k for k in range(6)]
        for i in range(dim):
            p0, v0, a0 = a.positions[i], a.velocities[i], a.accelerations[i]
            p1, v1, a1 = b.positions[i], b.velocities[i], b.accelerations[i]
            c3 = c4 = c5 = 0.0
            if between != 0.0:
                c3 = (-20.0 * p0 + 20.0 * p1 - 3.0 * a0 * T[2] + a1 * T[2] - 12.0 * v0 * T[1]
                      - 8.0 * v1 * T[1]) / (2.0 * T[3])
                c4 = (30.0 * p0 - 30.0 * p1 + 3.0 * a0 * T[2] - 2.0 * a1 * T[2] + 16.0 * v0 * T[1]
                      + 14.0 * v1 * T[1]) / (2.0 * T[4])
                c5 = (-12.0 * p0 + 12.0 * p1 - a0 * T[2] + a1 * T[2] - 6.0 * v0 * T[1]
                      - 6.0 * v1 * T[1]) / (2.0 * T[5])
            c2 = 0.5 * a0
            pos[i] = p0 + t[1] * v0 + t[2] * c2 + t[3] * c3 + t[4] * c4 + t[5] * c5
            vel[i] = v0 + t[1] * 2.0 * c2 + t[2] * 3.0 * c3 + t[3] * 4.0 * c4 + t[4] * 5.0 * c5
            acc[i] = 2.0 * c2 + t[1] * 6.0 * c3 + t[2] * 12.0 * c4 + t[3] * 20.0 * c5
    else:
        # accelerations without velocities: upstream has no branch for it and leaves the output
        # at its zero initialisation, i.e. commands every joint to 0 rad.  Reproduced, and warned.
        log('WARNING: accelerations without velocities: upstream commands positions 0.0 here')
    return pos, vel, acc


class Trajectory:
    """joint_trajectory_controller::Trajectory, for a message already sorted to local order."""

    def __init__(self, stamp_ns, points):
        self.start = stamp_ns  # 0: "now", fixed at the first sample (Trajectory::sample)
        self.points = points
        self.sampled_already = False
        self.last_idx = 0
        self.time_before = 0
        self.before = None

    def set_point_before(self, now_ns, positions, velocities, wraparound):
        # Trajectory::set_point_before_trajectory_msg + wraparound_joint
        first = self.points[0]
        pos = list(positions)
        vel = list(velocities)
        acc = [0.0] * len(pos) if first.accelerations else []
        for i, wrap in enumerate(wraparound):
            if wrap:
                dist = shortest_angular_distance(pos[i], first.positions[i])
                if abs(abs(dist) - math.pi) < 1e-9:
                    dist = abs(dist) if first.positions[i] > pos[i] else -abs(dist)
                pos[i] = first.positions[i] - dist
        self.time_before = now_ns
        self.before = Point(0, pos, vel, acc)

    def begin(self, now_ns):
        # The first Trajectory::sample of update() is the desired state at traj_time_ = time:
        # a trajectory stamped 0 starts at that time (its command is sampled a period later).
        if not self.sampled_already:
            if self.start == 0:
                self.start = now_ns
            self.sampled_already = True

    def sample(self, sample_time):
        """Trajectory::sample: (positions, velocities, accelerations) or None."""
        self.begin(sample_time)
        if sample_time < self.time_before:
            return None
        first = self.points[0]
        first_ts = self.start + first.t
        if sample_time < first_ts:
            return interpolate(self.time_before, self.before, first_ts, first, sample_time)
        last = len(self.points) - 1
        for i in range(self.last_idx, last):
            p, q = self.points[i], self.points[i + 1]
            t0, t1 = self.start + p.t, self.start + q.t
            if t0 <= sample_time < t1:
                self.last_idx = i
                return interpolate(t0, p, t1, q, sample_time)
        self.last_idx = last
        end = self.points[last]
        dim = len(end.positions)
        return (list(end.positions), list(end.velocities) or [0.0] * dim,
                list(end.accelerations) or [0.0] * dim)


# --------------------------------------------------------------------------------------------
# The stand-in
# --------------------------------------------------------------------------------------------

class StandIn:
    def __init__(self, args):
        self.args = args
        self.types = Types()
        bad = self_check_hashes(self.types)
        if bad:
            raise SystemExit(f'RIHS01 calculator does not reproduce published hashes: {bad}')
        self.lock = threading.RLock()
        self.stop = threading.Event()
        self.started = time.monotonic()
        self.rate = float(args.rate_hz)
        self.period_ns = int(round(1e9 / self.rate))
        p = args.joint_prefix
        self.joints = [p + j for j in ARM_JOINTS]
        self.gripper_joint = p + GRIPPER_JOINT
        self.joint_index = {n: i for i, n in enumerate(self.joints)}
        self.action_type = PARALLEL if args.gripper_action == 'parallel' else GRIPPER_COMMAND
        self.humble = args.distro == 'humble'

        # hardware (mock): measured state follows the last command (mock_components)
        q0 = args.initial_joints
        self.hw_pos = list(q0)        # what the state interfaces report (unwrapped)
        self.hw_vel = [0.0] * 7
        self.cmd_pos = list(q0)       # the JTC's last command
        self.cmd_vel = [0.0] * 7
        self.grip_pos = 0.0
        self.grip_vel = 0.0
        self.grip_cmd = 0.0           # on_activate: command = current position
        self.grip_max_effort = 0.0
        self.object_at = None
        self.published_pos = [wrap_minus_pi_pi(x) if not args.no_wrap else x for x in q0]
        self.published_vel = [0.0] * 7

        # controllers
        self.traj = None              # active Trajectory
        self.pending_traj = None      # realtime buffer: only the newest message survives
        self.commanded_end = list(q0)
        self.controller_active = True
        self.fault = False
        self.fault_pub_due = True
        self.js_enabled = True
        self.refuse_gripper_goals = bool(args.refuse_gripper_goals)
        self.commands = collections.deque()

        # counters
        self.c = {
            'trajectories': {'received': 0, 'accepted': 0, 'refused': 0, 'ignored': 0,
                             'refusals': {}, 'last_refusal': None},
            'bad_attachment': 0, 'bad_cdr': 0, 'beyond_limits': 0, 'beyond_urdf_limits': 0,
            'bad_command': 0,
            'joint_states': {'published': 0},
            'gripper': {'goals': 0, 'accepted': 0, 'refused': 0, 'succeeded': 0, 'stalled': 0,
                        'canceled': 0, 'aborted': 0, 'position': 0.0, 'last_goal': None,
                        'cancel_requests': 0, 'get_result_requests': 0},
            'fault': {'active': False, 'faults': 0, 'resets': 0, 'published': 0},
            'overruns': 0,
        }
        # action server state
        self.goals = collections.OrderedDict()   # uuid bytes -> dict
        self.active_goal = None                  # uuid of the realtime active goal
        self.last_movement_ns = 0
        self.rt_terminal = []                    # requests from the control loop (setSucceeded...)
        self.waiting_results = {}                # uuid -> [(query, seq, gid)]
        self.entity_gids = {}
        self.seq = collections.defaultdict(int)

    # ---- zenoh -------------------------------------------------------------------------
    def hash_segment(self, ros_type):
        # Humble's rmw_zenoh writes this literal where the hash goes (facts; not re-verified here)
        return 'TypeHashNotSupported' if self.humble else self.types.type_hash(ros_type)

    def key(self, fqname, ros_type):
        # liveliness_utils.cpp TopicInfo: "<domain>/<name without outer '/'>/<type>/<hash>"
        return f'{self.args.domain}/{fqname.strip("/")}/{dds_type_name(ros_type)}/{self.hash_segment(ros_type)}'

    def open(self):
        conf = zenoh.Config()
        conf.insert_json5('mode', '"peer"')
        conf.insert_json5('listen/endpoints', json.dumps([self.args.listen]))
        conf.insert_json5('connect/endpoints', '[]')
        conf.insert_json5('scouting/multicast/enabled', 'false')
        self.session = zenoh.open(conf)
        self.zid = str(self.session.zid())  # zid.to_string(), as liveliness_utils.cpp Entity::make
        self.tokens = []
        self.token_keys = []
        self.keys = {}
        self.next_id = 0
        self._declare_graph()

    def _new_id(self):
        i = self.next_id
        self.next_id += 1
        return i

    def _token(self, key):
        self.token_keys.append(key)
        self.tokens.append(self.session.liveliness().declare_token(key))

    def _node(self, name):
        # "@ros2_lv/<domain>/<zid>/<nid>/<id>/NN/<enclave>/<namespace>/<name>", empty enclave and
        # namespace mangled to '%' (the default enclave is "/", namespace "/")
        nid = self._new_id()
        base = (f'@ros2_lv/{self.args.domain}/{self.zid}/{nid}/{nid}/NN/%/'
                f'{mangle(self.namespace)}/{mangle(name)}')
        self._token(base)
        return {'name': name, 'nid': nid}

    def _entity(self, node, kind, fqname, ros_type, qos, dds_type=None):
        eid = self._new_id()
        dds = dds_type or dds_type_name(ros_type)
        tok = (f'@ros2_lv/{self.args.domain}/{self.zid}/{node["nid"]}/{eid}/{kind}/%/'
               f'{mangle(self.namespace)}/{mangle(node["name"])}/{mangle(fqname)}/{mangle(dds)}/'
               f'{mangle(self.hash_segment(ros_type))}/{qos}')
        self._token(tok)
        # rmw_zenoh's GID is XXH3-128 of the token; any stable 16 bytes serve a subscriber,
        # which does not check it against the token: the stand-in uses SHA-256's first 16 bytes.
        gid = hashlib.sha256(tok.encode()).digest()[:16]
        return gid

    def _declare_graph(self):
        a = self.args
        ns = a.namespace.strip('/')
        self.namespace = '/' + ns if ns else '/'
        S = self.session
        rel = zenoh.Reliability.RELIABLE
        drop = zenoh.CongestionControl.DROP  # rmw_publisher_data.cpp: DROP unless KEEP_ALL

        # joint_state_broadcaster: "joint_states" (use_local_topics false), SystemDefaultsQoS
        jsb = self._node('joint_state_broadcaster')
        name = fq_name(self.namespace, 'joint_states')
        self.keys['joint_states'] = k = self.key(name, 'sensor_msgs/msg/JointState')
        self.js_gid = self._entity(jsb, 'MP', name, 'sensor_msgs/msg/JointState', QOS_SYSTEM_DEFAULT)
        self.js_pub = S.declare_publisher(k, reliability=rel, congestion_control=drop)

        # joint_trajectory_controller: "~/joint_trajectory", SystemDefaultsQoS
        jtc = self._node('joint_trajectory_controller')
        name = fq_name(self.namespace, 'joint_trajectory_controller/joint_trajectory')
        self.keys['joint_trajectory'] = k = self.key(name, 'trajectory_msgs/msg/JointTrajectory')
        self._entity(jtc, 'MS', name, 'trajectory_msgs/msg/JointTrajectory', QOS_SYSTEM_DEFAULT)
        self.traj_sub = S.declare_subscriber(k, self._on_trajectory)

        # robotiq_gripper_controller: action "~/gripper_cmd" (rclcpp_action / rcl_action names:
        # <action>/_action/{send_goal,cancel_goal,get_result,feedback,status})
        grip = self._node('robotiq_gripper_controller')
        act = fq_name(self.namespace, 'robotiq_gripper_controller/gripper_cmd') + '/_action/'
        A = self.action_type
        self.queryables = []
        for role, ros_type, cb in (
                ('send_goal', f'{A}_SendGoal', self._on_send_goal),
                ('cancel_goal', 'action_msgs/srv/CancelGoal', self._on_cancel_goal),
                ('get_result', f'{A}_GetResult', self._on_get_result)):
            name = act + role
            self.keys[role] = k = self.key(name, ros_type)
            # rmw_service_data.cpp: the service type name is the response type's without
            # "Response_", e.g. control_msgs::action::dds_::ParallelGripperCommand_SendGoal_;
            # the hash is the service type support's (the service's own, not its request's).
            self._entity(grip, 'SS', name, ros_type, QOS_DEFAULT)
            # queryable with complete=true (rmw_service_data.cpp)
            self.queryables.append(S.declare_queryable(k, self._guard(cb, k), complete=True))
        name = act + 'feedback'
        self.keys['feedback'] = k = self.key(name, f'{A}_FeedbackMessage')
        self._entity(grip, 'MP', name, f'{A}_FeedbackMessage', QOS_DEFAULT)
        # Declared, never published: neither gripper controller calls setFeedback.
        self.feedback_pub = S.declare_publisher(k, reliability=rel, congestion_control=drop)
        name = act + 'status'
        self.keys['status'] = k = self.key(name, 'action_msgs/msg/GoalStatusArray')
        self.status_gid = self._entity(grip, 'MP', name, 'action_msgs/msg/GoalStatusArray', QOS_ACTION_STATUS)
        try:
            # rmw_publisher_data.cpp: TRANSIENT_LOCAL -> an AdvancedPublisher with a cache of
            # `depth` samples, publisher detection, and (RELIABLE) sporadic heartbeat of 500 ms.
            import zenoh.ext as zext
            self.status_pub = zext.declare_advanced_publisher(
                S, k, reliability=rel, congestion_control=drop,
                cache=zext.CacheConfig(1), publisher_detection=True,
                sample_miss_detection=zext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=0.5))
        except Exception as exc:  # pragma: no cover - older zenoh-python
            log('advanced publisher unavailable, plain publisher for status:', exc)
            self.status_pub = S.declare_publisher(k, reliability=rel, congestion_control=drop)

        # fault_controller (picknik_reset_fault_controller): "~/internal_fault" depth 1,
        # "~/reset_fault" example_interfaces/srv/Trigger
        if not a.no_fault_controller:
            fc = self._node('fault_controller')
            name = fq_name(self.namespace, 'fault_controller/internal_fault')
            self.keys['internal_fault'] = k = self.key(name, 'example_interfaces/msg/Bool')
            self.fault_gid = self._entity(fc, 'MP', name, 'example_interfaces/msg/Bool', QOS_DEPTH_1)
            self.fault_pub = S.declare_publisher(k, reliability=rel, congestion_control=drop)
            name = fq_name(self.namespace, 'fault_controller/reset_fault')
            self.keys['reset_fault'] = k = self.key(name, 'example_interfaces/srv/Trigger')
            self._entity(fc, 'SS', name, 'example_interfaces/srv/Trigger', QOS_DEFAULT)
            self.queryables.append(S.declare_queryable(k, self._guard(self._on_reset_fault, k), complete=True))

        # the stand-in's own control keys (plain JSON)
        cp = a.control
        self.keys['control_status'] = f'{cp}/status'
        self.keys['control_command'] = f'{cp}/command'
        self.queryables.append(S.declare_queryable(f'{cp}/status', self._guard(self._on_status, f'{cp}/status')))
        self.cmd_sub = S.declare_subscriber(f'{cp}/command', self._on_command)

    def _guard(self, cb, key):
        def run(query):
            try:
                cb(query, key)
            except Exception:
                log(f'error serving {key}:\n{traceback.format_exc()}')
                try:
                    query.drop()
                except Exception:
                    pass
        return run

    # ---- publishing helpers ------------------------------------------------------------
    def _put(self, pub, gid, payload, name):
        self.seq[name] += 1  # rmw_zenoh: sequence numbers start at 1 per publisher
        pub.put(payload, attachment=attachment(self.seq[name], time.time_ns(), gid))

    def _time(self, ns):
        return self.types.msg('builtin_interfaces/msg/Time', sec=ns // 1_000_000_000,
                              nanosec=ns % 1_000_000_000)

    # ---- trajectory subscription -------------------------------------------------------
    def _on_trajectory(self, sample):
        try:
            raw_att = sample.attachment.to_bytes() if sample.attachment is not None else None
            if parse_attachment(raw_att, self.humble) is None:
                with self.lock:
                    self.c['bad_attachment'] += 1
                log(f'trajectory dropped: bad attachment ({None if raw_att is None else raw_att.hex()})')
                return
            data = sample.payload.to_bytes()
            try:
                if len(data) > (1 << 20):
                    raise ValueError(f'{len(data)} bytes')
                msg = self.types.decode(data, 'trajectory_msgs/msg/JointTrajectory')
            except Exception as exc:
                with self.lock:
                    self.c['bad_cdr'] += 1
                log(f'trajectory dropped: bad CDR: {exc}')
                return
            self._handle_trajectory(msg)
        except Exception:
            log('error in trajectory callback:\n' + traceback.format_exc())

    def _handle_trajectory(self, msg):
        now = time.time_ns()
        t = self.c['trajectories']
        with self.lock:
            t['received'] += 1
            self._count_limits(msg)
        try:
            validate_trajectory(msg, self.joints, now)
        except Refusal as r:
            with self.lock:
                t['refused'] += 1
                t['refusals'][r.reason] = t['refusals'].get(r.reason, 0) + 1
                t['last_refusal'] = r.text
            log('trajectory refused:', r.text)
            return
        # JointTrajectoryController::topic_callback: validated first, then dropped unless the
        # subscriber is active.  The stand-in also ignores trajectories while faulted (see the
        # --fault-semantics help for what ros2_kortex does instead).
        with self.lock:
            if not self.controller_active or (self.fault and self.args.fault_semantics == 'standin'):
                t['ignored'] += 1
                return
            t['accepted'] += 1
            # sort_to_local_joint_order
            order = [self.joint_index[n] for n in msg.joint_names]
            points = []
            for p in msg.points:
                def local(arr):
                    if len(arr) == 0:
                        return []
                    out = [0.0] * 7
                    for src, dst in enumerate(order):
                        out[dst] = float(arr[src])
                    return out
                points.append(Point(duration_ns(p.time_from_start), local(p.positions),
                                    local(p.velocities), local(p.accelerations)))
            stamp = msg.header.stamp
            self.pending_traj = Trajectory(int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec), points)
            self.commanded_end = list(points[-1].positions)

    def _count_limits(self, msg):
        beyond = beyond_urdf = False
        for p in msg.points:
            for src, name in enumerate(msg.joint_names):
                i = self.joint_index.get(name)
                if i is None or src >= len(p.positions):
                    continue
                v = abs(float(p.positions[src]))
                if i in LIMITS and v > LIMITS[i]:
                    beyond = True
                if i in URDF_LIMITS and v > URDF_LIMITS[i]:
                    beyond_urdf = True
        self.c['beyond_limits'] += beyond
        self.c['beyond_urdf_limits'] += beyond_urdf

    # ---- gripper action server ---------------------------------------------------------
    def _request(self, query, ros_type):
        """(msg, seq, gid) of a service request, or None (counted) as rmw_zenoh's take_request
        would fail: no reply is sent and the query is dropped."""
        raw_att = query.attachment.to_bytes() if query.attachment is not None else None
        att = parse_attachment(raw_att, self.humble)
        if att is None:
            with self.lock:
                self.c['bad_attachment'] += 1
            log(f'request on {ros_type} dropped: bad attachment')
            query.drop()
            return None
        try:
            data = query.payload.to_bytes() if query.payload is not None else b''
            msg = self.types.decode(data, ros_type)
        except Exception as exc:
            with self.lock:
                self.c['bad_cdr'] += 1
            log(f'request on {ros_type} dropped: bad CDR: {exc}')
            query.drop()
            return None
        return msg, att[0], att[2]

    def _reply(self, query, key, payload, seq, gid):
        # rmw_service_data.cpp send_response: reply on the service's key, attachment =
        # (request's sequence number, now, the client's GID)
        query.reply(key, payload, attachment=attachment(seq, time.time_ns(), gid))
        query.drop()

    def _on_send_goal(self, query, key):
        A = self.action_type
        req = self._request(query, f'{A}_SendGoal_Request')
        if req is None:
            return
        msg, seq, gid = req
        uuid = bytes(bytearray(msg.goal_id.uuid))
        now = time.time_ns()
        g = self.c['gripper']
        with self.lock:
            g['goals'] += 1
            reason = None
            if A == PARALLEL:
                position = list(msg.goal.command.position)
                # parallel_gripper_action_controller goal_callback: only position.size() == 1
                if len(position) != 1:
                    reason = ('Received action goal with wrong number of position values, '
                              f'expects 1, got {len(position)}')
                target = float(position[0]) if position else math.nan
                max_effort = None
            else:
                # gripper_action_controller goal_callback accepts every goal
                target = float(msg.goal.command.position)
                max_effort = float(msg.goal.command.max_effort)
            if reason is None and self.refuse_gripper_goals:
                reason = 'refused by the stand-in (--refuse-gripper-goals / command)'
            if reason is None and self.fault and self.args.fault_semantics == 'standin':
                reason = 'refused by the stand-in: arm faulted (upstream would accept it)'
            if reason is None and uuid in self.goals:
                reason = 'goal id already exists'  # rcl_action_accept_new_goal fails
            if reason is not None:
                g['refused'] += 1
                log('gripper goal refused:', reason)
                resp = self.types.msg(f'{A}_SendGoal_Response', accepted=False, stamp=self._time(0))
                self._reply(query, key, self.types.encode(resp, f'{A}_SendGoal_Response'), seq, gid)
                return
            g['accepted'] += 1
            g['last_goal'] = target
            # accepted_callback: preempt_active_goal() -> the old goal ends CANCELED, empty result
            self._preempt(now)
            self.goals[uuid] = {'uuid': uuid, 'stamp': now, 'status': STATUS_ACCEPTED,
                                'result': None, 'terminal_ns': None, 'target': target}
            resp = self.types.msg(f'{A}_SendGoal_Response', accepted=True, stamp=self._time(now))
            self._reply(query, key, self.types.encode(resp, f'{A}_SendGoal_Response'), seq, gid)
            self._publish_status()
            # rclcpp_action: ACCEPT_AND_EXECUTE -> execute() before handle_accepted
            self.goals[uuid]['status'] = STATUS_EXECUTING
            self._publish_status()
            self.grip_cmd = target
            if max_effort is not None:
                self.grip_max_effort = max_effort
            self.last_movement_ns = now
            self.active_goal = uuid

    def _preempt(self, now):
        if self.active_goal is None:
            return
        old = self.goals.get(self.active_goal)
        self.active_goal = None
        if old is not None and old['status'] not in TERMINAL:
            self._finish(old, STATUS_CANCELED, self._empty_result(), now)

    def _empty_result(self):
        return self.types.msg(f'{self.action_type}_Result', **self._result_fields(None))

    def _result_fields(self, outcome):
        A = self.action_type
        if A == PARALLEL:
            # empty Result() for preempt/cancel; on success/stall pre_alloc_result_: state with
            # position[0] = current position, effort[0] = computed_command_ (never set: 0.0)
            done = outcome is not None
            js = self.types.msg('sensor_msgs/msg/JointState', header=self.types.msg(
                'std_msgs/msg/Header', stamp=self._time(0), frame_id=''), name=[],
                position=_f64([outcome['position']] if done else []), velocity=_f64([]),
                effort=_f64([0.0] if done else []))
            fields = {'state': js, 'stalled': False, 'reached_goal': False}
            if done:
                fields.update(stalled=outcome['stalled'], reached_goal=outcome['reached'])
            return fields
        fields = {'position': 0.0, 'effort': 0.0, 'stalled': False, 'reached_goal': False}
        if outcome is not None:
            # hardware_interface_adapter (position): computed_command_ = max_allowed_effort
            fields.update(position=outcome['position'], effort=self.grip_max_effort,
                          stalled=outcome['stalled'], reached_goal=outcome['reached'])
        return fields

    def _finish(self, goal, status, result, now):
        """A goal reaches a terminal state: status published, waiting get_result answered."""
        goal['status'] = status
        goal['result'] = result
        goal['terminal_ns'] = now
        g = self.c['gripper']
        if status == STATUS_SUCCEEDED:
            g['succeeded'] += 1
            if getattr(result, 'stalled', False):
                g['stalled'] += 1
        elif status == STATUS_CANCELED:
            g['canceled'] += 1
        elif status == STATUS_ABORTED:
            g['aborted'] += 1
        self._publish_status()
        for query, seq, gid, key in self.waiting_results.pop(goal['uuid'], []):
            try:
                self._send_result(query, key, seq, gid, status, result)
            except Exception:
                log('error answering get_result:\n' + traceback.format_exc())

    def _send_result(self, query, key, seq, gid, status, result):
        A = self.action_type
        resp = self.types.msg(f'{A}_GetResult_Response', status=status, result=result)
        self._reply(query, key, self.types.encode(resp, f'{A}_GetResult_Response'), seq, gid)

    def _on_get_result(self, query, key):
        A = self.action_type
        req = self._request(query, f'{A}_GetResult_Request')
        if req is None:
            return
        msg, seq, gid = req
        uuid = bytes(bytearray(msg.goal_id.uuid))
        with self.lock:
            self.c['gripper']['get_result_requests'] += 1
            goal = self.goals.get(uuid)
            if goal is None:
                # rclcpp_action: unknown goal -> STATUS_UNKNOWN at once, default result
                self._send_result(query, key, seq, gid, STATUS_UNKNOWN, self._empty_result())
            elif goal['status'] in TERMINAL:
                self._send_result(query, key, seq, gid, goal['status'], goal['result'])
            else:
                # held open until the goal ends (the query object is kept; no thread blocks)
                self.waiting_results.setdefault(uuid, []).append((query, seq, gid, key))

    def _on_cancel_goal(self, query, key):
        req = self._request(query, 'action_msgs/srv/CancelGoal_Request')
        if req is None:
            return
        msg, seq, gid = req
        uuid = bytes(bytearray(msg.goal_info.goal_id.uuid))
        req_ns = int(msg.goal_info.stamp.sec) * 1_000_000_000 + int(msg.goal_info.stamp.nanosec)
        zero = not any(uuid)
        now = time.time_ns()
        with self.lock:
            self.c['gripper']['cancel_requests'] += 1
            # rcl_action_process_cancel_request
            to_cancel = []
            if not zero and req_ns == 0:
                code = CANCEL_ERROR_UNKNOWN_GOAL_ID
                goal = self.goals.get(uuid)
                if goal is not None:
                    if goal['status'] in (STATUS_ACCEPTED, STATUS_EXECUTING):
                        to_cancel.append(goal)
                        code = CANCEL_ERROR_NONE
                    else:
                        code = CANCEL_ERROR_GOAL_TERMINATED
            else:
                code = CANCEL_ERROR_NONE
                limit = (1 << 63) - 1 if zero and req_ns == 0 else req_ns
                for goal in self.goals.values():
                    if goal['status'] in (STATUS_ACCEPTED, STATUS_EXECUTING) and (
                            goal['stamp'] <= limit or goal['uuid'] == uuid):
                        to_cancel.append(goal)
            infos = []
            for goal in to_cancel:
                # both gripper controllers' cancel_callback return ACCEPT; for the active goal
                # they hold the current position and mark it canceled (empty result).
                goal['status'] = STATUS_CANCELING
                infos.append(self.types.msg('action_msgs/msg/GoalInfo', goal_id=self.types.msg(
                    'unique_identifier_msgs/msg/UUID', uuid=_uuid_array(goal['uuid'])),
                    stamp=self._time(goal['stamp'])))
            if to_cancel:
                self._publish_status()
            for goal in to_cancel:
                if goal['uuid'] == self.active_goal:
                    self.grip_cmd = self.grip_pos  # set_hold_position
                    self.active_goal = None
                    self.rt_terminal.append((goal['uuid'], STATUS_CANCELED, self._empty_result()))
            resp = self.types.msg('action_msgs/srv/CancelGoal_Response', return_code=code,
                                  goals_canceling=infos)
            self._reply(query, key, self.types.encode(resp, 'action_msgs/srv/CancelGoal_Response'), seq, gid)

    def _publish_status(self):
        # rclcpp_action Server::publish_status: every goal handle the server still holds
        status_list = []
        for goal in self.goals.values():
            status_list.append(self.types.msg('action_msgs/msg/GoalStatus', goal_info=self.types.msg(
                'action_msgs/msg/GoalInfo', goal_id=self.types.msg(
                    'unique_identifier_msgs/msg/UUID', uuid=_uuid_array(goal['uuid'])),
                stamp=self._time(goal['stamp'])), status=goal['status']))
        msg = self.types.msg('action_msgs/msg/GoalStatusArray', status_list=status_list)
        self._put(self.status_pub, self.status_gid,
                  self.types.encode(msg, 'action_msgs/msg/GoalStatusArray'), 'status')

    def _action_monitor(self):
        """RealtimeGoalHandle::runNonRealtime on a wall timer at action_monitor_rate (20 Hz):
        results requested by the control loop are delivered here; expired goals are dropped."""
        period = 1.0 / ACTION_MONITOR_RATE_HZ
        while not self.stop.wait(period):
            try:
                now = time.time_ns()
                with self.lock:
                    requests, self.rt_terminal = self.rt_terminal, []
                    for uuid, status, result in requests:
                        goal = self.goals.get(uuid)
                        if goal is not None and goal['status'] not in TERMINAL:
                            self._finish(goal, status, result, now)
                    expired = [u for u, g in self.goals.items()
                               if g['terminal_ns'] is not None and now - g['terminal_ns'] > RESULT_TIMEOUT_NS]
                    for u in expired:
                        del self.goals[u]
                    if expired:
                        self._publish_status()
            except Exception:
                log('error in action monitor:\n' + traceback.format_exc())

    # ---- fault controller --------------------------------------------------------------
    def _on_reset_fault(self, query, key):
        req = self._request(query, 'example_interfaces/srv/Trigger_Request')
        if req is None:
            return
        _, seq, gid = req
        with self.lock:
            was = self.fault
            self.fault = False
            self.c['fault']['resets'] += 1
            self.fault_pub_due = True
            if was and self.args.fault_semantics == 'upstream':
                # the arm resumes following the JTC's (possibly moved-on) command at once
                self.hw_pos = list(self.cmd_pos)
        # picknik_reset_fault_controller resetFault: success from the hardware's async result;
        # the message is left empty upstream.
        resp = self.types.msg('example_interfaces/srv/Trigger_Response', success=True, message='')
        self._reply(query, key, self.types.encode(resp, 'example_interfaces/srv/Trigger_Response'), seq, gid)
        log('fault reset' if was else 'reset_fault called without a fault')

    def _publish_fault(self):
        msg = self.types.msg('example_interfaces/msg/Bool', data=bool(self.fault))
        self._put(self.fault_pub, self.fault_gid, self.types.encode(msg, 'example_interfaces/msg/Bool'),
                  'internal_fault')
        self.c['fault']['published'] += 1

    # ---- control keys ------------------------------------------------------------------
    def _on_command(self, sample):
        try:
            text = sample.payload.to_bytes().decode('utf-8')
            cmd = json.loads(text)
            if not isinstance(cmd, dict):
                raise ValueError('not a JSON object')
            known = {'fault', 'object_at', 'joint_states', 'controller_active', 'refuse_gripper_goals'}
            unknown = set(cmd) - known
            if unknown:
                raise ValueError(f'unknown fields {sorted(unknown)}')
            for k in ('joint_states', 'controller_active', 'refuse_gripper_goals'):
                if k in cmd and not isinstance(cmd[k], bool):
                    raise ValueError(f'{k} must be a boolean')
            if 'fault' in cmd and cmd['fault'] is not True:
                raise ValueError('fault: only true (recovery is through reset_fault only)')
            if 'object_at' in cmd and cmd['object_at'] is not None and (
                    isinstance(cmd['object_at'], bool) or not isinstance(cmd['object_at'], (int, float))
                    or not math.isfinite(cmd['object_at'])):
                raise ValueError('object_at must be a number or null')
            with self.lock:
                self.commands.append(cmd)
        except Exception as exc:
            with self.lock:
                self.c['bad_command'] += 1
            log(f'bad command: {exc}')

    def _apply_commands(self):
        while self.commands:
            cmd = self.commands.popleft()
            if cmd.get('fault') is True:
                if not self.fault:
                    self.c['fault']['faults'] += 1
                    self.fault_pub_due = True
                    log('fault raised')
                self.fault = True
                if self.args.fault_semantics == 'standin':
                    self._hold()
            if 'object_at' in cmd:
                self.object_at = None if cmd['object_at'] is None else float(cmd['object_at'])
            if 'joint_states' in cmd:
                self.js_enabled = cmd['joint_states']
            if 'controller_active' in cmd:
                if self.controller_active and not cmd['controller_active']:
                    self._hold()  # on_deactivate: the arm stays where it is
                self.controller_active = cmd['controller_active']
            if 'refuse_gripper_goals' in cmd:
                self.refuse_gripper_goals = cmd['refuse_gripper_goals']

    def _hold(self):
        self.traj = None
        self.pending_traj = None
        self.cmd_pos = list(self.hw_pos)
        self.cmd_vel = [0.0] * 7
        self.commanded_end = list(self.hw_pos)

    def status(self):
        with self.lock:
            c = json.loads(json.dumps(self.c))
            c['joints'] = list(self.published_pos)
            c['velocities'] = list(self.published_vel)
            c['commanded_end'] = list(self.commanded_end)
            c['gripper']['position'] = self.grip_pos
            c['gripper']['object_at'] = self.object_at
            c['gripper']['active_goal'] = self.active_goal.hex() if self.active_goal else None
            c['fault']['active'] = self.fault
            c['controller_active'] = self.controller_active
            c['joint_states']['enabled'] = self.js_enabled
            c['uptime_s'] = time.monotonic() - self.started
            c['standin'] = {'distro': self.args.distro, 'gripper_action': self.action_type,
                            'namespace': self.namespace, 'domain': self.args.domain,
                            'zid': self.zid, 'rate_hz': self.rate,
                            'fault_semantics': self.args.fault_semantics,
                            'keys': self.keys, 'tokens': self.token_keys}
            return c

    def _on_status(self, query, key):
        query.reply(key, json.dumps(self.status()).encode())
        query.drop()

    # ---- the control loop (controller manager at --rate-hz) ----------------------------
    def tick(self, now):
        a = self.args
        dt = self.period_ns / 1e9
        with self.lock:
            self._apply_commands()
            # read(): state interfaces (wrapped by the real hardware interface)
            meas_pos = self.hw_pos if a.no_wrap else [wrap_minus_pi_pi(x) for x in self.hw_pos]
            meas_vel = list(self.hw_vel)
            grip_pos, grip_vel = self.grip_pos, self.grip_vel
            js_on = self.js_enabled and (a.joint_states_for_s is None or
                                         time.monotonic() - self.started < a.joint_states_for_s)
            # joint_state_broadcaster: position, velocity, effort of every joint
            if js_on:
                self.published_pos = list(meas_pos)
                self.published_vel = meas_vel

            # joint_trajectory_controller update()
            if self.pending_traj is not None:
                self.traj, self.pending_traj = self.pending_traj, None
            if self.traj is not None:
                if not self.traj.sampled_already:
                    # interpolate_from_desired_state false: from the state interfaces
                    self.traj.set_point_before(now, meas_pos, meas_vel, CONTINUOUS)
                    self.traj.begin(now)
                out = self.traj.sample(now + self.period_ns)
                if out is not None:
                    self.cmd_pos, self.cmd_vel = out[0], out[1]

            # gripper controller update(): check_for_success with the state read, then command
            if self.active_goal is not None:
                goal = self.goals.get(self.active_goal)
                err = self.grip_cmd - grip_pos
                if abs(err) < GOAL_TOLERANCE:
                    res = self.types.msg(f'{self.action_type}_Result', **self._result_fields(
                        {'position': grip_pos, 'stalled': False, 'reached': True}))
                    self.rt_terminal.append((self.active_goal, STATUS_SUCCEEDED, res))
                    self.active_goal = None
                elif abs(grip_vel) > STALL_VELOCITY_THRESHOLD:
                    self.last_movement_ns = now
                elif (now - self.last_movement_ns) / 1e9 > a.stall_timeout_s:
                    # allow_stalling: true -> SUCCEEDED with stalled = true
                    res = self.types.msg(f'{self.action_type}_Result', **self._result_fields(
                        {'position': grip_pos, 'stalled': True, 'reached': False}))
                    self.rt_terminal.append((self.active_goal, STATUS_SUCCEEDED, res))
                    self.active_goal = None
                if goal is None:
                    self.active_goal = None

            # write(): mock hardware
            frozen = self.fault  # a faulted Kortex arm sends no joint or gripper command
            if not frozen:
                self.hw_vel = list(self.cmd_vel) if self.traj is not None else [0.0] * 7
                self.hw_pos = list(self.cmd_pos)
                speed = GRIPPER_CLOSED / a.gripper_stroke_s
                new = grip_pos
                if math.isfinite(self.grip_cmd):
                    step = max(-speed * dt, min(speed * dt, self.grip_cmd - grip_pos))
                    new = grip_pos + step
                    if self.object_at is not None and step > 0 and new > self.object_at:
                        new = max(grip_pos, self.object_at) if grip_pos < self.object_at else grip_pos
                self.grip_vel = (new - grip_pos) / dt
                self.grip_pos = new
            else:
                self.hw_vel = [0.0] * 7
                self.grip_vel = 0.0
            fault_due = False
            if not a.no_fault_controller:
                fault_due = self.fault_pub_due
                self.fault_pub_due = False
                if now >= self._next_fault_pub:
                    fault_due = True
                    self._next_fault_pub = now + int(1e9 / a.fault_rate_hz)
            js_payload = None
            if js_on:
                self.c['joint_states']['published'] += 1
                names = self.joints + [self.gripper_joint]
                js_payload = self.types.encode(self.types.msg(
                    'sensor_msgs/msg/JointState',
                    header=self.types.msg('std_msgs/msg/Header', stamp=self._time(now), frame_id=a.frame_id),
                    name=names, position=_f64(meas_pos + [grip_pos]),
                    velocity=_f64(meas_vel + [grip_vel]), effort=_f64([0.0] * 8)),
                    'sensor_msgs/msg/JointState')
            if fault_due:
                self._publish_fault()
        if js_payload is not None:
            self._put(self.js_pub, self.js_gid, js_payload, 'joint_states')

    def run(self):
        # a 1 us timer slack for this thread (prctl PR_SET_TIMERSLACK), so that the
        # deadline sleeps below wake on time
        try:
            ctypes.CDLL(None, use_errno=True).prctl(29, 1000, 0, 0, 0)
        except Exception:
            pass
        self._next_fault_pub = 0
        monitor = threading.Thread(target=self._action_monitor, name='action-monitor', daemon=True)
        monitor.start()
        try:  # warm up: rosbags generates its (de)serializers on first use
            self.tick(time.time_ns())
        except Exception:
            log('error in the first tick:\n' + traceback.format_exc())
        print('standin ready', flush=True)
        period = 1.0 / self.rate
        end = None if self.args.duration_s is None else time.perf_counter() + self.args.duration_s
        deadline = time.perf_counter()
        last_error_log = 0.0
        while not self.stop.is_set():
            try:
                self.tick(time.time_ns())
            except Exception:
                self.c['loop_errors'] = self.c.get('loop_errors', 0) + 1
                if time.monotonic() - last_error_log > 1.0:  # at most one a second
                    last_error_log = time.monotonic()
                    log('error in control loop:\n' + traceback.format_exc())
            deadline += period
            now = time.perf_counter()
            if end is not None and now >= end:
                break
            delay = deadline - now
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:
                self.c['overruns'] += 1
                log(f'control loop {-delay * 1e3:.0f} ms late: skipping the missed ticks')
                deadline = now  # fell far behind: start over rather than burst
        self.stop.set()
        monitor.join(timeout=1.0)

    def close(self):
        try:
            with self.lock:
                for lst in self.waiting_results.values():
                    for query, *_ in lst:
                        try:
                            query.drop()
                        except Exception:
                            pass
                self.waiting_results.clear()
            self.session.close()
        except Exception:
            log('error closing session:\n' + traceback.format_exc())


def _uuid_array(b):
    return np.frombuffer(b, dtype=np.uint8).copy()


def _f64(values):
    return np.array(values, dtype=np.float64)


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--listen', required=True, help='zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447')
    ap.add_argument('--domain', type=int, default=0)
    ap.add_argument('--namespace', default='', help="ROS namespace ('' = '/', the stock launch)")
    ap.add_argument('--joint-prefix', default='')
    ap.add_argument('--initial-joints', default=None, help='q1,...,q7 in rad (default all 0)')
    ap.add_argument('--rate-hz', type=float, default=1000.0)
    ap.add_argument('--gripper-action', choices=['parallel', 'gripper-command'], default=None)
    ap.add_argument('--distro', choices=['jazzy', 'humble'], default='jazzy')
    ap.add_argument('--gripper-stroke-s', type=float, default=0.5)
    ap.add_argument('--stall-timeout-s', type=float, default=1.0)
    ap.add_argument('--no-wrap', action='store_true')
    ap.add_argument('--no-fault-controller', action='store_true')
    ap.add_argument('--joint-states-for-s', type=float, default=None)
    ap.add_argument('--refuse-gripper-goals', action='store_true')
    ap.add_argument('--control', default=None)
    ap.add_argument('--duration-s', type=float, default=None)
    ap.add_argument('--report', default=None)
    ap.add_argument('--frame-id', default='base_link',
                    help="joint_states header.frame_id (joint_state_broadcaster's default: base_link)")
    ap.add_argument('--fault-rate-hz', type=float, default=10.0,
                    help='internal_fault rate (upstream: try_publish every controller update)')
    ap.add_argument('--fault-semantics', choices=['standin', 'upstream'], default='standin',
                    help='standin: while faulted trajectories are ignored and gripper goals refused; '
                         'upstream: as ros2_kortex on a real arm: the controllers accept and run '
                         'them, the arm and gripper do not move (so gripper goals end stalled), '
                         'and after reset_fault the arm jumps to the JTC command')
    a = ap.parse_args(argv)
    if a.gripper_action is None:
        a.gripper_action = 'gripper-command' if a.distro == 'humble' else 'parallel'
    if a.initial_joints is None:
        a.initial_joints = [0.0] * 7
    else:
        vals = [float(x) for x in a.initial_joints.split(',')]
        if len(vals) != 7 or not all(math.isfinite(v) for v in vals):
            ap.error('--initial-joints needs 7 finite numbers')
        a.initial_joints = vals
    if not (a.rate_hz > 0 and a.gripper_stroke_s > 0 and a.stall_timeout_s >= 0 and a.fault_rate_hz > 0):
        ap.error('rates and times must be positive')
    ns = a.namespace.strip('/')
    if any(not (ch.isalnum() or ch in '_/') for ch in ns):
        ap.error('bad namespace')
    if a.control is None:
        a.control = f'standin/d{a.domain}' + (f'/{ns}' if ns else '')
    return a


def main(argv=None):
    args = parse_args(argv)
    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    # A driver whose launcher died (killed, not stopped) ends too, as the
    # bgbg processes do with --exit-with-launcher: no orphan at 1 kHz.
    parent = os.getppid()

    def watch_parent():
        while not stop.wait(0.5):
            if os.getppid() != parent:
                log('parent process gone: ending')
                stop.set()
    threading.Thread(target=watch_parent, daemon=True).start()
    standin = StandIn(args)
    standin.stop = stop
    standin.open()
    try:
        if not stop.is_set():
            standin.run()
    finally:
        report = None
        try:
            report = standin.status()
        except Exception:
            log('error building the report:\n' + traceback.format_exc())
        if args.report and report is not None:
            tmp = args.report + '.tmp'
            with open(tmp, 'w') as f:
                json.dump(report, f, indent=1)
            os.replace(tmp, args.report)
        standin.close()
    return 0


if __name__ == '__main__':
    sys.exit(main())
