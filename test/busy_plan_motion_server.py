"""A PlanMotion service server that answers every request with BUSY.

Run by test_interfaces.py in a process of its own: ``python busy_plan_motion_server.py NAME``.
Prints ``ready`` once the service is advertised, then serves until its stdin closes (so it cannot
outlive the test process) or it gets SIGTERM / SIGINT.

rclpy's own signal handling is switched off: its SIGTERM handling now and then leaves
``rclpy.spin`` blocked, so the server polls a stop flag instead.
"""
import signal
import sys
import threading

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from aghf_interfaces.srv import PlanMotion


def main():
    service_name = sys.argv[1]
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())

    def wait_for_eof():
        sys.stdin.read()
        stop.set()

    threading.Thread(target=wait_for_eof, daemon=True).start()

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node('busy_plan_motion_server')

        def handle(request, response):
            response.error_code = PlanMotion.Response.BUSY
            response.error_msg = f'busy, cannot plan for {request.system!r} now'
            return response

        node.create_service(PlanMotion, service_name, handle)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        print('ready', flush=True)
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
