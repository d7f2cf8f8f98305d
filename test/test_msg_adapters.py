"""msg_adapters without a node: problem -> request -> problem, result -> messages -> arrays, and
the one table of error codes."""
import math

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message

import msg_adapters as ma
from aghf_interfaces.action import PlanMotion as PlanMotionAction
from aghf_interfaces.srv import PlanMotion
from aghf_planner import (
    EXAMPLES,
    LimitExceededError,
    PlanResult,
    PlanStatus,
    ProblemError,
    Snapshot,
    SystemDefinitionError,
    UnknownSystemError,
    UnsafeExpressionError,
    load_problem,
    plan,
)
from aghf_planner.problem import Limits

REQUEST_TYPES = [PlanMotion.Request, PlanMotionAction.Goal]
ANSWER_TYPES = [PlanMotion.Response, PlanMotionAction.Result]

CUSTOM_SYSTEM = {
    'name': 'boat',
    'states': ['px', 'py', 'psi'],
    'controls': ['r'],
    'parameters': {'speed': 0.5},
    'drift': ['speed*cos(psi)', 'speed*sin(psi)', 0],
    'inputs': [[0], [0], [1]],
    'pose': {'x': 'px', 'y': 'py', 'yaw': 'psi'},
}
MAPPINGS = {
    'parallel_parking': EXAMPLES['parallel_parking'],
    'double_integrator_free_velocity': EXAMPLES['double_integrator_free_velocity'],
    'custom system, free start, scales': {
        'system': CUSTOM_SYSTEM,
        'start': [0.0, 0.0, 0.25],
        'goal': [1.0, 0.5, 0.0],
        'start_free': [False, False, True],
        'goal_free': [False, False, False],
        'free_terminal_time': True,
        'terminal_time': 3.0,
        'initial_scale': [0.5, 2.0],
        'solver': {'penalty': 50.0, 'grid_points': 40, 's_max': 2.5},
    },
    'built-in with a parameter': {
        'system': {'name': 'kinematic_car', 'parameters': {'wheelbase': 2.0}},
        'start': [0.0, 0.0, 0.0, 0.0],
        'goal': [2.0, 0.5, 0.0, 0.0],
        'terminal_time': 4.0,
        'solver': {'grid_points': 60, 'rtol': 1e-2},  # rtol at its default travels as nothing
    },
}


# --- problem -> request -> problem ---------------------------------------------------------------
@pytest.mark.parametrize('request_type', REQUEST_TYPES)
@pytest.mark.parametrize('name', MAPPINGS)
def test_problem_request_problem_round_trip(name, request_type):
    mapping = MAPPINGS[name]
    problem = load_problem(mapping)
    request = ma.request_from_mapping(mapping, request_type, timeout=2.5, frame_id='odom',
                                      record=True)
    # Over the wire and back, too.
    request = deserialize_message(serialize_message(request), request_type)
    job = ma.job_from_request(request)
    again = job.problem
    assert again.system == problem.system
    assert {**again.describe(), 'name': ''} == {**problem.describe(), 'name': ''}
    assert (job.timeout, job.frame_id, job.record) == (2.5, 'odom', True)


def test_a_request_of_a_built_in_names_it_and_a_definition_wins_over_system():
    request = ma.request_from_mapping(EXAMPLES['parallel_parking'], PlanMotion.Request)
    assert (request.system, request.system_definition) == ('unicycle', '')
    request = ma.request_from_mapping(MAPPINGS['custom system, free start, scales'],
                                      PlanMotion.Request)
    assert request.system == 'boat'
    assert yaml.safe_load(request.system_definition) == CUSTOM_SYSTEM
    request.system = 'warp_drive'  # ignored: the definition wins
    assert ma.job_from_request(request).problem.system.states == ('px', 'py', 'psi')


