# The demonstrations of the reference's own dataset, as far as it is described: `vlacell collect` (default).
# Cubes on the 5 x 5 grid (every 25 episodes visit each cell once), the box in one of the 8 zones around the
# middle one (those clear of the cube), mostly the green cube and the blue square box; some episodes with a
# cube of another colour or several cubes, the target's colour in the prompt; a little start-pose jitter;
# one episode in ten with an injected grasp slip (the expert picks the cube again).
name: reference
single: 0.75          # green cube, blue square box
other_colour: 0.10    # one cube of another colour, named in the prompt
several: 0.15         # 2-3 cubes of distinct colours, one named
max_cubes: 3
recovery: 0.10        # fraction of all episodes with one injected slip
box_zones: [1, 2, 3, 4, 6, 7, 8, 9]
box_jitter_m: 0.02
cube_jitter_m: 0.01
cube_yaw_deg: 30.0
start_jitter_rad: 0.05
box_colors: {blue: 1.0}
box_shapes: {square: 1.0}
time_limit_s: 40.0
appearance: null      # e.g. {light_scale: [0.7, 1.3], table_rgb_jitter: 0.08, camera_shift_m: 0.01}
box_yaw_deg: 0.0      # the box stands axis-aligned (the `varied` distribution turns it)
distractors: [0, 0]   # no distractor objects
