"""The OpenBot MJCF model: openbot.xml (the robot), scene.xml (the robot on a floor)."""
