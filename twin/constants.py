"""CrowdNav's shared constants (vita-epfl/CrowdNav at 20d6780): one source for both worlds.

Every module that needs the crowd and policy period, the return discount, the agents' radii or
speeds takes its default from here, so the kinematic world, the MuJoCo twin, the training scripts
and the students cannot drift apart.
"""

from __future__ import annotations

#: CrowdNav's environment step, s: the humans' ORCA update period and the policy period (4 Hz).
CROWD_STEP_S: float = 0.25
#: Return discount per second at v_pref: a step is discounted by GAMMA ** (CROWD_STEP_S * v_pref).
GAMMA: float = 0.9
#: Robot and human footprint radius, m.
ROBOT_RADIUS_M: float = 0.3
HUMAN_RADIUS_M: float = 0.3
#: Robot preferred (= maximum) speed, m/s.
ROBOT_V_PREF_MPS: float = 1.0
#: Human preferred and maximum speed, m/s.
HUMAN_V_PREF_MPS: float = 1.0
#: Episode time limit, s; CrowdNav's code times out at time_limit - TIMEOUT_MARGIN_S (24 s).
TIME_LIMIT_S: float = 25.0
TIMEOUT_MARGIN_S: float = 1.0
#: Surface distance below which a step counts as discomfort, m (paper eq. 1).
DISCOMFORT_DIST_M: float = 0.2
#: Paper eq. (1): -0.25 at a collision, +1 at the goal, (d - 0.2) * 0.5 = -0.1 + d/2 in discomfort.
COLLISION_REWARD: float = -0.25
SUCCESS_REWARD: float = 1.0
DISCOMFORT_FACTOR: float = 0.5


def step_discount(time_step_s: float = CROWD_STEP_S, v_pref_mps: float = ROBOT_V_PREF_MPS,
                  gamma: float = GAMMA) -> float:
    """Per-step discount gamma^(dt * v_pref), CrowdNav's convention for the reported return."""
    return gamma ** (time_step_s * v_pref_mps)
