"""ROS messages without ROS: the rosbags type store (+ the shipped vision_msgs definitions), array <->
message conversion, and the message builders shared by bags (rosbags) and live topics (rclpy)."""
