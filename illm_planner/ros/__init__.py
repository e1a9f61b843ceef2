"""The ROS 2 wiring: the planner node and the demo. The only part of the package that imports rclpy
(besides the top-level ``msg_adapters`` package).
"""
