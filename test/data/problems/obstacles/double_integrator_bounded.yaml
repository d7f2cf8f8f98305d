# A double integrator rest to rest over 1 in T = 2.05 with |a| <= 1: the unconstrained optimum
# (E = 12/T^3 = 1.393) needs |a(0)| = 6/T^2 = 1.43, so the bound is active; the bounded optimum
# is a saturated ramp, close to the bang-bang minimum-time motion (T = 2 at |a| = 1, E = 2).
name: double_integrator_bounded
system: double_integrator
start: [0.0, 0.0]
goal: [1.0, 0.0]
free_terminal_time: false
terminal_time: 2.05
control_bounds: [[-1.0, 1.0]]
