# The same cart-pole moves its cart 1 m, rest to rest, with the pole hanging at the start and at
# the end (it swings in between), in fixed T.
name: cartpole_shift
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
goal: [1.0, 0.0, 0.0, 0.0]
free_terminal_time: false
terminal_time: 2.0
