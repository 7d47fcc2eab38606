# The reference's test plan T1-T9 as a vlacell evaluation suite (`vlacell eval --suite paper`).
#
# Geometry (robot base frame, metres; the table top is z = 0): the 5 x 5 cube grid spans x 0.40-0.80, y -0.30-0.30
# (row 0 nearest the robot, column 0 on its left); box zones 1-9 are numbered row by row from the robot outwards
# (x 0.42, 0.62, 0.82) and, in each row, from the robot's left to its right (y +0.38, 0, -0.38): zone 5 is the
# middle. `box: {between: [5, 4]}` is the midpoint of two zones. Cube positions `at`: one [x, y, yaw in degrees]
# per cube of the variant, in the order of `cubes`. Starts: joint angles (rad, UR order), the gripper pointing
# down. Prompts: "Pick up the <target> cube and put it in the <box> box."; `target: null` names no colour (T6);
# the cardboard box is named "cardboard". `reference`: the reference paper's figures (%), printed beside ours.
# Positions and yaws were drawn once from a fixed seed; every case is checked by the test suite (reachable, on
# the table, nothing overlapping, the box inside its zone).
name: paper
title: The reference's test plan T1-T9 (ROS2SmolVLA, real UR10e cell) on the twin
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
    ID: {pick: 78.33, place: 72.5, pasp: 92.47}
    OOD: {pick: 76.56, place: 46.88, pasp: 61.22}
    all: {pick: 77.72, place: 63.59, pasp: 81.69}
tests:
- id: T1
  title: in-distribution cube positions x in-distribution box positions
  group: ID
  score: pick_place
  variants:
  - name: box zone 1
    reference: {pick: 90, place: 90}
    box: {zone: 1}
    cubes: [green]
    target: green
    start: default
    trials:
    - {at: [[0.4, 0.0, 8.2]]}
    - {at: [[0.4, -0.15, 17.3]]}
    - {at: [[0.5, 0.0, 22.7]]}
    - {at: [[0.5, -0.3, 20.8]]}
    - {at: [[0.6, 0.0, 42.1]]}
    - {at: [[0.6, -0.15, 25.1]]}
    - {at: [[0.7, 0.3, -41.9]]}
    - {at: [[0.7, -0.3, -22.7]]}
    - {at: [[0.8, 0.3, -11.9]]}
    - {at: [[0.8, 0.15, 7.0]]}
  - name: box zone 7
    reference: {pick: 100, place: 100}
    box: {zone: 7}
    cubes: [green]
    target: green
    start: default
    trials:
    - {at: [[0.5, 0.3, -6.3]]}
    - {at: [[0.5, 0.15, 5.0]]}
    - {at: [[0.5, -0.15, -6.3]]}
    - {at: [[0.6, 0.3, 34.2]]}
    - {at: [[0.6, -0.15, -31.9]]}
    - {at: [[0.7, 0.15, -14.8]]}
    - {at: [[0.7, -0.3, -16.0]]}
    - {at: [[0.8, 0.15, -20.9]]}
    - {at: [[0.8, 0.0, 15.0]]}
    - {at: [[0.8, -0.3, -21.8]]}
  - name: box zone 6
    reference: {pick: 100, place: 40}
    box: {zone: 6}
    cubes: [green]
    target: green
    start: default
    trials:
    - {at: [[0.4, 0.0, 42.7]]}
    - {at: [[0.4, -0.15, -15.9]]}
    - {at: [[0.5, 0.3, -13.3]]}
    - {at: [[0.5, 0.15, 0.7]]}
    - {at: [[0.5, 0.0, 26.0]]}
    - {at: [[0.6, 0.3, 12.8]]}
    - {at: [[0.6, 0.15, -43.8]]}
    - {at: [[0.7, 0.15, -3.1]]}
    - {at: [[0.8, 0.0, -40.3]]}
    - {at: [[0.8, -0.3, -38.1]]}
