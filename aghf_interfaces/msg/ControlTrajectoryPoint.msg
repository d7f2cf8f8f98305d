# One sample of a planned open-loop control trajectory.

# Time of this sample, measured from the start of the motion (true time, not the flow's s).
builtin_interfaces/Duration time_from_start

# Control inputs u(t) at this time, in the order of ControlTrajectory.control_names.
float64[] controls

# State x(t) of the integrated path at this time (the states reached by applying the
# controls from the start), in the order of ControlTrajectory.state_names.
float64[] states
