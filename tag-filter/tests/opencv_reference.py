"""OpenCV's answers to the calibration problems of tests/opencv_reference.rs.

Usage: opencv_reference.py IN.json OUT.json

An independent reference for tag_filter::calibrate: cv2.solvePnP (then
cv2.solvePnPRefineLM) for the camera's pose from all corners of all frames,
cv2.solvePnP (IPPE, refined) for each hand-eye sample's tag pose, and
cv2.calibrateRobotWorldHandEye(method=CALIB_ROBOT_WORLD_HAND_EYE_SHAH) for the
arm's base and the tool tag. Poses are written as 4x4 row-major matrices in
this crate's convention: `a_in_b` maps a's coordinates to b's.

OpenCV's robot-world/hand-eye equation is  cTw · wTb = cTg · gTb  with c its
camera, w its world (target), g its gripper, b its robot base. Ours,
tag_in_table = base_in_table · tool_in_base · tag_in_tool, is the same with
c = our tag, w = our table, g = our tool, b = our base, so:
  R_world2cam, t_world2cam     <- inverse(tag_in_table)  (cTw)
  R_base2gripper, t_base2gripper <- inverse(tool_in_base) (gTb)
  R_base2world, t_base2world   -> base_in_table          (wTb)
  R_gripper2cam, t_gripper2cam -> inverse(tag_in_tool)   (cTg)
"""

import json
import sys

import cv2
import numpy as np


def pose(r, t):
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = np.asarray(t).reshape(3)
    return m


def from_rvec(rvec, tvec):
    r, _ = cv2.Rodrigues(rvec)
    return pose(r, tvec)


def rows(m):
    return [list(map(float, row)) for row in m]


def main(src, dst):
    with open(src) as f:
        data = json.load(f)
    k = data["intrinsics"]
    camera_matrix = np.array(
        [[k["fx"], 0.0, k["cx"]], [0.0, k["fy"], k["cy"]], [0.0, 0.0, 1.0]]
    )
    dist = np.array(k["distortion"], dtype=np.float64)

    # The camera in the table frame from all corners of all frames.
    cam = data["camera"]
    obj = np.array(cam["object_points"], dtype=np.float64)
    img = np.array(cam["image_points"], dtype=np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, camera_matrix, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise SystemExit("solvePnP failed on the camera's corners")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera_matrix, dist, rvec, tvec)
    table_in_camera = from_rvec(rvec, tvec)
    camera_in_table = np.linalg.inv(table_in_camera)

    # Hand-eye: each sample's tag pose, then Shah's closed form on OpenCV's
    # tag poses and on ours.
    he = data["hand_eye"]
    h = he["tag_size"] / 2.0
    # The detector's corner order, tag frame (tag_filter::pose::tag_corners).
    tag_obj = np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])
    he_camera = np.array(he["camera_in_table"])
    tags_in_table = []
    for s in he["samples"]:
        corners = np.array(s["corners"], dtype=np.float64)
        ok, rvec, tvec = cv2.solvePnP(tag_obj, corners, camera_matrix, dist, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            raise SystemExit("solvePnP failed on a sample's tag")
        rvec, tvec = cv2.solvePnPRefineLM(tag_obj, corners, camera_matrix, dist, rvec, tvec)
        tags_in_table.append(he_camera @ from_rvec(rvec, tvec))

    def shah(tags):
        world2cam = [np.linalg.inv(t) for t in tags]
        base2gripper = [np.linalg.inv(np.array(s["tool_in_base"])) for s in he["samples"]]
        r_b2w, t_b2w, r_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(
            [m[:3, :3] for m in world2cam],
            [m[:3, 3].reshape(3, 1) for m in world2cam],
            [m[:3, :3] for m in base2gripper],
            [m[:3, 3].reshape(3, 1) for m in base2gripper],
            method=cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
        )
        return pose(r_b2w, t_b2w), np.linalg.inv(pose(r_g2c, t_g2c))

    base_cv, tag_cv = shah(tags_in_table)
    base_ours, tag_ours = shah([np.array(t) for t in he["ours_tags_in_table"]])
    out = {
        "opencv_version": cv2.__version__,
        "camera_in_table": rows(camera_in_table),
        "tags_in_table": [rows(t) for t in tags_in_table],
        "shah_on_opencv_pnp": {"base_in_table": rows(base_cv), "tag_in_tool": rows(tag_cv)},
        "shah_on_our_pnp": {"base_in_table": rows(base_ours), "tag_in_tool": rows(tag_ours)},
    }
    with open(dst, "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
