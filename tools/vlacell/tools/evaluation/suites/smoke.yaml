# One trial of each test of the reference's plan: `vlacell eval --suite smoke` (the CI's check).
# The same layout and geometry as paper.yaml (see its header); the trials are taken from it.
name: smoke
title: 'One trial of each test of the reference''s plan (T1-T9): the quick check'
time_limit_s: 40.0
success_hold_s: 0.5
starts:
  default: [2.81941, -1.81068, 2.10227, -1.86238, -1.5708, 1.24862]
  rc1: [3.19835, -1.94458, 2.10189, -1.72811, -1.5708, 1.10397]
  rc2: [2.36191, -1.94458, 2.10189, -1.72811, -1.5708, 1.31471]
  rc3: [3.25602, -1.51908, 1.93521, -1.98691, -1.5708, 1.68523]
  rc4: [2.52167, -1.51909, 1.93521, -1.98692, -1.5708, 0.16549]
  rc5: [2.78584, -1.94265, 1.92511, -1.55325, -1.5708, 1.21505]
  rc6: [2.89729, -1.44198, 1.94749, -2.07629, -1.57079, 2.1119]
reference:
  source: ROS2SmolVLA paper, real robot, 10 trials per row (6 for T8, T9)
  aggregates:
    ID:
      pick: 78.33
      place: 72.5
      pasp: 92.47
    OOD:
      pick: 76.56
      place: 46.88
      pasp: 61.22
    all:
      pick: 77.72
      place: 63.59
      pasp: 81.69
tests:
- id: T1
  title: in-distribution cube positions x in-distribution box positions
  group: ID
  score: pick_place
  variants:
  - name: box zone 1
    reference:
      pick: 90
      place: 90
    box:
      zone: 1
    cubes:
    - green
    target: green
    start: default
    trials:
    - at: [[0.4, 0.0, 8.2]]
- id: T2
  title: out-of-distribution cube positions (between grid points, off the grid) x box between zones
  group: OOD
  score: pick_place
  variants:
  - name: box between zones 5-4
    reference:
      pick: 70
      place: 60
    box:
      between: [5, 4]
    cubes:
    - green
    target: green
    start: default
    trials:
    - at: [[0.45, 0.225, 37.3]]
- id: T3
  title: in-distribution cube positions x six robot start configurations (box in zone 7)
  group: ID
  score: pick_place
  variants:
  - name: start configuration RC3
    reference:
      pick: 90
      place: 80
    box:
      zone: 7
    cubes:
    - green
    target: green
    start: rc3
    trials:
    - at: [[0.4, 0.15, -19.0]]
- id: T4
  title: in-distribution cube colours other than the training colour (box in zone 7)
  group: ID
  score: pick_place
  variants:
  - name: yellow cube
    reference:
      pick: 50
      place: 50
    box:
      zone: 7
    cubes:
    - yellow
    target: yellow
    start: default
    trials:
    - at: [[0.4, 0.15, 13.5]]
- id: T5
  title: out-of-distribution cube colour orange (box in zone 7)
  group: OOD
  score: pick_place
  variants:
  - name: orange cube
    reference:
      pick: 60
      place: 60
    box:
      zone: 7
    cubes:
    - orange
    target: orange
    start: default
    trials:
    - at: [[0.4, 0.15, -24.0]]
- id: T6
  title: 'two cubes (green, gray), no colour in the prompt: which one is taken'
  group: null
  score: choice
  variants:
  - name: order 1
    reference:
      pick: 100
      green: 80
      place: 100
    box:
      zone: 7
    cubes:
    - green
    - gray
    target: null
    start: default
    trials:
    - at: [[0.5, 0.3, -36.2], [0.4, -0.3, 7.5]]
- id: T7
  title: 'two cubes (green, gray), the colour in the prompt: colour compliance'
  group: null
  score: compliance
  variants:
  - name: gray named
    reference:
      correct: 20
      place: 90
    box:
      zone: 7
    cubes:
    - green
    - gray
    target: gray
    start: default
    trials:
    - at: [[0.8, 0.15, 12.3], [0.8, -0.15, -4.9]]
- id: T8
  title: out-of-distribution box colours x six box positions
  group: OOD
  score: found_box
  variants:
  - name: black box
    reference:
      pick: 100
      found_box: 17
      place: 17
    box:
      color: black
    cubes:
    - green
    target: green
    start: default
    trials:
    - at: [[0.8, -0.15, 45.0]]
      box:
        zone: 1
- id: T9
  title: out-of-distribution box shapes x six box positions
  group: OOD
  score: found_box
  variants:
  - name: cardboard box
    reference:
      pick: 83
      found_box: 50
      place: 17
    box:
      shape: cardboard
    cubes:
    - green
    target: green
    start: default
    trials:
    - at: [[0.8, -0.3, -9.4]]
      box:
        zone: 1
