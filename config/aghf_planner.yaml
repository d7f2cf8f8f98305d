# Parameters of the aghf_planner node, with their defaults (README.md, "Parameters", explains each).
# Use: aghf-planner-node --ros-args --params-file config/aghf_planner.yaml
# Keyed /** (every node name, every namespace): a renamed or namespaced node takes it too.
/**:
  ros__parameters:
    # Request defaults: a request's 0 (or empty frame_id) stands for these.
    default_penalty: 1000.0       # [1e-3, 1e12]
    default_grid_points: 100      # [3, 100000]
    default_s_max: 1.0            # [1e-6, 1e6]
    default_tolerance: 0.001      # endpoint miss for NONE, in the goal's units, [1e-12, 1e6]
    planning_timeout: 60.0        # seconds, [0.001, 86400]
    frame_id: map
    # Limits: a request over them is answered INVALID_REQUEST.
    max_grid_points: 2000         # [3, 100000]
    max_state_dimension: 16       # [1, 64]
    max_s_max: 1000000.0          # [1e-6, 1e6]
    max_timeout: 86400.0          # seconds, [0.001, 86400]
    max_definition_length: 100000 # characters of system_definition, [100, 10000000]
    # While a plan runs: reject (answer BUSY at once) or queue (up to queue_size wait).
    busy_policy: reject
    queue_size: 4                 # [1, 64], read only
    # Recording the flow to MCAP.
    record_by_default: false
    recording_dir: .
    # Least seconds between two action feedback messages, [0, 60].
    feedback_period: 0.1
    # nav_msgs/OccupancyGrid topic whose latest map serves requests without one; empty = none,
    # read only.
    map_topic: ''
    # Seconds a finished action goal's result stays available, [1, 86400], read only.
    result_timeout: 60
