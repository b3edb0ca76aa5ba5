"""The ManiSkill3 suite's task table (no simulator imported).

Six tabletop tasks of ManiSkill3 with the Franka Panda, in three groups. The instructions
are ours (ManiSkill's tasks have none): one sentence naming what its success condition
checks. ManiSkill registers 50 control steps (100 for the peg insertion) as RL training
limits; the suite evaluates every task at :data:`DEFAULT_HORIZON` steps (20 Hz, 5 s).
"""

TASKS = {
    "PickCube-v1": ("pick_place", "pick up the red cube and move it to the green goal"),
    "StackCube-v1": ("pick_place", "stack the red cube on top of the green cube"),
    "LiftPegUpright-v1": ("pick_place", "lift the peg lying on the table and stand it upright"),
    "PushCube-v1": ("push_pull", "push the cube into the goal region in front of it"),
    "PullCube-v1": ("push_pull", "pull the cube back into the goal region behind it"),
    "PegInsertionSide-v1": ("insertion", "insert the peg into the hole on the side of the box"),
}
GROUPS = tuple(dict.fromkeys(group for group, _ in TASKS.values()))
INSTRUCTIONS = {task: text for task, (_, text) in TASKS.items()}
DEFAULT_HORIZON = 100
#: ManiSkill's camera in every one of these tasks (128 x 128 by default; the suite sets the size).
CAMERAS = ("base_camera",)
#: The controller: end-effector delta pose, normalised to [-1, 1] (0.1 m and 0.1 rad per unit), and the
#: gripper's target opening (ManiSkill: -1 closed, +1 open; the suite's action flips it, see mapping).
CONTROL_MODE = "pd_ee_delta_pose"
