# Parallel parking (unit-speed unicycle, (0, 0, 0) to (0, 1, 0)) in fixed T = 1.8 with a disc
# between start and goal, on the straight line and on the unconstrained optimum's path (which
# crosses (0, 0.5)): the plan must loop wider around it (E 26.1 against 22.4 without the disc).
# Fixed T because with the disc, free T runs away (collocation ends on its upper T bound).
name: unicycle_parking_disc
system: unicycle
start: [0.0, 0.0, 0.0]
goal: [0.0, 1.0, 0.0]
free_terminal_time: false
terminal_time: 1.8
obstacles: [{center: [-0.05, 0.5], radius: 0.15, margin: 0.05}]
