# A chain of 4 integrators (q0 is a position, q3 its derivative of order 3; the control
# drives the highest derivative): rest to rest, fixed T. Linear: the minimum-energy optimum is
# also known in closed form (controllability Gramian), which bench/make_references.py checks.
name: chain_4
system:
  name: chain_4
  states: [q0, q1, q2, q3]
  controls: [u]
  drift: [q1, q2, q3, 0]
  inputs: [[0], [0], [0], [1]]
  pose: {x: q0}
start: [0.5, 0.0, 0.0, 0.0]
goal: [-0.5, 0.0, 0.0, 0.0]
free_terminal_time: false
terminal_time: 2.5
