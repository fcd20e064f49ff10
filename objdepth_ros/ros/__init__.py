"""rclpy node, bag player and recorder, live message builders. The only layer that imports rclpy."""
