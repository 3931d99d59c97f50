"""One rclpy node per concern: declare parameters, convert messages, call the core, publish."""
