"""A ROS 2 camera driver's topics, as rmw_zenoh puts them on zenoh, written
with an independent ROS 2 implementation: `rosbags` (its own CDR codec, type
store and RIHS01 hashes for ROS 2 Jazzy) over `eclipse-zenoh`. Nothing here
uses bgbg's encoder: the data key, the 33-byte attachment and the payloads
are built from rmw_zenoh's documented format (ros2/rmw_zenoh docs/design.md,
attachment_helpers.cpp).

Driven by tag-filter/tests/ros_image.rs. argv[1] is a JSON object:
  listen     the zenoh endpoint this "router" listens on
  domain     the ROS domain id
  topic      the image topic, fully qualified (e.g. "/cam/image_raw")
  k          the CameraInfo's K (9 numbers), published on the sibling camera_info
  size       optional: the CameraInfo's [width, height] (the full calibrated
             resolution; default [1280, 720])
  binning    optional: its [binning_x, binning_y] (default [0, 0])
  roi        optional: its roi [x_offset, y_offset, width, height] (default zeros)
  seconds    how long to publish
It prints one JSON line first: the hashes rosbags computes for Image and
CameraInfo, then publishes, every 0.15 s, one frame of each kind:
  rgb8 1280x720, mono8 640x480 with 3 bytes of row padding, yuv422 (UYVY)
  320x240, yuv422_yuy2 (YUYV) 320x240, mono16 big-endian 64x48,
every pixel's grey (x + 2y + kind) mod 256, header stamp
1_700_000_000 + kind seconds, 250_000_000 + kind ns; and a CameraInfo.
"""

import json
import sys
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

cfg = json.loads(sys.argv[1])
ts = get_typestore(Stores.ROS2_JAZZY)
Image = ts.types["sensor_msgs/msg/Image"]
CameraInfo = ts.types["sensor_msgs/msg/CameraInfo"]
RegionOfInterest = ts.types["sensor_msgs/msg/RegionOfInterest"]
Header = ts.types["std_msgs/msg/Header"]
Time = ts.types["builtin_interfaces/msg/Time"]

hashes = {t: ts.hash_rihs01(t) for t in ["sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo"]}
print(json.dumps(hashes), flush=True)


def key(topic, dds_type, ros_type):
    # <domain>/<fully qualified name without the leading '/'>/<pkg>::msg::dds_::<Type>_/<RIHS01_hash>
    return f"{cfg['domain']}/{topic.strip('/')}/{dds_type}/{hashes[ros_type]}"


image_topic = cfg["topic"]
info_topic = image_topic.rstrip("/").rsplit("/", 1)[0] + "/camera_info"
GID = bytes(range(0xA0, 0xB0))


def attachment(seq):
    # i64 sequence (LE), i64 source timestamp ns (LE), GID length 16, GID.
    return (seq.to_bytes(8, "little", signed=True)
            + time.time_ns().to_bytes(8, "little", signed=True)
            + bytes([16]) + GID)


def grey(w, h, kind):
    x = np.arange(w, dtype=np.int64)[None, :]
    y = np.arange(h, dtype=np.int64)[:, None]
    return ((x + 2 * y + kind) % 256).astype(np.uint8)


def header(kind):
    return Header(stamp=Time(sec=1_700_000_000 + kind, nanosec=250_000_000 + kind),
                  frame_id="cam_optical_frame")


def frames():
    out = []
    g = grey(1280, 720, 0)
    out.append(Image(header=header(0), height=720, width=1280, encoding="rgb8", is_bigendian=0,
                     step=1280 * 3, data=np.repeat(g, 3, axis=1).reshape(-1)))
    g = grey(640, 480, 1)
    padded = np.zeros((480, 643), dtype=np.uint8)
    padded[:, :640] = g
    padded[:, 640:] = 0xEE
    out.append(Image(header=header(1), height=480, width=640, encoding="mono8", is_bigendian=0,
                     step=643, data=padded.reshape(-1)))
    for kind, encoding, luma_first in [(2, "yuv422", False), (3, "yuv422_yuy2", True)]:
        g = grey(320, 240, kind)
        packed = np.full((240, 640), 128, dtype=np.uint8)
        if luma_first:
            packed[:, 0::2] = g
        else:
            packed[:, 1::2] = g
        out.append(Image(header=header(kind), height=240, width=320, encoding=encoding,
                         is_bigendian=0, step=640, data=packed.reshape(-1)))
    g = grey(64, 48, 4)
    be = np.zeros((48, 128), dtype=np.uint8)
    be[:, 0::2] = g  # the high byte first
    be[:, 1::2] = 0x5A
    out.append(Image(header=header(4), height=48, width=64, encoding="mono16", is_bigendian=1,
                     step=128, data=be.reshape(-1)))
    return out


size = cfg.get("size", [1280, 720])
binning = cfg.get("binning", [0, 0])
roi = cfg.get("roi", [0, 0, 0, 0])
info = CameraInfo(
    header=header(0), height=size[1], width=size[0], distortion_model="plumb_bob",
    d=np.array([0.1, -0.2, 0.001, -0.002, 0.05]), k=np.array(cfg["k"], dtype=np.float64),
    r=np.eye(3).reshape(-1),
    p=np.array([cfg["k"][0], 0.0, cfg["k"][2], 0.0, 0.0, cfg["k"][4], cfg["k"][5], 0.0,
                0.0, 0.0, 1.0, 0.0]),
    binning_x=binning[0], binning_y=binning[1],
    roi=RegionOfInterest(x_offset=roi[0], y_offset=roi[1], height=roi[3], width=roi[2],
                         do_rectify=False))

conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("listen/endpoints", json.dumps([cfg["listen"]]))
conf.insert_json5("scouting/multicast/enabled", "false")
session = zenoh.open(conf)
image_pub = session.declare_publisher(key(image_topic, "sensor_msgs::msg::dds_::Image_",
                                          "sensor_msgs/msg/Image"))
info_pub = session.declare_publisher(key(info_topic, "sensor_msgs::msg::dds_::CameraInfo_",
                                         "sensor_msgs/msg/CameraInfo"))
payloads = [bytes(ts.serialize_cdr(f, "sensor_msgs/msg/Image")) for f in frames()]
info_payload = bytes(ts.serialize_cdr(info, "sensor_msgs/msg/CameraInfo"))
seq = 0
end = time.time() + cfg["seconds"]
while time.time() < end:
    for p in payloads:
        seq += 1
        image_pub.put(p, attachment=attachment(seq))
        time.sleep(0.03)
    seq += 1
    info_pub.put(info_payload, attachment=attachment(seq))
    time.sleep(0.15)
session.close()