- id: T2
  title: out-of-distribution cube positions (between grid points, off the grid) x box between zones
  group: OOD
  score: pick_place
  variants:
  - name: box between zones 5-4
    reference: {pick: 70, place: 60}
    box:
      between: [5, 4]
    cubes: [green]
    target: green
    start: default
    trials:
    - {at: [[0.45, 0.225, 37.3]]}
    - {at: [[0.45, -0.075, -22.2]]}
    - {at: [[0.55, -0.075, 6.9]]}
    - {at: [[0.65, -0.075, -33.0]]}
    - {at: [[0.75, 0.225, 43.0]]}
    - {at: [[0.75, 0.075, -0.5]]}
    - {at: [[0.75, -0.225, 28.1]]}
    - {at: [[0.36, 0.15, -20.1]]}
    - {at: [[0.85, 0.1, -4.5]]}
    - {at: [[0.85, -0.1, -42.2]]}
  - name: box between zones 5-9
    reference: {pick: 90, place: 70}
    box:
      between: [5, 9]
    cubes: [green]
    target: green
    start: default
    trials:
    - {at: [[0.45, 0.225, 41.2]]}
    - {at: [[0.45, 0.075, -16.5]]}
    - {at: [[0.45, -0.225, 32.3]]}
    - {at: [[0.55, 0.225, 20.3]]}
    - {at: [[0.55, -0.075, -33.7]]}
    - {at: [[0.65, 0.225, 6.5]]}
    - {at: [[0.65, 0.075, 36.3]]}
    - {at: [[0.75, 0.225, 7.2]]}
    - {at: [[0.75, 0.075, 3.2]]}
    - {at: [[0.85, 0.1, 30.9]]}
  - name: box between zones 5-3
    reference: {pick: 40, place: 20}
    box:
      between: [5, 3]
    cubes: [green]
    target: green
    start: default
    trials:
    - {at: [[0.45, 0.225, 10.6]]}
    - {at: [[0.45, 0.075, 10.9]]}
    - {at: [[0.55, 0.225, 29.2]]}
    - {at: [[0.65, 0.075, 35.0]]}
    - {at: [[0.75, 0.225, 26.3]]}
    - {at: [[0.75, -0.075, 35.1]]}
    - {at: [[0.36, 0.15, -7.9]]}
    - {at: [[0.36, -0.15, -0.1]]}
    - {at: [[0.85, 0.1, -7.0]]}
    - {at: [[0.85, -0.1, -26.7]]}
