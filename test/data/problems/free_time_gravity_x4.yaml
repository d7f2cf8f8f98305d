# A point mass in a vertical plane with gravity and linear drag, rest to rest 1.5 m across and
# 1 m up, free T: hovering costs g^2 per second and hurrying costs more, so E(T) has an interior
# minimum (here the only one). The guess terminal_time is 4.2, about 4 x the optimum T = 1.0516.
name: free_time_gravity_x4
system:
  name: gravity_drag_point_mass
  states: [x, y, vx, vy]
  controls: [ax, ay]
  parameters: {g: 9.81, c: 0.4}
  drift: [vx, vy, -c*vx, -g - c*vy]
  inputs: [[0, 0], [0, 0], [1, 0], [0, 1]]
start: [0.0, 0.0, 0.0, 0.0]
goal: [1.5, 1.0, 0.0, 0.0]
free_terminal_time: true
terminal_time: 4.2
