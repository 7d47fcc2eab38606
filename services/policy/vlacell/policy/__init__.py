"""The policy service: LeRobot/SmolVLA inference (and a scripted expert) producing asynchronous action chunks."""