- id: T3
  title: in-distribution cube positions x six robot start configurations (box in zone 7)
  group: ID
  score: pick_place
  variants:
  - name: start configuration RC1
    reference: {pick: 70, place: 70}
    box: {zone: 7}
    cubes: [green]
    target: green
    start: rc1
    trials:
    - {at: [[0.4, 0.15, 0.3]]}
    - {at: [[0.4, -0.15, 38.7]]}
    - {at: [[0.5, 0.3, 19.6]]}
    - {at: [[0.5, -0.15, 21.2]]}
    - {at: [[0.6, 0.3, 37.2]]}
    - {at: [[0.6, 0.15, 8.0]]}
    - {at: [[0.6, 0.0, 3.0]]}
    - {at: [[0.7, 0.15, 9.1]]}
    - {at: [[0.8, 0.15, -35.9]]}
    - {at: [[0.8, -0.15, -8.4]]}
  - name: start configuration RC2
    reference: {pick: 80, place: 80}
    box: {zone: 7}
    cubes: [green]
    target: green
    start: rc2
    trials:
    - {at: [[0.4, 0.3, 21.8]]}
    - {at: [[0.4, -0.3, 42.5]]}
    - {at: [[0.5, 0.3, -44.1]]}
    - {at: [[0.5, 0.15, -6.4]]}
    - {at: [[0.5, 0.0, -15.7]]}
    - {at: [[0.6, 0.3, 40.0]]}
    - {at: [[0.6, -0.3, -2.6]]}
    - {at: [[0.7, 0.15, 20.3]]}
    - {at: [[0.7, -0.3, -24.6]]}
    - {at: [[0.8, 0.0, -8.4]]}
  - name: start configuration RC3
    reference: {pick: 90, place: 80}
    box: {zone: 7}
    cubes: [green]
    target: green
    start: rc3
    trials:
    - {at: [[0.4, 0.15, -19.0]]}
    - {at: [[0.4, -0.3, -17.9]]}
    - {at: [[0.5, 0.3, -42.5]]}
    - {at: [[0.5, 0.0, 16.0]]}
    - {at: [[0.5, -0.15, 16.9]]}
    - {at: [[0.6, -0.15, 0.1]]}
    - {at: [[0.6, -0.3, 42.8]]}
    - {at: [[0.7, 0.15, 6.2]]}
    - {at: [[0.7, -0.3, 12.3]]}
    - {at: [[0.8, 0.0, 32.6]]}
  - name: start configuration RC4
    reference: {pick: 80, place: 80}
    box: {zone: 7}
    cubes: [green]
    target: green
    start: rc4
    trials:
    - {at: [[0.4, 0.3, 38.6]]}
    - {at: [[0.4, 0.0, 15.6]]}
    - {at: [[0.4, -0.15, -28.8]]}
    - {at: [[0.5, 0.3, 4.3]]}
    - {at: [[0.5, 0.15, -16.7]]}
    - {at: [[0.6, -0.15, -11.0]]}
    - {at: [[0.6, -0.3, -45.0]]}
    - {at: [[0.7, 0.15, 2.1]]}
    - {at: [[0.7, -0.3, 32.9]]}
    - {at: [[0.8, -0.15, 29.5]]}
  - name: start configuration RC5
    reference: {pick: 50, place: 50}
    box: {zone: 7}
    cubes: [green]
    target: green
    start: rc5
    trials:
    - {at: [[0.4, 0.0, 35.0]]}
    - {at: [[0.4, -0.3, -40.2]]}
    - {at: [[0.5, -0.3, -36.4]]}
    - {at: [[0.6, 0.3, 18.5]]}
    - {at: [[0.6, 0.15, 42.9]]}
    - {at: [[0.7, 0.0, 15.8]]}
    - {at: [[0.7, -0.15, -40.2]]}
    - {at: [[0.7, -0.3, 33.0]]}
    - {at: [[0.8, 0.15, 24.9]]}
    - {at: [[0.8, -0.3, -35.7]]}
  - name: start configuration RC6
    reference: {pick: 90, place: 90}
    box: {zone: 7}
    cubes: [green]
    target: green
    start: rc6
    trials:
    - {at: [[0.4, 0.3, 12.9]]}
    - {at: [[0.4, 0.0, 37.9]]}
    - {at: [[0.5, 0.3, 19.8]]}
    - {at: [[0.5, 0.0, 38.8]]}
    - {at: [[0.6, 0.3, -36.1]]}
    - {at: [[0.6, -0.15, -43.5]]}
    - {at: [[0.6, -0.3, -11.4]]}
    - {at: [[0.7, 0.15, -33.0]]}
    - {at: [[0.7, -0.15, -37.4]]}
    - {at: [[0.8, -0.15, -10.2]]}
