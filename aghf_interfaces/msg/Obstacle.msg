# A disc (or, with sphere set, a sphere) the plan keeps clear of, in the pose coordinates of the
# system (its pose map: x, y[, z]). A disc ignores center.z (a vertical cylinder in 3-D).
geometry_msgs/Point center

# Radius in metres; must be > 0.
float64 radius

# Clearance margin in metres (e.g. the robot's radius plus a safety distance); >= 0.
float64 margin

bool sphere
