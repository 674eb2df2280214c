"""The HIL stand-in: a ROS 2 node that runs the simulated world and publishes what the
robot's drivers publish (depth, IR, battery, dock pose, bumper, odometry, /clock), drives
the simulated robot with `cmd_vel`, injects scheduled faults, records MCAP and summarises
a run; also the launcher that starts it beside the controller node, and the dock trials."""
