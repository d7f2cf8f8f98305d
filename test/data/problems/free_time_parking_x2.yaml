# The paper's parallel parking (unit-speed unicycle, (0, 0, 0) to (0, 1, 0), free T) from the
# guess terminal_time = 2.8, about 2 x the local optimum T = 1.40700 (E = 21.1607). E -> 0 as
# T -> infinity, so the guess decides which local optimum is found; this one is the paper's.
name: free_time_parking_x2
system: unicycle
start: [0.0, 0.0, 0.0]
goal: [0.0, 1.0, 0.0]
free_terminal_time: true
terminal_time: 2.8
