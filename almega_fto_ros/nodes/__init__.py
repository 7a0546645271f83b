"""Thin rclpy adapters over the pure core: parameters, message conversion, publishing."""
