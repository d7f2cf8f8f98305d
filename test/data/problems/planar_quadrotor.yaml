# A planar quadrotor moves from one hover to another, 2 m across and 1 m up, in fixed T.
# thrust is the collective thrust per unit mass above hover (g), torque the moment per inertia
# unit; gravity and the hover thrust sit in the drift, so hovering costs nothing.
name: planar_quadrotor
system:
  name: planar_quadrotor
  states: [x, y, theta, vx, vy, omega]
  controls: [thrust, torque]
  parameters: {g: 9.81, inertia: 0.25}
  drift: [vx, vy, omega, -g*sin(theta), g*cos(theta) - g, 0]
  inputs: [[0, 0], [0, 0], [0, 0], [-sin(theta), 0], [cos(theta), 0], [0, 1/inertia]]
  pose: {x: x, y: y, yaw: theta}
start: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
goal: [2.0, 1.0, 0.0, 0.0, 0.0, 0.0]
free_terminal_time: false
terminal_time: 2.0
