# The state of the AGHF heat flow at one flow time s, for monitoring and recording.

# Stamp (wall clock when the snapshot was taken) and frame of the path.
std_msgs/Header header

# Flow time s of this snapshot (the artificial time of the heat flow, not motion time).
float64 s

# Value of the action functional of the current path at flow time s.
float64 action_value

# Name of each state component; gives the column order of states.
string[] state_names

# Grid times of the path in true time (seconds from the start of the motion).
float64[] times

# Path states at the grid times, row-major: len(times) rows of len(state_names) values,
# so state j at time i is states[i * len(state_names) + j].
float64[] states

# Current estimate of the terminal time T; for a fixed terminal time, the fixed T.
float64 terminal_time

# 0 during the heat flow; k > 0 for the k-th tightening stage after it (the dynamics enforced,
# the controls corrected or the grid refined until the integrated path meets the tolerance):
# s then stays at the flow's last value, and the action is that of the tightened problem.
uint32 stage

# The dynamics penalty of the action at this snapshot (raised by some stages).
float64 penalty

# The integrated path's endpoint error after this stage; NaN during the flow.
float64 endpoint_error
