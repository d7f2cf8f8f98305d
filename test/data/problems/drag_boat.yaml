# A boat with surge drag (drift -c v on its speed) that thrusts along its heading and turns:
# from rest to rest 2 m ahead and 1 m to the side, same heading, fixed T.
name: drag_boat
system:
  name: drag_boat
  states: [x, y, theta, v]
  controls: [thrust, turn]
  parameters: {c: 0.5}
  drift: [v*cos(theta), v*sin(theta), 0, -c*v]
  inputs: [[0, 0], [0, 0], [0, 1], [1, 0]]
start: [0.0, 0.0, 0.0, 0.0]
goal: [2.0, 1.0, 0.0, 0.0]
free_terminal_time: false
terminal_time: 3.0
