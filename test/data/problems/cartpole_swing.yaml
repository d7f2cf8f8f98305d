# A cart-pole (theta = 0 hanging down) swings its pole from rest to an apex past horizontal,
# theta = 2 rad with omega = 0, the cart back at x = 0 with its speed free, in fixed T. F depends
# on the state through cos(theta): the unit-vector complement e_v chosen at the start makes
# [F_c | F] singular where cos(theta) = 0, which this motion crosses; e_omega serves everywhere.
name: cartpole_swing
system:
  name: cart_pole
  states: [x, theta, v, omega]
  controls: [force]
  parameters: {mc: 1.0, mp: 0.3, l: 0.5, g: 9.81}
  drift:
    - v
    - omega
    - mp*sin(theta)*(l*omega**2 + g*cos(theta))/(mc + mp*sin(theta)**2)
    - (-mp*l*omega**2*cos(theta)*sin(theta) - (mc + mp)*g*sin(theta))/(l*(mc + mp*sin(theta)**2))
  inputs: [[0], [0], [1/(mc + mp*sin(theta)**2)], [-cos(theta)/(l*(mc + mp*sin(theta)**2))]]
  pose: {x: x}
start: [0.0, 0.0, 0.0, 0.0]
goal: [0.0, 2.0, 0.0, 0.0]
goal_free: [false, false, true, false]
free_terminal_time: false
terminal_time: 2.0
