# A dynamic unicycle from rest to a waypoint (1.5, 1.0) with its final heading and speed free
# and its turn rate zero, fixed T.
name: dynamic_unicycle_free_heading
system: dynamic_unicycle
start: [0.0, 0.0, 0.0, 0.0, 0.0]
goal: [1.5, 1.0, 0.0, 0.0, 0.0]
goal_free: [false, false, true, true, false]
free_terminal_time: false
terminal_time: 2.0
