"""The ROS 2 output (deploy/ros/): a memory run of fig8_doors recorded with `--mcap`, read back with two
independent readers (mcap-ros2-support and rosbags) and checked against the run's result.json and the
world's ground truth; `swarmpath export` of a run's folder; the refusals of bad input."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.typesys import Stores, get_typestore
from ruamel.yaml import YAML

from deploy.cli import main as cli_main
from deploy.ros import messages as rm
from deploy.ros.gateway import items_of
from sim_world.carry import clearances
from sim_world.scenario import load_scenario
from sim_world.world import World

LINE_STRIP, LINE_LIST, SPHERE_LIST, TRIANGLE_LIST, DELETEALL = 4, 5, 7, 11, 3  # visualization_msgs/Marker
CDR_LE = bytes([0, 1, 0, 0])
ROUND_S = 0.1


def _record(tmp: Path, model: str) -> tuple[dict[str, Any], Path]:
    out, mcap = tmp / "out", tmp / "run.mcap"
    args = ["run", "fig8_doors", "--transport", "memory", "--model", model, "--out", str(out)]
    assert cli_main([*args, "--mcap", str(mcap), "--round-time", str(ROUND_S)]) == 0
    return json.loads((out / "result.json").read_text()), mcap


@pytest.fixture(scope="module", params=["paper", "swept"])
def recorded(request, tmp_path_factory):
    result, mcap = _record(tmp_path_factory.mktemp(request.param), request.param)
    return request.param, result, mcap


READERS: dict[str, Any] = {}  # filled below: name -> read function


@pytest.fixture(params=["mcap_ros2", "rosbags"])
def decoded(request, recorded):
    """(model, result.json, the recording's messages by log time) as one of the two readers decodes them."""
    model, result, mcap = recorded
    return model, result, by_time(READERS[request.param](mcap))


def read_mcap_ros2(path: Path) -> list[tuple[str, int, Any, bytes]]:
    """(topic, log time, decoded message, CDR bytes) of every message, by mcap-ros2-support."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            assert summary.schemas[ch.schema_id].encoding == "ros2msg"
        return [(ch.topic, m.log_time, dec, m.data) for _s, ch, m, dec in reader.iter_decoded_messages()]


def read_rosbags(path: Path) -> list[tuple[str, int, Any, bytes]]:
    """(topic, log time, decoded message, CDR bytes) of every message, by rosbags' reader and typestore."""
    ts = get_typestore(Stores.ROS2_HUMBLE)
    reader = McapReader(path)
    reader.open()
    try:
        return [
            (c.topic, t, ts.deserialize_cdr(data, c.msgtype), bytes(data))
            for c, t, data in reader.messages(reader.connections)
        ]
    finally:
        reader.close()


READERS.update(mcap_ros2=read_mcap_ros2, rosbags=read_rosbags)


def test_the_rosbag2_metadata_inside_names_each_topics_type_hash(recorded):
    """What `ros2 bag play FILE` reads of a single MCAP file: its rosbag2 metadata record."""
    _model, _result, mcap = recorded
    ts = get_typestore(Stores.ROS2_HUMBLE)
    with mcap.open("rb") as f:
        [meta] = [m for m in make_reader(f).iter_metadata() if m.name == "rosbag2"]
    info = YAML(typ="safe").load(meta.metadata["serialized_metadata"])
    topics = [t["topic_metadata"] for t in info["topics_with_message_count"]]
    assert info["relative_file_paths"] == [mcap.name]
    assert {t["name"] for t in topics} >= set(rm.TYPES) - {rm.OBJECT}  # the object: a carried run's
    for t in topics:
        assert t["serialization_format"] == "cdr"
        assert t["type_description_hash"] == ts.hash_rihs01(t["type"])


def yaw(q: Any) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def summary_of(diag: Any) -> dict[str, str]:
    [status] = [s for s in diag.status if s.name == rm.SUMMARY]
    return {kv.key: kv.value for kv in status.values}


def by_time(msgs: list[tuple[str, int, Any, bytes]]) -> dict[int, dict[str, Any]]:
    out: dict[int, dict[str, Any]] = defaultdict(dict)
    for topic, t, dec, _raw in msgs:
        out[t][topic] = dec
    return dict(sorted(out.items()))


def test_the_recording_is_ros2_cdr_and_both_readers_agree(recorded):
    _model, _result, mcap = recorded
    ours = read_mcap_ros2(mcap)
    theirs = read_rosbags(mcap)
    assert ours and all(raw[:4] == CDR_LE for *_x, raw in ours)
    assert [(t, lt) for t, lt, _d, _r in ours] == [(t, lt) for t, lt, _d, _r in theirs]
    assert [raw for *_x, raw in ours] == [raw for *_x, raw in theirs]
    for (topic, _t, a, _raw), (_t2, _lt, b, _raw2) in zip(ours, theirs, strict=True):
        if topic == rm.PATH:
            assert [(p.pose.position.x, p.pose.position.y, yaw(p.pose.orientation)) for p in a.poses] == [
                (p.pose.position.x, p.pose.position.y, yaw(p.pose.orientation)) for p in b.poses
            ]
        elif topic == rm.TREE:
            assert [(p.x, p.y) for p in a.markers[0].points] == [(p.x, p.y) for p in b.markers[0].points]
    assert {t for t, *_ in ours} >= {rm.TF, rm.TREE, rm.PATH, rm.FOOTPRINTS, rm.ROBOTS}


def test_the_last_frame_is_the_result(decoded):
    _model, result, frames = decoded
    last = frames[max(frames)]
    assert summary_of(last[rm.ROBOTS])["path"].split() == [str(i) for i in result["path"]]
    poses = [(p.pose.position.x, p.pose.position.y, yaw(p.pose.orientation)) for p in last[rm.PATH].poses]
    assert len(poses) == len(result["carry"]["poses"]) > 0
    for (x, y, theta), (rx, ry, rtheta) in zip(poses, result["carry"]["poses"], strict=True):
        assert (x, y) == (rx, ry)
        assert abs(math.remainder(theta - rtheta, math.pi)) < 1e-9  # theta and theta + pi: one footprint
    # every LINE_LIST segment is a (robot, next hop) pair of the final tree, and every pair is there
    at = {(r["x"], r["y"]): r["id"] for r in result["robots"]}
    tree = last[rm.TREE].markers[0]
    assert tree.type == LINE_LIST
    pts = [at[(p.x, p.y)] for p in tree.points]
    segments = list(zip(pts[::2], pts[1::2], strict=True))
    assert sorted(segments) == sorted(
        (r["id"], r["next_hop"]) for r in result["robots"] if r["next_hop"] is not None
    )
    dots = next(m for m in last[rm.TREE].markers if m.type == SPHERE_LIST)
    want = {r["id"]: rm.CLASS_RGBA[r["class"]] for r in result["robots"]}
    got = {at[(p.x, p.y)]: (c.r, c.g, c.b, c.a) for p, c in zip(dots.points, dots.colors, strict=True)}
    assert set(got) == set(want)
    for i, rgba in want.items():  # ColorRGBA is float32
        assert got[i] == pytest.approx(rgba, abs=1e-6), i
    # /tf carries the true poses
    tf = {t.child_frame_id: t.transform for t in last[rm.TF].transforms}
    for r in result["robots"]:
        tr = tf[f"robot_{r['id']}"]
        assert (tr.translation.x, tr.translation.y) == (r["x"], r["y"])
        assert abs(math.remainder(yaw(tr.rotation) - r["heading"], 2 * math.pi)) < 1e-9


def _doors(markers: list[Any]) -> dict[str, bool]:
    """closed? per door, from a footprints message: a closed door is filled."""
    return {m.text: m.type == TRIANGLE_LIST for m in markers if m.ns == "doors"}


def test_footprint_colours_are_the_collisions_and_doors_change_at_their_round(decoded):
    model, result, frames = decoded
    seen_red = check_footprints_and_doors(frames, result, model)
    if model == "paper":
        assert seen_red > 0  # the paper's box hits the wall by the lower door while the upper is closed
    else:
        assert result["carry"]["collision_free"] and seen_red == 0


def check_footprints_and_doors(frames: dict[int, dict[str, Any]], result: dict[str, Any], model: str) -> int:
    """At every frame: rounds on the log time, each footprint red exactly where the box collides with
    that frame's doors; the upper door closed from the close event's round to the open's. Returns how
    many red footprints there were."""
    scenario = load_scenario("fig8_doors").with_model(model)
    t0 = min(frames)
    seen_red = 0
    closed_at: list[tuple[int, bool]] = []
    for t, msgs in frames.items():
        round_ = int(summary_of(msgs[rm.ROBOTS])["round"])
        assert t - t0 == round(round_ * ROUND_S * 1e9)  # simulated rounds mapped onto log time
        markers = msgs[rm.FOOTPRINTS].markers
        assert markers[0].action == DELETEALL
        doors = _doors(markers)
        if not closed_at or closed_at[-1][1] != doors["upper"]:
            closed_at.append((round_, doors["upper"]))
        world = World(scenario)
        for name, closed in doors.items():
            world.set_door(name, closed)
        path = msgs[rm.PATH].poses
        poses = np.array([(p.pose.position.x, p.pose.position.y, yaw(p.pose.orientation)) for p in path])
        prints = [m for m in markers if m.ns == "footprints"]
        assert len(prints) == len(poses)
        if not len(poses):
            continue
        hits = clearances(poses, scenario.obj, world.obstacle_geometry(), world.bounds) <= 0.0
        red = [np.allclose((m.color.r, m.color.g, m.color.b, m.color.a), rm.HIT_RGBA) for m in prints]
        assert red == hits.tolist()
        seen_red += sum(red)
    fired = [(e["fired_round"], e["action"] == "close_door") for e in result["events"]]
    assert closed_at == [(0, False), *fired]
    return seen_red


def test_scans_are_the_worlds(decoded):
    model, result, frames = decoded
    scans = {}
    for msgs in frames.values():
        scans.update((topic, dec) for topic, dec in msgs.items() if topic.endswith("/scan"))
    if model == "paper":  # fig8_doors has no scan; the paper model plans without one
        assert scans == {}
        return
    world = World(load_scenario("fig8_doors").with_model(model))
    for ev in result["events"]:
        world.set_door(ev["door"], ev["action"] == "close_door")
    truth = world.sensed_scans()
    assert set(scans) == {f"/robot_{i}/scan" for i in truth}
    spec = world.scenario.scan
    for i, ranges in truth.items():
        scan = scans[f"/robot_{i}/scan"]
        assert scan.header.frame_id == f"robot_{i}"
        assert scan.angle_increment == pytest.approx(2 * math.pi / spec.beams)
        assert scan.range_max == pytest.approx(spec.max_range)
        assert np.array_equal(np.asarray(scan.ranges), np.asarray(ranges, dtype=np.float32))


def test_the_types_are_the_same_from_humble_to_the_newest():
    """One recording for every distribution: the definitions, and so the hashes, do not differ."""
    types = [*rm.TYPES.values(), rm.SCAN_TYPE]
    humble = get_typestore(Stores.ROS2_HUMBLE)
    for store in (Stores.ROS2_JAZZY, Stores.ROS2_KILTED, Stores.LATEST):
        ts = get_typestore(store)
        assert [ts.hash_rihs01(t) for t in types] == [humble.hash_rihs01(t) for t in types]


def _timeline_of(out: Path, result: dict[str, Any], scenario_json: dict[str, Any]) -> None:
    """A timeline as a monitor writes one (deploy/observe/timeline.py): the world when it began, the
    robots' rows at the first event's round, the door closed, and result.json's rows after it."""
    close = result["events"][0]
    code = {"S": 0, "SM": 1, "U": 2}
    by_id = {r[0]: r for r in close["snapshot"]}
    robots = {r["id"]: r for r in result["robots"]}
    rows = [
        [
            i,
            code[robots[i]["class"]],
            cost,
            hop,
            robots[i]["theta_d"],
            robots[i]["gamma"],
            robots[i]["neighbors"],
        ]
        for i, (_i, cost, hop) in by_id.items()
    ]
    truth = {"v": 1, "scenario": scenario_json, "ops": [], "epoch": 0, "started": False}
    items = [
        {"format": "swarmpath-timeline", "v": 1, "truth": truth},
        {"t": 0.0, "round": 3, "rows": rows, "status": {}},
        {
            "t": 0.2,
            "round": close["fired_round"],
            "rows": [],
            "ops": [{"op": "door", "name": "upper", "closed": True}],
        },
    ]
    (out / "timeline.msgpack").write_bytes(b"".join(msgpack.packb(i) for i in items))


def test_export_writes_a_runs_folder(tmp_path, capsys):
    """`swarmpath export`: a timeline's frames, then result.json's (here: a run whose last event
    closed the door, so the result is the tree with the door closed)."""
    scn = load_scenario("fig8_doors").to_json()
    scn["events"] = scn["events"][:1]
    path = tmp_path / "one_event.json"
    path.write_text(json.dumps(scn))
    out = tmp_path / "out"
    assert cli_main(["run", str(path), "--transport", "memory", "--out", str(out)]) == 0
    result = json.loads((out / "result.json").read_text())
    scn["events"] = []
    _timeline_of(out, result, scn)
    mcap = tmp_path / "export" / "run.mcap"
    assert cli_main(["export", str(out), "--mcap", str(mcap)]) == 0
    assert "wrote" in capsys.readouterr().out
    frames = by_time(read_mcap_ros2(mcap))
    rounds = [int(summary_of(m[rm.ROBOTS])["round"]) for m in frames.values()]
    assert rounds == [3, result["events"][0]["fired_round"], result["rounds"]]
    doors = [_doors(m[rm.FOOTPRINTS].markers)["upper"] for m in frames.values()]
    assert doors == [False, True, True]
    last = frames[max(frames)]
    assert summary_of(last[rm.ROBOTS])["path"].split() == [str(i) for i in result["path"]]
    assert len(last[rm.PATH].poses) == len(result["carry"]["poses"])
    assert len(read_rosbags(mcap)) == sum(len(m) for m in frames.values())
    # `swarmpath ros DIR` plays the same messages, stamped from now
    topics, items = items_of(out, ROUND_S)
    played = list(items)
    assert [(i.topic, i.msgtype) for i in played] == [
        (t, m.__msgtype__) for t, _lt, m, _r in read_rosbags(mcap)
    ]
    assert set(topics) == {i.topic for i in played}


def test_a_recording_in_the_runs_folder_is_that_runs(tmp_path, monkeypatch):
    """A run clears its folder first: an earlier recording there does not outlive a run that fails,
    and a failed recording leaves nothing half-written."""
    import deploy.launch.memory.lockstep as run_module  # launch/run.py imports run_memory when it runs

    def fails(*args, watch, **kwargs):
        raise RuntimeError("the runner broke")

    out = tmp_path / "out"
    out.mkdir()
    (out / "run.mcap").write_bytes(b"an earlier run's")
    monkeypatch.setattr(run_module, "run_memory", fails)
    args = ["run", "fig8_doors", "--transport", "memory", "--out", str(out), "--mcap", str(out / "run.mcap")]
    with pytest.raises(RuntimeError, match="the runner broke"):
        cli_main(args)
    assert json.loads((out / "result.json").read_text())["status"] == "failed"
    assert sorted(p.name for p in out.iterdir()) == ["result.json"]  # no recording, no temporary


def test_bad_targets_are_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "out"
    code = cli_main(
        ["run", "fig8_doors", "--transport", "memory", "--out", str(out), "--mcap", str(tmp_path)]
    )
    assert code == 2
    assert "is a folder" in capsys.readouterr().err
    assert not out.exists()
    assert cli_main(["export", str(tmp_path / "nowhere"), "--mcap", str(tmp_path / "x.mcap")]) == 2
    assert "no result.json" in capsys.readouterr().err
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "result.json").write_text(json.dumps({"robots": []}))
    assert cli_main(["export", str(tmp_path / "run"), "--mcap", str(tmp_path / "x.mcap")]) == 2
    assert "no timeline" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".x.mcap")] == []


