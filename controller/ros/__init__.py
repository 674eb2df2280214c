"""The ROS 2 adapter: the controller node, message conversions and the parameter table. The only
controller package that imports rclpy."""
