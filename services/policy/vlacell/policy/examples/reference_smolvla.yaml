# The released reference model (ROS2SmolVLA "no_joints_crop": 7-float TCP pose state, 7 normalised velocity actions) behind the
# `lerobot` policy runner: SmolVLA fine-tuned on the "ros2" dataset (30 fps), three 720x720 RGB cameras, the
# TCP pose as state, normalised base-frame velocities + gripper as action, 50-action chunks.
#   policy_path: the checkpoint directory (config.json, model.safetensors, policy_*processor*.json/.safetensors);
#   vlm_path:    optional, a local copy of HuggingFaceTB/SmolVLM2-500M-Video-Instruct (config + tokenizer) for a
#                cell without a Hugging Face cache (SmolVLA loads its config and tokenizer even without weights).
type: lerobot
policy_path: models/smolvla_no_joints_crop
device: auto            # cuda, then mps, then cpu
vlm_dtype: bfloat16     # the VLM backbone only; the action expert stays float32
vlm_path: null
step_period_s: null     # 1 / the dataset's fps when the checkpoint says, else 1/30 (the reference: 30 fps)
warmup: true
seed: null
mapping:
  cameras:
    top: observation.images.camera1     # static, rotated 90 deg clockwise, bottom 720x720 square
    side: observation.images.camera2    # static
    wrist: observation.images.camera3   # wrist webcam
  # TCP in the base frame (m) + unit quaternion xyzw (w >= 0). Other variants of the reference model append
  # the 6 joints and the gripper: shoulder_pan.pos ... wrist_3.pos, gripper.pos (14 values).
  state: [pose.x, pose.y, pose.z, pose.quat_x, pose.quat_y, pose.quat_z, pose.quat_w]
  # normalised to [-1, 1]; the robot scales them (shared/vlacell/contracts/reference.py)
  actions: [linear_x.vel, linear_y.vel, linear_z.vel, angular_x.vel, angular_y.vel, angular_z.vel, gripper.pos]
  state_key: observation.state
  action_key: action