@pytest.mark.slow
@pytest.mark.zenoh
def test_a_zenoh_run_with_mcap_is_recorded_from_its_folder(tmp_path):
    out, mcap = tmp_path / "out", tmp_path / "zenoh.mcap"
    cmd = [sys.executable, "-m", "deploy.cli", "run", "fig8_doors", "--model", "swept", "--out", str(out)]
    proc = subprocess.run(
        [*cmd, "--mcap", str(mcap)], check=False, capture_output=True, text=True, timeout=240
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"wrote {mcap}" in proc.stdout
    result = json.loads((out / "result.json").read_text())
    frames = by_time(read_mcap_ros2(mcap))
    assert len(read_rosbags(mcap)) == sum(len(m) for m in frames.values())
    last = frames[max(frames)]
    assert summary_of(last[rm.ROBOTS])["path"].split() == [str(i) for i in result["path"]]
    assert len(last[rm.PATH].poses) == len(result["carry"]["poses"])
    check_footprints_and_doors(frames, result, "swept")  # the door changes at the events' rounds
    scans = {t for m in frames.values() for t in m if t.endswith("/scan")}
    assert scans == {f"/robot_{r['id']}/scan" for r in result["robots"]}


def _object_markers(frames: dict[int, dict[str, Any]], start_ns: int) -> list[tuple[int, Any]]:
    """(round, the carried object's CUBE) of every frame that has one."""
    out = []
    for t, msgs in frames.items():
        if rm.OBJECT in msgs:
            [cube] = msgs[rm.OBJECT].markers
            out.append((round((t - start_ns) / (ROUND_S * 1e9)), cube))
    return out


@pytest.fixture(scope="module")
def carried_run(tmp_path_factory):
    """fig8_doors without its events, carried in memory at 0.05 m a round, recorded with --mcap."""
    tmp = tmp_path_factory.mktemp("carried")
    doc = load_scenario("fig8_doors").to_json() | {"events": [], "transport": {"speed": 0.05}}
    path = tmp / "fig8.json"
    path.write_text(json.dumps(doc))
    out, mcap = tmp / "out", tmp / "carried.mcap"
    argv = ["run", str(path), "--transport", "memory", "--carry", "--model", "paper", "--out", str(out)]
    assert cli_main([*argv, "--mcap", str(mcap), "--round-time", str(ROUND_S)]) == 0
    return json.loads((out / "result.json").read_text()), mcap, out, doc


def test_a_carried_run_records_the_object_where_the_result_has_it_every_round(carried_run):
    result, mcap, _out, _doc = carried_run
    frames = by_time(read_rosbags(mcap))
    start_ns = min(frames) - int(summary_of(frames[min(frames)][rm.ROBOTS])["round"]) * int(ROUND_S * 1e9)
    cubes = _object_markers(frames, start_ns)
    carried = result["carried"]
    poses = {p[0]: p[1:] for p in carried["poses"]}
    assert [r for r, _ in cubes][: len(poses)] == sorted(poses)  # one frame a round from the start
    obj = load_scenario("fig8_doors").obj
    for r, cube in cubes:
        x, y, theta = poses[min(r, max(poses))]
        assert (cube.pose.position.x, cube.pose.position.y) == pytest.approx((x, y), abs=1e-3)
        assert yaw(cube.pose.orientation) == pytest.approx(theta, abs=1e-3)
        assert (cube.scale.x, cube.scale.y) == pytest.approx((obj.length, obj.width))
    assert cubes[-1][1].text.startswith("arrived") and cubes[0][1].text == "moving"
    last = frames[max(frames)]
    [object_tf] = [tf for tf in last[rm.TF].transforms if tf.child_frame_id == rm.OBJECT_FRAME]
    assert object_tf.transform.translation.x == pytest.approx(carried["poses"][-1][1], abs=1e-3)


def test_export_of_a_carried_runs_folder_moves_the_object_every_round(carried_run, tmp_path):
    """A Zenoh run's recording comes from its folder (deploy/ros/frames.py folder_frames): the
    timeline's few records a second, and a frame more for every round the object moved."""
    result, _mcap, out, doc = carried_run
    truth = {"v": 1, "scenario": doc, "ops": [], "epoch": 0, "started": False}
    items = [
        {"format": "swarmpath-timeline", "v": 1, "truth": truth},
        {"t": 0.0, "round": 3, "rows": [], "status": {}},
    ]
    (out / "timeline.msgpack").write_bytes(b"".join(msgpack.packb(i) for i in items))
    mcap = tmp_path / "export.mcap"
    assert cli_main(["export", str(out), "--mcap", str(mcap)]) == 0
    frames = by_time(read_mcap_ros2(mcap))
    rounds = [int(summary_of(m[rm.ROBOTS])["round"]) for m in frames.values()]
    carried = result["carried"]
    assert set(rounds) >= {p[0] for p in carried["poses"]} and rounds == sorted(rounds)
    start_ns = min(frames) - rounds[0] * int(ROUND_S * 1e9)
    cubes = dict(_object_markers(frames, start_ns))
    assert min(cubes) == carried["start_round"]
    for r, x, y, _theta in carried["poses"]:
        assert (cubes[r].pose.position.x, cubes[r].pose.position.y) == pytest.approx((x, y), abs=1e-3)
