"""aghf_interfaces as built by scripts/setup.sh: the generated Python types, their wire format, and
a real service call between two processes over DDS on loopback."""
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message, serialize_message

from aghf_interfaces.action import PlanMotion as PlanMotionAction
from aghf_interfaces.msg import ControlTrajectory, ControlTrajectoryPoint, FlowSnapshot
from aghf_interfaces.srv import PlanMotion

HERE = Path(__file__).resolve().parent

REQUEST_FIELDS = {
    'system': 'string',
    'system_definition': 'string',
    'start': 'sequence<double>',
    'goal': 'sequence<double>',
    'start_free': 'sequence<boolean>',
    'goal_free': 'sequence<boolean>',
    'free_terminal_time': 'boolean',
    'terminal_time': 'double',
    'initial_scale': 'sequence<double>',
    'penalty': 'double',
    'grid_points': 'uint32',
    's_max': 'double',
    'tolerance': 'double',
    'timeout': 'double',
    'frame_id': 'string',
    'record': 'boolean',
    'obstacles': 'sequence<aghf_interfaces/Obstacle>',
    'map': 'nav_msgs/OccupancyGrid',
    'map_threshold': 'double',
    'map_inflation': 'double',
    'control_bounds': 'sequence<double>',
}
RESPONSE_FIELDS = {
    'error_code': 'uint16',
    'error_msg': 'string',
    'path': 'nav_msgs/Path',
    'controls': 'aghf_interfaces/ControlTrajectory',
    'terminal_time': 'double',
    'energy': 'double',
    'endpoint_error': 'double',
    'planning_time': 'double',
    'recording': 'string',
    'clearance': 'double',
    'min_distance': 'double',
    'bounds_hold': 'boolean',
}
ERROR_CODES = {
    'NONE': 0,
    'INVALID_REQUEST': 1,
    'UNKNOWN_SYSTEM': 2,
    'INVALID_SYSTEM': 3,
    'SOLVER_FAILED': 4,
    'TIMEOUT': 5,
    'CANCELLED': 6,
    'BUSY': 7,
    'NOT_CONVERGED': 8,
}


def test_message_fields():
    assert ControlTrajectoryPoint.get_fields_and_field_types() == {
        'time_from_start': 'builtin_interfaces/Duration',
        'controls': 'sequence<double>',
        'states': 'sequence<double>',
    }
    assert ControlTrajectory.get_fields_and_field_types() == {
        'header': 'std_msgs/Header',
        'control_names': 'sequence<string>',
        'state_names': 'sequence<string>',
        'terminal_time': 'double',
        'energy': 'double',
        'points': 'sequence<aghf_interfaces/ControlTrajectoryPoint>',
    }
    assert FlowSnapshot.get_fields_and_field_types() == {
        'header': 'std_msgs/Header',
        's': 'double',
        'action_value': 'double',
        'state_names': 'sequence<string>',
        'times': 'sequence<double>',
        'states': 'sequence<double>',
        'terminal_time': 'double',
        'stage': 'uint32',
        'penalty': 'double',
        'endpoint_error': 'double',
    }


def test_service_and_action_fields():
    assert PlanMotion.Request.get_fields_and_field_types() == REQUEST_FIELDS
    assert PlanMotion.Response.get_fields_and_field_types() == RESPONSE_FIELDS
    assert PlanMotionAction.Goal.get_fields_and_field_types() == REQUEST_FIELDS
    assert PlanMotionAction.Result.get_fields_and_field_types() == RESPONSE_FIELDS
    assert PlanMotionAction.Feedback.get_fields_and_field_types() == {
        's': 'double',
        'action_value': 'double',
        'elapsed': 'double',
        'stage': 'uint32',
        'penalty': 'double',
        'grid_points': 'uint32',
        'endpoint_error': 'double',
    }


@pytest.mark.parametrize('result_type', [PlanMotion.Response, PlanMotionAction.Result])
def test_error_code_constants(result_type):
    for name, value in ERROR_CODES.items():
        assert getattr(result_type, name) == value, name