def test_zeros_and_empties_mean_node_defaults():
    request = PlanMotion.Request(system='unicycle', start=[0.0, 0.0, 0.0], goal=[0.0, 1.0, 0.0],
                                 terminal_time=2.0)
    defaults = ma.RequestDefaults(penalty=5.0, grid_points=7, s_max=3.0, timeout=9.0,
                                  frame_id='odom')
    job = ma.job_from_request(request, defaults)
    solver = job.problem.solver
    assert (solver.penalty, solver.grid_points, solver.s_max) == (5.0, 7, 3.0)
    assert (job.timeout, job.frame_id, job.record) == (9.0, 'odom', False)
    assert job.problem.start_free == job.problem.goal_free == (False, False, False)
    assert job.problem.initial_scale == (1.0, 1.0)
    # Values that are given win over the defaults.
    request.penalty, request.grid_points, request.s_max, request.timeout = 8.0, 9, 0.5, 1.5
    request.frame_id = 'map'
    job = ma.job_from_request(request, defaults)
    solver = job.problem.solver
    assert (solver.penalty, solver.grid_points, solver.s_max) == (8.0, 9, 0.5)
    assert (job.timeout, job.frame_id) == (1.5, 'map')


def test_the_node_limits_apply():
    request = ma.request_from_mapping(EXAMPLES['parallel_parking'], PlanMotion.Request)
    request.grid_points = 101
    with pytest.raises(LimitExceededError, match='solver.grid_points'):
        ma.job_from_request(request, limits=Limits(max_grid_points=100))
    with pytest.raises(LimitExceededError, match='system.states'):
        ma.job_from_request(request, limits=Limits(max_dimension=2))


@pytest.mark.parametrize('field, value, match', [
    ('timeout', -1.0, 'timeout'),
    ('timeout', math.nan, 'timeout'),
    ('s_max', -1.0, 'solver.s_max'),
    ('system_definition', '[1, 2]', 'system_definition'),
    ('system_definition', 'a: [', 'system_definition'),
])
def test_bad_request_fields_are_named(field, value, match):
    request = ma.request_from_mapping(EXAMPLES['parallel_parking'], PlanMotion.Request)
    setattr(request, field, value)
    with pytest.raises(ProblemError, match=match):
        ma.job_from_request(request)


@pytest.mark.parametrize('change, match', [
    ({'solver': {'rtol': 1e-3}}, 'solver.rtol'),
    ({'initial_curve': {'times': [0, 1], 'states': [[0, 0, 0], [0, 1, 0]]}}, 'initial_curve'),
    ({'start': [0.0, 0.0]}, 'start'),
])
def test_what_a_request_cannot_carry_is_refused_not_dropped(change, match):
    mapping = {**EXAMPLES['parallel_parking'], **change}
    with pytest.raises(ProblemError, match=match):
        ma.request_from_mapping(mapping, PlanMotion.Request)


# --- result -> messages -> arrays ----------------------------------------------------------------
@pytest.fixture(scope='module')
def parking():
    problem = load_problem(EXAMPLES['parallel_parking'])
    result = plan(problem)
    assert result.status == PlanStatus.CONVERGED, result.message
    return problem, result


