"""The point-mass world's spec (plain data; no simulator)."""
from shared.specs import WorldSpec

STEP = 0.05
START = (0.1, 0.1)
SPEC = WorldSpec(name="pointmass", state_dim=2, action_dim=2, skill_slice=(0, 2), horizon=8, goal=(0.9, 0.1),
                 goal_radius=0.08, episode_len=80, reward_kind="inside_goal", bounds_low=(0.0, 0.0),
                 bounds_high=(1.0, 1.0), max_step=STEP, targets=("Wall",))