def _request(request_type):
    return request_type(
        system='parallel_parking',
        system_definition='states: [x, y, theta]\n',
        start=[0.0, 1.5, -0.25],
        goal=[2.0, 1.5, 0.0],
        start_free=[False, False, True],
        goal_free=[False, True, False],
        free_terminal_time=True,
        terminal_time=3.5,
        initial_scale=[0.5, 2.0],
        penalty=1e4,
        grid_points=101,
        s_max=0.25,
        timeout=12.0,
        frame_id='map',
        record=True,
    )


@pytest.mark.parametrize('request_type', [PlanMotion.Request, PlanMotionAction.Goal])
def test_request_round_trips_through_serialization(request_type):
    request = _request(request_type)
    data = serialize_message(request)
    assert isinstance(data, bytes) and data
    assert deserialize_message(data, request_type) == request


def test_response_round_trips_through_serialization():
    response = PlanMotion.Response(
        error_code=PlanMotion.Response.NOT_CONVERGED,
        error_msg='stopped at s_max',
        terminal_time=3.25,
        energy=1.75,
        endpoint_error=1e-3,
        planning_time=0.5,
        recording='/tmp/flow.mcap',
    )
    response.path.header.frame_id = 'map'
    response.path.poses = [PoseStamped() for _ in range(3)]
    response.path.poses[2].pose.position.x = 2.0
    response.controls.control_names = ['v', 'omega']
    response.controls.state_names = ['x', 'y', 'theta']
    response.controls.points = [
        ControlTrajectoryPoint(
            time_from_start=Duration(sec=1, nanosec=500_000_000),
            controls=[0.25, -1.0],
            states=[0.5, 1.5, 0.125],
        )
    ]
    again = deserialize_message(serialize_message(response), PlanMotion.Response)
    assert again == response
    assert again.controls.points[0].time_from_start.nanosec == 500_000_000
    assert list(again.controls.points[0].states) == [0.5, 1.5, 0.125]


def test_flow_snapshot_round_trips_through_serialization():
    snapshot = FlowSnapshot(
        s=0.125,
        action_value=3.0,
        state_names=['x', 'y'],
        times=[0.0, 1.0, 2.0],
        states=[0.0, 0.0, 0.5, 0.25, 1.0, 1.0],
        terminal_time=2.0,
    )
    assert deserialize_message(serialize_message(snapshot), FlowSnapshot) == snapshot


def _stop(server):
    """Stop the server by closing its stdin; SIGTERM, then SIGKILL, if it does not exit."""
    server.stdin.close()
    for escalate in (lambda: None, server.terminate, server.kill):
        escalate()
        try:
            server.wait(timeout=10)
            return
        except subprocess.TimeoutExpired:
            pass


def test_service_call_between_processes_over_loopback(ros_env, tmp_path):
    service_name = f'/aghf_test_{os.getpid()}/plan_motion'
    server_log = tmp_path / 'server.log'
    with open(server_log, 'w') as log:
        server = subprocess.Popen(
            [sys.executable, str(HERE / 'busy_plan_motion_server.py'), service_name],
            env=ros_env,
            stdin=subprocess.PIPE,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    try:
        rclpy.init()
        try:
            node = rclpy.create_node('aghf_test_client')
            assert node.context.get_domain_id() == int(ros_env['ROS_DOMAIN_ID'])
            client = node.create_client(PlanMotion, service_name)
            deadline = time.monotonic() + 30
            while not client.wait_for_service(timeout_sec=0.5):
                assert server.poll() is None, f'server exited:\n{server_log.read_text()}'
                assert time.monotonic() < deadline, (
                    f'service not discovered in 30 s:\n{server_log.read_text()}'
                )
            # Discovery of the service is not yet the match of its response writer with this
            # client's reader (a loaded machine shows the gap): give the match a moment.
            time.sleep(1.0)
            future = client.call_async(_request(PlanMotion.Request))
            rclpy.spin_until_future_complete(node, future, timeout_sec=30)
            assert future.done(), f'no answer in 30 s:\n{server_log.read_text()}'
            response = future.result()
        finally:
            rclpy.shutdown()
    finally:
        _stop(server)
    assert response.error_code == PlanMotion.Response.BUSY
    assert response.error_msg == "busy, cannot plan for 'parallel_parking' now"
    assert response.recording == ''
    assert server.returncode == 0, server_log.read_text()
