# A kinematic car (unit speed, wheelbase 1) that may start anywhere along the line y = 0 (x free,
# heading and steering fixed) and ends 1 m to the side, fixed T.
name: car_free_start
system: kinematic_car
start: [0.0, 0.0, 0.0, 0.0]
start_free: [true, false, false, false]
goal: [2.5, 1.0, 0.0, 0.0]
free_terminal_time: false
terminal_time: 3.0
