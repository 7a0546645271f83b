"""Pure core: numpy and Pinocchio only, no rclpy."""