- id: T4
  title: in-distribution cube colours other than the training colour (box in zone 7)
  group: ID
  score: pick_place
  variants:
  - name: yellow cube
    reference: {pick: 50, place: 50}
    box: {zone: 7}
    cubes: [yellow]
    target: yellow
    start: default
    trials:
    - {at: [[0.4, 0.15, 13.5]]}
    - {at: [[0.4, 0.0, -24.5]]}
    - {at: [[0.4, -0.15, -11.4]]}
    - {at: [[0.6, 0.15, -38.1]]}
    - {at: [[0.6, 0.0, 9.3]]}
    - {at: [[0.6, -0.15, 37.9]]}
    - {at: [[0.6, -0.3, 24.7]]}
    - {at: [[0.8, 0.15, 35.1]]}
    - {at: [[0.8, 0.0, -29.7]]}
    - {at: [[0.8, -0.3, -39.6]]}
  - name: blue cube
    reference: {pick: 60, place: 60}
    box: {zone: 7}
    cubes: [blue]
    target: blue
    start: default
    trials:
    - {at: [[0.4, 0.3, 17.7]]}
    - {at: [[0.4, -0.15, -6.5]]}
    - {at: [[0.5, 0.3, 24.4]]}
    - {at: [[0.5, 0.15, -30.8]]}
    - {at: [[0.5, -0.15, -23.5]]}
    - {at: [[0.5, -0.3, -17.7]]}
    - {at: [[0.7, -0.15, 2.8]]}
    - {at: [[0.8, 0.15, -43.2]]}
    - {at: [[0.8, -0.15, 7.9]]}
    - {at: [[0.8, -0.3, -24.8]]}
  - name: gray cube
    reference: {pick: 80, place: 80}
    box: {zone: 7}
    cubes: [gray]
    target: gray
    start: default
    trials:
    - {at: [[0.4, 0.3, 11.7]]}
    - {at: [[0.4, 0.15, 25.4]]}
    - {at: [[0.4, -0.15, 23.6]]}
    - {at: [[0.4, -0.3, 36.5]]}
    - {at: [[0.5, 0.0, 34.8]]}
    - {at: [[0.5, -0.15, -22.2]]}
    - {at: [[0.7, 0.0, -30.8]]}
    - {at: [[0.7, -0.15, 6.9]]}
    - {at: [[0.7, -0.3, 30.5]]}
    - {at: [[0.8, -0.15, -28.3]]}
- id: T5
  title: out-of-distribution cube colour orange (box in zone 7)
  group: OOD
  score: pick_place
  variants:
  - name: orange cube
    reference: {pick: 60, place: 60}
    box: {zone: 7}
    cubes: [orange]
    target: orange
    start: default
    trials:
    - {at: [[0.4, 0.15, -24.0]]}
    - {at: [[0.5, 0.3, -25.9]]}
    - {at: [[0.5, -0.3, -3.2]]}
    - {at: [[0.6, 0.3, -26.0]]}
    - {at: [[0.6, 0.0, 23.7]]}
    - {at: [[0.6, -0.3, 28.8]]}
    - {at: [[0.7, 0.0, 34.9]]}
    - {at: [[0.7, -0.15, 17.5]]}
    - {at: [[0.8, 0.15, -7.5]]}
    - {at: [[0.8, 0.0, -16.1]]}
- id: T6
  title: 'two cubes (green, gray), no colour in the prompt: which one is taken'
  group: null
  score: choice
  variants:
  - name: order 1
    reference: {pick: 100, green: 80, place: 100}
    box: {zone: 7}
    cubes: [green, gray]
    target: null
    start: default
    trials:
    - {at: [[0.5, 0.3, -36.2], [0.4, -0.3, 7.5]]}
    - {at: [[0.6, -0.3, 36.2], [0.4, 0.0, -24.0]]}
    - {at: [[0.4, 0.15, -9.5], [0.8, -0.15, -20.4]]}
    - {at: [[0.8, 0.15, 37.5], [0.6, -0.15, -25.3]]}
    - {at: [[0.4, 0.0, 40.7], [0.4, 0.3, -35.8]]}
    - {at: [[0.7, 0.0, -26.6], [0.5, -0.3, 37.3]]}
    - {at: [[0.8, -0.3, -44.8], [0.6, 0.0, 33.0]]}
    - {at: [[0.8, -0.15, 24.2], [0.4, -0.15, 17.7]]}
    - {at: [[0.5, 0.3, 22.2], [0.8, -0.15, 17.2]]}
    - {at: [[0.4, 0.0, -0.1], [0.7, 0.0, -34.5]]}
  - name: order 2
    reference: {pick: 100, green: 70, place: 100}
    box: {zone: 7}
    cubes: [green, gray]
    target: null
    start: default
    trials:
    - {at: [[0.4, -0.3, 8.6], [0.5, 0.3, 1.6]]}
    - {at: [[0.4, 0.0, 27.5], [0.6, -0.3, -24.4]]}
    - {at: [[0.8, -0.15, 41.2], [0.4, 0.15, 24.5]]}
    - {at: [[0.6, -0.15, -30.7], [0.8, 0.15, 41.8]]}
    - {at: [[0.4, 0.3, 42.9], [0.4, 0.0, -8.5]]}
    - {at: [[0.5, -0.3, -29.3], [0.7, 0.0, -29.1]]}
    - {at: [[0.6, 0.0, -31.6], [0.8, -0.3, 23.2]]}
    - {at: [[0.4, -0.15, 2.6], [0.8, -0.15, -34.8]]}
    - {at: [[0.8, -0.15, 32.8], [0.5, 0.3, 18.4]]}
    - {at: [[0.7, 0.0, 20.3], [0.4, 0.0, -24.6]]}
