"""aghf_planner: motion planning for affine control systems by the affine geometric heat flow.

The front door is :func:`plan` (a :class:`Problem` in, a :class:`PlanResult` out) and
:func:`load_problem` (a YAML file or mapping in, a :class:`Problem` out). Nothing here imports ROS.
"""