@pytest.mark.parametrize('answer_type', ANSWER_TYPES)
def test_result_messages_arrays_round_trip(parking, answer_type):
    problem, result = parking
    stamp = Time(sec=5, nanosec=999_999_999)  # the stamps carry into the seconds
    answer = ma.fill_answer(answer_type(), result, pose_map=problem.system.pose_map(),
                            frame_id='odom', stamp=stamp, recording='/tmp/r.mcap')
    answer = deserialize_message(serialize_message(answer), answer_type)
    assert answer.error_code == ma.ErrorCode.NONE and answer.error_msg == ''
    assert (answer.terminal_time, answer.energy, answer.endpoint_error) == (
        result.terminal_time, result.energy, result.endpoint_error)
    assert answer.planning_time == result.solve_seconds and answer.recording == '/tmp/r.mcap'

    t, u, x = ma.arrays_from_trajectory(answer.controls)
    np.testing.assert_allclose(t, result.time, atol=1e-9, rtol=0)
    np.testing.assert_array_equal(u, result.controls)
    np.testing.assert_array_equal(x, result.states)
    assert tuple(answer.controls.state_names) == result.state_names
    assert tuple(answer.controls.control_names) == result.control_names
    assert answer.controls.header == answer.path.header
    assert answer.path.header.frame_id == 'odom' and answer.path.header.stamp == stamp

    path_time, positions, yaw = ma.arrays_from_path(answer.path)
    np.testing.assert_allclose(path_time, result.time, atol=1e-9, rtol=0)
    np.testing.assert_array_equal(positions[:, :2], result.states[:, :2])
    assert np.all(positions[:, 2] == 0)
    np.testing.assert_allclose(np.unwrap(yaw), result.states[:, 2], atol=1e-12)
    assert all(p.header.frame_id == 'odom' for p in answer.path.poses)


def _recheck(msg) -> None:
    """Every field of ``msg`` (and of the messages in it) set again through its setter with the
    generated type checks on: they assert on a value of the wrong type or range."""
    msg._check_fields = True
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        for inner in value if isinstance(value, list) else [value]:
            if hasattr(inner, 'get_fields_and_field_types'):
                _recheck(inner)
        setattr(msg, name, value)


@pytest.mark.parametrize('answer_type', ANSWER_TYPES)
def test_the_slot_builders_match_the_constructors(parking, answer_type, monkeypatch):
    """The answer's poses and points, written slot by slot, are the messages the constructors
    build, with values of the types the setters check; on this install that path runs."""
    from msg_adapters import result as adapters

    problem, result = parking
    assert adapters._POSES is adapters._poses_direct  # the generated layout was recognised

    def answer():
        return ma.fill_answer(answer_type(), result, pose_map=problem.system.pose_map(),
                              frame_id='map', stamp=Time(sec=7, nanosec=3))

    direct = answer()
    monkeypatch.setattr(adapters, '_POSES', adapters._poses_public)
    monkeypatch.setattr(adapters, '_POINTS', adapters._points_public)
    public = answer()
    assert direct == public and len(direct.path.poses) == len(result.time)
    _recheck(direct)
    assert deserialize_message(serialize_message(direct), answer_type) == public


def test_the_pose_map_picks_the_states():
    result = PlanResult(
        success=True, status=PlanStatus.CONVERGED, message='',
        terminal_time=0.5, energy=1.0, endpoint_error=0.0,
        time=np.array([0.0, 0.5]), states=np.array([[1.0, 2.0, 3.0, math.pi / 2]] * 2),
        controls=np.zeros((2, 1)), state_names=('a', 'b', 'c', 'psi'), control_names=('u',),
    )
    path = ma.path_from_result(result, {'x': 'b', 'z': 'c', 'yaw': 'psi'}, 'map', Time(sec=1))
    pose = path.poses[1].pose
    assert (pose.position.x, pose.position.y, pose.position.z) == (2.0, 0.0, 3.0)
    assert (pose.orientation.z, pose.orientation.w) == pytest.approx(
        (math.sqrt(0.5), math.sqrt(0.5)))
    assert path.poses[1].header.stamp == Time(sec=1, nanosec=500_000_000)
    bare = ma.path_from_result(result, {}, 'map', Time())
    assert bare.poses[0].pose.orientation.w == 1.0 and bare.poses[0].pose.position.x == 0.0