- id: T7
  title: 'two cubes (green, gray), the colour in the prompt: colour compliance'
  group: null
  score: compliance
  variants:
  - name: green named
    reference: {correct: 70, place: 100}
    box: {zone: 7}
    cubes: [green, gray]
    target: green
    start: default
    trials:
    - {at: [[0.8, 0.15, 25.2], [0.8, -0.15, -21.4]]}
    - {at: [[0.8, -0.3, -32.1], [0.5, -0.15, -14.3]]}
    - {at: [[0.4, -0.3, -37.4], [0.7, 0.15, 43.0]]}
    - {at: [[0.5, 0.15, 29.7], [0.7, -0.15, -32.3]]}
    - {at: [[0.5, 0.3, -3.6], [0.5, -0.15, -17.5]]}
    - {at: [[0.4, -0.3, 14.9], [0.8, -0.15, 43.8]]}
    - {at: [[0.5, -0.15, -40.0], [0.7, -0.3, -2.3]]}
    - {at: [[0.7, 0.0, 15.4], [0.5, 0.0, -11.4]]}
    - {at: [[0.6, 0.0, -35.7], [0.4, 0.0, -12.8]]}
    - {at: [[0.6, 0.0, 10.0], [0.4, 0.15, -1.6]]}
  - name: gray named
    reference: {correct: 20, place: 90}
    box: {zone: 7}
    cubes: [green, gray]
    target: gray
    start: default
    trials:
    - {at: [[0.8, 0.15, 12.3], [0.8, -0.15, -4.9]]}
    - {at: [[0.8, -0.3, 21.7], [0.5, -0.15, -6.6]]}
    - {at: [[0.4, -0.3, 17.4], [0.7, 0.15, -44.1]]}
    - {at: [[0.5, 0.15, -44.4], [0.7, -0.15, -28.9]]}
    - {at: [[0.5, 0.3, -14.0], [0.5, -0.15, -22.9]]}
    - {at: [[0.4, -0.3, 25.4], [0.8, -0.15, 39.7]]}
    - {at: [[0.5, -0.15, -0.3], [0.7, -0.3, -0.3]]}
    - {at: [[0.7, 0.0, 28.0], [0.5, 0.0, 19.7]]}
    - {at: [[0.6, 0.0, 25.8], [0.4, 0.0, 43.8]]}
    - {at: [[0.6, 0.0, 42.3], [0.4, 0.15, 32.8]]}
  - name: green named, positions inverted
    reference: {correct: 70, place: 100}
    box: {zone: 7}
    cubes: [green, gray]
    target: green
    start: default
    trials:
    - {at: [[0.8, -0.15, 37.0], [0.8, 0.15, 44.4]]}
    - {at: [[0.5, -0.15, -19.1], [0.8, -0.3, 3.4]]}
    - {at: [[0.7, 0.15, 45.0], [0.4, -0.3, 38.4]]}
    - {at: [[0.7, -0.15, -1.5], [0.5, 0.15, 8.6]]}
    - {at: [[0.5, -0.15, 39.3], [0.5, 0.3, 13.4]]}
    - {at: [[0.8, -0.15, 42.8], [0.4, -0.3, 37.5]]}
    - {at: [[0.7, -0.3, -12.4], [0.5, -0.15, -24.4]]}
    - {at: [[0.5, 0.0, 16.8], [0.7, 0.0, 19.3]]}
    - {at: [[0.4, 0.0, 14.9], [0.6, 0.0, 33.0]]}
    - {at: [[0.4, 0.15, -25.6], [0.6, 0.0, -30.8]]}
  - name: gray named, positions inverted
    reference: {correct: 30, place: 90}
    box: {zone: 7}
    cubes: [green, gray]
    target: gray
    start: default
    trials:
    - {at: [[0.8, -0.15, 41.0], [0.8, 0.15, -7.5]]}
    - {at: [[0.5, -0.15, -36.0], [0.8, -0.3, 4.1]]}
    - {at: [[0.7, 0.15, 24.2], [0.4, -0.3, 8.4]]}
    - {at: [[0.7, -0.15, -34.3], [0.5, 0.15, 7.0]]}
    - {at: [[0.5, -0.15, -30.8], [0.5, 0.3, -20.9]]}
    - {at: [[0.8, -0.15, -36.9], [0.4, -0.3, -3.7]]}
    - {at: [[0.7, -0.3, 35.0], [0.5, -0.15, 35.6]]}
    - {at: [[0.5, 0.0, 28.1], [0.7, 0.0, 38.3]]}
    - {at: [[0.4, 0.0, 4.0], [0.6, 0.0, -22.8]]}
    - {at: [[0.4, 0.15, -43.9], [0.6, 0.0, 23.3]]}
