"""The planner node's own cost, over real DDS on loopback; prints a Markdown table.

    source scripts/env.sh && python bench/bench_node.py [--repeats 30] [--json FILE]
        [--baseline CHECKOUT]

Starts ``python -m aghf_planner.node`` (this run's own ROS_DOMAIN_ID, discovery on loopback),
waits until it logs that its solver process is ready and :data:`SETTLE` s more (DDS discovery
matching the answer's direction too: a response to a client not yet matched waits for it, up to
~0.1 s, which is DDS's cost, not the node's), and measures with a client in this process, for
the parallel-parking service request (100 grid points):

- the **first request**'s round trip (call to answer, in the client);
- the **warm overhead** of each later request: its round trip minus the plan's own time
  (``planning_time``, the core's ``solve_seconds`` measured in the solver process), medians;
- the **floor** under that overhead: the round trip of the same request to a bare rclpy
  service (another process) that answers with the same answer, built before: what rclpy and DDS
  cost for this answer (converting 100 poses and points to C and back, and the transport),
  whatever the node does. Twice: answered at once, and answered after sleeping as long as the
  node's request just before planned (its round trip minus the sleep; these alternate with the
  node's requests), since the processes then wait idle as they do for a plan: on this VM an
  idle CPU is halted (cpuidle haltpoll, no polling) and wakes slower, with colder caches.
  And the same bare service answering with the path alone (no trajectory) and with an empty
  answer: what the answer's parts cost is the difference;
- the node's **own share**: each warm overhead minus the idle floor measured right after it;
- with ``--baseline CHECKOUT`` (another checkout of the project, e.g. ``git worktree add
  /tmp/old <commit>``), that checkout's node too, its requests alternating with this one's, and
  the paired difference of their overheads: what a change did, whatever the VM's speed;
- in this process, the parts of the overhead the node pays: the request turned into a problem,
  the answer built from the plan, and the answer serialised and deserialised (which rclpy does
  for the node and the client).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))
READY_WITHIN = 120.0
READY = 'solver process'  # the node's log line once its solver process can plan
ECHO = 'aghf_bench_echo'
SETTLE = 1.0


def _env() -> dict[str, str]:
    """os.environ with discovery on loopback and a DDS domain of this run's own."""
    env = {k: v for k, v in os.environ.items() if k not in ('ROS_STATIC_PEERS',
                                                            'ROS_LOCALHOST_ONLY')}
    return {**env, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
            'ROS_DOMAIN_ID': str(1 + os.getpid() % 100)}


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else float('nan')


def _wait_ready(node, timeout: float = READY_WITHIN) -> None:
    deadline = time.monotonic() + timeout
    while not any(READY in line and 'ready' in line for line in node.output().splitlines()):
        if not node.alive() or time.monotonic() > deadline:
            raise SystemExit(f'the node did not get ready:\n{node.output()}')
        time.sleep(0.05)


def _round_trip(client, timeout_field: float = 0.0) -> tuple[float, float]:
    """One parking request's round trip and its answer's planning_time (s)."""
    from planner_harness import parking_request

    request = parking_request()
    if timeout_field:
        request.timeout = timeout_field
    t0 = time.perf_counter()
    answer = client.call(request, timeout=60.0)
    trip = time.perf_counter() - t0
    assert answer.error_code == 0, answer.error_msg
    return trip, answer.planning_time


def _measure(clients: dict, repeats: int) -> tuple:
    """The first request's (round trip, plan), the floors' round trips, the warm (round trip,
    plan) of the node (and the baseline) and the idle floors, alternated as over_dds says."""
    first = _round_trip(clients['node'])
    for name in clients:
        if name != 'node':
            _round_trip(clients[name], timeout_field=first[1] * (name == 'echo_delayed'))
    floors: dict[str, list[float]] = {'echo': [], 'echo_path': [], 'echo_empty': []}
    for _ in range(repeats):
        for name, trips in floors.items():
            trips.append(_round_trip(clients[name])[0])
    nodes = [name for name in ('node', 'baseline') if name in clients]
    runs: dict[str, list[tuple[float, float]]] = {name: [] for name in nodes}
    idle = []
    for i in range(repeats):
        for name in nodes[::1 if i % 2 else -1]:
            runs[name].append(_round_trip(clients[name]))
        # the echo server sleeps what the request's timeout says (a bench-only rule)
        planned = runs['node'][-1][1]
        idle.append(_round_trip(clients['echo_delayed'], timeout_field=planned)[0] - planned)
    return first, floors, runs, idle


