# A point mass in the plane with linear drag (drift -c v), rest to rest, fixed T. Linear, so the
# optimum is also known in closed form (controllability Gramian).
name: drag_point_mass
system:
  name: drag_point_mass
  states: [x, y, vx, vy]
  controls: [ax, ay]
  parameters: {c: 0.8}
  drift: [vx, vy, -c*vx, -c*vy]
  inputs: [[0, 0], [0, 0], [1, 0], [0, 1]]
start: [0.0, 0.0, 0.0, 0.0]
goal: [2.0, 1.0, 0.0, 0.0]
free_terminal_time: false
terminal_time: 2.0
