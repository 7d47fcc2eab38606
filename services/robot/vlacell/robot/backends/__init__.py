"""Robot backends behind one interface: the MuJoCo twin (`mujoco`) and a real UR over RTDE (`ur_rtde`)."""
