"""MCAP recordings of the flow: a real recorded plan read back by rosbags and by mcap_ros2,
the ros2 profile's schemas and QoS metadata, the numpy Path encoder against rosbags', a
recording cut by SIGKILL, a failed write, and the CLI's files."""

import io
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from aghf_planner import EXAMPLES, Snapshot, load_problem, plan
from aghf_planner.poses import pose_arrays
from aghf_planner.recording import (
    FLUSH_PERIOD,
    LOG_STEP_NS,
    TOPICS,
    FlowRecorder,
    RecordingError,
    message_definition,
    recording_path,
    schemas,
)
from aghf_planner.recording.encode import encode_path, encode_paths
from aghf_planner.replay import read_recording

PLAN = [sys.executable, '-m', 'aghf_planner.cli']
QOS_KEYS = {'history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
            'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions'}


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """Parallel parking planned with a FlowRecorder; the file, the result, the snapshots."""
    problem = load_problem('parallel_parking')
    path = tmp_path_factory.mktemp('rec') / 'parking.mcap'
    seen = []
    with FlowRecorder(path, problem, request_text='example: parallel_parking') as rec:
        def on_snapshot(snap):
            seen.append(snap)
            rec.on_snapshot(snap)

        result = plan(problem, on_snapshot=on_snapshot)
        rec.finish(result)
    assert result.success, result.message
    return path, result, seen


def rosbags_snapshots(path):
    """(s, action, states, stage, penalty, endpoint error) of /aghf/snapshot via rosbags, its
    types registered from the schema text embedded in the file."""
    out = []
    with AnyReader([path]) as reader:
        typestore = get_typestore(Stores.EMPTY)
        for conn in reader.connections:
            typestore.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        conns = [c for c in reader.connections if c.topic == '/aghf/snapshot']
        for conn, _t, raw in reader.messages(connections=conns):
            msg = typestore.deserialize_cdr(raw, conn.msgtype)
            n = len(msg.state_names)
            out.append((msg.s, msg.action_value, np.asarray(msg.states).reshape(-1, n),
                        msg.stage, msg.penalty, msg.endpoint_error))
    return out


def mcap_ros2_snapshots(path):
    out = []
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, _c, _m, msg in reader.iter_decoded_messages(topics=['/aghf/snapshot']):
            n = len(msg.state_names)
            out.append((msg.s, msg.action_value, np.asarray(msg.states).reshape(-1, n),
                        msg.stage, msg.penalty, msg.endpoint_error))
    return out


def test_two_readers_give_the_recorded_snapshots(recorded):
    path, result, seen = recorded
    a, b = rosbags_snapshots(path), mcap_ros2_snapshots(path)
    assert len(a) == len(b) == len(seen) >= 10
    for (sa, aa, xa, *ra), (sb, ab, xb, *rb), snap in zip(a, b, seen, strict=True):
        assert sa == sb == snap.s
        assert aa == ab == snap.action
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(ra, [snap.stage, snap.penalty, snap.endpoint_error])
        np.testing.assert_array_equal(xa, xb)
        np.testing.assert_array_equal(xa, snap.states)


def test_the_flow_in_the_file(recorded):
    path, result, _ = recorded
    snaps = mcap_ros2_snapshots(path)
    s = np.array([x[0] for x in snaps])
    action = np.array([x[1] for x in snaps])
    stage = np.array([x[3] for x in snaps])
    assert np.all(np.diff(s) >= 0)
    flow = stage == 0  # the heat flow: its action decreases with s
    assert np.all(np.diff(action[flow]) <= 1e-9 * action[flow][:-1])
    assert action[flow][-1] < 0.05 * action[0]
    # Then the tightening stages of result.stats, numbered, at the flow's last s, each with
    # its penalty and the integrated path's endpoint error after it.
    stages = result.stats['stages'][1:]
    assert list(stage[~flow]) == list(range(1, len(stages) + 1)) and len(stages) >= 1
    assert np.all(s[~flow] == s[flow][-1])
    for snap, recorded_stage in zip([x for x in snaps if x[3]], stages, strict=True):
        assert snap[4] == recorded_stage['penalty']
        assert snap[5] == recorded_stage['endpoint_error']
    assert snaps[-1][5] <= result.settings['tolerance']
    # The first snapshot is the initial curve: the straight line from start to goal.
    s0, _, x0 = snaps[0][:3]
    assert s0 == 0.0
    np.testing.assert_allclose(x0[:, 1], np.linspace(0, 1, 100), atol=1e-12)
    np.testing.assert_allclose(x0[:, [0, 2]], 0.0, atol=1e-12)
    # The last is the returned plan's curve.
    np.testing.assert_allclose(snaps[-1][2], result.curve[:, :3], rtol=1e-12, atol=1e-12)


