"""A short soak of the planner node (bench/soak.py runs the long one): four client processes,
each with its own rclpy context, send a mix of valid and invalid requests for about 20 s.

Every request gets a definite answer (BUSY counts), the invalid ones their own code even under
load, the node neither leaks threads nor open files, and the latency percentiles are reported.
"""

import soak_harness as soak
from planner_harness import planner_fixtures

DURATION = 20.0
CLIENTS = 4


planner, _ = planner_fixtures('soak', record=True, busy_policy='queue',
                              **soak.NODE_PARAMETERS)


def test_four_clients_for_twenty_seconds_every_request_answered_nothing_leaked(
        ros_env_module, planner):
    report = soak.run_soak(ros_env_module, planner.process.pid, duration=DURATION,
                           clients=CLIENTS)
    print(soak.format_report(report))
    assert report['problems'] == [], report['problems']
    assert report['node_alive'] and planner.alive(), planner.output()
    assert report['lost'] == 0
    assert report['unexpected'] == [], report['unexpected'][:5]
    # Every client got answers, and the mix reached the main kinds.
    assert sorted(report['by_client']) == list(range(CLIENTS))
    assert min(report['by_client'].values()) >= 3, report['by_client']
    assert set(report['by_kind']) >= {'plan', 'goal', 'invalid_length'}, report['by_kind']
    assert report['answers'].get('NONE', 0) > 0
    before, after = report['before'], report['after']
    assert after['threads'] == before['threads'], (before, after)
    assert after['fds'] <= before['fds'], (before, after)
    assert after['solver_pids'] == before['solver_pids'], 'the solver process was replaced'
    assert after['rss_kb'] - before['rss_kb'] < 50 * 1024
    assert 'Traceback' not in planner.output()
