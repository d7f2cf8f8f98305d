# A planned open-loop control trajectory together with the path it produces.

# Stamp of the plan and the frame the path is expressed in.
std_msgs/Header header

# Name of each control input; gives the order of ControlTrajectoryPoint.controls.
string[] control_names

# Name of each state component; gives the order of ControlTrajectoryPoint.states.
string[] state_names

# Duration T of the motion in seconds (the optimised T when the terminal time is free).
float64 terminal_time

# Control energy of the trajectory, the integral over [0, T] of the running cost.
float64 energy

# Samples in increasing time_from_start, from 0 to terminal_time.
ControlTrajectoryPoint[] points
