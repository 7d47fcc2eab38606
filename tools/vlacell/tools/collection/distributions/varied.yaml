# The reference distribution widened against shortcuts: the reference found its model keyed on colour, so here
# the box varies in colour, shape and yaw, up to three distractor objects (a can, a puck, a bar in red, white
# or purple) stand on the table clear of the cubes, and the light, the table colour and the static cameras'
# positions vary a little. Cubes, grid visits, kinds of episode and recoveries are the reference's.
name: varied
single: 0.75          # green cube, one box (named in the prompt)
other_colour: 0.10    # one cube of another colour, named in the prompt
several: 0.15         # 2-3 cubes of distinct colours, one named
max_cubes: 3
recovery: 0.10        # fraction of all episodes with one injected slip
box_zones: [1, 2, 3, 4, 6, 7, 8, 9]
box_jitter_m: 0.02
cube_jitter_m: 0.01
cube_yaw_deg: 30.0
start_jitter_rad: 0.05
box_colors: {blue: 0.6, black: 0.2, orange: 0.2}
box_shapes: {square: 0.6, round: 0.2, cardboard: 0.2}
box_yaw_deg: 45.0
distractors: [0, 3]
time_limit_s: 40.0
appearance: {light_scale: [0.7, 1.3], table_rgb_jitter: 0.08, camera_shift_m: 0.01}
