"""Obstacles, occupancy maps and control bounds over the wire (issue 13): a real planner node on
loopback DDS, its map_topic fed by a transient-local publisher as a Nav2 map server's.

Each answer is checked independently: its controls integrated by scipy, the path's distance to
the grid's occupied cells measured exactly (test_obstacles' helpers).
"""
import math
from types import SimpleNamespace

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid
from planner_harness import PARAMS_FILE, planner_fixtures
from test_obstacles import (
    CORRIDOR_PROBLEM,
    INFLATION,
    RESOLUTION,
    corridor_grid,
    double_integrator,
    dynamic_unicycle,
    grid_distance,
    grid_obstacle,
    integrate,
)

import msg_adapters
from aghf_interfaces.action import PlanMotion as PlanMotionAction
from aghf_interfaces.srv import PlanMotion as PlanMotionService
from aghf_planner.node import LATCHED
from aghf_planner.ros_client import Plan, summary
from msg_adapters import ErrorCode, arrays_from_trajectory

MAP_TOPIC = '/aghf_test_map'


planner, client = planner_fixtures('obstacle', PARAMS_FILE, record=True, map_topic=MAP_TOPIC)


def planned(answer, start, dynamics):
    """The answer's controls integrated independently from ``start``."""
    t, u, _ = arrays_from_trajectory(answer.controls)
    return integrate(SimpleNamespace(time=t, controls=u), start, dynamics)


def check_corridor(answer, grid):
    assert answer.error_code == ErrorCode.NONE, answer.error_msg
    path = planned(answer, CORRIDOR_PROBLEM['start'], dynamic_unicycle)
    assert np.max(np.abs(path[-1] - CORRIDOR_PROBLEM['goal'])) <= 0.02
    assert np.min(grid_distance(path, grid)) >= INFLATION - RESOLUTION / 2
    assert 0 <= answer.clearance < math.inf and answer.min_distance >= INFLATION
    assert f'clearance = {answer.clearance:.3g}' in summary(Plan.from_answer(answer))


def test_corridor_on_an_occupancy_grid_sent_with_the_request(client):
    grid = corridor_grid()
    request = msg_adapters.request_from_mapping(
        {**CORRIDOR_PROBLEM, 'obstacles': [grid_obstacle(grid)]}, PlanMotionService.Request)
    assert request.map.info.width == 80 and request.map_inflation == INFLATION
    check_corridor(client.call(request, timeout=120), grid)


def test_corridor_on_the_map_topic_serves_a_request_without_a_map(client):
    grid = corridor_grid()
    msg = OccupancyGrid()
    msg.header.frame_id = 'map'
    msg.info.width, msg.info.height, msg.info.resolution = 80, 80, RESOLUTION
    msg.info.origin.orientation.w = 1.0
    msg.data = grid.ravel().tolist()
    publisher = client.node.create_publisher(OccupancyGrid, MAP_TOPIC, LATCHED)
    publisher.publish(msg)
    goal = msg_adapters.request_from_mapping(CORRIDOR_PROBLEM, PlanMotionAction.Goal)
    goal.map_inflation = INFLATION  # the map comes from the topic, the margin with the goal
    assert goal.map.info.width == 0
    # the transient-local map reaches the node once discovered; a plan without it cuts the
    # walls (clearance inf), so wait for an answer that has the map
    for _ in range(20):
        handle = client.send_goal(goal)
        assert handle.accepted
        answer = client.result(handle.get_result_async(), timeout=120).result
        if math.isfinite(answer.clearance):
            break
        client.spin_until(lambda: False, 0.5)
    check_corridor(answer, grid)
    client.node.destroy_publisher(publisher)


def test_control_bounds_over_the_service(client):
    problem = {'system': 'double_integrator', 'start': [0, 0], 'goal': [1, 0],
               'terminal_time': 2.2, 'control_bounds': [[-1.0, 1.0]]}
    request = msg_adapters.request_from_mapping(problem, PlanMotionService.Request)
    assert list(request.control_bounds) == [-1.0, 1.0]
    answer = client.call(request)
    assert answer.error_code == ErrorCode.NONE, answer.error_msg
    assert answer.bounds_hold and answer.clearance == math.inf
    _, u, _ = arrays_from_trajectory(answer.controls)
    assert np.max(np.abs(u)) <= 1.0
    path = planned(answer, [0, 0], double_integrator)
    assert np.max(np.abs(path[-1] - [1, 0])) <= 0.01


@pytest.mark.parametrize('change, field', [
    ({'control_bounds': [1.0, 2.0, 3.0]}, 'control_bounds'),
    ({'map_rotated': True}, 'map.info.origin.orientation'),
    ({'map_short': True}, 'map.data'),
    ({'radius': -1.0}, 'obstacles[0].radius'),
])
def test_bad_obstacle_fields_are_invalid_request_naming_the_field(client, change, field):
    request = msg_adapters.request_from_mapping(
        {'system': 'unicycle', 'start': [0, 0, 0], 'goal': [0, 1, 0], 'terminal_time': 2.0,
         'obstacles': [{'center': [2.0, 2.0], 'radius': 0.2}]}, PlanMotionService.Request)
    if 'control_bounds' in change:
        request.control_bounds = change['control_bounds']
    if 'radius' in change:
        request.obstacles[0].radius = change['radius']
    if 'map_rotated' in change or 'map_short' in change:
        request.map.info.width = request.map.info.height = 4
        request.map.info.resolution = 0.5
        request.map.data = [0] * (15 if 'map_short' in change else 16)
        request.map.info.origin.orientation.z = 0.3 if 'map_rotated' in change else 0.0
        request.map.info.origin.orientation.w = 1.0
    answer = client.call(request)
    assert answer.error_code == ErrorCode.INVALID_REQUEST
    assert answer.error_msg.startswith(field), answer.error_msg
    assert math.isnan(answer.clearance) and not answer.bounds_hold