def over_dds(repeats: int, baseline: Path | None = None) -> dict:
    """First-request round trip and warm overheads of a fresh node, and the floors (seconds).

    The warm requests alternate with the idle floor's (each sleeping the plan before it), and
    with a ``baseline`` node's (another checkout of the project) when given, so that the VM's
    drifting speed is in all alike and their differences (the node's own share, the change
    against the baseline) are paired. The floors with this answer and with an empty one
    alternate too.
    """
    env = _env()
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')})
    import rclpy
    from planner_harness import PlannerClient, PlannerProcess

    with tempfile.TemporaryDirectory() as folder:
        processes = {'node': PlannerProcess(env, Path(folder) / 'node.log'),
                     'echo': PlannerProcess(env, Path(folder) / 'echo.log',
                                            command=[sys.executable, __file__, '--echo-server'])}
        if baseline is not None:
            processes['baseline'] = PlannerProcess(env, Path(folder) / 'baseline.log',
                                                   namespace='/baseline', cwd=baseline)
        rclpy.init()
        clients = {'node': PlannerClient('aghf_bench_node_client')}
        for kind in ('', '_path', '_empty', '_delayed'):
            clients[f'echo{kind}'] = PlannerClient(f'aghf_bench_echo{kind}_client',
                                                   planner=f'/{ECHO}{kind}')
        if baseline is not None:
            clients['baseline'] = PlannerClient('aghf_bench_baseline_client',
                                                planner='/baseline/aghf_planner')
        try:
            for name in (name for name in ('node', 'baseline') if name in processes):
                clients[name].wait_for_planner(processes[name], timeout=READY_WITHIN)
                _wait_ready(processes[name])
            for name in ('echo', 'echo_path', 'echo_empty', 'echo_delayed'):
                assert clients[name].service.wait_for_service(timeout_sec=READY_WITHIN), (
                    processes['echo'].output())
            time.sleep(SETTLE)
            first, floors, runs, idle = _measure(clients, repeats)
        finally:
            for client in clients.values():
                client.destroy()
            rclpy.shutdown()
            for process in processes.values():
                process.stop()
    overheads = {name: [t - p for t, p in trips] for name, trips in runs.items()}
    out = {'first_round_trip_s': first[0], 'first_plan_s': first[1],
           'warm_round_trip_s': _median([t for t, _ in runs['node']]),
           'warm_plan_s': _median([p for _, p in runs['node']]),
           'warm_overhead_s': _median(overheads['node']),
           'warm_overhead_p90_s': sorted(overheads['node'])[int(0.9 * (repeats - 1))],
           'floor_round_trip_s': _median(floors['echo']),
           'path_floor_round_trip_s': _median(floors['echo_path']),
           'empty_floor_round_trip_s': _median(floors['echo_empty']),
           'idle_floor_s': _median(idle),
           'node_share_s': _median([o - f for o, f in zip(overheads['node'], idle,
                                                          strict=True)])}
    if baseline is not None:
        out |= {'baseline_overhead_s': _median(overheads['baseline']),
                'change_s': _median([o - b for o, b in zip(overheads['node'],
                                                           overheads['baseline'], strict=True)])}
    return out


def _parking_answer() -> tuple:
    """The parking plan's service answer, built as the node builds it, and its plan."""
    from aghf_interfaces.srv import PlanMotion
    from aghf_planner import EXAMPLES, load_problem, plan
    from msg_adapters import fill_answer
    from msg_adapters.result import Time

    problem = load_problem(EXAMPLES['parallel_parking'])
    result = plan(problem)

    def answer():
        return fill_answer(PlanMotion.Response(), result, pose_map=problem.system.pose_map(),
                           frame_id='map', stamp=Time(sec=1_700_000_000, nanosec=1))
    return answer, result


