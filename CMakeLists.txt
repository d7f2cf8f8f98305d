# colcon / ament build of this repository: ONE colcon package (aghf_planner, this folder) that
# builds and installs TWO ament packages into its prefix:
#   - aghf_interfaces (the subfolder aghf_interfaces/, a CMake project and ament package of its
#     own, built here with add_subdirectory): the PlanMotion service and action and the messages;
#   - aghf_planner (this folder): the Python packages aghf_planner and msg_adapters, the console
#     scripts in lib/aghf_planner (for `ros2 run`), the launch and parameters files in share/.
# Why: colcon (like catkin_pkg and rosdep) never looks for packages inside a package, so the
# interfaces cannot be a colcon package of their own below this root package; README.md,
# "Building with colcon", has the reasoning. scripts/setup.sh builds aghf_interfaces/ alone with
# plain cmake for the venv route, and pip installs the Python side from setup.py there.
cmake_minimum_required(VERSION 3.16)
project(aghf_planner NONE)

find_package(ament_cmake REQUIRED)
find_package(ament_cmake_python REQUIRED)

add_subdirectory(aghf_interfaces)

# The console scripts come from setup.cfg's [options.entry_points] (pip reads the same list).
ament_python_install_package(aghf_planner SETUP_CFG setup.cfg
                             SCRIPTS_DESTINATION lib/${PROJECT_NAME})
ament_python_install_package(msg_adapters SETUP_CFG setup.cfg)
install(DIRECTORY config launch DESTINATION share/${PROJECT_NAME})

ament_package()
