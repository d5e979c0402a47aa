"""The three-path Maze2D: the world spec (plain data, numpy-free)."""
from shared.specs import WorldSpec

SPEC = WorldSpec(
    name="maze2d",
    state_dim=4,                 # x, y, vx, vy in the maze frame
    action_dim=2,
    skill_slice=(0, 2),          # x, y
    horizon=32,
    goal=(4.0, 4.0),
    goal_radius=0.5,
    episode_len=350,
    reward_kind="inside_goal",
    bounds_low=(0.5, 0.5),       # inside the outer walls (cell centres 1..5 x 1..4)
    bounds_high=(5.5, 4.5),
    max_step=0.05,
    gamma=0.99,
    targets=("T1", "T2", "T3"),
)
