"""What the robot knows without a simulator: the robot description, its kinematics, objects and scenarios."""