- id: T8
  title: out-of-distribution box colours x six box positions
  group: OOD
  score: found_box
  variants:
  - name: black box
    reference: {pick: 100, found_box: 17, place: 17}
    box: {color: black}
    cubes: [green]
    target: green
    start: default
    trials:
    - {at: [[0.8, -0.15, 45.0]], box: {zone: 1}}
    - {at: [[0.8, 0.0, 20.1]], box: {zone: 3}}
    - {at: [[0.5, -0.3, -41.0]], box: {zone: 4}}
    - {at: [[0.8, 0.15, -38.2]], box: {zone: 6}}
    - {at: [[0.6, 0.3, 41.9]], box: {zone: 7}}
    - {at: [[0.4, -0.3, 14.9]], box: {zone: 9}}
  - name: orange box
    reference: {pick: 100, found_box: 100, place: 17}
    box: {color: orange}
    cubes: [green]
    target: green
    start: default
    trials:
    - {at: [[0.4, -0.3, -25.1]], box: {zone: 1}}
    - {at: [[0.7, -0.3, 8.4]], box: {zone: 3}}
    - {at: [[0.5, -0.3, -43.6]], box: {zone: 4}}
    - {at: [[0.5, 0.0, 17.0]], box: {zone: 6}}
    - {at: [[0.4, 0.0, 43.8]], box: {zone: 7}}
    - {at: [[0.7, 0.0, 37.1]], box: {zone: 9}}
- id: T9
  title: out-of-distribution box shapes x six box positions
  group: OOD
  score: found_box
  variants:
  - name: round blue box
    reference: {pick: 100, found_box: 100, place: 100}
    box: {shape: round}
    cubes: [green]
    target: green
    start: default
    trials:
    - {at: [[0.8, 0.15, 24.3]], box: {zone: 1}}
    - {at: [[0.8, 0.3, -0.1]], box: {zone: 3}}
    - {at: [[0.5, -0.3, 39.4]], box: {zone: 4}}
    - {at: [[0.7, 0.0, 19.9]], box: {zone: 6}}
    - {at: [[0.8, 0.0, -31.7]], box: {zone: 7}}
    - {at: [[0.5, -0.15, -43.6]], box: {zone: 9}}
  - name: cardboard box
    reference: {pick: 83, found_box: 50, place: 17}
    box: {shape: cardboard}
    cubes: [green]
    target: green
    start: default
    trials:
    - {at: [[0.8, -0.3, -9.4]], box: {zone: 1}}
    - {at: [[0.7, 0.3, -7.6]], box: {zone: 3}}
    - {at: [[0.7, 0.15, -22.8]], box: {zone: 4}}
    - {at: [[0.5, 0.0, -32.5]], box: {zone: 6}}
    - {at: [[0.7, -0.15, -27.8]], box: {zone: 7}}
    - {at: [[0.5, 0.3, 27.2]], box: {zone: 9}}
