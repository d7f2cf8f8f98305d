# A double integrator rest to rest over 1 in T = 2.2 with |a| <= 1: the unconstrained optimum
# needs |a(0)| = 6/T^2 = 1.24, so the bound is active; the bounded optimum is a saturated ramp,
# close to the bang-bang minimum-time motion (T = 2 at |a| = 1).
name: double_integrator_bounded
system: double_integrator
start: [0.0, 0.0]
goal: [1.0, 0.0]
free_terminal_time: false
terminal_time: 2.2
control_bounds: [[-1.0, 1.0]]