def echo_server() -> None:
    """A bare rclpy service that answers every PlanMotion call with one prebuilt answer."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from aghf_interfaces.srv import PlanMotion

    build, _ = _parking_answer()
    answer = build()
    rclpy.init()
    node = rclpy.create_node(ECHO)
    node.create_service(PlanMotion, f'/{ECHO}/plan', lambda _request, _response: answer)
    empty = PlanMotion.Response()
    node.create_service(PlanMotion, f'/{ECHO}_empty/plan', lambda _request, _response: empty)
    path_only = PlanMotion.Response(path=answer.path)
    node.create_service(PlanMotion, f'/{ECHO}_path/plan', lambda _request, _response: path_only)

    def after_sleeping(request, _response):
        time.sleep(request.timeout)
        return answer

    node.create_service(PlanMotion, f'/{ECHO}_delayed/plan', after_sleeping)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def _per_call(fn, repeats: int = 200) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def in_process() -> dict:
    """The node's parts of the overhead, timed in this process (seconds per call)."""
    from rclpy.serialization import deserialize_message, serialize_message

    from aghf_interfaces.srv import PlanMotion
    from aghf_planner import EXAMPLES
    from msg_adapters import RequestDefaults, job_from_request, request_from_mapping

    request = request_from_mapping(EXAMPLES['parallel_parking'], PlanMotion.Request)
    answer, result = _parking_answer()
    data = serialize_message(answer())
    built = _per_call(answer)
    return {'request_to_problem_s': _per_call(lambda: job_from_request(request,
                                                                       RequestDefaults())),
            'answer_from_plan_s': built,
            'serialise_answer_s': _per_call(lambda: serialize_message(answer())) - built,
            'deserialise_answer_s': _per_call(lambda: deserialize_message(data,
                                                                          PlanMotion.Response)),
            'answer_bytes': len(data), 'points': len(result.time)}


def markdown(node: dict, parts: dict) -> str:
    """The table for docs/node.md."""
    def ms(seconds: float) -> str:
        return f'{seconds * 1e3:.1f} ms'

    return '\n'.join([
        '| parallel parking, 100 grid points, service | |', '|---|---|',
        f'| first request, round trip (its plan {ms(node["first_plan_s"])}) | '
        f'{ms(node["first_round_trip_s"])} |',
        f'| warm request, round trip (its plan {ms(node["warm_plan_s"])}) | '
        f'{ms(node["warm_round_trip_s"])} |',
        f'| warm overhead over the plan, median (90th percentile) | '
        f'{ms(node["warm_overhead_s"])} ({ms(node["warm_overhead_p90_s"])}) |',
        f'| floor: the same answer from a bare rclpy service, round trip | '
        f'{ms(node["floor_round_trip_s"])} |',
        f'| floor of the answer with its path only (no trajectory), round trip | '
        f'{ms(node["path_floor_round_trip_s"])} |',
        f'| floor of an empty answer from it, round trip | '
        f'{ms(node["empty_floor_round_trip_s"])} |',
        f'| floor after an idle wait: the same, answered after sleeping for the plan, minus '
        f'it | {ms(node["idle_floor_s"])} |',
        f'| node share: each overhead minus the idle floor alternated with it, '
        f'median | {ms(node["node_share_s"])} |',
        f'| of the overhead: request to problem | {ms(parts["request_to_problem_s"])} |',
        f'| of the overhead: answer from the plan ({parts["points"]} poses and points) | '
        f'{ms(parts["answer_from_plan_s"])} |',
        f'| of the floor: serialising the answer ({parts["answer_bytes"]} bytes) | '
        f'{ms(parts["serialise_answer_s"])} |',
        f'| of the floor: deserialising it in the client | {ms(parts["deserialise_answer_s"])} |',
        *([f'| the baseline node\'s overhead, alternated | {ms(node["baseline_overhead_s"])} |',
           f'| this node less the baseline, paired median | {ms(node["change_s"])} |']
          if 'change_s' in node else []),
    ])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=30, help='warm requests (default 30)')
    parser.add_argument('--json', type=Path, help='also write the numbers to this file')
    parser.add_argument('--baseline', type=Path, metavar='CHECKOUT',
                        help='also run the node of another checkout of the project (a git '
                        'worktree of an older commit, say), alternated with this one')
    parser.add_argument('--echo-server', action='store_true', help=argparse.SUPPRESS)
    args, _ros_args = parser.parse_known_args()
    if args.echo_server:
        return echo_server()
    results = {'node': over_dds(args.repeats, args.baseline), 'in_process': in_process()}
    print(markdown(results['node'], results['in_process']))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + '\n')


if __name__ == '__main__':
    main()
