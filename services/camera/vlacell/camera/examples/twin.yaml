# The MuJoCo twin's three cameras, from their device streams on the bus (vlacell/<cell>/camera/device/<name>,
# published by `vlacell robot` at 30 Hz of simulated time, RGB, already at the policy's size).
#   vlacell robot &
#   vlacell camera --config-file services/camera/vlacell/camera/examples/twin.yaml
# No rotation, no crop: the twin renders what the policy sees. Raw RGB (same host); `encoding: jpeg` ships a
# JPEG bitstream instead (a policy on another host, or a recording).
cameras:
  - name: top
    source: {type: zenoh, camera: top, order: rgb}
    pipeline: {input_order: rgb, rotation: none}
    encoding: raw
    required: true
    stale_after_ms: 200
  - name: side
    source: {type: zenoh, camera: side, order: rgb}
    pipeline: {input_order: rgb, rotation: none}
    encoding: raw
    required: true
    stale_after_ms: 200
  - name: wrist
    source: {type: zenoh, camera: wrist, order: rgb}
    pipeline: {input_order: rgb, rotation: none}
    encoding: raw
    required: true
    stale_after_ms: 200
