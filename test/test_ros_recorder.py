"""`objdepth record`: what is published on real topics ends up in a finalised MCAP bag, field for field."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Image
from std_msgs.msg import String

from objdepth_ros.ros.recorder import BagRecorder
from objdepth_ros.ros.session import RosSession

DOMAIN = (os.getpid() + 1) % 200 + 20
STORE = get_typestore(Stores.ROS2_JAZZY)


def _image(i: int) -> Image:
    msg = Image(height=2, width=3, encoding="mono8", step=3, data=bytes([i] * 6))
    msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + i, 7 * i
    msg.header.frame_id = "cam"
    return msg


def _read(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=STORE) as reader:
        for conn, t_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t_ns, bytes(raw), reader.deserialize(raw, conn.msgtype)))
    return out


def _wait(pred, timeout=10.0) -> bool:
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            return False
        time.sleep(0.02)
    return True


@pytest.fixture()
def ros():
    with RosSession(domain_id=DOMAIN) as session:
        yield session


@pytest.mark.parametrize("name", ["rec", "rec.mcap"])
def test_recorder_writes_what_was_published_in_order(ros, tmp_path, name):
    pub_node = ros.node("talker")
    img_pub = pub_node.create_publisher(Image, "/cam/image", QoSProfile(depth=50))
    best_effort_pub = pub_node.create_publisher(String, "/chatter", qos_profile_sensor_data)
    out = tmp_path / name
    recorder = BagRecorder(ros.node("recorder"), out, ["/cam/image", "/chatter"])
    assert _wait(lambda: recorder.subscribed(["/cam/image", "/chatter"]))
    assert _wait(lambda: img_pub.get_subscription_count() > 0 and best_effort_pub.get_subscription_count() > 0)
    sent = [_image(i) for i in range(20)]
    for m in sent:
        img_pub.publish(m)
        best_effort_pub.publish(String(data=f"s{m.data[0]}"))
        time.sleep(0.005)
    assert _wait(lambda: recorder.counts["/cam/image"] == 20 and recorder.counts["/chatter"] >= 15)
    assert not out.exists()  # appears only when finalised
    assert recorder.close() == out
    assert out.is_file() if name.endswith(".mcap") else (out / "metadata.yaml").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # temporary folder removed
    got = _read(out)
    # (raw bytes differ only in CDR padding, which rclpy leaves uninitialised: compare the fields)
    assert [(bytes(m.data), m.encoding, m.header.frame_id, m.step) for _, _, m in got["/cam/image"]] == [
        (bytes(m.data), m.encoding, m.header.frame_id, m.step) for m in sent
    ]
    assert all(len(raw) == len(serialize_message(m)) for (_, raw, _), m in zip(got["/cam/image"], sent))
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, _, m in got["/cam/image"]]
    assert stamps == [(100 + i) * 10**9 + 7 * i for i in range(20)]
    log_times = [t for t, _, _ in got["/cam/image"]]
    assert log_times == sorted(log_times)
    # best effort may lose a message, never reorder or invent one
    chatter = [int(m.data[1:]) for _, _, m in got["/chatter"]]
    assert chatter == sorted(set(chatter)) and set(chatter) <= set(range(20)) and len(chatter) >= 15


def test_recorder_refuses_to_overwrite_and_needs_an_existing_folder(ros, tmp_path):
    node = ros.node("recorder")
    (tmp_path / "taken").mkdir()
    with pytest.raises(FileExistsError, match="exists already"):
        BagRecorder(node, tmp_path / "taken")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        BagRecorder(node, tmp_path / "no" / "bag")


def test_record_command_finalises_on_sigint_and_on_duration(ros, tmp_path):
    pub_node = ros.node("talker")
    pub = pub_node.create_publisher(String, "/chatter", QoSProfile(depth=50))
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN))
    out = tmp_path / "cmd.mcap"
    cmd = [sys.executable, "-m", "objdepth_ros.cli", "record", str(out), "--topics", "/chatter"]
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    try:
        assert _wait(lambda: pub.get_subscription_count() > 0, 30.0), "recorder did not subscribe"
        for i in range(10):
            pub.publish(String(data=str(i)))
            time.sleep(0.01)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "/chatter: 10" in err
    assert [m.data for _, _, m in _read(out)["/chatter"]] == [str(i) for i in range(10)]

    out2 = tmp_path / "timed"
    t0 = time.monotonic()
    done = subprocess.run(cmd[:4] + [str(out2), "--duration", "1.0"], env=env, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert time.monotonic() - t0 >= 1.0
    assert (out2 / "metadata.yaml").is_file()
