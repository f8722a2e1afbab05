"""The rclpy nodes of the tuning system: thin lifecycle shells around the ROS-free tuning loop
(`rlks_ros.tuning`), the knowledge server, and the MCAP recorder."""
