# The reference cell's top camera (ROS2SmolVLA): a 1280x720 BGR device,
# turned 90 degrees clockwise (1280x720 -> 720 wide x 1280 high), then rows 560:1280 x cols 0:720 of the
# turned image, i.e. its bottom 720x720 square; no resize. Delivered as RGB JPEG, quality 90.
cameras:
  - name: top
    source:
      type: opencv
      device: 0
      width_px: 1280
      height_px: 720
      fps: 30
    pipeline:
      input_order: bgr
      rotation: cw90
      crop:
        rows: [560, 1280]
        cols: [0, 720]
      resize_px: null
    encoding: jpeg
    jpeg_quality: 90
    required: true
    stale_after_ms: 200
