"""The D1-T suite's task table and layout ranges (no simulator imported).

One task, as in §5.5 of the paper: pick the cube and place it on the tray. The ranges are
this scene's (authored; the paper gives none): the cube on the arm's right, the tray on its
left, both within reach with the gripper pointing down.
"""

TASK = "cube_to_tray"
INSTRUCTIONS = {TASK: "put the red cube on the blue tray"}
#: Control steps (10 Hz) before an episode is truncated: the scripted expert needs ~60.
DEFAULT_HORIZON = 150
CUBE_HALF = 0.018  # m: a 36 mm cube
CUBE_RANGE = ((0.20, 0.30), (-0.14, -0.06))  # x, y of the cube's centre (m)
CUBE_YAW = 0.52  # the cube's yaw is uniform in ±30° (the grasp axis is then never ambiguous)
TRAY_RANGE = ((0.20, 0.30), (0.08, 0.14))  # x, y of the tray's centre (m)
#: The obstacle's centre lies this far beside the midpoint of the cube-to-tray line (m), on the
#: side away from the arm: close enough to change the scene the policy sees along its path,
#: far enough that the expert's gripper passes it with > 2 cm to spare (tested).
OBSTACLE_OFFSET = 0.10
LAYOUTS = ("clean", "obstacle")
#: Lighting presets: scale factors of the sun (directional, casts shadows), the desk lamp and
#: the viewer's headlight. ``night``: the room dark, a dim lamp left on.
LIGHTING = {
    "day": {"sun": 1.0, "lamp": 1.0, "headlight": 1.0},
    "night": {"sun": 0.08, "lamp": 0.55, "headlight": 0.3},
}
