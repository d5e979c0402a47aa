"""FetchReach with a forbidden box: the world spec (plain data, numpy-free)."""
from shared.specs import WorldSpec

SPEC = WorldSpec(
    name="fetch",
    state_dim=10,                # FetchReach observation: grip_pos(3), finger pos(2), grip_velp(3), finger vel(2)
    action_dim=4,
    skill_slice=(0, 3),          # gripper x, y, z
    horizon=8,
    goal=(1.1, 1.1, 0.6),
    goal_radius=0.05,
    episode_len=50,
    reward_kind="minus_one_until_goal",
    bounds_low=(0.9, 0.3, 0.3),
    bounds_high=(1.6, 1.2, 0.7),
    max_step=0.03,
    gamma=0.99,
    targets=("Target",),
    goal_low=(1.0, 0.4, 0.4),    # goals: the workspace (the gripper's own floor is about 0.415)
    goal_high=(1.5, 1.1, 0.6),
)
