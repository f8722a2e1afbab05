"""The live view from the outside: a plain WebSocket client (subprotocol foxglove.sdk.v1) gets the
server's info, the advertisement of gait_features with its ros2msg schema, and after subscribing
a message frame whose CDR decodes to what was sent; a client's publish, service call and parameter
change are refused. The shipped layout refers only to topics and fields the sample bag has."""

from __future__ import annotations

import asyncio
import json
import re
import struct
from pathlib import Path

from rclpy.serialization import deserialize_message, serialize_message
from rlks_msgs.msg import GaitFeatures
from websockets.asyncio.client import connect

from rlks_ros import bag
from rlks_ros.app.live import LAYOUT_PATH, LiveView

SAMPLE = Path(__file__).resolve().parents[2] / "bags" / "sample_session.mcap"


async def _recv_json(ws) -> dict:
    while True:
        frame = await asyncio.wait_for(ws.recv(), 5.0)
        if isinstance(frame, str):
            return json.loads(frame)


def test_a_websocket_client_receives_a_decodable_gait_features_message():
    live = LiveView(0)  # any free port
    sent = GaitFeatures(cycle=42, peak_angle=[0.28, 0.1, 1.08, 0.07], fell=False, body_weight=0.08)

    async def session() -> tuple[dict, dict, bytes, list[dict]]:
        async with connect(f"ws://127.0.0.1:{live.port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            info = await _recv_json(ws)
            live.log("/gait_features", "rlks_msgs/msg/GaitFeatures", serialize_message(GaitFeatures()), 1)
            adv = await _recv_json(ws)
            channel = adv["channels"][0]
            subscribe = {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel["id"]}]}
            await ws.send(json.dumps(subscribe))
            frame = b""
            for _ in range(50):  # the subscription takes effect asynchronously
                live.log("/gait_features", "rlks_msgs/msg/GaitFeatures", serialize_message(sent), 2)
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.1)
                    break
                except TimeoutError:
                    continue
            refusals = []
            await ws.send(json.dumps({"op": "advertise", "channels": [
                {"id": 1, "topic": "/impedance_command", "encoding": "cdr",
                 "schemaName": "rlks_msgs/msg/ImpedanceCommand"}]}))
            refusals.append(await _recv_json(ws))
            enc = b"cdr"
            await ws.send(struct.pack("<BIII", 0x02, 1, 1, len(enc)) + enc + b"\x00" * 8)  # service call
            refusals.append(await _recv_json(ws))
            await ws.send(json.dumps({"op": "setParameters",
                                      "parameters": [{"name": "alpha0", "value": 0.0}]}))
            refusals.append(await _recv_json(ws))
            return info, channel, frame, refusals

    try:
        info, channel, frame, refusals = asyncio.run(session())
    finally:
        live.close()
    assert info["op"] == "serverInfo" and info["capabilities"] == []
    assert channel["topic"] == "/gait_features" and channel["encoding"] == "cdr"
    assert channel["schemaName"] == "rlks_msgs/msg/GaitFeatures" and channel["schemaEncoding"] == "ros2msg"
    assert "float64[4] peak_angle" in channel["schema"]
    # message data frame: opcode 1, subscription id, log time, payload
    opcode, sub_id, log_time = struct.unpack("<BIQ", frame[:13])
    assert (opcode, sub_id, log_time) == (1, 7, 2)
    got = deserialize_message(frame[13:], GaitFeatures)
    assert got.cycle == 42 and list(got.peak_angle) == [0.28, 0.1, 1.08, 0.07] and got.body_weight == 0.08
    publish, call, params = refusals
    assert publish["op"] == "status" and publish["level"] == 2 and "clientPublish" in publish["message"]
    assert call["op"] == "serviceCallFailure" and "does not support services" in call["message"]
    assert params["op"] == "status" and params["level"] == 2, params


def test_the_live_server_binds_localhost_by_default():
    live = LiveView(0)
    try:
        assert live.host == "127.0.0.1" and live.url == f"ws://127.0.0.1:{live.port}"
    finally:
        live.close()


def test_the_layout_refers_to_the_sample_bags_topics_and_fields():
    layout = json.loads(LAYOUT_PATH.read_text())
    summary = bag.info(SAMPLE)
    types = {t["topic"]: t["type"] for t in summary["topics"]}
    script_outputs = set()
    for node in layout["userNodes"].values():
        src = node["sourceCode"]
        for topic in re.findall(r'inputs = \[([^\]]*)\]', src)[0].replace('"', "").split(","):
            assert topic.strip() in types, topic
        script_outputs.add(re.findall(r'output = "([^"]+)"', src)[0])
    paths = []
    for panel in layout["configById"].values():
        paths += [p["value"] for p in panel.get("paths", [])]
        paths += [panel[k] for k in ("path", "topicPath") if k in panel]
    assert len(paths) >= 20
    checked = 0
    for path in paths:
        topic, _, field = path.partition(".")
        if topic in script_outputs:
            continue
        assert topic in types, f"{path}: the bag has no topic {topic}"
        if field:
            name = re.split(r"[\[.@]", field)[0]
            fields = bag.get_message_class(types[topic]).get_fields_and_field_types()
            assert name in fields, f"{path}: {types[topic]} has no field {name}"
        checked += 1
    assert checked >= 16
    # every panel in the layout tree exists
    ids = re.findall(r'"(?:first|second)": "([^"]+)"', json.dumps(layout["layout"]))
    assert set(ids) == set(layout["configById"])
