# The mmqn controller node's parameters, each with its default (docs/ros.md has the full table).
#   mmqn run --ros-args --params-file params/controller.yaml
# Edit a copy and pass that instead; a flag given to `mmqn run` (--dock-attempts 5) wins over the
# file. tests/test_params_file.py keeps this file and controller/ros/parameters.py in step.
# model_path is left out: its default is the shipped models/mmqn.onnx, found from the installed
# package, not a fixed path. Add `model_path: /path/to/model.onnx` to use another model.
# use_sim_time (rclpy's own, false) may be added too. Under a namespace (-r __ns:=/robot1) the
# key is /robot1/mmqn_controller, or /** for any node.
mmqn_controller:
  ros__parameters:
    # control loop rate in Hz; the memory stack spans memory_frames periods; must match the model's
    # metadata, fixed once the node runs
    control_rate_hz: 5.0
    # short-term memory size n (0, 3, 5, 8 or 16); must match the model's metadata, fixed once the
    # node runs
    memory_frames: 5
    # forward speed in m/s; must match the model's metadata, fixed once the node runs
    linear_speed: 0.25
    # turn rate in rad/s; must match the model's metadata, fixed once the node runs
    angular_speed: 0.8
    # learn on the robot (true: epsilon-greedy, transitions into the replay, DQN updates off the
    # control thread, checked model swaps; docs/online_learning.md) or act greedily (false);
    # ~/pause_learning and ~/resume_learning set it too
    learning: false
    # where on-robot checkpoints go (docs/checkpoints.md); empty = none. With learning on at start-up,
    # the newest intact checkpoint there is resumed (fixed once the node runs)
    checkpoint_dir: ""
    # seconds between checkpoints while learning
    checkpoint_period_s: 300.0
    # battery fraction (0-1) that starts the docking mission
    battery_low: 0.2
    # SEEKING_DOCK first goes home along the place memory (the odometry trail from the dock) and
    # LOW_BATTERY also fires when the charge left is what the way home needs; false = explore for the
    # dock (docs/docking.md, Homing)
    homing: true
    # battery fraction (0-1) that ends charging
    battery_resume: 0.95
    # metres: the shield vetoes forward when the fused range ahead is closer
    safety_stop_distance: 0.35
    # seconds the shield remembers a close IR or camera return after it leaves every sensor's view,
    # and vetoes forward into it (docs/controller.md); 0 = off; [0, 10]
    near_field_memory_s: 3.0
    # seconds the shield remembers where the bumper touched and vetoes forward into that place until
    # the robot has turned clear (docs/controller.md); 0 = off; [0, 300]
    contact_memory_s: 30.0
    # a depth, IR or bumper reading older than this stops the robot
    sensor_timeout_s: 0.5
    # a battery reading older than this counts as unknown (low)
    battery_timeout_s: 5.0
    # battery fraction below which SEEKING_DOCK stops and calls a human (HUMAN_ASSIST); 0 = never;
    # must stay below battery_low; a number in [0, 1]
    battery_critical: 0.1
    # seconds of SEEKING_DOCK without the dock in view before HUMAN_ASSIST; a number > 0
    seek_timeout_s: 600.0
    # share of random actions while seeking the dock (the shield stays on; no learning); a number in
    # [0, 1]
    seek_epsilon: 0.3
    # seconds between full turns in place while seeking the dock, the first when the seek starts; 0 =
    # never; more than one turn (2 pi / angular_speed); a number in [0, 3600]
    seek_scan_period_s: 30.0
    # seconds in DOCKING, all attempts together, before HUMAN_ASSIST; a number > 0
    docking_timeout_s: 120.0
    # drive-in attempts before HUMAN_ASSIST; an integer in [1, 20]
    dock_attempts: 3
    # seconds at the dock face without charging before the attempt fails; a number > 0
    dock_contact_timeout_s: 3.0
    # metres out from the docked pose along the dock's normal where the approach stops and aligns; a
    # number in [0.1, 2]
    dock_staging_distance: 0.5
    # m/s of the final drive onto the dock; a number in (0, 1]
    dock_speed: 0.08
    # rad/s of turn per rad of bearing error while docking; a number in (0, 10]
    dock_turn_gain: 1.5
    # metres reversed off the dock before turning away; a number in (0, 2]
    undock_distance: 0.3
    # m/s reversing: after a bumper contact, a failed docking attempt and undocking; a number in (0,
    # 1]
    backoff_speed: 0.1
    # DRIVE_IN while farther than the 0.25 m look-ahead from the docked pose: an attempt fails off the
    # dock's axis by more than 3.5 cm (the limit in the last 0.25 m) plus this times the 6 cm staging
    # tolerance (the pursuit still converges); a number in [0, 10]
    dock_pursuit_lateral_factor: 2.5
    # DRIVE_IN while farther than the 0.25 m look-ahead: degrees of heading error off the dock's axis
    # at which an attempt fails (12 deg in the last 0.25 m); a number in (0, 90]
    dock_pursuit_heading_deg: 35.0
    # APPROACH blocked by the shield within this times the 6 cm staging tolerance of the staging pose
    # (a staging pose near a corner): align there; a number in [0, 10]
    dock_staged_short_factor: 2.5
    # APPROACH within this times the 6 cm staging tolerance of the staging pose, with it more than
    # dock_passed_bearing_deg off the heading: passed it, align there; a number in [0, 10]
    dock_passed_factor: 2.0
    # degrees off the heading at which a staging pose within dock_passed_factor times the staging
    # tolerance counts as passed; a number in (0, 180]
    dock_passed_bearing_deg: 60.0
    # APPROACH turns in place toward the staging pose while its bearing exceeds this many degrees, and
    # drives toward it within; a number in (0, 180]
    dock_approach_turn_deg: 20.0
    # metres: a drive-in pursuit point nearer than this steers along the dock's axis instead (a
    # bearing to a point that close is noise); a number in (0, 0.5]
    dock_pursuit_min_distance: 0.05
    # metres from the base's centre to its bumper (Kobuki 0.175); a number in (0.05, 0.5] (fixed once
    # the node runs)
    robot_radius: 0.175
