# A dynamic unicycle from rest to rest 3 m ahead and 1 m to the side, fixed T, through the gap
# between two discs at x = 1.5 (clear for y in [-0.25, 0.35] with the margins); the straight
# line and the unconstrained optimum pass through the upper disc.
name: dynamic_unicycle_gap
system: dynamic_unicycle
start: [0.0, 0.0, 0.0, 0.0, 0.0]
goal: [3.0, 1.0, 0.0, 0.0, 0.0]
free_terminal_time: false
terminal_time: 3.0
obstacles:
  - {center: [1.5, 0.75], radius: 0.35, margin: 0.05}
  - {center: [1.5, -0.65], radius: 0.35, margin: 0.05}
