# A unit-speed unicycle towing a trailer (psi its heading, hitch length 0.5): an S-shaped lane
# change of 0.6 m over 2 m with truck and trailer straight at both ends, fixed T.
name: unicycle_trailer
system:
  name: unicycle_trailer
  states: [x, y, theta, psi]
  controls: [u]
  parameters: {hitch: 0.5}
  drift: [cos(theta), sin(theta), 0, sin(theta - psi)/hitch]
  inputs: [[0], [0], [1], [0]]
start: [0.0, 0.0, 0.0, 0.0]
goal: [2.0, 0.6, 0.0, 0.0]
free_terminal_time: false
terminal_time: 2.4
