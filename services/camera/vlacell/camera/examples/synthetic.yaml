# Three synthetic test-pattern cameras at different resolutions and rates: runs anywhere, no hardware.
#   vlacell camera --config-file services/camera/vlacell/camera/examples/synthetic.yaml
# then open http://127.0.0.1:8001/cameras and http://127.0.0.1:8001/cameras/top/stream in a browser.
cameras:
  # the reference top camera's recipe on a 1280x720 pattern: turned clockwise (720 wide x 1280 high), its
  # bottom 720x720 square, scaled to 256x256, shipped as JPEG
  - name: top
    source: {type: synthetic, width_px: 1280, height_px: 720, fps: 30, pattern: bars}
    pipeline:
      rotation: cw90
      crop: {rows: [560, 1280], cols: [0, 720]}
      resize_px: [256, 256]
    encoding: jpeg
    jpeg_quality: 90
    required: true
    stale_after_ms: 200
  # a VGA camera at 15 fps, scaled to 256x256, raw RGB
  - name: side
    source: {type: synthetic, width_px: 640, height_px: 480, fps: 15, pattern: gradient}
    pipeline:
      crop: {rows: [0, 480], cols: [80, 560]}
      resize_px: [256, 256]
    encoding: raw
    required: true
    stale_after_ms: 200
  # a small wrist camera at 60 fps; optional: a stale wrist frame is left out without making the set incomplete
  - name: wrist
    source: {type: synthetic, width_px: 320, height_px: 240, fps: 60, pattern: bars}
    pipeline:
      rotation: 180
      resize_px: [256, 192]
    encoding: raw
    required: false
    stale_after_ms: 100
