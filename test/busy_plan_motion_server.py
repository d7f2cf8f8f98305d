"""A PlanMotion service server that answers every request with BUSY.

Run by test_interfaces.py in a process of its own: ``python busy_plan_motion_server.py NAME``.
Prints ``ready`` once the service is advertised and serves until SIGTERM or SIGINT.
"""
import sys

import rclpy
from rclpy.executors import ExternalShutdownException

from aghf_interfaces.srv import PlanMotion


def main():
    service_name = sys.argv[1]
    rclpy.init()
    node = rclpy.create_node('busy_plan_motion_server')

    def handle(request, response):
        response.error_code = PlanMotion.Response.BUSY
        response.error_msg = f'busy, cannot plan for {request.system!r} now'
        return response

    node.create_service(PlanMotion, service_name, handle)
    print('ready', flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
