"""JacoRobot."""
