"""Everything that can move the robot: safety supervisor, lease, commands, runtime."""