@pytest.mark.parametrize('answer_type', ANSWER_TYPES)
def test_failed_and_early_stopped_results(answer_type):
    failed = PlanResult(success=False, status=PlanStatus.DIVERGED, message='the flow diverged')
    answer = ma.fill_answer(answer_type(), failed, pose_map={}, frame_id='map', stamp=Time(),
                            warnings=['not recorded: no folder'])
    assert answer.error_code == ma.ErrorCode.SOLVER_FAILED
    assert answer.error_msg == 'the flow diverged; not recorded: no folder'
    assert len(answer.path.poses) == 0 and math.isnan(answer.terminal_time)
    assert len(ma.path_from_result(failed, {}, 'map', Time()).poses) == 0
    assert len(ma.trajectory_from_result(failed, 'map', Time()).points) == 0
    stopped = PlanResult(success=True, status=PlanStatus.MAX_S_REACHED, message='reached s_max')
    answer = ma.fill_answer(answer_type(), stopped, pose_map={}, frame_id='map', stamp=Time())
    assert (answer.error_code, answer.error_msg) == (ma.ErrorCode.NONE, 'reached s_max')


@pytest.mark.parametrize('answer_type', ANSWER_TYPES)
def test_fill_error(answer_type):
    answer = ma.fill_error(answer_type(), UnknownSystemError("system: unknown system 'x'"),
                           planning_time=0.25)
    assert answer.error_code == ma.ErrorCode.UNKNOWN_SYSTEM
    assert answer.error_msg == "system: unknown system 'x'" and answer.planning_time == 0.25
    assert math.isnan(answer.energy) and answer.recording == ''
    answer = ma.fill_error(answer_type(), ma.ErrorCode.BUSY, 'busy')
    assert (answer.error_code, answer.error_msg) == (ma.ErrorCode.BUSY, 'busy')


def test_feedback_from_a_snapshot():
    snapshot = Snapshot(s=0.5, action=3.0, time=np.zeros(2), states=np.zeros((2, 3)),
                        terminal_time=1.0)
    feedback = ma.feedback_from_snapshot(snapshot, 1.25, PlanMotionAction.Feedback)
    assert (feedback.s, feedback.action_value, feedback.elapsed) == (0.5, 3.0, 1.25)


# --- the error-code table ------------------------------------------------------------------------
def test_error_codes_are_the_interface_constants():
    for code in ma.ErrorCode:
        assert getattr(PlanMotion.Response, code.name) == code
        assert getattr(PlanMotionAction.Result, code.name) == code
    assert ma.error_name(7) == 'BUSY' and ma.error_name(99) == 'UNKNOWN(99)'


@pytest.mark.parametrize('error, code', [
    (UnknownSystemError('system'), 'UNKNOWN_SYSTEM'),
    (SystemDefinitionError('system.drift'), 'INVALID_SYSTEM'),
    (UnsafeExpressionError('system.drift[0]'), 'INVALID_SYSTEM'),
    (LimitExceededError('solver.grid_points'), 'INVALID_REQUEST'),
    (ProblemError('start'), 'INVALID_REQUEST'),
    (RuntimeError('bug'), 'SOLVER_FAILED'),
])
def test_exceptions_map_to_codes(error, code):
    assert ma.error_code_for(error) == ma.ErrorCode[code]


STATUS_CODES = {
    'CONVERGED': 'NONE', 'MAX_S_REACHED': 'NONE', 'CANCELLED': 'CANCELLED',
    'TIMEOUT': 'TIMEOUT', 'INVALID_PROBLEM': 'INVALID_REQUEST',
    'INVALID_SYSTEM': 'INVALID_SYSTEM', 'DIVERGED': 'SOLVER_FAILED',
    'ENDPOINT_MISSED': 'NOT_CONVERGED', 'INTERNAL_ERROR': 'SOLVER_FAILED',
}


def test_every_plan_status_maps_to_its_code():
    assert set(STATUS_CODES) == {s.name for s in PlanStatus}
    for status in PlanStatus:
        assert ma.error_code_for(status) == ma.ErrorCode[STATUS_CODES[status.name]]
    assert ma.error_code_for(ma.ErrorCode.BUSY) == ma.ErrorCode.BUSY
    with pytest.raises(TypeError):
        ma.error_code_for('CONVERGED')
