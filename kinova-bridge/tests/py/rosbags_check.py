"""Independent check of the bridge's ROS 2 bytes with rosbags (a CDR library
and type store written apart from this project): read by
kinova-bridge/tests/rosbags_reference.rs.

stdin: JSON {"payloads": [{"type", "hex", "expect"}], "hashes": {type: hash}}.
Each payload is deserialised with rosbags, compared field by field with
`expect`, and serialised again by rosbags, which must give the same bytes.
Each hash is computed by rosbags (`hash_rihs01`). stdout: JSON
{"failures": [...], "checked": N}.
"""

import json
import sys

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

STORE = get_typestore(Stores.ROS2_JAZZY)

# control_msgs' gripper actions and their implicit types, as rosidl makes
# them (control_msgs ParallelGripperCommand.action, GripperCommand.action).
ACTIONS = {
    "control_msgs/action/ParallelGripperCommand": (
        "sensor_msgs/JointState command",
        "sensor_msgs/JointState state\nbool stalled\nbool reached_goal",
        "sensor_msgs/JointState state",
    ),
    "control_msgs/action/GripperCommand": (
        "control_msgs/GripperCommand command",
        "float64 position\nfloat64 effort\nbool stalled\nbool reached_goal",
        "float64 position\nfloat64 effort\nbool stalled\nbool reached_goal",
    ),
}


def register(name, text):
    types = get_types_from_msg(text, "tmp_pkg/msg/Tmp")
    ((consts, fields),) = types.values()
    STORE.register({name: (consts, fields)})


register("control_msgs/msg/GripperCommand", "float64 position\nfloat64 max_effort")
for action, (goal, result, feedback) in ACTIONS.items():
    register(f"{action}_Goal", goal)
    register(f"{action}_Result", result)
    register(f"{action}_Feedback", feedback)
    register(
        f"{action}_SendGoal_Request",
        f"unique_identifier_msgs/UUID goal_id\n{action}_Goal goal",
    )
    register(f"{action}_SendGoal_Response", "bool accepted\nbuiltin_interfaces/Time stamp")
    register(f"{action}_GetResult_Request", "unique_identifier_msgs/UUID goal_id")
    register(f"{action}_GetResult_Response", f"int8 status\n{action}_Result result")
    register(
        f"{action}_FeedbackMessage",
        f"unique_identifier_msgs/UUID goal_id\n{action}_Feedback feedback",
    )


def plain(value):
    """A rosbags message as JSON-like data."""
    if hasattr(value, "__dataclass_fields__"):
        return {k: plain(getattr(value, k)) for k in value.__dataclass_fields__ if k != "__msgtype__"}
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


def same(got, want, path, failures):
    if isinstance(want, dict):
        for k, v in want.items():
            if not isinstance(got, dict) or k not in got:
                failures.append(f"{path}.{k}: missing")
            else:
                same(got[k], v, f"{path}.{k}", failures)
    elif isinstance(want, list):
        if not isinstance(got, list) or len(got) != len(want):
            failures.append(f"{path}: {got!r} != {want!r}")
        else:
            for i, (g, w) in enumerate(zip(got, want)):
                same(g, w, f"{path}[{i}]", failures)
    elif isinstance(want, float):
        if not isinstance(got, (int, float)) or abs(got - want) > 1e-12:
            failures.append(f"{path}: {got!r} != {want!r}")
    elif got != want:
        failures.append(f"{path}: {got!r} != {want!r}")


def main():
    job = json.load(sys.stdin)
    failures, checked = [], 0
    for p in job["payloads"]:
        raw = bytes.fromhex(p["hex"])
        try:
            msg = STORE.deserialize_cdr(raw, p["type"])
        except Exception as e:  # noqa: BLE001 - reported, not raised
            failures.append(f"{p['type']}: rosbags cannot decode it: {e}")
            continue
        same(plain(msg), p["expect"], p["type"], failures)
        again = bytes(STORE.serialize_cdr(msg, p["type"]))
        if again != raw:
            failures.append(f"{p['type']}: rosbags re-encodes {again.hex()}, bridge sent {raw.hex()}")
        checked += 1
    for ty, want in job["hashes"].items():
        got = STORE.hash_rihs01(ty)
        if got != f"RIHS01_{want}":
            failures.append(f"hash {ty}: rosbags {got}, bridge RIHS01_{want}")
        checked += 1
    json.dump({"failures": failures, "checked": checked}, sys.stdout)


if __name__ == "__main__":
    main()