def test_curve_paths_and_plan_messages(recorded):
    path, result, seen = recorded
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs = {}
        for _s, ch, m, msg in reader.iter_decoded_messages():
            msgs.setdefault(ch.topic, []).append((m.log_time, msg))
    curves = msgs['/aghf/curve']
    assert len(curves) == len(seen)
    last = curves[-1][1]
    xy = np.array([[p.pose.position.x, p.pose.position.y] for p in last.poses])
    np.testing.assert_allclose(xy, seen[-1].states[:, :2])
    yaw = np.array([2 * np.arctan2(p.pose.orientation.z, p.pose.orientation.w)
                    for p in last.poses])
    np.testing.assert_allclose(yaw, seen[-1].states[:, 2], atol=1e-12)
    assert last.header.frame_id == 'map'
    # Log times: snapshot k at t0 + k * 0.1 s, the plan one step after the last snapshot.
    t0 = msgs['/aghf/problem'][0][0]
    assert [t for t, _ in curves] == [t0 + k * LOG_STEP_NS for k in range(len(curves))]
    for topic in ('/aghf/plan/path', '/aghf/plan/controls', '/aghf/plan/summary'):
        assert [t for t, _ in msgs[topic]] == [t0 + len(curves) * LOG_STEP_NS]
    controls = msgs['/aghf/plan/controls'][0][1]
    assert list(controls.control_names) == ['u'] and controls.terminal_time == result.terminal_time
    u = np.array([p.controls[0] for p in controls.points])
    np.testing.assert_array_equal(u, result.controls[:, 0])
    summary = yaml.safe_load(msgs['/aghf/plan/summary'][0][1].data)
    assert summary['success'] is True and summary['status'] == 0
    assert summary['terminal_time'] == result.terminal_time and summary['energy'] == result.energy
    assert set(summary) >= {'message', 'endpoint_error', 'solve_seconds'}
    # One spelling: the recorded summary is PlanResult.summary, the head of plan.json's to_dict.
    assert summary == result.summary() and result.to_dict().items() >= summary.items()
    problem = yaml.safe_load(msgs['/aghf/problem'][0][1].data)
    assert problem['problem']['system'] == 'unicycle'
    assert problem['request'] == 'example: parallel_parking'


def test_ros2_profile_schemas_and_qos(recorded):
    path = recorded[0]
    with open(path, 'rb') as f:
        reader = make_reader(f)
        header, summary = reader.get_header(), reader.get_summary()
    assert header.profile == 'ros2'
    topics = {ch.topic: ch for ch in summary.channels.values()}
    assert set(topics) == set(TOPICS)
    for topic, ch in topics.items():
        msgtype, durability, _depth = TOPICS[topic]
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == 'cdr'
        assert schema.encoding == 'ros2msg' and schema.name == msgtype
        assert schema.data.decode() == message_definition(msgtype)
        profiles = yaml.safe_load(ch.metadata['offered_qos_profiles'])
        assert isinstance(profiles, list) and len(profiles) == 1
        qos = profiles[0]
        assert set(qos) == QOS_KEYS
        assert qos['reliability'] == 'reliable' and qos['durability'] == durability
        assert qos['history'] == 'keep_last' and qos['depth'] >= 1
        for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
            assert set(qos[key]) == {'sec', 'nsec'}
    assert topics['/aghf/problem'].metadata['offered_qos_profiles'].count('transient_local')
    snapshot_schema = summary.schemas[topics['/aghf/snapshot'].schema_id].data.decode()
    # The embedded schema declares the fields of our .msg file, then its dependencies.
    name = 'aghf_interfaces/msg/FlowSnapshot'
    source = (schemas.SOURCE_MSG_DIR / 'FlowSnapshot.msg').read_text()
    assert (get_types_from_msg(snapshot_schema, name)[name]
            == get_types_from_msg(source, name)[name])
    assert '\n' + '=' * 80 + '\nMSG: std_msgs/Header\n' in snapshot_schema
    assert '\nMSG: builtin_interfaces/Time\n' in snapshot_schema
    # rosbags parses the same metadata into full profiles (it refuses partial ones).
    with AnyReader([path]) as reader:
        for conn in reader.connections:
            (qos,) = conn.ext.offered_qos_profiles
            assert qos.reliability.name == 'RELIABLE'
            assert qos.durability.name == TOPICS[conn.topic][1].upper()
            assert qos.liveliness.name == 'AUTOMATIC'


