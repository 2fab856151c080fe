"""Tabular RL: dynamic programming on known MDPs and TD control from experience."""

from rlcourse.tabular.dp import bellman_backup, greedy_policy, policy_evaluation, policy_iteration, value_iteration
from rlcourse.tabular.mdp import mdp_from_env, policy_matrix, validate_mdp
from rlcourse.tabular.td import (
    TDResult,
    double_q_learning,
    double_q_learning_update,
    epsilon_greedy,
    q_learning,
    q_learning_update,
    sarsa,
    sarsa_update,
    td_control,
)

__all__ = [
    "TDResult", "bellman_backup", "double_q_learning", "double_q_learning_update", "epsilon_greedy", "greedy_policy",
    "mdp_from_env", "policy_evaluation", "policy_iteration", "policy_matrix", "q_learning", "q_learning_update",
    "sarsa", "sarsa_update", "td_control", "validate_mdp", "value_iteration",
]
