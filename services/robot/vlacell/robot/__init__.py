"""The robot service: motion control of the UR10e (real, over RTDE) or its MuJoCo twin, behind a safety layer."""