def rosbags_path(typestore, stamp_ns, frame_id, offsets, poses):
    """The reference: a nav_msgs/msg/Path built field by field as rosbags' message classes."""
    t = typestore.types
    header = t['std_msgs/msg/Header']
    time_ = t['builtin_interfaces/msg/Time']

    def stamped(ns):
        return header(stamp=time_(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame_id)

    return t['nav_msgs/msg/Path'](header=stamped(stamp_ns), poses=[
        t['geometry_msgs/msg/PoseStamped'](
            header=stamped(stamp_ns + int(dt)),
            pose=t['geometry_msgs/msg/Pose'](
                position=t['geometry_msgs/msg/Point'](x=p[0], y=p[1], z=p[2]),
                orientation=t['geometry_msgs/msg/Quaternion'](x=p[3], y=p[4], z=p[5], w=p[6])))
        for dt, p in zip(offsets, poses, strict=True)])


@pytest.mark.parametrize('frame', ['map', 'base_link', '', 'odom_7', 'ab'])
@pytest.mark.parametrize('points', [0, 1, 2, 3, 100])
def test_numpy_path_encoder_gives_rosbags_bytes(recorded, frame, points):
    """encode_path writes exactly what rosbags' serializer writes (every frame_id length mod 8,
    empty, one and many poses, negative and non-integral stamps)."""
    snap = recorded[2][len(recorded[2]) // 2]
    index = {'x': 0, 'y': 1, 'yaw': 2}
    times = np.linspace(-0.5, 1.25, 100)[:points] if points else np.zeros(0)
    offsets, poses = pose_arrays(times, snap.states[:points], index)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    stamp = 1_765_000_000 * 10**9 + 123_456_789
    def reference(stamp_ns, offsets, poses):
        msg = rosbags_path(typestore, stamp_ns, frame, offsets, poses)
        return bytes(typestore.serialize_cdr(msg, 'nav_msgs/msg/Path'))

    assert encode_path(stamp, frame, offsets, poses) == reference(stamp, offsets, poses)
    # A batch (what the writer thread encodes) gives each path's own bytes.
    batch = encode_paths([stamp, stamp + 7], frame, np.stack([offsets, offsets + 3]),
                         np.stack([poses, poses[::-1]]))
    assert batch == [reference(stamp, offsets, poses),
                     reference(stamp + 7, offsets + 3, poses[::-1])]


def test_own_types_from_the_source_tree_match_the_installed(monkeypatch, tmp_path):
    """Without an installed aghf_interfaces, the source tree's .msg files give the same schemas
    (what the node's installed message classes were generated from)."""
    installed = schemas.msg_dir()
    assert installed != schemas.SOURCE_MSG_DIR  # scripts/setup.sh installs aghf_interfaces
    monkeypatch.setenv('AMENT_PREFIX_PATH', '')
    monkeypatch.setattr(sys, 'prefix', str(tmp_path))
    assert schemas.msg_dir() == schemas.SOURCE_MSG_DIR
    for msgtype in ('aghf_interfaces/msg/FlowSnapshot', 'aghf_interfaces/msg/ControlTrajectory'):
        assert (schemas.typestore(schemas.SOURCE_MSG_DIR).generate_msgdef(msgtype, ros_version=2)
                == schemas.typestore(installed).generate_msgdef(msgtype, ros_version=2))


def test_recording_path_and_open_errors(tmp_path):
    path = recording_path(tmp_path, 'unicycle')
    assert path.parent == tmp_path
    assert re.fullmatch(r'\d{8}T\d{6}Z_unicycle_[0-9a-f]{8}\.mcap', path.name)
    assert recording_path(tmp_path, 'my robot/../x').name.split('_')[1] == 'my-robot-x'
    assert recording_path(tmp_path, 'unicycle') != path
    problem = load_problem('parallel_parking')
    with pytest.raises(OSError):
        FlowRecorder(tmp_path / 'missing' / 'x.mcap', problem)
    assert not (tmp_path / 'missing').exists()


def test_close_in_every_path(tmp_path):
    problem = load_problem('parallel_parking')
    path = tmp_path / 'aborted.mcap'
    snaps = []
    plan(problem, on_snapshot=snaps.append)
    with pytest.raises(RuntimeError), FlowRecorder(path, problem) as rec:
        for snap in snaps[:3]:
            rec.on_snapshot(snap)
        raise RuntimeError('the caller failed mid-plan')
    rec.close()  # idempotent
    rec.on_snapshot(snaps[3])  # ignored after close
    got = read_recording(path)
    assert not got.truncated and len(got.snapshots) == 3 and got.summary is None


def test_a_queued_snapshot_reaches_the_file_while_the_flow_pauses(tmp_path):
    """Snapshots in a burst are queued, then written by the writer thread: readable before
    close."""
    problem = load_problem('parallel_parking')
    snaps = []
    plan(problem, on_snapshot=snaps.append)
    path = tmp_path / 'paused.mcap'
    with FlowRecorder(path, problem) as rec:
        for snap in snaps[:4]:
            rec.on_snapshot(snap)
        time.sleep(FLUSH_PERIOD * 6)  # the flow pauses; the file is still open
        got = read_recording(path)
        assert got.truncated and len(got.snapshots) == 4


def test_a_failed_write_is_raised_once_and_the_file_still_ends(tmp_path):
    """A snapshot that cannot be encoded: the next call raises a RecordingError (an OSError),
    later calls do not, and the file ends with the snapshots before it."""
    problem = load_problem('parallel_parking')
    snaps = []
    plan(problem, on_snapshot=snaps.append)
    bad = Snapshot(1.0, 2.0, np.zeros(3), np.array([['a', 'b', 'c']] * 3), 1.0)
    path = tmp_path / 'failed.mcap'
    rec = FlowRecorder(path, problem)
    for snap in snaps[:2]:
        rec.on_snapshot(snap)
    rec.on_snapshot(bad)
    with pytest.raises(RecordingError, match='recording failed'):
        rec.close()
    rec.close()
    rec.on_snapshot(snaps[2])
    got = read_recording(path)
    assert not got.truncated and len(got.snapshots) == 2


def test_sigkill_mid_plan_leaves_a_readable_file(tmp_path):
    problem = dict(EXAMPLES['parallel_parking'])
    # About 9 s of planning (penalty 1e5 flows to s ~ 0.7 on 2000 points): killed after ~1 s.
    problem['solver'] = {**problem['solver'], 'grid_points': 2000, 's_max': 100.0,
                         'penalty': 1e5}
    problem_file = tmp_path / 'big.yaml'
    problem_file.write_text(yaml.safe_dump(problem))
    path = tmp_path / 'killed.mcap'
    proc = subprocess.Popen([*PLAN, str(problem_file), '--mcap', str(path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        # One snapshot of 2000 points is ~210 KB (Path + FlowSnapshot): wait for three.
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if path.exists() and path.stat().st_size > 650_000:
                break
            time.sleep(0.05)
        assert proc.poll() is None, 'the plan ended before it could be killed'
        assert path.stat().st_size > 650_000, 'no snapshots were written in 60 s'
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    data = path.read_bytes()
    # mcap's own streaming reader reads the records up to the cut, then reports the end.
    records = []
    with pytest.raises(Exception):  # noqa: B017 - EndOfFile, or a cut record
        for record in StreamReader(io.BytesIO(data)).records:
            records.append(record)
    assert sum(type(r).__name__ == 'Message' for r in records) >= 3
    # The tolerant reader gives the snapshots so far, and says the file was truncated.
    got = read_recording(path)
    assert got.truncated and got.summary is None
    assert len(got.snapshots) >= 1
    assert got.snapshots[0].states.shape == (2000, 3) and got.snapshots[0].s == 0.0
    assert got.problem['problem']['solver']['grid_points'] == 2000


def test_cli_recording_has_the_same_format(recorded, tmp_path):
    """aghf-plan --mcap (and so the node, which uses FlowRecorder too) writes the same channels
    and schemas as FlowRecorder used directly."""
    path = tmp_path / 'cli.mcap'
    r = subprocess.run([*PLAN, '--example', 'parallel_parking', '--mcap', str(path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr

    def layout(p):
        with open(p, 'rb') as f:
            reader = make_reader(f)
            header, summary = reader.get_header(), reader.get_summary()
        channels = {(ch.topic, ch.message_encoding, tuple(sorted(ch.metadata.items())),
                     summary.schemas[ch.schema_id].name, summary.schemas[ch.schema_id].encoding,
                     summary.schemas[ch.schema_id].data) for ch in summary.channels.values()}
        counts = {summary.channels[k].topic: v
                  for k, v in summary.statistics.channel_message_counts.items()}
        return header.profile, channels, counts

    cli, direct = layout(path), layout(recorded[0])
    assert cli[:2] == direct[:2]
    assert cli[2] == direct[2]  # the same plan: the same number of messages on each topic
    assert Path(path).stat().st_size > 0.9 * recorded[0].stat().st_size
