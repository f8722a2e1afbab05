"""rclpy nodes of the tuning system; thin wrappers that call ``rlks_ros.core``."""
