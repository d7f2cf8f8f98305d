# A chain of 3 integrators (q0 is a position, q2 its derivative of order 2; the control
# drives the highest derivative): rest to rest, fixed T. Linear: the minimum-energy optimum is
# also known in closed form (controllability Gramian), which bench/make_references.py checks.
name: chain_3
system:
  name: chain_3
  states: [q0, q1, q2]
  controls: [u]
  drift: [q1, q2, 0]
  inputs: [[0], [0], [1]]
  pose: {x: q0}
start: [0.0, 0.0, 0.0]
goal: [1.0, 0.0, 0.0]
free_terminal_time: false
terminal_time: 2.0
